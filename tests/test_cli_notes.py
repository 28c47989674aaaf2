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


def test_times_on_the_sampling_grid_lose_their_float_noise():
    assert repr(63 * 0.1) == "6.300000000000001"  # the noise, as a run computes k * T
    assert cli._on_grid(63 * 0.1, 0.1) == 6.3 and repr(cli._on_grid(63 * 0.1, 0.1)) == "6.3"
    assert cli._on_grid(3 * 0.05, 0.05) == 0.15
    assert cli._on_grid(1.2345, 0.1) == 1.2345  # off the grid (a wall time): as it is
    assert math.isinf(cli._on_grid(math.inf, 0.1)) and math.isnan(cli._on_grid(math.nan, 0.1))
    row = cli._summary_row(SimpleNamespace(T=0.1, meta={}, summary=lambda: {"settling_time_s": 63 * 0.1,
                                                                             "input_energy": 63 * 0.1}))  # fmt: skip
    assert repr(row["settling_time_s"]) == "6.3" and row["input_energy"] == 63 * 0.1  # only times (*_s)
