"""Tests of the CasADi NMPC of unicycles (dmpc.nmpc)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import dmpc
from dmpc.errors import DimensionError, DMPCError, ParameterError
from dmpc.plants import kinematics as uni

ca = pytest.importorskip("casadi")

from dmpc import Inbox, UnicycleNMPC  # noqa: E402
from dmpc.messages import LEADER, StateMessage  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::dmpc.errors.NoSpanningTreeWarning")


def _ivp(x0: np.ndarray, u: np.ndarray, T: float) -> np.ndarray:
    """Reference solution of the kinematics with the input held over [0, T]."""

    def f(_t: float, z: np.ndarray) -> list[float]:
        return [u[0] * np.cos(z[2]), u[0] * np.sin(z[2]), u[1]]

    sol = solve_ivp(f, (0.0, T), x0, method="DOP853", rtol=1e-12, atol=1e-12)
    return sol.y[:, -1]


# ----------------------------------------------------------------------------- model
@pytest.mark.parametrize("seed", range(5))
def test_rk4_and_exact_step_match_solve_ivp(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x0 = rng.uniform([-2, -2, -np.pi], [2, 2, np.pi])
    u = rng.uniform([-0.8, -2.0], [0.8, 2.0])
    ref = _ivp(x0, u, 0.1)
    # RK4 local error is O(h^5): far below a micrometre for these speeds at T = 0.1 s.
    assert np.allclose(uni.rk4_step(x0, u, 0.1), ref, atol=1e-7)
    assert np.allclose(uni.exact_step(x0, u, 0.1), ref, atol=1e-10)
    F = uni.casadi_rk4(0.1)
    assert np.allclose(np.asarray(F(x0, u)).ravel(), ref, atol=1e-7)


def test_exact_step_straight_line_limit() -> None:
    x0 = np.array([1.0, -1.0, 0.3])
    got = uni.exact_step(x0, np.array([0.5, 0.0]), 0.1)
    assert np.allclose(got, [1.0 + 0.05 * np.cos(0.3), -1.0 + 0.05 * np.sin(0.3), 0.3], atol=1e-14)


def test_rk4_converges_with_substeps() -> None:
    x0, u = np.array([0.0, 0.0, 0.0]), np.array([0.8, 2.0])
    ref = _ivp(x0, u, 1.0)
    e1 = np.abs(uni.rk4_step(x0, u, 1.0, 1) - ref).max()
    e4 = np.abs(uni.rk4_step(x0, u, 1.0, 4) - ref).max()
    assert e4 < e1 / 50  # fourth order: 4^4 = 256 in the asymptotic regime


# ----------------------------------------------------------------------------- controller
@pytest.mark.parametrize("shooting", ["multiple", "single"])
def test_first_predicted_state_is_one_rk4_step(shooting: str) -> None:
    c = UnicycleNMPC(Hp=10, shooting=shooting)
    x = np.array([0.2, -0.3, 0.4])
    plan, info = c.solve(x, [1.5, 1.0, 0.0])
    assert info.success, info.status
    assert plan.shape == (10, 2)
    assert np.allclose(info.predicted[0], x, atol=1e-8)
    assert np.allclose(info.predicted[1], uni.rk4_step(x, plan[0], 0.1), atol=1e-6)
    # The whole prediction is the RK4 rollout of the plan.
    assert np.allclose(info.predicted[1:], uni.rollout(x, plan, 0.1), atol=1e-5)


def test_single_and_multiple_shooting_agree() -> None:
    x = np.array([0.0, 0.0, 0.0])
    ref = [1.0, 0.5, 0.0]
    p1, i1 = UnicycleNMPC(Hp=10, shooting="multiple").solve(x, ref)
    p2, i2 = UnicycleNMPC(Hp=10, shooting="single").solve(x, ref)
    assert i1.success and i2.success
    assert np.allclose(p1, p2, atol=1e-3)
    assert i1.cost == pytest.approx(i2.cost, rel=1e-4)


def test_optimum_beats_perturbed_plans() -> None:
    # Independent check of optimality: the cost of the returned plan, evaluated
    # here from the rollout, is not above that of nearby admissible plans.
    c = UnicycleNMPC(Hp=8, Q=np.diag([5.0, 5.0, 0.5]), R=np.diag([0.2, 0.05]), S=np.zeros(2))
    x, r = np.array([0.0, 0.0, 0.0]), np.array([0.6, 0.4, 0.3])
    plan, info = c.solve(x, r)

    def cost(U: np.ndarray) -> float:
        X = uni.rollout(x, U, 0.1)
        e = X - r
        return float(
            np.sum(e[:-1] @ c.settings.Q * e[:-1]) + e[-1] @ c.settings.Qf @ e[-1] + np.sum(U @ c.settings.R * U)
        )

    assert cost(plan) == pytest.approx(info.cost, rel=1e-6)
    rng = np.random.default_rng(0)
    lo, hi = c.settings.u_lower, c.settings.u_upper
    for _ in range(20):
        other = np.clip(plan + 0.02 * rng.standard_normal(plan.shape), lo, hi)
        assert cost(other) >= cost(plan) - 1e-7


def test_warm_start_reduces_iterations() -> None:
    c = UnicycleNMPC(Hp=15, collision_radius=0.5)
    x = np.array([0.0, 0.0, 0.0])
    ref, obstacle = np.array([2.0, 0.2, 0.0]), np.array([[1.0, 0.0]])
    plan, info = c.solve(x, ref, neighbors=obstacle)
    x1 = uni.exact_step(x, plan[0], 0.1)
    _, cold = c.solve(x1, ref, u_prev=plan[0], neighbors=obstacle)
    _, warm = c.solve(x1, ref, u_prev=plan[0], neighbors=obstacle, warm_start=c.shift(info.solution, x1))
    assert cold.success and warm.success and warm.warm and not cold.warm
    assert warm.iterations < cold.iterations
    assert warm.cost == pytest.approx(cold.cost, rel=1e-4, abs=1e-6)


def test_warm_start_reduces_iterations_closed_loop() -> None:
    options = dmpc.TeamOptions(leader=[1.5, 1.0, 0.0], pinning=[1.0])
    warm = dmpc.simulate(UnicycleNMPC(Hp=10, warm_start=True), np.zeros((1, 1)), [[0.0, 0.0, 0.0]], 25, options)
    cold = dmpc.simulate(UnicycleNMPC(Hp=10, warm_start=False), np.zeros((1, 1)), [[0.0, 0.0, 0.0]], 25, options)
    assert warm.iterations[1:].mean() < 0.7 * cold.iterations[1:].mean()
    assert np.allclose(warm.x[-1], cold.x[-1], atol=1e-3)


def test_shift_drops_first_stage() -> None:
    c = UnicycleNMPC(Hp=6, collision_radius=0.4, max_neighbors=2)
    x = np.array([0.0, 0.0, 0.0])
    _, info = c.solve(x, [1.0, 0.0, 0.0], neighbors=[[0.5, 0.1]])
    s = c.shift(info.solution)
    assert np.array_equal(s.U[:-1], info.solution.U[1:]) and np.array_equal(s.U[-1], info.solution.U[-1])
    assert np.array_equal(s.X[:-1], info.solution.X[1:])
    assert np.allclose(s.X[-1], uni.rk4_step(info.solution.X[-1], info.solution.U[-1], 0.1))
    assert s.lam_g.shape == info.solution.lam_g.shape and s.lam_x.shape == info.solution.lam_x.shape


# ----------------------------------------------------------------------------- closed loop
def test_input_and_rate_bounds_hold_in_closed_loop() -> None:
    c = UnicycleNMPC(Hp=10, v_bounds=(-0.3, 0.5), omega_bounds=1.0, dv_bounds=0.08, domega_bounds=0.3)
    x0 = [[0.0, 0.0, 0.0], [0.0, -1.0, 1.0], [-1.0, 0.5, -2.0]]
    offsets = [[0.0, 0.0], [0.0, -0.8], [-0.8, 0.0]]
    res = dmpc.simulate(c, np.ones((3, 3)) - np.eye(3), x0, 40,
                        dmpc.TeamOptions(leader=lambda t: [0.3 * t, 0.0, 0.0], pinning=[1, 0, 0],
                                         offsets=offsets))  # fmt: skip
    v, w = res.u[:, :, 0], res.u[:, :, 1]
    assert v.max() <= 0.5 + 1e-9 and v.min() >= -0.3 - 1e-9
    assert np.abs(w).max() <= 1.0 + 1e-9
    du = np.diff(np.concatenate([np.zeros((1, 3, 2)), res.u]), axis=0)
    assert np.abs(du[:, :, 0]).max() <= 0.08 + 1e-6
    assert np.abs(du[:, :, 1]).max() <= 0.3 + 1e-6
    assert res.constraint_violations()["u"] <= 1e-9
    assert not res.fallback.any()
    # The applied inputs reproduce the recorded poses through the exact kinematics.
    for k in range(res.steps):
        for i in range(3):
            assert np.allclose(res.x[k + 1, i], _ivp(res.x[k, i], res.u[k, i], 0.1), atol=1e-8)


def test_leader_follower_formation_reached() -> None:
    c = UnicycleNMPC(Hp=12)
    offsets = np.array([[0.0, 0.7], [-0.5, -0.7]])
    adj = np.array([[0.0, 1.0], [1.0, 0.0]])

    def leader(t: float) -> list[float]:
        return [0.3 * t, 0.5, 0.0]

    res = dmpc.simulate(c, adj, [[0.0, 0.0, 0.0], [0.2, -0.4, 0.5]], 100,
                        dmpc.TeamOptions(leader=leader, pinning=[1, 1], offsets=offsets))  # fmt: skip
    target = np.asarray(leader(10.0))[:2] + offsets
    assert np.allclose(res.x[-1, :, :2], target, atol=0.05)
    assert np.allclose(res.x[-1, :, 2], 0.0, atol=0.05)
    assert res.tracking_error()[-1] < 0.05
    assert res.settling_time(0.05) < 9.0


def _head_on(radius: float | None, Hp: int = 10, steps: int = 60):
    c = UnicycleNMPC(Hp=Hp, collision_radius=radius)
    x0 = [[-1.5, 0.0, 0.0], [1.5, 0.0, np.pi]]
    # Each robot is pinned to a static leader at the origin, with its goal on the other's start.
    return dmpc.simulate(c, np.zeros((2, 2)), x0, steps,
                         dmpc.TeamOptions(leader=[0.0, 0.0, 0.0], pinning=[1, 1],
                                          offsets=[[1.5, 0.0], [-1.5, 0.0]]))  # fmt: skip


def test_head_on_collision_avoided_with_avoidance_and_not_without() -> None:
    d_min = 0.5
    on = _head_on(d_min)
    off = _head_on(None)
    # Independent distance from the recorded poses.
    dist_on = np.linalg.norm(on.x[:, 0, :2] - on.x[:, 1, :2], axis=1)
    dist_off = np.linalg.norm(off.x[:, 0, :2] - off.x[:, 1, :2], axis=1)
    assert np.allclose(dist_on, on.min_distance())
    assert dist_on.min() >= d_min - 0.02
    assert dist_off.min() < d_min
    # Both still reach their goals (they pass each other).
    assert np.allclose(on.x[-1, :, :2], [[1.5, 0.0], [-1.5, 0.0]], atol=0.1)


# ----------------------------------------------------------------------------- failures
def leader_inbox(pose: list[float]) -> Inbox:
    return Inbox(0, 0.0, {}, StateMessage.from_arrays(LEADER, 0, np.asarray(pose), None, 0.0, kind="unicycle-nmpc"))


def step_agent(agent: dmpc.Agent, inbox: Inbox):
    decision = agent.decide(inbox)
    x_next = uni.exact_step(agent.x, decision.plan.first_input, agent.controller.T)
    return decision, agent.commit(decision, x_next)


def test_solver_failure_falls_back_to_shifted_plan() -> None:
    good = UnicycleNMPC(Hp=8)
    bad = UnicycleNMPC(Hp=8, solver_options={"max_iter": 1})
    agent = dmpc.Agent(0, good, [0.0, 0.0, 0.0], pinning=1.0)
    inbox = leader_inbox([1.0, 0.5, 0.0])
    d1, step1 = step_agent(agent, inbox)
    assert d1.info.success and not step1.fallback
    first_inputs = agent.plan.inputs.copy()  # the first plan, shifted by one step
    agent.controller = bad
    d2, step2 = step_agent(agent, inbox)
    assert not d2.info.success and step2.fallback
    assert "Maximum_Iterations" in step2.status
    assert np.array_equal(step2.u, first_inputs[0])


def test_failing_agent_keeps_the_run_going_and_is_recorded() -> None:
    good = UnicycleNMPC(Hp=8, collision_radius=0.3)
    bad = UnicycleNMPC(Hp=8, collision_radius=0.3, solver_options={"max_iter": 1})
    with pytest.warns(dmpc.FallbackWarning, match="agent 0: 10 of 10 steps"):
        res = dmpc.simulate([bad, good], np.array([[0, 1.0], [1.0, 0]]), [[0, 0, 0], [0, 1, 0]], 10,
                            dmpc.TeamOptions(leader=[1.0, 0.0, 0.0], pinning=[1, 1],
                                             offsets=[[0, 0], [0, 1]]))  # fmt: skip
    assert res.fallback[:, 0].all() and not res.fallback[:, 1].any()
    assert res.solver_failures() == 10
    assert all("Maximum_Iterations" in s for s in res.status[:, 0])
    assert np.all(np.isfinite(res.x))
    # Without any previous plan, the failing robot stops.
    assert np.allclose(res.u[:, 0], 0.0)


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"v_bounds": 0.0}, "v_bounds"),
        ({"v_bounds": -0.5}, "v_bounds"),
        ({"v_bounds": (-0.5, -0.1)}, "v_bounds"),
        ({"v_bounds": (-0.5, 2.0)}, "v_bounds"),
        ({"omega_bounds": (0.5, 0.1)}, "omega_bounds"),
        ({"T": 0.0}, "T"),
        ({"Hp": 1}, "Hp"),
        ({"Q": np.ones((2, 2))}, "Q"),
        ({"R": -np.eye(2)}, "R"),
        ({"shooting": "direct"}, "shooting"),
        ({"collision_radius": -1.0}, "collision_radius"),
        ({"dv_bounds": 0.0}, "dv_bounds"),
    ],
)
def test_bad_settings_raise_naming_the_parameter(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name) as err:
        UnicycleNMPC(**kwargs)
    assert isinstance(err.value, DMPCError)


def test_bad_solve_inputs_raise_naming_the_parameter() -> None:
    c = UnicycleNMPC(Hp=5, collision_radius=0.5, max_neighbors=1)
    with pytest.raises(DimensionError, match="x"):
        c.solve([0.0, 0.0], [1.0, 0.0, 0.0])
    with pytest.raises(ParameterError, match="x"):
        c.solve([np.nan, 0.0, 0.0], [1.0, 0.0, 0.0])
    with pytest.raises(DimensionError, match="reference"):
        c.solve([0.0, 0.0, 0.0], np.zeros((4, 3)))
    with pytest.raises(ParameterError, match="reference"):
        c.solve([0.0, 0.0, 0.0], [np.inf, 0.0, 0.0])
    with pytest.raises(DimensionError, match="neighbors"):
        c.solve([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], neighbors=np.zeros((2, 2)))
    with pytest.raises(DimensionError, match="u_prev"):
        c.solve([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], u_prev=[0.0])


def test_bad_simulation_inputs_raise_naming_the_parameter() -> None:
    c = UnicycleNMPC(Hp=5)
    adj = np.zeros((2, 2))
    with pytest.raises(DimensionError, match="x0"):
        dmpc.simulate(c, adj, np.zeros((2, 2)), 3)
    with pytest.raises(ParameterError, match="x0"):
        dmpc.simulate(c, adj, [[0, 0, 0], [0, np.nan, 0]], 3)
    with pytest.raises(DimensionError, match="offsets"):
        dmpc.simulate(c, adj, np.zeros((2, 3)), 3, dmpc.TeamOptions(offsets=np.zeros((3, 2))))
    with pytest.raises(ParameterError, match="steps"):
        dmpc.simulate(c, adj, np.zeros((2, 3)), 0)
    with pytest.raises(ParameterError, match="pinning"):
        dmpc.simulate(c, adj, np.zeros((2, 3)), 3, dmpc.TeamOptions(leader=[0.0, 0.0, 0.0]))
    with pytest.raises(ParameterError, match="collision_graph= was given, but no controller of the team avoids"):
        dmpc.simulate(c, adj, np.zeros((2, 3)), 3, dmpc.TeamOptions(collision_graph="communication"))
    with pytest.raises(DimensionError, match="collision_graph"):
        dmpc.simulate(UnicycleNMPC(Hp=5, collision_radius=0.3), adj, np.zeros((2, 3)), 3,
                      dmpc.TeamOptions(collision_graph=np.zeros((3, 3))))  # fmt: skip
    with pytest.raises(ParameterError, match="UnicycleNMPC does not take the loop option"):
        dmpc.simulate(c, adj, np.zeros((2, 3)), 3, dmpc.TeamOptions(solver="daqp"))


# ----------------------------------------------------------------------------- messages and records
def test_agents_broadcast_their_predicted_rollout() -> None:
    c = UnicycleNMPC(Hp=6)
    agent = dmpc.Agent(0, c, [0.0, 0.0, 0.0], pinning=1.0)
    assert agent.message(0).plan is None  # nothing planned yet: the pose only
    decision, _ = step_agent(agent, leader_inbox([1.0, 0.0, 0.0]))
    msg = agent.message(1)
    applied = decision.plan.inputs
    shifted = np.vstack([applied[1:], applied[-1:]])
    assert np.allclose(msg.plan_array, uni.rollout(agent.x, shifted, 0.1))
    assert np.allclose(msg.state_array, agent.x) and np.allclose(msg.output_array, agent.x[:2])


def test_save_load_round_trip(tmp_path) -> None:
    res = _head_on(0.5, Hp=6, steps=5)
    res.meta["label"] = "head-on"
    back = dmpc.load(res.save(tmp_path / "run"))
    assert type(back) is type(res) and back.kind == "unicycle-nmpc"
    for name in ("x", "y", "u", "leader", "iterations"):
        assert np.array_equal(getattr(back, name), getattr(res, name))
    assert set(back.extras) == set(res.extras) == {"reference", "slack", "offsets", "leader_output"}
    for name in res.extras:
        assert np.array_equal(back.extras[name], res.extras[name])
    assert np.array_equal(back.min_distance(), res.min_distance())
    assert back.meta["label"] == "head-on"
    row = res.summary()
    assert row["min_distance"] == pytest.approx(res.min_distance().min())
    fig = res.plot()
    assert len(fig.axes) == 4


def test_import_without_casadi() -> None:
    code = "import sys; sys.modules['casadi'] = None; import dmpc, dmpc.controllers.nmpc, dmpc.scenarios; print('ok')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


# ----------------------------------------------------------------------------- scenarios
def test_scenarios_registered_and_run_small() -> None:
    from dmpc import scenarios

    assert {"nmpc-unicycle-formation", "nmpc-vs-fixedtime-unicycle"} <= set(scenarios.names())
    res = scenarios.run("nmpc-unicycle-formation", steps=12, Hp=8)
    assert set(res) == {"avoidance", "no-avoidance"}
    for r in res.values():
        assert r.x.shape == (13, 4, 3) and r.u.shape == (12, 4, 2)
        assert r.meta["d_min"] == 0.5
        assert np.abs(r.u[:, :, 0]).max() <= 0.8 + 1e-9
    figs = scenarios.get("nmpc-unicycle-formation").figures(res)
    assert {"nmpc_formation_paths", "nmpc_formation_distance", "nmpc_formation_inputs"} <= set(figs)
    with pytest.raises(ParameterError, match="has no parameter"):
        scenarios.run("nmpc-unicycle-formation", horizon=3)


def test_comparison_scenario_small() -> None:
    from dmpc import scenarios

    res = scenarios.run("nmpc-vs-fixedtime-unicycle", t_final=3.0, Hp=8)
    nm = res["nmpc"]
    assert nm.x.shape == (31, 1, 3)
    # The leader given to the NMPC is the line-plus-circle reference: on the line, (0.3 t, 0, 0).
    assert np.allclose(nm.leader[:, 0], 0.3 * nm.t, atol=1e-9) and np.allclose(nm.leader[:, 1:], 0.0)
    table = nm.meta["comparison"]
    assert "nmpc" in table and "peak_abs_v" in table["nmpc"]
    if "fixed-time-10Hz-saturated" in res:
        ft = res["fixed-time-10Hz-saturated"]
        assert ft.meta["reference_mismatch_m"] < 1e-3
        assert table["fixed-time-10Hz-saturated"]["peak_abs_v"] <= 0.8 + 1e-9
    team = res["nmpc-team"]
    assert team.x.shape == (31, 4, 3)
    assert table["nmpc-team"]["min_inter_robot_distance_m"] == pytest.approx(team.min_distance().min())
    figs = scenarios.get("nmpc-vs-fixedtime-unicycle").figures(res)
    assert {"nmpc_vs_fixedtime", "nmpc_team_line_circle"} <= set(figs)


def test_consistency_term_keeps_the_broadcast_path() -> None:
    c = UnicycleNMPC(Hp=8)
    x = np.array([0.0, 0.0, 0.0])
    own = np.column_stack([0.05 * np.arange(1, 9), np.zeros(8)])  # slow straight path that was broadcast
    ref = [2.0, 1.0, 0.0]
    devs = []
    for weight in (0.0, 10.0, 1e3):
        plan, _ = c.solve(x, ref, own_plan=own, consistency=weight)
        devs.append(np.linalg.norm(uni.rollout(x, plan, 0.1)[:-1, :2] - own[:-1], axis=1).max())
    assert devs[0] > devs[1] > devs[2]
    assert devs[2] < 0.5 * devs[0]


def test_lossy_channel_run() -> None:
    from dmpc import Channel

    c = UnicycleNMPC(Hp=6, collision_radius=0.4)
    res = dmpc.simulate(c, np.array([[0, 1.0], [1.0, 0]]), [[0, 0, 0], [0, 1, 0]], 15,
                        dmpc.TeamOptions(leader=lambda t: [0.3 * t, 0.5, 0.0], pinning=[1, 0],
                                         offsets=[[0, -0.5], [0, 0.5]]),
                        channel=Channel(loss=0.3, delay=1, seed=3))  # fmt: skip
    assert res.meta["channel"] == {"loss": 0.3, "delay": 1, "seed": 3}
    assert np.all(np.isfinite(res.x)) and not res.fallback.any()
