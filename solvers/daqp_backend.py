"""DAQP backend: a persistent ``daqp.Model``, updated and warm-started from its working set.

DAQP is a dual active-set solver for dense QPs.  It keeps its working set
between solves, so on a slowly changing MPC sequence most steps take one or
two iterations.  The working set of the last solve is exposed as
:attr:`DAQPBackend.active` and a given one can be imposed with
:meth:`DAQPBackend.solve_from` (used by :class:`solvers.batched.BatchedQP`
to warm-start each agent with its own previous active set).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from .base import FAILED, INFEASIBLE, MAX_ITER, SOLVED, Solution, failed_solution, finalize, solved_solution
from .registry import BackendInfo, register
from .settings import check, daqp_schema

#: Default settings of the ``daqp`` backend (DAQP's own defaults except where noted).
DEFAULT_SETTINGS: dict[str, Any] = {
    "primal_tol": 1e-9,  # DAQP default 1e-6; tighter keeps solutions exact to ~1e-9
    "iter_limit": 10000,
}

#: DAQP sense flags used for warm starts: active upper bound, active lower bound.
SENSE_UPPER = 1
SENSE_LOWER = 3

_STATUS = {1: SOLVED, 2: SOLVED, -1: INFEASIBLE, -2: FAILED, -3: FAILED, -4: MAX_ITER, -5: FAILED, -6: FAILED}


def sense_from_duals(y: np.ndarray) -> np.ndarray:
    """Return DAQP's ``sense`` array (int32, (nc,)) encoding the active set of multipliers ``y`` (nc,).

    Positive multipliers mark active upper bounds, negative ones active lower bounds.
    """
    s = np.zeros(y.shape[0], dtype=np.int32)
    s[y > 0] = SENSE_UPPER
    s[y < 0] = SENSE_LOWER
    return s


class DAQPBackend:
    """Persistent DAQP workspace with working-set warm start.

    Parameters
    ----------
    **settings
        DAQP settings overriding :data:`DEFAULT_SETTINGS` (e.g. ``primal_tol``).
    """

    name = "daqp"

    def __init__(self, **settings: Any):
        self.settings = {**DEFAULT_SETTINGS, **check("daqp", settings, daqp_schema())}
        self._model: Any = None
        self._P: np.ndarray | None = None
        self._C: np.ndarray | None = None
        self._cold: np.ndarray | None = None
        self._lam: np.ndarray | None = None

    def setup(self, P: np.ndarray, C: np.ndarray) -> None:
        """Store ``P`` (nz, nz) and ``C`` (nc, nz); the DAQP model is created on the first solve."""
        self._P = np.ascontiguousarray(P, dtype=float)
        self._C = np.ascontiguousarray(C, dtype=float)
        self._cold = np.zeros(self._C.shape[0], dtype=np.int32)
        self._model = None
        self._lam = None

    @property
    def active(self) -> np.ndarray | None:
        """Signed active set of the last successful solve as a DAQP ``sense`` array (nc,), or ``None``."""
        return None if self._lam is None else sense_from_duals(self._lam)

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, warm: bool = True) -> Solution:
        """Update ``q`` (nz,), ``l``, ``u`` (nc,) and solve, from the last working set when ``warm``.

        The warm-started step after the first is the hot path: one ``Model.update`` with the three
        vectors, one ``Model.solve``, and the answer is trusted only on exit flag 1 or 2 with a finite
        ``z`` (DAQP reports flag 1 with a NaN ``z`` for a NaN ``q``), read as ``hypot(*z) < inf`` (NaN or
        infinite exactly when an entry is: ``hypot`` does not overflow); anything else is decided by
        :meth:`solve_from`'s full handling.
        """
        model = self._model
        if model is None or not warm:
            return self.solve_from(q, l, u, None if warm else self._cold)
        start = time.perf_counter()
        try:
            model.update(f=q, bupper=u, blower=l)
            x, _, flag, info = model.solve()
        except Exception as exc:  # a solver that throws is a recorded failure, never a crash
            nc, nz = self._C.shape  # type: ignore[union-attr]
            return failed_solution(nz, nc, FAILED, error=repr(exc))
        wall = time.perf_counter() - start
        if (flag == 1 or flag == 2) and math.hypot(*x.tolist()) < math.inf:  # every entry finite (hypot: no overflow)
            self._lam = y = info["lam"]
            extras = {"daqp_exitflag": flag, "wall_time": wall}
            return solved_solution(x, y, info["iterations"], info["solve_time"], extras)
        return self._unsolved(x, flag, info, wall)

    def solve_from(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, sense: np.ndarray | None) -> Solution:
        """Solve starting from the working set ``sense`` (int32 (nc,), see :func:`sense_from_duals`).

        ``sense=None`` keeps DAQP's working set from the previous solve.
        """
        import daqp

        if self._P is None or self._C is None:
            raise RuntimeError("DAQPBackend.solve called before setup")
        start = time.perf_counter()
        try:
            if self._model is None:
                self._model = daqp.Model()
                flag, _ = self._model.setup(self._P, q, self._C, u, l, sense)
                if flag < 0:
                    nc, nz = self._C.shape
                    return failed_solution(nz, nc, FAILED, daqp_exitflag=int(flag), reason="setup failed")
                self._model.settings = dict(self.settings)
            elif sense is None:
                self._model.update(f=q, bupper=u, blower=l)
            else:
                self._model.update(f=q, bupper=u, blower=l, sense=np.asarray(sense, dtype=np.int32))
            x, _, flag, info = self._model.solve()
        except Exception as exc:  # a solver that throws is a recorded failure, never a crash
            nc, nz = self._C.shape
            return failed_solution(nz, nc, FAILED, error=repr(exc))
        wall = time.perf_counter() - start
        if (flag == 1 or flag == 2) and math.hypot(*x.tolist()) < math.inf:
            self._lam = y = info["lam"]
            return Solution(x, y, SOLVED, info["iterations"], info["solve_time"], True,
                            {"daqp_exitflag": flag, "wall_time": wall})  # fmt: skip
        return self._unsolved(x, flag, info, wall)

    def _unsolved(self, x: np.ndarray, flag: int, info: dict[str, Any], wall: float) -> Solution:
        """Return the result of a solve whose flag is not 1 or 2, or whose ``z`` (nz,) is not finite.

        A solved flag with a finite ``z`` is kept; a non-finite ``z`` is a failure (never a number counted
        as success).
        """
        nc, nz = self._C.shape  # type: ignore[union-attr]
        if (flag == 1 or flag == 2) and bool(np.all(np.isfinite(x))):
            self._lam = y = info["lam"]
            return Solution(x, y, SOLVED, info["iterations"], info["solve_time"], True,
                            {"daqp_exitflag": flag, "wall_time": wall})  # fmt: skip
        self._lam = None
        solved = flag == 1 or flag == 2
        sol = Solution(
            z=np.full(nz, np.nan),
            y=np.full(nc, np.nan),
            status=FAILED if solved else _STATUS.get(int(flag), FAILED),
            iterations=int(info["iterations"]),
            solve_time=float(info["solve_time"]),
            extras={"daqp_exitflag": int(flag), "wall_time": wall},
        )
        if solved:
            sol.extras["reason"] = "non-finite solution"
        return finalize(sol)


register(
    BackendInfo("daqp", DAQPBackend, ("daqp",), "", "DAQP (dual active set), native model, working-set warm start")
)
