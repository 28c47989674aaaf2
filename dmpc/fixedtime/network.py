"""Leader-follower communication network of thesis chapter 2 (Assumption 1).

The followers ``1..N`` exchange information over an undirected, connected graph
with symmetric adjacency ``A``; follower ``i`` receives the leader state iff its
pinning gain ``b_i > 0``.  The protocols need ``L``, ``B = diag(b)``,
``H = L + B`` and the extreme eigenvalues of ``H`` (observer gains (2.9), (2.25)).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import GraphError
from ..graphs import is_connected, is_symmetric, lambda_min_max, laplacian, validate_adjacency, validate_pinning

__all__ = ["LeaderFollowerNetwork"]


class LeaderFollowerNetwork:
    """Undirected follower graph plus leader pinning, checked against Assumption 1.

    Parameters
    ----------
    adjacency : array_like, shape (N, N)
        Symmetric, non-negative follower adjacency, ``a[i, j] > 0`` iff followers
        ``i`` and ``j`` exchange states; zero diagonal.
    pinning : array_like, shape (N,)
        Leader pinning gains ``b_i >= 0``; at least one must be positive.

    Attributes
    ----------
    N : int
        Number of followers.
    A, L, B, H : numpy.ndarray, shape (N, N)
        Adjacency, Laplacian ``diag(A 1) - A``, ``diag(b)`` and ``H = L + B``.
    b : numpy.ndarray, shape (N,)
        Pinning gains.
    lambda_min, lambda_max : float
        Smallest and largest eigenvalues of ``H`` (both positive).

    Raises
    ------
    GraphError
        ``adjacency`` not symmetric, negative, with self-loops or disconnected;
        ``pinning`` all zero.  (``GraphError`` is a ``ValueError``.)
    DimensionError, ParameterError
        Wrong shapes, non-finite or negative entries.
    """

    def __init__(self, adjacency: object, pinning: object) -> None:
        a = validate_adjacency(adjacency, name="adjacency").copy()
        if not is_symmetric(a):
            i, j = (int(v) for v in np.argwhere(~np.isclose(a, a.T, rtol=0.0, atol=1e-12))[0])
            raise GraphError(
                "adjacency must be symmetric (Assumption 1: undirected follower graph), "
                f"got adjacency[{i}, {j}] = {a[i, j]:g} != adjacency[{j}, {i}] = {a[j, i]:g}"
            )
        if not is_connected(a):
            raise GraphError(
                "adjacency must describe a connected follower graph (Assumption 1), got a disconnected graph"
            )
        b = validate_pinning(pinning, a.shape[0], name="pinning").copy()
        if not np.any(b > 0):
            raise GraphError("pinning must have at least one b_i > 0 (Assumption 1: some follower hears the leader)")
        self.A: np.ndarray = a
        self.b: np.ndarray = b
        self.N: int = int(a.shape[0])
        self.L: np.ndarray = laplacian(a)
        self.B: np.ndarray = np.diag(b)
        self.H: np.ndarray = self.L + self.B
        lo, hi = lambda_min_max(a, b)
        self.lambda_min: float = float(lo)
        self.lambda_max: float = float(hi)
        for arr in (self.A, self.b, self.L, self.B, self.H):
            arr.setflags(write=False)

    def disagreement(self, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """Local disagreement ``sum_j a_ij (xhat_j - xhat_i) + b_i (x0 - xhat_i)``.

        Parameters
        ----------
        xhat : numpy.ndarray, shape (N, d)
            Followers' values (one row per follower).
        x0 : numpy.ndarray, shape (d,)
            Leader value.

        Returns
        -------
        numpy.ndarray, shape (N, d)
            ``b x0 - H xhat`` (equal to ``-H (xhat - 1 x0)``).
        """
        return self.b[:, None] * x0[None, :] - self.H @ xhat

    def to_dict(self) -> dict[str, Any]:
        """Return ``{"adjacency": ..., "pinning": ...}`` as nested lists (for metadata)."""
        return {"adjacency": self.A.tolist(), "pinning": self.b.tolist()}

    def __repr__(self) -> str:
        return (
            f"LeaderFollowerNetwork(N={self.N}, pinned={np.flatnonzero(self.b > 0).tolist()}, "
            f"lambda_min={self.lambda_min:.4g}, lambda_max={self.lambda_max:.4g})"
        )
