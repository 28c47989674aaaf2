"""``dmpc run`` explains an infinite settling time in one line per result."""

from __future__ import annotations

import math
import re
from types import SimpleNamespace

import numpy as np

from dmpc import cli


def test_a_run_too_short_to_settle_gets_one_note_per_result(tmp_path, capsys):
    assert cli.main(["run", "thesis-ch3-compare", "--set", "steps=50", "--out", str(tmp_path / "short"),
                     "--no-figures"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    notes = [line for line in out.splitlines() if line.startswith("note: ")]
    assert len(notes) == 2 and {n.split()[1] for n in notes} == {"delta-u", "positional"}, out
    assert all(
        re.search(r"within tol = \S+ by the end of the run \(5 s\), so settling_time_s is inf", n) for n in notes
    )


def test_a_run_that_settles_gets_no_note(tmp_path, capsys):
    assert cli.main(["run", "thesis-ch3-compare", "--out", str(tmp_path / "full"), "--no-figures"]) == 0
    out = capsys.readouterr().out
    settled = [n for n in out.splitlines() if n.startswith("note: delta-u")]
    assert settled == [], out  # the thesis's Delta-u run settles (Fig. 3.3)


def test_the_scenario_can_say_why():
    result = SimpleNamespace(t=np.arange(0.0, 60.1, 0.1), meta={"settling_note": "the tracker's gain is sampled"})
    rows = [{"settling_time_s": math.inf, "tol": 0.05}, {"settling_time_s": 3.0, "tol": 0.05}]
    notes = cli._never_settled({"tracker": result, "mpc": result}, rows)
    assert notes == ["note: tracker never settled: it did not reach and stay within tol = 0.05 by the end of the run "
                     "(60 s), so settling_time_s is inf; the tracker's gain is sampled"]  # fmt: skip
