"""Sampled-data fixed-time agents in the one team loop, the result kind, the plant and the leader signal.

The references are computed here by hand: the implicit observer and controller
steps are solved with the quadratic formula, ``rounds`` exchanges within a
sample (:class:`~dmpc.strategies.ExchangeRounds`) as that many Jacobi sweeps
written from the recorded estimates, the observer's fixed points and
convergence from the Jacobi iteration matrix ``J = D^-1 A`` of the graph (and
``J^rounds``), the substep plant and the RK4 leader from their closed forms.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import dmpc
from dmpc.controllers import build
from dmpc.errors import DimensionError, ParameterError
from dmpc.fixedtime import (
    DoubleIntegratorProtocol,
    FixedTimeResult,
    LeaderFollowerNetwork,
    SingleIntegratorProtocol,
    UnicycleProtocol,
    UnicycleTracking,
)
from dmpc.fixedtime.agents import (
    LinearFixedTimeAgent,
    UnicycleConsensusAgent,
    UnicycleTrackingAgent,
    protocol_from_spec,
)
from dmpc.graphs import minilab_chain, thesis_fig22_followers
from dmpc.plants import SampledODE, SubstepPlant
from dmpc.strategies import ExchangeRounds

T = 0.1


def weighted_chain() -> LeaderFollowerNetwork:
    """Three followers, weights 2 and 0.5, follower 1 pinned with b = 1.5."""
    a = np.array([[0.0, 2.0, 0.0], [2.0, 0.0, 0.5], [0.0, 0.5, 0.0]])
    return LeaderFollowerNetwork(a, [1.5, 0.0, 0.0])


def resolvent(r: np.ndarray, k: np.ndarray | float, g: np.ndarray | float) -> np.ndarray:
    """Solve ``y = r - k sig(y)^2 - g zeta``, ``zeta in Sign(y)`` with the quadratic formula."""
    c = np.maximum(np.abs(r) - g, 0.0)
    k = np.broadcast_to(np.asarray(k, dtype=float), np.shape(r))
    m = np.where(k > 0, (-1.0 + np.sqrt(1.0 + 4.0 * k * c)) / (2.0 * np.where(k > 0, k, 1.0)), c)
    return np.sign(r) * m


def jacobi(net: LeaderFollowerNetwork) -> np.ndarray:
    """The one-exchange averaging matrix ``D^-1 A``, ``D = diag(sum_j a_ij + b_i)``."""
    return net.A / np.diag(net.H)[:, None]


def run_agents(ctrl, net, x0, steps, leader, **kw):
    options = dmpc.TeamOptions(leader=leader, pinning=net.b, weighted=True, leader_preview=False)
    return dmpc.simulate(ctrl, net.A, x0, steps, options, **kw)


# ----------------------------------------------------------------------------- one step by hand
@pytest.mark.parametrize("scheme", ["implicit", "explicit"])
def test_si_agent_step_is_recomputed_from_the_neighbours_recorded_estimates(scheme):
    net = weighted_chain()
    a = np.array([0.3, 0.4, 0.5])
    eps = math.pi if scheme == "implicit" else 0.2  # forward Euler of the observer diverges with eps = pi
    p = SingleIntegratorProtocol(net, 0.5, 0.5, a, eps, u0_max=0.1, d_max=0.2, check="ignore")
    rng = np.random.default_rng(4)
    scale = 3.0 if scheme == "implicit" else 1.0
    xhat0 = rng.uniform(-scale, scale, (3, 1))
    x0 = rng.uniform(-scale, scale, (3, 1))
    steps = round(p.observer_time / T) + 20  # T_o = pi / eps, then the controller acts
    r = run_agents(LinearFixedTimeAgent(p, T, scheme, xhat0=xhat0), net, x0, steps, np.array([0.7]))
    assert np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.x_hat))
    assert isinstance(r, FixedTimeResult) and r.x_hat.shape == (steps + 1, 3, 1) and r.u.shape == (steps, 3, 1)
    np.testing.assert_array_equal(r.x_hat[0], xhat0)
    rho, sigma = p.rho, p.sigma
    for k in range(steps):
        est = r.x_hat[k, :, 0]
        for i in range(3):
            y = sum(net.A[i, j] * (est[j] - est[i]) for j in range(3)) + net.b[i] * (0.7 - est[i])
            hd = net.A[i].sum() + net.b[i]
            if scheme == "implicit":
                y_plus = resolvent(y, hd * T * sigma, hd * T * rho)
                nxt = est[i] + (y - y_plus) / hd
            else:
                nxt = est[i] + T * (rho * np.sign(y) + sigma * y * abs(y))
            assert r.x_hat[k + 1, i, 0] == pytest.approx(nxt, rel=1e-12, abs=1e-12)
            xi = r.x[k, i, 0]
            if k * T < p.observer_time - 1e-12:
                u = 0.0
            elif scheme == "implicit":
                rc = xi - r.x_hat[k + 1, i, 0]
                u = (resolvent(rc, T * 0.5, T * (0.5 + a[i])) - rc) / T
            else:
                e = xi - est[i]
                u = -0.5 * e * abs(e) - (0.5 + a[i]) * np.sign(e)
            assert r.u[k, i, 0] == pytest.approx(u, rel=1e-10, abs=1e-12)
            # no disturbance: the plant is x+ = x + T u
            assert r.x[k + 1, i, 0] == pytest.approx(xi + T * r.u[k, i, 0], rel=1e-12, abs=1e-12)


def test_di_agent_observer_step_by_hand():
    net = weighted_chain()
    p = DoubleIntegratorProtocol(net, 10, 10, 10, 10, 0.5, 2 * math.pi, u0_max=0.0, check="ignore")
    rng = np.random.default_rng(5)
    r = run_agents(LinearFixedTimeAgent(p, T, xhat0=rng.uniform(-2, 2, (3, 2))), net, rng.uniform(-2, 2, (3, 2)), 12,
                   np.array([0.5, -0.2]))  # fmt: skip
    lead = np.array([0.5, -0.2])  # a constant "leader" value (its velocity channel is not its derivative here)
    for k in range(12):
        est = r.x_hat[k]
        for i in range(3):
            y = (net.A[i][:, None] * (est - est[i])).sum(axis=0) + net.b[i] * (lead - est[i])
            hd = net.A[i].sum() + net.b[i]
            rho = np.array([p.rho1, p.rho2])
            corrected = est[i] + (y - resolvent(y, hd * T * p.sigma, hd * T * rho)) / hd
            nxt = np.array([corrected[0] + T * corrected[1], corrected[1]])  # drift xhat1' = xhat2
            np.testing.assert_allclose(r.x_hat[k + 1, i], nxt, rtol=1e-12, atol=1e-12)


def test_unicycle_consensus_agent_estimate_update_by_hand():
    a6, b6 = thesis_fig22_followers()
    net = LeaderFollowerNetwork(a6, b6)
    p = UnicycleProtocol(net, 5.12, 5.12, 2.56, 2.56, a=0.3, b=0.8, u0_max=(0.1, 0.5), d_max=(0.2, 0.3),
                         rho=(10, 10.1, 10, 10.5), sigma=24.0)  # fmt: skip
    rng = np.random.default_rng(6)
    lead = np.array([3.0, 2.0, 2.0, 0.5])
    r = run_agents(UnicycleConsensusAgent(p, T, xhat0=rng.uniform(-1, 1, (6, 4))), net, rng.uniform(-1, 1, (6, 4)),
                   5, lead)  # fmt: skip
    for k in range(5):
        est = r.x_hat[k]
        for i in range(6):
            y = (net.A[i][:, None] * (est - est[i])).sum(axis=0) + net.b[i] * (lead - est[i])
            hd = net.A[i].sum() + net.b[i]
            c = est[i] + (y - resolvent(y, hd * T * p.sigma, hd * T * p.rho)) / hd
            nxt = np.array([c[0] + T * c[1], c[1], c[2] + T * c[3] * c[1], c[3]])  # drift of (2.66)
            np.testing.assert_allclose(r.x_hat[k + 1, i], nxt, rtol=1e-12, atol=1e-12)
    assert r.extras["singular"].shape == (5, 6)


# ----------------------------------------------------------------------------- exchange rounds within a sample
def sweeps(net: LeaderFollowerNetwork, est: np.ndarray, lead: np.ndarray, rounds: int, rho, sigma) -> np.ndarray:
    """``rounds`` Jacobi sweeps of the implicit observer correction from the estimates ``est`` (N, d) of step k.

    Sweep ``r``: ``y_i = sum_j a_ij (w_j - xhat_i) + b_i (x_0 - xhat_i)`` with the neighbours' sweep ``r - 1``
    values ``w_j`` (``w = xhat`` before the first) and the own estimate ``xhat_i``, then
    ``w_i = xhat_i + (y_i - y_i+) / hd_i`` with ``y_i+`` the implicit resolvent and ``hd_i = sum_j a_ij + b_i``.
    """
    hd = (net.A.sum(axis=1) + net.b)[:, None]
    w = est.copy()
    for _ in range(rounds):
        y = net.A @ w - net.A.sum(axis=1)[:, None] * est + net.b[:, None] * (lead[None, :] - est)
        w = est + (y - resolvent(y, hd * T * np.asarray(sigma), hd * T * np.asarray(rho))) / hd
    return w


@pytest.mark.parametrize("rounds", [1, 2, 3])
def test_exchange_rounds_are_jacobi_sweeps_of_the_si_observer_step(rounds):
    net = weighted_chain()
    a = np.array([0.3, 0.4, 0.5])
    p = SingleIntegratorProtocol(net, 0.5, 0.5, a, math.pi, u0_max=0.1, d_max=0.2, check="ignore")
    rng = np.random.default_rng(9)
    xhat0, x0 = rng.uniform(-3, 3, (3, 1)), rng.uniform(-3, 3, (3, 1))
    steps = round(p.observer_time / T) + 15
    r = run_agents(LinearFixedTimeAgent(p, T, xhat0=xhat0), net, x0, steps, np.array([0.7]),
                   strategy=ExchangeRounds(rounds))  # fmt: skip
    assert r.meta["strategy"] == {"type": "ExchangeRounds", "rounds": rounds}
    lead = np.array([0.7])
    for k in range(steps):
        nxt = sweeps(net, r.x_hat[k], lead, rounds, p.rho, p.sigma)
        np.testing.assert_allclose(r.x_hat[k + 1], nxt, rtol=1e-12, atol=1e-12)
        if k * T >= p.observer_time:  # the held input solves the implicit law against xhat(k+1)
            rc = r.x[k, :, 0] - nxt[:, 0]
            u = (resolvent(rc, T * 0.5, T * (0.5 + a)) - rc) / T
            np.testing.assert_allclose(r.u[k, :, 0], u, rtol=1e-10, atol=1e-12)
    # the fixed-time API runs the same agents with rounds = observer_sweeps = 3 by default, and its 3 sweeps
    # are the centralised step of the continuous engine (and of the sampled engine before the one-loop redesign)
    if rounds == 3:
        api = p.simulate(x0, lead, steps * T, xhat0=xhat0, sample_period=T)
        assert api.meta["rounds"] == p.observer_sweeps == 3
        np.testing.assert_allclose(api.x_hat, r.x_hat, rtol=1e-12, atol=1e-12)
        for k in range(steps):
            central = p.observer_correct(k * T, T, api.x_hat[k], lead)
            np.testing.assert_allclose(api.x_hat[k + 1], central, rtol=1e-12, atol=1e-12)


def test_exchange_rounds_are_jacobi_sweeps_of_the_di_observer_step():
    net = weighted_chain()
    p = DoubleIntegratorProtocol(net, 10, 10, 10, 10, 0.5, 2 * math.pi, u0_max=0.0, check="ignore")
    rng = np.random.default_rng(10)
    lead = np.array([0.5, -0.2])  # a constant "leader" value (its velocity channel is not its derivative here)
    r = run_agents(LinearFixedTimeAgent(p, T, xhat0=rng.uniform(-2, 2, (3, 2))), net, rng.uniform(-2, 2, (3, 2)),
                   12, lead, strategy=ExchangeRounds(3))  # fmt: skip
    for k in range(12):
        c = sweeps(net, r.x_hat[k], lead, 3, [p.rho1, p.rho2], p.sigma)  # both channels, each its own rho
        np.testing.assert_allclose(r.x_hat[k + 1], np.column_stack([c[:, 0] + T * c[:, 1], c[:, 1]]),
                                   rtol=1e-12, atol=1e-12)  # fmt: skip


@pytest.mark.parametrize("rounds", [1, 3])
def test_rounds_observer_is_the_jacobi_iteration_for_a_resting_leader(rounds):
    """Errors small enough that the implicit sign term holds ``y+ = 0``: ``e(k+1) = (D^-1 A)^rounds e(k)`` exactly.

    ``rounds=1`` (one exchange per sample) is the averaging of the previous samples' estimates; the default 3
    rounds contract by the cube of its rate per sample.
    """
    net = LeaderFollowerNetwork(*thesis_fig22_followers())
    p = SingleIntegratorProtocol(net, 0.5, 0.5, 0.3, math.pi, u0_max=0.1, d_max=0.2)
    e0 = np.random.default_rng(7).uniform(-0.4, 0.4, 6)
    r = p.simulate(np.zeros((6, 1)), [1.0], 2.0, xhat0=(1.0 + e0)[:, None], sample_period=T, rounds=rounds)
    assert r.meta["rounds"] == rounds
    if rounds == 1:  # the same as the plain loop (one exchange per sample, no strategy)
        plain = run_agents(LinearFixedTimeAgent(p, T, xhat0=(1.0 + e0)[:, None]), net, np.zeros((6, 1)), 20,
                           np.array([1.0]))  # fmt: skip
        np.testing.assert_allclose(plain.x_hat, r.x_hat, rtol=0, atol=1e-15)
    J = np.linalg.matrix_power(jacobi(net), rounds)
    e = e0.copy()
    for k in range(1, 21):
        e = J @ e
        np.testing.assert_allclose(r.x_hat[k, :, 0] - 1.0, e, atol=1e-12)
    # geometric, not fixed-time: the error shrinks by the spectral radius of D^-1 A per exchange
    assert max(abs(np.linalg.eigvals(jacobi(net)))) == pytest.approx(0.8904, abs=1e-4)


@pytest.mark.parametrize(("graph", "rounds"), [("minilab", 1), ("fig22", 1), ("minilab", 3), ("fig22", 3)])
def test_rounds_observer_lags_a_constant_velocity_leader_by_the_jacobi_fixed_point(graph, rounds):
    """``e(k+1) = v T 1 + J^r e(k)``: the estimates lag by ``v T (I - J^r)^-1 1`` (chain, one exchange: 3, 4 v T)."""
    if graph == "minilab":
        a, b = minilab_chain()
        net = LeaderFollowerNetwork(np.maximum(a, a.T), b)
    else:
        net = LeaderFollowerNetwork(*thesis_fig22_followers())
    N, v = net.N, 0.2
    p = SingleIntegratorProtocol(net, 1.0, 1.0, 1.0, math.pi / 5, u0_max=v)
    r = run_agents(LinearFixedTimeAgent(p, T), net, np.linspace(1, -1, N)[:, None], 250, lambda t: np.array([v * t]),
                   strategy=ExchangeRounds(rounds))  # fmt: skip
    lag = v * T * np.linalg.solve(np.eye(N) - np.linalg.matrix_power(jacobi(net), rounds), np.ones(N))
    if graph == "minilab":
        np.testing.assert_allclose(lag, [3 * v * T, 4 * v * T] if rounds == 1 else [10 / 7 * v * T, 12 / 7 * v * T])
    np.testing.assert_allclose(r.x_leader[-1, 0] - r.x_hat[-1, :, 0], lag, rtol=1e-6)
    # the implicit control lands on the estimate: the followers lag as much (no disturbance)
    np.testing.assert_allclose(r.x_leader[-1, 0] - r.x[-1, :, 0], lag, rtol=1e-6)


def test_di_one_exchange_lag_for_a_constant_acceleration_leader():
    """Velocity channel ``e2 = a T (I - J)^-1 1``; positions ``e1 = (I - J)^-1 (T J e2 + a T^2 / 2 1)``."""
    a, b = minilab_chain()
    net = LeaderFollowerNetwork(np.maximum(a, a.T), b)
    acc = 0.1
    p = DoubleIntegratorProtocol(net, 10, 10, 10, 10, 1.0, 2 * math.pi, u0_max=acc)
    ctrl = LinearFixedTimeAgent(p, T)
    r = run_agents(ctrl, net, np.zeros((2, 2)), 150, lambda t: np.array([0.5 * acc * t * t, acc * t]))
    J, one = jacobi(net), np.ones(2)
    e2 = acc * T * np.linalg.solve(np.eye(2) - J, one)
    e1 = np.linalg.solve(np.eye(2) - J, T * J @ e2 + 0.5 * acc * T**2 * one)
    err = r.x_leader[-1][None, :] - r.x_hat[-1]
    np.testing.assert_allclose(err[:, 1], e2, rtol=1e-6)
    np.testing.assert_allclose(err[:, 0], e1, rtol=1e-6)


def test_explicit_law_is_unchanged_by_rounds():
    net = LeaderFollowerNetwork(*thesis_fig22_followers())
    p = SingleIntegratorProtocol(net, 0.5, 0.5, 0.3, 0.2, u0_max=0.1, d_max=0.2, check="ignore")
    kw = {"leader_input": lambda t: np.array([0.1 * np.sin(t)]), "sample_period": T, "scheme": "explicit"}
    default = p.simulate(np.linspace(-1, 1, 6), [0.0], 3.0, **kw)
    three = p.simulate(np.linspace(-1, 1, 6), [0.0], 3.0, rounds=3, **kw)
    assert default.meta["rounds"] == 1 and three.meta["rounds"] == 3
    np.testing.assert_array_equal(default.x, three.x)
    np.testing.assert_array_equal(default.x_hat, three.x_hat)


def test_unicycle_rounds_approach_the_exact_coupled_observer_step():
    """The continuous engine (and the sampled one before the one-loop redesign) solves the coupled implicit step
    exactly (active set); the agents' sweeps converge to it like ``rho(D^-1 A)^rounds`` (0.89 per round)."""
    from dmpc.fixedtime.unicycle import _ConsensusAdapter

    net = LeaderFollowerNetwork(*thesis_fig22_followers())
    p = UnicycleProtocol(net, 5.12, 5.12, 2.56, 2.56, a=0.3, b=0.8, u0_max=(0.1, 0.5), d_max=(0.2, 0.3),
                         rho=(10, 10.1, 10, 10.5), sigma=24.0)  # fmt: skip
    assert p.exchange_rounds == 30
    rng = np.random.default_rng(11)
    xhat0, lead = rng.uniform(-1, 1, (6, 4)), np.array([3.0, 2.0, 2.0, 0.5])
    adapter = _ConsensusAdapter(p, lambda t: np.zeros(2))
    exact = p.observer_predict(0.0, T, adapter.observer_correct(0.0, T, xhat0, lead))
    gaps = {}
    for rounds in (None, 1, 5, 30, 200):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = p.simulate(rng.uniform(-1, 1, (6, 4)), lead, T, xhat0=xhat0, sample_period=T, rounds=rounds)
        gaps[r.meta["rounds"] if rounds is not None else "default"] = float(np.abs(r.x_hat[1] - exact).max())
    assert gaps["default"] == gaps[30]
    assert gaps[1] > gaps[5] > gaps[30] > gaps[200]
    assert gaps[30] <= 0.05 * gaps[1] and gaps[200] < 1e-8


# ----------------------------------------------------------------------------- the result kind
def test_continuous_engine_returns_a_fixed_time_result_with_k_minus_1_inputs():
    net = weighted_chain()
    p = SingleIntegratorProtocol(net, 0.5, 0.5, 0.3, math.pi, u0_max=0.1, d_max=0.2, check="ignore")
    # dt = record_dt and small states: one explicit plant step per record, x(k+1) = x(k) + dt u(k)
    r = p.simulate([0.02, -0.01, 0.005], [0.0], 1.5, dt=0.01, record_dt=0.01)
    assert type(r) is FixedTimeResult and r.kind == "fixed-time" and r.meta["mode"] == "continuous"
    K = r.t.size
    assert K == 151 and r.x.shape == (K, 3, 1) and r.x_hat.shape == (K, 3, 1) and r.x_leader.shape == (K, 1)
    assert r.u.shape == (K - 1, 3, 1) and r.du.shape == (K - 1, 3, 1)
    assert r.status.shape == (K - 1, 3) and set(r.status.ravel()) == {"ode"}
    assert r.graph_index.shape == (K - 1,) and r.T == pytest.approx(0.01)
    np.testing.assert_array_equal(r.y, r.x)
    assert r.meta["rejected_steps"] == 0
    np.testing.assert_allclose(np.diff(r.x, axis=0), 0.01 * r.u, atol=1e-15)
    assert np.abs(r.u[r.t[:-1] >= 1.0]).max() > 0  # the controller switched on at T_o = 1 s


def test_dmpc_load_round_trips_fixed_time_results(tmp_path):
    net = LeaderFollowerNetwork(*thesis_fig22_followers())
    p = UnicycleProtocol(net, 5.12, 5.12, 2.56, 2.56, a=0.3, b=0.8, u0_max=(0.1, 0.5), d_max=(0.2, 0.3),
                         rho=(10, 10.1, 10, 10.5), sigma=24.0)  # fmt: skip
    x0 = np.random.default_rng(8).uniform(-2, 2, (6, 4))
    si = SingleIntegratorProtocol(net, 0.5, 0.5, 0.3, math.pi, u0_max=0.1, d_max=0.2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        runs = {
            "sampled": p.simulate(x0, [3, 2, 2, 0.5], 2.0, leader_input=lambda t: np.array([0.1 * np.sin(t), 0.0]),
                                  sample_period=T),
            "continuous": si.simulate(np.arange(6.0), [0.0], 1.0, record_dt=0.05),
        }  # fmt: skip
    for name, r in runs.items():
        r.meta["tol"] = 0.05
        r.save(tmp_path / name)
        back = dmpc.load(tmp_path / name)
        assert type(back) is FixedTimeResult and back.kind == "fixed-time"
        assert back.T == r.T
        for field in ("t", "x", "y", "u", "du", "status", "solve_time", "iterations", "fallback", "graph_index",
                      "leader"):  # fmt: skip
            np.testing.assert_array_equal(getattr(back, field), getattr(r, field), err_msg=f"{name}: {field}")
        assert set(back.extras) == set(r.extras)
        for key, arr in r.extras.items():
            np.testing.assert_array_equal(back.extras[key], arr, err_msg=f"{name}: extras[{key}]")
            assert back.extras[key].dtype == arr.dtype
        np.testing.assert_array_equal(back.x_hat, r.x_hat)
        np.testing.assert_array_equal(back.x_leader, r.x_leader)
        assert back.meta["mode"] == name and back.meta["protocol"] == r.meta["protocol"]
        assert back.summary() == r.summary()
    assert {"pose", "leader_pose", "v", "v_cmd", "omega", "singular", "estimate"} <= set(runs["sampled"].extras)
    assert runs["sampled"].extras["v"].shape == (20, 6) and runs["sampled"].extras["pose"].shape == (21, 6, 3)


# ----------------------------------------------------------------------------- plant and leader signal
def test_substep_plant_samples_the_disturbance_at_every_substep():
    # x' = u + d(t) with d = t: Euler substeps give x(T) = x + T u + sum_j h (t + j h)
    plant = SubstepPlant(lambda t, h, x, u, d: x + h * (u + d), 1, 1, dt=0.025, disturbance=lambda t, x: t)
    out = plant.step(1.0, 0.1, [np.array([0.0]), np.array([2.0])], [np.array([1.0]), np.array([-1.0])])
    h = 0.025
    drift = sum(h * (1.0 + j * h) for j in range(4))
    np.testing.assert_allclose([o[0] for o in out], [0.1 + drift, 2.0 - 0.1 + drift], rtol=1e-14)
    with pytest.raises(DimensionError, match="disturbance"):
        SubstepPlant(lambda t, h, x, u, d: x, 1, 1, 0.01, disturbance=lambda t, x: np.zeros((3, 2))).step(
            0.0, 0.1, [np.zeros(1)], [np.zeros(1)]
        )


def test_sampled_ode_is_rk4_with_substeps():
    # x' = x: each RK4 step multiplies by 1 + h + h^2/2 + h^3/6 + h^4/24
    f = SampledODE(lambda t, x: x, [1.0], 0.1, dt=0.05)
    h = 0.05
    g = 1 + h + h**2 / 2 + h**3 / 6 + h**4 / 24
    assert f(0.3)[0] == pytest.approx(g**6, rel=1e-14)
    assert f(0.1)[0] == pytest.approx(g**2, rel=1e-14)  # cached samples are read back
    with pytest.raises(ParameterError, match="sample time"):
        f(0.15)


# ----------------------------------------------------------------------------- specs and options
def test_describe_and_build_round_trip():
    net = weighted_chain()
    si = SingleIntegratorProtocol(net, 0.5, 0.5, [0.3, 0.4, 0.5], math.pi, 0.1, 0.2, check="warn")
    di = DoubleIntegratorProtocol(net, 20, 20, 10, 10, 0.3, 4.18, 0.1, 0.2, check="ignore")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        uni = UnicycleProtocol(LeaderFollowerNetwork(*thesis_fig22_followers()), 5.12, 5.12, 2.56, 2.56, a=0.3,
                               b=0.8, eps=2.0, final_law="sliding")  # fmt: skip
    ctrls = [LinearFixedTimeAgent(si, T, "explicit", xhat0=np.ones((3, 1))), LinearFixedTimeAgent(di, 0.05),
             UnicycleConsensusAgent(uni, T)]  # fmt: skip
    for c in ctrls:
        spec = c.describe()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            again = build(spec)
        assert type(again) is type(c) and again.describe() == spec
    ud = lambda t: np.array([0.0, 1.0])  # noqa: E731
    tr = UnicycleTrackingAgent(UnicycleTracking(20, 20, 10, 10, d_max=(1, 1), v_max=0.8), T, leader_input=ud)
    spec = tr.describe()
    with pytest.raises(ParameterError, match="leader_input"):
        build(spec)  # the repr of u_d is not the function
    again = build({**spec, "leader_input": ud})
    assert again.leader_input is ud and protocol_from_spec(spec["protocol"]).describe() == spec["protocol"]
    with pytest.raises(ParameterError, match="unknown fixed-time protocol"):
        protocol_from_spec({"protocol": "triple-integrator"})


def test_agent_refuses_what_it_cannot_honour():
    net = weighted_chain()
    p = SingleIntegratorProtocol(net, 0.5, 0.5, 0.3, math.pi, 0.1, 0.2, check="ignore")
    with pytest.raises(ParameterError, match="scheme"):
        LinearFixedTimeAgent(p, T, "rk4")
    with pytest.raises(ParameterError, match="T"):
        LinearFixedTimeAgent(p, 0.0)
    with pytest.raises(DimensionError, match="xhat0"):
        LinearFixedTimeAgent(p, T, xhat0=np.zeros((3, 2)))
    with pytest.raises(ParameterError, match="lacks the local law"):
        LinearFixedTimeAgent(object(), T)
    with pytest.raises(ParameterError, match="solver"):
        dmpc.simulate(LinearFixedTimeAgent(p, T), net.A, np.zeros((3, 1)), 2, dmpc.TeamOptions(solver="osqp"))
    with pytest.raises(ParameterError, match="record_dt"):
        p.simulate(np.zeros(3), [0.0], 1.0, sample_period=T, record_dt=0.01)
