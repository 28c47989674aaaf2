"""Switching communication topologies (SPEC section 2, thesis 3.2).

A topology is a finite set of adjacency matrices (same convention as
:mod:`dmpc.graphs.adjacency`: ``a[i, j] > 0`` iff ``i`` receives from ``j``)
and a rule saying which one is active at step ``k >= 0``:

- :func:`periodic` cycles through the graphs, each held ``dwell`` steps;
- :func:`fixed` always uses one graph;
- :func:`schedule` follows an explicit per-step list of graph indices;
- :func:`random_switching` picks a graph at random, reproducibly.

Assumption 10 of the thesis asks every graph of the switching set to contain a
directed spanning tree.  Constructing a topology in which a graph has none
issues one :class:`~dmpc.errors.NoSpanningTreeWarning` per such graph, saying
whether the union of the graphs has one (joint connectivity, which still gives
consensus for many protocols).
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

from ..errors import NoSpanningTreeWarning, ParameterError
from ..validation import positive_int
from .adjacency import has_spanning_tree, union, validate_adjacencies

__all__ = [
    "FixedTopology",
    "PeriodicTopology",
    "RandomTopology",
    "ScheduleTopology",
    "Topology",
    "as_topology",
    "fixed",
    "from_description",
    "periodic",
    "random_switching",
    "schedule",
]

_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))


def _external_stacklevel() -> int:
    """Stack level of the first caller outside :mod:`dmpc.graphs`, for ``warnings.warn``.

    Level 1 is the function that calls this helper (the one issuing the warning).
    """
    frame = sys._getframe(1)
    level = 1
    while frame.f_back is not None and os.path.dirname(os.path.abspath(frame.f_code.co_filename)) == _PACKAGE_DIR:
        frame = frame.f_back
        level += 1
    return level


def _read_only(matrix: np.ndarray) -> np.ndarray:
    out = np.array(matrix, dtype=float, copy=True)
    out.flags.writeable = False
    return out


class Topology:
    """Base class: a set of graphs and a rule choosing the active one at each step.

    Subclasses implement :meth:`_index` and, when relevant, :attr:`period`,
    :meth:`_union_indices` and :meth:`_extra_description`.

    Parameters
    ----------
    mats : sequence of array_like, each of shape (N, N)
        The adjacency matrices; validated and stored as read-only copies.

    Raises
    ------
    ParameterError
        If ``mats`` is empty.
    DimensionError
        If the matrices are not square or differ in size.
    GraphError
        If a matrix has negative entries or self-loops.
    """

    kind: str = "topology"

    def __init__(self, mats: Sequence[object]):
        self._graphs = tuple(_read_only(m) for m in validate_adjacencies(mats, "mats"))
        self._has_tree = tuple(has_spanning_tree(g) for g in self._graphs)

    # -- structure ---------------------------------------------------------------------------
    @property
    def graphs(self) -> tuple[np.ndarray, ...]:
        """Read-only adjacency matrices, a tuple of arrays of shape (N, N)."""
        return self._graphs

    @property
    def n_agents(self) -> int:
        """Number of agents ``N``."""
        return int(self._graphs[0].shape[0])

    @property
    def n_graphs(self) -> int:
        """Number of graphs in the set."""
        return len(self._graphs)

    @property
    def period(self) -> int | None:
        """Steps per cycle, or ``None`` when the sequence is not periodic."""
        return None

    @property
    def spanning_tree_flags(self) -> tuple[bool, ...]:
        """Whether each graph has a directed spanning tree (tuple of bool)."""
        return self._has_tree

    # -- switching rule ----------------------------------------------------------------------
    def index(self, k: int) -> int:
        """Index of the graph active at step ``k``.

        Parameters
        ----------
        k : int
            Step, ``k >= 0``.

        Returns
        -------
        int
            Index into :attr:`graphs`, in ``0..n_graphs-1``.

        Raises
        ------
        ParameterError
            If ``k`` is not a non-negative integer.
        """
        return self._index(positive_int("k", k, minimum=0))

    def _index(self, k: int) -> int:
        raise NotImplementedError

    def adjacency(self, k: int) -> np.ndarray:
        """Adjacency matrix active at step ``k``.

        Parameters
        ----------
        k : int
            Step, ``k >= 0``.

        Returns
        -------
        numpy.ndarray, shape (N, N)
            The (read-only) matrix ``graphs[index(k)]``; copy it before modifying.

        Raises
        ------
        ParameterError
            If ``k`` is not a non-negative integer.
        """
        return self._graphs[self.index(k)]

    def indices(self, steps: int) -> np.ndarray:
        """Active graph indices for steps ``0..steps-1``.

        Parameters
        ----------
        steps : int
            Number of steps, ``>= 0``.

        Returns
        -------
        numpy.ndarray of int, shape (steps,)
            ``[index(0), ..., index(steps - 1)]``.

        Raises
        ------
        ParameterError
            If ``steps`` is not a non-negative integer.
        """
        steps = positive_int("steps", steps, minimum=0)
        return np.array([self._index(k) for k in range(steps)], dtype=int)

    # -- joint connectivity ------------------------------------------------------------------
    def _union_indices(self) -> list[int]:
        """Graphs that make up one period (default: all of them)."""
        return list(range(self.n_graphs))

    def union(self) -> np.ndarray:
        """Union (entrywise maximum) of the graphs used over one period.

        For periodic and random topologies this is the union of all graphs; for a
        schedule, of the graphs its index list uses.

        Returns
        -------
        numpy.ndarray, shape (N, N)
            The union adjacency matrix.
        """
        return union([self._graphs[i] for i in self._union_indices()])

    def union_has_spanning_tree(self) -> bool:
        """Whether :meth:`union` has a directed spanning tree.

        Returns
        -------
        bool
            ``True`` iff the union over one period contains a directed spanning tree.
        """
        return has_spanning_tree(self.union())

    def _warn_missing_trees(self) -> None:
        """Issue one :class:`NoSpanningTreeWarning` per graph without a directed spanning tree."""
        missing = [i for i, ok in enumerate(self._has_tree) if not ok]
        if not missing:
            return
        joint = "has one" if self.union_has_spanning_tree() else "has none either"
        level = _external_stacklevel()
        for i in missing:
            warnings.warn(
                f"graph {i} of {self.n_graphs} in the {self.kind} topology has no directed spanning tree "
                f"(thesis Assumption 10); the union of the graphs over one period {joint}",
                NoSpanningTreeWarning,
                stacklevel=level,
            )

    # -- metadata ----------------------------------------------------------------------------
    def _extra_description(self) -> dict[str, Any]:
        return {}

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable description, for run metadata.

        Returns
        -------
        dict
            Keys ``kind``, ``n_agents``, ``n_graphs``, ``period``, ``graphs`` (matrices
            as nested lists), ``has_spanning_tree`` (per graph),
            ``union_has_spanning_tree`` and the rule's parameters (``dwell``,
            ``indices``/``after``, ``seed``).  :func:`from_description` rebuilds
            the topology from it.
        """
        return {
            "kind": self.kind,
            "n_agents": self.n_agents,
            "n_graphs": self.n_graphs,
            "period": self.period,
            **self._extra_description(),
            "graphs": [g.tolist() for g in self._graphs],
            "has_spanning_tree": list(self._has_tree),
            "union_has_spanning_tree": self.union_has_spanning_tree(),
        }

    def __repr__(self) -> str:
        fields = {"n_agents": self.n_agents, "n_graphs": self.n_graphs, **self._extra_description()}
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in fields.items())})"


class PeriodicTopology(Topology):
    """Cycle through ``mats[0], mats[1], ...``, each held ``dwell`` steps.

    Parameters
    ----------
    mats : sequence of array_like, each of shape (N, N)
        The adjacency matrices, in switching order.
    dwell : int, optional
        Steps each graph stays active, ``>= 1``.

    Raises
    ------
    ParameterError
        If ``mats`` is empty or ``dwell`` is not an integer ``>= 1``.
    DimensionError, GraphError
        As :class:`Topology`.
    """

    kind = "periodic"

    def __init__(self, mats: Sequence[object], dwell: int = 1):
        super().__init__(mats)
        self.dwell = positive_int("dwell", dwell)
        self._warn_missing_trees()

    @property
    def period(self) -> int:
        """Steps per cycle, ``n_graphs * dwell``."""
        return self.n_graphs * self.dwell

    def _index(self, k: int) -> int:
        return (k // self.dwell) % self.n_graphs

    def _extra_description(self) -> dict[str, Any]:
        return {"dwell": self.dwell}


class FixedTopology(PeriodicTopology):
    """A single graph, active at every step.

    Parameters
    ----------
    mat : array_like, shape (N, N)
        The adjacency matrix.

    Raises
    ------
    DimensionError, ParameterError, GraphError
        As :func:`~dmpc.graphs.adjacency.validate_adjacency`.
    """

    kind = "fixed"

    def __init__(self, mat: object):
        super().__init__([mat], dwell=1)

    def _extra_description(self) -> dict[str, Any]:
        return {}


class ScheduleTopology(Topology):
    """Follow an explicit list of graph indices, one per step.

    Parameters
    ----------
    mats : sequence of array_like, each of shape (N, N)
        The adjacency matrices.
    indices : sequence of int
        ``indices[k]`` is the graph active at step ``k``; non-empty, each in
        ``0..len(mats)-1``.
    after : {"hold", "cycle"}, optional
        What happens for ``k >= len(indices)``: keep the last graph (``"hold"``,
        default) or restart the list (``"cycle"``).

    Raises
    ------
    ParameterError
        If ``indices`` is empty or has an entry out of range, or ``after`` is unknown.
    DimensionError, GraphError
        As :class:`Topology`.

    Notes
    -----
    :attr:`period` is ``len(indices)`` when cycling and ``None`` when holding.
    :meth:`union` joins the graphs the list uses; with ``"hold"`` only the last
    one stays active in the long run.
    """

    kind = "schedule"

    def __init__(self, mats: Sequence[object], indices: Sequence[int], after: Literal["hold", "cycle"] = "hold"):
        super().__init__(mats)
        self.schedule_indices = self._validate_indices(indices)
        if after not in ("hold", "cycle"):
            raise ParameterError(f"after must be 'hold' or 'cycle', got {after!r}")
        self.after = after
        self._warn_missing_trees()

    def _validate_indices(self, indices: Sequence[int]) -> tuple[int, ...]:
        try:
            items = list(indices)
        except TypeError as exc:
            raise ParameterError(f"indices must be a sequence of graph indices, got {indices!r}") from exc
        if not items:
            raise ParameterError("indices must contain at least one graph index, got none")
        return tuple(
            positive_int(f"indices[{k}]", v, minimum=0, maximum=self.n_graphs - 1) for k, v in enumerate(items)
        )

    @property
    def period(self) -> int | None:
        """Steps per cycle: ``len(indices)`` when ``after="cycle"``, else ``None``."""
        return len(self.schedule_indices) if self.after == "cycle" else None

    def _index(self, k: int) -> int:
        n = len(self.schedule_indices)
        if k < n:
            return self.schedule_indices[k]
        return self.schedule_indices[k % n] if self.after == "cycle" else self.schedule_indices[-1]

    def _union_indices(self) -> list[int]:
        return sorted(set(self.schedule_indices))

    def _extra_description(self) -> dict[str, Any]:
        return {"indices": list(self.schedule_indices), "after": self.after}


class RandomTopology(Topology):
    """Pick one of the graphs uniformly at random, held ``dwell`` steps.

    The choice for block ``k // dwell`` is drawn from a generator seeded by
    ``numpy.random.SeedSequence(seed, spawn_key=(k // dwell,))``, so
    :meth:`index` is a pure function of ``(seed, k)``: the same on every call,
    in any order, on any machine.

    Parameters
    ----------
    mats : sequence of array_like, each of shape (N, N)
        The adjacency matrices.
    seed : int
        Non-negative seed.
    dwell : int, optional
        Steps each draw stays active, ``>= 1``.

    Raises
    ------
    ParameterError
        If ``seed`` is not a non-negative integer or ``dwell`` not an integer ``>= 1``.
    DimensionError, GraphError
        As :class:`Topology`.
    """

    kind = "random"

    def __init__(self, mats: Sequence[object], seed: int, dwell: int = 1):
        super().__init__(mats)
        self.seed = positive_int("seed", seed, minimum=0)
        self.dwell = positive_int("dwell", dwell)
        self._warn_missing_trees()

    def _index(self, k: int) -> int:
        # 64 random bits reduced modulo n_graphs: the bias, at most n_graphs / 2**64, is negligible.
        bits = np.random.SeedSequence(self.seed, spawn_key=(k // self.dwell,)).generate_state(1, dtype=np.uint64)
        return int(bits[0] % np.uint64(self.n_graphs))

    def _extra_description(self) -> dict[str, Any]:
        return {"seed": self.seed, "dwell": self.dwell}


def periodic(mats: Sequence[object], dwell: int = 1) -> PeriodicTopology:
    """Periodic switching ``mats[0] -> mats[1] -> ... -> mats[0]``, each held ``dwell`` steps.

    Parameters
    ----------
    mats : sequence of array_like, each of shape (N, N)
        Adjacency matrices, ``a[i, j] > 0`` iff ``i`` receives from ``j``.
    dwell : int, optional
        Steps each graph stays active, ``>= 1``.

    Returns
    -------
    PeriodicTopology
        Graph ``(k // dwell) % len(mats)`` is active at step ``k``.

    Raises
    ------
    ParameterError, DimensionError, GraphError
        As :class:`PeriodicTopology`.

    Warns
    -----
    NoSpanningTreeWarning
        Once per graph without a directed spanning tree.
    """
    return PeriodicTopology(mats, dwell=dwell)


def fixed(mat: object) -> FixedTopology:
    """Build a fixed topology: ``mat`` is active at every step.

    Parameters
    ----------
    mat : array_like, shape (N, N)
        Adjacency matrix.

    Returns
    -------
    FixedTopology
        Topology with one graph and period 1.

    Raises
    ------
    ParameterError, DimensionError, GraphError
        As :func:`~dmpc.graphs.adjacency.validate_adjacency`.

    Warns
    -----
    NoSpanningTreeWarning
        If ``mat`` has no directed spanning tree.
    """
    return FixedTopology(mat)


def schedule(
    mats: Sequence[object], indices: Sequence[int], after: Literal["hold", "cycle"] = "hold"
) -> ScheduleTopology:
    """Explicit schedule: graph ``indices[k]`` is active at step ``k``.

    Parameters
    ----------
    mats : sequence of array_like, each of shape (N, N)
        Adjacency matrices.
    indices : sequence of int
        Per-step graph indices, each in ``0..len(mats)-1``.
    after : {"hold", "cycle"}, optional
        Beyond the list, keep the last graph or restart the list.

    Returns
    -------
    ScheduleTopology
        The schedule.

    Raises
    ------
    ParameterError, DimensionError, GraphError
        As :class:`ScheduleTopology`.

    Warns
    -----
    NoSpanningTreeWarning
        Once per graph without a directed spanning tree.
    """
    return ScheduleTopology(mats, indices, after=after)


def random_switching(mats: Sequence[object], seed: int, dwell: int = 1) -> RandomTopology:
    """Random switching among ``mats``, reproducible from ``seed``.

    Parameters
    ----------
    mats : sequence of array_like, each of shape (N, N)
        Adjacency matrices.
    seed : int
        Non-negative seed; ``index(k)`` depends only on ``(seed, k)``.
    dwell : int, optional
        Steps each draw stays active, ``>= 1``.

    Returns
    -------
    RandomTopology
        Uniform choice among the graphs, one draw per ``dwell`` steps.

    Raises
    ------
    ParameterError, DimensionError, GraphError
        As :class:`RandomTopology`.

    Warns
    -----
    NoSpanningTreeWarning
        Once per graph without a directed spanning tree.
    """
    return RandomTopology(mats, seed=seed, dwell=dwell)


def as_topology(value: object) -> Topology:
    """Coerce ``value`` to a :class:`Topology`.

    Parameters
    ----------
    value : Topology, array_like of shape (N, N), or sequence of (N, N) arrays
        A topology (returned as is), one adjacency matrix (:func:`fixed`) or a
        sequence of them (:func:`periodic` with ``dwell=1``).

    Returns
    -------
    Topology
        The topology.

    Raises
    ------
    ParameterError, DimensionError, GraphError
        If ``value`` is none of the above.
    """
    if isinstance(value, Topology):
        return value
    if np.ndim(value) == 2:
        return fixed(value)
    return periodic(value)  # type: ignore[arg-type]


def from_description(description: dict[str, Any]) -> Topology:
    """Rebuild a topology from :meth:`Topology.describe` output.

    Parameters
    ----------
    description : dict
        As returned by :meth:`Topology.describe` (for example read back from run metadata).

    Returns
    -------
    Topology
        A topology with the same graphs and switching rule.

    Raises
    ------
    ParameterError
        If ``kind`` is unknown or a required key is missing.
    """
    try:
        kind = description["kind"]
        mats = [np.asarray(m, dtype=float) for m in description["graphs"]]
        if kind == "fixed":
            return fixed(mats[0])
        if kind == "periodic":
            return periodic(mats, dwell=description["dwell"])
        if kind == "schedule":
            return schedule(mats, description["indices"], after=description["after"])
        if kind == "random":
            return random_switching(mats, seed=description["seed"], dwell=description["dwell"])
    except (KeyError, TypeError) as exc:
        raise ParameterError(f"description is not a topology description: missing or bad key {exc}") from exc
    raise ParameterError(f"description['kind'] must be 'fixed', 'periodic', 'schedule' or 'random', got {kind!r}")
