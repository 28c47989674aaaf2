"""Tests of the team RTI step (:mod:`dmpc.controllers.nmpc.team_rti`) and its use by the Batched strategy.

Reference: the per-agent real-time iteration, ``UnicycleNMPC(method="rti").solve`` called for each
agent alone (one DAQP call per Gauss-Newton step), and the per-agent team loop (``dmpc.simulate``
without ``strategy="batched"``).  The QPs are strictly convex, so both must agree to rounding.
"""

from __future__ import annotations

import numpy as np
import pytest

import dmpc
from dmpc import graphs
from dmpc.errors import DimensionError, ParameterError

pytest.importorskip("casadi")
pytest.importorskip("daqp")

from dmpc import UnicycleNMPC
from dmpc.controllers.nmpc import team_rti as team_rti_mod
from dmpc.controllers.nmpc.controller import NMPCSolution
from dmpc.controllers.nmpc.team import input_reference
from dmpc.controllers.nmpc.team_rti import TeamRTI
from dmpc.scenarios.nmpc_unicycle import line_circle_pose

pytestmark = pytest.mark.filterwarnings("ignore::dmpc.errors.NoSpanningTreeWarning")

#: Settings of the tracking problem (the scenarios' rate bounds).
KW = dict(T=0.1, dv_bounds=0.1, domega_bounds=0.4, method="rti")
TOL = 1e-8


def _problems(c: UnicycleNMPC, N: int, seed: int) -> dict:
    """Random poses, references ahead of them, previous inputs and feedforward of N agents."""
    rng = np.random.default_rng(seed)
    Hp = c.Hp
    x = np.column_stack([rng.uniform(-2, 2, (N, 2)), rng.uniform(-np.pi, np.pi, N)])
    ahead = np.cumsum(np.full((Hp, 1), 0.04), axis=0) * np.array([[1.0, 0.3, 0.0]])
    ref = x[:, None, :] + rng.uniform(-0.5, 0.5, (N, 1, 3)) + ahead[None]
    up = rng.uniform(-0.2, 0.2, (N, 2))
    ur = np.array([input_reference(c, x[i], ref[i]) for i in range(N)])
    return dict(x=x, ref=ref, up=up, ur=ur)


def _per_agent(c: UnicycleNMPC, x, ref, up, ur, warm=None, own=None, cw=None) -> list:
    out = []
    for i in range(x.shape[0]):
        w = None if warm is None else warm[i]
        o = None if own is None or cw is None or cw[i] == 0 else own[i]
        out.append(c.solve(x[i], ref[i], u_prev=up[i], u_ref=ur[i], warm_start=w, own_plan=o,
                           consistency=0.0 if o is None else float(cw[i])))  # fmt: skip
    return out


# ----------------------------------------------------------------------------- one team call
@pytest.mark.parametrize("shooting", ["multiple", "single"])
def test_one_team_step_equals_the_per_agent_rti(shooting: str) -> None:
    c = UnicycleNMPC(Hp=12, shooting=shooting, **KW)
    fl = TeamRTI(c)
    p = _problems(c, 5, seed=3)
    # Cold start: every agent iterates to convergence (its own number of Gauss-Newton steps).
    cold = fl.solve(p["x"], p["ref"], p["up"], p["ur"])
    ref = _per_agent(c, p["x"], p["ref"], p["up"], p["ur"])
    assert cold.success.all()
    for i, (U, info) in enumerate(ref):
        assert info.success and cold.status[i] == info.status == "rti_solved"
        assert cold.steps[i] == info.iterations
        assert np.abs(cold.U[i] - U).max() < TOL
        assert np.abs(cold.X[i] - info.solution.X).max() < TOL
        assert cold.cost[i] == pytest.approx(info.cost, rel=1e-10)
    assert len(set(cold.steps.tolist())) > 1  # the agents stop at different iterations
    # Warm start from the shifted solutions, a perturbed pose, and the consistency term for some agents.
    rng = np.random.default_rng(5)
    x1 = p["x"] + rng.uniform(-0.05, 0.05, p["x"].shape)
    warm = [c.shift(info.solution, x1[i]) for i, (_, info) in enumerate(ref)]
    own = rng.uniform(-2, 2, (5, c.Hp, 2))
    cw = np.array([0.0, 5.0, 5.0, 0.0, 1.0])
    got = fl.solve(x1, p["ref"], p["up"], p["ur"], warm, own, cw, keys=range(5))
    want = _per_agent(c, x1, p["ref"], p["up"], p["ur"], warm, own, cw)
    for i, (U, info) in enumerate(want):
        assert got.success[i] and info.success and got.steps[i] == info.iterations
        assert got.status[i] == info.status == "rti_solved"
        assert np.abs(got.U[i] - U).max() < TOL
        assert np.abs(got.X[i] - info.solution.X).max() < TOL
        assert got.cost[i] == pytest.approx(info.cost, rel=1e-10)
        assert got.step_norm[i] == pytest.approx(info.details["step_norm"], abs=TOL)
    # The kernel's warm start (working sets kept per key) changes nothing but the speed.
    again = fl.solve(x1, p["ref"], p["up"], p["ur"], warm, own, cw, keys=range(5))
    assert np.abs(again.U - got.U).max() < TOL


def test_the_daqp_loop_kernel_gives_the_same_step() -> None:
    c = UnicycleNMPC(Hp=10, **KW)
    p = _problems(c, 4, seed=8)
    a = TeamRTI(c).solve(p["x"], p["ref"], p["up"], p["ur"])
    loop = TeamRTI(c, kernel="daqp-loop")
    assert loop.describe()["kernel"].startswith("daqp loop")
    b = loop.solve(p["x"], p["ref"], p["up"], p["ur"])
    assert a.success.all() and b.success.all()
    assert np.abs(a.U - b.U).max() < TOL


def test_nonfinite_and_infeasible_members_fail_alone() -> None:
    c = UnicycleNMPC(Hp=8, **KW)
    fl = TeamRTI(c)
    p = _problems(c, 5, seed=11)
    sols = [info.solution for _, info in _per_agent(c, p["x"], p["ref"], p["up"], p["ur"])]
    warm = [c.shift(s, p["x"][i]) for i, s in enumerate(sols)]
    x, up = p["x"].copy(), p["up"].copy()
    x[1, 0] = np.nan  # a non-finite pose
    warm[2] = NMPCSolution(np.full((9, 3), np.nan), np.zeros((8, 2)), np.zeros((8, 0)))  # a non-finite warm start
    up[3] = [1.2, 0.0]  # v(k-1) = 1.2 > v_max + dv_max: no admissible first input
    got = fl.solve(x, p["ref"], up, p["ur"], warm)
    assert got.status[1] == "rti_nonfinite"
    # The broken warm start and the infeasible QP go to the IPOPT fallback: from a cold start it solves the
    # first, and fails on the second; the statuses say what happened.
    assert got.status[2] == "rti_fallback_ipopt" and got.details[2]["rti_status"] == "rti_nonfinite"
    assert got.status[3] == "rti_fallback_ipopt_failed" and got.details[3]["rti_status"] == "rti_qp_infeasible"
    # The per-agent mode reports the same for the members it can take (it refuses a non-finite pose).
    assert c.solve(x[3], p["ref"][3], u_prev=up[3], u_ref=p["ur"][3], warm_start=warm[3])[1].status == got.status[3]
    assert c.solve(x[2], p["ref"][2], u_prev=up[2], u_ref=p["ur"][2], warm_start=warm[2])[1].status == got.status[2]
    assert got.success.tolist() == [True, False, True, False, True]
    assert np.isnan(got.cost[[1, 3]]).all() and np.isfinite(got.cost[[0, 2, 4]]).all()
    # Without the fallback, the iteration's own statuses.
    c0 = UnicycleNMPC(Hp=8, solver_options={"dmpc.fallback": "none"}, **KW)
    got0 = TeamRTI(c0).solve(x, p["ref"], up, p["ur"], warm)
    assert got0.status[1:4] == ["rti_nonfinite", "rti_nonfinite", "rti_qp_infeasible"]
    assert got0.success.tolist() == [True, False, False, False, True]
    for i in (0, 4):
        U, _ = c.solve(x[i], p["ref"][i], u_prev=up[i], u_ref=p["ur"][i], warm_start=warm[i])
        assert np.abs(got.U[i] - U).max() < TOL


def test_a_kernel_that_throws_fails_the_members_not_the_call(monkeypatch) -> None:
    c = UnicycleNMPC(Hp=6, **KW)
    fl = TeamRTI(c)

    def broken(*args, **kwargs):
        raise RuntimeError("kernel crashed")

    monkeypatch.setattr(fl, "solve_batch", broken)
    p = _problems(c, 3, seed=2)
    got = fl.solve(p["x"], p["ref"], p["up"], p["ur"])
    # Every member falls back to IPOPT (and says so); without the fallback, every member fails.
    assert got.success.all() and set(got.status) == {"rti_fallback_ipopt"}
    assert {d["rti_status"] for d in got.details} == {"rti_qp_failed"}
    fl0 = TeamRTI(UnicycleNMPC(Hp=6, solver_options={"dmpc.fallback": "none"}, **KW))
    monkeypatch.setattr(fl0, "solve_batch", broken)
    got = fl0.solve(p["x"], p["ref"], p["up"], p["ur"])
    assert not got.success.any() and set(got.status) == {"rti_qp_failed"}


def test_avoidance_and_other_controllers_are_refused_by_name() -> None:
    with pytest.raises(ParameterError, match="collision_radius"):
        TeamRTI(UnicycleNMPC(Hp=6, collision_radius=0.3, **KW))
    with pytest.raises(ParameterError, match="method='rti'"):
        TeamRTI(UnicycleNMPC(Hp=6))
    with pytest.raises(ParameterError, match="kernel"):
        TeamRTI(UnicycleNMPC(Hp=6, **KW), kernel="osqp")
    x0 = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    with pytest.raises(ParameterError, match="collision_radius"):
        dmpc.simulate(UnicycleNMPC(Hp=6, collision_radius=0.3, **KW), graphs.ring(2), x0, 2, strategy="batched")
    with pytest.raises(ParameterError, match="needs one CondensedMPC"):  # IPOPT: no team step
        dmpc.simulate(UnicycleNMPC(Hp=6), graphs.ring(2), x0, 2, strategy="batched")
    with pytest.raises(ParameterError, match="takes no BatchedQP settings"):
        dmpc.simulate(UnicycleNMPC(Hp=6, **KW), graphs.ring(2), x0, 2, {"solver_settings": {"max_rounds": 2}},
                      strategy="batched")  # fmt: skip


# ----------------------------------------------------------------------------- the team loop
N_TEAM = 5


def _team(strategy: str | None, steps: int, u0=None, alone: bool = False) -> dmpc.SimulationResult:
    """Five unicycles in a line formation on the line-plus-circle path (thesis 5.4.1), ring graph, all pinned.

    ``alone``: agent 4 hears nobody and is not pinned (its reference is its own predicted path).
    """
    c = UnicycleNMPC(Hp=10, consistency=5.0, **KW)
    offsets = np.column_stack([np.zeros(N_TEAM), np.linspace(-1.0, 1.0, N_TEAM)])
    x0 = np.column_stack([-1.0 - 0.3 * np.arange(N_TEAM), np.linspace(-1.5, 1.5, N_TEAM), np.zeros(N_TEAM)])
    adj, pin = np.array(graphs.ring(N_TEAM), dtype=float), np.ones(N_TEAM)
    if alone:
        adj[4], pin[4] = 0.0, 0.0
    options = dmpc.TeamOptions(u0=u0, leader=line_circle_pose(10.0), pinning=pin, offsets=offsets)
    return dmpc.simulate(c, adj, x0, steps, options, strategy=strategy)


def _bounds_hold(run: dmpc.SimulationResult) -> None:
    u = np.asarray(run.u)
    du = np.diff(u, axis=0)
    assert np.all(np.abs(u[..., 0]) <= 0.8 + 1e-9) and np.all(np.abs(u[..., 1]) <= 2.0 + 1e-9)
    assert np.all(np.abs(du[..., 0]) <= 0.1 + 1e-8) and np.all(np.abs(du[..., 1]) <= 0.4 + 1e-8)


@pytest.mark.slow
def test_batched_team_equals_the_per_agent_rti_team() -> None:
    per, team = _team(None, 40), _team("batched", 40)
    assert not per.fallback.any() and not team.fallback.any()
    assert np.abs(np.asarray(team.x) - np.asarray(per.x)).max() < TOL
    assert np.abs(np.asarray(team.u) - np.asarray(per.u)).max() < TOL
    _bounds_hold(team)
    assert np.abs(np.diff(np.asarray(team.u)[..., 0], axis=0)).max() == pytest.approx(0.1, abs=1e-8)  # rate active
    desc = team.meta["strategy"]
    assert desc["type"] == "Batched" and desc["solver"].endswith("TeamRTI")
    assert desc["team_step"]["type"] == "TeamRTI" and "kernel" in desc["team_step"]
    assert "fleet" not in desc  # "fleet" names the runtime's processes alone
    assert per.meta["strategy"]["type"] == "PerAgent"


@pytest.mark.slow
def test_a_failed_member_falls_back_alone_in_the_team() -> None:
    # Agent 2 starts with v(-1) = 1.2 > v_max + dv_max: its first QP is infeasible, it applies its fallback
    # (a stop within the rate bounds); the others solve.  Same in both loops.  Agent 4 hears nobody (its
    # reference is its own path).
    u0 = np.zeros((N_TEAM, 2))
    u0[2] = [1.2, 0.0]
    per, team = _team(None, 15, u0=u0, alone=True), _team("batched", 15, u0=u0, alone=True)
    fb = np.asarray(team.fallback)
    assert fb[0].tolist() == [False, False, True, False, False] and not fb[1:].any()
    assert np.array_equal(fb, np.asarray(per.fallback))
    assert np.abs(np.asarray(team.u) - np.asarray(per.u)).max() < TOL
    assert np.abs(np.asarray(team.x) - np.asarray(per.x)).max() < TOL
    assert np.asarray(team.u)[0, 2, 0] == pytest.approx(0.8)  # the fallback: 1.2 - 0.1, clipped to v_max


def test_team_step_reports_its_split() -> None:
    c = UnicycleNMPC(Hp=8, **KW)
    fl = TeamRTI(c)
    p = _problems(c, 3, seed=1)
    got = fl.solve(p["x"], p["ref"], p["up"], p["ur"])
    t = got.timing
    assert t["sweeps"] == got.steps.max()
    assert 0 < t["lin"] and 0 < t["build"] and 0 < t["kernel"]
    assert t["lin"] + t["build"] + t["kernel"] <= t["total"] + 1e-9
    with pytest.raises(team_rti_mod.ParameterError, match="parallel"):
        TeamRTI(c, parallel="gpu")


def test_wrong_shapes_are_refused_by_name() -> None:
    c = UnicycleNMPC(Hp=6, **KW)
    fl = TeamRTI(c)
    p = _problems(c, 3, seed=4)
    with pytest.raises(DimensionError, match="reference"):
        fl.solve(p["x"], p["ref"][:, :5], p["up"])
    with pytest.raises(DimensionError, match="u_prev"):
        fl.solve(p["x"], p["ref"], p["up"][:2])
    with pytest.raises(DimensionError, match="warm_start"):
        fl.solve(p["x"], p["ref"], p["up"], warm_start=[None, None])
    bad = NMPCSolution(np.zeros((5, 3)), np.zeros((4, 2)), np.zeros((4, 0)))
    with pytest.raises(DimensionError, match=r"warm_start\[1\]"):
        fl.solve(p["x"], p["ref"], p["up"], warm_start=[None, bad, None])
    with pytest.raises(DimensionError, match="keys"):
        fl.solve(p["x"], p["ref"], p["up"], keys=[0, 1])


# ----------------------------------------------------------------------------- the team step's array pieces
def _message(agent: int, kind: str, state, plan=None, output=None, output_plan=None):
    from dmpc.messages import StateMessage

    return StateMessage.from_arrays(agent, 3, np.asarray(state, dtype=float), plan, 0.3, kind=kind, output=output,
                                    output_plan=output_plan)  # fmt: skip


@pytest.mark.parametrize("compiled", [True, False])
def test_team_references_equal_each_agents_own_reference(compiled: bool, monkeypatch) -> None:
    """``TeamRTI._references`` against ``team.reference`` per agent, over every kind of message an inbox holds.

    Both forms of the team's sums: the compiled pass (``team_qp.combine_references``) and numpy's.
    """
    from dmpc.controllers.nmpc import team_qp

    monkeypatch.setattr(team_qp, "AVAILABLE", compiled and team_qp.AVAILABLE)
    from dmpc.agent import Agent
    from dmpc.controllers.contract import Inbox
    from dmpc.controllers.nmpc.team import NMPCPlan, reference
    from dmpc.messages import LEADER

    c = UnicycleNMPC(Hp=6, **KW)
    Hp = c.Hp
    rng = np.random.default_rng(21)
    N = 8
    offsets = rng.uniform(-1, 1, (N, 2))

    def poses(n: int) -> np.ndarray:  # a plan of n poses whose headings wind past +-pi
        return np.column_stack([rng.uniform(-3, 3, (n, 2)), np.cumsum(rng.uniform(0.5, 1.5, n)) + 2.5])

    msgs = {
        0: _message(0, "unicycle-nmpc", poses(1)[0], poses(Hp)),  # a team member's broadcast
        1: _message(1, "unicycle-nmpc", poses(1)[0], poses(Hp)),
        2: _message(2, "unicycle-nmpc", poses(1)[0], poses(Hp + 3)),  # another horizon: truncated
        3: _message(3, "unicycle-nmpc", poses(1)[0], poses(2)),  # shorter: the last pose held
        4: _message(4, "unicycle-nmpc", poses(1)[0]),  # no plan: its pose held
        # another kind: its predicted outputs, no headings
        5: _message(
            5,
            "linear-mpc",
            [0.3, -0.2, 0.1, 0.0],
            rng.uniform(-1, 1, (Hp, 4)),
            output=[0.3, -0.2],
            output_plan=rng.uniform(-1, 1, (Hp, 2)),
        ),
        6: _message(6, "linear-mpc", [1.0, 2.0], output=[1.0, 2.0]),  # its output held
    }
    pose_leader = _message(LEADER, "leader", poses(1)[0], poses(Hp))
    point_leader = _message(LEADER, "leader", [0.5, -0.5], rng.uniform(-1, 1, (Hp, 2)))
    hears = [  # (neighbours, leader) of each agent
        ({1: 1.0, 2: 0.5}, pose_leader),
        ({0: 2.0, 3: 1.0, 4: 1.0}, None),
        ({5: 1.0, 6: 0.5}, None),  # no unicycle among the sources: its own predicted headings
        ({}, None),  # alone: its own predicted path
        ({5: 1.0}, point_leader),  # a leader without heading
        ({0: 1.0, 1: 1.0, 5: 3.0}, pose_leader),
        ({}, pose_leader),  # the leader only
        ({6: 1.0, 0: 0.25}, point_leader),
    ]
    agents, inboxes = [], []
    for i, (nb, leader) in enumerate(hears):
        a = Agent(i, c, poses(1)[0], pinning=0.0 if leader is None else 1.5, offsets=offsets if i % 2 else None)
        # agents 3 and 6 have no plan yet (their poses held), the others their predicted paths
        a.plan = None if i in (3, 6) else NMPCPlan(c, a.x, rng.uniform(-0.5, 0.5, (Hp, 2)))
        agents.append(a)
        inboxes.append(Inbox(3, 0.3, {j: (w, msgs[j]) for j, w in nb.items()}, leader))
    fl = TeamRTI(c)
    got = fl._references(agents, inboxes, np.array([a.x for a in agents]))
    for i, (a, inbox) in enumerate(zip(agents, inboxes)):
        want = reference(c, a, inbox).poses
        assert np.abs(got[i] - want).max() < 1e-12, i


def test_batched_plan_states_equal_each_plans_rollout() -> None:
    from dmpc.controllers.nmpc.team import NMPCPlan, PlanBatch
    from dmpc.plants.kinematics import rk4_step

    c = UnicycleNMPC(Hp=7, substeps=2, **KW)
    rng = np.random.default_rng(4)
    xs = rng.uniform(-2, 2, (5, 3))
    Us = rng.uniform(-1, 1, (5, c.Hp, 2))
    batch = PlanBatch()
    plans = [NMPCPlan(c, xs[i], Us[i], batch) for i in range(5)]

    def brute(x, U):  # the array RK4, one stage at a time
        out, p = [], np.asarray(x, dtype=float)
        for u in U:
            p = rk4_step(p, u, c.T, 2)
            out.append(p)
        return np.array(out)

    first = plans[3].states  # reading one plan rolls out every member of its batch
    assert all(p._states is not None for p in plans)
    assert first is plans[3].states
    for i, p in enumerate(plans):
        assert np.abs(p.states - brute(xs[i], Us[i])).max() < 1e-12
    # The shifted plans (from new poses) form the next batch; a plan without a batch rolls out alone.
    x1 = xs + 0.1
    shifted = [p.shifted(x1[i], p.first_input) for i, p in enumerate(plans)]
    assert all(s._states is None for s in shifted)
    alone = NMPCPlan(c, x1[0], shifted[0].inputs.copy())
    assert np.abs(shifted[4].states - brute(x1[4], np.vstack([Us[4][1:], Us[4][-1:]]))).max() < 1e-12
    assert all(s._states is not None for s in shifted)
    assert np.abs(alone.states - shifted[0].states).max() < 1e-12
    assert alone._batch is None


def test_shifted_plans_are_the_shifted_inputs_however_they_are_read() -> None:
    from dmpc.controllers.nmpc.team import NMPCPlan, PlanBatch
    from dmpc.plants.kinematics import rollout

    c = UnicycleNMPC(Hp=6, **KW)
    rng = np.random.default_rng(11)
    xs = rng.uniform(-2, 2, (4, 3))
    Us = rng.uniform(-0.5, 0.5, (4, c.Hp, 2))
    batch = PlanBatch()
    plans = [NMPCPlan(c, xs[i], Us[i], batch) for i in range(4)]
    first = plans[0].first_input
    assert np.array_equal(first, Us[0, 0]) and first is plans[0].first_input  # computed once
    with pytest.raises(ValueError, match="read-only"):
        first[0] = 1.0
    once = [p.shifted(xs[i] + 0.1, p.first_input) for i, p in enumerate(plans)]
    twice = once[2].shifted(xs[2] + 0.2, once[2].first_input)  # shifted again before its inputs were read
    assert np.array_equal(once[1].inputs, np.vstack([Us[1, 1:], Us[1, -1:]]))  # one read alone, the others in the batch
    for i, p in enumerate(once):  # reading one plan's states rolls out the batch (inputs formed there for the rest)
        want = np.vstack([Us[i, 1:], Us[i, -1:]])
        np.testing.assert_allclose(p.states, rollout(xs[i] + 0.1, want, c.T), rtol=0, atol=1e-12)  # array RK4
        assert np.array_equal(p.inputs, want) and np.array_equal(p.first_input, want[0])
    want2 = np.vstack([Us[2, 2:], Us[2, -1:], Us[2, -1:]])
    assert np.array_equal(twice.inputs, want2)
    np.testing.assert_allclose(twice.states, rollout(xs[2] + 0.2, want2, c.T), rtol=0, atol=1e-12)
    alone = NMPCPlan(c, xs[3], Us[3]).shifted(xs[3], Us[3, 0])  # no batch: rolled out alone
    assert alone._batch is None
    assert np.array_equal(alone.states, rollout(xs[3], np.vstack([Us[3, 1:], Us[3, -1:]]), c.T))


def test_the_team_steps_solution_and_info_are_the_dataclasses_built_as_usual() -> None:
    import dataclasses

    from dmpc.controllers.nmpc.solution import NMPCInfo, NMPCSolution
    from dmpc.controllers.nmpc.team_rti import _info, _solution

    X, U, S = np.ones((4, 3)), np.ones((3, 2)), np.zeros((3, 0))
    sol, ref = _solution(X, U, S), NMPCSolution(X, U, S)
    assert vars(sol).keys() == vars(ref).keys() == {f.name for f in dataclasses.fields(NMPCSolution)}
    assert all(getattr(sol, k) is getattr(ref, k) for k in vars(ref))
    args = ("rti_solved", True, 0.01, 2, 1.5, X, 0.0, True, sol, {"fallback": None})
    info, want = _info(*args), NMPCInfo(*args)
    assert vars(info).keys() == vars(want).keys() == {f.name for f in dataclasses.fields(NMPCInfo)}
    assert all(getattr(info, k) is getattr(want, k) for k in vars(want))
    for obj in (sol, info):  # still frozen, and nothing the usual __init__ would run is skipped
        assert not hasattr(type(obj), "__post_init__")
        with pytest.raises(dataclasses.FrozenInstanceError):
            obj.X = None  # type: ignore[misc]


def test_rollouts_of_many_poses_equal_each_rollout() -> None:
    from dmpc.errors import DimensionError as DimErr
    from dmpc.plants.kinematics import rk4_step, rollout, rollouts

    rng = np.random.default_rng(9)
    x0 = rng.uniform(-3, 3, (6, 3))
    u = rng.uniform(-2, 2, (6, 9, 2))
    u[2, :, 1] = 0.0  # straight lines
    for sub in (1, 3):
        got = rollouts(x0, u, 0.2, sub)
        assert got.shape == (6, 9, 3)
        for i in range(6):
            assert np.abs(got[i] - rollout(x0[i], u[i], 0.2, sub)).max() < 1e-12
        # against the array RK4 of all poses, stage by stage
        p = x0.copy()
        for k in range(9):
            p = rk4_step(p, u[:, k], 0.2, sub)
            assert np.abs(got[:, k] - p).max() < 1e-12
    assert rollouts(np.zeros((0, 3)), np.zeros((0, 4, 2)), 0.1).shape == (0, 4, 3)
    with pytest.raises(DimErr, match=r"x0 \(N, 3\) and u \(N, K, 2\)"):
        rollouts(x0, u[:3], 0.1)


def test_the_plant_of_one_pose_equals_the_array_plant() -> None:
    from dmpc.plants.kinematics import exact_pose, exact_step
    from dmpc.plants.unicycle import UnicyclePlant

    rng = np.random.default_rng(12)
    x = rng.uniform(-5, 5, (300, 3))
    u = rng.uniform(-1, 1, (300, 2))
    u[::3, 1] = rng.uniform(-1e-10, 1e-10, 100)  # the straight-line limit
    u[::7, 1] = 0.0
    plant = UnicyclePlant()
    batch = plant.step(0.0, 0.1, x, u)
    for i in range(300):
        one = plant.step(0.0, 0.1, x[i], u[i])
        assert one.shape == (3,) and one.dtype == np.float64
        assert np.array_equal(one, exact_step(x[i], u[i], 0.1))  # the same arithmetic, bit for bit
        assert np.abs(one - batch[i]).max() < 1e-12
        assert np.array_equal(exact_pose(x[i].tolist(), u[i].tolist(), 0.1), one)
    # the arc: a quarter circle of radius v / omega
    end = plant.step(0.0, np.pi / 2, np.zeros(3), np.array([1.0, 1.0]))
    assert np.allclose(end, [1.0, 1.0, np.pi / 2], atol=1e-12)
    assert np.isnan(plant.step(0.0, 0.1, np.array([np.nan, 0.0, 0.0]), np.ones(2))[0])


def test_the_line_circle_leader_interpolates_its_grid() -> None:
    from dmpc.plants.kinematics import rk4_step

    pose = line_circle_pose(3.0, dt=1e-2)
    # the grid integrated independently (the reference's own definition: RK4 at the midpoint omega)
    from dmpc.scenarios.references import line_circle_omega

    omega, _ = line_circle_omega(0.3, 1.0, 6.0, 1.0)
    n = int(np.ceil(8.0 / 1e-2)) + 1
    grid = np.arange(n) * 1e-2
    P = np.zeros((n, 3))
    for k in range(n - 1):
        P[k + 1] = rk4_step(P[k], np.array([0.3, omega(grid[k] + 5e-3)]), 1e-2)
    for t in (-1.0, 0.0, 0.005, 1.234, 5.5, 7.99, 100.0):
        tt = min(max(t, 0.0), grid[-1])
        want = [np.interp(tt, grid, P[:, c]) for c in range(3)]
        assert np.array_equal(pose(t), want)
    assert np.isnan(pose(float("nan"))).all()


def test_one_team_step_with_coupled_weights_equals_the_per_agent_rti() -> None:
    # A stage weight with off-diagonal terms (the block products of the condensing, not the diagonal shortcut).
    Q = np.array([[10.0, 2.0, 0.5], [2.0, 8.0, -1.0], [0.5, -1.0, 1.0]])
    c = UnicycleNMPC(Hp=8, Q=Q, Qf=2.0 * Q, **KW)
    assert c.batch_decider().rti._wd is None
    p = _problems(c, 4, seed=17)
    rng = np.random.default_rng(3)
    own = rng.uniform(-2, 2, (4, c.Hp, 2))
    cw = np.array([0.0, 5.0, 1.0, 0.0])
    got = TeamRTI(c).solve(p["x"], p["ref"], p["up"], p["ur"], None, own, cw)
    for i, (U, info) in enumerate(_per_agent(c, p["x"], p["ref"], p["up"], p["ur"], None, own, cw)):
        assert got.success[i] and info.success and got.status[i] == info.status
        assert np.abs(got.U[i] - U).max() < TOL
        assert got.cost[i] == pytest.approx(info.cost, rel=1e-10)


# ----------------------------------------------------------------------------- the names before "fleet" meant processes
def test_the_old_fleet_names_warn_and_still_work() -> None:
    import importlib
    import sys

    from dmpc.controllers.nmpc import team_rti

    sys.modules.pop("dmpc.controllers.nmpc.fleet", None)  # the module warns when it is imported
    with pytest.warns(DeprecationWarning, match=r"dmpc\.controllers\.nmpc\.team_rti.*FleetRTI is now TeamRTI"):
        old = importlib.import_module("dmpc.controllers.nmpc.fleet")
    with pytest.warns(DeprecationWarning, match=r"fleet\.FleetRTI is now dmpc\.controllers\.nmpc\.team_rti\.TeamRTI"):
        FleetRTI = old.FleetRTI
    with pytest.warns(DeprecationWarning, match=r"FleetStep is now .*TeamRTIStep"):
        assert old.FleetStep is team_rti.TeamRTIStep
    assert FleetRTI is TeamRTI and old.TeamRTI is TeamRTI and old.kernel_solver is team_rti.kernel_solver
    with pytest.raises(AttributeError):
        old.NoSuchName  # noqa: B018
    # The old class still runs the step: the per-agent RTI to rounding.
    c = UnicycleNMPC(Hp=6, **KW)
    p = _problems(c, 2, seed=6)
    got = FleetRTI(c).solve(p["x"], p["ref"], p["up"], p["ur"])
    for i, (U, info) in enumerate(_per_agent(c, p["x"], p["ref"], p["up"], p["ur"])):
        assert got.status[i] == info.status and np.abs(got.U[i] - U).max() < TOL


def test_the_batched_strategy_names_its_team_step_and_warns_on_the_old_name() -> None:
    from dmpc.strategies import Batched

    x0 = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    c = UnicycleNMPC(Hp=6, **KW)
    strategy = Batched()
    run = dmpc.simulate(c, graphs.ring(2), x0, 2, strategy=strategy)
    assert isinstance(strategy.team_step, TeamRTI)
    with pytest.warns(DeprecationWarning, match=r"Batched\.fleet is now Batched\.team_step"):
        assert strategy.fleet is strategy.team_step
    assert run.meta["strategy"]["team_step"]["type"] == "TeamRTI"
    assert Batched().team_step is None  # not bound: no team step yet


def test_a_result_saved_with_the_old_fleet_key_loads(tmp_path) -> None:
    """A result whose ``meta["strategy"]`` holds the team step under ``"fleet"`` (saved before the rename)."""
    import dataclasses
    import json

    x0 = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    run = dmpc.simulate(UnicycleNMPC(Hp=6, **KW), graphs.ring(2), x0, 3, strategy="batched")
    strategy = run.meta["strategy"]
    old = {k: v for k, v in strategy.items() if k != "team_step"}
    old["fleet"] = {**strategy["team_step"], "type": "FleetRTI"}  # what the old code wrote
    dataclasses.replace(run, meta={**run.meta, "strategy": old}).save(tmp_path / "old")
    saved = json.loads((tmp_path / "old" / "meta.json").read_text())
    assert "team_step" not in saved["meta"]["strategy"] and saved["meta"]["strategy"]["fleet"]["type"] == "FleetRTI"
    back = dmpc.load(tmp_path / "old")
    assert back.meta["strategy"]["fleet"] == old["fleet"]  # the old key is kept, for the scripts that read it
    assert back.meta["strategy"]["team_step"] == old["fleet"]  # and read under the new one
    assert np.array_equal(np.asarray(back.x), np.asarray(run.x))
    # a result saved with the new key loads as it was saved
    run.save(tmp_path / "new")
    assert dmpc.load(tmp_path / "new").meta["strategy"] == json.loads(json.dumps(strategy))


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::dmpc.errors.FallbackWarning")  # one step of four agents falls back, by design
def test_batched_plan_states_hold_through_a_step_where_every_member_falls_back(monkeypatch) -> None:
    """Every broadcast plan is the rollout of its inputs, also for the shifted plans applied as fallbacks."""
    from dmpc.plants.kinematics import rk4_step

    FAIL = 4
    state = {"fail": False}
    real = team_rti_mod.kernel_solver

    def failing_kernel(kernel: str = "auto"):
        solve, name = real(kernel)

        def maybe(*args, **kwargs):
            if state["fail"]:
                raise RuntimeError("kernel down for one step")
            return solve(*args, **kwargs)

        return maybe, name

    monkeypatch.setattr(team_rti_mod, "kernel_solver", failing_kernel)
    c = UnicycleNMPC(Hp=8, consistency=5.0, solver_options={"dmpc.fallback": "none"}, **KW)

    def brute(x, U):
        out, p = [], np.asarray(x, dtype=float)
        for u in U:
            p = rk4_step(p, u, c.T, c.settings.substeps)
            out.append(p)
        return np.array(out)

    seen: dict = {}
    checked = []

    def hook(k, agent, decision):
        if agent.plan is not None:  # the plan the agent broadcast at k: its states are its rollout from x(k)
            assert np.array_equal(agent.plan.x, agent.x)
            checked.append(np.abs(agent.plan.states - brute(agent.plan.x, agent.plan.inputs)).max())
        if k == FAIL - 1:
            seen[agent.id] = decision.plan.inputs.copy()
            state["fail"] = True
        if k == FAIL:
            state["fail"] = False
            assert decision.fallback and decision.plan is agent.plan  # the shifted plan, applied
            assert np.array_equal(decision.plan.first_input, seen[agent.id][1])

    N = 4
    offsets = np.column_stack([np.zeros(N), np.linspace(-1.0, 1.0, N)])
    x0 = np.column_stack([-0.5 * np.ones(N), np.linspace(-1.0, 1.0, N), np.zeros(N)])
    team = dmpc.TeamOptions(leader=line_circle_pose(10.0), pinning=np.ones(N), offsets=offsets)
    run = dmpc.simulate(c, graphs.ring(N), x0, 8, team, strategy="batched", hooks=[hook])
    fb = np.asarray(run.fallback)
    assert fb[FAIL].all() and not np.delete(fb, FAIL, axis=0).any()
    assert set(np.asarray(run.status)[FAIL].tolist()) == {"rti_qp_failed"}
    assert len(checked) == 7 * N and max(checked) < 1e-12


def test_the_team_hessians_are_symmetric_to_the_last_bit_and_equal_the_per_agent_ones(monkeypatch) -> None:
    # The team builds 2 (G' W G + W_u) as X X' + 2 W_u (one symmetric product per member); reference: the
    # Hessians of the per-agent mode's first QPs (its own dense product, given to DAQP), from the same cold start.
    import daqp

    from solvers import kernel

    c = UnicycleNMPC(Hp=8, **KW)
    fl = TeamRTI(c)
    p = _problems(c, 4, seed=29)
    own = np.random.default_rng(2).uniform(-2, 2, (4, c.Hp, 2))
    cw = np.array([0.0, 5.0, 1.0, 0.0])
    team_H, agent_H = [], []
    solve_batch, daqp_solve = fl.solve_batch, daqp.solve

    def spy_team(H, f, A, lo, hi, working=None):
        team_H.append(H.copy())
        assert kernel._check_batch(H, f, A, lo, hi, working)[0] is H  # symmetric: used as given, no copy
        return solve_batch(H, f, A, lo, hi, working=working)

    def spy_agent(H, *args, **kwargs):
        agent_H.append(np.array(H, copy=True))
        return daqp_solve(H, *args, **kwargs)

    monkeypatch.setattr(fl, "solve_batch", spy_team)
    monkeypatch.setattr(daqp, "solve", spy_agent)
    got = fl.solve(p["x"], p["ref"], p["up"], p["ur"], None, own, cw)
    firsts = []
    for i in range(4):
        agent_H.clear()
        _per_agent(c, p["x"][i : i + 1], p["ref"][i : i + 1], p["up"][i : i + 1], p["ur"][i : i + 1], None,
                   own[i : i + 1], cw[i : i + 1])  # fmt: skip
        firsts.append(agent_H[0])
    assert got.success.all()
    H0 = team_H[0]
    assert np.array_equal(H0, H0.transpose(0, 2, 1))
    for i in range(4):
        assert np.abs(H0[i] - firsts[i]).max() <= 1e-12 * np.abs(firsts[i]).max()
