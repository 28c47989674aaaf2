"""The instruction-count benchmark (benchmarks/instructions.py) runs: its child steps the benchmark's team, its
parent refuses what it cannot do and counts with Valgrind where Valgrind is installed.

No counts are asserted beyond their sign and size: the script measures, the benchmark report reports.
"""

from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "instructions.py"


def _script():
    spec = importlib.util.spec_from_file_location("instructions_bench", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_the_child_steps_the_benchmarks_team():
    import gc

    bench = _script()
    was = gc.isenabled()
    try:
        bench.child(4, 2)  # builds the team, warms up, runs the counted steps with the collector off
    finally:
        gc.enable() if was else gc.disable()


def test_the_parent_refuses_a_missing_valgrind_and_impossible_sizes(monkeypatch, capsys):
    bench = _script()
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(SystemExit):
        bench.main(["--N", "4"])
    assert "valgrind is not on the PATH" in capsys.readouterr().err
    monkeypatch.setattr(shutil, "which", lambda name: "/usr/bin/valgrind")
    with pytest.raises(SystemExit):
        bench.main(["--N", "0"])
    assert "--N and --steps must be positive" in capsys.readouterr().err


@pytest.mark.valgrind
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_a_count_is_positive_and_of_the_size_of_a_python_step(tmp_path):
    bench = _script()
    meta = bench.main(["--N", "3", "--steps", "2", "--out", str(tmp_path)])
    row = meta["rows"][0]
    assert row["instructions_with_steps"] > row["instructions_base"]
    assert 1e4 < row["instructions_per_agent_step"] < 1e8  # a Python agent-step: tens of thousands to millions
    assert (tmp_path / "instructions.csv").read_text().startswith("src,N,steps")
    assert '"valgrind"' in (tmp_path / "instructions.json").read_text()


def test_the_parent_refuses_a_simulated_cache_it_cannot_read(monkeypatch, capsys):
    bench = _script()
    monkeypatch.setattr(shutil, "which", lambda name: "/usr/bin/valgrind")
    for bad in ("1MiB", "1048576,16", "1048576,16,64,1", "-1,16,64", "0,16,64", "1048576,0,64"):
        with pytest.raises(SystemExit):
            bench.main(["--cache", f"--l2={bad}"])
        assert "--l2 must be size,associativity,line" in capsys.readouterr().err


@pytest.mark.valgrind
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_a_count_with_the_caches_simulated_has_misses_below_the_data_accesses(tmp_path):
    bench = _script()
    meta = bench.main(["--cache", "--N", "3", "--steps", "1", "--l2", "262144,8,64", "--out", str(tmp_path)])
    row = meta["rows"][0]
    assert 1e4 < row["instructions_per_agent_step"] < 1e8
    # a second-level miss is a first-level miss first; a step of a few agents misses in the first level at least
    assert 0 <= row["l2_misses_per_agent_step"] <= row["d1_misses_per_agent_step"] < row["instructions_per_agent_step"]
    assert row["d1_misses_per_agent_step"] > 0
    assert "l2_misses_per_agent_step" in (tmp_path / "instructions.csv").read_text().splitlines()[0]
