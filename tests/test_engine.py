"""The array engine (dmpc.engine): which engine runs a team, what it refuses, and what it records.

The reference is always the per-agent loop (``engine="agents"``) with the same exact solver; the random
teams of ``test_engine_properties.py`` cover the combinations, these tests the named cases (the non-finite
policy, controller groups, the batch of runs, the record's layout, the choice and its refusals).
"""

from __future__ import annotations

import dataclasses
import re
import warnings

import numpy as np
import pytest
from test_engine_properties import EXACT, assert_same_run

import dmpc
from dmpc import graphs, models, studies
from dmpc.errors import DimensionError, NonFiniteError, ParameterError
from dmpc.messages import StateMessage
from dmpc.options import TEAM_OPTIONS
from dmpc.scenarios import fault_matrix as fm
from dmpc.strategies import PerAgent

X0_SI = [[50.0], [-35.0], [60.0], [-200.0]]


def thesis_topology():
    return graphs.periodic(graphs.thesis_ch3_switching())


def di2(**kw) -> dmpc.CondensedMPC:
    return dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), 8, 3, u_bounds=(-1, 1), du_bounds=(-0.3, 0.3),
                             **kw)  # fmt: skip


def di2_x0(N: int, seed: int = 0) -> np.ndarray:
    return np.hstack([np.random.default_rng(seed).uniform(-5, 5, (N, 2)), np.zeros((N, 2))])


def both(*args, solver="daqp", **kw):
    """Run on both engines; ``kw`` holds the team options (as TeamOptions fields) and dmpc.simulate's arguments."""
    options = dmpc.TeamOptions(solver=solver, **{k: kw.pop(k) for k in list(kw) if k in TEAM_OPTIONS})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = dmpc.simulate(*args, options=options, engine="arrays", progress=False, **kw)
        b = dmpc.simulate(*args, options=options, engine="agents", progress=False, **kw)
    return a, b


# ----------------------------------------------------------------------------- the automatic choice
DAQP, OSQP = dmpc.TeamOptions(solver="daqp"), dmpc.TeamOptions(solver="osqp")
OSQP_SETTINGS = dmpc.TeamOptions(solver_settings={"eps_abs": 1e-6})  # settings of the default OSQP


@pytest.mark.parametrize(
    ("make", "kwargs", "engine"),
    [
        (lambda: dmpc.CondensedMPC(models.single_integrator(0.1), 6, 2), {}, "arrays"),  # unconstrained: exact gain
        (lambda: dmpc.CondensedMPC(models.single_integrator(0.1), 6, 2), {"options": OSQP}, "arrays"),  # still
        (lambda: di2(), {}, "arrays"),  # no solver named: the compiled kernel
        (lambda: di2(), {"strategy": "batched"}, "arrays"),  # the array engine's own batched solve
        (lambda: di2(), {"options": DAQP}, "arrays"),
        (lambda: di2(), {"options": OSQP}, "agents"),  # an iterative solver named: its per-agent numbers
        (lambda: di2(), {"options": OSQP_SETTINGS}, "agents"),  # settings of the default OSQP
        (lambda: di2(), {"hooks": [lambda k, a, d: None]}, "agents"),
        (lambda: di2(), {"strategy": PerAgent()}, "agents"),
        (lambda: [di2(), di2(Qf=2.0), di2(), di2(Qf=2.0)], {}, "arrays"),  # two groups of shared controllers
    ],
)
def test_the_automatic_choice_and_meta_engine(make, kwargs, engine):
    x0 = X0_SI if isinstance(make(), dmpc.CondensedMPC) and make().n == 1 else di2_x0(4)
    res = dmpc.simulate(make(), thesis_topology(), x0, 3, progress=False, **kwargs)
    assert res.meta["engine"] == engine
    assert res.meta["strategy"]["type"] == ("TeamArrays" if engine == "arrays" else res.meta["strategy"]["type"])
    forced = dmpc.simulate(make(), thesis_topology(), x0, 3, progress=False, engine="agents", **kwargs)
    assert forced.meta["engine"] == "agents"


@pytest.mark.parametrize(
    ("controllers", "kwargs", "reason"),
    [
        (lambda: di2(), {"hooks": [lambda k, a, d: None]}, "hooks= are called with every agent's decision"),
        (lambda: di2(), {"strategy": "per-agent"}, "a team strategy was given"),
        (lambda: [di2() for _ in range(4)], {"strategy": "batched"}, "needs one CondensedMPC shared by all agents"),
        (lambda: di2(), {"strategy": "batched", "options": DAQP}, "strategy='batched' beside solver='daqp'"),
        (lambda: [dmpc.CondensedMPC(models.double_integrator(0.1 * (1 + (i % 2)), dim=2), 8, 3) for i in range(4)],
         {}, r"the controllers differ in T \(\[0.1, 0.2\]\)"),
        (lambda: [dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), 3, 1, u_bounds=(-1 - 0.1 * i, 1))
                  for i in range(20)], {"topology": graphs.fixed(graphs.ring(20))}, "20 different controllers"),
    ],
)  # fmt: skip
def test_engine_arrays_refuses_a_team_it_cannot_run_and_says_why(controllers, kwargs, reason):
    kwargs = dict(kwargs)
    topology = kwargs.pop("topology", thesis_topology())
    ctrls = controllers()
    N = topology.n_agents
    x0 = di2_x0(N)
    with pytest.raises(ParameterError, match=f"engine='arrays' cannot run this team: .*{reason}"):
        dmpc.simulate(ctrls, topology, x0, 3, engine="arrays", progress=False, **kwargs)


@pytest.mark.nmpc
def test_engine_arrays_refuses_other_controller_kinds():
    nmpc = dmpc.UnicycleNMPC(Hp=4)
    x0 = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    with pytest.raises(ParameterError, match=r"agent 0 has a UnicycleNMPC \(the array engine steps teams of Condens"):
        dmpc.simulate(nmpc, graphs.ring(3), x0, 2, engine="arrays", progress=False)
    assert dmpc.simulate(nmpc, graphs.ring(3), x0, 2, progress=False).meta["engine"] == "agents"


def test_unknown_engine_is_refused():
    mpc = dmpc.CondensedMPC(models.single_integrator(0.1), 3, 2)
    with pytest.raises(ParameterError, match=r"engine must be 'agents', 'arrays' or None .*got 'numpy'"):
        dmpc.simulate(mpc, thesis_topology(), X0_SI, 3, engine="numpy")


def test_iterative_solver_forced_onto_arrays_runs_per_agent_there():
    """engine='arrays' with solver='osqp': each agent's own OSQP workspace, called with the batched vectors."""
    a, b = both(di2(), graphs.ring(5), di2_x0(5), steps=40, solver="osqp")
    assert a.meta["strategy"]["groups"] == [{"agents": 5, "solver": "osqp per agent"}]
    np.testing.assert_allclose(a.x, b.x, atol=1e-8)
    np.testing.assert_array_equal(a.status, b.status)


# ----------------------------------------------------------------------------- the record and the meta
def test_meta_x0_is_the_initial_state_on_both_engines():
    """meta["x0"] is what the run started from (the per-agent path used to record the final states)."""
    mpc = dmpc.CondensedMPC(models.single_integrator(0.1), 6, 2)
    for engine in ("arrays", "agents"):
        res = dmpc.simulate(mpc, thesis_topology(), X0_SI, 50, engine=engine, progress=False)
        np.testing.assert_array_equal(res.meta["x0"], np.array(X0_SI))
        np.testing.assert_array_equal(res.x[0], np.array(X0_SI))


def test_channel_statistics_dropout_and_refusals_are_recorded_alike():
    """Loss, delay and bursts with statistics, a dropout and a rejoin: the same extras, bit for bit."""
    ch = dmpc.Channel(0.3, 2, seed=7, burst_enter=0.05, burst_exit=0.5, stats=True)
    leader = {"leader": lambda t: np.array([np.sin(t), 1.0]), "pinning": [1, 0, 0, 0, 1, 0]}
    a, b = both(di2(), graphs.ring(6, directed=False), di2_x0(6), steps=150, channel=ch, max_age=4,
                dropout={2: (10, 70), 5: 120}, **leader)  # fmt: skip
    assert_same_run(a, b)
    assert {"age_steps", "fresh", "leader_age", "alive"} <= set(a.extras)
    fresh = a.extras["fresh"]
    assert 0.4 < np.nanmean(fresh) < 0.9  # losses and bursts happened, and most messages arrived
    assert set(np.unique(a.status)) == {"solved", "dropped out"}


def test_measurement_noise_is_the_bus_draw():
    """The bus's measure() is what collect() gives a receiver; both engines use it."""
    ch = dmpc.Channel(0.0, 1, seed=3, noise=0.05)
    bus = dmpc.InProcessBus(ch, N=2)
    msg = StateMessage.from_arrays(1, 0, np.array([1.0, 2.0]), output=np.array([1.0]))
    bus.publish(msg)
    got = bus.collect(0, [1], 1)[1]
    seen = dmpc.InProcessBus(ch, N=2).measure(0, msg)
    assert got.state == seen.state and got.output == seen.output and got.state != msg.state
    assert dmpc.InProcessBus(None).measure(0, msg) is msg
    a, b = both(di2(), graphs.ring(4), di2_x0(4), steps=80, channel=ch)
    assert_same_run(a, b)


def test_refused_messages_are_counted_alike():
    """A plan that overflows (beyond 1e150) is refused by the receivers, and counted, on both engines."""
    mpc = dmpc.CondensedMPC(models.LinearModel([[1e100]], [[1.0]], 0.1), 1, 1, u_bounds=(-1, 1))
    a, b = both(mpc, graphs.ring(3), [[1e-60], [0.0], [1.0]], steps=3, exchange="plan", on_nonfinite="exclude")
    assert_same_run(a, b)
    assert np.nansum(a.extras["refused_messages"]) > 0
    assert a.meta["excluded"] == b.meta["excluded"]


@pytest.mark.parametrize("exchange", ["state", "plan"])
@pytest.mark.parametrize("gain", [1e60, 1e100])
def test_qp_data_that_overflow_exclude_the_same_agents_at_the_same_steps(exchange, gain):
    """States in range whose QP vectors overflow: both engines take the same agents out at the same steps."""
    mpc = dmpc.CondensedMPC(models.LinearModel([[gain]], [[1.0]], 0.1), 1, 1, u_bounds=(-1, 1))
    a, b = both(mpc, graphs.ring(3), [[1e-60], [0.0], [1.0]], steps=4, exchange=exchange, on_nonfinite="exclude")
    assert_same_run(a, b)
    assert a.meta["excluded"] == b.meta["excluded"]
    assert any("solver's input" in e["what"] for e in a.meta["excluded"].values())
    with pytest.raises(NonFiniteError) as err_a:
        dmpc.simulate(mpc, graphs.ring(3), [[1e-60], [0.0], [1.0]], 4,
                      dmpc.TeamOptions(exchange=exchange, solver="daqp"), engine="arrays", progress=False)  # fmt: skip
    with pytest.raises(NonFiniteError) as err_b:
        dmpc.simulate(mpc, graphs.ring(3), [[1e-60], [0.0], [1.0]], 4,
                      dmpc.TeamOptions(exchange=exchange, solver="daqp"), engine="agents", progress=False)  # fmt: skip
    assert str(err_a.value) == str(err_b.value)


@pytest.mark.parametrize("policy", ["raise", "exclude"])
def test_the_nonfinite_policy_is_the_same(policy):
    """A disturbance that turns NaN for agent 2 at step 30, and a state that overflows later."""

    def dist(t, x):
        d = np.zeros((4, 2))
        if t >= 3.0 - 1e-9:
            d[2] = np.nan
        return d

    kw = {"disturbance": dist, "on_nonfinite": policy}
    if policy == "raise":
        messages = []
        for engine in ("arrays", "agents"):
            with pytest.raises(NonFiniteError) as err:
                dmpc.simulate(di2(), graphs.ring(4), di2_x0(4), 60, dmpc.TeamOptions(solver="daqp", **kw),
                              engine=engine, progress=False)  # fmt: skip
            messages.append(str(err.value))
        assert messages[0] == messages[1]
        assert re.search(r"the disturbance of agent 2 is not finite at step 30", messages[0])
        return
    a, b = both(di2(), graphs.ring(4), di2_x0(4), steps=60, **kw)
    assert_same_run(a, b)
    assert a.meta["excluded"] == {"2": {"step": 30, "what": "the disturbance"}}
    assert (a.status[30:, 2] == "excluded").all() and np.isnan(a.x[31:, 2]).all()


def test_a_leader_that_is_not_finite_stops_both_engines_alike():
    leader = lambda t: np.array([np.inf if t > 0.45 else 0.0, 0.0])  # noqa: E731
    messages = []
    for engine in ("arrays", "agents"):
        with pytest.raises(NonFiniteError, match=r"leader\(t\) is not finite at step") as err:
            dmpc.simulate(di2(), graphs.ring(4), di2_x0(4), 20,
                          dmpc.TeamOptions(leader=leader, pinning=[1, 0, 0, 0], leader_preview=False), engine=engine,
                          progress=False)  # fmt: skip
        messages.append(str(err.value))
    assert messages[0] == messages[1]


def test_groups_of_controllers_with_different_horizons_and_plans():
    """Two groups (Hp 8 and 5, other bounds), plan exchange and a leader preview: the per-agent rules
    (a plan of another length is replaced by the held output) hold group against group."""
    a_ctrl = di2()
    b_ctrl = dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), 5, 2, u_bounds=(-0.5, 0.5), form="positional")
    ctrls = [a_ctrl, b_ctrl, a_ctrl, b_ctrl, a_ctrl, a_ctrl]
    kw = {"exchange": "plan", "leader": lambda t: np.array([np.cos(t), 0.5]), "pinning": [1, 1, 0, 0, 0, 0],
          "channel": dmpc.Channel(0.2, 1, seed=2)}  # fmt: skip
    a, b = both(ctrls, graphs.ring(6, directed=False), di2_x0(6), steps=120, **kw)
    assert_same_run(a, b)
    assert [g["agents"] for g in a.meta["strategy"]["groups"]] == [4, 2]


@pytest.mark.parametrize("exchange", ["state", "plan"])
def test_a_graph_without_edges(exchange):
    """No agent hears anyone (found by the property tests with plans): each tracks its own output."""
    mpc = dmpc.CondensedMPC(models.single_integrator(0.1), 2, 1, u_bounds=(-1, 1), du_bounds=(-0.5, 0.5))
    topology = graphs.periodic([np.zeros((2, 2)), graphs.chain(2)])
    a, b = both(mpc, topology, [[0.2], [-2.8]], steps=20, exchange=exchange)
    assert_same_run(a, b)


class _Drag:
    """A team plant the array engine does not know: the model with 5% of the velocity lost per step."""

    def __init__(self, model):
        self.model = model

    def step(self, t, dt, x, u):
        return [self.model.A @ xi + self.model.B @ ui - 0.05 * np.r_[0.0, 0.0, xi[2:]] for xi, ui in zip(x, u)]

    def describe(self):
        return {"type": "Drag"}


def test_plants_given_to_the_team():
    """A linear plant of another model (mismatch: one matrix product) and an unknown plant (called as the
    per-agent loop calls it, with the list of states), with the disturbance estimate on."""
    model = models.double_integrator(0.1, dim=2)
    heavier = dmpc.plants.LinearPlant(dmpc.LinearModel(model.A, 0.8 * model.B, 0.1, C=model.C))
    for plant in (heavier, _Drag(model)):
        a, b = both(di2(), graphs.ring(4), di2_x0(4), steps=60, plant=plant, estimate_disturbance=True)
        assert_same_run(a, b)
    assert a.meta["strategy"]["plant"] == "plant.step"


def test_the_budget_holds_on_the_array_engine():
    with pytest.raises(dmpc.BudgetExceeded, match=r"max_wall_s = 1e-09 s: .* after step 1 of 50"):
        dmpc.simulate(di2(), graphs.ring(4), di2_x0(4), 50, max_wall_s=1e-9, engine="arrays", progress=False)


def test_equal_controllers_are_one_group():
    """Separately built controllers with equal descriptions build equal matrices: one batch."""
    ctrls = [di2() for _ in range(5)]
    a, b = both(ctrls, graphs.ring(5), di2_x0(5), steps=40)
    assert_same_run(a, b)
    assert a.meta["strategy"]["groups"] == [{"agents": 5, "solver": "daqp per agent"}]


def test_workspaces_share_their_controllers_maps_and_make_backends_on_first_use():
    mpc = di2()
    w1, w2 = mpc.workspace("daqp"), mpc.workspace("daqp")
    assert w1._fast[1][0] is w2._fast[1][0] and w1._fast[2][0] is w2._fast[2][0]
    assert not w1._fast[1][0].flags.writeable
    assert w1._backend is None  # made on first use
    with pytest.raises(Exception, match="eps_abz"):  # still refused at construction
        mpc.workspace("osqp", {"eps_abz": 1.0})
    _, info = w1.solve(np.ones(4), np.zeros(2), np.zeros(4))
    assert info.success and w1._backend is not None and w2._backend is None


# ----------------------------------------------------------------------------- many runs as one batch
def test_simulate_batch_equals_separate_simulate_calls():
    """Initial states, channel seeds and leader signals per run: the numbers of separate calls.

    To rounding: a matrix product over R N rows may round a last bit differently from one over N rows
    (BLAS blocks the rows); the discrete record (statuses, fallbacks, the channel's statistics) is exact.
    """
    R, N = 5, 5
    x0s = np.stack([di2_x0(N, seed=r) for r in range(R)])
    seeds = [11, 12, 13, 14, 15]
    leaders = [lambda t, w=w: np.array([np.sin(w * t), 0.0]) for w in np.linspace(0.2, 1.0, R)]
    options = dmpc.TeamOptions(pinning=[1, 0, 0, 0, 0], max_age=3)
    kw = {"channel": dmpc.Channel(0.2, 1, seed=0, stats=True), "strategy": "batched", "progress": False}
    batch = studies.simulate_batch(di2(), graphs.ring(N), x0s, 80, seeds=seeds, leaders=leaders, options=options, **kw)
    assert len(batch) == R and all(r.meta["engine"] == "arrays" for r in batch)
    assert batch[0].meta["strategy"]["runs"] == R
    for r, res in enumerate(batch):
        ch = dataclasses.replace(kw["channel"], seed=seeds[r])
        one = dmpc.simulate(di2(), graphs.ring(N), x0s[r], 80, options.replace(leader=leaders[r]), seed=seeds[r],
                            **{**kw, "channel": ch})  # fmt: skip
        for name in ("x", "u"):
            np.testing.assert_allclose(getattr(res, name), getattr(one, name), rtol=0, atol=1e-12, err_msg=name)
        for name in ("status", "fallback", "graph_index"):
            np.testing.assert_array_equal(getattr(res, name), getattr(one, name), err_msg=name)
        for name, value in one.extras.items():
            np.testing.assert_array_equal(res.extras[name], value, err_msg=name)
        assert res.meta["seed"] == seeds[r] and res.meta["channel"] == ch.describe()
        np.testing.assert_array_equal(res.meta["x0"], x0s[r])
        agents = dmpc.simulate(di2(), graphs.ring(N), x0s[r], 80, options.replace(leader=leaders[r]), seed=seeds[r],
                               engine="agents", **{**kw, "channel": ch})  # fmt: skip
        np.testing.assert_allclose(res.x, agents.x, rtol=0, atol=EXACT)


def test_simulate_batch_runs_per_agent_when_the_team_needs_it():
    hook_calls = []
    x0s = [X0_SI, [[1.0], [2.0], [3.0], [4.0]]]
    mpc = dmpc.CondensedMPC(models.single_integrator(0.1), 6, 2)
    res = studies.simulate_batch(mpc, thesis_topology(), x0s, 20, hooks=[lambda k, a, d: hook_calls.append(k)],
                                 progress=False)  # fmt: skip
    assert [r.meta["engine"] for r in res] == ["agents", "agents"] and len(hook_calls) == 2 * 20 * 4
    for r, x0 in zip(res, x0s):
        one = dmpc.simulate(mpc, thesis_topology(), x0, 20, engine="agents", progress=False)
        np.testing.assert_array_equal(r.x, one.x)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"x0s": np.zeros((4, 1))}, DimensionError, r"x0s must have shape \(R, N, n\)"),
        ({"x0s": []}, ParameterError, "at least one run"),
        ({"seeds": [1]}, DimensionError, r"seeds must have one entry per run \(2\), got 1"),
        ({"runs": [{"solver": "daqp"}, {}]}, ParameterError, r"runs\[0\] sets \['solver'\]; a run may set only"),
        ({"bogus": 1}, ParameterError, r"unknown options \['bogus'\]"),
        ({"x0s": np.zeros((2, 3, 1))}, DimensionError, r"run 0: x0 must have shape \(4, 1\)"),
    ],
)
def test_simulate_batch_validation(kwargs, error, match):
    mpc = dmpc.CondensedMPC(models.single_integrator(0.1), 6, 2)
    args = {"x0s": np.zeros((2, 4, 1)), **kwargs}
    with pytest.raises(error, match=match):
        studies.simulate_batch(mpc, thesis_topology(), args.pop("x0s"), 5, progress=False, **args)


def test_fault_matrix_batches_give_the_per_agent_rows():
    """run_cells (batched per setup) against the per-agent loop run cell by cell, the way the matrix ran before."""
    cells = fm.build_cells(("si",), (0.0, 0.3), (0, 2), ("none", "rejoin:3"), (0, 1), {"si": 6.0},
                           process_noise=0.01)  # fmt: skip
    rows = fm.run_cells(cells)
    assert len(rows) == len(cells) == 16
    for cell, row in zip(cells, rows):
        mpc = dmpc.CondensedMPC(models.single_integrator(cell.T), Hp=cell.Hp, Hu=cell.Hu)
        plant = dmpc.plants.NoisyPlant(mpc.plant(), cell.process_noise, cell.seed)
        ref = dmpc.simulate(mpc, thesis_topology(), fm.SETUPS["si"]["x0"], cell.steps,
                            dmpc.TeamOptions(max_age=cell.max_age, dropout=cell.dropout_map(), plant=plant),
                            channel=cell.channel(), engine="agents", progress=False)  # fmt: skip
        tol = cell.tol_frac * float(np.ptp(np.asarray(fm.SETUPS["si"]["x0"])[:, 0]))
        spread = ref.spread([0])
        assert row["settling_time_s"] == ref.settling_time(tol, "spread", [0])
        assert row["final_spread"] == pytest.approx(float(spread[-1]), abs=1e-9)
        assert row["condition"] == fm.check_condition(ref, cell.window, cell.max_age)["condition"]
    tasks = fm.batches(cells, 3)
    assert [len(t) for t in tasks] == [6, 5, 5] and [c for t in tasks for c in t] == cells
    grid = fm.run_grid(cells, workers=1, progress=False)  # the same rows from one batch per setup
    for a, b in zip(grid, rows):
        for key in fm.COLUMNS:
            if isinstance(b[key], float) and key != "wall_s":
                assert a[key] == pytest.approx(b[key], abs=1e-12, nan_ok=True), key
            elif key != "wall_s":
                assert a[key] == b[key], key
