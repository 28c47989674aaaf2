r"""Stability limit of the explicit (forward-Euler) observer step of the fixed-time observers (2.7), (2.23), (2.66).

With ``scheme="explicit"`` and a sample period ``T`` each follower updates its estimate by forward Euler,
``xhat_i+ = xhat_i + T (drift + rho Sign(y_i) + sigma sig(y_i)^2)``.  For one component, with the
estimation errors ``e = xhat - x_0`` of all followers, ``H = L + B`` and ``z = H e`` (so ``y = -z``), the
correction alone (no drift, the leader at rest in that component) is

.. code-block:: text

    e+ = e - T g(z),    g(z) = rho sign(z) + sigma sig(z)^2    (componentwise)

and ``||e+||_H^2 = ||e||_H^2 - 2 T g.z + T^2 g'Hg``.  With ``g'Hg >= lambda_min ||g||^2`` each nonzero
``z_i = w`` contributes at least ``T (rho + sigma w^2) (T lambda_min sigma w^2 - 2 w + T lambda_min rho)``,
a quadratic in ``w`` that is positive for every ``w`` exactly when

.. code-block:: text

    T^2 lambda_min(H)^2 rho sigma > 1,     i.e.     T > T_max = 1 / (lambda_min(H) sqrt(rho sigma))

Then every explicit step from every nonzero error *increases* ``||e||_H^2`` by at least
``rho (T^2 lambda_min^2 rho sigma - 1) / (lambda_min sigma) > 0``: the estimate can never settle and is
driven to overflow (the sign term kicks any error to about ``T rho``, the quadratic term then
overshoots).  Such a configuration is refused before the first step (:func:`check_explicit_observer`).

Below ``T_max`` the explicit step can still diverge, from errors beyond the quadratic term's stability
radius (about ``2 / (T sigma lambda_max)``, the scalar ``e+ = e - T sigma e^2``): that depends on the
state, is not predicted, and is recorded when it happens (the estimate stops being finite: the agent's
status ``"diverged"``, a zero input, ``meta["diverged"]``).  The implicit scheme has no such limit.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError

__all__ = ["check_explicit_observer", "explicit_step_limit"]


def explicit_step_limit(h_mat: np.ndarray, rho: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Return ``T_max = 1 / (lambda_min(H) sqrt(rho_k sigma_k))`` per observer component (s).

    Parameters
    ----------
    h_mat : numpy.ndarray, shape (N, N)
        ``H = L + B`` (symmetric positive definite: undirected graph, some follower pinned).
    rho, sigma : numpy.ndarray, shape (d,)
        Sign and quadratic gains of the observer per component (> 0).

    Returns
    -------
    numpy.ndarray, shape (d,)
        Sample periods above which the explicit correction of that component expands every nonzero error.
    """
    lmin = float(np.linalg.eigvalsh(0.5 * (h_mat + h_mat.T))[0])
    return 1.0 / (lmin * np.sqrt(np.asarray(rho, dtype=float) * np.asarray(sigma, dtype=float)))


def check_explicit_observer(
    h_mat: np.ndarray, rho: np.ndarray, sigma: np.ndarray, sample_period: float, name: str = "sample_period"
) -> None:
    """Refuse a sample period at which the explicit observer step diverges from every nonzero error.

    Parameters
    ----------
    h_mat : numpy.ndarray, shape (N, N)
        ``H = L + B`` of the followers' graph and pinning.
    rho, sigma : numpy.ndarray, shape (d,)
        Observer gains per component.
    sample_period : float
        ``T``, seconds.
    name : str
        The parameter's name in the caller's signature (``"sample_period"``, or an agent's ``"T"``).

    Raises
    ------
    ParameterError
        ``sample_period >= T_max`` (:func:`explicit_step_limit`) for some component: names the
        component, ``T_max`` and ``T^2 lambda_min^2 rho sigma``.
    """
    t_max = explicit_step_limit(h_mat, rho, sigma)
    k = int(np.argmin(t_max))
    if sample_period >= t_max[k]:
        lmin = float(np.linalg.eigvalsh(0.5 * (h_mat + h_mat.T))[0])
        prod = sample_period**2 * lmin**2 * float(rho[k]) * float(sigma[k])
        raise ParameterError(
            f"{name} = {sample_period:g} s is too long for the explicit observer step: component {k} has "
            f"T^2 lambda_min(L+B)^2 rho sigma = {prod:.4g} >= 1 (rho = {float(rho[k]):.4g}, sigma = "
            f"{float(sigma[k]):.4g}, lambda_min = {lmin:.4g}), so every forward-Euler step expands every nonzero "
            f"estimation error; use {name} < {t_max[k]:.4g} s, smaller observer gains, or scheme='implicit'"
        )
