"""The benchmark harness on a tiny set: report files, qpbenchmark-readable problems, failures recorded."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from solvers.base import SOLVED, Solution
from solvers.bench import harness, sets
from solvers.bench.__main__ import run
from solvers.bench.metrics import shifted_geometric_mean
from solvers.qp import QP
from solvers.registry import _BACKENDS, BackendInfo, register


def test_quick_report_files(tmp_path):
    out = tmp_path / "report"
    path = run(quick=True, out=out, save_problems=tmp_path / "qps", fleet=True,
               solver_list="daqp,osqp,osqp-sparse,qpsolvers:quadprog")  # fmt: skip
    text = path.read_text()
    for heading in ("Machine and versions", "Headline table", "Fleet benchmark", "Targets", "Results by tolerance"):
        assert heading in text
    assert "numpy" in text and "python" in text
    for name in ("data/results.csv.gz", "summary.csv", "headline.csv", "overhead.csv", "fleet.csv",
                 "time_vs_horizon.png", "accuracy_vs_time.png"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    with open(out / "summary.csv") as f:
        summary = list(csv.DictReader(f))
    assert {r["solver"] for r in summary} == {"daqp", "osqp", "osqp-sparse", "qpsolvers:quadprog"}
    assert {r["preset"] for r in summary} == {"low", "mid", "high"}
    daqp_high = next(r for r in summary if r["solver"] == "daqp" and r["preset"] == "high")
    assert float(daqp_high["success_rate"]) == 1.0
    with open(out / "fleet.csv") as f:
        fleet = list(csv.DictReader(f))
    assert float(fleet[0]["max_diff_batched_vs_daqp"]) < 1e-8
    # problems in the qpbenchmark layout
    files = sorted((tmp_path / "qps").rglob("*.npz"))
    assert len(files) > 20
    with np.load(files[0]) as data:
        for key in ("P", "q", "G", "h", "A", "b", "lb", "ub", "C", "l", "u"):
            assert key in data
    qp = QP.load(files[0])
    G, h = qp.to_inequalities()
    assert G.shape[1] == qp.nz and h.shape == (G.shape[0],)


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
    mpc, recs = sets.SETS["di-active"].records(5, 2, quick=True)
    rows = harness.run_set(mpc, recs[:6], ("di-active", 5, 2), ["test-throws", "test-garbage", "daqp"], ["mid"])
    by = {s: [r for r in rows if r.solver == s] for s in ("test-throws", "test-garbage", "daqp")}
    assert all(not r.success and r.status == "failed" for r in by["test-throws"])
    assert all(not r.success for r in by["test-garbage"])  # solved status but a wrong point fails the checks
    assert all(r.success for r in by["daqp"])


def test_shifted_geometric_mean():
    assert shifted_geometric_mean([1.0, 1.0]) == pytest.approx(1.0)
    # (11 * 110)^(1/2) - 10
    assert shifted_geometric_mean([1.0, 100.0]) == pytest.approx(np.sqrt(11 * 110) - 10)
    assert np.isnan(shifted_geometric_mean([]))


def test_presets_are_qpbenchmarks():
    assert harness.PRESETS == {"low": 1e-3, "mid": 1e-6, "high": 1e-9}
