"""Tests of the real-time iteration mode of the unicycle NMPC (``UnicycleNMPC(method="rti")``).

References: the IPOPT mode of the same controller (the NLP solved to
convergence), and an independent sparse formulation of the linearised QP
(finite-difference Jacobians of the numpy RK4 step, states kept as variables,
solved by OSQP at tight tolerances).
"""

from __future__ import annotations

import numpy as np
import pytest

import dmpc
from dmpc.errors import ParameterError
from dmpc.plants import kinematics as uni

ca = pytest.importorskip("casadi")
pytest.importorskip("daqp")

from dmpc import UnicycleNMPC  # noqa: E402
from dmpc.controllers.nmpc import rti  # noqa: E402
from dmpc.controllers.nmpc.controller import NMPCSolution  # noqa: E402
from dmpc.controllers.nmpc.team import input_reference  # noqa: E402
from dmpc.scenarios.nmpc_unicycle import FORMATION_OFFSETS, FORMATION_X0, formation_graph, line_circle_pose  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::dmpc.errors.NoSpanningTreeWarning")

#: Settings of the tracking problem (the scenarios' rate bounds).
KW = dict(T=0.1, dv_bounds=0.1, domega_bounds=0.4)


# ----------------------------------------------------------------------------- construction
def test_unknown_method_is_refused_by_name() -> None:
    with pytest.raises(ParameterError, match="'sqp'"):
        UnicycleNMPC(Hp=5, method="sqp")


def test_describe_carries_the_method_and_ipopt_stays_default() -> None:
    assert UnicycleNMPC(Hp=5).settings.method == "ipopt"
    assert UnicycleNMPC(Hp=5, method="rti").describe()["method"] == "rti"
    # The runtime rebuilds every agent's controller from its description: the method survives the trip.
    from dmpc.controllers import build

    assert build(UnicycleNMPC(Hp=5, method="rti").describe()).settings.method == "rti"
    assert build(UnicycleNMPC(Hp=5).describe()).settings.method == "ipopt"


def test_compiled_and_interpreted_linearisations_agree(tmp_path, monkeypatch) -> None:
    s = UnicycleNMPC(Hp=6, collision_radius=0.5, max_neighbors=2).settings
    plain = rti.RTISolver(s, 2, compile=False)
    assert not plain.compiled
    built = rti.RTISolver(s, 2, compile=True, cache=tmp_path)
    if not built.compiled:  # pragma: no cover - depends on the machine
        pytest.skip("no working C compiler")
    assert len(list(tmp_path.glob("dmpc_rti_lin*.so"))) == 1
    rng = np.random.default_rng(1)
    args = (rng.uniform(-2, 2, (plain.n_in, 6)), rng.uniform(-1, 1, 3))
    for got, want in zip(built.linearize(*args), plain.linearize(*args), strict=True):
        assert np.allclose(got.full(), want.full(), rtol=0, atol=1e-12)
    # The condensing block of the function against a numpy recursion on its own mapped stage outputs.
    lin = plain.mapped(args[0]).full()
    G = np.zeros((3, 13))
    G[:, -1] = args[1]
    for k in range(6):
        A, B = lin[3:12, k].reshape(3, 3), lin[12:18, k].reshape(3, 2)
        G = A @ G
        G[:, 2 * k : 2 * k + 2] += B
        G[:, -1] += lin[0:3, k] - args[0][5:8, k]
        assert np.allclose(plain.linearize(*args)[1].full()[3 * k : 3 * k + 3], G, atol=1e-12)
    again = rti.RTISolver(s, 2, compile=True, cache=tmp_path)  # cache hit: nothing new compiled
    assert again.compiled and len(list(tmp_path.glob("dmpc_rti_lin*.so"))) == 1
    # No compiler on the path: the interpreted function is used.
    monkeypatch.setattr(rti.shutil, "which", lambda name: None)
    assert rti.compile_function(plain.interpreted, tmp_path / "other") is None
    assert not rti.RTISolver(s, 2, compile=True, cache=tmp_path / "other").compiled


def test_scalar_rk4_of_the_shift_equals_the_array_rk4() -> None:
    rng = np.random.default_rng(4)
    for substeps in (1, 3):
        for _ in range(20):
            x, u = rng.uniform(-3, 3, 3), rng.uniform([-0.8, -2.0], [0.8, 2.0])
            assert np.allclose(rti.rk4_pose(x, u, 0.1, substeps), uni.rk4_step(x, u, 0.1, substeps), rtol=0, atol=1e-14)


# ----------------------------------------------------------------------------- one problem
def _problem(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    Hp = 12
    x = np.array([0.1, -0.2, 0.3])
    ref = np.column_stack([0.3 + 0.06 * np.arange(1, Hp + 1), 0.2 + 0.01 * np.arange(1, Hp + 1), np.full(Hp, 0.1)])
    nb = np.stack([np.tile([0.6, 0.25], (Hp, 1)), rng.uniform(1.5, 2.0, (Hp, 2))])  # one on the path, one far
    return dict(Hp=Hp, x=x, ref=ref, nb=nb, u_prev=np.array([0.2, 0.1]))


def _ctrl(method: str, Hp: int, **kw) -> UnicycleNMPC:
    return UnicycleNMPC(Hp=Hp, collision_radius=0.4, max_neighbors=3, method=method, **KW, **kw)


def test_iterated_rti_converges_to_the_ipopt_solution() -> None:
    pb = _problem()
    ip = _ctrl("ipopt", pb["Hp"], solver_options={"tol": 1e-10})
    U_ip, i_ip = ip.solve(pb["x"], pb["ref"], u_prev=pb["u_prev"], neighbors=pb["nb"])
    assert i_ip.success and i_ip.max_slack < 1e-6
    c = _ctrl("rti", pb["Hp"], solver_options={"dmpc.step_tol": 1e-9})
    U, info = c.solve(pb["x"], pb["ref"], u_prev=pb["u_prev"], neighbors=pb["nb"])  # cold: iterated
    assert info.status == "rti_solved" and info.iterations > 1 and info.details["step_norm"] < 1e-9
    assert np.allclose(U, U_ip, atol=1e-5)
    # IPOPT's slacks end at -1e-8 (interior point), worth -1e3 * 36 * 1e-8 in the cost.
    assert info.cost == pytest.approx(i_ip.cost, rel=1e-5)
    # The obstacle at (0.6, 0.25) binds the avoidance constraint at the optimum (d_min + margin = 0.45 m).
    d = np.linalg.norm(info.predicted[1:, :2] - pb["nb"][0], axis=1)
    assert d.min() == pytest.approx(0.45, abs=1e-4)


def test_one_rti_step_from_the_ipopt_optimum_stays_there() -> None:
    pb = _problem(1)
    ip = _ctrl("ipopt", pb["Hp"], consistency=2.0, solver_options={"tol": 1e-10})
    own = pb["ref"][:, :2] + 0.05
    kw = dict(u_prev=pb["u_prev"], neighbors=pb["nb"], own_plan=own, consistency=2.0)
    U_ip, i_ip = ip.solve(pb["x"], pb["ref"], **kw)
    assert i_ip.success
    c = _ctrl("rti", pb["Hp"], consistency=2.0)
    sol = i_ip.solution
    U, info = c.solve(pb["x"], pb["ref"], warm_start=NMPCSolution(sol.X, sol.U, sol.slack), **kw)
    assert info.success and info.iterations == 1
    assert info.details["step_norm"] < 1e-6
    assert np.allclose(U, U_ip, atol=1e-6)
    assert np.allclose(info.predicted, sol.X, atol=1e-6)


def _fd_jacobians(x: np.ndarray, u: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Central finite differences of the numpy RK4 step (independent of CasADi)."""
    h = 1e-6
    A = np.column_stack([(uni.rk4_step(x + h * e, u, T) - uni.rk4_step(x - h * e, u, T)) / (2 * h) for e in np.eye(3)])
    B = np.column_stack([(uni.rk4_step(x, u + h * e, T) - uni.rk4_step(x, u - h * e, T)) / (2 * h) for e in np.eye(2)])
    return A, B


def _sparse_qp(c: UnicycleNMPC, pb: dict, Xb: np.ndarray, Ub: np.ndarray, own: np.ndarray, cw: float) -> np.ndarray:
    """The linearised problem in the variables ``(X_1..X_Hp, U, s)``, solved by OSQP; returns ``U`` (Hp, 2)."""
    import osqp
    from scipy import sparse

    s, Hp, T = c.settings, pb["Hp"], c.T
    nb = pb["nb"]
    na = nb.shape[0]
    nx, nu, ns = 3 * Hp, 2 * Hp, na * Hp
    n = nx + nu + ns
    ix = lambda k: slice(3 * (k - 1), 3 * k)  # noqa: E731  X_k, k = 1..Hp
    iu = lambda k: slice(nx + 2 * k, nx + 2 * k + 2)  # noqa: E731
    P = np.zeros((n, n))
    q = np.zeros(n)

    def square(L: np.ndarray, t: np.ndarray, W: np.ndarray) -> None:  # (L w - t)' W (L w - t)
        P[:] += 2 * L.T @ W @ L
        q[:] += -2 * L.T @ W @ t

    for k in range(1, Hp + 1):
        L = np.zeros((3, n))
        L[:, ix(k)] = np.eye(3)
        square(L, pb["ref"][k - 1], s.Qf if k == Hp else s.Q)
        if k < Hp:
            square(L[:2], own[k - 1], cw * np.eye(2))
    for k in range(Hp):
        L = np.zeros((2, n))
        L[:, iu(k)] = np.eye(2)
        ur = np.zeros(2)
        square(L, ur, s.R)
        Ld = L.copy()
        if k > 0:
            Ld[:, iu(k - 1)] -= np.eye(2)
        square(Ld, pb["u_prev"] if k == 0 else np.zeros(2), s.S)
    P[nx + nu :, nx + nu :] += 2 * 0.1 * s.slack_weight * np.eye(ns)
    q[nx + nu :] += s.slack_weight
    rows, lo, hi = [], [], []
    for k in range(Hp):  # X_{k+1} = F(Xb_k, Ub_k) + A (X_k - Xb_k) + B (U_k - Ub_k), X_0 = x
        A, B = _fd_jacobians(Xb[k], Ub[k], T)
        R = np.zeros((3, n))
        R[:, ix(k + 1)] = np.eye(3)
        R[:, iu(k)] = -B
        rhs = uni.rk4_step(Xb[k], Ub[k], T) - A @ Xb[k] - B @ Ub[k]
        if k == 0:
            rhs = rhs + A @ pb["x"]
        else:
            R[:, ix(k)] = -A
        rows.append(R)
        lo.append(rhs)
        hi.append(rhs)
    for k in range(Hp):
        R = np.zeros((2, n))
        R[:, iu(k)] = np.eye(2)
        rows.append(R)
        lo.append(s.u_lower)
        hi.append(s.u_upper)
        Rd = R.copy()
        if k > 0:
            Rd[:, iu(k - 1)] = -np.eye(2)
        rows.append(Rd)
        lo.append(s.du_lower + (pb["u_prev"] if k == 0 else 0))
        hi.append(s.du_upper + (pb["u_prev"] if k == 0 else 0))
    d2 = (s.collision_radius + s.collision_margin) ** 2
    for k in range(Hp):
        for j in range(na):
            pbar, qq = Xb[k + 1, :2], nb[j, k]
            R = np.zeros((1, n))
            R[0, ix(k + 1).start : ix(k + 1).start + 2] = 2 * (pbar - qq)
            R[0, nx + nu + k * na + j] = 1.0
            rows.append(R)
            lo.append([-(np.sum((pbar - qq) ** 2) - d2) + 2 * (pbar - qq) @ pbar])
            hi.append([np.inf])
    R = np.zeros((ns, n))
    R[:, nx + nu :] = np.eye(ns)
    rows.append(R)
    lo.append(np.zeros(ns))
    hi.append(np.full(ns, np.inf))
    solver = osqp.OSQP()
    solver.setup(sparse.csc_matrix(np.triu(P)), q, sparse.csc_matrix(np.vstack(rows)), np.concatenate(lo),
                 np.concatenate(hi), eps_abs=1e-11, eps_rel=1e-11, max_iter=200000, polishing=True, verbose=False)  # fmt: skip
    res = solver.solve()
    assert res.info.status in ("solved", "solved inaccurate") and res.info.status_polish == 1, res.info.status
    return res.x[nx : nx + nu].reshape(Hp, 2)


def test_condensed_qp_equals_an_independent_sparse_formulation() -> None:
    pb = _problem(2)
    c = _ctrl("rti", pb["Hp"])
    rng = np.random.default_rng(3)
    # A linearisation point off the dynamics (non-zero defects) and away from the measured pose.
    Ub = np.clip(np.column_stack([rng.uniform(0.1, 0.5, pb["Hp"]), rng.uniform(-0.5, 0.5, pb["Hp"])]),
                 c.settings.u_lower, c.settings.u_upper)  # fmt: skip
    Xb = np.vstack([pb["x"] + [0.02, -0.01, 0.05], uni.rollout(pb["x"], Ub, c.T) + rng.normal(0, 0.02, (pb["Hp"], 3))])
    own = pb["ref"][:, :2] - 0.03
    guess = NMPCSolution(Xb, Ub, np.zeros((pb["Hp"], 3)))
    p, _ = c._parameters(pb["x"], pb["ref"], pb["u_prev"], None, pb["nb"], own, 3.0)
    step = c._rti.gauss_newton_step(p, guess)  # one QP from the guess (what every iteration builds on)
    assert step.ok[0] and step.status == ["rti_solved"]
    U = step.U[0]
    U_ref = _sparse_qp(c, pb, Xb, Ub, own, 3.0)
    assert np.abs(U - U_ref).max() < 1e-6
    # The speed-rate bound is active (the test exercises the general rows of the QP).
    du = np.diff(np.vstack([pb["u_prev"], U]), axis=0)
    assert np.abs(du[:, 0]).max() == pytest.approx(0.1, abs=1e-9)


def test_infeasible_qp_is_a_failed_solve() -> None:
    # v(k-1) = 1.2 > v_max + dv_max: no admissible first input.  RTI's QP is infeasible, the IPOPT fallback
    # fails too, and the status says both.
    c = UnicycleNMPC(Hp=8, v_bounds=0.8, dv_bounds=0.1, method="rti")
    _, info = c.solve([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], u_prev=[1.2, 0.0])
    assert not info.success and info.status == "rti_fallback_ipopt_failed"
    assert info.details["rti_status"] == "rti_qp_infeasible" and info.details["fallback"] == "ipopt"
    assert np.isnan(info.cost)
    # Without the fallback: the QP's own status.
    c = UnicycleNMPC(Hp=8, v_bounds=0.8, dv_bounds=0.1, method="rti", solver_options={"dmpc.fallback": "none"})
    _, info = c.solve([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], u_prev=[1.2, 0.0])
    assert not info.success and info.status == "rti_qp_infeasible" and np.isnan(info.cost)


def test_nonfinite_warm_start_is_a_failed_rti_solve() -> None:
    bad = NMPCSolution(np.full((9, 3), np.nan), np.zeros((8, 2)), np.zeros((8, 0)))
    c = UnicycleNMPC(Hp=8, method="rti", solver_options={"dmpc.fallback": "none"})
    _, info = c.solve([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], warm_start=bad)
    assert not info.success and info.status == "rti_nonfinite"
    # With the default fallback, IPOPT solves from a cold start and the status says so.
    c = UnicycleNMPC(Hp=8, method="rti")
    U, info = c.solve([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], warm_start=bad)
    assert info.success and info.status == "rti_fallback_ipopt" and info.details["rti_status"] == "rti_nonfinite"
    assert np.isfinite(U).all() and np.isfinite(info.cost)


# ----------------------------------------------------------------------------- closed loop
REF = line_circle_pose(25.0)


def _track(method: str, steps: int, jump: tuple[int, np.ndarray] | None = None, shooting: str = "multiple") -> dict:
    """One robot on the line-plus-circle path from (-2, -2, 0): the loop of the team (shift, feedforward)."""
    c = UnicycleNMPC(Hp=20, method=method, shooting=shooting, **KW)
    ref_all = np.array([REF(k * c.T) for k in range(steps + c.Hp + 1)])
    x, up, sol = np.array([-2.0, -2.0, 0.0]), np.zeros(2), None
    xs, us, ok, norms = [x], [], [], []
    for k in range(steps):
        if jump is not None and k == jump[0]:
            x = x + jump[1]
        r = ref_all[k + 1 : k + 1 + c.Hp].copy()
        r[:, 2] -= 2 * np.pi * np.round((r[0, 2] - x[2]) / (2 * np.pi))
        warm = c.shift(sol, x) if sol is not None else None
        U, info = c.solve(x, r, u_prev=up, u_ref=input_reference(c, x, r), warm_start=warm)
        ok.append(info.success)
        norms.append(info.details.get("first_step_norm", 0.0))
        sol = info.solution if info.success else warm
        u = U[0] if info.success else np.clip(up, c.settings.u_lower, c.settings.u_upper)
        up = u
        x = uni.exact_step(x, u, c.T)
        xs.append(x)
        us.append(u)
    X, U = np.array(xs), np.array(us)
    err = np.linalg.norm(X[:, :2] - ref_all[: steps + 1, :2], axis=1)
    return dict(x=X, u=U, ok=np.array(ok), err=err, first=np.array(norms), ctrl=c)


def _bounds_hold(run: dict) -> None:
    s = run["ctrl"].settings
    u = run["u"]
    du = np.diff(np.vstack([np.zeros(2), u]), axis=0)
    assert np.all(u >= s.u_lower - 1e-9) and np.all(u <= s.u_upper + 1e-9)
    assert np.all(du >= s.du_lower - 1e-8) and np.all(du <= s.du_upper + 1e-8)


@pytest.mark.slow
def test_rti_tracking_closed_loop_matches_ipopt() -> None:
    steps = 100
    ip = _track("ipopt", steps)
    rt = _track("rti", steps)
    assert rt["ok"].all() and ip["ok"].all()
    _bounds_hold(rt)
    gap = np.linalg.norm(rt["x"][:, :2] - ip["x"][:, :2], axis=1)
    # The start is 2.8 m from the reference: RTI's single steps lag IPOPT during the transient
    # (measured 0.13 m at most), then the two closed loops coincide.
    assert gap.max() < 0.2
    assert gap[70:].max() < 5e-3
    assert rt["err"][-1] < 1e-3 and ip["err"][-1] < 1e-3
    assert np.sum(rt["err"] ** 2) <= 1.1 * np.sum(ip["err"] ** 2)


@pytest.mark.slow
def test_rti_single_shooting_tracks() -> None:
    rt = _track("rti", 80, shooting="single")
    assert rt["ok"].all()
    _bounds_hold(rt)
    # Step 80 is in the ramp onto the circle (t = 6..7 s): measured 1.8e-3 m.
    assert rt["err"][-1] < 5e-3


@pytest.mark.slow
def test_large_pose_jump_recovers() -> None:
    # At step 60 the robot is carried 0.8 m sideways and turned by pi/2 (a large disturbance: the
    # linearisation point is the shifted plan of the old pose).  RTI keeps solving (the QP stays
    # feasible: inputs only are hard-bounded), respects the bounds and re-converges to the reference.
    jump = (60, np.array([0.0, 0.8, np.pi / 2]))
    rt = _track("rti", 120, jump)
    assert rt["ok"].all() and np.all(np.isfinite(rt["x"]))
    _bounds_hold(rt)
    assert rt["first"][60] > 0.1  # the first step after the jump is large: the linearisation point was far off
    assert rt["err"][61] > 0.5 and rt["err"][-1] < 0.05


def _formation(method: str, steps: int, radius: float | None) -> dmpc.SimulationResult:
    adj, pin = formation_graph()
    ctrl = UnicycleNMPC(Hp=20, v_bounds=0.8, omega_bounds=2.0, collision_radius=radius, max_neighbors=3,
                        consistency=5.0, method=method, **KW)  # fmt: skip
    return dmpc.simulate(ctrl, adj, np.array(FORMATION_X0), steps,
                         dmpc.TeamOptions(leader=lambda t: np.array([0.3 * t, 0, 0]), pinning=pin,
                                          offsets=np.array(FORMATION_OFFSETS)))  # fmt: skip


@pytest.mark.slow
def test_rti_formation_matches_ipopt() -> None:
    # The formation scenario without avoidance (the IPOPT reference with avoidance and restarts takes
    # minutes; its numbers are in docs/nmpc.md).  Measured: final gap 2.2e-4 m, cost +2.1%.
    ip, rt = _formation("ipopt", 100, None), _formation("rti", 100, None)
    assert not rt.fallback.any() and not ip.fallback.any()
    err_ip, err_rt = np.asarray(ip.tracking_error()), np.asarray(rt.tracking_error())
    assert err_rt[-1] < 2e-3 and err_ip[-1] < 2e-3
    assert np.abs(rt.x[-1, :, :2] - ip.x[-1, :, :2]).max() < 2e-3
    assert np.sum(err_rt**2) <= 1.1 * np.sum(err_ip**2)


@pytest.mark.slow
def test_rti_formation_with_avoidance_keeps_the_distance() -> None:
    rt = _formation("rti", 110, 0.5)
    assert not rt.fallback.any()
    assert np.min(rt.min_distance()) > 0.5  # d_min (measured 0.549 m)
    assert np.asarray(rt.tracking_error())[-1] < 0.05
