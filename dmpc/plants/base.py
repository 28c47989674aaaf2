"""How agents' states advance between samples: the :class:`Plant` contract.

The loop hands the plant every local agent's state and the input it applies
over ``[t, t + dt)`` (zero-order hold) and receives the states at ``t + dt``.
The plant is where model mismatch, disturbances, substeps and later a
physics engine enter; the controllers never see it.

- :class:`Plant` is what the loop calls (one call per step for the whole team,
  so that one physics world can hold every robot);
- :class:`AgentPlant` is one agent's dynamics; :class:`AgentPlants` makes a
  team plant out of per-agent plants (agents sharing one plant object are
  advanced in one vectorised call).  Each controller provides its default
  agent plant (:meth:`~dmpc.controllers.contract.Controller.plant`): the
  prediction model for linear MPC, the exact unicycle arc for the NMPC.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from operator import attrgetter
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..errors import DimensionError, ParameterError, ParameterTypeError
from ..validation import FLOAT64, flag, numbers, positive_float

__all__ = [
    "AgentPlant", "AgentPlants", "Plant", "agent_step_arrays", "float_vectors", "stack_vectors", "step_length",
    "team_step_arrays",
]  # fmt: skip


@runtime_checkable
class Plant(Protocol):
    """A team plant: advances every local agent over one step."""

    def step(self, t: float, dt: float, x: Sequence[np.ndarray], u: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Return the states at ``t + dt``.

        Parameters
        ----------
        t : float
            Start of the step, seconds.
        dt : float
            Step length, seconds.
        x : sequence of numpy.ndarray, shapes (n_i,)
            States at ``t``, one per local agent (in the loop's agent order).
        u : sequence of numpy.ndarray, shapes (m_i,)
            Inputs held over the step.

        Returns
        -------
        list of numpy.ndarray, shapes (n_i,)
        """
        ...

    def describe(self) -> dict[str, Any]:
        """JSON-able description, stored as ``result.meta["plant"]``."""
        ...


@runtime_checkable
class AgentPlant(Protocol):
    """One agent's dynamics, vectorised over a leading axis.

    ``step(t, dt, x, u)`` takes ``x`` (n,) and ``u`` (m,), or stacks ``(K, n)``
    and ``(K, m)`` of several agents sharing the plant, and returns the states
    after ``dt`` seconds with ``u`` held.
    """

    n: int
    m: int

    def step(self, t: float, dt: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return the states after ``dt`` seconds with ``u`` held."""
        ...

    def describe(self) -> dict[str, Any]:
        """Return a JSON-able description."""
        ...


# An agent plant may also offer ``step_rows(t, dt, xs, us) -> list[numpy.ndarray]``: the states of several agents
# given as lists of float vectors ``xs[i]`` (n,) and ``us[i]`` (m,), each the numbers of ``step(t, dt, xs[i],
# us[i])`` (one agent at a time, not a stack), in one call; :class:`AgentPlants` uses it for agents that share
# the plant.


class AgentPlants:
    """A team plant made of one :class:`AgentPlant` per agent.

    Parameters
    ----------
    plants : sequence of AgentPlant
        One per local agent.
    vectorize : bool
        Advance the agents that share one plant object in one call (``x``
        stacked to ``(K, n)``): faster for large fleets, but the floating-point
        results can differ in the last bits from one call per agent, which is
        what each process of the runtime makes (default ``False``, so that a
        simulated team and the same team in the runtime agree exactly).
    """

    def __init__(self, plants: Sequence[AgentPlant], vectorize: bool = False):
        if not isinstance(plants, Sequence) or isinstance(plants, (str, bytes)):
            raise ParameterTypeError(f"plants must be a sequence of agent plants, got {type(plants).__name__}")
        self.plants = list(plants)
        self.vectorize = flag("vectorize", vectorize)
        groups: dict[int, list[int]] = {}
        for i, p in enumerate(self.plants):
            if not callable(getattr(p, "step", None)):
                raise ParameterError(f"plant[{i}] must have a step(t, dt, x, u) method, got {type(p).__name__}")
            groups.setdefault(id(p), []).append(i)
        self._groups = [(self.plants[idx[0]], np.array(idx)) for idx in groups.values()]
        shared = self._groups[0][0] if len(self._groups) == 1 else None
        self._rows = _rows_of(shared) if shared is not None else None
        #: Per distinct plant that steps rows: its ``step_rows`` and its agents (the others are called one by one).
        self._group_rows = [(rows, idx.tolist()) for p, idx in self._groups
                            if idx.size > 1 and (rows := _rows_of(p)) is not None]  # fmt: skip

    def step(self, t: float, dt: float, x: Sequence[np.ndarray], u: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Advance every agent (see :meth:`Plant.step`).

        Without ``vectorize``, agents that share one plant offering ``step_rows`` (see :class:`AgentPlant`) are
        stepped by one call of it per plant: each its own product, the numbers of one call per agent.
        """
        x, u = team_step_arrays(x, u, len(self.plants))
        if not self.vectorize:
            if self._rows is not None:  # every agent shares one plant that steps rows one by one
                return self._rows(t, dt, x, u)
            moved: list[np.ndarray | None] = [None] * len(self.plants)
            for rows, idx in self._group_rows:  # a plant shared by several agents: their rows in one call
                for i, xi in zip(idx, rows(t, dt, [x[i] for i in idx], [u[i] for i in idx])):
                    moved[i] = xi
            return [np.asarray(p.step(t, dt, xi, ui), dtype=float) if xm is None else xm
                    for p, xi, ui, xm in zip(self.plants, x, u, moved)]  # fmt: skip
        out: list[np.ndarray] = [None] * len(self.plants)  # type: ignore[list-item]
        for plant, idx in self._groups:
            if idx.size == 1:
                i = int(idx[0])
                out[i] = np.asarray(plant.step(t, dt, x[i], u[i]), dtype=float)
                continue
            xs = plant.step(t, dt, np.stack([x[i] for i in idx]), np.stack([u[i] for i in idx]))
            for row, i in zip(np.asarray(xs, dtype=float), idx):
                out[int(i)] = row
        return out

    def describe(self) -> dict[str, Any]:
        """Describe the distinct plants and which agents use them."""
        return {"type": "AgentPlants", "vectorize": self.vectorize,
                "plants": [{"agents": idx.tolist(), **plant.describe()} for plant, idx in self._groups]}  # fmt: skip


def _rows_of(plant: object) -> Any:
    """Return ``plant.step_rows`` when it steps rows as ``plant.step`` steps one agent, else ``None``.

    That is, when the class that defines ``step_rows`` also defines the ``step`` the plant uses: a subclass that
    overrides ``step`` alone (a plant of its own built on a linear one) is called agent by agent.
    """
    mro = type(plant).__mro__
    owner = next((c for c in mro if "step_rows" in c.__dict__), None)
    if owner is None or not callable(getattr(plant, "step_rows", None)):
        return None
    return plant.step_rows if owner is next(c for c in mro if "step" in c.__dict__) else None  # type: ignore[attr-defined]


_DTYPE, _NDIM = attrgetter("dtype"), attrgetter("ndim")


def float_vectors(values: Sequence[object]) -> bool:
    """Whether every entry of ``values`` is a float64 numpy vector (one dimension, any length).

    Three passes in C (the entries' types, then their dtypes and dimensions), not a Python test per entry.
    """
    return set(map(type, values)) <= {np.ndarray} and set(map(_DTYPE, values)) <= {FLOAT64} \
        and set(map(_NDIM, values)) <= {1}  # fmt: skip


def stack_vectors(vectors: Sequence[np.ndarray], size: int) -> np.ndarray | None:
    """Return the float vectors ``vectors`` of shape (size,) stacked to (K, size); ``None`` if one is not one.

    The stack is read-only when the vectors are contiguous (their bytes joined, one copy): for reading.
    """
    if not vectors or not float_vectors(vectors) or set(map(len, vectors)) != {size}:
        return None
    try:  # the vectors' bytes joined (one copy, without numpy's per-item conversion of a concatenation)
        joined = b"".join(vectors)
    except (BufferError, TypeError, ValueError):  # a strided vector (no contiguous buffer): numpy copies it
        return np.concatenate(vectors).reshape(len(vectors), size)
    return np.frombuffer(joined, dtype=FLOAT64).reshape(len(vectors), size)


def check_states(name: str, states: Sequence[np.ndarray], sizes: Sequence[int]) -> list[np.ndarray]:
    """Validate a plant's output: one finite-or-not float vector of the right size per agent."""
    if len(states) != len(sizes):
        raise DimensionError(f"{name} returned {len(states)} states for {len(sizes)} agents")
    if type(states) is list and float_vectors(states) \
            and list(map(len, states)) == (sizes if type(sizes) is list else list(sizes)):  # fmt: skip
        return states  # float vectors of the right sizes (what the plants return): as they are
    out = []
    for i, (xi, n) in enumerate(zip(states, sizes)):
        arr = np.asarray(xi, dtype=float)
        if arr.shape != (n,):
            raise DimensionError(f"{name} returned a state of shape {arr.shape} for agent {i}, expected ({n},)")
        out.append(arr)
    return out


def step_length(dt: object) -> float:
    """Validate a plant step's ``dt``: a positive finite number of seconds (a float passes at no cost)."""
    if type(dt) is float and 0.0 < dt < math.inf:
        return dt
    return positive_float("dt", dt)


def agent_step_arrays(x: object, u: object, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate one agent plant call: ``x`` (n,) and ``u`` (m,), or stacks (K, n) and (K, m).

    Float arrays of the right shapes (what the loop passes) are returned as they are; anything else is
    converted or refused with a named error.  Values are not checked: a plant propagates NaN, and the
    loop's non-finite policy decides.
    """
    if type(x) is np.ndarray and type(u) is np.ndarray and x.dtype is FLOAT64 and u.dtype is FLOAT64:
        xs, us = x.shape, u.shape
        if (len(xs) == 1 and xs[0] == n and len(us) == 1 and us[0] == m) or (  # one agent, or a stack of K
            len(xs) == len(us) == 2 and xs[1] == n and us[1] == m and xs[0] == us[0]
        ):
            return x, u
    xa = numbers("x", x, f"({n},) or (K, {n})")
    ua = numbers("u", u, f"({m},) or (K, {m})")
    if xa.ndim not in (1, 2) or xa.shape[-1] != n:
        raise DimensionError(f"x must have shape ({n},) or (K, {n}), got shape {xa.shape}")
    if ua.shape != (*xa.shape[:-1], m):
        raise DimensionError(f"u must have shape {(*xa.shape[:-1], m)} to go with x of shape {xa.shape}, got "
                             f"shape {ua.shape}")  # fmt: skip
    return xa, ua


def team_step_arrays(x: object, u: object, N: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Validate one team plant call: ``N`` state vectors and ``N`` input vectors (float arrays, any sizes)."""
    rows = []
    for name, value in (("x", x), ("u", u)):
        if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)) \
                or (isinstance(value, np.ndarray) and value.ndim == 0):  # fmt: skip
            raise ParameterTypeError(f"{name} must be a sequence of {N} vectors (one per agent), got {value!r}")
        if len(value) != N:
            raise DimensionError(f"{name} must hold one vector per agent ({N}), got {len(value)}")
        if float_vectors(value):  # what the loop passes: as they are
            rows.append(list(value))
            continue
        rows.append([v if type(v) is np.ndarray and v.dtype is FLOAT64 and v.ndim == 1
                     else _vector(f"{name}[{i}]", v) for i, v in enumerate(value)])  # fmt: skip
    return rows[0], rows[1]


def _vector(name: str, value: object) -> np.ndarray:
    arr = numbers(name, value, "(size,)")
    if arr.ndim != 1:
        raise DimensionError(f"{name} must be a vector, got shape {arr.shape}")
    return arr
