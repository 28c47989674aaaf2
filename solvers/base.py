"""The backend interface: a persistent per-agent QP workspace.

A backend is set up once with the constant data of a QP family (``P`` and
``C``), then solves one QP per control step from the changing vectors
``q``, ``l``, ``u``, warm-started from the previous step when it can.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

#: Status strings shared by every backend.
SOLVED = "solved"
SOLVED_INACCURATE = "solved_inaccurate"
INFEASIBLE = "infeasible"
MAX_ITER = "max_iter"
FAILED = "failed"
#: An answer whose residuals or estimated forward error failed the check after the solve (not usable).
INACCURATE = "inaccurate"
STATUSES = (SOLVED, SOLVED_INACCURATE, INFEASIBLE, MAX_ITER, FAILED, INACCURATE)


@dataclass(slots=True)
class Solution:
    """Result of one QP solve.

    Attributes
    ----------
    z : numpy.ndarray, shape (nz,)
        Primal solution (NaN-filled when nothing usable was found).
    y : numpy.ndarray, shape (nc,)
        Multipliers of ``l <= Cz <= u`` in OSQP's convention (positive on an
        active upper bound, negative on an active lower bound).
    status : str
        One of :data:`STATUSES`.
    iterations : int
        Solver iterations (active-set changes for active-set solvers).
    solve_time : float
        Seconds spent inside the solver call, as reported by the solver when
        it reports it, otherwise measured around the call.
    found : bool
        Whether ``z`` is a usable solution (``status`` solved and ``z`` finite).
    extras : dict
        Backend-specific data (e.g. OSQP's infeasibility certificate).
    """

    z: np.ndarray
    y: np.ndarray
    status: str
    iterations: int = 0
    solve_time: float = 0.0
    found: bool = False
    extras: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")


_new_solution = object.__new__


def solved_solution(z: np.ndarray, y: np.ndarray, iterations: int, solve_time: float,
                    extras: dict[str, Any]) -> Solution:  # fmt: skip
    """Return ``Solution(z, y, SOLVED, iterations, solve_time, True, extras)``, made without the status check.

    For a backend's hot path: the status is the constant :data:`SOLVED`, so the check of ``__post_init__``
    (a status among :data:`STATUSES`) has nothing to decide.  The caller has checked ``z`` (a usable answer).
    """
    sol = _new_solution(Solution)
    sol.z, sol.y, sol.status, sol.iterations, sol.solve_time, sol.found, sol.extras = (
        z, y, SOLVED, iterations, solve_time, True, extras)  # fmt: skip
    return sol


def failed_solution(nz: int, nc: int, status: str = FAILED, **extras: Any) -> Solution:
    """Return a NaN-filled :class:`Solution` with ``found=False``."""
    return Solution(np.full(nz, np.nan), np.full(nc, np.nan), status, found=False, extras=dict(extras))


def finalize(sol: Solution) -> Solution:
    """Set ``found`` from the status and the finiteness of ``z``; never trust garbage."""
    ok = sol.status in (SOLVED, SOLVED_INACCURATE) and bool(np.all(np.isfinite(sol.z)))
    if sol.status in (SOLVED, SOLVED_INACCURATE) and not ok:
        sol.status = FAILED
        sol.extras.setdefault("reason", "non-finite solution")
    sol.found = ok
    return sol


@runtime_checkable
class QPBackend(Protocol):
    """A persistent QP workspace for one agent.

    ``setup`` is called once per QP family; ``solve`` once per step.
    """

    name: str

    def setup(self, P: np.ndarray, C: np.ndarray) -> None:
        """Store and factorise the constant data ``P`` (nz, nz) and ``C`` (nc, nz)."""
        ...

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, warm: bool = True) -> Solution:
        """Solve for ``q`` (nz,), ``l``, ``u`` (nc,), warm-started from the last solve when ``warm``."""
        ...
