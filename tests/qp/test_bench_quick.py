"""The benchmark harness on the packaged quick recordings: report files, qpbenchmark export, failures, columns."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from solvers.base import SOLVED, Solution
from solvers.bench import harness
from solvers.bench.__main__ import run
from solvers.bench.metrics import shifted_geometric_mean, summarize
from solvers.bench.sets import QUICK_SETS, load, load_dir
from solvers.qp import QP
from solvers.registry import _BACKENDS, BackendInfo, register


def test_quick_report_files(tmp_path):
    out = tmp_path / "report"
    path = run(quick=True, out=out, save_problems=tmp_path / "qps", team=True,
               solver_list="daqp,osqp,osqp-sparse,qpsolvers:quadprog")  # fmt: skip
    text = path.read_text()
    for heading in ("How times are measured", "Machine and versions", "Headline table", "Team benchmark",
                    "Results by tolerance", "Test sets"):  # fmt: skip
        assert heading in text
    assert "numpy" in text and "python" in text
    assert "median_wall_us" in text and "median_solver_us" in text and "median_solve_us" not in text
    for name in ("data/results.csv.gz", "summary.csv", "headline.csv", "team.csv", "time_vs_horizon.png",
                 "accuracy_vs_time.png"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    with open(out / "summary.csv") as f:
        summary = list(csv.DictReader(f))
    assert {r["solver"] for r in summary} == {"daqp", "osqp", "osqp-sparse", "qpsolvers:quadprog"}
    assert {r["preset"] for r in summary} == {"low", "mid", "high"}
    daqp_high = next(r for r in summary if r["solver"] == "daqp" and r["preset"] == "high")
    assert float(daqp_high["success_rate"]) == 1.0
    # the wall time per call includes the wrapper: never below the solver's own timer
    for r in summary:
        assert float(r["median_wall_us"]) >= float(r["median_solver_us"]), r["solver"]
    with open(out / "headline.csv") as f:
        head = {r["method"]: r for r in csv.DictReader(f)}
    row = head["'daqp' backend"]
    assert float(row["median_wall_us"]) > float(row["median_solver_us"]) > 0
    with open(out / "team.csv") as f:
        team = list(csv.DictReader(f))
    assert float(team[0]["max_diff_batched_vs_daqp"]) < 1e-8
    # problems in the qpbenchmark layout
    files = sorted((tmp_path / "qps").rglob("*.npz"))
    assert len(files) == sum(len(r) for r in load_dir(kinds=("set",)))
    with np.load(files[0]) as data:
        for key in ("P", "q", "G", "h", "A", "b", "lb", "ub", "C", "l", "u"):
            assert key in data
    qp = QP.load(files[0])
    G, h = qp.to_inequalities()
    assert G.shape[1] == qp.nz and h.shape == (G.shape[0],)


def test_packaged_quick_sets_are_small_and_complete():
    files = sorted(QUICK_SETS.glob("*.npz"))
    assert sum(f.stat().st_size for f in files) < 512 * 1024
    kinds = {r.kind for r in load_dir()}
    assert kinds == {"set", "team", "table"}
    sets = load_dir(kinds=("set",))
    assert {r.family for r in sets} == {"si-inactive", "si-active", "di-inactive", "di-active", "di-degenerate"}
    assert all(r.sparse is not None for r in sets)


class _Throws:
    name = "test-throws"

    def setup(self, P, C):
        self.nz, self.nc = P.shape[0], C.shape[0]

    def solve(self, q, l, u, warm=True):
        raise RuntimeError("boom")


class _Garbage(_Throws):
    name = "test-garbage"

    def solve(self, q, l, u, warm=True):
        return Solution(np.full(self.nz, 1e300), np.zeros(self.nc), SOLVED, found=True)


@pytest.fixture
def bad_backends():
    register(BackendInfo("test-throws", _Throws))
    register(BackendInfo("test-garbage", _Garbage))
    yield
    _BACKENDS.pop("test-throws", None)
    _BACKENDS.pop("test-garbage", None)


def test_throwing_or_garbage_solver_is_a_recorded_failure(bad_backends):
    rec = load(QUICK_SETS / "di-active-Hp5-Hu2.npz").subset(range(6))
    rows = harness.run_set(rec, ["test-throws", "test-garbage", "daqp"], ["mid"])
    by = {s: [r for r in rows if r.solver == s] for s in ("test-throws", "test-garbage", "daqp")}
    assert all(not r.success and r.status == "failed" for r in by["test-throws"])
    assert all(not r.success for r in by["test-garbage"])  # solved status but a wrong point fails the checks
    assert all(r.success for r in by["daqp"])
    assert all(len(v) == 6 for v in by.values())


def test_summary_names_wall_and_solver_times():
    rec = load(QUICK_SETS / "si-active-Hp5-Hu2.npz")
    rows = harness.run_set(rec, ["daqp"], ["mid"])
    (s,) = summarize(rows)
    assert {"median_wall_us", "p95_wall_us", "median_solver_us", "p95_solver_us", "shgeom_wall_us"} <= set(s)
    assert s["median_wall_us"] == pytest.approx(np.median([r.wall_time for r in rows]) * 1e6)
    assert s["median_solver_us"] == pytest.approx(np.median([r.solver_time for r in rows]) * 1e6)


def test_sparse_solver_is_skipped_without_a_sparse_form():
    rec = load(QUICK_SETS / "table-N8-Hp10-Hu5.npz")
    assert rec.sparse is None
    assert harness.run_set(rec.subset(range(3)), ["osqp-sparse"], ["mid"]) == []


def test_shifted_geometric_mean():
    assert shifted_geometric_mean([1.0, 1.0]) == pytest.approx(1.0)
    # (11 * 110)^(1/2) - 10
    assert shifted_geometric_mean([1.0, 100.0]) == pytest.approx(np.sqrt(11 * 110) - 10)
    assert np.isnan(shifted_geometric_mean([]))


def test_presets_are_qpbenchmarks():
    assert harness.PRESETS == {"low": 1e-3, "mid": 1e-6, "high": 1e-9}
