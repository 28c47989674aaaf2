"""The non-finite policy under attack: random teams with NaN, infinite and overflowing disturbances, leaders,
plants and solver data.

- ``on_nonfinite="raise"``: a :class:`~dmpc.errors.NonFiniteError` naming the agent and the step where the
  value appeared (the leader: ``agent=None`` and the first step whose message carries the value);
- ``on_nonfinite="exclude"``: that agent leaves the team at that step, its record is NaN from then on, and
  the measures are those of the agents still in the team (compared with a brute-force spread over them);
  a team reduced to one agent never reports a consensus.

Overflow counts as non-finite: a value beyond ``dmpc.validation.MAX_MAGNITUDE`` (1e150, whose square is
within a few decades of the largest float) is treated like an infinity wherever it surfaces.
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dmpc
from dmpc import graphs, models
from dmpc.controllers.contract import NONFINITE_STATUS, StepInfo
from dmpc.errors import NonFiniteError
from dmpc.plants import AgentPlants, LinearPlant
from dmpc.validation import MAX_MAGNITUDE

FAST = settings(derandomize=True, deadline=None, max_examples=50,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])  # fmt: skip
#: Values the policy must catch: not finite, or beyond MAX_MAGNITUDE (an overflow waiting to happen).
BAD = [np.nan, np.inf, -np.inf, 1e308, -1e200, 1e151]
STEPS = 14


def _controller(kind: str) -> dmpc.CondensedMPC:
    model = models.single_integrator(T=0.1) if kind == "si" else models.double_integrator(T=0.1)
    return dmpc.CondensedMPC(model, Hp=4, Hu=2, u_bounds=(-5, 5))


def _topology(name: str, N: int) -> np.ndarray:
    return {"complete": graphs.complete(N), "ring": graphs.ring(N), "chain": graphs.chain(N)}[name]


def _brute_spread(y: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """max_ij ||y_i - y_j|| over the alive agents, by enumeration (NaN with fewer than two of them)."""
    out = np.full(y.shape[0], np.nan)
    for k in range(y.shape[0]):
        members = np.flatnonzero(alive[k])
        if members.size >= 2:
            out[k] = max(np.linalg.norm(y[k, i] - y[k, j]) for i, j in itertools.combinations(members, 2))
    return out


@st.composite
def _teams(draw):
    N = draw(st.integers(2, 5))
    return {
        "N": N,
        "kind": draw(st.sampled_from(["si", "di"])),
        "graph": draw(st.sampled_from(["complete", "ring", "chain"])),
        "x0": draw(st.lists(st.floats(-50, 50), min_size=N, max_size=N)),
        "strategy": draw(st.sampled_from(["per-agent", "batched"])),
    }


def _x0(team):
    n = 1 if team["kind"] == "si" else 2
    return [[v] + [0.0] * (n - 1) for v in team["x0"]]


def _run(team, policy, **options):
    ctrl = _controller(team["kind"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # spanning-tree and fallback warnings are not what is tested here
        return dmpc.simulate(ctrl, _topology(team["graph"], team["N"]), _x0(team), STEPS,
                             dmpc.TeamOptions(on_nonfinite=policy, **options), strategy=team["strategy"],
                             progress=False)  # fmt: skip


def _check_excluded(res, bad: dict[int, int]) -> None:
    """Agents ``bad`` (agent -> step) left at their step; the measures use the others only."""
    assert sorted(res.excluded) == sorted(bad)
    for j, s in bad.items():
        assert res.alive[: s + 1, j].all() and not res.alive[s + 1 :, j].any()
        assert np.isnan(res.x[s + 1 :, j]).all() and np.all(res.status[s:, j] == "excluded")
        assert res.meta["excluded"][str(j)]["step"] == s
    others = [i for i in range(res.N) if i not in bad]
    assert np.isfinite(res.x[:, others]).all()  # nobody else was dragged along
    np.testing.assert_allclose(res.spread(), _brute_spread(res.y, res.alive), rtol=1e-12, atol=0)
    t_settle = res.consensus_time(1e-3)
    if len(others) < 2:
        assert t_settle == np.inf  # a team of one is no consensus
    assert "excluded_agents" in res.summary(tol=1e-3)


@settings(FAST)
@given(team=_teams(), data=st.data(), policy=st.sampled_from(["raise", "exclude"]))
def test_a_bad_disturbance_stops_the_run_or_excludes_exactly_that_agent(team, data, policy):
    N = team["N"]
    hits = data.draw(st.dictionaries(st.integers(0, N - 1), st.tuples(st.integers(0, STEPS - 1), st.sampled_from(BAD)),
                                     min_size=1, max_size=N))  # fmt: skip
    once = data.draw(st.booleans())  # the value at that step only, or from then on

    def disturbance(t, x):
        k = round(t / 0.1)
        d = np.zeros((N, 1))  # both models have one input
        for j, (s, value) in hits.items():
            if k == s or (k > s and not once):
                d[j] = value
        return d

    first = min(s for s, _ in hits.values())
    if policy == "raise":
        with pytest.raises(NonFiniteError, match=r"the disturbance of agent \d is not finite at step \d+") as err:
            _run(team, policy, disturbance=disturbance)
        assert err.value.step == first
        assert err.value.agent == min(j for j, (s, _) in hits.items() if s == first)
        return
    res = _run(team, policy, disturbance=disturbance)
    _check_excluded(res, {j: s for j, (s, _) in hits.items()})


class _BadPlant:
    """The team's plant, except that agent ``j``'s next state is ``value`` from step ``s`` on."""

    def __init__(self, ctrl, N, j, s, value):
        self.inner = AgentPlants([LinearPlant(ctrl.model)] * N)
        self.j, self.s, self.value = j, s, value

    def step(self, t, dt, x, u):
        out = self.inner.step(t, dt, x, u)
        if round(t / dt) >= self.s:
            out[self.j] = np.full_like(out[self.j], self.value)
        return out

    def describe(self):
        return {"type": "BadPlant"}


@settings(FAST)
@given(team=_teams(), data=st.data(), policy=st.sampled_from(["raise", "exclude"]))
def test_a_plant_that_overflows_is_caught_at_its_step(team, data, policy):
    N = team["N"]
    j, s, value = (
        data.draw(st.integers(0, N - 1)),
        data.draw(st.integers(0, STEPS - 1)),
        data.draw(st.sampled_from(BAD)),
    )
    plant = _BadPlant(_controller(team["kind"]), N, j, s, value)
    if policy == "raise":
        with pytest.raises(NonFiniteError, match=rf"the next state of agent {j} is not finite at step {s}") as err:
            _run(team, policy, plant=plant)
        assert (err.value.agent, err.value.step) == (j, s)
        return
    _check_excluded(_run(team, policy, plant=plant), {j: s})


@settings(FAST)
@given(team=_teams(), s=st.integers(0, STEPS), value=st.sampled_from(BAD), preview=st.booleans())
def test_a_bad_leader_sample_always_stops_the_run_at_the_first_message_that_carries_it(team, s, value, preview):
    N = team["N"]
    n = 1 if team["kind"] == "si" else 2

    def leader(t):
        return np.full(n, value if round(t / 0.1) >= s else 1.0)

    pinning = np.zeros(N)
    pinning[0] = 1.0
    expected = max(0, s - 4) if preview else s  # Hp = 4 samples ahead in the preview
    for policy in ("raise", "exclude"):
        if s == 0:  # the value at t = 0 is an input, refused before the first step
            with pytest.raises(dmpc.ParameterError, match=r"leader\(t\) must be finite .* at t = 0"):
                _run(team, policy, leader=leader, pinning=pinning, leader_preview=preview)
            continue
        with pytest.raises(NonFiniteError, match=rf"leader\(t\) is not finite at step {expected}\b") as err:
            _run(team, policy, leader=leader, pinning=pinning, leader_preview=preview)
        assert err.value.agent is None and err.value.step == expected


def test_overflowing_solver_data_are_the_policy_s_business_not_a_silent_fallback():
    steps = {"k": 0}
    bad = _controller("si")
    original = bad.decide

    def decide(agent, reference):
        plan, info = original(agent, reference)
        if agent.id == 2 and steps["k"] >= 5:
            return None, StepInfo(NONFINITE_STATUS, False)
        return plan, info

    def count(step, agent, decision):
        steps["k"] = step + 1 if agent.id == 3 else steps["k"]

    bad.decide = decide  # type: ignore[method-assign]
    x0 = [[1.0], [2.0], [3.0], [4.0]]
    with pytest.raises(NonFiniteError, match=r"the solver's input .* of agent 2 is not finite at step 5") as err:
        dmpc.simulate(bad, graphs.complete(4), x0, 10, hooks=[count], progress=False)
    assert (err.value.agent, err.value.step) == (2, 5)
    steps["k"] = 0
    res = dmpc.simulate(
        bad, graphs.complete(4), x0, 10, dmpc.TeamOptions(on_nonfinite="exclude"), hooks=[count], progress=False
    )
    assert res.excluded == [2] and res.meta["excluded"]["2"]["step"] == 5


def test_the_qp_data_of_an_overflowing_state_never_reach_the_backend():
    """A workspace handed overflowing vectors answers with the non-finite status, not scipy's raw error."""
    mpc = dmpc.CondensedMPC(models.single_integrator(T=0.1), Hp=4, Hu=2)  # unconstrained: the explicit gain
    ws = mpc.workspace()
    q, lo, hi = mpc.step_vectors(np.array([1.0]), np.zeros(1), np.zeros(1))
    for bad_q in (np.full_like(q, np.inf), np.full_like(q, np.nan)):
        plan, info = ws.solve_vectors(bad_q, lo, hi)
        assert info.status == NONFINITE_STATUS and not info.success and np.isnan(plan).all()
    box = dmpc.CondensedMPC(models.single_integrator(T=0.1), Hp=4, Hu=2, u_bounds=(-1, 1)).workspace("osqp")
    q, lo, hi = box.mpc.step_vectors(np.array([1.0]), np.zeros(1), np.zeros(1))
    for lo2, hi2 in ((np.full_like(lo, np.inf), hi), (lo, np.full_like(hi, -np.inf)), (lo * np.nan, hi)):
        assert box.solve_vectors(q, lo2, hi2)[1].status == NONFINITE_STATUS
    assert box.solve_vectors(q, lo, hi)[1].success  # and the real vectors solve


def test_the_example_of_the_issue_excludes_agent_3_at_the_step_its_disturbance_overflows():
    """``simulate(..., disturbance=... 1e308 if t > 1 ..., on_nonfinite="exclude")`` raised scipy's raw error."""
    mpc = dmpc.CondensedMPC(models.single_integrator(T=0.1), Hp=5, Hu=2)
    A = graphs.chain(4)

    def disturbance(t, x):
        return [[0], [0], [0], [1e308 if t > 1 else 0]]

    res = dmpc.simulate(
        mpc, A, [[1], [2], [3], [4]], 30, dmpc.TeamOptions(disturbance=disturbance, on_nonfinite="exclude")
    )
    assert res.excluded == [3] and res.meta["excluded"]["3"] == {"step": 11, "what": "the disturbance"}
    assert np.isfinite(res.x[:, :3]).all() and np.isnan(res.x[12:, 3]).all()
    with pytest.raises(NonFiniteError, match="the disturbance of agent 3 is not finite at step 11") as err:
        dmpc.simulate(mpc, A, [[1], [2], [3], [4]], 30, dmpc.TeamOptions(disturbance=disturbance))
    assert (err.value.agent, err.value.step) == (3, 11)


def test_a_state_that_grows_past_the_bound_is_excluded_when_it_does():
    """An unstable mode (x1+ = 3e10 x1, out of the input's reach) is excluded the step it passes MAX_MAGNITUDE."""
    model = models.LinearModel([[3e10, 0.0], [0.0, 1.0]], [[0.0], [1.0]], 0.1, C=[[0.0, 1.0]])
    mpc = dmpc.CondensedMPC(model, Hp=3, Hu=1)
    x1, first = 1.0, 0
    while abs(3e10 * x1) <= MAX_MAGNITUDE:  # the plant's own arithmetic: x1(k+1) = 3e10 x1(k)
        x1, first = 3e10 * x1, first + 1
    res = dmpc.simulate(
        mpc, graphs.complete(3), [[0.0, 1.0], [0.0, 2.0], [1.0, 3.0]], 25, dmpc.TeamOptions(on_nonfinite="exclude")
    )
    assert res.excluded == [2] and res.meta["excluded"]["2"]["step"] == first
    assert np.isfinite(res.x[: first + 1, 2]).all() and np.isnan(res.x[first + 1 :, 2]).all()
    with pytest.raises(NonFiniteError, match=f"the next state of agent 2 is not finite at step {first}"):
        dmpc.simulate(mpc, graphs.complete(3), [[0.0, 1.0], [0.0, 2.0], [1.0, 3.0]], 25)


def test_a_backend_that_raises_is_a_recorded_fallback_and_the_run_goes_on():
    mpc = dmpc.CondensedMPC(models.single_integrator(T=0.1), Hp=4, Hu=2, u_bounds=(-1, 1))

    def break_agent_1(step, agent, decision):
        if step == 2 and agent.id == 1:

            def fail(*args, **kwargs):
                raise RuntimeError("the solver library crashed")

            agent.workspace.backend.solve = fail

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", dmpc.FallbackWarning)
        res = dmpc.simulate(mpc, graphs.complete(3), [[1.0], [2.0], [3.0]], 12, hooks=[break_agent_1])
    assert res.steps == 12 and np.isfinite(res.x).all()
    assert set(res.status[3:, 1]) == {"error: RuntimeError"} and res.fallback[3:, 1].all()
    assert res.solver_failures() == 9 and not res.fallback[:, [0, 2]].any()
