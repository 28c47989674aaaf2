"""The unicycle NMPC's statuses under attack: "success" only for a plan that is what it says it is.

For both methods (IPOPT, RTI), both transcriptions, with and without rate bounds and avoidance, from
random cold starts (far from the reference) and along random warm-started closed loops, a successful
solve returns a plan whose

- **states are its own rollout**: ``info.predicted`` within ``dmpc.defect_tol`` of the RK4 rollout of
  the returned inputs from the measured pose (recomputed here with the numpy RK4 of
  ``dmpc.plants.kinematics``, not CasADi);
- **cost is its true cost**: ``info.cost`` equals the NLP cost of that rollout with the avoidance slacks
  eliminated, recomputed here term by term from the formula of the controller's docstring;
- **inputs meet the bounds** (boxes and rates, from ``u_prev``);
- **RTI residuals are within the tolerances** (``step_norm``, ``defect``), or the status says that IPOPT
  solved it instead (``"rti_fallback_ipopt"``).

An unsuccessful solve has a NaN cost.  The fleet RTI (many agents in one call) obeys the same rule
and equals the per-agent mode.  Options IPOPT does not know are refused before the first step.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dmpc.errors import DimensionError, ParameterError, ParameterTypeError
from dmpc.plants import kinematics as uni

pytest.importorskip("casadi")
pytest.importorskip("daqp")

from dmpc import UnicycleNMPC
from dmpc.controllers.nmpc.controller import BOUND_TOL, NMPCSolution
from dmpc.controllers.nmpc.team_rti import TeamRTI

pytestmark = pytest.mark.nmpc

PROPS = settings(derandomize=True, deadline=None, max_examples=25,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])  # fmt: skip

_CACHE: dict[tuple, UnicycleNMPC] = {}


def _ctrl(**kw) -> UnicycleNMPC:
    """Controllers are built once per setting (building the NLP and the RTI functions takes ~0.5 s)."""
    key = tuple(sorted((k, str(v)) for k, v in kw.items()))
    if key not in _CACHE:
        _CACHE[key] = UnicycleNMPC(**kw)
    return _CACHE[key]


# ----------------------------------------------------------------------------- the independent check
def _true_cost(c: UnicycleNMPC, x, ref, U, u_prev, u_ref=None, neighbors=None, own=None, cw=0.0) -> tuple:
    """Rollout (Hp, 3) and NLP cost of inputs ``U`` from ``x``, written out from the controller's docstring."""
    s = c.settings
    Hp = c.Hp
    ref = np.tile(ref, (Hp, 1)) if np.ndim(ref) == 1 else np.asarray(ref)
    X = uni.rollout(np.asarray(x, float), np.asarray(U, float), s.T, s.substeps)
    ur = np.zeros((Hp, 2)) if u_ref is None else np.asarray(u_ref)
    J = 0.0
    for k in range(Hp):
        e = X[k] - ref[k]
        J += e @ (s.Qf if k == Hp - 1 else s.Q) @ e
        du = U[k] - ur[k]
        dd = U[k] - (u_prev if k == 0 else U[k - 1])
        J += du @ s.R @ du + dd @ s.S @ dd
    if own is not None and cw > 0:
        J += cw * float(np.sum((X[: Hp - 1, :2] - own[: Hp - 1]) ** 2))
    if neighbors is not None and s.collision_radius is not None:
        q = np.asarray(neighbors, float)
        q = q[:, None, :].repeat(Hp, 1) if q.ndim == 2 else q
        d2 = (s.collision_radius + s.collision_margin) ** 2
        slack = np.maximum(0.0, d2 - np.sum((X[None, :, :2] - q) ** 2, axis=2))
        J += s.slack_weight * slack.sum() + 0.1 * s.slack_weight * np.sum(slack**2)
    return X, J


def _check(c: UnicycleNMPC, x, ref, U, info, u_prev, **kw) -> None:
    """The properties of the module docstring for one solve."""
    s = c.settings
    if not info.success:
        assert np.isnan(info.cost), info.status
        return
    X, J = _true_cost(c, x, ref, U, u_prev, **kw)
    assert np.max(np.abs(info.predicted[1:] - X)) <= s.defect_tol, "the plan's states are not its rollout"
    assert np.allclose(info.predicted[0], x)
    assert info.cost == pytest.approx(J, rel=1e-9, abs=1e-9), "the reported cost is not the plan's true cost"
    assert np.all(U >= s.u_lower - BOUND_TOL) and np.all(U <= s.u_upper + BOUND_TOL)
    if s.rate_bounded:
        d = np.diff(np.vstack([u_prev, U]), axis=0)
        assert np.all(d >= s.du_lower - BOUND_TOL) and np.all(d <= s.du_upper + BOUND_TOL)
    if s.method == "rti":
        if info.status == "rti_solved":
            assert info.details["step_norm"] <= s.step_tol and info.details["defect"] <= s.defect_tol
            assert info.iterations <= s.max_iter
        else:
            assert info.status == "rti_fallback_ipopt" and info.details["fallback"] == "ipopt"
            assert info.details["ipopt_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")


# ----------------------------------------------------------------------------- the issue's case
def test_the_issues_cold_start_is_solved_or_says_it_fell_back() -> None:
    # Used to report success after 30 Gauss-Newton steps with a step norm of 4, states 1.8 m from the
    # rollout of its inputs and a cost 2.7 times below the plan's true cost.
    x, ref, up = [-1.844, 0.3616, -2.0985], [0.7115, -1.9157, -3.0457], np.array([0.4383, 0.1152])
    rti, ip = _ctrl(Hp=10, method="rti"), _ctrl(Hp=10)
    U, info = rti.solve(x, ref, u_prev=up)
    _check(rti, x, ref, U, info, up)
    assert info.success
    U2, i2 = ip.solve(x, ref, u_prev=up)
    _check(ip, x, ref, U2, i2, up)
    # Both find the same optimum (its true cost; RTI's used to be below IPOPT's on an inconsistent plan).
    assert info.cost == pytest.approx(i2.cost, rel=1e-5)
    np.testing.assert_allclose(U, U2, atol=2e-3)


def test_a_warm_step_that_meets_its_tolerances_is_solved_in_one_iteration() -> None:
    # The same problem again from its solution: one QP, no fallback.
    c = _ctrl(Hp=10, method="rti", dv_bounds=0.1, domega_bounds=0.4)
    x, ref = np.array([0.0, 0.0, 0.0]), np.array([[0.05 * (k + 1), 0.0, 0.0] for k in range(10)])
    U, info = c.solve(x, ref)
    assert info.status == "rti_solved"
    U1, i1 = c.solve(x, ref, warm_start=info.solution)
    assert i1.status == "rti_solved" and i1.iterations == 1 and i1.details["fallback"] is None
    _check(c, x, ref, U1, i1, np.zeros(2))
    # A closed loop tracking a straight line at 0.3 m/s with its feedforward, from 0.1 m beside it: once the
    # approach has settled (measured: from step ~48 on) every step is one RTI iteration (the real-time
    # iteration), solved.
    from dmpc.controllers.nmpc.team import input_reference

    x, up, sol, its = np.array([0.0, 0.1, 0.0]), np.zeros(2), None, []
    for k in range(80):
        r = np.array([[0.03 * (k + j + 1), 0.0, 0.0] for j in range(c.Hp)])
        ur = input_reference(c, x, r)
        U, info = c.solve(x, r, u_prev=up, u_ref=ur, warm_start=c.shift(sol, x) if sol is not None else None)
        _check(c, x, r, U, info, up, u_ref=ur)
        its.append(info.iterations if info.status == "rti_solved" else -1)
        sol, up = info.solution, U[0]
        x = uni.exact_step(x, up, c.T)
    assert its[-20:] == [1] * 20


def test_an_rti_solve_that_cannot_converge_falls_back_and_says_so() -> None:
    # A budget of one QP from a far cold start: not converged, so IPOPT solves it and the status says so;
    # without the fallback the solve is a failure (the team applies its safe fallback plan).
    x, ref, up = [-1.844, 0.3616, -2.0985], [0.7115, -1.9157, -3.0457], np.array([0.4383, 0.1152])
    c = _ctrl(Hp=10, method="rti", solver_options={"dmpc.max_iter": 1})
    U, info = c.solve(x, ref, u_prev=up)
    assert info.status == "rti_fallback_ipopt" and info.details["rti_status"] == "rti_max_iter"
    assert info.details["ipopt_iterations"] > 0 and info.details["rti_steps"] == 1
    _check(c, x, ref, U, info, up)
    c0 = _ctrl(Hp=10, method="rti", solver_options={"dmpc.max_iter": 1, "dmpc.fallback": "none"})
    _, i0 = c0.solve(x, ref, u_prev=up)
    assert not i0.success and i0.status == "rti_max_iter" and np.isnan(i0.cost)


def test_an_accepted_ipopt_point_with_broken_dynamics_is_not_a_success() -> None:
    # Loose "acceptable" tolerances let IPOPT stop (Solved_To_Acceptable_Level) on a point whose states are
    # 0.28 m from the rollout of its inputs: that plan is refused, whatever IPOPT's status.
    opts = {"acceptable_tol": 1e10, "acceptable_iter": 1, "acceptable_constr_viol_tol": 1.0,
            "acceptable_dual_inf_tol": 1e10, "acceptable_compl_inf_tol": 1e10, "max_iter": 5}  # fmt: skip
    c = _ctrl(Hp=10, solver_options=opts)
    x, ref = [0.0, 0.0, 0.0], [2.0, 1.0, 0.0]
    U, info = c.solve(x, ref)
    X, _ = _true_cost(c, x, ref, U, np.zeros(2))
    gap = np.max(np.abs(info.solution.X[1:] - X))
    assert info.details["ipopt_status"] == "Solved_To_Acceptable_Level" and gap > 0.1
    assert not info.success and info.status == "ipopt_inconsistent_plan" and np.isnan(info.cost)
    assert info.details["defect"] == pytest.approx(gap, rel=1e-6)


# ----------------------------------------------------------------------------- properties
@st.composite
def _problems(draw):
    method = draw(st.sampled_from(["rti", "ipopt"]))
    kw = dict(Hp=draw(st.sampled_from([5, 8])), method=method, shooting=draw(st.sampled_from(["multiple", "single"])))
    if draw(st.booleans()):
        kw.update(dv_bounds=0.1, domega_bounds=0.4)
    avoid = draw(st.booleans())
    if avoid:
        kw.update(collision_radius=0.3, max_neighbors=2)
    seed = draw(st.integers(0, 2**31 - 1))
    return kw, seed, avoid


def _pose(rng, span=2.5):
    return np.r_[rng.uniform(-span, span, 2), rng.uniform(-np.pi, np.pi)]


@PROPS
@given(_problems())
def test_cold_starts_success_means_a_consistent_plan_at_its_true_cost(problem) -> None:
    kw, seed, avoid = problem
    c = _ctrl(**kw)
    rng = np.random.default_rng(seed)
    x, ref = _pose(rng), _pose(rng)
    up = np.clip(rng.uniform(-1, 1, 2) * [0.8, 2.0], -np.array([0.1, 0.4]), [0.1, 0.4]) if c.settings.rate_bounded \
        else rng.uniform(-1, 1, 2) * [0.8, 2.0]  # fmt: skip
    ur = np.column_stack([rng.uniform(-0.8, 0.8, c.Hp), rng.uniform(-2, 2, c.Hp)])
    nb = (x[:2] + rng.uniform(-0.6, 0.6, (2, 2))) if avoid else None
    U, info = c.solve(x, ref, u_prev=up, u_ref=ur, neighbors=nb)
    _check(c, x, ref, U, info, up, u_ref=ur, neighbors=nb)


@PROPS
@given(_problems())
def test_warm_closed_loops_every_success_is_checked(problem) -> None:
    kw, seed, avoid = problem
    c = _ctrl(**kw)
    rng = np.random.default_rng(seed)
    x, up, sol = _pose(rng, 1.0), np.zeros(2), None
    target = _pose(rng, 1.0)
    for k in range(6):
        ref = np.tile(target + np.array([0.05 * k * np.cos(target[2]), 0.05 * k * np.sin(target[2]), 0]), (c.Hp, 1))
        nb = (x[:2] + rng.uniform(-0.5, 0.5, (1, 2))) if avoid else None
        if k == 3:  # a disturbance: the warm start is now far off
            x = x + np.r_[rng.uniform(-0.5, 0.5, 2), rng.uniform(-1, 1)]
        warm = c.shift(sol, x) if sol is not None else None
        U, info = c.solve(x, ref, u_prev=up, warm_start=warm, neighbors=nb)
        _check(c, x, ref, U, info, up, neighbors=nb)
        if info.success:
            sol, up = info.solution, U[0]
        x = uni.exact_step(x, up, c.T)


@settings(derandomize=True, deadline=None, max_examples=10, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**31 - 1), st.booleans())
def test_the_fleet_obeys_the_same_rule_and_equals_the_per_agent_mode(seed: int, rate: bool) -> None:
    kw = dict(Hp=6, method="rti", **(dict(dv_bounds=0.1, domega_bounds=0.4) if rate else {}))
    c = _ctrl(**kw)
    fl = TeamRTI(c)
    rng = np.random.default_rng(seed)
    N = 4
    x = np.array([_pose(rng) for _ in range(N)])
    ref = np.repeat(np.array([_pose(rng) for _ in range(N)])[:, None, :], c.Hp, axis=1)
    up = rng.uniform(-0.1, 0.1, (N, 2))
    got = fl.solve(x, ref, up)
    for i in range(N):
        U, info = c.solve(x[i], ref[i], u_prev=up[i])
        assert got.status[i] == info.status
        if info.success:
            assert got.success[i]
            np.testing.assert_allclose(got.U[i], U, atol=1e-6)
            X, J = _true_cost(c, x[i], ref[i], got.U[i], up[i])
            assert got.cost[i] == pytest.approx(J, rel=1e-9)
            assert np.max(np.abs(got.X[i, 1:] - X)) <= c.settings.defect_tol
        else:
            assert not got.success[i] and np.isnan(got.cost[i])


# ----------------------------------------------------------------------------- options and inputs
@pytest.mark.parametrize(
    "options, match",
    [({"max_itr": 5}, r"'max_itr' is neither an IPOPT nor a CasADi nlpsol option \(did you mean 'max_iter'\?\)"),
     ({"ipopt.tol_": 1e-6}, r"IPOPT has no option 'tol_' \(did you mean 'tol'\?\)"),
     ({"ipopt": {"print_levl": 0}}, r"did you mean 'print_level'"),
     ({"tol": -1}, r"out of the range of IPOPT's tol"),
     ({"max_iter": True}, r"must be an integer"),
     ({"max_iter": 2.5}, r"must be an integer"),
     ({"linear_solver": "mumsp"}, r"did you mean 'mumps'"),
     ({"mu_strategy": 3}, r"must be a string"),
     ({"print_time": "no"}, r"must be True or False"),
     ({"dmpc.stp_tol": 1e-3}, r"did you mean 'dmpc.step_tol'"),
     ({"dmpc.max_iter": 0}, r"dmpc.max_iter"),
     ({"dmpc.defect_tol": float("nan")}, r"dmpc.defect_tol"),
     ({"dmpc.fallback": "osqp"}, r"'ipopt' or 'none'"),
     ({3: 1}, r"keys must be strings")],
)  # fmt: skip
def test_solver_options_ipopt_does_not_take_are_refused_before_the_first_step(options, match: str) -> None:
    for method in ("ipopt", "rti"):
        with pytest.raises(ParameterError, match=match):
            UnicycleNMPC(Hp=5, method=method, solver_options=options)


def test_valid_solver_options_are_honoured() -> None:
    c = UnicycleNMPC(Hp=5, solver_options={"max_iter": 2, "ipopt": {"print_level": 0}, "mu_strategy": "adaptive"})
    _, info = c.solve([0, 0, 0], [3, 2, 1])
    assert info.iterations <= 2 and info.details["ipopt_status"] == "Maximum_Iterations_Exceeded"
    assert not info.success and np.isnan(info.cost)


def test_malformed_warm_starts_and_solutions_are_clean_errors() -> None:
    c = _ctrl(Hp=5, method="rti")
    with pytest.raises(ParameterTypeError, match="warm_start must be an NMPCSolution"):
        c.solve([0, 0, 0], [1, 0, 0], warm_start="abc")
    with pytest.raises(DimensionError, match=r"warm_start.U has shape \(4, 2\), expected \(5, 2\)"):
        c.solve([0, 0, 0], [1, 0, 0], warm_start=NMPCSolution(np.zeros((6, 3)), np.zeros((4, 2)), np.zeros((5, 0))))
    with pytest.raises(ParameterTypeError, match="solution must be an NMPCSolution"):
        c.shift(None, [0, 0, 0])
    ip = _ctrl(Hp=5)
    sol = ip.solve([0, 0, 0], [1, 0, 0])[1].solution
    with pytest.raises(DimensionError, match=r"warm_start\.lam_x must have shape"):
        ip.solve([0, 0, 0], [1, 0, 0], warm_start=NMPCSolution(sol.X, sol.U, sol.slack, np.zeros(3), sol.lam_g))
    with pytest.raises(ParameterError, match="Hp must be at most 500"):
        UnicycleNMPC(Hp=10**7)
    with pytest.raises(ParameterTypeError, match=r"warm_start\[1\] must be an NMPCSolution"):
        TeamRTI(c).solve(np.zeros((2, 3)), np.zeros((2, 5, 3)), warm_start=[None, "abc"])


def test_a_non_finite_warm_start_is_never_handed_to_ipopt() -> None:
    bad = NMPCSolution(np.full((6, 3), np.nan), np.zeros((5, 2)), np.zeros((5, 0)))
    ip = _ctrl(Hp=5)
    U, info = ip.solve([0, 0, 0], [1, 0, 0], warm_start=bad)
    assert info.success and info.details["warm_start_refused"] == "not finite"
    _check(ip, [0, 0, 0], [1, 0, 0], U, info, np.zeros(2))


def test_an_ipopt_setting_that_cannot_run_is_refused_at_construction() -> None:
    # IPOPT accepts linear_solver="ma27" by name and fails only when it starts (Invalid_Option) if the HSL
    # library is missing: the construction probes it.  Where HSL is installed, the controller must solve.
    try:
        c = UnicycleNMPC(Hp=5, solver_options={"linear_solver": "ma27"})
    except ParameterError as exc:
        assert "Invalid_Option" in str(exc)
        return
    _, info = c.solve([0, 0, 0], [1, 0, 0])  # pragma: no cover - machines with HSL
    assert info.success  # pragma: no cover


def test_a_run_that_mostly_falls_back_says_so() -> None:
    from types import SimpleNamespace

    from dmpc.controllers.nmpc.team import NMPCWorkspace
    from dmpc.errors import DMPCWarning

    ws = NMPCWorkspace()
    fell, solved = SimpleNamespace(details={"fallback": "ipopt"}), SimpleNamespace(details={"fallback": None})
    with pytest.warns(DMPCWarning, match=r"agent 7: 15 of its 20 RTI decisions"):
        for k in range(20):
            ws.count(fell if k % 4 else solved, 7)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per agent
        for _ in range(10):
            ws.count(fell, 7)
    assert ws.rti_fallbacks == 25 and ws.decisions == 30
