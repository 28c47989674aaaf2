"""Team measures and the one settling-time rule, used by every result kind and every experiment.

Trajectories are arrays ``z`` of shape (K, N, d): K samples, N agents, d
components (the shared outputs, or chosen state components).

Settling rule (one rule, everywhere): a signal has settled at sample ``k``
when every sample from ``k`` to the end is finite and ``<= tol``.  A NaN or
infinite sample is never within tolerance, so a run that diverges, or whose
record has gaps, never reports a settling time it did not reach.

Team measures take an optional ``alive`` mask (K, N): agents that had left the
team (excluded, dropped out, crashed) are left out of a sample; a non-finite
value of an agent that is alive makes the sample NaN, and so does a sample
where fewer than two agents of a team of two or more are left (no consensus
is reported for a team reduced to one agent by exclusions).

Every measure takes ``O(N d)`` memory per sample and is exact.  The two
pairwise ones scale to many agents: :func:`spread` searches the diameter among
the convex-hull vertices (``O(N log N + h^2)`` per sample for ``h`` hull
vertices: typically a few dozen, at worst ``N``, e.g. agents on a circle) and
:func:`min_distance` uses a k-d tree (``O(N log N)`` per sample).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from .errors import ParameterError, ParameterTypeError

__all__ = [
    "PAIRWISE_MAX_N",
    "disagreement",
    "min_distance",
    "settling_index",
    "settling_time",
    "spread",
    "tracking_error",
]


def _check_tol(tol: float) -> float:
    if isinstance(tol, (str, bytes, bool, np.bool_)):
        raise ParameterTypeError(f"tol must be a positive finite number, got {tol!r}")
    try:
        value = float(tol)
    except (TypeError, ValueError, OverflowError):
        raise ParameterTypeError(f"tol must be a positive finite number, got {tol!r}") from None
    if not np.isfinite(value) or value <= 0:
        raise ParameterError(f"tol must be positive and finite, got {tol}")
    return value


def settling_index(signal: np.ndarray, tol: float) -> int | None:
    """Return the first index from which ``signal`` stays finite and ``<= tol``, or ``None`` if it never does.

    Parameters
    ----------
    signal : numpy.ndarray, shape (K,) or (K, ...)
        Non-negative error measure; extra axes are reduced with ``max`` (NaN propagates).
    tol : float
        Tolerance (> 0), same unit as ``signal``.

    Returns
    -------
    int or None
        ``k`` with ``signal[k:]`` all within tolerance; ``None`` when the last sample is not.
    """
    tol = _check_tol(tol)
    e = np.asarray(signal, dtype=float)
    if e.ndim > 1:
        e = e.reshape(e.shape[0], -1)
        e = np.where(np.isnan(e).any(axis=1), np.nan, e.max(axis=1, initial=-np.inf))
    within = np.isfinite(e) & (e <= tol)
    if e.size == 0 or not within[-1]:
        return None
    bad = np.flatnonzero(~within)
    return 0 if bad.size == 0 else int(bad[-1]) + 1


def settling_time(t: np.ndarray, signal: np.ndarray, tol: float) -> float:
    """Return the time from which ``signal`` stays within ``tol`` (``inf`` if it never does).

    Parameters
    ----------
    t : numpy.ndarray, shape (K,)
        Sample times, seconds.
    signal : numpy.ndarray, shape (K,) or (K, ...)
        Error measure at those times.
    tol : float
        Tolerance (> 0).

    Returns
    -------
    float
        ``t[settling_index(signal, tol)]``, or ``inf``.
    """
    k = settling_index(signal, tol)
    return float("inf") if k is None else float(np.asarray(t, dtype=float)[k])


#: Up to this many agents, :func:`spread` and :func:`min_distance` compare all pairs, vectorised over the samples.
PAIRWISE_MAX_N = 64
#: Entries of the largest temporary array of the brute-force pair search (about 32 MB of float64).
_BLOCK = 1 << 22


def _masked(z: np.ndarray, alive: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(z, alive (K, N), bad (K,))``: bad samples have a non-finite value of an alive agent."""
    z = np.asarray(z, dtype=float)
    K, N = z.shape[:2]
    alive = np.ones((K, N), dtype=bool) if alive is None else np.asarray(alive, dtype=bool)
    if alive.shape != (K, N):
        raise ParameterError(f"alive must have shape ({K}, {N}), got shape {alive.shape}")
    finite = np.isfinite(z).all(axis=2)
    bad = (alive & ~finite).any(axis=1) | ~alive.any(axis=1)
    return z, alive & finite, bad


def spread(z: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
    """Return ``max_ij ||z_i(k) - z_j(k)||`` over the alive agents for each sample.

    Exact (the largest pairwise Euclidean distance, each computed as
    ``||z_j - z_i||``), in ``O(N d)`` memory per sample: for one component it is
    ``max - min``; up to :data:`PAIRWISE_MAX_N` agents the pairs are compared
    agent by agent; above, per sample, the diameter is searched only among the
    points that can attain it (a centre bound, then the vertices of the convex
    hull, :class:`scipy.spatial.ConvexHull`), with an exact fallback for
    degenerate point sets (collinear or flat ones, too few points).

    Parameters
    ----------
    z : numpy.ndarray, shape (K, N, d)
        Trajectories: K samples, N agents, d components.
    alive : numpy.ndarray of bool, shape (K, N), optional
        Agents in the team at each sample (all by default).

    Returns
    -------
    numpy.ndarray, shape (K,)
        The spread; 0 for a team of one agent; NaN where an alive agent's value
        is not finite, or where fewer than two agents of a larger team are alive
        (no team is left to agree: never a consensus).
    """
    z, ok, bad = _masked(z, alive)
    K, N, d = z.shape
    with np.errstate(over="ignore", invalid="ignore"):  # huge values give an infinite spread, which is the answer
        if d == 1:
            out = np.where(ok, z[:, :, 0], -np.inf).max(axis=1) - np.where(ok, z[:, :, 0], np.inf).min(axis=1)
        elif N <= PAIRWISE_MAX_N:
            out = _pairwise(z, ok, largest=True)
        else:
            out = np.array([_diameter(z[k, ok[k]]) if ok[k].sum() >= 2 and not bad[k] else 0.0 for k in range(K)])
    out = np.where(ok.sum(axis=1) < 2, 0.0 if N == 1 else np.nan, out)
    out[bad] = np.nan
    return out


def _pairwise(z: np.ndarray, ok: np.ndarray, largest: bool) -> np.ndarray:
    """Largest (or smallest) ``||z_j - z_i||`` over the pairs ``i < j`` with both ``ok``, per sample (K,).

    ``z`` is (K, M, d), ``ok`` (K, M); a sample without such a pair gives 0 (largest) or ``inf`` (smallest).
    O(K M^2 d) time, O(K M d) memory.
    """
    K, M, _ = z.shape
    fill, pick, reduce = (0.0, np.max, np.fmax) if largest else (np.inf, np.min, np.fmin)
    out = np.full(K, fill)
    for i in range(M - 1):
        dist = np.linalg.norm(z[:, i + 1 :, :] - z[:, i : i + 1, :], axis=2)
        pair = ok[:, i + 1 :] & ok[:, i : i + 1]
        out = reduce(out, pick(np.where(pair, dist, fill), axis=1))
    return out


def _farthest_pair(points: np.ndarray) -> float:
    """Largest ``||p_j - p_i||`` over all pairs of ``points`` (M, d), by blocks of rows: O(M^2 d) time."""
    M, d = points.shape
    rows = max(1, _BLOCK // max(1, M * d))
    best = 0.0
    for start in range(0, M, rows):
        block = points[start : start + rows]
        best = max(best, float(np.linalg.norm(points[None, :, :] - block[:, None, :], axis=2).max()))
    return best


def _diameter(points: np.ndarray) -> float:
    """Largest pairwise distance of ``points`` (M, d), M >= 2, all finite, exactly.

    Candidates are narrowed without ever losing an endpoint of the diameter,
    then compared pairwise in the original coordinates:

    1. components that are exactly constant are dropped for the search (they
       add exactly 0 to every distance); with one varying component the
       diameter joins its minimum and its maximum; the search runs on the
       points scaled by a power of two (exact), so that no square overflows;
    2. centre bound: with ``c`` the centre of the bounding box, ``r_p = ||p - c||``
       and ``R = max r``, every pair satisfies ``||p - q|| <= r_p + R``, so a
       point with ``r_p + R`` below a pair distance already found cannot be an
       endpoint;
    3. convex hull: both endpoints of a diameter are hull vertices.  A
       degenerate set (flat in a rotated frame) makes Qhull fail; the
       candidates of step 2 are then compared pairwise.
    """
    varying = np.flatnonzero(np.ptp(points, axis=0) > 0)
    if varying.size == 0:
        return 0.0
    if varying.size == 1:
        c = points[:, varying[0]]
        return float(np.linalg.norm(points[np.argmax(c)] - points[np.argmin(c)]))
    search = _unit_scaled(points[:, varying])
    centre = (search.max(axis=0) + search.min(axis=0)) / 2
    r = np.linalg.norm(search - centre, axis=1)
    far = int(np.argmax(r))
    found = float(np.linalg.norm(search - search[far], axis=1).max())
    keep = np.flatnonzero(r + r[far] >= found * (1 - 1e-12))
    if keep.size > PAIRWISE_MAX_N and keep.size > varying.size + 1:
        try:
            keep = keep[ConvexHull(search[keep]).vertices]
        except QhullError:
            pass  # flat or otherwise degenerate: compare the candidates pairwise
    return _farthest_pair(points[keep])


def disagreement(z: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
    """Return ``max_i ||z_i(k) - mean_j z_j(k)||`` over the alive agents for each sample (K,).

    As :func:`spread`: NaN where fewer than two agents of a team of two or more are alive.
    """
    z, ok, bad = _masked(z, alive)
    w = ok[:, :, None]
    mean = np.where(w, z, 0.0).sum(axis=1, keepdims=True) / np.maximum(ok.sum(axis=1), 1)[:, None, None]
    out = np.where(ok, np.linalg.norm(np.where(w, z - mean, 0.0), axis=-1), 0.0).max(axis=1)
    out[bad | ((ok.sum(axis=1) < 2) & (z.shape[1] > 1))] = np.nan
    return out


def tracking_error(z: np.ndarray, leader: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
    """Return ``max_i ||z_i(k) - z_0(k)||`` over the alive agents for each sample (K,); ``leader`` is (K, d)."""
    z, ok, bad = _masked(z, alive)
    err = np.linalg.norm(np.where(ok[:, :, None], z - np.asarray(leader, dtype=float)[:, None, :], 0.0), axis=-1)
    out = err.max(axis=1)
    out[bad | ~np.isfinite(np.asarray(leader, dtype=float)).all(axis=1)] = np.nan
    return out


def min_distance(z: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
    """Return the smallest distance between two alive agents, ``min_{i<j} ||z_i(k) - z_j(k)||``, per sample.

    Exact: up to :data:`PAIRWISE_MAX_N` agents all pairs are compared;
    above, per sample, a k-d tree (:class:`scipy.spatial.cKDTree`) finds every
    pair within the nearest-neighbour distance, and those pairs' distances are
    computed as in the pairwise definition.  O(N d) memory per sample.

    Parameters
    ----------
    z : numpy.ndarray, shape (K, N, d)
        Trajectories: K samples, N agents, d components.
    alive : numpy.ndarray of bool, shape (K, N), optional
        Agents in the team at each sample (all by default).

    Returns
    -------
    numpy.ndarray, shape (K,)
        The smallest distance; ``inf`` with fewer than two alive agents, NaN
        where an alive agent's value is not finite or nobody is alive.
    """
    z, ok, bad = _masked(z, alive)
    K, N, _ = z.shape
    with np.errstate(over="ignore", invalid="ignore"):
        if N <= PAIRWISE_MAX_N:
            out = _pairwise(z, ok, largest=False)
        else:
            out = np.array([_closest(z[k, ok[k]]) if ok[k].sum() >= 2 and not bad[k] else np.inf for k in range(K)])
    out[bad] = np.nan
    return out


def _closest(points: np.ndarray) -> float:
    """Smallest pairwise distance of ``points`` (M, d), M >= 2, all finite, exactly (k-d tree)."""
    scaled = _unit_scaled(points)
    tree = cKDTree(scaled)
    nearest = float(tree.query(scaled, k=2)[0][:, 1].min())
    if nearest == 0.0:
        return 0.0  # coincident points
    # Every pair within the tree's nearest distance (plus rounding), measured as the pairwise definition does.
    pairs = tree.query_pairs(nearest * (1 + 1e-9), output_type="ndarray")
    return float(np.linalg.norm(points[pairs[:, 1]] - points[pairs[:, 0]], axis=1).min())


def _unit_scaled(points: np.ndarray) -> np.ndarray:
    """``points`` times the power of two that brings the largest magnitude into [0.5, 1) (an exact scaling)."""
    top = float(np.abs(points).max())
    return np.ldexp(points, -np.frexp(top)[1]) if top > 0 else points
