"""The quadratic program exchanged between problem construction and solvers.

``min 0.5 z' P z + q' z  subject to  l <= C z <= u``

``P`` and ``C`` are constant for a given MPC; only ``q``, ``l`` and ``u``
change from step to step.  The object can be inspected, checked and saved
without any solver.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg

from .errors import QPError

#: Relative threshold below which an eigenvalue of P counts as non-positive.
PD_TOLERANCE = 1e-12


def check_hessian(P: np.ndarray, name: str = "P") -> np.ndarray:
    """Check that ``P`` is square, finite, symmetric and positive definite.

    Parameters
    ----------
    P : array_like, shape (nz, nz)
        Hessian of the QP.
    name : str
        Parameter name for messages.

    Returns
    -------
    numpy.ndarray
        ``P`` as a float array.

    Raises
    ------
    QPError
        If a check fails; the message reports the smallest eigenvalue when
        ``P`` is not positive definite.
    """
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[0] != P.shape[1]:
        raise QPError(f"{name} must be a square matrix (nz, nz), got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise QPError(f"{name} must be finite")
    scale = max(1.0, float(np.max(np.abs(P)))) if P.size else 1.0
    if not np.allclose(P, P.T, rtol=1e-10, atol=1e-12 * scale):
        raise QPError(f"{name} must be symmetric; max |P - P'| = {np.max(np.abs(P - P.T)):.3e}")
    if P.size:
        lam = float(scipy.linalg.eigvalsh(P, subset_by_index=[0, 0])[0])
        if lam <= PD_TOLERANCE * scale:
            raise QPError(f"{name} must be positive definite; its smallest eigenvalue is {lam:.6e}")
    return P


def check_constraints(C: np.ndarray, nz: int, name: str = "C") -> np.ndarray:
    """Check the constraint matrix shape ``(nc, nz)`` and finiteness."""
    C = np.asarray(C, dtype=float)
    if C.ndim != 2 or C.shape[1] != nz:
        raise QPError(f"{name} must have shape (nc, {nz}), got shape {C.shape}")
    if not np.all(np.isfinite(C)):
        raise QPError(f"{name} must be finite")
    return C


def check_vectors(q: np.ndarray, l: np.ndarray, u: np.ndarray, nz: int, nc: int) -> tuple[np.ndarray, ...]:
    """Check ``q`` (nz,), ``l`` and ``u`` (nc,), finiteness of ``q`` and ``l <= u``.

    ``l`` and ``u`` may hold ``-inf`` / ``+inf`` but not NaN.
    """
    q = np.asarray(q, dtype=float).reshape(-1)
    l = np.asarray(l, dtype=float).reshape(-1)
    u = np.asarray(u, dtype=float).reshape(-1)
    if q.shape != (nz,):
        raise QPError(f"q must have shape ({nz},), got shape {q.shape}")
    if l.shape != (nc,) or u.shape != (nc,):
        raise QPError(f"l and u must have shape ({nc},), got {l.shape} and {u.shape}")
    if not np.all(np.isfinite(q)):
        raise QPError("q must be finite")
    if np.any(np.isnan(l)) or np.any(np.isnan(u)):
        raise QPError("l and u must not contain NaN")
    bad = np.flatnonzero(l > u)
    if bad.size:
        i = int(bad[0])
        raise QPError(f"l must not exceed u: l[{i}] = {l[i]:g} > u[{i}] = {u[i]:g}")
    return q, l, u


@dataclass(frozen=True)
class QP:
    """A convex QP ``min 0.5 z'Pz + q'z  s.t.  l <= Cz <= u``.

    Attributes
    ----------
    P : numpy.ndarray, shape (nz, nz)
        Symmetric positive definite Hessian.
    q : numpy.ndarray, shape (nz,)
        Linear cost.
    C : numpy.ndarray, shape (nc, nz)
        Constraint matrix (``nc`` may be 0).
    l, u : numpy.ndarray, shape (nc,)
        Constraint bounds; ``-inf`` / ``inf`` mean unbounded.
    name : str
        Optional label (used when saving test sets).
    """

    P: np.ndarray
    q: np.ndarray
    C: np.ndarray
    l: np.ndarray
    u: np.ndarray
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        P = check_hessian(self.P)
        C = check_constraints(self.C, P.shape[0])
        q, l, u = check_vectors(self.q, self.l, self.u, P.shape[0], C.shape[0])
        for attr, val in (("P", P), ("C", C), ("q", q), ("l", l), ("u", u)):
            object.__setattr__(self, attr, val)

    @property
    def nz(self) -> int:
        """Number of decision variables."""
        return self.P.shape[0]

    @property
    def nc(self) -> int:
        """Number of constraint rows."""
        return self.C.shape[0]

    @property
    def has_bounds(self) -> bool:
        """Whether any constraint row is finite on at least one side."""
        return bool(np.any(np.isfinite(self.l)) or np.any(np.isfinite(self.u)))

    def objective(self, z: np.ndarray) -> float:
        """Return ``0.5 z'Pz + q'z``."""
        z = np.asarray(z, dtype=float)
        return float(0.5 * z @ self.P @ z + self.q @ z)

    def primal_residual(self, z: np.ndarray) -> float:
        """Return the largest violation of ``l <= Cz <= u`` (0 when feasible)."""
        if self.nc == 0:
            return 0.0
        cz = self.C @ np.asarray(z, dtype=float)
        return float(max(0.0, np.max(self.l - cz), np.max(cz - self.u)))

    def dual_residual(self, z: np.ndarray, y: np.ndarray) -> float:
        """Return ``||P z + q + C' y||_inf`` (OSQP's sign convention for ``y``)."""
        r = self.P @ np.asarray(z, dtype=float) + self.q
        if self.nc:
            r = r + self.C.T @ np.asarray(y, dtype=float)
        return float(np.max(np.abs(r))) if r.size else 0.0

    def duality_gap(self, z: np.ndarray, y: np.ndarray) -> float:
        """Return the absolute duality gap ``|z'Pz + q'z + support term|``.

        With OSQP's convention (``y > 0`` on active upper bounds, ``y < 0`` on
        active lower bounds) the dual objective contains
        ``u' max(y, 0) + l' min(y, 0)``.
        """
        z = np.asarray(z, dtype=float)
        y = np.asarray(y, dtype=float)
        pos, neg = np.maximum(y, 0.0), np.minimum(y, 0.0)
        with np.errstate(invalid="ignore"):
            support = np.where(pos > 0, self.u * pos, 0.0).sum() + np.where(neg < 0, self.l * neg, 0.0).sum()
        return float(abs(z @ self.P @ z + self.q @ z + support))

    def save(self, path: str | Path) -> Path:
        """Save as ``.npz`` in the layout qpbenchmark reads.

        Keys: ``P, q, C, l, u`` plus the equivalent inequality form
        ``G, h`` (``G z <= h``, finite rows only) and empty ``A, b``.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        G, h = self.to_inequalities()
        np.savez(
            path, P=self.P, q=self.q, C=self.C, l=self.l, u=self.u, G=G, h=h,
            A=np.zeros((0, self.nz)), b=np.zeros(0), lb=np.full(self.nz, -np.inf), ub=np.full(self.nz, np.inf),
            name=np.array(self.name),
        )  # fmt: skip
        return path

    @classmethod
    def load(cls, path: str | Path) -> QP:
        """Read a ``.npz`` written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as data:
            name = str(data["name"]) if "name" in data else ""
            return cls(data["P"], data["q"], data["C"], data["l"], data["u"], name=name)

    def to_inequalities(self) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(G, h)`` with ``G z <= h`` equivalent to the finite sides of ``l <= Cz <= u``."""
        up = np.isfinite(self.u)
        lo = np.isfinite(self.l)
        G = np.vstack([self.C[up], -self.C[lo]])
        h = np.concatenate([self.u[up], -self.l[lo]])
        return G, h
