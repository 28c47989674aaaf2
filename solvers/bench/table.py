"""The issue's headline table and the per-agent wrapper overheads, measured side by side.

Problem family: 2D double integrator, condensed Delta-u QP with Hp = 10,
Hu = 5 (10 variables, 20 two-sided rows = 40 one-sided), 200 QPs recorded
along the fleet's closed loop (20 agents x 10 steps, after enough steps that
about 40% have active constraints).  Every method replays the 200 QPs in
order with one persistent workspace per agent; each QP's time is the median
over ``repeats`` replays.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..qp import QP
from ..registry import make
from .fleet import FleetSequence, fleet_controller, record_fleet


def table_sequence(quick: bool = False, Hp: int = 10, Hu: int = 5) -> FleetSequence:
    """Return the 200-QP sequence (20 agents x 10 steps; 8 agents x 5 steps when ``quick``)."""
    N, steps = (8, 5) if quick else (20, 10)
    return record_fleet(N, steps, Hp=Hp, Hu=Hu, seed=7, warmup=15)


def _flatten(seq: FleetSequence) -> list[tuple[int, int]]:
    return [(k, i) for k in range(len(seq.q)) for i in range(seq.N)]


def exact_reference(seq: FleetSequence) -> dict[tuple[int, int], np.ndarray]:
    """Raw ``daqp.solve`` at ``primal_tol = 1e-12`` for every (step, agent)."""
    import daqp

    P, C = seq.mpc.P, seq.mpc.C
    return {(k, i): np.asarray(daqp.solve(P, seq.q[k][i], C, seq.u[k][i], seq.l[k][i], primal_tol=1e-12)[0])
            for k, i in _flatten(seq)}  # fmt: skip


def time_method(
    seq: FleetSequence, make_ws: Callable[[], Any], call: Callable[[Any, int, int], np.ndarray], repeats: int = 3
) -> tuple[np.ndarray, dict[tuple[int, int], np.ndarray]]:
    """Replay ``seq`` ``repeats`` times with one workspace per agent; return per-QP median times and solutions."""
    times = np.zeros((repeats, len(seq.q) * seq.N))
    sols: dict[tuple[int, int], np.ndarray] = {}
    for r in range(repeats):
        ws = [make_ws() for _ in range(seq.N)]
        for j, (k, i) in enumerate(_flatten(seq)):
            t0 = time.perf_counter()
            z = call(ws[i], k, i)
            times[r, j] = time.perf_counter() - t0
            sols[(k, i)] = z
    return np.median(times, axis=0), sols


def headline(quick: bool = False, repeats: int = 3) -> list[dict[str, Any]]:
    """Measure the rows of the issue's table on this machine; return one dict per row."""
    import daqp
    import osqp
    import scipy.sparse as sp

    seq = table_sequence(quick)
    mpc = seq.mpc
    P, C = mpc.P, mpc.C
    ref = exact_reference(seq)
    keys = _flatten(seq)
    active = np.mean([bool(np.any(np.abs(C @ ref[k] - seq.u[k[0]][k[1]]) < 1e-9)
                           or np.any(np.abs(C @ ref[k] - seq.l[k[0]][k[1]]) < 1e-9)) for k in keys])  # fmt: skip
    rows: list[dict[str, Any]] = []

    def add(method: str, times: np.ndarray, sols: dict, note: str = "") -> None:
        err = max(float(np.max(np.abs(sols[k] - ref[k]))) if np.all(np.isfinite(sols[k])) else np.inf for k in keys)
        rows.append({"method": method, "median_us": float(np.median(times) * 1e6),
                     "p95_us": float(np.percentile(times, 95) * 1e6), "max_error": err, "note": note})  # fmt: skip

    Pinv = np.linalg.inv(P)
    add("unconstrained gain, z = -P^-1 q", *time_method(seq, lambda: None, lambda ws, k, i: -(Pinv @ seq.q[k][i]),
                                                         repeats), "exact only when no bound is active")  # fmt: skip

    def daqp_ws():
        return [None]

    def daqp_call(ws, k, i):
        if ws[0] is None:
            d = daqp.Model()
            d.setup(P, seq.q[k][i], C, seq.u[k][i], seq.l[k][i])
            d.settings = {"primal_tol": 1e-9}
            ws[0] = d
        else:
            ws[0].update(f=seq.q[k][i], bupper=seq.u[k][i], blower=seq.l[k][i])
        return ws[0].solve()[0]

    add("DAQP native daqp.Model, update + solve", *time_method(seq, daqp_ws, daqp_call, repeats))
    for name in ("qpsolvers:daqp", "qpsolvers:quadprog", "qpsolvers:osqp", "qpsolvers:clarabel", "qpsolvers:highs"):
        add(f"{name} (cold, solver call only)", *_backend_times(seq, name, repeats, in_solver=True))

    def osqp_native(eps: float, polish: bool):
        def mk():
            return [None]

        def call(ws, k, i):
            if ws[0] is None:
                s = osqp.OSQP()
                s.setup(sp.csc_matrix(np.triu(P)), seq.q[k][i], sp.csc_matrix(C), seq.l[k][i], seq.u[k][i],
                        eps_abs=eps, eps_rel=eps, polishing=polish, verbose=False, warm_starting=True)  # fmt: skip
                ws[0] = s
            else:
                ws[0].update(q=seq.q[k][i], l=seq.l[k][i], u=seq.u[k][i])
            return ws[0].solve(raise_error=False).x

        return mk, call

    add("OSQP native, set up once, update + solve, eps 1e-4", *time_method(seq, *osqp_native(1e-4, False), repeats))
    add("OSQP native, eps 1e-5 + polishing", *time_method(seq, *osqp_native(1e-5, True), repeats))
    add("'osqp' backend, defaults (eps 1e-5, polish, KKT check)", *_backend_times(seq, "osqp", repeats))
    add("'daqp' backend", *_backend_times(seq, "daqp", repeats))
    add("'batched' backend, one agent", *_backend_times(seq, "batched", repeats))
    rows.append({"method": "(share of QPs with an active bound)", "median_us": float("nan"), "p95_us": float("nan"),
                 "max_error": float("nan"), "note": f"{active:.0%}"})  # fmt: skip
    return rows


def _backend_times(seq: FleetSequence, name: str, repeats: int, in_solver: bool = False):
    P, C = seq.mpc.P, seq.mpc.C
    holder: dict[str, float] = {}

    def mk():
        ws = make(name)
        ws.setup(P, C)
        return ws

    def call(ws, k, i):
        sol = ws.solve(seq.q[k][i], seq.l[k][i], seq.u[k][i])
        holder["t"] = sol.solve_time
        return sol.z

    if not in_solver:
        return time_method(seq, mk, call, repeats)
    times = np.zeros((repeats, len(seq.q) * seq.N))
    sols = {}
    for r in range(repeats):
        ws = [mk() for _ in range(seq.N)]
        for j, (k, i) in enumerate(_flatten(seq)):
            sols[(k, i)] = call(ws[i], k, i)
            times[r, j] = holder["t"]
    return np.median(times, axis=0), sols


def wrapper_overhead(quick: bool = False, repeats: int = 3) -> list[dict[str, Any]]:
    """``CondensedMPC.solve(x, u_prev, ref, solver=...)`` versus the native solver on the same QPs, interleaved.

    Returns one dict per solver with the median times and their ratio.  The
    native call gets precomputed ``q, l, u``; the wrapper builds them from
    ``(x, u_prev, ref)``, validates, solves and packs the plan.
    """
    import daqp
    import osqp
    import scipy.sparse as sp

    from ..osqp_backend import DEFAULT_SETTINGS

    seq = table_sequence(quick)
    P, C = seq.mpc.P, seq.mpc.C
    out = []
    for solver in ("daqp", "osqp"):
        ctrls = [fleet_controller(seq.mpc.Hp, seq.mpc.Hu) for _ in range(seq.N)]
        natives: list[Any] = [None] * seq.N
        t_wrap, t_nat = [], []
        for _ in range(repeats):
            ctrls = [fleet_controller(seq.mpc.Hp, seq.mpc.Hu) for _ in range(seq.N)]
            natives = [None] * seq.N
            for k, i in _flatten(seq):
                q, lo, hi = seq.q[k][i], seq.l[k][i], seq.u[k][i]
                t0 = time.perf_counter()
                if solver == "daqp":
                    if natives[i] is None:
                        natives[i] = daqp.Model()
                        natives[i].setup(P, q, C, hi, lo)
                        natives[i].settings = {"primal_tol": 1e-9}
                    else:
                        natives[i].update(f=q, bupper=hi, blower=lo)
                    natives[i].solve()
                else:
                    if natives[i] is None:
                        natives[i] = osqp.OSQP()
                        natives[i].setup(sp.csc_matrix(np.triu(P)), q, sp.csc_matrix(C), lo, hi, **DEFAULT_SETTINGS)
                    else:
                        natives[i].update(q=q, l=lo, u=hi)
                    natives[i].solve(raise_error=False)
                t1 = time.perf_counter()
                ctrls[i].solve(seq.x[k][i], seq.u_prev[k][i], seq.ref[k][i], solver=solver)
                t2 = time.perf_counter()
                t_nat.append(t1 - t0)
                t_wrap.append(t2 - t1)
        # attribution of the wrapper's time for the report
        c = ctrls[0]
        parts = _attribute(c, seq, solver)
        out.append({"solver": solver, "native_us": float(np.median(t_nat) * 1e6),
                    "wrapper_us": float(np.median(t_wrap) * 1e6),
                    "ratio": float(np.median(t_wrap) / np.median(t_nat)), **parts})  # fmt: skip
    return out


def _attribute(mpc: Any, seq: FleetSequence, solver: str, reps: int = 300) -> dict[str, float]:
    """Median microseconds of the wrapper's parts: input checks, QP vectors, backend solve."""
    ws = mpc.workspace(solver)
    x, up, ref = seq.x[-1][0], seq.u_prev[-1][0], seq.ref[-1][0]

    def clock(f: Callable[[], Any]) -> float:
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts) * 1e6)

    xv, uv, rv = mpc._check_inputs(x, up, ref)
    q, lo, hi = mpc.step_vectors(xv, uv, rv)
    return {
        "check_inputs_us": clock(lambda: mpc._check_inputs(x, up, ref)),
        "vectors_us": clock(lambda: mpc.step_vectors(xv, uv, rv)),
        "backend_solve_us": clock(lambda: ws.backend.solve(q, lo, hi)),
        "solve_vectors_us": clock(lambda: ws.solve_vectors(q, lo, hi)),
    }


def first_move_errors_thesis() -> list[dict[str, Any]]:
    """First-move error of the default ``osqp`` backend versus exact DAQP on the thesis scenarios (Hp 3, 6, 9)."""
    from dmpc import models
    from dmpc.mpc.condensed import CondensedMPC

    from .runs import consensus_run, to_qps
    from .sets import DI_X0, SI_X0

    out = []
    for label, model, x0 in (("single integrator", models.single_integrator(0.1, 1), SI_X0),
                             ("double integrator", models.double_integrator(0.1, 1), DI_X0)):  # fmt: skip
        for Hp in (3, 6, 9):
            mpc = CondensedMPC(model, Hp, 2, u_bounds=(-20.0, 20.0), du_bounds=(-5.0, 5.0))
            qps = to_qps(mpc, consensus_run(mpc, x0, 150), label)
            err = 0.0
            wss: dict[str, Any] = {}
            for qp in qps:
                a = qp.name.split("-a")[-1]
                if a not in wss:
                    wss[a] = make("osqp")
                    wss[a].setup(qp.P, qp.C)
                sol = wss[a].solve(qp.q, qp.l, qp.u)
                ref = _ref(qp)
                err = max(err, float(np.max(np.abs(sol.z[: mpc.m] - ref[: mpc.m]))))
            out.append({"scenario": label, "Hp": Hp, "Hu": 2, "qps": len(qps), "max_first_move_error": err})
    return out


def _ref(qp: QP) -> np.ndarray:
    import daqp

    return np.asarray(daqp.solve(qp.P, qp.q, qp.C, qp.u, qp.l, primal_tol=1e-12)[0])
