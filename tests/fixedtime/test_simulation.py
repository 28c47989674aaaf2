"""Engine: settling before the bound across initial-condition scales, both modes; bad inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmpc.errors import DimensionError, ParameterError
from dmpc.fixedtime import DoubleIntegratorProtocol, LeaderFollowerNetwork, SingleIntegratorProtocol
from dmpc.graphs import thesis_fig22_followers

SCALES = [1e-3, 1e-1, 1e1, 1e3, 1e4]
TOL_CONT = 1e-3  # continuous mode
TOL_SAMPLED = 0.05  # 10 Hz: the held input lets the leader/disturbance drift ~Ts (|u0| + |d|) per sample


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


@pytest.mark.parametrize("scale", SCALES)
def test_si_continuous_settles_before_bound(si, scale):
    for x0, xh0 in _ics(11, scale, 1, 2):
        r = si.simulate(x0, [0.0], si.settling_bound + 0.5, leader_input=u0_sin, disturbance=d_sin, xhat0=xh0)
        assert r.observer_settling_time(TOL_CONT) <= si.observer_time
        assert r.settling_time(TOL_CONT) <= si.settling_bound
        assert r.meta["runtime_s"] < 10


@pytest.mark.parametrize("scale", SCALES)
def test_di_continuous_settles_before_bound(di, scale):
    for x0, xh0 in _ics(12, scale, 2, 1):
        r = di.simulate(x0, [3.0, 2.0], di.settling_bound + 0.3, leader_input=u0_sin, disturbance=d_sin, xhat0=xh0)
        assert r.observer_settling_time(TOL_CONT) <= di.observer_time
        assert r.settling_time(TOL_CONT) <= di.settling_bound


@pytest.mark.parametrize("scale", SCALES)
def test_si_sampled_10hz_settles_before_bound(si, scale):
    for x0, xh0 in _ics(13, scale, 1, 3):
        r = si.simulate(x0, [0.0], 10.0, u0_sin, d_sin, xhat0=xh0, sample_period=0.1)
        assert r.settling_time(TOL_SAMPLED) <= si.settling_bound


@pytest.mark.parametrize("scale", SCALES[:-1])
def test_di_sampled_10hz_settles_before_bound(di, scale):
    for x0, xh0 in _ics(14, scale, 2, 3):
        r = di.simulate(x0, [3.0, 2.0], 8.0, u0_sin, d_sin, xhat0=xh0, sample_period=0.1)
        assert r.settling_time(TOL_SAMPLED) <= di.settling_bound


def test_di_sampled_10hz_largest_scale_exceeds_bound_slightly(di):
    # Known limitation (docs/fixedtime.md): at 10 Hz the implicit discretisation needs a few more
    # samples per decade of initial error; from |x| ~ 1e4 it settles, but ~10 % after (2.37).
    for x0, xh0 in _ics(15, 1e4, 2, 2):
        r = di.simulate(x0, [3.0, 2.0], 8.0, u0_sin, d_sin, xhat0=xh0, sample_period=0.1)
        ts = r.settling_time(TOL_SAMPLED)
        assert ts <= 1.25 * di.settling_bound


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
    assert r.x_leader.shape == (11, 1) and r.u.shape == (11, 6, 1)
    r = di.simulate(np.zeros((6, 2)), [1.0, 0.0], 1.0, sample_period=0.1)
    assert r.x.shape[1:] == (6, 2) and r.u.shape[1:] == (6, 1) and r.x_leader.shape[1:] == (2,)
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
        ({"disturbance": lambda t, x: np.zeros((3, 3))}, ParameterError, "disturbance"),
        ({"leader_input": lambda t: np.zeros(4)}, ParameterError, "leader_input"),
    ],
)
def test_simulate_rejects_bad_inputs(si, kwargs, error, match):
    args = {"x0": np.zeros(6), "leader_x0": [0.0], "t_final": 1.0}
    args.update(kwargs)
    with pytest.raises(error, match=match):
        si.simulate(**args)
