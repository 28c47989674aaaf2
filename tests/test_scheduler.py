"""The synchronous DMPC loop: Jacobi updates, constraints, fallbacks, warm starts, leader-follower, persistence."""

import warnings

import numpy as np
import pytest
from tolerances import FEASIBILITY

import dmpc
import solvers
from dmpc import graphs, models
from dmpc.errors import DimensionError, GraphError, NoSpanningTreeWarning, ParameterError
from solvers.base import FAILED, SOLVED, Solution

X0_SI = [[50.0], [-35.0], [60.0], [-200.0]]
X0_DI = [[10.0, 0.0], [0.0, 0.0], [-2.0, 0.0], [6.0, 0.0]]


def thesis_topology():
    return graphs.periodic(graphs.thesis_ch3_switching(), dwell=1)


def di_state(T=0.1, dim=1):
    """The thesis's double integrator, sharing the whole state as (3.14) does."""
    return models.double_integrator(T, dim, output="state")


def step_agent(agent, inbox):
    """One step of one agent outside the loop: decide, move with its own plant, commit."""
    decision = agent.decide(inbox)
    x_next = agent.controller.plant().step(0.0, agent.controller.T, agent.x, decision.plan.first_input)
    return agent.commit(decision, x_next)


def test_jacobi_update_uses_only_neighbour_states_at_k():
    """Recompute every input from the recorded states at k and the active graph, outside the scheduler."""
    mpc = dmpc.CondensedMPC(di_state(), Hp=6, Hu=2, u_bounds=(-2, 2))
    topo = thesis_topology()
    res = dmpc.simulate(mpc, topo, X0_DI, steps=25)
    check = dmpc.CondensedMPC(di_state(), Hp=6, Hu=2, u_bounds=(-2, 2))
    u_prev = np.zeros((4, 1))
    for k in range(25):
        adj = graphs.thesis_ch3_switching()[k % 3]
        assert res.graph_index[k] == k % 3
        for i in range(4):
            nbrs = [j for j in range(4) if adj[i, j] > 0]
            ref = (res.x[k, i] + sum(res.x[k, j] for j in nbrs)) / (len(nbrs) + 1)  # thesis (3.14)
            plan, _ = check.solve(res.x[k, i], u_prev[i], ref, solver="qpsolvers:quadprog")
            np.testing.assert_allclose(res.u[k, i], u_prev[i] + plan[0], atol=1e-5)
        u_prev = res.u[k]
        # the recorded states obey the model
        np.testing.assert_allclose(res.x[k + 1], res.x[k] @ mpc.model.A.T + res.u[k] @ mpc.model.B.T, atol=1e-12)


@pytest.mark.parametrize(
    ("form", "solver", "soft"),
    [("incremental", "daqp", True), ("positional", "daqp", True), ("incremental", "osqp", False),
     ("positional", "osqp", False)],
)  # fmt: skip
def test_constraints_hold_along_closed_loop(form, solver, soft):
    mpc = dmpc.CondensedMPC(di_state(), Hp=10, Hu=4, form=form, u_bounds=(-0.5, 0.5),
                            du_bounds=(-0.1, 0.1), x_bounds=([-20, -0.8], [20, 0.8]), soft_state=soft)  # fmt: skip
    res = dmpc.simulate(mpc, thesis_topology(), X0_DI, steps=150, options=dmpc.TeamOptions(solver=solver))
    assert np.all(res.fallback == False)  # noqa: E712
    assert np.abs(res.u).max() <= 0.5 + FEASIBILITY
    assert np.abs(res.du).max() <= 0.1 + FEASIBILITY
    assert np.abs(res.x[:, :, 1]).max() <= 0.8 + 1e-3  # soft bound, feasible from this start
    assert all(v <= 1e-3 for v in res.constraint_violations().values())
    assert np.abs(res.u).max() > 0.45  # the input bound was actually reached


class FlakyBackend:
    """Wraps OSQP and fails on chosen calls, returning garbage (NaN) as 'solved' on others."""

    name = "flaky"

    def __init__(self, fail_calls=(), nan_calls=()):
        self.inner = solvers.make("osqp")
        self.calls = 0
        self.fail_calls, self.nan_calls = set(fail_calls), set(nan_calls)

    def setup(self, P, C):
        self.inner.setup(P, C)
        self.nc = C.shape[0]

    def solve(self, q, l, u, warm=True):
        self.calls += 1
        sol = self.inner.solve(q, l, u, warm)
        if self.calls in self.fail_calls:
            return Solution(sol.z * np.nan, sol.y, FAILED, found=False)
        if self.calls in self.nan_calls:
            return solvers.base.finalize(Solution(np.full_like(sol.z, np.nan), sol.y, SOLVED))
        return sol


@pytest.fixture
def flaky_registered():
    solvers.register(solvers.BackendInfo("flaky", lambda **kw: FlakyBackend(**kw)))
    yield
    solvers.registry._BACKENDS.pop("flaky", None)


@pytest.mark.parametrize("form", ["incremental", "positional"])
def test_solver_failure_falls_back_to_shifted_plan(flaky_registered, form):
    mpc = dmpc.CondensedMPC(di_state(), Hp=8, Hu=4, form=form, u_bounds=(-1, 1))
    agent = dmpc.Agent(0, mpc, [5.0, 0.0], solver="flaky", solver_settings={"fail_calls": (2,), "nan_calls": (3,)})
    inbox = dmpc.Inbox(0, 0.0, {1: (1.0, dmpc.StateMessage.from_arrays(1, 0, np.zeros(2)))})
    first = step_agent(agent, inbox)
    plan1 = agent.plan.decision.copy()  # the first plan, already shifted by one step
    assert not first.fallback
    second = step_agent(agent, inbox)  # solver reports failure
    assert second.fallback and second.status == "failed"
    expected = first.u + plan1[0] if form == "incremental" else plan1[0]
    np.testing.assert_allclose(second.u, expected)
    plan2 = agent.plan.decision.copy()
    third = step_agent(agent, inbox)  # solver returns NaN claiming success: must be caught too
    assert third.fallback and third.status == "failed"
    expected = second.u + plan2[0] if form == "incremental" else plan2[0]
    np.testing.assert_allclose(third.u, expected)
    assert np.all(np.isfinite(agent.x))


def test_failures_never_stop_a_run_and_are_recorded():
    # max_iter=1 makes OSQP fail most steps: the run must go on, holding or shifting plans.
    mpc = dmpc.CondensedMPC(di_state(), Hp=10, Hu=3, u_bounds=(-1, 1),
                            solver_settings={"osqp": {"max_iter": 1, "polishing": False}})  # fmt: skip
    with pytest.warns(dmpc.FallbackWarning, match="of the decisions fell back"):
        res = dmpc.simulate(mpc, thesis_topology(), X0_DI, steps=40)
    assert res.solver_failures() > 0 and res.summary()["fallback_share"] > 0.1
    assert set(np.unique(res.status[res.fallback])) <= {"max_iter", "failed", "solved_inaccurate"}
    assert np.all(np.isfinite(res.x))
    assert np.abs(res.u).max() <= 1 + 1e-9


def test_warm_start_is_used_by_the_persistent_workspace():
    """One agent's OSQP workspace is set up once and re-solves a slowly varying QP sequence from the last iterate."""
    mpc = dmpc.CondensedMPC(di_state(), Hp=10, Hu=5, u_bounds=(-1.0, 1.0), du_bounds=(-0.2, 0.2),
                            solver_settings={"osqp": {"check_termination": 1}})  # fmt: skip
    ws = mpc.workspace("osqp")
    backend = ws.backend
    states = [np.array([10.0 - 0.01 * k, -0.01]) for k in range(20)]  # slowly moving state: similar QPs
    warm = [ws.solve(x, [0.0], [0.0, 0.0], warm=True)[1].iterations for x in states]
    cold = [ws.solve(x, [0.0], [0.0, 0.0], warm=False)[1].iterations for x in states]
    assert ws.backend is backend and backend._solver is not None  # one OSQP object for the whole sequence
    assert np.mean(warm[1:]) < 0.6 * np.mean(cold[1:])


def test_leader_follower_tracks_a_moving_leader():
    model = di_state()
    mpc = dmpc.CondensedMPC(model, Hp=10, Hu=3, Q=[10.0, 1.0], u_bounds=(-3, 3))
    leader = lambda t: np.array([2.0 + 0.5 * t, 0.5])  # noqa: E731  constant-velocity reference
    held_opts = dmpc.TeamOptions(leader=leader, pinning=[1.0, 0, 0, 0])
    held = dmpc.simulate(mpc, graphs.chain(4), X0_DI, 400, held_opts)  # thesis reference: current states, held
    plans = dmpc.simulate(mpc, graphs.chain(4), X0_DI, 400, held_opts.replace(exchange="plan"))
    np.testing.assert_allclose(plans.leader[-1], leader(40.0))
    # With states only, the chain lags the moving leader by a constant (velocity times the averaging delay);
    # the velocities still agree with the leader's.
    lag = held.tracking_error([0])[-50:]
    assert lag.max() - lag.min() < 1e-3 and lag.max() > 0.1
    assert held.tracking_error([1])[-50:].max() < 1e-3
    # Exchanging predicted trajectories removes the lag: full leader-follower consensus.
    err = plans.tracking_error()
    assert err[0] > 5 and err[-50:].max() < 1e-2 * lag.max()
    assert np.isfinite(plans.consensus_time(0.01, measure="tracking"))


def test_lossy_delayed_channel_still_reaches_consensus_and_is_reproducible():
    mpc = dmpc.CondensedMPC(models.single_integrator(0.1), Hp=6, Hu=2)
    ch = dmpc.Channel(loss=0.3, delay=2, seed=7)
    a = dmpc.simulate(mpc, thesis_topology(), X0_SI, steps=600, channel=ch)
    b = dmpc.simulate(mpc, thesis_topology(), X0_SI, steps=600, channel=ch)
    ideal = dmpc.simulate(mpc, thesis_topology(), X0_SI, steps=600)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.allclose(a.x[:50], ideal.x[:50])
    assert a.spread()[-1] < 1e-3 * a.spread()[0]


def test_save_and_load_round_trip(tmp_path):
    mpc = dmpc.CondensedMPC(models.double_integrator(0.1), Hp=5, Hu=2, u_bounds=(-1, 1))
    res = dmpc.simulate(mpc, thesis_topology(), X0_DI, steps=20, seed=3, label="rt")
    res.save(tmp_path / "run")
    back = dmpc.load(tmp_path / "run")
    assert type(back) is type(res) and back.kind == res.kind == "linear-mpc"
    for name in ("t", "x", "y", "u", "du", "graph_index", "solve_time", "iterations", "fallback", "status"):
        np.testing.assert_array_equal(getattr(back, name), getattr(res, name))
    assert back.T == res.T and back.meta["seed"] == 3 and back.meta["controller"]["Hp"] == 5
    assert back.meta["controller"]["Q"] == [[1.0, 0.0], [0.0, 1.0]]  # numbers stay numbers in meta.json
    assert back.consensus_time(0.5, [0]) == res.consensus_time(0.5, [0])
    import json

    doc = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert {"numpy", "osqp", "python"} <= set(doc["versions"]) and doc["seed"] == 3


def test_message_serialisation_round_trip():
    msg = dmpc.StateMessage.from_arrays(3, 17, np.array([1.5, -2.0]), np.arange(6.0).reshape(3, 2), 1.7)
    assert dmpc.StateMessage.from_bytes(msg.to_bytes()) == msg
    full = dmpc.StateMessage.from_arrays(
        2,
        4,
        np.array([1.0, 0.1]),
        np.ones((3, 2)),
        0.4,
        output=np.array([1.0]),
        output_plan=np.ones((3, 1)),
        kind="linear-mpc",
        extras={"estimate": [0.5]},
    )
    back = dmpc.StateMessage.from_bytes(full.to_bytes())
    assert back == full and back.extra("estimate").tolist() == [0.5] and back.output_array.tolist() == [1.0]


def test_metrics_against_hand_computation():
    mpc = dmpc.CondensedMPC(models.single_integrator(0.1), Hp=3, Hu=2)
    res = dmpc.simulate(mpc, thesis_topology(), X0_SI, steps=5)
    assert res.spread()[0] == pytest.approx(260.0)  # 60 - (-200)
    assert res.disagreement()[0] == pytest.approx(200 - 31.25)  # |-200 - mean|, mean = -31.25
    assert res.input_energy() == pytest.approx(0.1 * np.sum(res.u**2))


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"x0": [[1.0], [2.0]]}, DimensionError, r"x0 must have shape \(4, 1\), got shape \(2, 1\)"),
        ({"x0": [[1.0], [np.nan], [0.0], [0.0]]}, ParameterError, "x0 must be finite"),
        ({"steps": 0}, ParameterError, r"steps must be in 1\.\.1000000000, got 0"),
        ({"leader": [0.0]}, ParameterError, r"pinning \(b_i, shape \(N,\)\) is required with leader="),
        ({"leader": [0.0], "pinning": [0, 0, 0, 0]}, GraphError, "pinning must pin at least one follower"),
        ({"pinning": [1, 0, 0, 0]}, ParameterError, "pinning was given without leader="),
        ({"u0": [[0.0, 1.0]] * 4}, DimensionError, r"u0 must have shape \(4, 1\), got shape \(4, 2\)"),
    ],
)
def test_simulate_validation(kwargs, error, match):
    mpc = dmpc.CondensedMPC(models.single_integrator(0.1), Hp=3, Hu=2)
    args = {"x0": X0_SI, "steps": 3}
    args.update({k: kwargs[k] for k in kwargs if k in args})
    options = {k: v for k, v in kwargs.items() if k not in args}
    with pytest.raises(error, match=match):
        dmpc.simulate(mpc, thesis_topology(), **args, options=dmpc.TeamOptions(**options))


def test_batched_needs_shared_controller():
    mpc = [dmpc.CondensedMPC(models.single_integrator(0.1), Hp=3, Hu=2, u_bounds=(-1, 1)) for _ in range(4)]
    with pytest.raises(ParameterError, match="needs one CondensedMPC shared by all agents"):
        dmpc.simulate(mpc, thesis_topology(), X0_SI, steps=2, strategy="batched")


def test_constant_disturbance_offset_and_its_removal():
    """A constant matched disturbance leaves a tracking offset unless the agents estimate it.

    The thesis credits the Delta-u cost with integral action (3.3.2). With state feedback and no
    disturbance model neither form is offset-free. With the one-step disturbance estimate the
    incremental form is; the positional form is not, because its cost penalises the input level
    that must cancel the disturbance.
    """
    d = lambda t, x: np.full((4, 1), 0.5)  # noqa: E731
    options = dmpc.TeamOptions(leader=[1.0], pinning=[1.0, 0, 0, 0], disturbance=d)
    final = {}
    for form in ("incremental", "positional"):
        mpc = dmpc.CondensedMPC(models.single_integrator(0.1), Hp=10, Hu=3, form=form)
        for est in (False, True):
            run = dmpc.simulate(mpc, graphs.chain(4), X0_SI, 600, options.replace(estimate_disturbance=est))
            final[form, est] = run.tracking_error()[-20:]
    assert final["incremental", False].min() > 0.1
    assert final["incremental", True].max() < 1e-6
    assert final["positional", False].min() > 0.1 and final["positional", True].min() > 0.1


def test_disturbance_shape_is_checked():
    mpc = dmpc.CondensedMPC(models.single_integrator(0.1), Hp=3, Hu=2)
    with pytest.raises(DimensionError, match=r"disturbance\(t, x\) must return an array of shape \(4, 1\)"):
        dmpc.simulate(
            mpc, thesis_topology(), X0_SI, steps=2, options=dmpc.TeamOptions(disturbance=lambda t, x: np.zeros(4))
        )


def test_batched_fleet_solver_reproduces_per_agent_daqp():
    mpc = dmpc.CondensedMPC(di_state(dim=2), Hp=10, Hu=5, u_bounds=(-0.5, 0.5), du_bounds=(-0.1, 0.1))
    rng = np.random.default_rng(4)
    x0 = np.hstack([rng.uniform(-10, 10, size=(12, 2)), np.zeros((12, 2))])
    topo = graphs.random_switching([graphs.ring(12), graphs.chain(12), graphs.star(12, 3)], seed=2)
    batched = dmpc.simulate(mpc, topo, x0, steps=60, strategy="batched")
    daqp = dmpc.simulate(mpc, topo, x0, steps=60, options=dmpc.TeamOptions(solver="daqp"))
    assert not batched.fallback.any()
    np.testing.assert_allclose(batched.u, daqp.u, atol=1e-8)
    np.testing.assert_allclose(batched.x, daqp.x, atol=1e-8)
    assert np.abs(batched.u).max() > 0.49  # bounds were active along the run


def test_leader_followers_without_links_warn_only_when_the_leader_misses_someone():
    """Every follower pinned: no warning for the empty follower graph; one follower unpinned: the leader check warns."""
    mpc = dmpc.CondensedMPC(models.single_integrator(T=0.1), Hp=3, Hu=1)
    empty = np.zeros((3, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("error", NoSpanningTreeWarning)
        res = dmpc.simulate(
            mpc, empty, [[1.0], [2.0], [3.0]], 5, dmpc.TeamOptions(leader=np.zeros(1), pinning=[1, 1, 1])
        )
    assert np.all(np.abs(res.x[-1]) < np.abs(res.x[0]))
    with pytest.warns(NoSpanningTreeWarning, match="leader does not reach every follower"):
        dmpc.simulate(mpc, empty, [[1.0], [2.0], [3.0]], 5, dmpc.TeamOptions(leader=np.zeros(1), pinning=[1, 1, 0]))
    with pytest.warns(NoSpanningTreeWarning, match="no directed spanning tree"):
        dmpc.simulate(mpc, empty, [[1.0], [2.0], [3.0]], 5)
