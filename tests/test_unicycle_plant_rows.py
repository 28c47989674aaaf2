"""``UnicyclePlant.step_rows``: the team's poses in one call, the numbers of one ``step`` per agent."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmpc.errors import DimensionError, ParameterError
from dmpc.plants.base import AgentPlants
from dmpc.plants.unicycle import UnicyclePlant


def _team(rng: np.random.Generator, K: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Poses and inputs of every kind: ordinary, straight lines (omega 0, tiny), large headings and turns."""
    X = rng.standard_normal((K, 3)) * np.array([5.0, 5.0, 4.0])
    U = rng.standard_normal((K, 2)) * np.array([1.0, 2.0])
    U[rng.random(K) < 0.15, 1] = 0.0
    tiny = rng.random(K) < 0.15
    U[tiny, 1] = rng.standard_normal(int(tiny.sum())) * 1e-10  # |omega dt| < 1e-9: the straight-line limit
    edge = rng.random(K) < 0.1
    U[edge, 1] = 1e-9 * rng.choice([1.0, -1.0, 0.999999, 1.000001], int(edge.sum()))  # around the limit's edge
    X[rng.random(K) < 0.1, 2] = rng.standard_normal() * 1e4  # headings far from [-pi, pi)
    U[rng.random(K) < 0.1, 0] = 0.0
    return [row.copy() for row in X], [row.copy() for row in U]


def _one_by_one(plant: UnicyclePlant, dt: float, xs: list[np.ndarray], us: list[np.ndarray]) -> list[np.ndarray]:
    return [plant.step(0.0, dt, x, u) for x, u in zip(xs, us)]


@pytest.mark.parametrize("dt", [0.1, 0.05, 1.0, 1e-6, 3.7])
@pytest.mark.parametrize("K", [1, 2, 17, 100])
def test_step_rows_has_the_bits_of_one_step_per_agent(dt: float, K: int) -> None:
    rng = np.random.default_rng(K * 7 + int(dt * 100))
    plant = UnicyclePlant()
    for _ in range(5):
        xs, us = _team(rng, K)
        got = plant.step_rows(0.0, dt, xs, us)
        ref = _one_by_one(plant, dt, xs, us)
        assert len(got) == K
        for g, r in zip(got, ref):
            assert g.shape == (3,) and g.dtype == np.float64
            assert g.tobytes() == r.tobytes()


def test_step_rows_is_the_exact_arc() -> None:
    """Against the closed form written independently: x + (v / w)(sin(th + w dt) - sin th), ..."""
    rng = np.random.default_rng(5)
    xs, us = _team(rng, 50)
    dt = 0.2
    got = np.array(UnicyclePlant().step_rows(0.0, dt, xs, us))
    for g, x, u in zip(got, xs, us):
        px, py, th = x
        v, w = u
        if abs(w * dt) < 1e-6:
            ref = (px + v * dt * math.cos(th + w * dt / 2), py + v * dt * math.sin(th + w * dt / 2), th + w * dt)
        else:
            ref = (px + v / w * (math.sin(th + w * dt) - math.sin(th)),
                   py - v / w * (math.cos(th + w * dt) - math.cos(th)), th + w * dt)  # fmt: skip
        assert np.allclose(g, ref, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("where", [(0, 0), (1, 1), (2, 2)])
def test_step_rows_propagates_nan_as_one_step_per_agent(where: tuple[int, int]) -> None:
    rng = np.random.default_rng(1)
    plant = UnicyclePlant()
    xs, us = _team(rng, 10)
    agent, entry = where
    if entry < 2:
        us[agent + 3][entry] = np.nan
    xs[agent][entry] = np.nan
    got = plant.step_rows(0.0, 0.1, xs, us)
    ref = _one_by_one(plant, 0.1, xs, us)
    assert all(g.tobytes() == r.tobytes() for g, r in zip(got, ref))
    assert np.isnan(got[agent]).any()


@pytest.mark.parametrize("entry", ["x", "y", "v"])
def test_step_rows_with_an_infinite_position_or_speed_gives_what_one_step_gives(entry: str) -> None:
    rng = np.random.default_rng(2)
    plant = UnicyclePlant()
    xs, us = _team(rng, 6)
    if entry == "v":
        us[4][0] = -np.inf
    else:
        xs[4]["xy".index(entry)] = np.inf
    got = plant.step_rows(0.0, 0.1, xs, us)
    ref = _one_by_one(plant, 0.1, xs, us)
    assert all(g.tobytes() == r.tobytes() for g, r in zip(got, ref))
    assert not np.isfinite(got[4]).all()


@pytest.mark.parametrize("entry", ["theta", "omega"])
def test_step_rows_with_an_infinite_heading_or_turn_raises_what_one_step_raises(entry: str) -> None:
    rng = np.random.default_rng(3)
    plant = UnicyclePlant()
    xs, us = _team(rng, 6)
    if entry == "theta":
        xs[2][2] = np.inf
    else:
        us[2][1] = np.inf
    with pytest.raises(ValueError) as one:
        _one_by_one(plant, 0.1, xs, us)
    with pytest.raises(type(one.value), match=str(one.value)):
        plant.step_rows(0.0, 0.1, xs, us)


def test_step_rows_refuses_what_step_refuses() -> None:
    plant = UnicyclePlant()
    x, u = np.zeros(3), np.ones(2)
    with pytest.raises(DimensionError, match="one vector per agent"):
        plant.step_rows(0.0, 0.1, [x, x], [u])
    with pytest.raises(DimensionError, match=r"x must have shape \(3,\)"):
        plant.step_rows(0.0, 0.1, [x, np.zeros(4)], [u, u])
    with pytest.raises(ParameterError, match="dt"):
        plant.step_rows(0.0, -0.1, [x], [u])
    assert plant.step_rows(0.0, 0.1, [], []) == []
    # lists and integer arrays are converted as step converts them
    got = plant.step_rows(0.0, 0.1, [[1, 2, 0], x], [np.array([1, 0]), u])
    ref = [plant.step(0.0, 0.1, [1, 2, 0], np.array([1, 0])), plant.step(0.0, 0.1, x, u)]
    assert all(g.tobytes() == r.tobytes() for g, r in zip(got, ref))


def test_agent_plants_steps_a_shared_unicycle_plant_by_rows() -> None:
    rng = np.random.default_rng(4)
    shared = UnicyclePlant()
    team = AgentPlants([shared] * 30)
    assert team._rows is not None  # the shared plant's rows: one call for the team
    xs, us = _team(rng, 30)
    got = team.step(0.0, 0.1, xs, us)
    ref = _one_by_one(shared, 0.1, xs, us)
    assert all(g.tobytes() == r.tobytes() for g, r in zip(got, ref))
    # separate plant objects are stepped agent by agent, to the same numbers
    apart = AgentPlants([UnicyclePlant() for _ in range(30)]).step(0.0, 0.1, xs, us)
    assert all(g.tobytes() == r.tobytes() for g, r in zip(apart, ref))


def test_a_subclass_that_overrides_step_is_stepped_agent_by_agent() -> None:
    class Slipping(UnicyclePlant):
        def step(self, t, dt, x, u):  # type: ignore[no-untyped-def]
            return super().step(t, dt, x, np.asarray(u) * 0.5)

    plant = Slipping()
    team = AgentPlants([plant] * 3)
    assert team._rows is None
    xs = [np.zeros(3)] * 3
    us = [np.array([1.0, 0.0])] * 3
    got = team.step(0.0, 1.0, xs, us)
    assert all(np.allclose(g, [0.5, 0.0, 0.0]) for g in got)
