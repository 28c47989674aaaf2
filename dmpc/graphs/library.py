"""Named graphs: standard families and the thesis topologies.

All matrices follow the package convention ``a[i, j] = 1`` iff agent ``i``
receives from agent ``j`` (edge ``j -> i``), with 0-based agent indices.

The families :func:`directed`, :func:`undirected`, :func:`chain`,
:func:`ring` (optionally with chords) and :func:`star` return a dense array by
default and a ``scipy.sparse.csr_array`` with ``sparse=True``: the choice is
explicit, never made from the size, so the type a call returns does not depend
on ``n``.  Topologies, :func:`dmpc.simulate` and every function of
:mod:`dmpc.graphs.adjacency` accept both.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import scipy.sparse as sp

from ..errors import GraphError, ParameterError
from ..validation import flag, positive_int

__all__ = [
    "chain",
    "complete",
    "directed",
    "minilab_chain",
    "ring",
    "star",
    "thesis_ch3_switching",
    "thesis_fig22_followers",
    "undirected",
]

#: Most agents of a named graph (sparse ones; a dense one also stays within :data:`MAX_DENSE_ENTRIES`).
MAX_AGENTS = 10**7
#: Most entries of a dense adjacency matrix built here (2**27 float64 entries: 1 GiB).
MAX_DENSE_ENTRIES = 1 << 27


def _agents(n: object, sparse: bool, minimum: int = 1) -> int:
    """Validate a graph size ``n``: an integer, within what the dense or sparse matrix can hold."""
    n = positive_int("n", n, minimum=minimum)
    if n > MAX_AGENTS:
        raise ParameterError(f"n must be at most {MAX_AGENTS:g} agents, got {n}")
    if not flag("sparse", sparse) and n * n > MAX_DENSE_ENTRIES:
        raise ParameterError(f"n = {n} agents make a dense (n, n) matrix of {n * n:.3g} entries (at most "
                             f"{MAX_DENSE_ENTRIES:.3g}): pass sparse=True")  # fmt: skip
    return n


def _edge_pairs(n: int, edges: Iterable[Sequence[int]], name: str = "edges") -> list[tuple[int, int]]:
    """Validate an edge list of 0-based index pairs ``(u, v)`` with ``u != v``."""
    try:
        items = [tuple(e) for e in edges]
    except TypeError as exc:
        raise ParameterError(f"{name} must be a sequence of (u, v) index pairs, got {edges!r}") from exc
    pairs = []
    for k, edge in enumerate(items):
        if len(edge) != 2:
            raise ParameterError(f"{name}[{k}] must be a pair (u, v), got {edge!r}")
        u, v = (positive_int(f"{name}[{k}]", x, minimum=0, maximum=n - 1) for x in edge)
        if u == v:
            raise GraphError(f"{name}[{k}] = ({u}, {v}) is a self-loop; adjacency matrices have a zero diagonal")
        pairs.append((u, v))
    return pairs


def _zero_one(n: int, receivers: np.ndarray, senders: np.ndarray, sparse: bool) -> np.ndarray | sp.csr_array:
    """0/1 adjacency with ``a[receivers[k], senders[k]] = 1`` (repeated edges count once), dense or CSR."""
    if not sparse:
        a = np.zeros((n, n))
        a[receivers, senders] = 1.0
        return a
    out = sp.csr_array((np.ones(len(receivers)), (receivers, senders)), shape=(n, n))
    out.sum_duplicates()
    out.data[:] = 1.0
    return out


def directed(n: int, edges: Iterable[Sequence[int]], *, sparse: bool = False) -> np.ndarray | sp.csr_array:
    """Directed graph from a 0-based edge list.

    Parameters
    ----------
    n : int
        Number of agents, ``>= 1``.
    edges : iterable of (int, int)
        Pairs ``(j, i)`` meaning ``j -> i`` (agent ``i`` receives from ``j``).
    sparse : bool, optional
        Return a ``scipy.sparse.csr_array`` instead of a dense array.

    Returns
    -------
    numpy.ndarray or scipy.sparse.csr_array, shape (n, n)
        ``a[i, j] = 1`` for each edge ``(j, i)``, 0 elsewhere.

    Raises
    ------
    ParameterError
        If ``n < 1``, or an edge is not a pair of indices in ``0..n-1``.
    GraphError
        If an edge is a self-loop.
    """
    n = _agents(n, sparse)
    pairs = np.array(_edge_pairs(n, edges), dtype=np.intp).reshape(-1, 2)
    return _zero_one(n, pairs[:, 1], pairs[:, 0], sparse)


def undirected(n: int, edges: Iterable[Sequence[int]], *, sparse: bool = False) -> np.ndarray | sp.csr_array:
    """Undirected graph from a 0-based edge list.

    Parameters
    ----------
    n : int
        Number of agents, ``>= 1``.
    edges : iterable of (int, int)
        Pairs ``(u, v)``: ``u`` and ``v`` receive from each other.
    sparse : bool, optional
        Return a ``scipy.sparse.csr_array`` instead of a dense array.

    Returns
    -------
    numpy.ndarray or scipy.sparse.csr_array, shape (n, n)
        Symmetric 0/1 adjacency matrix.

    Raises
    ------
    ParameterError
        If ``n < 1``, or an edge is not a pair of indices in ``0..n-1``.
    GraphError
        If an edge is a self-loop.
    """
    n = _agents(n, sparse)
    pairs = np.array(_edge_pairs(n, edges), dtype=np.intp).reshape(-1, 2)
    both = np.concatenate([pairs, pairs[:, ::-1]])
    return _zero_one(n, both[:, 1], both[:, 0], sparse)


def chain(n: int, *, sparse: bool = False) -> np.ndarray | sp.csr_array:
    """Directed chain ``0 -> 1 -> ... -> n-1`` (agent ``i`` receives from ``i - 1``).

    Parameters
    ----------
    n : int
        Number of agents, ``>= 1``.
    sparse : bool, optional
        Return a ``scipy.sparse.csr_array`` instead of a dense array (for large ``n``).

    Returns
    -------
    numpy.ndarray or scipy.sparse.csr_array, shape (n, n)
        Adjacency matrix with ones on the first subdiagonal; root 0.

    Raises
    ------
    ParameterError
        If ``n < 1``.
    """
    n = _agents(n, sparse)
    i = np.arange(1, n)
    return _zero_one(n, i, i - 1, sparse)


def ring(
    n: int, directed: bool = True, *, chords: Sequence[int] = (), sparse: bool = False
) -> np.ndarray | sp.csr_array:
    """Ring ``0 -> 1 -> ... -> n-1 -> 0``, optionally with chords.

    Parameters
    ----------
    n : int
        Number of agents, ``>= 2``.
    directed : bool, optional
        One-way ring (agent ``i`` receives from ``i - 1 mod n``, default) or
        two-way (also from ``i + 1 mod n``).
    chords : sequence of int, optional
        Extra offsets ``s`` in ``1..n-1``: agent ``i`` also receives from
        ``i - s mod n`` (and, two-way, from ``i + s mod n``).  Every agent then
        has the same number of in-neighbours, and the graph diameter drops from
        ``n - 1`` to about ``n / s``.
    sparse : bool, optional
        Return a ``scipy.sparse.csr_array`` instead of a dense array (for large
        ``n``: ``O(n)`` memory instead of ``8 n^2`` bytes).

    Returns
    -------
    numpy.ndarray or scipy.sparse.csr_array, shape (n, n)
        0/1 adjacency matrix; strongly connected.

    Raises
    ------
    ParameterError
        If ``n < 2`` or a chord is not an integer in ``1..n-1``.
    """
    n = _agents(n, sparse, minimum=2)
    try:
        items = list(chords)
    except TypeError as exc:
        raise ParameterError(f"chords must be a sequence of offsets in 1..{n - 1}, got {chords!r}") from exc
    offsets = [1] + [positive_int(f"chords[{k}]", s, minimum=1, maximum=n - 1) for k, s in enumerate(items)]
    if not directed:
        offsets += [-s for s in offsets]
    i = np.arange(n)
    receivers = np.tile(i, len(offsets))
    senders = np.concatenate([(i - s) % n for s in offsets])
    return _zero_one(n, receivers, senders, sparse)


def star(n: int, center: int = 0, *, sparse: bool = False) -> np.ndarray | sp.csr_array:
    """Star in which ``center`` broadcasts to every other agent.

    Parameters
    ----------
    n : int
        Number of agents, ``>= 1``.
    center : int, optional
        The broadcasting agent, ``0 <= center < n``.
    sparse : bool, optional
        Return a ``scipy.sparse.csr_array`` instead of a dense array.

    Returns
    -------
    numpy.ndarray or scipy.sparse.csr_array, shape (n, n)
        ``a[i, center] = 1`` for ``i != center``; root ``center``.

    Raises
    ------
    ParameterError
        If ``n < 1`` or ``center`` is out of range.
    """
    n = _agents(n, sparse)
    center = positive_int("center", center, minimum=0, maximum=n - 1)
    i = np.delete(np.arange(n), center)
    return _zero_one(n, i, np.full(i.shape, center), sparse)


def complete(n: int) -> np.ndarray:
    """Complete graph: every agent receives from every other one.

    Parameters
    ----------
    n : int
        Number of agents, ``>= 1``.

    Returns
    -------
    numpy.ndarray, shape (n, n)
        ``ones((n, n)) - eye(n)``.

    Raises
    ------
    ParameterError
        If ``n < 1``.
    """
    n = _agents(n, False)
    return np.ones((n, n)) - np.eye(n)


def thesis_ch3_switching() -> list[np.ndarray]:
    """Switching set ``[G1, G2, G3]`` of thesis chapter 3 (4 agents).

    Stand-in for thesis Fig. 3.1, which is not in the text (SPEC section 5).
    With the thesis's agents 1..4 as indices 0..3:

    - G1: 1 -> 2, 2 -> 3, 3 -> 4 (chain rooted at agent 1);
    - G2: 2 -> 1, 2 -> 3, 2 -> 4 (star rooted at agent 2);
    - G3: 4 -> 3, 3 -> 2, 2 -> 1 (reverse chain rooted at agent 4).

    Each has a directed spanning tree.  The thesis switches G1 -> G2 -> G3 -> G1
    every step: ``periodic(thesis_ch3_switching(), dwell=1)``.

    Returns
    -------
    list of numpy.ndarray, each of shape (4, 4)
        ``[G1, G2, G3]``.
    """
    return [
        directed(4, [(0, 1), (1, 2), (2, 3)]),
        directed(4, [(1, 0), (1, 2), (1, 3)]),
        directed(4, [(3, 2), (2, 1), (1, 0)]),
    ]


def thesis_fig22_followers() -> tuple[np.ndarray, np.ndarray]:
    """Six-follower undirected graph and leader pinning of thesis chapter 2.

    Stand-in for thesis Fig. 2.2, which is not in the text (SPEC section 6):
    undirected edges 1-2, 2-3, 3-4, 4-5, 5-6, 6-1, 2-5 between followers 1..6
    (indices 0..5), and the leader pinned to followers 2 and 5 (indices 1 and 4,
    ``b = 1``), matching the thesis's remark that followers 1, 3, 4 and 6 have no
    direct link with the leader.

    Returns
    -------
    adjacency : numpy.ndarray, shape (6, 6)
        Symmetric 0/1 follower adjacency matrix.
    pinning : numpy.ndarray, shape (6,)
        ``(0, 1, 0, 0, 1, 0)``.
    """
    adjacency = undirected(6, [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0), (1, 4)])
    pinning = np.array([0.0, 1.0, 0.0, 0.0, 1.0, 0.0])
    return adjacency, pinning


def minilab_chain() -> tuple[np.ndarray, np.ndarray]:
    """Hardware topology of thesis chapter 5 (Fig. 5.2): leader 0 -> follower 1 -> follower 2.

    The figure is not in the text; the chain follows SPEC section 6.  Followers
    1 and 2 are indices 0 and 1.

    Returns
    -------
    adjacency : numpy.ndarray, shape (2, 2)
        ``[[0, 0], [1, 0]]``: follower 2 receives from follower 1.
    pinning : numpy.ndarray, shape (2,)
        ``(1, 0)``: only follower 1 receives from the leader.
    """
    return directed(2, [(0, 1)]), np.array([1.0, 0.0])
