"""The linear plant's arithmetic: sums left to right, the same numbers for one agent, a team and the array engine.

References: a plain Python loop over the columns of ``[A, B]`` (each product rounded, the running sum
taken left to right), written here independently of :func:`dmpc.plants.linear.affine_rows`; and
``C @ x`` for the shared output of a controller whose ``C`` picks states.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpc import CondensedMPC, models
from dmpc.engine.plant import RunPlant
from dmpc.plants.base import AgentPlants
from dmpc.plants.linear import LinearPlant, affine_rows

_finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False) | st.sampled_from([0.0, -0.0, 5e-324, 1e300])
_any = _finite | st.sampled_from([math.nan, math.inf, -math.inf, -1e300])


def _left_to_right(A: np.ndarray, B: np.ndarray, x: list[float], u: list[float]) -> list[float]:
    """``A x + B u`` by a plain loop: each product rounded, the running sum taken column after column."""
    out = []
    for i in range(A.shape[0]):
        terms = [float(A[i, j]) * x[j] for j in range(A.shape[1])] + [float(B[i, j]) * u[j] for j in range(B.shape[1])]
        total = terms[0]
        for t in terms[1:]:
            total = total + t
        out.append(total)
    return out


@settings(max_examples=120, deadline=None)
@given(data=st.data(), r=st.integers(1, 5), n=st.integers(1, 5), m=st.integers(0, 3), K=st.integers(0, 7))
def test_affine_rows_sums_left_to_right_on_finite_values(data, r, n, m, K):
    A = np.array(data.draw(st.lists(st.lists(_finite, min_size=n, max_size=n), min_size=r, max_size=r)))
    B = np.array(data.draw(st.lists(st.lists(_finite, min_size=m, max_size=m), min_size=r, max_size=r))).reshape(r, m)
    X = np.array(data.draw(st.lists(st.lists(_finite, min_size=n, max_size=n), min_size=K, max_size=K))).reshape(K, n)
    U = np.array(data.draw(st.lists(st.lists(_finite, min_size=m, max_size=m), min_size=K, max_size=K))).reshape(K, m)
    with np.errstate(all="ignore"):  # 1e300 * 1e6 overflows alike in both
        got = affine_rows(A, B, X, U)
        want = np.array([_left_to_right(A, B, x.tolist(), u.tolist()) for x, u in zip(X, U)]).reshape(K, r)
    assert got.shape == (K, r)
    assert got.tobytes() == want.tobytes()


@settings(max_examples=80, deadline=None)
@given(data=st.data(), K=st.integers(1, 9))
def test_one_agent_a_team_and_the_array_engine_step_a_linear_plant_to_the_same_bits(data, K):
    plant = LinearPlant(models.double_integrator(0.1, dim=2))
    X = np.array(data.draw(st.lists(st.lists(_any, min_size=4, max_size=4), min_size=K, max_size=K)))
    U = np.array(data.draw(st.lists(st.lists(_any, min_size=2, max_size=2), min_size=K, max_size=K)))
    with np.errstate(all="ignore"):  # NaN and infinities propagate: their bits must agree too
        one = np.array([plant.step(0.0, 0.1, x, u) for x, u in zip(X, U)])
        rows = np.array(plant.step_rows(0.0, 0.1, list(X), list(U)))
        stack = plant.step(0.0, 0.1, X, U)
        engine = RunPlant(AgentPlants([plant] * K), K, 0.1).step(0.0, 0.1, X, U)
    assert one.tobytes() == rows.tobytes() == stack.tobytes() == engine.tobytes()


def test_linear_plant_is_a_x_plus_b_u_to_rounding():
    rng = np.random.default_rng(3)
    model = models.LinearModel(rng.normal(size=(5, 5)), rng.normal(size=(5, 2)), 0.1)
    X, U = rng.normal(size=(40, 5)), rng.normal(size=(40, 2))
    got = LinearPlant(model).step(0.0, 0.1, X, U)
    np.testing.assert_allclose(got, X @ model.A.T + U @ model.B.T, rtol=1e-13, atol=1e-13)


class _CountingPlant(LinearPlant):
    """A linear plant that counts its calls (it defines both step and step_rows, so rows are used)."""

    def __init__(self, model):
        super().__init__(model)
        self.rows_calls = self.step_calls = 0

    def step(self, t, dt, x, u):
        self.step_calls += 1
        return super().step(t, dt, x, u)

    def step_rows(self, t, dt, xs, us):
        self.rows_calls += 1
        return super().step_rows(t, dt, xs, us)


def test_team_plant_steps_each_shared_plant_in_one_call_and_the_others_alone():
    p1 = _CountingPlant(models.double_integrator(0.1, dim=2))
    p2 = _CountingPlant(models.double_integrator(0.1, dim=2))
    p3 = _CountingPlant(models.double_integrator(0.1, dim=2))
    team = AgentPlants([p1, p2, p1, p3, p2, p1])
    rng = np.random.default_rng(0)
    xs, us = list(rng.normal(size=(6, 4))), list(rng.normal(size=(6, 2)))
    out = team.step(0.0, 0.1, xs, us)
    assert (p1.rows_calls, p2.rows_calls, p3.rows_calls) == (1, 1, 0)
    assert p3.step_calls == 1
    alone = LinearPlant(models.double_integrator(0.1, dim=2))
    want = [alone.step(0.0, 0.1, x, u) for x, u in zip(xs, us)]
    assert [o.tobytes() for o in out] == [w.tobytes() for w in want]


def _mpc(C: np.ndarray) -> CondensedMPC:
    d = models.double_integrator(0.1, dim=2)
    return CondensedMPC(models.LinearModel(d.A, d.B, 0.1, C=C), 5, 2, u_bounds=(-1.0, 1.0))


@pytest.mark.parametrize("C", [np.eye(4)[[0, 1]], np.eye(4)[[1, 0]], np.eye(4)[[1]]])
def test_output_of_a_selection_is_c_x_for_one_state_and_for_stacks(C):
    mpc = _mpc(C)
    rng = np.random.default_rng(1)
    X = rng.normal(size=(30, 4)) * 10.0 ** rng.integers(-200, 200, size=(30, 4))
    for x in X:
        y = mpc.output(x)
        assert np.array_equal(y, C @ x) and y.dtype == np.float64
        y[0] = 123.0  # a copy: the state is not touched
        assert x[np.flatnonzero(C[0])[0]] != 123.0
    assert np.array_equal(mpc.output(X), X @ C.T)
    assert np.array_equal(mpc.output(X.reshape(5, 6, 4)), X.reshape(5, 6, 4) @ C.T)


def test_output_of_a_general_c_is_its_product_and_a_wrong_state_is_refused():
    C = np.array([[1.0, 0.0, 0.5, 0.0], [0.0, 1.0, 0.0, 0.5]])  # not a selection: the product
    mpc = _mpc(C)
    assert mpc._select is None
    x = np.array([0.3, -1.2, 2.5, 0.7])
    assert np.array_equal(mpc.output(x), C.dot(x))
    sel = _mpc(np.eye(4)[[0, 1]])
    with pytest.raises(ValueError):  # a state of the wrong length is not cut down to the selection
        sel.output(np.zeros(5))
    assert np.array_equal(sel.output(np.array([1, 2, 3, 4])), [1.0, 2.0])  # integers: converted by the product


def test_a_controller_pickled_before_the_selection_gets_it_back():
    import pickle

    mpc = _mpc(np.eye(4)[[0, 1]])
    state = mpc.__getstate__()
    state.pop("_select")
    old = CondensedMPC.__new__(CondensedMPC)
    old.__setstate__(state)
    assert np.array_equal(old._select, [0, 1])
    again = pickle.loads(pickle.dumps(mpc))
    assert np.array_equal(again.output(np.arange(4.0)), [0.0, 1.0])
