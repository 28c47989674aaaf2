"""The per-agent hot path (``CondensedMPC.solve`` with ``daqp``, ``osqp``, ``qpsolvers:``) against independent paths.

The fast path builds ``q, l, u`` with one product into preallocated buffers, trusts DAQP's exit flag only with a
finite ``z``, repairs OSQP's answer by a precomputed range-space solve (checked, with the null-space repair as
fallback) and gathers qpsolvers' merged bounds with precomputed index maps; each is compared here with the path it
replaces or with the native library called directly, on recorded closed-loop sequences.
"""

from __future__ import annotations

import daqp
import numpy as np
import pytest

import solvers
from dmpc import models
from dmpc.bench.overhead import controller_of
from dmpc.controllers.mpc import CondensedMPC
from dmpc.errors import DimensionError, ParameterError
from solvers.bench.sets import QUICK_SETS, load
from solvers.errors import SettingsError
from solvers.qpsolvers_backend import QpsolversBackend, merge_rows

SAME = 1e-9
RECORDINGS = ["table-N8-Hp10-Hu5", "di-degenerate-Hp20-Hu10", "si-active-Hp5-Hu2", "di-active-Hp20-Hu10"]


def _recording(name: str):
    return load(QUICK_SETS / f"{name}.npz")


@pytest.mark.parametrize("name", RECORDINGS)
def test_daqp_fast_path_equals_the_native_model(name):
    """``CondensedMPC.solve(..., "daqp")`` gives the recorded vectors and native DAQP's answer, QP by QP."""
    rec = _recording(name)
    agents = sorted(set(rec.agent.tolist()))
    ctrls = {a: controller_of(rec) for a in agents}
    native: dict[int, daqp.Model] = {}
    for j in range(len(rec)):
        i = int(rec.agent[j])
        q, lo, hi = rec.q[j], rec.l[j], rec.u[j]
        if i not in native:
            native[i] = daqp.Model()
            native[i].setup(rec.P, q, rec.C, hi, lo)
            native[i].settings = {"primal_tol": 1e-9}
        else:
            native[i].update(f=q, bupper=hi, blower=lo)
        z_nat, _, flag, _ = native[i].solve()
        plan, info = ctrls[i].solve(rec.x[j], rec.u_prev[j], rec.reference[j], solver="daqp")
        # the vectors of the one-product hot path are the recorded ones (built by step_vectors)
        np.testing.assert_allclose(info.vectors[0], q, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(info.vectors[1], lo, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(info.vectors[2], hi, rtol=1e-12, atol=1e-12)
        assert flag in (1, 2) and info.success
        assert np.max(np.abs(info.z - z_nat)) <= SAME, (name, j)
        np.testing.assert_array_equal(plan, info.z[: ctrls[i].n_w].reshape(ctrls[i].Hu, ctrls[i].m))


@pytest.mark.parametrize("name", RECORDINGS)
def test_osqp_fast_repair_equals_the_null_space_repair(name):
    """The range-space repair returns what the previous (null-space) repair returns, and is really used."""
    rec = _recording(name)
    agents = sorted(set(rec.agent.tolist()))
    fast = {a: solvers.make("osqp") for a in agents}
    slow = {a: solvers.make("osqp") for a in agents}
    rescued = 0  # steps the fast repair refused and the null-space repair verified
    for a in agents:
        fast[a].setup(rec.P, rec.C)
        slow[a].setup(rec.P, rec.C)
        slow[a]._repair = slow[a]._kkt_polish  # the previous path
        polish = fast[a]._kkt_polish

        def counted(*args, _polish=polish):
            nonlocal rescued
            out = _polish(*args)
            rescued += out[2]
            return out

        fast[a]._kkt_polish = counted
    fast_verified = 0
    for j in range(len(rec)):
        i = int(rec.agent[j])
        a, b = fast[i].solve(rec.q[j], rec.l[j], rec.u[j]), slow[i].solve(rec.q[j], rec.l[j], rec.u[j])
        assert (a.status, a.found, a.extras["verified"]) == (b.status, b.found, b.extras["verified"]), (name, j)
        if not a.found:  # both refuse the same answer (e.g. an unverified point off a bound)
            continue
        fast_verified += bool(a.extras["verified"])
        assert np.max(np.abs(a.z - b.z)) <= SAME, (name, j)
        z_ref, *_ = daqp.solve(rec.P, rec.q[j], rec.C, rec.u[j], rec.l[j], primal_tol=1e-12)
        # a verified point is exact; an unverified one (both paths agree on it) is OSQP's eps-accurate answer
        assert np.max(np.abs(a.z - z_ref)) <= (1e-8 if a.extras["verified"] else 1e-4), (name, j)
    # the fast repair decides the steps the previous repair verifies (where both fail, OSQP re-solves tighter)
    assert rescued <= len(rec) // 10
    assert fast_verified >= len(rec) // 3


def test_condensed_osqp_equals_backend_with_the_previous_repair():
    rec = _recording("table-N8-Hp10-Hu5")
    mpc = controller_of(rec)
    ref = solvers.make("osqp")
    ref.setup(mpc.P, mpc.C)
    ref._repair = ref._kkt_polish
    for j in np.flatnonzero(rec.agent == rec.agent[0]):
        _, info = mpc.solve(rec.x[j], rec.u_prev[j], rec.reference[j], solver="osqp")
        sol = ref.solve(rec.q[j], rec.l[j], rec.u[j])
        assert info.success and sol.found
        assert np.max(np.abs(info.z - sol.z)) <= SAME


def _reference_group_bounds(C, l, u):
    """The per-call merging the precomputed maps replace: ``maximum.at`` / ``minimum.at`` over the groups."""
    unique, group = merge_rows(C)
    lo, hi = np.full(unique.shape[0], -np.inf), np.full(unique.shape[0], np.inf)
    np.maximum.at(lo, group, l)
    np.minimum.at(hi, group, u)
    return lo, hi, group


def _reference_scatter(group, yg, l, u, lo, hi):
    y = np.zeros(group.size)
    for side, binding in ((yg > 0, u == hi[group]), (yg < 0, l == lo[group])):
        rows = np.flatnonzero(side[group] & binding)
        groups, first = np.unique(group[rows], return_index=True)
        y[rows[first]] = yg[groups]
    return y


@pytest.mark.parametrize("dupes", [0, 1, 3])
def test_qpsolvers_index_maps_equal_per_call_merging(dupes):
    rng = np.random.default_rng(dupes)
    base = rng.standard_normal((6, 4))
    C = np.vstack([base] + [base[[0, 2]]] * dupes)  # rows 0 and 2 repeated ``dupes`` times
    C = C[rng.permutation(C.shape[0])]
    ws = QpsolversBackend("quadprog")
    ws.setup(np.eye(4), C)
    for _ in range(20):
        l = np.round(rng.uniform(-2, 0, C.shape[0]), 1)  # rounded: ties between identical rows happen
        u = np.round(rng.uniform(0, 2, C.shape[0]), 1)
        l[rng.random(C.shape[0]) < 0.2] = -np.inf
        u[rng.random(C.shape[0]) < 0.2] = np.inf
        lo, hi, group = _reference_group_bounds(C, l, u)
        got_lo, got_hi = ws._group_bounds(l, u)
        np.testing.assert_array_equal(got_lo, lo)
        np.testing.assert_array_equal(got_hi, hi)
        yg = rng.standard_normal(lo.size) * (rng.random(lo.size) < 0.6)
        np.testing.assert_array_equal(ws._scatter_duals(yg, l, u, lo, hi), _reference_scatter(group, yg, l, u, lo, hi))


def test_qpsolvers_reuses_its_structure_and_stays_exact():
    rec = _recording("di-degenerate-Hp20-Hu10")
    ws = solvers.make("qpsolvers:quadprog")
    ws.setup(rec.P, rec.C)
    for j in range(len(rec)):
        sol = ws.solve(rec.q[j], rec.l[j], rec.u[j])
        z_ref, *_ = daqp.solve(rec.P, rec.q[j], rec.C, rec.u[j], rec.l[j], primal_tol=1e-12)
        assert sol.found and np.max(np.abs(sol.z - z_ref)) < 1e-7
    assert len(ws._cache) <= 2  # one row structure per finiteness pattern, built once


def _mpc() -> CondensedMPC:
    return CondensedMPC(models.double_integrator(0.1, 2), Hp=6, Hu=3, u_bounds=(-1, 1), du_bounds=(-0.3, 0.3))


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
@pytest.mark.parametrize(
    ("args", "error", "match"),
    [
        ((np.zeros(3), np.zeros(2), np.zeros(4)), DimensionError, r"x must have shape \(4,\)"),
        ((np.zeros((4, 1)), np.zeros(2), np.zeros(4)), DimensionError, r"x must have shape \(4,\)"),
        ((np.zeros(4), np.zeros(3), np.zeros(4)), DimensionError, r"u_prev must have shape \(2,\)"),
        ((np.zeros(4), np.zeros(2), np.zeros((5, 4))), ParameterError, r"ref must have shape \(4,\) or \(6, 4\)"),
        ((np.zeros(4), np.zeros(2), np.zeros(())), ParameterError, r"ref must have shape"),
        ((np.array([0.0, np.nan, 0, 0]), np.zeros(2), np.zeros(4)), ParameterError, "x must be finite"),
        ((np.zeros(4), np.array([np.inf, 0.0]), np.zeros(4)), ParameterError, "u_prev must be finite"),
        ((np.zeros(4), np.zeros(2), np.full((6, 4), -np.inf)), ParameterError, "ref must be finite"),
        ((np.full(4, np.inf), np.zeros(2), np.full(4, -np.inf)), ParameterError, "x must be finite"),
    ],
)  # fmt: skip
def test_hot_path_still_refuses_bad_input(solver, args, error, match):
    mpc = _mpc()
    mpc.solve(np.ones(4), np.zeros(2), np.zeros(4), solver=solver)  # the workspace exists: the hot path is live
    with pytest.raises(error, match=match):
        mpc.solve(*args, solver=solver)


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_hot_path_accepts_lists_ints_and_huge_finite_inputs_like_the_validators(solver):
    mpc = _mpc()
    x, up, ref = np.array([1.0, -2.0, 0.5, 0.0]), np.array([0.2, -0.1]), np.zeros(4)
    plan, info = mpc.solve(x, up, ref, solver=solver)
    assert info.success
    for args in ((x.tolist(), up.tolist(), ref.tolist()), (x, up, np.tile(ref, (6, 1)))):
        p, _ = mpc.solve(*args, solver=solver)
        np.testing.assert_allclose(p, plan, atol=1e-9)
    p_int, _ = mpc.solve(np.array([1, -2, 0, 0]), np.array([0, 0]), np.array([0, 0, 0, 0]), solver=solver)
    p_flt, _ = mpc.solve(np.array([1.0, -2.0, 0, 0]), np.zeros(2), np.zeros(4), solver=solver)
    np.testing.assert_allclose(p_int, p_flt, atol=1e-9)
    # finite inputs whose squares overflow leave the finiteness test to the validators, which refuse them: beyond
    # dmpc.validation.MAX_MAGNITUDE (1e150) the NaN policy counts a value as non-finite; just below it they are solved
    big = np.array([1e308, 1e308, 0.0, 0.0])
    with np.errstate(over="ignore"), pytest.raises(ParameterError, match=r"x must be at most 1e\+150 in magnitude"):
        mpc.solve(big, np.zeros(2), big, solver=solver)
    near = np.array([1e149, -1e149, 0.0, 0.0])
    _, info_near = mpc.solve(near, np.zeros(2), near, solver=solver)
    assert info_near.vectors[0].shape == (mpc.nz,) and np.isfinite(info_near.vectors[0]).all()


def test_hot_path_results_do_not_alias_between_calls():
    mpc = _mpc()
    _, first = mpc.solve(np.array([1.0, 0, 0, 0]), np.zeros(2), np.zeros(4), solver="daqp")
    kept = [v.copy() for v in first.vectors] + [first.z.copy()]
    mpc.solve(np.array([-3.0, 1, 0, 0]), np.array([0.5, 0.5]), np.ones(4), solver="daqp")
    for a, b in zip([*first.vectors, first.z], kept):
        np.testing.assert_array_equal(a, b)


def test_daqp_solved_flag_with_non_finite_z_is_a_failure():
    """DAQP reports exit flag 1 with a NaN ``z`` for a NaN ``q``: never a success, on the hot path or the first call."""
    ws = solvers.make("daqp")
    ws.setup(np.eye(2), np.eye(2))
    assert ws.solve(np.zeros(2), -np.ones(2), np.ones(2)).found
    for _ in range(2):  # warm (hot path), then again after the failure
        sol = ws.solve(np.array([np.nan, 0.0]), -np.ones(2), np.ones(2))
        assert not sol.found and sol.status == "failed"
    fresh = solvers.make("daqp")
    fresh.setup(np.eye(2), np.eye(2))
    assert not fresh.solve(np.array([np.nan, 0.0]), -np.ones(2), np.ones(2)).found
    assert ws.solve(np.array([0.5, 0.0]), -np.ones(2), np.ones(2)).found


@pytest.mark.parametrize(("solver", "settings"), [("daqp", {"primal_tol": -1.0}), ("osqp", {"eps_abs": "x"}),
                                                  ("daqp", {"no_such_setting": 1})])  # fmt: skip
def test_invalid_settings_are_refused_before_any_solve(solver, settings):
    with pytest.raises(SettingsError):
        _mpc().workspace(solver, **settings)


@pytest.mark.parametrize("position", [0, 1, 2])
def test_daqp_finite_z_is_a_success_however_large_and_a_nan_anywhere_is_not(position):
    """The hot path reads ``z`` as finite by ``hypot`` (no overflow): a solution near 1e200 (whose square overflows)
    is a success, warm and cold; a NaN ``q`` entry at any position (DAQP's flag 1 with a NaN ``z``) is not."""
    ws = solvers.make("daqp")
    ws.setup(np.eye(3), np.eye(3))
    wide = np.full(3, 1e300)
    for _ in range(2):  # cold (the first call), then warm (the hot path)
        q = np.zeros(3)
        q[position] = -1e200
        sol = ws.solve(q, -wide, wide)
        assert sol.found and sol.status == "solved" and sol.z[position] == 1e200
    bad = np.zeros(3)
    bad[position] = np.nan
    sol = ws.solve(bad, -wide, wide)
    assert not sol.found and sol.status == "failed" and np.isnan(sol.z).all()
