"""Process noise on the dynamics: a plant wrapper.

:class:`NoisyPlant` adds zero-mean Gaussian noise ``w_i(k) ~ N(0, diag(sigma^2))``
to every agent's next state, ``x_i(k+1) = f(x_i(k), u_i(k)) + w_i(k)``.  The
controllers never see it (they see the noisy states, as a robot sees where it
actually went).  Measurement noise on what neighbours receive is a property
of the links instead: ``dmpc.Channel(noise=...)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import DimensionError, ParameterError
from ..validation import numbers, positive_int
from .base import check_states

__all__ = ["NoisyPlant"]

#: Last word of the seed of each step's draw (keeps these seeds apart from the channel's).
_TAG = 0x50524F43  # "PROC"


class NoisyPlant:
    """A team plant that adds seeded Gaussian process noise to another plant's next states.

    Parameters
    ----------
    plant : Plant or AgentPlant
        The noise-free dynamics: a team plant (``step(t, dt, x, u)`` on the
        list of agents' states, e.g. :class:`~dmpc.plants.base.AgentPlants`) or
        one agent plant (with ``n`` and ``m``, e.g.
        :class:`~dmpc.plants.linear.LinearPlant` or ``controller.plant()``),
        then used for every agent.
    sigma : float or array_like, shape (n,)
        Standard deviation of the noise per state component, in state units
        per step (>= 0, finite); a scalar applies to every component.  A vector
        needs agents of ``n`` components.
    seed : int
        Seed (>= 0).  The draw of step ``k`` is a function of ``(seed, k)``
        only, and the agents take their components from it in the loop's agent
        order, so a run is reproducible.

    Notes
    -----
    The step index is ``k = round(t / dt)``.  In the decentralised runtime
    every member advances only its own agent (its position 0), so give each
    member its own seed there.
    """

    def __init__(self, plant: Any, sigma: object, seed: int = 0):
        if not callable(getattr(plant, "step", None)):
            raise ParameterError(f"plant must have a step(t, dt, x, u) method, got {type(plant).__name__}")
        if hasattr(plant, "n") and hasattr(plant, "m"):
            plant = _Shared(plant)  # one agent plant for every agent
        self.plant = plant
        s = numbers("sigma (a standard deviation >= 0)", sigma, "() or (n,)")
        if s.ndim > 1 or s.size == 0 or not np.all(np.isfinite(s)) or np.any(s < 0):
            raise ParameterError(f"sigma must be finite and >= 0, a scalar or shape (n,), got {sigma!r}")
        self.sigma = s.copy()
        self.sigma.setflags(write=False)
        self.seed = positive_int("seed", seed, minimum=0)

    def noise(self, k: int, sizes: Sequence[int]) -> list[np.ndarray]:
        """Return the noise of step ``k`` for agents of state sizes ``sizes`` (one (n_i,) vector each)."""
        if self.sigma.ndim == 1:
            for i, n in enumerate(sizes):
                if n != self.sigma.shape[0]:
                    raise DimensionError(f"sigma has shape ({self.sigma.shape[0]},), but agent {i} has {n} states")
        rng = np.random.default_rng([self.seed, int(k) + 1, _TAG])
        return [self.sigma * rng.standard_normal(int(n)) for n in sizes]

    def step(self, t: float, dt: float, x: Sequence[np.ndarray], u: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Advance every agent with the wrapped plant and add the step's noise (see :class:`~dmpc.plants.Plant`)."""
        nxt = check_states("NoisyPlant's plant", self.plant.step(t, dt, x, u), [np.size(xi) for xi in x])
        k = round(t / dt) if dt > 0 else 0
        return [xn + w for xn, w in zip(nxt, self.noise(k, [xi.shape[0] for xi in nxt]))]

    def describe(self) -> dict[str, Any]:
        """JSON-able description: the noise and the wrapped plant."""
        sigma = float(self.sigma) if self.sigma.ndim == 0 else self.sigma.tolist()
        return {"type": "NoisyPlant", "sigma": sigma, "seed": self.seed, "plant": self.plant.describe()}


class _Shared:
    """A team plant applying one agent plant to every agent, one call each (as ``AgentPlants`` does)."""

    def __init__(self, plant: Any):
        self.agent_plant = plant

    def step(self, t: float, dt: float, x: Sequence[np.ndarray], u: Sequence[np.ndarray]) -> list[np.ndarray]:
        return [np.asarray(self.agent_plant.step(t, dt, xi, ui), dtype=float) for xi, ui in zip(x, u)]

    def describe(self) -> dict[str, Any]:
        return {"type": "AgentPlants", "plants": [{"agents": "all", **self.agent_plant.describe()}]}
