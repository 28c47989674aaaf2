"""Switching communication topologies (SPEC section 2, thesis 3.2).

A topology is a finite set of adjacency matrices (same convention as
:mod:`dmpc.graphs.adjacency`: ``a[i, j] > 0`` iff ``i`` receives from ``j``)
and a rule saying which one is active at step ``k >= 0``:

- :func:`periodic` cycles through the graphs, each held ``dwell`` steps;
- :func:`fixed` always uses one graph;
- :func:`schedule` follows an explicit per-step list of graph indices;
- :func:`random_switching` picks a graph at random, reproducibly.

The graphs may be dense arrays, ``scipy.sparse`` matrices or networkx graphs.
A topology validates them once and stores them as read-only CSR matrices
(:attr:`Topology.sparse_graphs`); per distinct graph it computes, once, the
in-neighbour lists the team loop uses (:meth:`Topology.neighbors`) and the
spanning-tree property, in ``O(N + E)``.  The dense views
(:attr:`Topology.graphs`, :meth:`Topology.adjacency`, :meth:`Topology.union`)
are built on first use: ``8 N^2`` bytes per graph (800 MB at N = 10,000), so
large teams use the sparse accessors instead.

Assumption 10 of the thesis asks every graph of the switching set to contain a
directed spanning tree.  Constructing a topology in which a graph has none
issues one :class:`~dmpc.errors.NoSpanningTreeWarning` per such graph, saying
whether the union of the graphs has one (joint connectivity, which still gives
consensus for many protocols).
"""

from __future__ import annotations

import functools
import os
import sys
import warnings
from collections.abc import Callable, Hashable, Sequence
from typing import Any, Literal

import networkx as nx
import numpy as np
import scipy.sparse as sp

from ..errors import NoSpanningTreeWarning, ParameterError, ParameterTypeError
from ..validation import choice, positive_int
from .adjacency import _reach, _receivers, _roots, validate_pinning, validate_sparse_adjacencies

__all__ = [
    "DESCRIBE_DENSE_MAX_N",
    "FixedTopology",
    "Neighbors",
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

#: :meth:`Topology.describe` writes a graph as nested lists up to this many agents, as an edge list above.
DESCRIBE_DENSE_MAX_N = 64

#: In-neighbours of every agent in one graph: ``neighbors[i] = (indices, weights)``, sorted indices
#: ``j`` with ``a[i, j] > 0`` (int, shape (|N_i|,)) and the weights ``a[i, j]`` (float, shape (|N_i|,)).
Neighbors = tuple[tuple[np.ndarray, np.ndarray], ...]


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


def _read_only(*arrays: np.ndarray) -> None:
    for arr in arrays:
        arr.flags.writeable = False


def _frozen_csr(matrix: sp.csr_array) -> sp.csr_array:
    """``matrix`` with read-only data, indices and index pointers."""
    _read_only(matrix.data, matrix.indices, matrix.indptr)
    return matrix


class Topology:
    """Base class: a set of graphs and a rule choosing the active one at each step.

    Subclasses implement :meth:`_index` and, when relevant, :attr:`period`,
    :meth:`_union_indices` and :meth:`_extra_description`.  A subclass that
    does not call ``Topology.__init__`` may set ``_graphs`` (dense) or
    ``_sparse`` (CSR) and ``_has_tree`` itself; everything else is derived.

    Parameters
    ----------
    mats : sequence of array_like, scipy.sparse matrices or networkx graphs, each (N, N)
        The adjacency matrices; validated once and stored as read-only CSR copies.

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
    _graphs: tuple[np.ndarray, ...] | None = None
    _sparse: tuple[sp.csr_array, ...] | None = None
    _has_tree: tuple[bool, ...] = ()

    def __init__(self, mats: Sequence[object]):
        self._sparse = tuple(_frozen_csr(m) for m in validate_sparse_adjacencies(mats, "mats"))
        self._has_tree = tuple(
            self._distinct(g, "has_tree", lambda c: bool(_roots(c).size)) for g in range(self.n_graphs)
        )

    # -- per distinct graph, computed once -----------------------------------------------------
    @functools.cached_property
    def _representatives(self) -> tuple[int, ...]:
        """For every graph, the index of the first graph with the same entries."""
        first: dict[bytes, int] = {}
        out = []
        for g, m in enumerate(self.sparse_graphs):
            key = b"|".join(
                (m.indptr.astype(np.int64).tobytes(), m.indices.astype(np.int64).tobytes(), m.data.tobytes())
            )
            out.append(first.setdefault(key, g))
        return tuple(out)

    def _memo(self, key: Hashable, compute: Callable[[], Any]) -> Any:
        """``compute()``, evaluated on the first call with ``key`` and cached on the topology."""
        cache = self.__dict__.setdefault("_cache", {})
        if key not in cache:
            cache[key] = compute()
        return cache[key]

    def _distinct(self, g: int, what: str, compute: Callable[[sp.csr_array], Any]) -> Any:
        """``compute(csr)`` of graph ``g``, evaluated once per distinct graph (identical graphs share it)."""
        first = self._representatives[g]
        return self._memo((what, first), lambda: compute(self.sparse_graphs[first]))

    # -- structure ---------------------------------------------------------------------------
    @property
    def sparse_graphs(self) -> tuple[sp.csr_array, ...]:
        """The adjacency matrices as read-only CSR matrices, a tuple of ``scipy.sparse.csr_array`` (N, N)."""
        if self._sparse is None:
            self._sparse = tuple(_frozen_csr(m) for m in validate_sparse_adjacencies(self._graphs, "graphs"))
        return self._sparse

    @property
    def graphs(self) -> tuple[np.ndarray, ...]:
        """Read-only dense adjacency matrices, a tuple of arrays of shape (N, N), built on first use.

        Each takes ``8 N^2`` bytes; large teams use :attr:`sparse_graphs` or :meth:`neighbors`.
        """
        if self._graphs is None:
            dense = tuple(m.toarray() for m in self.sparse_graphs)
            _read_only(*dense)
            self._graphs = dense
        return self._graphs

    @property
    def n_agents(self) -> int:
        """Number of agents ``N``."""
        mats = self._sparse if self._sparse is not None else self._graphs
        return int(mats[0].shape[0])  # type: ignore[index]

    @property
    def n_graphs(self) -> int:
        """Number of graphs in the set."""
        mats = self._sparse if self._sparse is not None else self._graphs
        return len(mats)  # type: ignore[arg-type]

    @property
    def period(self) -> int | None:
        """Steps per cycle, or ``None`` when the sequence is not periodic."""
        return None

    @property
    def spanning_tree_flags(self) -> tuple[bool, ...]:
        """Whether each graph has a directed spanning tree (tuple of bool)."""
        return self._has_tree

    def neighbors(self, g: int) -> Neighbors:
        """In-neighbour lists of graph ``g``, computed once per distinct graph.

        Parameters
        ----------
        g : int
            Graph index, ``0 <= g < n_graphs`` (for step ``k``: ``index(k)``).

        Returns
        -------
        tuple of (numpy.ndarray, numpy.ndarray), length N
            ``neighbors(g)[i] = (indices, weights)``: the sorted in-neighbours
            ``j`` of agent ``i`` (int, shape (|N_i|,)) and ``a[i, j]`` (float,
            shape (|N_i|,)); read-only.  Identical graphs share one tuple.

        Raises
        ------
        ParameterError
            If ``g`` is not a graph index.
        """
        g = positive_int("g", g, minimum=0, maximum=self.n_graphs - 1)
        return self._distinct(g, "neighbors", _neighbor_lists)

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
        return self.graphs[self.index(k)]

    def sparse_adjacency(self, k: int) -> sp.csr_array:
        """Adjacency matrix active at step ``k``, as a read-only CSR matrix.

        Parameters
        ----------
        k : int
            Step, ``k >= 0``.

        Returns
        -------
        scipy.sparse.csr_array, shape (N, N)
            ``sparse_graphs[index(k)]``.

        Raises
        ------
        ParameterError
            If ``k`` is not a non-negative integer.
        """
        return self.sparse_graphs[self.index(k)]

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

    def sparse_union(self) -> sp.csr_array:
        """Union (entrywise maximum) of the graphs used over one period, as CSR.

        Returns
        -------
        scipy.sparse.csr_array, shape (N, N)
            The union adjacency matrix (see :meth:`union`).
        """

        def compute() -> sp.csr_array:
            mats = [self.sparse_graphs[i] for i in sorted({self._representatives[i] for i in self._union_indices()})]
            return _frozen_csr(sp.csr_array(functools.reduce(lambda a, b: a.maximum(b), mats)))

        return self._memo("union", compute)

    def union(self) -> np.ndarray:
        """Union (entrywise maximum) of the graphs used over one period.

        For periodic and random topologies this is the union of all graphs; for a
        schedule, of the graphs its index list uses.

        Returns
        -------
        numpy.ndarray, shape (N, N)
            The union adjacency matrix (dense; :meth:`sparse_union` is the CSR form).
        """
        return self.sparse_union().toarray()

    def union_has_spanning_tree(self) -> bool:
        """Whether :meth:`union` has a directed spanning tree (computed once, ``O(N + E)``).

        Returns
        -------
        bool
            ``True`` iff the union over one period contains a directed spanning tree.
        """
        return self._memo("union_tree", lambda: bool(_roots(self.sparse_union()).size))

    def leader_reaches_all(self, pinning: object) -> bool:
        """Whether a leader pinned to the followers with ``b_i > 0`` reaches every follower in :meth:`union`.

        Parameters
        ----------
        pinning : array_like, shape (N,)
            Pinning gains ``b_i >= 0``.

        Returns
        -------
        bool
            ``True`` iff every agent is reachable from a pinned one in the union
            over one period (one search, ``O(N + E)``).

        Raises
        ------
        DimensionError, ParameterError
            As :func:`~dmpc.graphs.adjacency.validate_pinning`.
        """
        b = validate_pinning(pinning, self.n_agents)
        return bool(_reach(self.sparse_union(), np.flatnonzero(b > 0)).all())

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
            Keys ``kind``, ``n_agents``, ``n_graphs``, ``period``, ``graphs``,
            ``has_spanning_tree`` (per graph), ``union_has_spanning_tree`` and
            the rule's parameters (``dwell``, ``indices``/``after``, ``seed``).
            Up to :data:`DESCRIBE_DENSE_MAX_N` agents each graph is a nested
            list (the matrix); above, an edge list ``{"n": N, "receivers": [i,
            ...], "senders": [j, ...], "weights": [a_ij, ...]}`` (edges ``j ->
            i``, row-major order).  :func:`from_description` rebuilds the
            topology from either form.
        """
        return {
            "kind": self.kind,
            "n_agents": self.n_agents,
            "n_graphs": self.n_graphs,
            "period": self.period,
            **self._extra_description(),
            "graphs": [_describe_graph(m) for m in self.sparse_graphs],
            "has_spanning_tree": list(self._has_tree),
            "union_has_spanning_tree": self.union_has_spanning_tree(),
        }

    def __repr__(self) -> str:
        fields = {"n_agents": self.n_agents, "n_graphs": self.n_graphs, **self._extra_description()}
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in fields.items())})"


def _neighbor_lists(csr: sp.csr_array) -> Neighbors:
    """Per-agent ``(indices, weights)`` read-only views into the rows of ``csr``."""
    indices = csr.indices.astype(np.intp)
    weights = csr.data.copy()
    _read_only(indices, weights)
    cuts = csr.indptr[1:-1]
    return tuple(zip(np.split(indices, cuts), np.split(weights, cuts)))


def _describe_graph(csr: sp.csr_array) -> Any:
    """Describe one graph as JSON: nested lists up to :data:`DESCRIBE_DENSE_MAX_N` agents, an edge list above."""
    n = csr.shape[0]
    if n <= DESCRIBE_DENSE_MAX_N:
        return csr.toarray().tolist()
    return {
        "n": n,
        "receivers": _receivers(csr).tolist(),
        "senders": csr.indices.tolist(),
        "weights": csr.data.tolist(),
    }


def _graph_from_description(graph: Any) -> object:
    """Inverse of :func:`_describe_graph`: a dense array or a CSR matrix (validated by the topology)."""
    if not isinstance(graph, dict):
        return np.asarray(graph, dtype=float)
    n = int(graph["n"])
    try:
        return sp.csr_array((graph["weights"], (graph["receivers"], graph["senders"])), shape=(n, n), dtype=float)
    except ValueError as exc:
        raise ParameterError(f"description graph edge list is not valid for {n} agents: {exc}") from exc


class PeriodicTopology(Topology):
    """Cycle through ``mats[0], mats[1], ...``, each held ``dwell`` steps.

    Parameters
    ----------
    mats : sequence of array_like, scipy.sparse matrices or networkx graphs, each (N, N)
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
    mat : array_like, scipy.sparse matrix or networkx graph, shape (N, N)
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
    mats : sequence of array_like, scipy.sparse matrices or networkx graphs, each (N, N)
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
        self.after = choice("after", after, ("hold", "cycle"), pair=True)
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
    mats : sequence of array_like, scipy.sparse matrices or networkx graphs, each (N, N)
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
    mats : sequence of array_like, scipy.sparse matrices or networkx graphs, each (N, N)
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
    mat : array_like, scipy.sparse matrix or networkx graph, shape (N, N)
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
    mats : sequence of array_like, scipy.sparse matrices or networkx graphs, each (N, N)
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
    mats : sequence of array_like, scipy.sparse matrices or networkx graphs, each (N, N)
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


def _one_graph(value: object) -> bool:
    """Whether ``value`` is a single graph rather than a sequence of them."""
    if sp.issparse(value) or isinstance(value, nx.Graph):
        return True
    if isinstance(value, (list, tuple)) and value and (sp.issparse(value[0]) or isinstance(value[0], nx.Graph)):
        return False
    try:
        return np.ndim(value) == 2
    except ValueError:  # a ragged nesting (matrices of several sizes): a sequence, whose members are then checked
        return False


def as_topology(value: object) -> Topology:
    """Coerce ``value`` to a :class:`Topology`.

    Parameters
    ----------
    value : Topology, one graph, or sequence of graphs
        A topology (returned as is), one adjacency matrix of shape (N, N) -- dense
        array, ``scipy.sparse`` matrix or networkx graph -- (:func:`fixed`), or
        a sequence of them (:func:`periodic` with ``dwell=1``).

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
    if _one_graph(value):
        return fixed(value)
    return periodic(value)  # type: ignore[arg-type]


def from_description(description: dict[str, Any]) -> Topology:
    """Rebuild a topology from :meth:`Topology.describe` output.

    Parameters
    ----------
    description : dict
        As returned by :meth:`Topology.describe` (for example read back from
        run metadata); each graph is a nested list (dense) or an edge list.

    Returns
    -------
    Topology
        A topology with the same graphs and switching rule.

    Raises
    ------
    ParameterError
        If ``kind`` is unknown, a required key is missing or an edge list is invalid.
    """
    if not isinstance(description, dict):
        raise ParameterTypeError(f"description must be a dict (Topology.describe()), got {type(description).__name__}")
    try:
        kind = description["kind"]
        mats = [_graph_from_description(m) for m in description["graphs"]]
        if kind == "fixed":
            return fixed(mats[0])
        if kind == "periodic":
            return periodic(mats, dwell=description["dwell"])
        if kind == "schedule":
            return schedule(mats, description["indices"], after=description["after"])
        if kind == "random":
            return random_switching(mats, seed=description["seed"], dwell=description["dwell"])
    except (KeyError, TypeError, IndexError) as exc:
        raise ParameterError(f"description is not a topology description: missing or bad key {exc}") from exc
    raise ParameterError(f"description['kind'] must be 'fixed', 'periodic', 'schedule' or 'random', got {kind!r}")
