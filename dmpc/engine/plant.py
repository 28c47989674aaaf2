"""How the array engine advances the team: one matrix product per linear model, any other plant as the loop calls it.

A run's plant is recognised when it is the default (each controller's
:class:`~dmpc.plants.LinearPlant`, through :class:`~dmpc.plants.base.AgentPlants`), a
:class:`~dmpc.plants.LinearPlant` given for the whole team, or a :class:`~dmpc.plants.NoisyPlant` around
one of these: then ``x+ = x A' + u B'`` for all its agents at once (:func:`~dmpc.plants.linear.affine_rows`:
the numbers of the per-agent loop's plant, whatever the number of rows), plus the noise plant's own draw of
the step.  Any other plant is called exactly as the per-agent loop calls it, with the list of the
run's states and inputs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..plants.base import AgentPlants, check_states
from ..plants.linear import LinearPlant, affine_rows
from ..plants.noise import NoisyPlant

__all__ = ["RunPlant"]


def _linear(plant: Any, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Return ``(A, B)`` of a linear agent plant stepped by its own period, else ``None``."""
    if isinstance(plant, LinearPlant) and abs(dt - plant.model.T) <= 1e-12 * plant.model.T:
        return plant.model.A, plant.model.B
    return None


class RunPlant:
    """One run's plant over its ``N`` rows.

    Parameters
    ----------
    plant : Plant
        The run's team plant (``Team.plant``).
    N : int
        Agents of the run.
    dt : float
        The loop's period, s.
    """

    def __init__(self, plant: Any, N: int, dt: float):
        self.plant = plant
        self.noise: NoisyPlant | None = None
        inner = plant
        if isinstance(plant, NoisyPlant):
            self.noise = plant
            inner = getattr(plant.plant, "agent_plant", plant.plant)  # one agent plant for every agent
        # Linear pieces: (A, B, agent indices) per distinct model, or None for a plant called as the loop does.
        self.pieces: list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
        maps: list[tuple[np.ndarray, np.ndarray] | None]
        if isinstance(inner, AgentPlants) and not inner.vectorize:
            maps = [_linear(p, dt) for p in inner.plants]
        elif isinstance(inner, LinearPlant):
            maps = [_linear(inner, dt)] * N
        else:
            maps = [None]
        if maps and all(mp is not None for mp in maps) and len(maps) == N:
            groups: dict[tuple[int, int], list[int]] = {}
            first: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
            for i, mp in enumerate(maps):
                key = (id(mp[0]), id(mp[1]))  # type: ignore[index]
                groups.setdefault(key, []).append(i)
                first.setdefault(key, mp)  # type: ignore[arg-type]
            self.pieces = [(*first[key], np.array(idx)) for key, idx in groups.items()]
        else:
            self.noise = None  # the plant itself (noise included) is called as the loop calls it

    @property
    def matrix_product(self) -> bool:
        """Whether the run is advanced by matrix products (else by the plant's own call)."""
        return self.pieces is not None

    def step(self, t: float, dt: float, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Return the run's next states (N, n) from ``X`` (N, n) and the inputs held ``U`` (N, m)."""
        if self.pieces is None:
            out = check_states("plant.step", self.plant.step(t, dt, list(X), list(U)), [X.shape[1]] * X.shape[0])
            return np.array(out).reshape(X.shape)
        if len(self.pieces) == 1:
            A, B, _ = self.pieces[0]
            nxt = affine_rows(A, B, X, U)
        else:
            nxt = np.empty_like(X)
            for A, B, idx in self.pieces:
                nxt[idx] = affine_rows(A, B, X[idx], U[idx])
        if self.noise is not None:
            k = round(t / dt) if dt > 0 else 0
            nxt = nxt + np.array(self.noise.noise(k, [X.shape[1]] * X.shape[0])).reshape(X.shape)
        return nxt

    @staticmethod
    def describe_all(plants: Sequence[RunPlant]) -> str:
        """``"matrix product"`` when every run is advanced by matrix products, else ``"plant.step"``."""
        return "matrix product" if all(p.matrix_product for p in plants) else "plant.step"
