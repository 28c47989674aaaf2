"""Consensus metrics computed from trajectories ``x`` of shape (K, N, n)."""

from __future__ import annotations

import numpy as np


def spread(x: np.ndarray) -> np.ndarray:
    """Return ``max_ij ||x_i(k) - x_j(k)||`` for each k; ``x`` is (K, N, n)."""
    diff = x[:, :, None, :] - x[:, None, :, :]
    return np.linalg.norm(diff, axis=-1).max(axis=(1, 2))


def disagreement(x: np.ndarray) -> np.ndarray:
    """Return ``max_i ||x_i(k) - mean_j x_j(k)||`` for each k."""
    return np.linalg.norm(x - x.mean(axis=1, keepdims=True), axis=-1).max(axis=1)


def tracking_error(x: np.ndarray, leader: np.ndarray) -> np.ndarray:
    """Return ``max_i ||x_i(k) - x_0(k)||`` for each k; ``leader`` is (K, n)."""
    return np.linalg.norm(x - leader[:, None, :], axis=-1).max(axis=1)


def settling_index(signal: np.ndarray, tol: float) -> int | None:
    """Return the first index after which ``signal`` stays ``<= tol``, or ``None`` if it never does."""
    above = np.flatnonzero(np.asarray(signal) > tol)
    if above.size == 0:
        return 0
    k = int(above[-1]) + 1
    return k if k < len(signal) else None
