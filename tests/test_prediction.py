"""Prediction matrices against brute-force rollouts of the model."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from tolerances import ALGEBRA

import dmpc
from dmpc import models


@st.composite
def problems(draw):
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 3))
    Hp = draw(st.integers(1, 8))
    Hu = draw(st.integers(1, Hp))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A /= max(1.0, np.max(np.abs(np.linalg.eigvals(A))))  # keep powers O(1)
    return models.LinearModel(A, rng.normal(size=(n, m)), 0.1), Hp, Hu, rng


def rollout(model, x, inputs, Hp):
    """Simulate Hp steps, holding the last input of `inputs` after its end."""
    states = []
    for l in range(Hp):
        u = inputs[min(l, len(inputs) - 1)]
        x = model.A @ x + model.B @ u
        states.append(x)
    return np.concatenate(states)


@settings(max_examples=60, deadline=None)
@given(problems())
def test_incremental_matrices_match_rollout(problem):
    model, Hp, Hu, rng = problem
    mpc = dmpc.CondensedMPC(model, Hp=Hp, Hu=Hu)
    x, u_prev = rng.normal(size=model.n), rng.normal(size=model.m)
    dU = rng.normal(size=(Hu, model.m))
    inputs = u_prev + np.cumsum(dU, axis=0)
    expected = rollout(model, x, inputs, Hp)
    got = mpc.Px @ x + mpc.Pu @ u_prev + mpc.Pd @ dU.reshape(-1)
    np.testing.assert_allclose(got, expected, atol=ALGEBRA * (1 + np.abs(expected).max()))
    np.testing.assert_allclose(
        mpc.predict(x, u_prev, dU).reshape(-1), expected, atol=1e-8 * (1 + np.abs(expected).max())
    )


@settings(max_examples=60, deadline=None)
@given(problems())
def test_positional_matrices_match_rollout(problem):
    model, Hp, Hu, rng = problem
    mpc = dmpc.CondensedMPC(model, Hp=Hp, Hu=Hu, form="positional")
    x = rng.normal(size=model.n)
    U = rng.normal(size=(Hu, model.m))
    expected = rollout(model, x, U, Hp)
    got = mpc.Px @ x + mpc.Pd @ U.reshape(-1)
    np.testing.assert_allclose(got, expected, atol=ALGEBRA * (1 + np.abs(expected).max()))
    assert not mpc.Pu.any()


def test_spec_block_structure():
    """Pd block (r, c) is S_{r-c} = sum_{j<=r-c} A^j B for r >= c and zero above."""
    model = models.double_integrator(0.1)
    mpc = dmpc.CondensedMPC(model, Hp=5, Hu=3)
    A, B = model.A, model.B
    S = lambda l: sum(np.linalg.matrix_power(A, j) @ B for j in range(l + 1))  # noqa: E731
    for r in range(5):
        for c in range(3):
            block = mpc.Pd[2 * r : 2 * r + 2, c : c + 1]
            np.testing.assert_allclose(block, S(r - c) if r >= c else 0.0, atol=1e-14)
        np.testing.assert_allclose(mpc.Px[2 * r : 2 * r + 2], np.linalg.matrix_power(A, r + 1))
        np.testing.assert_allclose(mpc.Pu[2 * r : 2 * r + 2], S(r))
