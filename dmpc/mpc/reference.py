"""Consensus references built from received messages (thesis (3.14) and its variants)."""

from __future__ import annotations

import numpy as np


def consensus_reference(
    own: np.ndarray,
    neighbors: np.ndarray,
    weights: np.ndarray | None = None,
    leader: np.ndarray | None = None,
    pinning: float = 0.0,
) -> np.ndarray:
    """Return the reference of one agent.

    ``r_i = (x_i + sum_j a_ij x_j + b_i x_0) / (1 + sum_j a_ij + b_i)``.
    With unit weights and no leader this is the thesis's (3.14),
    ``r_i = (x_i + sum_{j in N_i} x_j) / (|N_i| + 1)``.

    Parameters
    ----------
    own : numpy.ndarray, shape (n,) or (Hp, n)
        The agent's own state, or its predicted states over the horizon.
    neighbors : numpy.ndarray, shape (k, n) or (k, Hp, n)
        States (or predicted state trajectories) received from its ``k`` in-neighbours.
    weights : numpy.ndarray, shape (k,), optional
        ``a_ij``; ones by default.
    leader : numpy.ndarray, shape (n,) or (Hp, n), optional
        The leader's state, or its known future states over the horizon.
    pinning : float
        ``b_i >= 0``; ignored without ``leader``.

    Returns
    -------
    numpy.ndarray, shape (n,) or (Hp, n)
        Constant reference, or one per prediction step when ``own``,
        ``neighbors`` or ``leader`` are trajectories.
    """
    own = np.asarray(own, dtype=float)
    neighbors = np.asarray(neighbors, dtype=float).reshape((-1, *own.shape))
    w = np.ones(neighbors.shape[0]) if weights is None else np.asarray(weights, dtype=float)
    total = own + np.tensordot(w, neighbors, axes=1)
    mass = 1.0 + float(w.sum())
    if leader is None or pinning <= 0.0:
        return total / mass
    return (total + pinning * np.asarray(leader, dtype=float)) / (mass + pinning)
