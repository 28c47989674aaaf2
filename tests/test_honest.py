"""Never a wrong number: NaN and infinite values, exclusions, dropouts, fallback shares, bad settings."""

from __future__ import annotations

import re

import numpy as np
import pytest

import dmpc
import solvers
from dmpc import graphs, metrics, models
from dmpc.errors import InfeasibleBoundsError, NonFiniteError, ParameterError

TOPO = graphs.periodic(graphs.thesis_ch3_switching())
X0 = [[50.0], [-35.0], [60.0], [-200.0]]


def _si(**kw):
    return dmpc.CondensedMPC(models.single_integrator(0.1), Hp=6, Hu=2, **kw)


# ----------------------------------------------------------------------------- the settling rule
def test_nan_is_never_within_tolerance():
    assert metrics.settling_index([5.0, np.nan, np.nan], 1.0) is None  # main returned 1
    assert metrics.settling_index([5.0, 0.5, np.inf], 1.0) is None
    assert metrics.settling_index([5.0, np.nan, 0.5, 0.2], 1.0) == 2
    assert metrics.settling_time([0.0, 0.1, 0.2], [2.0, 0.5, 0.5], 1.0) == 0.1
    with pytest.raises(ParameterError, match="tol must be positive and finite"):
        metrics.settling_index([1.0], -1.0)


def test_measures_over_the_agents_in_the_team():
    z = np.array([[[0.0], [1.0], [5.0]], [[0.0], [1.0], [np.nan]]])
    alive = np.array([[True, True, True], [True, True, False]])
    np.testing.assert_allclose(metrics.spread(z, alive), [5.0, 1.0])
    assert np.isnan(metrics.spread(z)[1])  # a NaN of an agent in the team poisons the sample
    np.testing.assert_allclose(metrics.disagreement(z, alive), [3.0, 0.5])


# ----------------------------------------------------------------------------- non-finite values stop the run
def test_a_diverging_team_stops_with_a_named_error_instead_of_reporting_consensus():
    unstable = dmpc.CondensedMPC(models.LinearModel([[1.5]], [[0.1]], 0.1), Hp=6, Hu=2, u_bounds=(-1, 1))
    with (
        np.errstate(over="ignore", invalid="ignore"),
        pytest.raises(NonFiniteError, match=r"the next state of agent \d is not finite at step \d+") as err,
    ):
        dmpc.simulate(unstable, TOPO, X0, 3000, dmpc.TeamOptions(solver="daqp"))
    assert err.value.step > 100 and err.value.agent in range(4)
    with np.errstate(over="ignore", invalid="ignore"), pytest.warns(dmpc.FallbackWarning):
        res = dmpc.simulate(unstable, TOPO, X0, 3000, dmpc.TeamOptions(solver="daqp", on_nonfinite="exclude"))
    assert set(res.excluded) == {0, 1, 2, 3}
    assert res.settling_time(1.0) == float("inf")  # main reported consensus at 173.1 s
    assert res.summary()["excluded_agents"] == "0 1 2 3"
    assert (res.status[-1] == "excluded").all() and np.isnan(res.x[-1]).all()


def test_a_leader_that_returns_nan_stops_the_run():
    leader = lambda t: np.array([1.0]) if t == 0 else np.array([np.nan])  # noqa: E731
    with pytest.raises(NonFiniteError, match=r"leader\(t\) is not finite at step 1"):
        dmpc.simulate(
            _si(), graphs.chain(4), X0, 10, dmpc.TeamOptions(leader=leader, pinning=[1, 0, 0, 0], leader_preview=False)
        )
    with pytest.raises(NonFiniteError, match="leader"):  # a NaN in the preview counts too
        dmpc.simulate(_si(), graphs.chain(4), X0, 10, dmpc.TeamOptions(leader=leader, pinning=[1, 0, 0, 0]))


def test_a_nonfinite_disturbance_excludes_only_that_agent():
    def d(t, x):
        out = np.zeros((4, 1))
        if t >= 1.0:
            out[2] = np.nan
        return out

    with pytest.raises(NonFiniteError, match="the disturbance of agent 2 is not finite at step 10"):
        dmpc.simulate(_si(), TOPO, X0, 50, dmpc.TeamOptions(disturbance=d))
    res = dmpc.simulate(_si(), graphs.ring(4), X0, 200, dmpc.TeamOptions(disturbance=d, on_nonfinite="exclude"))
    assert res.excluded == [2] and res.meta["excluded"] == {"2": {"step": 10, "what": "the disturbance"}}
    assert res.alive[:11, 2].all() and not res.alive[11:, 2].any()
    # The others go on without it and agree (measured over the agents still in the team).
    assert res.spread()[-1] < 1e-3 and np.isfinite(res.settling_time(0.1))


class Poisoning:
    """An in-process bus that delivers a NaN state of agent 1 from step 5 on."""

    def __init__(self):
        self.bus = dmpc.InProcessBus()

    def publish(self, message):
        if message.agent == 1 and message.step >= 5:
            message = dmpc.StateMessage.from_arrays(1, message.step, [np.nan], time=message.time)
        self.bus.publish(message)

    def collect(self, receiver, sources, step):
        return self.bus.collect(receiver, sources, step)

    def stats(self, receiver):
        return {}

    def describe(self):
        return {"type": "Poisoning"}


def test_nonfinite_messages_are_refused_and_counted():
    team = dmpc.scheduler.build_team(_si(), graphs.complete(4), X0)
    sched = dmpc.scheduler.Scheduler(team, Poisoning())
    sched.run(20)
    arrays = sched.record.arrays()
    refused = arrays["extras"]["refused_messages"]
    assert refused[:5].sum() == 0 and (refused[5:, [0, 2, 3]] == 1).all() and (refused[:, 1] == 0).all()
    assert not arrays["fallback"].any() and np.isfinite(arrays["x"]).all()


# ----------------------------------------------------------------------------- dropout and rejoin
def test_dropout_and_rejoin_leave_a_gap_and_the_rest_keeps_running():
    res = dmpc.simulate(_si(), graphs.complete(4), X0, 120, dmpc.TeamOptions(dropout={3: (20, 60)}, max_age=2))
    # Out of the team from sample 20 to 59, back at 60, from the state it had reached.
    assert res.alive[:20, 3].all() and not res.alive[20:60, 3].any() and res.alive[60:, 3].all()
    assert (res.status[20:60, 3] == "dropped out").all() and (res.status[60:, 3] == "solved").all()
    assert np.isnan(res.x[20:60, 3]).all() and np.isnan(res.u[20:60, 3]).all()
    np.testing.assert_allclose(res.x[60, 3], res.x[19, 3] + 0.1 * res.u[19, 3], rtol=0, atol=1e-12)
    # Without agent 3 (its last message too old), agents 0-2 agree before it returns.
    assert np.ptp(res.x[59, :3, 0]) < 1e-2 * np.ptp(res.x[20, :3, 0])
    assert res.spread()[-1] < 1e-2
    with pytest.raises(ParameterError, match=r"dropout\[3\] rejoin step must be in >= 21"):
        dmpc.simulate(_si(), graphs.complete(4), X0, 5, dmpc.TeamOptions(dropout={3: (20, 10)}))


# ----------------------------------------------------------------------------- fallbacks
def test_a_run_that_mostly_falls_back_warns_and_says_so():
    # DAQP stopped after one iteration: every constrained solve ends at the limit and falls back.  (OSQP with
    # max_iter = 1 no longer does: its answer is repaired on its active-set guess and kept when the KKT check
    # passes, which it then does for most steps; those answers are exact.)
    mpc = _si(u_bounds=(-1, 1), solver_settings={"daqp": {"iter_limit": 1}})
    with pytest.warns(dmpc.FallbackWarning, match="fell back"):
        res = dmpc.simulate(mpc, TOPO, X0, 40, dmpc.TeamOptions(solver="daqp"))
    assert (res.status == "max_iter").all()
    row = res.summary()
    assert row["fallback_share"] > 0.5 and "fell back" in row["note"]
    with pytest.raises(ParameterError, match="fallback_warning is a share"):
        dmpc.simulate(mpc, TOPO, X0, 4, dmpc.TeamOptions(fallback_warning=2.0))


# ----------------------------------------------------------------------------- settings refused before the first step
def test_bad_bounds_solver_and_tolerance_are_refused():
    with pytest.raises(InfeasibleBoundsError, match=r"u_bounds has lower\[0\] = inf"):
        _si(u_bounds=(np.inf, np.inf))
    with pytest.raises(solvers.SolverNotFound, match="unknown solver 'gurobi'"):
        dmpc.simulate(_si(), TOPO, X0, 2, dmpc.TeamOptions(solver="gurobi"))  # unconstrained: main accepted it
    with pytest.raises(ParameterError, match="tol must be > 0"):
        dmpc.simulate(_si(), TOPO, X0, 2, dmpc.TeamOptions(tol=-1))
    with pytest.raises(ParameterError, match="on_nonfinite must be one of"):
        dmpc.simulate(_si(), TOPO, X0, 2, dmpc.TeamOptions(on_nonfinite="ignore"))


def test_ideal_channel_is_bitwise_the_ideal_loop():
    ideal = dmpc.simulate(_si(u_bounds=(-20, 20)), TOPO, X0, 80)
    channel = dmpc.simulate(_si(u_bounds=(-20, 20)), TOPO, X0, 80, channel=dmpc.Channel(loss=0.0, delay=0, seed=4))
    np.testing.assert_array_equal(ideal.x, channel.x)
    np.testing.assert_array_equal(ideal.u, channel.u)


def test_wall_clock_budget_turns_a_stall_into_a_named_error():
    """A plant that hangs on a step ends the run with BudgetExceeded naming the step, not an endless run."""
    import time as _time

    from dmpc.errors import BudgetExceeded

    class SlowPlant:
        def step(self, t, dt, x, u):
            _time.sleep(0.05)
            return [xi + dt * ui for xi, ui in zip(x, u, strict=True)]

        def describe(self):
            return {"type": "slow"}

    mpc = dmpc.CondensedMPC(models.single_integrator(T=0.1), Hp=3, Hu=1)
    topo = graphs.periodic(graphs.thesis_ch3_switching())
    with pytest.raises(BudgetExceeded, match=r"max_wall_s = 0\.2 s: .* after step \d+ of 1000") as caught:
        dmpc.simulate(
            mpc, topo, [[1.0], [2.0], [3.0], [4.0]], 1000, dmpc.TeamOptions(plant=SlowPlant()), max_wall_s=0.2
        )
    # stopped by the budget, not at the end: each step sleeps 50 ms, so the run stops at the first step whose
    # end is past 0.2 s, whatever the machine's load (a slower step only stops it earlier)
    reached = int(re.search(r"after step (\d+) of", str(caught.value)).group(1))
    assert 1 <= reached <= 0.2 / 0.05 + 1
    with pytest.raises(ParameterError, match="max_wall_s"):
        dmpc.simulate(mpc, topo, [[1.0], [2.0], [3.0], [4.0]], 5, max_wall_s=-1)
    assert dmpc.simulate(mpc, topo, [[1.0], [2.0], [3.0], [4.0]], 5, max_wall_s=60).x.shape == (6, 4, 1)
