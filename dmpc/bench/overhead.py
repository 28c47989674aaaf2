"""Cost of the ``CondensedMPC`` wrapper per agent: ``CondensedMPC.solve`` versus the native solver.

Measured on the headline table's recorded sequence (a ``kind="table"``
recording: 2D double integrators, Hp = 10, Hu = 5): for every QP, in order
and interleaved, the native solver's update + solve on the recorded
``(q, l, u)`` and ``CondensedMPC.solve(x, u_prev, ref, solver=...)`` on the
recorded ``(x, u_prev, ref)`` (which builds the same vectors, validates,
solves and packs the plan).  One workspace per agent on both sides.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from solvers.bench.sets import Recording

from ..controllers import build
from ..controllers.mpc import CondensedMPC

__all__ = ["controller_of", "wrapper_overhead"]

#: Ratio targets (wrapper / native) per solver.
TARGETS = {"daqp": 1.5, "osqp": 1.5}


def controller_of(rec: Recording) -> CondensedMPC:
    """Rebuild the recorded controller from ``rec.meta["controller"]`` and check it gives the recorded ``P``, ``C``.

    Raises
    ------
    ValueError
        If the rebuilt controller's QP matrices differ from the recording's.
    """
    mpc = build(rec.meta["controller"])
    if not isinstance(mpc, CondensedMPC) or mpc.P.shape != rec.P.shape or not np.allclose(mpc.P, rec.P) \
            or not np.allclose(mpc.C, rec.C):  # fmt: skip
        raise ValueError(f"recording {rec.name!r}: its controller description does not rebuild its P and C")
    return mpc


def wrapper_overhead(rec: Recording, repeats: int = 3, solvers_: tuple[str, ...] = ("daqp", "osqp")) -> list[dict]:
    """Median wall time of ``CondensedMPC.solve`` and of the native solver on the same QPs, and their ratio.

    Parameters
    ----------
    rec : solvers.bench.sets.Recording
        The recorded sequence (its controller is rebuilt from the metadata).
    repeats : int
        Replays of the sequence (fresh workspaces each time).
    solvers_ : tuple of str
        Backends compared with their native library (``"daqp"``, ``"osqp"``).

    Returns
    -------
    list of dict
        Per solver: ``native_us``, ``wrapper_us``, ``ratio``, ``target`` and the
        medians of the wrapper's parts on one QP (``check_inputs_us``,
        ``vectors_us``, ``backend_solve_us``, ``solve_vectors_us``).
    """
    import daqp
    import osqp
    import scipy.sparse as sp

    from solvers.osqp_backend import DEFAULT_SETTINGS

    P, C = rec.P, rec.C
    order = range(len(rec))
    agents = sorted(set(rec.agent.tolist()))
    out = []
    for solver in solvers_:
        if solver not in ("daqp", "osqp"):
            raise ValueError(f"solvers_ entries must be 'daqp' or 'osqp', got {solver!r}")
        t_wrap, t_nat = [], []
        ctrls: dict[int, CondensedMPC] = {}
        for _ in range(repeats):
            ctrls = {a: controller_of(rec) for a in agents}
            natives: dict[int, Any] = {}
            for j in order:
                i = int(rec.agent[j])
                q, lo, hi = rec.q[j], rec.l[j], rec.u[j]
                t0 = time.perf_counter()
                if solver == "daqp":
                    if i not in natives:
                        natives[i] = daqp.Model()
                        natives[i].setup(P, q, C, hi, lo)
                        natives[i].settings = {"primal_tol": 1e-9}
                    else:
                        natives[i].update(f=q, bupper=hi, blower=lo)
                    natives[i].solve()
                else:
                    if i not in natives:
                        natives[i] = osqp.OSQP()
                        natives[i].setup(sp.csc_matrix(np.triu(P)), q, sp.csc_matrix(C), lo, hi, **DEFAULT_SETTINGS)
                    else:
                        natives[i].update(q=q, l=lo, u=hi)
                    natives[i].solve(raise_error=False)
                t1 = time.perf_counter()
                ctrls[i].solve(rec.x[j], rec.u_prev[j], rec.reference[j], solver=solver)
                t2 = time.perf_counter()
                t_nat.append(t1 - t0)
                t_wrap.append(t2 - t1)
        parts = _attribute(ctrls[agents[0]], rec, solver)
        native, wrapper = float(np.median(t_nat)), float(np.median(t_wrap))
        out.append({"solver": solver, "native_us": native * 1e6, "wrapper_us": wrapper * 1e6,
                    "ratio": wrapper / native, "target": TARGETS[solver], **parts})  # fmt: skip
    return out


def _attribute(mpc: CondensedMPC, rec: Recording, solver: str, reps: int = 300) -> dict[str, float]:
    """Median microseconds of the wrapper's parts on the last QP: input checks, QP vectors, backend solve.

    The hot path checks the inputs and builds the vectors in one step
    (:meth:`~dmpc.controllers.mpc.workspace.MPCWorkspace._fast_vectors`):
    ``vectors_us`` is its matrix-vector product, ``check_inputs_us`` the rest
    of it (shape tests, the copy into the buffer, the finiteness test).
    """
    ws = mpc.workspace(solver)
    x, up, ref = rec.x[-1], rec.u_prev[-1], rec.reference[-1]

    def clock(f: Callable[[], Any]) -> float:
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts) * 1e6)

    vectors = ws._fast_vectors(x, up, ref)
    if vectors is None:
        raise ValueError(f"recording {rec.name!r}: its last inputs do not take the hot path")
    q, lo, hi = vectors
    M, v = ws._fast[np.asarray(ref).ndim][:2]
    front = clock(lambda: ws._fast_vectors(x, up, ref))
    product = clock(lambda: M.dot(v))
    return {
        "check_inputs_us": max(front - product, 0.0),
        "vectors_us": product,
        "backend_solve_us": clock(lambda: ws.backend.solve(q, lo, hi)),
        "solve_vectors_us": clock(lambda: ws.solve_vectors(q, lo, hi)),
    }
