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
