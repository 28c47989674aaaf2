"""Recordings by the real loop: QPCapture against independent recomputation, the packaged quick sets, the layout."""

from __future__ import annotations

import daqp
import numpy as np
import pytest

import dmpc
from dmpc import graphs, models
from dmpc.bench import QPCapture
from dmpc.bench import sets as dsets
from dmpc.bench.team import NeighbourTopology, random_neighbours, record_team
from dmpc.controllers.mpc import CondensedMPC
from dmpc.errors import ParameterError
from solvers.bench.sets import FORMAT, QUICK_SETS, Recording, load


def _di_active(Hp=10, Hu=5):
    return CondensedMPC(models.double_integrator(0.1, 1, output="state"), Hp, Hu, u_bounds=(-1.0, 1.0),
                        du_bounds=(-0.5, 0.5), x_bounds=((-np.inf, -1.5), (np.inf, 1.5)))  # fmt: skip


def _assert_same(a, b, rtol=1e-11, atol=1e-11):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    assert np.array_equal(np.isinf(a), np.isinf(b)) and np.array_equal(a[np.isinf(a)], b[np.isinf(b)])
    np.testing.assert_allclose(a[np.isfinite(a)], b[np.isfinite(b)], rtol=rtol, atol=atol)


def test_capture_equals_the_qps_the_loops_agents_solved():
    """Every recorded QP equals ``mpc.qp(x, u_prev, ref)`` rebuilt from the result's trajectory and (3.14)."""
    mpc = _di_active()
    mats = graphs.thesis_ch3_switching()
    rec = QPCapture(stride=3, start=1)
    steps = 40
    res = dmpc.simulate(
        mpc, graphs.periodic(mats), dsets.DI_X0, steps, dmpc.TeamOptions(solver="daqp"), hooks=[rec], progress=False
    )
    r = rec.recording("check")
    assert len(r) == 4 * len(range(1, steps, 3))
    assert set(r.step.tolist()) == set(range(1, steps, 3))
    x, u = res.x, res.u  # (steps + 1, N, n), (steps, N, m)
    for j in range(len(r)):
        k, i = int(r.step[j]), int(r.agent[j])
        nb = np.flatnonzero(mats[k % 3][i] > 0)
        ref = (x[k, i] + x[k, nb].sum(axis=0)) / (nb.size + 1)  # the thesis's (3.14), independently
        qp = mpc.qp(x[k, i], u[k - 1, i], ref)
        _assert_same(r.q[j], qp.q)
        _assert_same(r.l[j], qp.l)
        _assert_same(r.u[j], qp.u)
        np.testing.assert_allclose(r.x[j], x[k, i], rtol=0, atol=1e-13)
        np.testing.assert_allclose(r.u_prev[j], u[k - 1, i], rtol=0, atol=1e-13)
        np.testing.assert_allclose(r.reference[j], ref, rtol=1e-13, atol=1e-13)
        # ... and the loop applied this QP's exact first move
        z = daqp.solve(r.P, r.q[j], r.C, r.u[j], r.l[j], primal_tol=1e-12)[0]
        np.testing.assert_allclose(res.du[k, i], z[: mpc.m], atol=1e-9)
    np.testing.assert_array_equal(r.P, mpc.P)
    np.testing.assert_array_equal(r.C, mpc.C)
    assert list(r.row_labels) == list(mpc.row_labels)


def test_batched_strategy_recording_matches_per_agent():
    """The batched strategy exposes no QP vectors; the capture rebuilds them with the loop's own formula."""
    mpc = _di_active(5, 2)
    topo = dsets.thesis_topology()
    a, b = QPCapture(stride=2), QPCapture(stride=2)
    dmpc.simulate(mpc, topo, dsets.DI_X0, 12, dmpc.TeamOptions(solver="daqp"), hooks=[a], progress=False)
    dmpc.simulate(mpc, topo, dsets.DI_X0, 12, strategy="batched", hooks=[b], progress=False)
    ra, rb = a.recording("a"), b.recording("b")
    for key in ("q", "l", "u", "x", "u_prev", "reference"):
        _assert_same(getattr(ra, key), getattr(rb, key), rtol=1e-9, atol=1e-9)


@pytest.mark.slow
def test_packaged_quick_sets_equal_a_fresh_recording_by_the_loop():
    """The committed quick recordings cannot rot: re-recording them through dmpc.simulate gives the same files."""
    jobs = dsets.jobs(quick=True)
    assert sorted(j.name for j in jobs) == sorted(p.stem for p in QUICK_SETS.glob("*.npz"))
    for job in jobs:
        stored = load(QUICK_SETS / f"{job.name}.npz")
        fresh = job.run()
        assert stored.meta["spec_digest"] == dsets._digest(job.spec), f"{job.name}: definition changed, re-record"
        assert (stored.kind, stored.family, stored.Hp, stored.Hu, stored.description) == \
            (fresh.kind, fresh.family, fresh.Hp, fresh.Hu, fresh.description)  # fmt: skip
        for key in ("P", "C", "q", "l", "u", "x", "u_prev", "reference"):
            _assert_same(getattr(stored, key), getattr(fresh, key), rtol=1e-9, atol=1e-10)
        for key in ("step", "agent", "row_labels", "status"):
            np.testing.assert_array_equal(getattr(stored, key), getattr(fresh, key))
        assert (stored.sparse is None) == (fresh.sparse is None)
        if stored.sparse is not None:
            for key in ("q", "l", "u"):
                _assert_same(getattr(stored.sparse, key), getattr(fresh.sparse, key), rtol=1e-9, atol=1e-10)
            assert (stored.sparse.P != fresh.sparse.P).nnz == 0 and (stored.sparse.A != fresh.sparse.A).nnz == 0
            np.testing.assert_array_equal(stored.sparse.to_condensed, fresh.sparse.to_condensed)


def test_save_load_round_trip_and_layout(tmp_path):
    rec = dsets.record_set("di-active", 5, 2, quick=True)
    path = rec.save(tmp_path / "r.npz")
    with np.load(path) as d:
        assert str(d["format"]) == FORMAT
        keys = (
            "kind name family description Hp Hu meta P C row_labels q l u step agent x u_prev reference status "
            "sparse_q sparse_to_condensed"
        ).split()
        for key in keys:
            assert key in d, key
    back = load(path)
    for key in ("P", "C", "q", "l", "u", "x", "u_prev", "reference"):
        np.testing.assert_array_equal(getattr(back, key), getattr(rec, key))
    assert back.meta["controller"] == rec.meta["controller"]
    assert (back.sparse.A != rec.sparse.A).nnz == 0
    assert back.qp(3).name == f"di-active-Hp5-Hu2-k{rec.step[3]}-a{rec.agent[3]}"
    sw = back.stepwise()
    assert sw.q.shape == (len(rec) // 4, 4, rec.nz)
    with pytest.raises(ValueError, match="every agent at every recorded step"):
        back.subset([0, 1, 2, 3, 4]).stepwise()  # step 6 holds one agent only


def test_recording_refuses_wrong_shapes_naming_the_array(tmp_path):
    rec = load(QUICK_SETS / "si-active-Hp5-Hu2.npz")
    with pytest.raises(ValueError, match=r"^l must have shape"):
        Recording(**{**rec.__dict__, "l": rec.l[:, :1]})
    with pytest.raises(ValueError, match="kind must be one of"):
        Recording(**{**rec.__dict__, "kind": "other"})
    bad = tmp_path / "bad.npz"
    np.savez(bad, P=np.eye(1))
    with pytest.raises(ValueError, match="not a QP recording"):
        load(bad)


def test_capture_errors():
    with pytest.raises(ParameterError, match="recorded nothing"):
        QPCapture().recording("x")
    with pytest.raises(ParameterError, match="stride"):
        QPCapture(stride=0)
    a, b = _di_active(5, 2), _di_active(5, 2)
    rec = QPCapture()
    with pytest.raises(ParameterError, match="sharing one CondensedMPC"):
        dmpc.simulate([a, a, b, b], dsets.thesis_topology(), dsets.DI_X0, 2, dmpc.TeamOptions(solver="daqp"),
                      hooks=[rec], progress=False)  # fmt: skip


def test_record_all_skips_up_to_date_files(tmp_path, monkeypatch):
    job = dsets.Job("si-active-Hp5-Hu2", dsets.SETS["si-active"].spec(5, 2, True),
                    lambda: dsets.record_set("si-active", 5, 2, quick=True))  # fmt: skip
    monkeypatch.setattr(dsets, "jobs", lambda quick=False: [job])
    lines: list[str] = []
    (path,) = dsets.record_all(tmp_path, quick=True, log=lines.append)
    assert "QPs" in lines[-1]
    stamp = path.stat().st_mtime_ns
    dsets.record_all(tmp_path, quick=True, log=lines.append)
    assert lines[-1].endswith("up to date") and path.stat().st_mtime_ns == stamp
    dsets.record_all(tmp_path, quick=True, force=True, log=lines.append)
    assert "QPs" in lines[-1]
    assert load(path).meta["code_digest"] == dsets.code_digest()


def test_neighbour_topology_spanning_tree_flag_matches_dmpc_graphs():
    rng = np.random.default_rng(4)
    for N in (2, 5, 9, 14):
        for _ in range(10):
            nb = random_neighbours(N, rng, 0, 2)
            topo = NeighbourTopology(nb)
            assert topo.spanning_tree_flags[0] == graphs.has_spanning_tree(topo.graphs[0].astype(float))
    chain = NeighbourTopology([(), (0,), (1,)])
    assert chain.union_has_spanning_tree() and chain.describe()["neighbours"] == [[], [0], [1]]


def test_team_recording_is_every_agent_every_step():
    rec = record_team(12, 3, Hp=10, Hu=5, seed=1, warmup=2)
    assert rec.kind == "team" and rec.name == "team-N12-Hp10-Hu5" and len(rec) == 36
    sw = rec.stepwise()
    assert sw.q.shape == (3, 12, rec.nz) and list(sw.steps) == [2, 3, 4]
