"""Named graphs: standard families and the thesis topologies.

All matrices follow the package convention ``a[i, j] = 1`` iff agent ``i``
receives from agent ``j`` (edge ``j -> i``), with 0-based agent indices.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from ..errors import GraphError, ParameterError
from ..validation import positive_int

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


def directed(n: int, edges: Iterable[Sequence[int]]) -> np.ndarray:
    """Directed graph from a 0-based edge list.

    Parameters
    ----------
    n : int
        Number of agents, ``>= 1``.
    edges : iterable of (int, int)
        Pairs ``(j, i)`` meaning ``j -> i`` (agent ``i`` receives from ``j``).

    Returns
    -------
    numpy.ndarray, shape (n, n)
        ``a[i, j] = 1`` for each edge ``(j, i)``, 0 elsewhere.

    Raises
    ------
    ParameterError
        If ``n < 1``, or an edge is not a pair of indices in ``0..n-1``.
    GraphError
        If an edge is a self-loop.
    """
    n = positive_int("n", n)
    a = np.zeros((n, n))
    for j, i in _edge_pairs(n, edges):
        a[i, j] = 1.0
    return a


def undirected(n: int, edges: Iterable[Sequence[int]]) -> np.ndarray:
    """Undirected graph from a 0-based edge list.

    Parameters
    ----------
    n : int
        Number of agents, ``>= 1``.
    edges : iterable of (int, int)
        Pairs ``(u, v)``: ``u`` and ``v`` receive from each other.

    Returns
    -------
    numpy.ndarray, shape (n, n)
        Symmetric 0/1 adjacency matrix.

    Raises
    ------
    ParameterError
        If ``n < 1``, or an edge is not a pair of indices in ``0..n-1``.
    GraphError
        If an edge is a self-loop.
    """
    a = directed(n, edges)
    return np.maximum(a, a.T)


def chain(n: int) -> np.ndarray:
    """Directed chain ``0 -> 1 -> ... -> n-1`` (agent ``i`` receives from ``i - 1``).

    Parameters
    ----------
    n : int
        Number of agents, ``>= 1``.

    Returns
    -------
    numpy.ndarray, shape (n, n)
        Adjacency matrix with ones on the first subdiagonal; root 0.

    Raises
    ------
    ParameterError
        If ``n < 1``.
    """
    n = positive_int("n", n)
    return np.eye(n, k=-1)


def ring(n: int, directed: bool = True) -> np.ndarray:
    """Ring ``0 -> 1 -> ... -> n-1 -> 0``.

    Parameters
    ----------
    n : int
        Number of agents, ``>= 2``.
    directed : bool, optional
        One-way ring (agent ``i`` receives from ``i - 1 mod n``, default) or
        two-way (also from ``i + 1 mod n``).

    Returns
    -------
    numpy.ndarray, shape (n, n)
        Adjacency matrix; strongly connected.

    Raises
    ------
    ParameterError
        If ``n < 2``.
    """
    n = positive_int("n", n, minimum=2)
    a = np.roll(np.eye(n), 1, axis=0)  # a[i, i - 1 mod n] = 1
    return a if directed else np.maximum(a, a.T)


def star(n: int, center: int = 0) -> np.ndarray:
    """Star in which ``center`` broadcasts to every other agent.

    Parameters
    ----------
    n : int
        Number of agents, ``>= 1``.
    center : int, optional
        The broadcasting agent, ``0 <= center < n``.

    Returns
    -------
    numpy.ndarray, shape (n, n)
        ``a[i, center] = 1`` for ``i != center``; root ``center``.

    Raises
    ------
    ParameterError
        If ``n < 1`` or ``center`` is out of range.
    """
    n = positive_int("n", n)
    center = positive_int("center", center, minimum=0, maximum=n - 1)
    a = np.zeros((n, n))
    a[:, center] = 1.0
    a[center, center] = 0.0
    return a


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
    n = positive_int("n", n)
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
