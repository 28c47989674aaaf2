"""The issue's headline table, measured side by side on one recorded sequence.

Problem family: 2D double integrator, condensed Delta-u QP with Hp = 10,
Hu = 5 (10 variables, 20 two-sided rows), the QPs of a ``kind="table"``
recording (20 agents x 10 steps of the team benchmark's closed loop after 15 warm-up
steps; 8 x 5 in the quick grid).  Every method replays the QPs in order with
one persistent workspace per agent; each QP's time is the median over
``repeats`` replays.

Two times per method: ``wall`` around the whole call as a caller makes it
(for a backend, ``workspace.solve``: its wrapper included), and ``solver``,
the solver's own timer where it has one (DAQP's and OSQP's ``solve_time``;
for qpsolvers, the ``solve_problem`` call).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import SolverNotFound
from ..registry import lookup, make
from .sets import Recording

NAN = float("nan")


def exact_reference(rec: Recording) -> list[np.ndarray]:
    """Raw ``daqp.solve`` at ``primal_tol = 1e-12`` for every recorded QP."""
    import daqp

    return [np.asarray(daqp.solve(rec.P, rec.q[j], rec.C, rec.u[j], rec.l[j], primal_tol=1e-12)[0])
            for j in range(len(rec))]  # fmt: skip


def time_method(
    rec: Recording,
    make_ws: Callable[[], Any],
    call: Callable[[Any, int], tuple[np.ndarray, float]],
    repeats: int = 3,
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Replay ``rec`` ``repeats`` times with one workspace per agent.

    ``call(ws, j)`` solves QP ``j`` and returns ``(z, solver_seconds)``
    (NaN when the method has no timer of its own).

    Returns
    -------
    wall : numpy.ndarray, shape (K,)
        Per-QP median wall time (s).
    solver : numpy.ndarray, shape (K,)
        Per-QP median solver-internal time (s).
    sols : list of numpy.ndarray
        The last replay's solutions.
    """
    K = len(rec)
    wall, inner = np.zeros((repeats, K)), np.zeros((repeats, K))
    sols: list[np.ndarray] = [np.empty(0)] * K
    for r in range(repeats):
        ws: dict[int, Any] = {}
        for j in range(K):
            i = int(rec.agent[j])
            if i not in ws:
                ws[i] = make_ws()
            t0 = time.perf_counter()
            z, t_in = call(ws[i], j)
            wall[r, j] = time.perf_counter() - t0
            inner[r, j] = t_in
            sols[j] = z
    return np.median(wall, axis=0), np.median(inner, axis=0), sols


def headline(rec: Recording, repeats: int = 3) -> list[dict[str, Any]]:
    """Measure the rows of the issue's table on this machine; return one dict per row.

    Columns: ``median_wall_us``, ``p95_wall_us`` (per call, the method's
    wrapper included), ``median_solver_us`` (the solver's own timer),
    ``max_error`` (``max ||z - z_ref||_inf`` against DAQP at 1e-12), ``note``.
    """
    import daqp
    import osqp
    import scipy.sparse as sp

    P, C = rec.P, rec.C
    ref = exact_reference(rec)
    K = len(rec)
    active = np.mean([bool(np.any(np.abs(C @ ref[j] - rec.u[j]) < 1e-9) or np.any(np.abs(C @ ref[j] - rec.l[j]) < 1e-9))
                      for j in range(K)])  # fmt: skip
    rows: list[dict[str, Any]] = []

    def add(method: str, result: tuple[np.ndarray, np.ndarray, list[np.ndarray]], note: str = "") -> None:
        wall, inner, sols = result
        err = max(float(np.max(np.abs(sols[j] - ref[j]))) if np.all(np.isfinite(sols[j])) else np.inf
                  for j in range(K))  # fmt: skip
        rows.append({"method": method, "median_wall_us": float(np.median(wall) * 1e6),
                     "p95_wall_us": float(np.percentile(wall, 95) * 1e6),
                     "median_solver_us": float(np.median(inner) * 1e6), "max_error": err, "note": note})  # fmt: skip

    Pinv = np.linalg.inv(P)
    add("unconstrained gain, z = -P^-1 q", time_method(rec, lambda: None, lambda ws, j: (-(Pinv @ rec.q[j]), NAN),
                                                        repeats), "exact only when no bound is active")  # fmt: skip

    def daqp_call(ws: list, j: int) -> tuple[np.ndarray, float]:
        if ws[0] is None:
            d = daqp.Model()
            d.setup(P, rec.q[j], C, rec.u[j], rec.l[j])
            d.settings = {"primal_tol": 1e-9}
            ws[0] = d
        else:
            ws[0].update(f=rec.q[j], bupper=rec.u[j], blower=rec.l[j])
        x, _, _, info = ws[0].solve()
        return x, float(info["solve_time"])

    add("DAQP native daqp.Model, update + solve", time_method(rec, lambda: [None], daqp_call, repeats))
    for name in ("qpsolvers:daqp", "qpsolvers:quadprog", "qpsolvers:osqp", "qpsolvers:clarabel", "qpsolvers:highs"):
        if not _installed(name):
            continue
        add(f"{name} (cold; wall includes the conversion)", _backend_times(rec, name, repeats))

    def osqp_native(eps: float, polish: bool) -> Callable[[list, int], tuple[np.ndarray, float]]:
        def call(ws: list, j: int) -> tuple[np.ndarray, float]:
            if ws[0] is None:
                s = osqp.OSQP()
                s.setup(sp.csc_matrix(np.triu(P)), rec.q[j], sp.csc_matrix(C), rec.l[j], rec.u[j],
                        eps_abs=eps, eps_rel=eps, polishing=polish, verbose=False, warm_starting=True)  # fmt: skip
                ws[0] = s
            else:
                ws[0].update(q=rec.q[j], l=rec.l[j], u=rec.u[j])
            res = ws[0].solve(raise_error=False)
            return res.x, float(res.info.solve_time + res.info.polish_time)

        return call

    add("OSQP native, set up once, update + solve, eps 1e-4",
        time_method(rec, lambda: [None], osqp_native(1e-4, False), repeats))  # fmt: skip
    add("OSQP native, eps 1e-5 + polishing", time_method(rec, lambda: [None], osqp_native(1e-5, True), repeats))
    add("'osqp' backend, defaults (eps 1e-5, KKT repair)", _backend_times(rec, "osqp", repeats))
    add("'daqp' backend", _backend_times(rec, "daqp", repeats))
    add("'batched' backend, one agent", _backend_times(rec, "batched", repeats))
    rows.append({"method": "(share of QPs with an active bound)", "median_wall_us": NAN, "p95_wall_us": NAN,
                 "median_solver_us": NAN, "max_error": NAN, "note": f"{active:.0%}"})  # fmt: skip
    return rows


def _installed(name: str) -> bool:
    try:
        lookup(name)
    except SolverNotFound:
        return False
    return True


def _backend_times(rec: Recording, name: str, repeats: int) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    def mk() -> Any:
        ws = make(name)
        ws.setup(rec.P, rec.C)
        return ws

    def call(ws: Any, j: int) -> tuple[np.ndarray, float]:
        sol = ws.solve(rec.q[j], rec.l[j], rec.u[j])
        return sol.z, float(sol.solve_time)

    return time_method(rec, mk, call, repeats)
