"""The unicycle kinematics (dmpc.plants.kinematics): the rollout against step-by-step references and an ODE solver."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from dmpc.plants import kinematics as kin

POSES = st.lists(st.floats(-5, 5), min_size=3, max_size=3)
INPUTS = st.integers(1, 25).flatmap(lambda K: st.lists(st.lists(st.floats(-2, 2), min_size=2, max_size=2),
                                                       min_size=K, max_size=K))  # fmt: skip


@settings(max_examples=60, deadline=None, derandomize=True)
@given(x0=POSES, u=INPUTS, substeps=st.integers(1, 4))
def test_the_rollout_is_rk4_pose_step_after_step_and_rk4_step_to_rounding(x0, u, substeps):
    x0, u = np.array(x0), np.array(u)
    got = kin.rollout(x0, u, 0.1, substeps)
    x, by_pose, by_array = x0, [], x0
    rows = []
    for k in range(len(u)):
        x = kin.rk4_pose(x, u[k], 0.1, substeps)
        by_pose.append(x)
        by_array = kin.rk4_step(by_array, u[k], 0.1, substeps)
        rows.append(by_array)
    assert np.array_equal(got, np.array(by_pose))
    np.testing.assert_allclose(got, np.array(rows), rtol=0, atol=1e-12)


def test_the_exact_rollout_matches_an_ode_solver():
    rng = np.random.default_rng(3)
    x0, u = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, (8, 2))
    got = kin.rollout(x0, u, 0.1, exact=True)
    x = x0
    for k in range(8):
        sol = solve_ivp(lambda t, s, uk=u[k]: kin.unicycle_rhs(s, uk), (0, 0.1), x, rtol=1e-12, atol=1e-12)
        x = sol.y[:, -1]
        np.testing.assert_allclose(got[k], x, atol=1e-9)


def _rollouts_stage_by_stage(x0: np.ndarray, u: np.ndarray, T: float, substeps: int) -> np.ndarray:
    """The RK4 of many poses as a Python loop over the stages, numpy over the poses (an independent spelling)."""
    h = T / substeps
    px, py, th = (x0[:, c].copy() for c in range(3))
    out = np.empty((*u.shape[:2], 3))
    for k in range(u.shape[1]):
        v, w = u[:, k, 0], u[:, k, 1]
        for _ in range(substeps):
            t2, t4 = th + h / 2 * w, th + h * w
            px = px + h / 6 * (v * np.cos(th) + 4 * (v * np.cos(t2)) + v * np.cos(t4))
            py = py + h / 6 * (v * np.sin(th) + 4 * (v * np.sin(t2)) + v * np.sin(t4))
            th = th + h * w
        out[:, k, 0], out[:, k, 1], out[:, k, 2] = px, py, th
    return out


@settings(max_examples=80, deadline=None, derandomize=True)
@given(N=st.integers(0, 40), K=st.integers(0, 25), substeps=st.integers(1, 4), seed=st.integers(0, 2**16),
       scale=st.sampled_from([1e-3, 1.0, 1e3]), T=st.sampled_from([0.05, 0.1, 0.7]), fortran=st.booleans())  # fmt: skip
def test_rollouts_are_the_stage_by_stage_rk4_bit_for_bit(N, K, substeps, seed, scale, T, fortran):
    rng = np.random.default_rng(seed)
    x0 = rng.normal(size=(N, 3)) * scale
    u = rng.normal(size=(N, K, 2)) * np.array([1.0, 3.0])
    if fortran:  # inputs laid out otherwise: the same numbers
        u = np.asfortranarray(u)
    got = kin.rollouts(x0, u, T, substeps)
    assert got.shape == (N, K, 3)
    assert got.tobytes() == _rollouts_stage_by_stage(x0, u, T, substeps).tobytes()
    for i in range(min(N, 3)):  # and each row is the scalar rollout of its pose, to rounding
        np.testing.assert_allclose(got[i], kin.rollout(x0[i], u[i], T, substeps), rtol=1e-13, atol=1e-12 * scale)


def test_rollouts_carry_non_finite_inputs_where_the_stage_loop_does():
    x0 = np.zeros((3, 3))
    u = np.ones((3, 5, 2))
    u[1, 2, 0] = np.nan  # a speed: the positions from stage 2 on
    u[2, 3, 1] = np.inf  # a turn rate: the heading from stage 3 on
    with np.errstate(invalid="ignore"):  # cos(inf): NaN, as in the loop
        got = kin.rollouts(x0, u, 0.1, 2)
        ref = _rollouts_stage_by_stage(x0, u, 0.1, 2)
    assert got.tobytes() == ref.tobytes()
    assert np.isfinite(got[0]).all() and np.isfinite(got[1, :2]).all() and np.isnan(got[1, 2:, :2]).all()
    assert np.isfinite(got[1, :, 2]).all() and not np.isfinite(got[2, 3:, 2]).any()
