"""The compiled QP passes of the team RTI step (:mod:`dmpc.controllers.nmpc.team_qp`) against numpy.

References: the condensed QP written out with dense matrices built here (``W_u = R + D' S D``, the difference
matrix ``D``, the input boxes and rate rows), and the team step with the compiled passes switched off (the
batched numpy products), which must give the same steps to rounding.
"""

from __future__ import annotations

import numpy as np
import pytest

from dmpc.controllers.nmpc import team_qp

pytest.importorskip("casadi")

from dmpc import UnicycleNMPC
from dmpc.controllers.nmpc.team_rti import TeamRTI


def _dense(Hp: int, rate: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(W_u, D, rate_rows)`` of horizon ``Hp``: R = diag(1, 2), S = diag(3, 0.5) per stage; ``rate`` (2,) bool."""
    nU = 2 * Hp
    D = np.zeros((nU, nU))
    for j in range(nU):
        D[j, j] = 1.0
        if j >= 2:
            D[j, j - 2] = -1.0
    R = np.kron(np.eye(Hp), np.diag([1.0, 2.0]))
    S = np.kron(np.eye(Hp), np.diag([3.0, 0.5]))
    rows = np.flatnonzero(np.tile(rate, Hp))
    return R + D.T @ S @ D, D, rows


def _data(rng: np.random.Generator, k: int, Hp: int) -> dict[str, np.ndarray]:
    nU, nx = 2 * Hp, 3 * Hp
    Gt = rng.standard_normal((k, nU + 1, nx))
    for r in range(nU):  # causal: input r moves the states from its stage on
        Gt[:, r, : 3 * (r // 2)] = 0.0
    return dict(Gt=Gt, Xb=rng.standard_normal((k, Hp + 1, 3)), w=rng.uniform(0.0, 3.0, (k, nx)),
                b=rng.standard_normal((k, nx)), Ub=rng.standard_normal((k, nU)), up=rng.standard_normal((k, 2)),
                fu0=rng.standard_normal((k, nU)))  # fmt: skip


@pytest.mark.parametrize(("k", "Hp", "rate"), [(1, 1, (True, True)), (3, 2, (True, False)), (7, 5, (False, True)),
                                               (5, 20, (True, True)), (2, 3, (False, False)), (0, 4, (True, True))])  # fmt: skip
def test_qp_vectors_equal_the_dense_condensed_qp(k: int, Hp: int, rate: tuple[bool, bool]) -> None:
    rng = np.random.default_rng(k + 10 * Hp)
    d = _data(rng, k, Hp)
    Wu, D, rows = _dense(Hp, np.array(rate))
    nU, nx, nr = 2 * Hp, 3 * Hp, rows.size
    u_lo, u_hi = rng.uniform(-2, -1, nU), rng.uniform(1, 2, nU)
    du_lo, du_hi = rng.uniform(-1, 0, nr), rng.uniform(0, 1, nr)
    X, a, f = np.empty((k, nU + 1, nx)), np.empty((k, nx)), np.empty((k, nU))
    lo, hi = np.empty((k, nU + nr)), np.empty((k, nU + nr))
    team_qp.qp_vectors(d["Gt"], d["Xb"], d["w"], d["b"], d["Ub"], d["up"], d["fu0"], *team_qp.csr(Wu.T),
                       *team_qp.csr(D[rows]), rows, u_lo, u_hi, du_lo, du_hi, X, a, f, lo, hi)  # fmt: skip
    for i in range(k):  # member by member, dense
        G = d["Gt"][i, :nU].T  # (3 Hp, nU)
        c = d["Gt"][i, nU]
        ai = d["Xb"][i, 1:].reshape(-1) + c
        np.testing.assert_allclose(a[i], ai, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(X[i], d["Gt"][i] * np.sqrt(2.0 * d["w"][i]))
        W = np.diag(d["w"][i])
        np.testing.assert_allclose(X[i, :nU] @ X[i, :nU].T, 2.0 * G.T @ W @ G, rtol=1e-12, atol=1e-12)
        fi = 2.0 * (G.T @ (W @ ai - d["b"][i]) + Wu.T @ d["Ub"][i]) + d["fu0"][i]
        np.testing.assert_allclose(f[i], fi, rtol=1e-13, atol=1e-12)
        prev = np.zeros(nU)
        prev[:2] = d["up"][i]
        du = (D @ d["Ub"][i] - prev)[rows]  # the rates of the linearisation inputs
        np.testing.assert_allclose(lo[i], np.concatenate([u_lo - d["Ub"][i], du_lo - du]), rtol=0, atol=1e-14)
        np.testing.assert_allclose(hi[i], np.concatenate([u_hi - d["Ub"][i], du_hi - du]), rtol=0, atol=1e-14)


@pytest.mark.parametrize("n", [1, 2, 6, 40])
def test_add_pattern_adds_the_dense_matrix(n: int) -> None:
    rng = np.random.default_rng(n)
    P = rng.standard_normal((n, n)) * (rng.uniform(size=(n, n)) < 0.3)
    H = rng.standard_normal((4, n, n))
    want = H + P
    team_qp.add_pattern(H, *team_qp.csr(P))
    np.testing.assert_array_equal(H, want)  # one addition per entry, or none (+ 0.0): the same numbers


def test_csr_lists_every_nonzero_in_row_order() -> None:
    M = np.array([[0.0, 2.0, 0.0, -1.0], [0.0, 0.0, 0.0, 0.0], [5.0, 0.0, 0.0, 3.0]])
    p, j, x = team_qp.csr(M)
    assert p.tolist() == [0, 2, 2, 4] and j.tolist() == [1, 3, 0, 3] and x.tolist() == [2.0, -1.0, 5.0, 3.0]
    assert p.dtype == np.int64 and j.dtype == np.int64


@pytest.mark.parametrize(("k", "Hp", "picked"), [(1, 1, [0]), (5, 3, [0, 2, 4]), (6, 20, [5, 1]), (3, 2, [])])
def test_apply_steps_equals_the_numpy_update(k: int, Hp: int, picked: list[int]) -> None:
    rng = np.random.default_rng(k * Hp)
    nU, nx = 2 * Hp, 3 * Hp
    Gt = rng.standard_normal((k, nU + 1, nx))
    a, x0 = rng.standard_normal((k, nx)), rng.standard_normal((k, 3))
    Ub, z = rng.uniform(-1, 1, (k, Hp, 2)), rng.uniform(-1, 1, (k, nU))
    lower, upper = np.array([-0.8, -2.0]), np.array([0.8, 0.5])
    n = k + 2
    to = np.arange(n)[::-1][: len(picked)].copy()  # rows of the outputs, in another order
    fs = np.array(picked, dtype=np.int64)
    Xl, Un, norm = np.full((n, Hp + 1, 3), 7.0), np.full((n, Hp, 2), 7.0), np.full(n, 7.0)
    team_qp.apply_steps(Gt, a, x0, Ub, z, fs, to, lower, upper, Xl, Un, norm)
    untouched = np.setdiff1d(np.arange(n), to)
    assert (Xl[untouched] == 7.0).all() and (Un[untouched] == 7.0).all() and (norm[untouched] == 7.0).all()
    for i, o in zip(fs.tolist(), to.tolist()):
        np.testing.assert_array_equal(Xl[o, 0], x0[i])
        np.testing.assert_allclose(Xl[o, 1:].reshape(-1), a[i] + Gt[i, :nU].T @ z[i], rtol=1e-13, atol=1e-13)
        np.testing.assert_array_equal(Un[o], np.clip(Ub[i] + z[i].reshape(Hp, 2), lower, upper))
        assert norm[o] == np.abs(z[i]).max()


@pytest.mark.parametrize("shooting", ["multiple", "single"])
def test_the_team_step_equals_its_numpy_form(shooting: str, monkeypatch) -> None:
    """The team step with the compiled passes and with the batched numpy products: the same steps to rounding."""
    c = UnicycleNMPC(T=0.1, Hp=8, dv_bounds=0.1, domega_bounds=0.4, consistency=2.0, method="rti", shooting=shooting)
    rng = np.random.default_rng(3)
    N = 9
    x = np.column_stack([rng.uniform(-1, 1, (N, 2)), rng.uniform(-0.5, 0.5, N)])
    ref = x[:, None, :] + np.cumsum(np.full((8, 1), 0.05), axis=0) * np.array([[1.0, 0.4, 0.1]])
    up = rng.uniform(-0.05, 0.05, (N, 2))
    own = ref[:, :, :2] + 0.01
    runs = []
    for compiled in (True, False):
        monkeypatch.setattr(team_qp, "AVAILABLE", compiled)
        team = TeamRTI(c)
        first = team.solve(x, ref, u_prev=up, own_plan=own, consistency=np.full(N, 2.0), keys=range(N))
        warm = [_solution(first, i) if ok else None for i, ok in enumerate(first.success)]
        second = team.solve(x + 0.01, ref, u_prev=up, own_plan=own, consistency=np.full(N, 2.0), warm_start=warm,
                            keys=range(N))  # fmt: skip
        runs.append((first, second))
    for got, want in zip(runs[0], runs[1]):
        assert got.status == want.status and got.success.all()
        np.testing.assert_array_equal(got.steps, want.steps)
        np.testing.assert_allclose(got.U, want.U, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.X, want.X, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.cost, want.cost, rtol=1e-12)


def _solution(step, i: int):  # type: ignore[no-untyped-def]
    from dmpc.controllers.nmpc.controller import NMPCSolution

    return NMPCSolution(step.X[i], step.U[i], np.zeros((step.U.shape[1], 0)))


def _brute_cost(X, U, ref, ur, up, own, cw, Q, Qf, R, S) -> float:  # type: ignore[no-untyped-def]
    """The NLP cost of one point written out stage by stage (the controller's weights as matrices)."""
    Hp = U.shape[0]
    J = 0.0
    for t in range(Hp):
        e = X[1 + t] - ref[t]
        J += e @ (Qf if t == Hp - 1 else Q) @ e
        du = U[t] - ur[t]
        J += du @ R @ du
        d = U[t] - (U[t - 1] if t > 0 else up)
        J += d @ S @ d
        if t < Hp - 1:
            p = X[1 + t, :2] - own[t]
            J += cw * (p @ p)
    return float(J)


@pytest.mark.parametrize("Hp", [2, 3, 7])
def test_model_costs_equal_the_cost_written_out(Hp: int) -> None:
    c = UnicycleNMPC(T=0.1, Hp=Hp, dv_bounds=0.1, domega_bounds=0.4, consistency=2.0, method="rti")
    team = TeamRTI(c)
    rng = np.random.default_rng(Hp)
    n, k = 6, 4
    ref, ur, up = rng.standard_normal((n, Hp, 3)), rng.standard_normal((n, Hp, 2)), rng.standard_normal((n, 2))
    own, cw = rng.standard_normal((n, Hp, 2)), rng.uniform(0, 3, n)
    X, U = rng.standard_normal((k, Hp + 1, 3)), rng.standard_normal((k, Hp, 2))
    rows = np.array([5, 0, 3, 3], dtype=np.int64)
    J = np.empty(k)
    team_qp.model_costs(X, U, ref, ur, up, own, cw, rows, team.rti._wd, team.rti._rd, team.rti._sd, J)
    s = c.settings
    for e, i in enumerate(rows.tolist()):
        want = _brute_cost(X[e], U[e], ref[i], ur[i], up[i], own[i], cw[i], s.Q, s.Qf, s.R, s.S)
        assert J[e] == pytest.approx(want, rel=1e-13, abs=1e-13)
    numpy_form = team._cost(X, U, ref[rows], ur[rows], up[rows], own[rows], cw[rows])
    np.testing.assert_allclose(J, numpy_form, rtol=1e-13)


@pytest.mark.parametrize("rates", [True, False])
def test_feasible_inputs_equal_the_per_agent_check(rates: bool) -> None:
    kw = dict(dv_bounds=0.1, domega_bounds=0.4) if rates else {}
    c = UnicycleNMPC(T=0.1, Hp=5, v_bounds=0.8, omega_bounds=2.0, method="rti", **kw)
    team = TeamRTI(c)
    rng = np.random.default_rng(7)
    k = 400
    up = rng.uniform(-0.9, 0.9, (k, 2))
    U = up[:, None, :] + np.cumsum(rng.uniform(-0.12, 0.12, (k, 5, 2)) * [1.0, 4.0], axis=1)
    U[::7, 2, 0] = 0.8 + 1e-9 * rng.uniform(0.5, 1.5, U[::7].shape[0])  # at the bound, within or beyond the tolerance
    U[5, 3, 1] = np.nan
    U[6, 4, 0] = np.inf
    want = team.rti.feasible(U, up)  # the per-agent RTI's check
    ok = np.empty(k, dtype=bool)
    team_qp.feasible_inputs(U, up, np.arange(k, dtype=np.int64), *team._u_bounds, *team._du_bounds,
                            team.rti._n_rate > 0, 1e-9, ok)  # fmt: skip
    np.testing.assert_array_equal(ok, want)
    assert 0 < ok.sum() < k  # both outcomes occur


def test_compiled_references_are_numpys_to_the_bit(monkeypatch) -> None:
    """The team's references from the inboxes of a real run (ring, leader, formation offsets): the compiled sums
    and headings give numpy's numbers exactly (the same operations, in the same order)."""
    import dmpc
    from dmpc import graphs
    from dmpc.scenarios.nmpc_unicycle import line_circle_pose
    from dmpc.strategies import Batched

    seen = []
    real = TeamRTI.decide

    def spy(self, agents, inboxes):  # type: ignore[no-untyped-def]
        seen.append((self, list(agents), list(inboxes), np.array([a.x for a in agents])))
        return real(self, agents, inboxes)

    monkeypatch.setattr(TeamRTI, "decide", spy)
    N = 12
    offsets = np.array([(-0.8 * (i // 4), 0.8 * (i % 4 - 1.5)) for i in range(N)])
    rng = np.random.default_rng(2)
    x0 = np.column_stack([offsets - 0.5 + rng.uniform(-0.1, 0.1, (N, 2)), rng.uniform(-3.0, 3.0, N)])
    c = UnicycleNMPC(T=0.1, Hp=6, v_bounds=0.8, omega_bounds=2.0, dv_bounds=0.1, domega_bounds=0.4, method="rti",
                     consistency=2.0)  # fmt: skip
    pinning = np.where(np.arange(N) % 3 == 0, 1.0, 0.0)
    options = dmpc.TeamOptions(leader=line_circle_pose(10.0), pinning=pinning, offsets=offsets)
    dmpc.simulate(c, graphs.ring(N), x0, 4, options, strategy=Batched(), progress=False)
    assert len(seen) == 4
    for team, agents, inboxes, x in seen:
        got = team._references(agents, inboxes, x)
        monkeypatch.setattr(team_qp, "AVAILABLE", False)
        want = team._references(agents, inboxes, x)
        monkeypatch.setattr(team_qp, "AVAILABLE", True)
        assert got.tobytes() == want.tobytes()
        assert np.isfinite(got).all()
