"""The one loop runs any team: heterogeneous models, several sampling periods, any Controller."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pytest

import dmpc
from dmpc import graphs, models
from dmpc.errors import DimensionError, ParameterError

TOPO = graphs.periodic(graphs.thesis_ch3_switching())


def _si(T=0.1, **kw):
    return dmpc.CondensedMPC(models.single_integrator(T), Hp=6, Hu=2, **kw)


def _di(T=0.1, Hp=12, **kw):
    return dmpc.CondensedMPC(models.double_integrator(T), Hp=Hp, Hu=3, **kw)


# ----------------------------------------------------------------------------- heterogeneous teams
@pytest.mark.slow
def test_single_and_double_integrators_reach_consensus_on_position():
    si, di = _si(u_bounds=(-5, 5)), _di(u_bounds=(-2, 2))
    x0 = [[5.0], [0.0, 0.0], [-3.0], [8.0, 1.0]]
    res = dmpc.simulate([si, di, si, di], TOPO, x0, 400)
    assert res.x is None and res.y.shape == (401, 4, 1)
    assert [res.states(i).shape for i in range(4)] == [(401, 1), (401, 2), (401, 1), (401, 2)]
    # y is the position of every agent (C = [1, 0] for the double integrators).
    for i in (1, 3):
        np.testing.assert_array_equal(res.y[:, i, 0], res.states(i)[:, 0])
    assert res.spread()[0] == pytest.approx(11.0)
    assert res.spread()[-1] < 0.02 and np.isfinite(res.settling_time(0.05))
    # The double integrators come to rest with the team (their velocity reference is the steady state, 0).
    assert abs(res.states(1)[-1, 1]) < 1e-2 and abs(res.states(3)[-1, 1]) < 1e-2


def test_heterogeneous_first_decision_against_an_independent_solve():
    """Agent 1 (double integrator, position output) at step 0: reference (3.14) on positions, lifted to (r, 0)."""
    si, di = _si(u_bounds=(-5, 5)), _di(u_bounds=(-2, 2))
    x0 = [[5.0], [0.0, 0.0], [-3.0], [8.0, 1.0]]
    res = dmpc.simulate([si, di, si, di], TOPO, x0, 1)
    adj = graphs.thesis_ch3_switching()[0]
    nbrs = [j for j in range(4) if adj[1, j] > 0]
    r = (res.y[0, 1, 0] + sum(res.y[0, j, 0] for j in nbrs)) / (len(nbrs) + 1)
    check = _di(u_bounds=(-2, 2))
    plan, info = check.solve([0.0, 0.0], [0.0], [r, 0.0], solver="qpsolvers:quadprog")
    assert info.success
    np.testing.assert_allclose(res.inputs(1)[0], plan[0], atol=1e-5)


def test_agents_of_several_sampling_periods_from_one_continuous_model():
    fast, slow = _di(0.1, u_bounds=(-2, 2)), _di(0.2, Hp=8, u_bounds=(-2, 2))
    x0 = [[5.0, 0.0], [0.0, 0.0], [-3.0, 0.0], [8.0, 1.0]]
    res = dmpc.simulate([fast, slow, fast, slow], TOPO, x0, 300)
    assert res.T == 0.1 and res.meta["periods"] == [1, 2, 1, 2]
    # The slow agents decide every other tick and hold their input in between.
    assert (res.status[1::2, 1] == "held").all() and (res.status[::2, 1] != "held").all()
    np.testing.assert_array_equal(res.u[1::2, 1], res.u[::2, 1])
    # Two ticks of 0.1 s with the input held are one exact step of the 0.2 s model.
    A2, B2 = slow.model.A, slow.model.B
    for k in (0, 10, 40):
        np.testing.assert_allclose(res.x[k + 2, 1], A2 @ res.x[k, 1] + B2 @ res.u[k, 1], atol=1e-12)
    assert res.spread()[-1] < 0.05 * res.spread()[0]


def test_several_periods_need_integer_multiples_and_no_plan_exchange():
    odd = dmpc.CondensedMPC(models.double_integrator(0.15), Hp=6, Hu=2)
    with pytest.raises(ParameterError, match="not an integer multiple"):
        dmpc.simulate([_di(0.1), odd, _di(0.1), odd], TOPO, np.zeros((4, 2)), 3)
    with pytest.raises(ParameterError, match="cannot exchange plans"):
        dmpc.simulate(
            [_di(0.1), _di(0.2), _di(0.1), _di(0.2)], TOPO, np.zeros((4, 2)), 3, dmpc.TeamOptions(exchange="plan")
        )


def test_a_model_without_continuous_matrices_cannot_be_stepped_at_another_rate():
    fast = _di(0.1)
    frozen = dmpc.CondensedMPC(models.LinearModel(fast.model.A * 1.0, fast.model.B, 0.2, C=[[1.0, 0.0]]), Hp=6, Hu=2)
    with pytest.raises(ParameterError, match="without its continuous-time matrices"):
        dmpc.simulate([fast, frozen, fast, frozen], TOPO, np.zeros((4, 2)), 2)


def test_team_must_share_the_output_size():
    with pytest.raises(DimensionError, match="output sizes p = \\[1, 2\\]"):
        dmpc.simulate([_si(), dmpc.CondensedMPC(models.single_integrator(0.1, dim=2), Hp=3, Hu=1)] * 2, TOPO,
                      [[0.0], [0.0, 0.0], [0.0], [0.0, 0.0]], 2)  # fmt: skip
    with pytest.raises(DimensionError, match=r"x0\[1\] must have shape \(2,\)"):
        dmpc.simulate([_si(), _di(), _si(), _di()], TOPO, [[0.0], [0.0], [0.0], [0.0, 0.0]], 2)


def test_formation_offsets_for_a_linear_team():
    offsets = np.array([[0.0], [1.0], [2.0], [3.0]])
    res = dmpc.simulate(_si(), TOPO, [[50.0], [-35.0], [60.0], [-200.0]], 300, dmpc.TeamOptions(offsets=offsets))
    gaps = np.diff(res.y[-1, :, 0])
    np.testing.assert_allclose(gaps, 1.0, atol=1e-3)  # agents agree on y_i - delta_i
    assert res.spread()[-1] < 1e-3  # the measures use y - delta
    with pytest.raises(DimensionError, match=r"offsets must have shape \(4, 1\)"):
        dmpc.simulate(_si(), TOPO, np.zeros((4, 1)), 2, dmpc.TeamOptions(offsets=np.zeros((4, 2))))


# ----------------------------------------------------------------------------- any Controller
class ProportionalConsensus:
    """A controller written against the contract alone: u_i = k (mean of the heard outputs - y_i), no prediction."""

    kind, exchange, Hp, avoids_collisions = "proportional", "state", 0, False
    record_fields: ClassVar[dict[str, tuple]] = {"error": ()}

    def __init__(self, k: float, T: float = 0.1):
        self.k, self.T, self.n, self.m, self.p = k, T, 1, 1, 1

    def output(self, x):
        return x

    def workspace(self, **options):
        return None

    def reference(self, agent, inbox):
        values = [agent.x] + [m.output_array for _, m in inbox.neighbors.values()]
        return np.mean(values, axis=0)

    def decide(self, agent, reference):
        u = self.k * (reference - agent.x)
        return _Hold(u), dmpc.StepInfo("closed-form", True, extras={"error": float(reference[0] - agent.x[0])})

    def fallback(self, agent):
        return _Hold(np.zeros(1))

    def observe(self, agent, u, x_next):
        pass

    def message_extras(self, agent):
        return {}

    def plant(self):
        return dmpc.plants.LinearPlant(models.single_integrator(self.T))

    def describe(self):
        return {"type": "ProportionalConsensus", "k": self.k}


class _Hold:
    def __init__(self, u):
        self.first_input = u
        self.inputs = u[None, :]
        self.states = np.zeros((0, 1))

    def shifted(self, x, u_prev):
        return self


def test_any_controller_implementing_the_contract_runs_in_the_loop():
    ctrl = ProportionalConsensus(k=2.0)
    assert isinstance(ctrl, dmpc.Controller)
    x0 = np.array([[50.0], [-35.0], [60.0], [-200.0]])
    res = dmpc.simulate(ctrl, TOPO, x0, 80)
    assert res.kind == "proportional"
    # Independent reference: the linear iteration x+ = x + T k (W x - x) with the averaging matrix of (3.14).
    x = x0[:, 0].copy()
    for k in range(80):
        A = graphs.thesis_ch3_switching()[k % 3]
        W = (np.eye(4) + (A > 0)) / (1 + (A > 0).sum(axis=1, keepdims=True))
        np.testing.assert_allclose(res.extras["error"][k, :], W @ x - x, atol=1e-9)
        x = x + 0.1 * 2.0 * (W @ x - x)
        np.testing.assert_allclose(res.x[k + 1, :, 0], x, atol=1e-9)


def test_objects_that_are_not_controllers_are_refused():
    with pytest.raises(ParameterError, match=r"controllers\[1\] does not implement dmpc.Controller"):
        dmpc.simulate([_si(), object(), _si(), _si()], TOPO, np.zeros((4, 1)), 2)
