"""Engine: settling before the bound across initial-condition scales, both modes; bad inputs.

Sampled runs go through the one team loop, by default with 3 exchange rounds per sample (``rounds=1``: one
exchange); their bands are derived from the graph's Jacobi matrix ``J = D^-1 A`` and its power ``J^rounds``
(see tests/fixedtime/test_agents.py for the exact fixed points).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmpc.errors import DimensionError, ParameterError
from dmpc.fixedtime import DoubleIntegratorProtocol, LeaderFollowerNetwork, SingleIntegratorProtocol
from dmpc.graphs import thesis_fig22_followers

SCALES = [1e-3, 1e-1, 1e1, 1e3, 1e4]
TOL_CONT = 1e-3  # continuous mode


@pytest.fixture(scope="module")
def net6() -> LeaderFollowerNetwork:
    return LeaderFollowerNetwork(*thesis_fig22_followers())


@pytest.fixture(scope="module")
def si(net6) -> SingleIntegratorProtocol:
    return SingleIntegratorProtocol(net6, 0.5, 0.5, 0.3, math.pi, u0_max=0.1, d_max=0.2)


@pytest.fixture(scope="module")
def di(net6) -> DoubleIntegratorProtocol:
    return DoubleIntegratorProtocol(net6, 20, 20, 10, 10, 0.3, 4.18, u0_max=0.1, d_max=0.2)


def u0_sin(t):
    return np.array([0.1 * math.sin(t)])


def d_sin(t, x):
    return np.full((x.shape[0], 1), 0.2 * math.sin(t))


def _ics(seed, scale, n, count):
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-scale, scale, (6, n)), rng.uniform(-scale, scale, (6, n))) for _ in range(count)]


@pytest.mark.slow
@pytest.mark.parametrize("scale", SCALES)
def test_si_continuous_settles_before_bound(si, scale):
    for x0, xh0 in _ics(11, scale, 1, 2):
        r = si.simulate(x0, [0.0], si.settling_bound + 0.5, leader_input=u0_sin, disturbance=d_sin, xhat0=xh0)
        assert r.observer_settling_time(TOL_CONT) <= si.observer_time
        assert r.settling_time(TOL_CONT) <= si.settling_bound


@pytest.mark.slow
@pytest.mark.parametrize("scale", SCALES)
def test_di_continuous_settles_before_bound(di, scale):
    for x0, xh0 in _ics(12, scale, 2, 1):
        r = di.simulate(x0, [3.0, 2.0], di.settling_bound + 0.3, leader_input=u0_sin, disturbance=d_sin, xhat0=xh0)
        assert r.observer_settling_time(TOL_CONT) <= di.observer_time
        assert r.settling_time(TOL_CONT) <= di.settling_bound


def lag_factor(net: LeaderFollowerNetwork, rounds: int = 1) -> float:
    """``max_i [(I - J^r)^-1 1]_i``, ``J = D^-1 A``: with ``r`` exchange rounds per sample the observer lags a
    leader of speed v by at most v Ts this (tests/fixedtime/test_agents.py)."""
    J = np.linalg.matrix_power(net.A / np.diag(net.H)[:, None], rounds)
    return float(np.linalg.solve(np.eye(net.N) - J, np.ones(net.N)).max())


# ----------------------------------------------------------------------------- 10 Hz, default exchange rounds
@pytest.mark.parametrize("scale", SCALES[:3])
def test_si_sampled_10hz_settles_before_bound(si, net6, scale):
    # default: 3 exchange rounds (Jacobi sweeps) per sample; the estimates then lag |u0| <= 0.1 by at most
    # Ts 0.1 lag_factor(3) = 0.037 and the followers settle to 0.05 before (2.18) = 7.28 s
    assert lag_factor(net6, 3) == pytest.approx(3.6556, abs=1e-4)
    for x0, xh0 in _ics(13, scale, 1, 3):
        r = si.simulate(x0, [0.0], 9.0, u0_sin, d_sin, xhat0=xh0, sample_period=0.1)
        assert r.meta["rounds"] == 3
        assert r.settling_time(0.05) <= si.settling_bound
        est = np.abs(r.x_hat - r.x_leader[:, None, :]).max(axis=(1, 2))
        assert est[r.t >= si.observer_time + 1.0].max() <= 0.1 * 0.1 * lag_factor(net6, 3)


@pytest.mark.slow
@pytest.mark.parametrize("scale", SCALES[3:])
def test_si_sampled_10hz_large_initial_errors_settle_before_bound(si, scale):
    for x0, xh0 in _ics(13, scale, 1, 2):
        r = si.simulate(x0, [0.0], 9.0, u0_sin, d_sin, xhat0=xh0, sample_period=0.1)
        assert r.settling_time(0.05) <= si.settling_bound


@pytest.mark.parametrize("scale", SCALES[:3])
def test_di_sampled_10hz_settles_before_bound(di, scale):
    # (2.37) = 4.03 s; the estimates lag by at most lag_factor(3) (Ts 0.1 + Ts^2 0.1 / 2) < 0.05
    for x0, xh0 in _ics(14, scale, 2, 2):
        r = di.simulate(x0, [3.0, 2.0], 6.0, u0_sin, d_sin, xhat0=xh0, sample_period=0.1)
        assert r.meta["rounds"] == 3 and np.all(np.isfinite(r.x))
        assert r.settling_time(0.05) <= di.settling_bound


# ----------------------------------------------------------------------------- 10 Hz, one exchange per sample
@pytest.mark.parametrize("scale", SCALES[:3])
def test_si_sampled_10hz_one_exchange_enters_its_band_before_bound(si, net6, scale):
    # one exchange per sample: estimates lag by <= Ts u0_max lag_factor (10 on this graph), and the held input
    # lets the disturbance move a follower by <= Ts d_max more
    band = 0.1 * (0.1 * lag_factor(net6) + 0.2)
    assert band == pytest.approx(0.12)
    for x0, xh0 in _ics(13, scale, 1, 3):
        r = si.simulate(x0, [0.0], 10.0, u0_sin, d_sin, xhat0=xh0, sample_period=0.1, rounds=1)
        assert r.meta["rounds"] == 1
        assert r.settling_time(band) <= si.settling_bound
        assert np.abs(r.x_hat - r.x_leader[:, None, :]).max(axis=(1, 2))[r.t >= 5.0].max() <= 0.1 * 0.1 * 10


@pytest.mark.slow
@pytest.mark.parametrize("scale", SCALES[3:])
def test_si_sampled_10hz_one_exchange_large_initial_errors_settle_but_not_in_fixed_time(si, net6, scale):
    # Known limitation (docs/fixedtime.md): the one-exchange observer averages (Jacobi, rate 0.89 per sample on
    # this graph, tests/fixedtime/test_agents.py), so from large errors it needs a number of samples growing
    # with log(scale); the runs still settle into the band, after (2.18) at scale 1e4.
    band = 0.1 * (0.1 * lag_factor(net6) + 0.2)
    for x0, xh0 in _ics(13, scale, 1, 2):
        r = si.simulate(x0, [0.0], 12.0, u0_sin, d_sin, xhat0=xh0, sample_period=0.1, rounds=1)
        assert r.settling_time(band) < 12.0


@pytest.mark.parametrize("scale", SCALES[:3])
def test_di_sampled_10hz_one_exchange_observer_reaches_its_band(di, net6, scale):
    # velocity channel: lag <= Ts u0_max lag_factor = 0.1; positions add (I - J)^-1 (Ts J e2 + Ts^2 u0_max / 2)
    # <= lag_factor (Ts 0.1 + 0.0005) = 0.105
    band = lag_factor(net6) * (0.1 * 0.1 + 0.5 * 0.1**2 * 0.1)
    for x0, xh0 in _ics(14, scale, 2, 2):
        r = di.simulate(x0, [3.0, 2.0], 8.0, u0_sin, d_sin, xhat0=xh0, sample_period=0.1, rounds=1)
        assert np.all(np.isfinite(r.x))
        assert r.observer_settling_time(band) < 8.0


def test_implicit_removes_chattering_at_10hz(si):
    x0 = np.linspace(-1, 1, 6)
    kw = {"leader_input": u0_sin, "disturbance": d_sin, "sample_period": 0.1}
    imp = si.simulate(x0, [0.0], 12.0, scheme="implicit", **kw)
    exp = si.simulate(x0, [0.0], 12.0, scheme="explicit", **kw)
    band_imp = imp.steady_state_band(9.0)
    band_exp = exp.steady_state_band(9.0)
    # explicit: the sign term alone moves e by Ts (beta + a) = 0.08 per sample
    assert band_exp > 0.04
    assert band_imp < 0.5 * band_exp


def test_explicit_sampled_cubic_term_diverges_for_large_states(si):
    # forward Euler of e' = -alpha e^2 at Ts = 0.1 is unstable once Ts alpha |e| > 2, i.e. |e| > 40
    r = si.simulate(np.full(6, 1e3), [0.0], 3.0, sample_period=0.1, scheme="explicit", xhat0=np.zeros(6))
    assert math.isinf(r.settling_time(1.0))


def test_default_estimates_differ_from_leader(si):
    r = si.simulate(np.arange(1.0, 7.0), [0.0], 0.5)
    assert np.all(np.abs(r.x_hat[0, :, 0]) > 0.5)  # the default estimate is the own state, not x0


def test_result_shapes(si, di):
    r = si.simulate(np.zeros(6), [1.0], 1.0, record_dt=0.1)
    assert r.t.shape == (11,)
    assert r.x.shape == (11, 6, 1) and r.x_hat.shape == (11, 6, 1)
    assert r.x_leader.shape == (11, 1) and r.u.shape == (10, 6, 1)  # u[k] is held on [t_k, t_k+1)
    r = di.simulate(np.zeros((6, 2)), [1.0, 0.0], 1.0, sample_period=0.1)
    # sampled runs are recorded at the samples: K = 1 s / 0.1 s + 1
    assert r.x.shape == (11, 6, 2) and r.u.shape == (10, 6, 1) and r.x_leader.shape == (11, 2)
    assert r.x_hat.shape == (11, 6, 2) and r.meta["mode"] == "sampled" and r.meta["substeps"] == 10
    assert r.t[-1] == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"x0": np.zeros(5)}, DimensionError, "x0"),
        ({"x0": np.array([0, 0, np.nan, 0, 0, 0.0])}, ParameterError, "x0 must be finite"),
        ({"leader_x0": [0.0, 1.0]}, DimensionError, "leader_x0"),
        ({"leader_x0": [np.inf]}, ParameterError, "leader_x0"),
        ({"xhat0": np.full(6, np.nan)}, ParameterError, "xhat0"),
        ({"xhat0": np.zeros((6, 2))}, DimensionError, "xhat0"),
        ({"t_final": 0.0}, ParameterError, "t_final"),
        ({"dt": -1e-3}, ParameterError, "dt"),
        ({"sample_period": 0.0}, ParameterError, "sample_period"),
        ({"scheme": "rk4"}, ParameterError, "scheme"),
        ({"sample_period": 0.1, "record_dt": 0.01}, ParameterError, "record_dt"),
        ({"rounds": 3}, ParameterError, "rounds applies to the sampled mode"),
        ({"sample_period": 0.1, "rounds": 0}, ParameterError, "rounds"),
        ({"sample_period": 0.1, "rounds": 2.0}, ParameterError, "rounds must be an integer"),
        ({"disturbance": lambda t, x: np.zeros((3, 3))}, ParameterError, "disturbance"),
        ({"leader_input": lambda t: np.zeros(4)}, ParameterError, "leader_input"),
    ],
)
def test_simulate_rejects_bad_inputs(si, kwargs, error, match):
    args = {"x0": np.zeros(6), "leader_x0": [0.0], "t_final": 1.0}
    args.update(kwargs)
    with pytest.raises(error, match=match):
        si.simulate(**args)
