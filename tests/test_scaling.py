"""Linear in the team size: sparse topologies run the same teams, exact large-N measures, the benchmark script runs.

No timing assertions: benchmarks/scaling.py measures, docs/scaling.md reports.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpc
from dmpc import graphs, metrics, models

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "scaling.py"


# ----------------------------------------------------------------------------- sparse topologies, same runs
def _mpc() -> dmpc.CondensedMPC:
    return dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), 10, 5, u_bounds=(-1, 1), du_bounds=(-0.2, 0.2))


def _x0(N: int, seed: int = 0) -> np.ndarray:
    x0 = np.zeros((N, 4))
    x0[:, :2] = np.random.default_rng(seed).uniform(-2, 10, size=(N, 2))
    return x0


def _solved_by(solver: str) -> dict:
    """The arguments of dmpc.simulate for a benchmark label: ``"batched"`` is the strategy, else the QP backend."""
    return {"strategy": "batched"} if solver == "batched" else {"options": dmpc.TeamOptions(solver=solver)}


def _assert_same_run(a: dmpc.SimulationResult, b: dmpc.SimulationResult) -> None:
    for name in ("x", "y", "u", "du", "iterations", "fallback", "graph_index", "status"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.meta["topology"] == b.meta["topology"]


@pytest.mark.parametrize("solver", ["daqp", "batched"])
def test_dense_sparse_and_networkx_topologies_give_identical_runs(solver):
    N = 12
    dense = graphs.ring(N, directed=False, chords=(4,))
    forms = [dense, graphs.ring(N, directed=False, chords=(4,), sparse=True), nx.from_numpy_array(dense)]
    runs = [dmpc.simulate(_mpc(), form, _x0(N), 15, **_solved_by(solver)) for form in forms]
    for other in runs[1:]:
        _assert_same_run(runs[0], other)


def test_switching_weighted_leader_team_is_identical_with_sparse_graphs():
    N = 70  # above DESCRIBE_DENSE_MAX_N: the metadata holds edge lists
    rng = np.random.default_rng(1)
    mats = [graphs.ring(N) * rng.uniform(0.5, 2.0, size=(N, N)), graphs.ring(N, directed=False, chords=(9,))]
    pinning = np.zeros(N)
    pinning[[0, 35]] = 1.0
    options = dmpc.TeamOptions(solver="daqp", weighted=True, leader=np.array([1.0, -1.0]), pinning=pinning)
    dense = dmpc.simulate(_mpc(), graphs.periodic(mats, dwell=2), _x0(N, 2), 8, options)
    sparse = dmpc.simulate(_mpc(), graphs.periodic([sp.csr_array(m) for m in mats], dwell=2), _x0(N, 2), 8, options)
    _assert_same_run(dense, sparse)
    assert set(dense.meta["topology"]["graphs"][0]) == {"n", "receivers", "senders", "weights"}
    rebuilt = graphs.from_description(json.loads(json.dumps(dense.meta["topology"])))
    for g1, g2 in zip(rebuilt.sparse_graphs, graphs.periodic(mats, dwell=2).sparse_graphs, strict=True):
        assert (g1 != g2).nnz == 0


# ----------------------------------------------------------------------------- exact measures against brute force
def brute(z: np.ndarray, alive: np.ndarray | None, largest: bool) -> np.ndarray:
    """Spread (largest) or minimum distance by comparing every pair of every sample, with the module's mask rules."""
    K, N, _ = z.shape
    alive = np.ones((K, N), dtype=bool) if alive is None else alive
    out = np.empty(K)
    for k in range(K):
        finite = np.isfinite(z[k]).all(axis=1)
        if (alive[k] & ~finite).any() or not alive[k].any():
            out[k] = np.nan
            continue
        p = z[k, alive[k] & finite]
        if len(p) < 2:  # one agent left of a team: no spread (NaN, never a consensus), no pair (inf)
            out[k] = (0.0 if N == 1 else np.nan) if largest else np.inf
            continue
        d = np.linalg.norm(p[None, :, :] - p[:, None, :], axis=2)[np.triu_indices(len(p), 1)]
        out[k] = d.max() if largest else d.min()
    return out


def point_sets(N: int, d: int, seed: int) -> np.ndarray:
    """Samples of N points in d dimensions, generic and degenerate, shape (K, N, d)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, N)
    direction = rng.normal(size=d)
    plane = rng.normal(size=(2, d))
    circle = np.zeros((N, d))
    circle[:, 0], circle[:, 1] = np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)
    samples = [
        rng.normal(size=(N, d)),  # generic cloud
        rng.uniform(-2, 10, size=(N, d)),  # the benchmark's square
        np.c_[rng.normal(size=(N, 1)), np.zeros((N, d - 1))],  # on an axis: one varying component
        np.outer(t, direction) + 3.0,  # collinear in a rotated frame (Qhull: flat)
        rng.normal(size=(N, 2)) @ plane,  # coplanar (flat for d = 3)
        circle,  # every point on the hull
        np.repeat(rng.normal(size=(3, d)), -(-N // 3), axis=0)[:N],  # three points, repeated
        np.zeros((N, d)),  # everyone at one place
        rng.integers(0, 4, size=(N, d)).astype(float),  # a small grid: many ties
        1e154 * rng.normal(size=(N, d)),  # squares overflow: the pairwise answer is inf
    ]
    return np.array(samples)


@pytest.mark.parametrize(("N", "d"), [(5, 2), (64, 2), (65, 2), (300, 2), (200, 3), (150, 4), (2, 2), (100, 1)])
def test_spread_and_min_distance_equal_brute_force(N, d):
    z = point_sets(N, d, seed=N + d) if d > 1 else np.random.default_rng(0).normal(size=(4, N, 1))
    rng = np.random.default_rng(N)
    alive = rng.uniform(size=z.shape[:2]) < 0.8
    alive[-1] = False  # nobody alive: NaN
    alive[0, :] = False
    alive[0, 0] = True  # one agent alive: spread NaN (no team left to agree), min_distance inf
    holes = z.copy()
    holes[1, 0] = np.nan  # a NaN of an alive agent: NaN sample
    holes[2, 1] = np.nan
    dead = alive.copy()
    dead[1, 0], dead[2, 1] = True, False  # ... unless that agent is out of the team
    with np.errstate(over="ignore", invalid="ignore"):
        for values, mask in ((z, None), (z, alive), (holes, dead)):
            np.testing.assert_array_equal(metrics.spread(values, mask), brute(values, mask, largest=True))
            np.testing.assert_array_equal(metrics.min_distance(values, mask), brute(values, mask, largest=False))


@settings(max_examples=40, deadline=None)
@given(st.integers(66, 160), st.integers(2, 3), st.integers(1, 6), st.data())
def test_measures_on_integer_grids_equal_brute_force(N, d, side, data):
    # Small integer grids make collinear, coplanar and coincident points the rule rather than the exception.
    flat = data.draw(st.lists(st.integers(0, side), min_size=N * d, max_size=N * d))
    z = np.array(flat, dtype=float).reshape(1, N, d)
    assert metrics.spread(z)[0] == brute(z, None, largest=True)[0]
    assert metrics.min_distance(z)[0] == brute(z, None, largest=False)[0]


def test_measures_never_form_pairwise_arrays_for_many_agents():
    import tracemalloc

    z = np.random.default_rng(3).uniform(-2, 10, size=(3, 20_000, 2))  # (K, N, N, d) pairs would take 19 GB
    tracemalloc.start()
    try:
        spread, closest = metrics.spread(z), metrics.min_distance(z)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 200e6
    assert np.all(spread > 15.0) and np.all(closest < 0.01)


# ----------------------------------------------------------------------------- the benchmark script
def _load_benchmark():
    spec = importlib.util.spec_from_file_location("scaling_benchmark", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_benchmark_loop_is_the_simulate_loop():
    bench = _load_benchmark()
    for solver in ("daqp", "batched"):
        measured = bench.run(16, solver, 4)
        args = (bench.controller(), bench.topology(16), bench.initial_states(16, 0), 4)
        res = dmpc.simulate(*args, engine="agents", **_solved_by(solver))  # the loop the benchmark times, bit for bit
        np.testing.assert_array_equal(measured["y"], res.y)
        arrays = dmpc.simulate(
            *args, **_solved_by(solver)
        )  # what dmpc.simulate chooses for this team: the array engine
        assert arrays.meta["engine"] == "arrays"
        np.testing.assert_allclose(measured["y"], arrays.y, rtol=0, atol=1e-9)
        assert measured["row"]["N"] == 16 and len(measured["step_s"]) == 4


@pytest.mark.slow
def test_benchmark_script_runs_in_quick_mode(tmp_path):
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr[-2000:]
    with open(tmp_path / "scaling.csv") as f:
        rows = list(csv.DictReader(f))
    assert {(int(r["N"]), r["solver"]) for r in rows} == {(10, "daqp"), (10, "batched"), (40, "daqp"), (40, "batched")}
    assert all(float(r["us_per_agent_step"]) > 0 and float(r["peak_rss_mb"]) > 0 for r in rows)
    assert all(0 < float(r["cpu_us_per_agent_step"]) for r in rows)
    meta = json.loads((tmp_path / "scaling.json").read_text())
    assert meta["parameters"]["quick"] and meta["parameters"]["Hp"] == 10 and meta["parameters"]["Hu"] == 5
    assert {"numpy", "scipy", "daqp", "python"} <= set(meta["environment"])
    assert set(meta["ratios_to_smallest_N"]) == set(meta["cpu_ratios_to_smallest_N"]) == {"daqp", "batched"}
    assert meta["cpu_ratios_to_smallest_N"]["daqp"]["10"] == 1.0
    assert (tmp_path / "scaling.png").stat().st_size > 0
    with open(tmp_path / "runs.csv") as f:
        runs = list(csv.DictReader(f))
    # The smaller team runs before, between and after the two runs of the larger one.
    assert [(int(r["N"]), r["solver"]) for r in runs] == bench_order()
    assert {int(r["runs"]) for r in rows if r["N"] == "10"} == {3}
    with open(tmp_path / "steps.csv") as f:
        steps = list(csv.DictReader(f))
    assert len(steps) == len(runs) * 5
    assert all(float(s["wall_s"]) > 0 and float(s["cpu_s"]) >= 0 for s in steps)


def bench_order() -> list[tuple[int, str]]:
    return _load_benchmark().schedule((10, 40), ("daqp", "batched"), 3)
