"""Validation of MPC weighting matrices."""

from __future__ import annotations

import numpy as np

from ...errors import DimensionError, ParameterError
from ...validation import MAX_MAGNITUDE, numbers


def weight_matrix(name: str, value: object, size: int, *, definite: bool) -> np.ndarray:
    """Return a symmetric weight matrix of shape ``(size, size)``.

    Parameters
    ----------
    name : str
        Parameter name for messages (``"Q"``, ``"R"``...).
    value : None, scalar, array_like (size,) or (size, size)
        ``None`` gives the identity; a scalar ``w`` gives ``w I``; a vector
        gives a diagonal matrix.
    size : int
        Dimension.
    definite : bool
        Require positive definiteness (otherwise semi-definiteness).

    Raises
    ------
    DimensionError
        Wrong shape.
    ParameterError
        Non-finite, non-symmetric or not (semi-)definite.
    """
    if value is None:
        return np.eye(size)
    W = numbers(name, value, f"() or ({size},) or ({size}, {size})")
    if W.ndim == 0:
        W = float(W) * np.eye(size)
    elif W.ndim == 1:
        if W.shape != (size,):
            raise DimensionError(f"{name} must be a scalar, ({size},) or ({size}, {size}), got shape {W.shape}")
        W = np.diag(W)
    if W.shape != (size, size):
        raise DimensionError(f"{name} must be a scalar, ({size},) or ({size}, {size}), got shape {W.shape}")
    if not np.all(np.isfinite(W)):
        raise ParameterError(f"{name} must be finite")
    if np.abs(W).max(initial=0.0) > MAX_MAGNITUDE:
        raise ParameterError(f"{name} has entries beyond {MAX_MAGNITUDE:g}: the QP built from it would overflow")
    if not np.allclose(W, W.T, atol=1e-12 * max(1.0, np.abs(W).max())):
        raise ParameterError(f"{name} must be symmetric")
    lam = float(np.linalg.eigvalsh(W)[0]) if size else 1.0
    if (definite and lam <= 0) or (not definite and lam < -1e-12 * max(1.0, np.abs(W).max())):
        kind = "positive definite" if definite else "positive semi-definite"
        raise ParameterError(f"{name} must be {kind}; its smallest eigenvalue is {lam:.3e}")
    return W
