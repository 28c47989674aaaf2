"""The bounded fixed-time unicycle laws under the Minilab's limits (issue: the laws must respect the robot).

Independent references: numerical ODE solutions (scipy) of the scalar fixed-time law and of the
sliding motion, a brute-force projection on the reference circle, central differences of the
path-frame coordinates along unicycle motions, brute-force closed-loop runs from random starts
against the derived bound, the continuous run as the limit of the sampled ones, and Theorem 5's
bound for the thesis's tracker on a reference that satisfies Assumption 5.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from dmpc import fixedtime as ft
from dmpc.errors import DimensionError, GainConditionWarning, ParameterError
from dmpc.fixedtime.bounded import as_chained, twist_plant_step
from dmpc.fixedtime.bounded_sliding import BoundedSliding
from dmpc.fixedtime.consistent import (
    explicit_euler_power,
    fixed_time_flow,
    fixed_time_settling,
    implicit_euler_power,
)
from dmpc.fixedtime.pathframe import PathFrameLaw, frenet_coordinates, wrap_angle
from dmpc.metrics import settling_time

LINE = np.array([0.0, 0.0, 0.0, 0.3, 0.0])  # thesis 5.4.1 line
CIRCLE = np.array([0.0, 0.0, 0.0, 0.2, 0.8])  # thesis 5.4.2 leader circle (radius 0.25 m)


def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GainConditionWarning)
        return fn(*args, **kwargs)


# ----------------------------------------------------------------------------- consistent discretisation
def _rhs(k1, k2, up=math.inf, down=math.inf):
    def f(t, x):
        law = k1 * np.sign(x) * np.sqrt(np.abs(x)) + k2 * np.sign(x) * np.abs(x) ** 1.5
        return -np.clip(law, -up, down)

    return f


@pytest.mark.parametrize("x0", [1e-4, 0.3, -2.0, 7.0])
@pytest.mark.parametrize("rates", [(math.inf, math.inf), (0.2, 0.5)])
def test_exact_flow_matches_an_ode_solver(x0, rates):
    k1, k2 = 1.0, 0.5
    down, up = rates
    T = float(fixed_time_settling(x0, k1, k2, down, up))
    sol = solve_ivp(_rhs(k1, k2, up, down), (0.0, 0.999 * T), [x0], rtol=1e-11, atol=1e-14, dense_output=True)
    for t in np.linspace(0.0, 0.999 * T, 7):
        assert float(fixed_time_flow(x0, t, k1, k2, down, up)) == pytest.approx(sol.sol(t)[0], rel=1e-6, abs=1e-9)
    assert float(fixed_time_flow(x0, T, k1, k2, down, up)) == 0.0
    # the settling time is the integral of dx / speed (quadrature, independent of the closed form)
    speed = lambda a: min(k1 * math.sqrt(a) + k2 * a**1.5, down if x0 > 0 else up)  # noqa: E731
    assert T == pytest.approx(quad(lambda a: 1.0 / speed(a), 0.0, abs(x0), limit=200)[0], rel=1e-6)


def test_fixed_time_bound_holds_for_any_initial_value():
    k1, k2 = 1.0, 0.5
    T = fixed_time_settling(np.logspace(-6, 12, 50), k1, k2)
    assert np.all(T < math.pi / math.sqrt(k1 * k2)) and T[-1] > 0.999 * math.pi / math.sqrt(k1 * k2)


def test_discrete_schemes_on_the_scalar_homogeneous_example():
    """Exact flow: zero from sample ceil(T/h) on; implicit Euler: never zero; explicit Euler: chatters."""
    k1, k2, h, x0 = 1.0, 0.5, 0.1, 2.0
    n_zero = math.ceil(float(fixed_time_settling(x0, k1, k2)) / h)
    x_c, x_i, x_e = x0, x0, x0
    seq_c, seq_i, seq_e = [], [], []
    for _ in range(300):
        x_c = float(fixed_time_flow(x_c, h, k1, k2))
        x_i = float(implicit_euler_power(x_i, h, k1, k2))
        x_e = float(explicit_euler_power(x_e, h, k1, k2))
        seq_c.append(x_c)
        seq_i.append(x_i)
        seq_e.append(x_e)
    seq_c, seq_i, seq_e = map(np.array, (seq_c, seq_i, seq_e))
    assert np.all(seq_c[: n_zero - 1] != 0.0) and np.all(seq_c[n_zero - 1 :] == 0.0)
    # implicit Euler: monotone, still nonzero where the exact flow is zero (it converges only asymptotically,
    # super-linearly: it reaches 0.0 by floating-point underflow, not by the scheme)
    assert np.all(seq_i[: n_zero + 2] > 1e-300) and np.all(np.diff(seq_i[: n_zero + 2]) < 0)
    assert np.max(np.abs(seq_e[-50:])) > 1e-4 and np.any(np.diff(np.sign(seq_e[-50:])) != 0)  # a chattering cycle
    # implicit Euler really is the implicit step: x+ + h (k1 sqrt(x+) + k2 x+^1.5) = x
    xp = float(implicit_euler_power(0.7, h, k1, k2))
    assert xp + h * (k1 * math.sqrt(xp) + k2 * xp**1.5) == pytest.approx(0.7, abs=1e-13)


# ----------------------------------------------------------------------------- bounded sliding block
BLOCK = BoundedSliding(3.0, 0.2, 2.0, 0.5, 1.0, 0.3, 0.1)


def test_bounded_block_input_bound_and_landing():
    rng = np.random.default_rng(0)
    p = rng.uniform(-1, 1, 4000) * rng.choice([1e-3, 1e-1, 1.0, 10.0, 1e3], 4000)
    q = rng.uniform(-3, 3, 4000)
    h = rng.uniform(1e-3, 0.3, 4000)
    w = BLOCK.step(p, q, h)
    assert np.all(np.abs(w) <= BLOCK.input_bound * (1 + 1e-12))
    qn = q + h * w
    pn = p + 0.5 * h * (q + qn)
    s_new = BLOCK.surface(pn, qn)
    inside = np.abs(w) < BLOCK.sign_gain(p) * (1 - 1e-9)
    assert np.max(np.abs(s_new[inside])) < 1e-9  # landed on the sliding surface
    # the implicit inclusion holds: w = -k sgn(s+) - sat psi(s+) off the surface
    off = ~inside
    expect = -BLOCK.sign_gain(p[off]) * np.sign(s_new[off]) - BLOCK.reach(s_new[off])
    assert np.max(np.abs(w[off] - expect)) < 1e-7


def test_slope_never_exceeds_its_saturation_or_the_start():
    rng = np.random.default_rng(1)
    for _ in range(20):
        p, q = rng.uniform(-5, 5), rng.uniform(-2.5, 2.5)
        top = max(abs(q), BLOCK.slope)
        for _ in range(300):
            w = float(BLOCK.step(p, q, 0.05))
            q_new = q + 0.05 * w
            p, q = p + 0.025 * (q + q_new), q_new
            assert abs(q) <= top * (1 + 1e-9)


@pytest.mark.parametrize("p0", [0.01, 0.3, 0.9, 4.0])
def test_sliding_distance_matches_the_integrated_motion(p0):
    def arrived(s, p):
        return p[0] - 1e-9

    arrived.terminal = True  # stop there: past the origin the motion is not Lipschitz and the solver crawls
    sol = solve_ivp(lambda s, p: BLOCK.q_star(p), (0.0, 20.0), [p0], rtol=1e-10, atol=1e-13, max_step=0.01,
                    events=arrived)  # fmt: skip
    assert float(BLOCK.sliding_time(p0)) == pytest.approx(sol.t_events[0][0], rel=2e-3)
    # below the thesis's phase bound (Lemma 2) plus the constant-slope part
    thesis = 2 * math.sqrt(2) / math.sqrt(BLOCK.alpha1) + 2 * math.sqrt(2) / math.sqrt(BLOCK.beta1)
    assert float(BLOCK.sliding_time(p0)) <= max(p0 - BLOCK.p_bar, 0.0) / BLOCK.slope + thesis


def test_two_step_terminal_lands_exactly():
    wa, ok = BLOCK.terminal(np.array([1e-4, 2.0]), np.array([-3e-3, 0.0]), 0.05)
    assert ok[0] and not ok[1]
    p, q, h = 1e-4, -3e-3, 0.05
    for w in (wa[0], p / h**2 + 0.5 * q / h):
        q_new = q + h * w
        p, q = p + 0.5 * h * (q + q_new), q_new
    assert abs(p) < 1e-18 and abs(q) < 1e-16


# ----------------------------------------------------------------------------- path frame
def test_frenet_coordinates_against_a_brute_force_projection():
    rng = np.random.default_rng(2)
    ref = np.array([0.4, -0.3, 0.7, 0.3, 0.6])  # circle of radius 0.5, turning left
    kap = ref[4] / ref[3]
    centre = ref[:2] + np.array([-math.sin(ref[2]), math.cos(ref[2])]) / kap
    phi = np.linspace(-math.pi, math.pi, 400001)
    circle = centre + np.column_stack([np.cos(phi), np.sin(phi)]) / kap
    phi_d = math.atan2(ref[1] - centre[1], ref[0] - centre[0])
    for _ in range(20):
        pose = np.array([*rng.uniform(-2, 2, 2), rng.uniform(-math.pi, math.pi)])
        fc = frenet_coordinates(pose[None], ref[None])
        j = int(np.argmin(np.linalg.norm(circle - pose[:2], axis=1)))
        dist = float(np.linalg.norm(circle[j] - pose[:2]))
        inside = np.linalg.norm(pose[:2] - centre) < 1 / kap
        assert fc["d"][0] == pytest.approx(dist if inside else -dist, abs=1e-4)  # left of a left turn: inside
        tangent = phi[j] + math.pi / 2
        assert fc["psi"][0] == pytest.approx(float(wrap_angle(pose[2] - tangent)), abs=1e-4)
        assert fc["z1"][0] == pytest.approx(float(wrap_angle(phi[j] - phi_d)) / kap, abs=1e-4)
        assert fc["m"][0] == pytest.approx(1 - kap * fc["d"][0], abs=1e-12)


@pytest.mark.parametrize("ref", [LINE, CIRCLE])
def test_path_frame_dynamics_by_central_differences(ref):
    """z1' = v cos(psi)/m - v_d, d' = v sin(psi), psi' = omega - kappa v cos(psi)/m along unicycle motions."""
    from dmpc.plants.kinematics import exact_step

    rng = np.random.default_rng(3)
    kap = ref[4] / ref[3]
    for _ in range(10):
        offset = np.array([0.0, 0.9 if kap else 0.0])
        pose = np.concatenate([rng.uniform(-0.6, 0.6, 2) + offset, [rng.uniform(-1, 1)]])
        v, w, eps = rng.uniform(0.1, 0.8), rng.uniform(-2, 2), 1e-5

        def at(t, pose=pose, v=v, w=w):
            return frenet_coordinates(exact_step(pose, np.array([v, w]), t)[None], _ref_at(ref, t)[None])

        a, b, c = at(-eps), at(0.0), at(eps)
        m, psi = b["m"][0], b["psi"][0]
        assert (c["z1"][0] - a["z1"][0]) / (2 * eps) == pytest.approx(v * math.cos(psi) / m - ref[3], abs=1e-6)
        assert (c["d"][0] - a["d"][0]) / (2 * eps) == pytest.approx(v * math.sin(psi), abs=1e-6)
        dpsi = float(wrap_angle(c["psi"][0] - a["psi"][0])) / (2 * eps)
        assert dpsi == pytest.approx(w - kap * v * math.cos(psi) / m, abs=1e-6)


def _ref_at(ref: np.ndarray, t: float) -> np.ndarray:
    from dmpc.plants.kinematics import exact_step

    return np.concatenate([exact_step(ref[:3], ref[3:5], t), ref[3:5]])


# ----------------------------------------------------------------------------- closed loop against the bound
def _starts(rng, n, radius):
    r = radius * np.sqrt(rng.uniform(size=n))
    a = rng.uniform(-math.pi, math.pi, n)
    return np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-math.pi, math.pi, n)])


@pytest.mark.parametrize("ref, t_final", [(LINE, 15.0), (CIRCLE, 15.0)])
def test_settling_below_the_bound_from_random_starts_across_scales(ref, t_final):
    """Brute force: 18 starts (radii 0.05, 0.5, 1.5 m, any heading) at 10 Hz; each settles before its bound."""
    rng = np.random.default_rng(4)
    starts = np.vstack([_starts(rng, 6, radius) for radius in (0.05, 0.5, 1.5)])
    tr = ft.BoundedUnicycleTracking()
    res = _quiet(tr.simulate, starts, ref, t_final, sample_period=0.1, dt=0.02)  # RK4 of the reference: 5 substeps
    err = np.maximum(np.linalg.norm(res.x[..., :2] - res.x_leader[:, None, :2], axis=2),
                     np.abs(wrap_angle(res.x[..., 2] - res.x_leader[:, None, 2])))  # fmt: skip
    bounds = np.asarray(res.meta["settling_bound_per_agent"])
    assert np.all(np.isfinite(bounds)) and res.meta["assumption_messages"] == []
    for i in range(starts.shape[0]):
        assert settling_time(res.t, err[:, i], 0.01) <= bounds[i], i
    # the consistent scheme lands exactly (up to the RK4 error of the reference), not just within the tolerance
    assert np.max(err[-1]) < 1e-10
    # the limits hold at every sample, and the plant's own saturation never had to act
    assert np.max(np.abs(res.u[..., 0])) <= 0.8 + 1e-12 and np.min(res.u[..., 0]) >= 0.0
    assert np.max(np.abs(res.u[..., 1])) <= 2.0 + 1e-12
    assert np.array_equal(res.x[1:, :, 3:5], res.u)


def test_limits_are_respected_without_the_plant_cap_and_for_other_limits():
    rng = np.random.default_rng(5)
    starts = _starts(rng, 8, 2.0)
    tr = ft.BoundedUnicycleTracking(saturate=False, v_max=0.6, omega_max=1.5)
    res = _quiet(tr.simulate, starts, LINE * [1, 1, 1, 2 / 3, 1], 20.0, sample_period=0.1, dt=0.1)
    assert np.max(np.abs(res.u[..., 0])) <= 0.6 + 1e-12 and np.max(np.abs(res.u[..., 1])) <= 1.5 + 1e-12
    assert tr.plant_limits is None


def test_sampled_runs_converge_to_the_continuous_run():
    """The path at the samples approaches the continuous one like O(h) (a mode switch happens at a sample)."""
    tr = ft.BoundedUnicycleTracking()
    start = [-1.0, -0.8, 0.4]
    cont = _quiet(tr.simulate, start, LINE, 6.0, dt=2e-3, record_dt=0.1)
    err_c = np.linalg.norm(cont.x[:, 0, :2] - cont.x_leader[:, :2], axis=1)
    for h in (0.1, 0.05, 0.02):
        res = _quiet(tr.simulate, start, LINE, 6.0, sample_period=h, dt=h)
        k = np.round(np.arange(0, 6.0 + 1e-9, 0.1) / h).astype(int)
        gap = float(np.max(np.linalg.norm(res.x[k, 0, :2] - cont.x[:, 0, :2], axis=1)))
        assert gap <= 0.8 * h + 3e-3, h  # at most one sample at v_max, plus the continuous run's own step
        err = np.linalg.norm(res.x[:, 0, :2] - res.x_leader[:, :2], axis=1)
        assert abs(settling_time(res.t, err, 0.01) - settling_time(cont.t, err_c, 0.01)) <= 3 * h + 0.1, h
    assert gap < 0.012  # measured 0.0096 at 50 Hz (0.042 at 10 Hz)


def test_explicit_scheme_chatters_where_the_consistent_one_lands():
    tr = ft.BoundedUnicycleTracking()
    imp = _quiet(tr.simulate, [-1.0, -1.0, 0.0], LINE, 15.0, sample_period=0.1, dt=0.1)
    exp = _quiet(tr.simulate, [-1.0, -1.0, 0.0], LINE, 15.0, sample_period=0.1, dt=0.1, scheme="explicit")
    tail = slice(-50, None)
    w_imp, w_exp = imp.u[tail, 0, 1], exp.u[tail, 0, 1]
    assert np.max(np.abs(w_imp)) < 1e-9 and np.max(np.abs(w_exp)) > 0.5  # explicit: turn-rate chattering


def test_continuous_run_on_an_assumption5_reference_within_theorem5_bound():
    """The thesis's tracker (2.54), continuous, on a circle (omega_d != 0): settles before T = 2 T_s = 5.06 s."""
    from dmpc.fixedtime.chained import pose_to_chained
    from dmpc.scenarios.fixedtime_unicycle import circle_reference_chained

    xd0, ud, _ = circle_reference_chained(0.3, 1.0)
    tr = ft.UnicycleTracking(20, 20, 10, 10, d_max=(1.0, 1.0))
    res = _quiet(tr.simulate, pose_to_chained(np.array([-2.0, -2.0, 0.0]), 0.0), xd0, 5.5, leader_input=ud, dt=2e-3)
    assert tr.settling_bound == pytest.approx(5.0596, abs=1e-3)
    assert res.settling_time(1e-2) <= tr.settling_bound
    assert np.all(np.abs(res.x_leader[:, 1]) > 0.29)  # Assumption 5 holds along the whole reference


# ----------------------------------------------------------------------------- consensus
def _lf_protocol():
    net = ft.LeaderFollowerNetwork(np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([1.0, 0.0]))
    return ft.BoundedUnicycleProtocol(net, eps=10.0, offsets=[[0.0, -0.4], [0.0, 0.4]])


def test_consensus_settles_within_its_bound_under_the_limits():
    p = _lf_protocol()
    assert p.observer_time == pytest.approx(3 * math.pi / 10.0)
    res = _quiet(p.simulate, [[-1.0, -1.0, 0.0], [1.0, 1.0, 0.0]], CIRCLE, 14.0, sample_period=0.1, dt=0.1)
    target = res.x_leader[:, None, :2] + p.offsets[None]
    err = np.linalg.norm(res.x[..., :2] - target, axis=2).max(axis=1)
    assert settling_time(res.t, err, 0.05) <= res.meta["settling_bound"]
    assert err[-1] < 1e-6
    assert res.observer_settling_time(1e-6) <= p.observer_time
    before = res.t < p.observer_time - 1e-9
    assert np.all(res.u[before[:-1]] == 0.0)  # the followers hold still until T_o
    assert np.max(np.abs(res.u[..., 0])) <= 0.8 + 1e-12 and np.max(np.abs(res.u[..., 1])) <= 2.0 + 1e-12


def test_spec_round_trip_rebuilds_equal_agents():
    from dmpc.controllers import build
    from dmpc.fixedtime.agents import BoundedConsensusAgent, BoundedTrackingAgent

    for agent in (BoundedTrackingAgent(ft.BoundedUnicycleTracking(v_min=0.05), 0.1),
                  BoundedConsensusAgent(_lf_protocol(), 0.1)):  # fmt: skip
        again = build(agent.describe())
        assert type(again) is type(agent) and again.describe() == agent.describe()


# ----------------------------------------------------------------------------- checks and bad input
def test_assumptions_are_checked_and_named():
    law = PathFrameLaw()
    assert law.assumptions((0.3, 0.3), 0.0) == [] and law.assumptions((0.2, 0.2), 4.0) == []
    assert any("(B1)" in m for m in law.assumptions((0.05, 0.3), 0.0))
    assert any("(B2)" in m for m in law.assumptions((0.3, 0.7), 0.0))
    assert any("(B3)" in m for m in law.assumptions((0.6, 0.6), 4.0))
    assert np.isinf(law.settling_bound(np.zeros((1, 3)), np.array([[0, 0, 0, 0.05, 0]]), (0.05, 0.05))[0])
    tr = ft.BoundedUnicycleTracking()
    with pytest.warns(GainConditionWarning, match=r"\(B1\)"):
        tr.simulate([-0.5, 0.0, 0.0], [0, 0, 0, 0.05, 0], 1.0, sample_period=0.1)


def test_bad_parameters_are_refused_by_name():
    with pytest.raises(ParameterError, match="v_min"):
        PathFrameLaw(v_min=0.9)
    with pytest.raises(ParameterError, match="turn_rate"):
        PathFrameLaw(turn_rate=3.0)
    with pytest.raises(ParameterError, match="align_above"):
        PathFrameLaw(align_above=0.5)
    with pytest.raises(ParameterError, match="alpha1"):
        BoundedSliding(0.0, 0.2, 2.0, 0.5, 1.0, 0.3, 0.1)
    with pytest.raises(ParameterError, match="either law or its parameters"):
        ft.BoundedUnicycleTracking(PathFrameLaw(), v_max=0.5)
    tr = ft.BoundedUnicycleTracking()
    with pytest.raises(ParameterError, match="reference speed"):
        tr.simulate([0.0, 0.0, 0.0], [0, 0, 0, 0.0, 0.0], 1.0)
    with pytest.raises(DimensionError, match="leader_x0"):
        tr.simulate([0.0, 0.0, 0.0], [0, 0, 0, 0.3], 1.0)
    with pytest.raises(DimensionError, match="x0"):
        tr.simulate(np.zeros((2, 4)), LINE, 1.0)
    with pytest.raises(ParameterError, match="finite"):
        tr.simulate([np.nan, 0.0, 0.0], LINE, 1.0)
    net = ft.LeaderFollowerNetwork(np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([1.0, 0.0]))
    with pytest.raises(DimensionError, match="offsets"):
        ft.BoundedUnicycleProtocol(net, eps=5.0, offsets=np.zeros((3, 2)))
    with pytest.raises(ParameterError, match="eps"):
        ft.BoundedUnicycleProtocol(net)


def test_plant_clips_to_the_robot_limits_and_results_read_in_chained_form():
    x = np.zeros((1, 5))
    out = twist_plant_step(0.1, x, np.array([[3.0, -5.0]]), np.zeros((1, 2)), (0.8, 2.0))
    assert out[0, 3] == 0.8 and out[0, 4] == -2.0
    tr = ft.BoundedUnicycleTracking()
    res = _quiet(tr.simulate, [-0.3, 0.2, 0.0], LINE, 2.0, sample_period=0.1, dt=0.1)
    chained = as_chained(res)
    from dmpc.fixedtime.chained import chained_to_pose

    pose, omega = chained_to_pose(chained.x)
    assert np.allclose(pose, res.x[..., :3]) and np.allclose(omega, res.x[..., 4])
    assert chained.meta["state_names"] == ["theta", "omega", "q2", "q3"]
