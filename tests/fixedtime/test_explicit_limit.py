"""The explicit (forward-Euler) observer step at a sample period: refused where it provably diverges, recorded otherwise.

Independent references: a forward-Euler rollout of the observer correction written here (not the
agents' code) against the step limit ``T^2 lambda_min(L+B)^2 rho sigma > 1`` of
:mod:`dmpc.fixedtime.explicit_limit`, and the scalar map ``w+ = |w - T b (rho + sigma w^2)|``, whose
fixed-point interval exists exactly below the limit.  The defect: the bounded unicycle consensus with the
explicit scheme at 10 Hz stopped with a ``ParameterError`` from ``frenet_coordinates`` on a NaN estimate.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from dmpc import fixedtime as ft
from dmpc.errors import GainConditionWarning, ParameterError
from dmpc.fixedtime.explicit_limit import check_explicit_observer, explicit_step_limit
from dmpc.graphs import thesis_fig22_followers

REFUSED = "too long for the explicit observer step"
LEADER = np.array([0.0, 0.0, 0.0, 0.2, 0.8])  # the 5.4.2 leader circle


@pytest.fixture(scope="module")
def net() -> ft.LeaderFollowerNetwork:
    return ft.LeaderFollowerNetwork(*thesis_fig22_followers())


def _starts(seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-1.5, 1.5, (6, 2)), rng.uniform(-3, 3, 6)]), rng.uniform(-0.5, 0.5, (6, 2))


def _acc(t: float) -> np.ndarray:
    return np.array([0.05 * np.sin(t), 0.3 * np.cos(t)])


def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GainConditionWarning)
        return fn(*args, **kwargs)


# ----------------------------------------------------------------------------- the defect
def test_bounded_consensus_explicit_10hz_is_refused_before_the_first_step(net):
    """The reported run (eps = 10 on the Fig. 2.2 stand-in, 10 Hz explicit): refused, naming sample_period."""
    xf, off = _starts()
    bp = ft.BoundedUnicycleProtocol(net, eps=10.0, u0_max=(0.05, 0.3), offsets=off)
    t_max = explicit_step_limit(net.H, bp.rho, bp.sigma).min()
    assert 0.08 < t_max < 0.1  # 1 / (lambda_min sqrt(rho sigma)) = 0.0822 s
    with pytest.raises(ParameterError, match=rf"sample_period = 0.1 s is {REFUSED}.*sample_period < 0.08\d* s"):
        bp.simulate(xf, LEADER, 4.0, leader_input=_acc, sample_period=0.1, dt=0.01, scheme="explicit")
    # the implicit scheme has no such limit: the same configuration runs and its estimates converge
    r = _quiet(bp.simulate, xf, LEADER, 2.0, leader_input=_acc, sample_period=0.1, dt=0.01)
    assert not r.meta["diverged"] and np.abs(r.x_hat[-1] - r.x_leader[-1]).max() < 0.05


def test_bounded_consensus_explicit_below_the_limit_diverges_without_crashing(net):
    """Below T_max the explicit step still diverges from these starts: recorded, counted, zero-input fallback."""
    xf, off = _starts()
    bp = ft.BoundedUnicycleProtocol(net, eps=4.0, u0_max=(0.05, 0.3), offsets=off)
    assert explicit_step_limit(net.H, bp.rho, bp.sigma).min() > 0.1  # not predicted: not refused
    r = _quiet(bp.simulate, xf, LEADER, 3.0, leader_input=_acc, sample_period=0.1, dt=0.01, scheme="explicit")
    assert r.t[-1] == pytest.approx(3.0) and r.t[-1] > bp.observer_time  # ran past T_o, where the law reads xhat
    assert r.meta["diverged"] and not np.all(np.isfinite(r.x_hat))
    bad = r.status == "diverged"
    assert bad.any() and np.array_equal(bad, r.fallback)  # every non-finite decision is a counted fallback
    assert np.all(r.u[bad] == 0.0)  # the fallback stops the robot
    assert np.all(np.isfinite(r.x))  # the robots stay where they stopped
    # a decision is flagged exactly where the estimate it used is not a reference the law can take
    usable = np.isfinite(r.x_hat[:-1]).all(axis=-1) & (r.x_hat[:-1, :, 3] > 0)
    after = r.t[:-1] >= bp.observer_time - 1e-9
    assert np.array_equal(bad[after], ~usable[after])


def test_bounded_decide_gives_no_command_outside_the_law_domain(net):
    """A non-finite or non-moving estimated reference gets NaN (the agent's fallback), the other rows the law."""
    bp = ft.BoundedUnicycleProtocol(net, eps=4.0)
    x = np.array([[0.0, -0.5, 0.2, 0.0, 0.0]] * 3)
    ref = np.array([LEADER, [np.nan, 0.0, 0.0, 0.2, 0.8], [0.0, 0.0, 0.0, -0.1, 0.8]])
    t = bp.observer_time + 0.1
    u, modes, info = bp.decide(t, 0.1, x, ref, None, "explicit")
    u0, modes0, _ = bp.decide(t, 0.1, x[:1], ref[:1], None, "explicit")
    assert np.array_equal(u[0], u0[0]) and modes[0] == modes0[0] and np.all(np.isfinite(u0))
    assert np.all(np.isnan(u[1:])) and not info["capped"][1:].any()
    # before T_o the followers hold still and do not read the estimate (the default one, the own state, has v = 0)
    u, _, _ = bp.decide(0.5 * bp.observer_time, 0.1, x, np.array([LEADER, x[0], ref[2]]), None, "explicit")
    assert np.array_equal(u, np.zeros((3, 2)))
    u, _, _ = bp.decide(0.5 * bp.observer_time, 0.1, x[:1], ref[1:2], None, "explicit")  # a NaN estimate: flagged
    assert np.all(np.isnan(u))
    tracker = ft.BoundedUnicycleTracking()  # a tracker's reference is the leader: only non-finite rows are refused
    u, _, _ = tracker.decide(0.0, 0.1, x[:2], ref[:2], None)
    assert np.all(np.isfinite(u[0])) and np.all(np.isnan(u[1]))


def test_a_working_consensus_run_reports_ok_everywhere(net):
    """Implicit 10 Hz from the default estimates (own states, v = 0 before T_o): every decision ok, no fallback."""
    xf, off = _starts()
    bp = ft.BoundedUnicycleProtocol(net, eps=10.0, u0_max=(0.05, 0.3), offsets=off)
    r = _quiet(bp.simulate, xf, LEADER, 1.5, leader_input=_acc, sample_period=0.1, dt=0.01)
    assert np.all(r.status == "ok") and not r.fallback.any() and not r.meta["diverged"]
    assert np.all(r.x_hat[0, :, 3] == 0.0)  # the estimates did start at v = 0


# ----------------------------------------------------------------------------- the limit itself
def _correction_rollout(h_mat, rho, sigma, T, e0, steps):
    """Forward Euler of e' = -(rho sign(z) + sigma sig(z)^2), z = H e (one component, leader at rest)."""
    e, out = e0.copy(), [float(e0 @ h_mat @ e0)]
    with np.errstate(over="ignore", invalid="ignore"):  # the growth overflows within a few steps from large e0
        for _ in range(steps):
            z = h_mat @ e
            e = e - T * (rho * np.sign(z) + sigma * np.sign(z) * z * z)
            out.append(float(e @ h_mat @ e))
    return np.array(out)


@pytest.mark.parametrize("scale", [1e-6, 1e-2, 1.0, 30.0])
def test_above_the_limit_every_step_expands_the_error(net, scale):
    """T just above T_max: ||e||_H^2 grows every step, by at least rho (T^2 lmin^2 rho sigma - 1) / (lmin sigma)."""
    rho, sigma = 3.0, 5.0
    t_max = float(explicit_step_limit(net.H, np.array([rho]), np.array([sigma]))[0])
    lmin = float(np.linalg.eigvalsh(net.H)[0])
    assert t_max == pytest.approx(1.0 / (lmin * math.sqrt(rho * sigma)))
    T = 1.01 * t_max
    gain = rho * (T**2 * lmin**2 * rho * sigma - 1.0) / (lmin * sigma)
    rng = np.random.default_rng(int(scale * 1e6) % 2**32)
    for _ in range(20):
        v = _correction_rollout(net.H, rho, sigma, T, scale * rng.normal(size=6), 12)
        v = v[np.isfinite(v)]
        assert np.all(np.diff(v) >= gain * (1 - 1e-9))
    with pytest.raises(ParameterError, match=REFUSED):
        check_explicit_observer(net.H, np.array([rho]), np.array([sigma]), T)
    check_explicit_observer(net.H, np.array([rho]), np.array([sigma]), 0.99 * t_max)  # below: not refused


def test_the_limit_is_sharp_for_one_follower():
    """N = 1, H = b: below T_max the scalar map has a start it contracts from; above, none (brute force)."""
    b, rho, sigma = 2.0, 3.0, 5.0
    t_max = float(explicit_step_limit(np.array([[b]]), np.array([rho]), np.array([sigma]))[0])
    w = np.geomspace(1e-6, 1e3, 20001)
    for T, contracts in ((0.98 * t_max, True), (1.02 * t_max, False)):
        w_next = np.abs(w - T * b * (rho + sigma * w * w))
        assert bool(np.any(w_next < w)) is contracts


# ----------------------------------------------------------------------------- the neighbouring protocols
def _chained(net, eps):
    return _quiet(ft.UnicycleProtocol, net, 5.12, 5.12, 2.56, 2.56, a=0.3, b=0.8, eps=eps, u0_max=(0.1, 0.5),
                  d_max=(0.2, 0.3))  # fmt: skip


@pytest.mark.parametrize(
    "make, x0, leader",
    [
        (lambda net: _chained(net, 9.0), np.random.default_rng(5).uniform(-3, 3, (6, 4)), [3.0, 2.0, 2.0, 0.5]),
        (lambda net: ft.SingleIntegratorProtocol(net, 0.5, 0.5, 0.3, 3 * math.pi, 0.1, 0.2), np.arange(6.0), [0.5]),
        (
            lambda net: ft.DoubleIntegratorProtocol(net, 20, 20, 10, 10, 0.3, 9.0, 0.1, 0.2),
            np.column_stack([np.arange(6.0), np.zeros(6)]),
            [3.0, 2.0],
        ),
    ],
    ids=["chained-consensus", "single-integrator", "double-integrator"],
)
def test_neighbouring_observers_are_refused_above_the_limit(net, make, x0, leader):
    """Chained consensus (2.66), SI (2.7), DI (2.23): the same rule at 10 Hz; implicit and continuous runs go on."""
    p = make(net)
    rho, sigma = p.observer_gains()
    t_max = explicit_step_limit(net.H, rho, sigma).min()
    assert t_max < 0.1
    with pytest.raises(ParameterError, match=REFUSED):
        p.simulate(x0, leader, 1.0, sample_period=0.1, scheme="explicit")
    assert not _quiet(p.simulate, x0, leader, 0.3, sample_period=0.1).meta["diverged"]
    slow = 0.9 * t_max  # below the limit the explicit run is not refused (it is a result, whatever it does)
    r = _quiet(p.simulate, x0, leader, 3 * slow, sample_period=slow, scheme="explicit")
    assert r.meta["scheme"] == "explicit" and np.array_equal(r.status == "diverged", r.fallback)


def test_chained_consensus_explicit_below_the_limit_records_its_divergence(net):
    """2.6.2's gains (T_max = 0.235 s): the explicit 10 Hz observer overflows; recorded, the robots kept finite."""
    p = _quiet(ft.UnicycleProtocol, net, 5.12, 5.12, 2.56, 2.56, a=0.3, b=0.8, u0_max=(0.1, 0.5), d_max=(0.2, 0.3),
               rho=(10.0, 10.1, 10.0, 10.5), sigma=24.0)  # fmt: skip
    assert explicit_step_limit(net.H, p.rho, p.sigma).min() > 0.2
    x0 = np.random.default_rng(2).uniform(-5, 5, (6, 4))
    r = _quiet(p.simulate, x0, [3.0, 2.0, 2.0, 0.5], 2.0, sample_period=0.1, scheme="explicit")
    assert r.meta["diverged"] and (r.status == "diverged").any()
    assert np.array_equal(r.status == "diverged", r.fallback) and np.all(r.u[r.fallback] == 0.0)


def test_trackers_have_no_observer_limit_and_record_divergence():
    """Chained tracking (no observer): never refused; its explicit 10 Hz law diverging is recorded, not raised."""
    tr = ft.UnicycleTracking(20.0, 20.0, 10.0, 10.0, d_max=(1.0, 10.0), v_max=5.0, x2_min=0.5)
    xs = np.array([[10.0, 1.0, 3.0, 1.0], [-2.0, 0.5, -1.0, 2.0]])
    r = _quiet(tr.simulate, xs, [0.0, 0.3, 0.0, 0.0], 4.0, leader_input=lambda t: np.array([0.3 * np.sin(t), 1.0]),
               sample_period=0.1, dt=0.005, scheme="explicit")  # fmt: skip
    assert r.meta["diverged"] and r.t[-1] == pytest.approx(4.0)
    bt = ft.BoundedUnicycleTracking()  # bounded tracker, explicit 10 Hz: runs (no observer to refuse)
    rb = _quiet(bt.simulate, [-1.0, -1.0, 0.0], [0.0, 0.0, 0.0, 0.3, 0.0], 3.0, sample_period=0.1, dt=0.1,
                scheme="explicit")  # fmt: skip
    assert not rb.meta["diverged"] and np.all(rb.status == "ok")


@pytest.mark.parametrize(
    "make, agent",
    [
        (lambda net: ft.SingleIntegratorProtocol(net, 0.5, 0.5, 0.3, 3 * math.pi, 0.1, 0.2), "LinearFixedTimeAgent"),
        (lambda net: ft.DoubleIntegratorProtocol(net, 20, 20, 10, 10, 0.3, 9.0, 0.1, 0.2), "LinearFixedTimeAgent"),
        (lambda net: _chained(net, 9.0), "UnicycleConsensusAgent"),
        (lambda net: ft.BoundedUnicycleProtocol(net, eps=10.0, u0_max=(0.05, 0.3)), "BoundedConsensusAgent"),
    ],
    ids=["single-integrator", "double-integrator", "chained-consensus", "bounded-consensus"],
)
def test_agents_built_by_hand_refuse_the_same_periods(net, make, agent):
    """An agent built directly (for ``dmpc.simulate``) checks its ``T`` against the same limit as the engine."""
    from dmpc.fixedtime import agents

    p, cls = make(net), getattr(agents, agent)
    t_max = explicit_step_limit(net.H, *p.observer_gains()).min()
    assert t_max < 0.1
    with pytest.raises(ParameterError, match=rf"^T = 0.1 s is {REFUSED}.*use T < "):
        cls(p, 0.1, "explicit")
    assert cls(p, 0.1, "implicit").scheme == "implicit"  # the implicit scheme has no such limit
    assert cls(p, 0.9 * t_max, "explicit").T == pytest.approx(0.9 * t_max)
