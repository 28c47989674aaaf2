"""``dmpc fleet demo`` and ``dmpc fleet member``, and ``python -m dmpc.runtime`` as their deprecated alias."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("zenoh")

from dmpc import cli
from dmpc.runtime.deprecated import main as runtime_main

pytestmark = pytest.mark.runtime
ROOT = Path(__file__).resolve().parents[1]


def test_alias_without_a_command_names_the_new_ones(capsys):
    assert runtime_main(["--help"]) == 0
    err = capsys.readouterr().err
    assert "deprecated" in err and "dmpc fleet demo" in err and "dmpc fleet member" in err
    assert runtime_main(["launch"]) == 2
    assert runtime_main([]) == 2


def test_alias_forwards_the_options(capsys):
    assert runtime_main(["fleet", "--help"]) == 0  # argparse's --help of `dmpc fleet demo`
    out, err = capsys.readouterr()
    assert "python -m dmpc.runtime fleet is deprecated: use `dmpc fleet demo`" in err
    assert out.startswith("usage: dmpc fleet demo") and "--compare" in out and "--crash AGENT:STEP" in out


@pytest.mark.parametrize(
    "flag,value,match",
    [("--crash", "2", "--crash must be AGENT:STEP"), ("--crash", "a:3", "--crash must be AGENT:STEP"),
     ("--stall", "1:2", "--stall must be AGENT:STEP:SECONDS"), ("--stall", "1:2:x", "--stall must be"),
     ("--x0", "1,two", "--x0 must be comma-separated numbers")],
)  # fmt: skip
def test_demo_refuses_bad_options_before_any_process(flag, value, match, capsys):
    assert cli.main(["fleet", "demo", flag, value]) == 1
    err = capsys.readouterr().err
    assert err.startswith("dmpc: error: ") and match in err


def test_the_deprecated_command_runs_the_demo_bit_for_bit():
    """The old spelling still runs: the launcher starts its members as ``dmpc fleet member CONFIG``."""
    proc = subprocess.run([sys.executable, "-m", "dmpc.runtime", "fleet", "--steps", "4", "--x0", "3,-1,2",
                           "--compare"], capture_output=True, text=True, timeout=600, cwd=ROOT)  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "python -m dmpc.runtime fleet is deprecated: use `dmpc fleet demo`" in proc.stderr
    assert "completed: [4, 4, 4]" in proc.stdout
    # three agents on a ring, four steps: one neighbour state per agent, in-neighbour and step
    assert "in all (one per agent, in-neighbour and step)" in proc.stdout
    diff = float(re.search(r"max \|x_runtime - x_simulate\| = (\S+)", proc.stdout).group(1))
    assert np.isfinite(diff) and diff < 1e-9
