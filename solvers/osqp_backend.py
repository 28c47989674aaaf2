"""OSQP backend: set up once, then ``update(q, l, u)`` and warm-started ``solve``.

The default settings are tighter than OSQP's own (``eps_abs = eps_rel = 1e-3``,
no polishing): the condensed MPC QP is dense and ill-conditioned at long
horizons, and OSQP's defaults leave first-move errors of 1e-3..1e-1 there.
With ``eps = 1e-7`` and solution polishing the first move matches an
active-set reference to better than 1e-6 on the thesis scenarios (see
``docs/benchmarks/``).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from .base import FAILED, INFEASIBLE, MAX_ITER, SOLVED, SOLVED_INACCURATE, Solution, failed_solution, finalize
from .registry import BackendInfo, register

#: Default settings of the ``osqp`` backend.
DEFAULT_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-7,
    "eps_rel": 1e-7,
    "eps_prim_inf": 1e-6,
    "eps_dual_inf": 1e-6,
    "max_iter": 20000,
    "polishing": True,
    "polish_refine_iter": 5,
    "warm_starting": True,
    "verbose": False,
}

_STATUS = {
    1: SOLVED,
    2: SOLVED_INACCURATE,
    3: INFEASIBLE,
    4: INFEASIBLE,
    5: FAILED,
    6: FAILED,
    7: MAX_ITER,
    8: MAX_ITER,
}


class OSQPBackend:
    """Persistent OSQP workspace.

    Parameters
    ----------
    **settings
        OSQP settings overriding :data:`DEFAULT_SETTINGS` (e.g. ``eps_abs``).
    """

    name = "osqp"

    def __init__(self, **settings: Any):
        self.settings = {**DEFAULT_SETTINGS, **settings}
        self._solver: Any = None
        self._P: sp.csc_matrix | None = None
        self._C: sp.csc_matrix | None = None

    def setup(self, P: np.ndarray, C: np.ndarray) -> None:
        """Store ``P`` (upper triangle, sparse) and ``C``; OSQP is set up on the first solve."""
        self._P = sp.csc_matrix(np.triu(np.asarray(P, dtype=float)))
        self._C = sp.csc_matrix(np.asarray(C, dtype=float))
        self._solver = None

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, warm: bool = True) -> Solution:
        """Update the vectors of the workspace and solve."""
        import osqp

        if self._P is None or self._C is None:
            raise RuntimeError("OSQPBackend.solve called before setup")
        nz, nc = self._P.shape[0], self._C.shape[0]
        l = np.maximum(np.asarray(l, dtype=float), -osqp.constant("OSQP_INFTY"))
        u = np.minimum(np.asarray(u, dtype=float), osqp.constant("OSQP_INFTY"))
        start = time.perf_counter()
        try:
            if self._solver is None:
                self._solver = osqp.OSQP()
                self._solver.setup(self._P, np.asarray(q, dtype=float), self._C, l, u, **self.settings)
            else:
                self._solver.update(q=np.asarray(q, dtype=float), l=l, u=u)
                if not (warm and self.settings.get("warm_starting", True)):
                    self._solver.warm_start(x=np.zeros(nz), y=np.zeros(nc))
            res = self._solver.solve(raise_error=False)
        except Exception as exc:  # a solver that throws is a recorded failure, never a crash
            return failed_solution(nz, nc, FAILED, error=repr(exc))
        wall = time.perf_counter() - start
        status = _STATUS.get(int(res.info.status_val), FAILED)
        extras: dict[str, Any] = {"osqp_status": res.info.status, "wall_time": wall}
        if status == INFEASIBLE and res.prim_inf_cert is not None:
            extras["certificate"] = np.array(res.prim_inf_cert)
        sol = Solution(
            z=np.array(res.x, dtype=float),
            y=np.array(res.y, dtype=float),
            status=status,
            iterations=int(res.info.iter),
            solve_time=float(res.info.solve_time + res.info.polish_time),
            extras=extras,
        )
        return finalize(sol)


register(BackendInfo("osqp", OSQPBackend, ("osqp",), "", "OSQP (ADMM), native, set up once, warm-started"))
