"""Chained-form transform (2.47), its inverse and the dynamic extension (2.49)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dmpc.errors import DimensionError, ParameterError
from dmpc.fixedtime.chained import (
    chained_error,
    chained_inputs,
    chained_rhs,
    chained_to_pose,
    pose_to_chained,
    robot_inputs,
    unicycle_rhs,
)

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(arrays(float, st.tuples(st.integers(1, 5), st.just(3)), elements=finite), finite)
def test_pose_roundtrip(pose, omega):
    z = pose_to_chained(pose, omega)
    assert z.shape == (pose.shape[0], 4)
    back, w = chained_to_pose(z)
    scale = 1.0 + np.abs(pose).max()
    np.testing.assert_allclose(back, pose, atol=1e-12 * scale)
    np.testing.assert_allclose(w, omega)


@settings(max_examples=200, deadline=None)
@given(arrays(float, st.tuples(st.integers(1, 4), st.just(4)), elements=finite))
def test_chained_roundtrip(z):
    pose, w = chained_to_pose(z)
    again = pose_to_chained(pose, w)
    np.testing.assert_allclose(again, z, atol=1e-12 * (1.0 + np.abs(z).max()))


@settings(max_examples=100, deadline=None)
@given(
    arrays(float, (3, 4), elements=st.floats(-50, 50)),
    arrays(float, (3,), elements=st.floats(-5, 5)),
    arrays(float, (3,), elements=st.floats(-5, 5)),
)
def test_inputs_roundtrip(z, v, wdot):
    u = chained_inputs(z, v, wdot)
    v2, w2 = robot_inputs(z, u)
    np.testing.assert_allclose(v2, v, atol=1e-9 * (1 + np.abs(z).max() ** 2))
    np.testing.assert_allclose(w2, z[:, 1])
    np.testing.assert_allclose(u[:, 0], wdot)


def test_hand_values():
    # theta = pi/2: sin = 1, cos = 0 -> q2 = x, q3 = y
    z = pose_to_chained([2.0, 3.0, np.pi / 2], 0.5)
    np.testing.assert_allclose(z, [np.pi / 2, 0.5, 2.0, 3.0], atol=1e-15)
    # theta = 0 -> q2 = -y, q3 = x
    np.testing.assert_allclose(pose_to_chained([2.0, 3.0, 0.0]), [0.0, 0.0, -3.0, 2.0])
    # v = u2 + q2 * omega
    v, w = robot_inputs([0.0, 2.0, -3.0, 1.0], [7.0, 1.0])
    assert v == pytest.approx(1.0 - 6.0)
    assert w == pytest.approx(2.0)


@pytest.mark.parametrize("seed", range(5))
def test_chained_dynamics_match_kinematics(seed):
    """Finite differences of T(pose(t), omega(t)) along unicycle paths equal (2.49)."""
    rng = np.random.default_rng(seed)
    n = 4
    a_v, f_v, a_w, f_w, ph = rng.uniform(0.2, 2.0, size=(5, n))

    def v_of(t):
        return a_v * np.sin(f_v * t + ph) + 0.3

    def w_of(t):
        return a_w * np.cos(f_w * t)

    def wdot_of(t):
        return -a_w * f_w * np.sin(f_w * t)

    pose = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-np.pi, np.pi, n)])
    h = 1e-3
    t = 0.0
    poses, times = [pose], [t]
    for _ in range(2000):
        # time-dependent RK4 (inputs at the stage times)
        k1 = unicycle_rhs(pose, v_of(t), w_of(t))
        k2 = unicycle_rhs(pose + 0.5 * h * k1, v_of(t + h / 2), w_of(t + h / 2))
        k3 = unicycle_rhs(pose + 0.5 * h * k2, v_of(t + h / 2), w_of(t + h / 2))
        k4 = unicycle_rhs(pose + h * k3, v_of(t + h), w_of(t + h))
        pose = pose + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
        poses.append(pose)
        times.append(t)
    poses = np.array(poses)
    times = np.array(times)
    z = pose_to_chained(poses, w_of(times[:, None]))
    dz = (z[2:] - z[:-2]) / (2 * h)  # central differences at times[1:-1]
    tm = times[1:-1, None]
    u = chained_inputs(z[1:-1], v_of(tm), wdot_of(tm))
    rhs = chained_rhs(z[1:-1], u)
    np.testing.assert_allclose(dz, rhs, atol=1e-4 * (1 + np.abs(rhs).max()))
    # and the unperturbed chained form (2.48): q2' = q3 u1, q3' = u2
    np.testing.assert_allclose(dz[..., 2], z[1:-1, :, 3] * z[1:-1, :, 1], atol=1e-4 * (1 + np.abs(rhs).max()))


def test_chained_error_zero_iff_equal():
    pose = np.array([[1.0, -2.0, 0.3], [0.0, 0.0, 0.0]])
    assert np.allclose(chained_error(pose, [0.1, 0.2], pose, [0.1, 0.2]), 0.0)
    e = chained_error(pose, [0.1, 0.2], pose + np.array([0.5, 0.0, 0.0]), [0.1, 0.2])
    assert np.all(np.abs(e[:, 2:]).sum(axis=1) > 0.1)


def test_bad_inputs():
    with pytest.raises(DimensionError, match="pose"):
        pose_to_chained(np.zeros((2, 2)))
    with pytest.raises(DimensionError, match="omega"):
        pose_to_chained(np.zeros((2, 3)), np.zeros(3))
    with pytest.raises(ParameterError, match="pose"):
        pose_to_chained([np.nan, 0.0, 0.0])
    with pytest.raises(DimensionError, match="z"):
        chained_to_pose(np.zeros(3))
    with pytest.raises(DimensionError, match="u"):
        robot_inputs(np.zeros((2, 4)), np.zeros((3, 2)))
    with pytest.raises(ParameterError, match="z"):
        chained_to_pose([0.0, np.inf, 0.0, 0.0])
