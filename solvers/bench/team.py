"""Team benchmark: one QP shape, N agents; per-agent loops versus :class:`~solvers.batched.BatchedQP`.

The team is the chapter 3 consensus scenario scaled up (N planar double
integrators with bounds on ``u`` and ``du``, random in-neighbour sets),
recorded by ``dmpc``'s team loop into a ``kind="team"`` recording
(``dmpc.bench.team``).  Every method replays the same recorded steps in
order, so warm starts see the same history.
"""

from __future__ import annotations

import time
import tracemalloc
from typing import Any

import numpy as np

from ..batched import BatchedQP
from .sets import Recording, Stepwise


# ---------------------------------------------------------------- methods
def run_batched(seq: Stepwise) -> tuple[list[float], np.ndarray, dict]:
    """Replay with BatchedQP; return per-step wall times, the last step's z (N, nz) and the stats."""
    bq = BatchedQP(seq.P, seq.C)
    times, sol = [], None
    for q, l, u in zip(seq.q, seq.l, seq.u):
        t0 = time.perf_counter()
        sol = bq.solve(q, l, u)
        times.append(time.perf_counter() - t0)
    return times, sol.z, sol.stats


def peak_memory_batched(seq: Stepwise) -> int:
    """Return the peak traced memory (bytes) of building BatchedQP and solving the steps of ``seq``."""
    tracemalloc.start()
    try:
        run_batched(seq)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return int(peak)


def team_benchmark(rec: Recording, osqp_loop: bool = True) -> dict[str, Any]:
    """Time one step of the team per method, side by side (interleaved step by step), and check the answers.

    The first recorded step primes every method's warm start; the others are
    timed.  Returns medians over the timed steps (ms, wall and process CPU
    time), the speed-up ratios of BatchedQP, and the largest differences to
    the DAQP loop's solutions.
    """
    import daqp
    import osqp
    import scipy.sparse as sp

    from ..osqp_backend import DEFAULT_SETTINGS

    seq = rec.stepwise()
    N, steps, Hp, Hu = seq.N, seq.S, rec.Hp, rec.Hu
    P, C = seq.P, seq.C
    bq = BatchedQP(P, C)
    bq.solve(seq.q[0], seq.l[0], seq.u[0])  # prime the agents' active sets like a running loop
    models = []
    for i in range(N):
        d = daqp.Model()
        d.setup(P, seq.q[0][i], C, seq.u[0][i], seq.l[0][i])
        d.settings = {"primal_tol": 1e-9}
        d.solve()
        models.append(d)
    osqps = []
    if osqp_loop:
        Ps, Cs = sp.csc_matrix(np.triu(P)), sp.csc_matrix(C)
        cfg = {**DEFAULT_SETTINGS}
        for i in range(N):
            s = osqp.OSQP()
            s.setup(Ps, seq.q[0][i], Cs, seq.l[0][i], seq.u[0][i], **cfg)
            s.solve(raise_error=False)
            osqps.append(s)
    tb, td, to, err_b, err_o = [], [], [], 0.0, 0.0
    cb, cd, co = [], [], []  # CPU time of this process: robust to other load on a shared machine
    stats: dict = {}
    nz = P.shape[0]
    wall, cpu = time.perf_counter, time.process_time
    for k in range(1, steps):
        q, l, u = seq.q[k], seq.l[k], seq.u[k]
        c0, t0 = cpu(), wall()
        sol = bq.solve(q, l, u)
        c1, t1 = cpu(), wall()
        Zd = np.empty((N, nz))
        for i, d in enumerate(models):
            d.update(f=q[i], bupper=u[i], blower=l[i])
            Zd[i] = d.solve()[0]
        c2, t2 = cpu(), wall()
        tb.append(t1 - t0)
        td.append(t2 - t1)
        cb.append(c1 - c0)
        cd.append(c2 - c1)
        if osqp_loop:
            Zo = np.empty((N, nz))
            c3, t3 = cpu(), wall()
            for i, s in enumerate(osqps):
                s.update(q=q[i], l=l[i], u=u[i])
                Zo[i] = s.solve(raise_error=False).x
            to.append(wall() - t3)
            co.append(cpu() - c3)
            err_o = max(err_o, float(np.nanmax(np.abs(Zo - Zd))))
        err_b = max(err_b, float(np.max(np.abs(sol.z - Zd))))
        stats = sol.stats

    def med(v: list[float]) -> float:
        return float(np.median(v)) if v else float("nan")

    return {
        "N": N, "Hp": Hp, "Hu": Hu, "steps": steps - 1,
        "batched_ms": med(tb) * 1e3, "daqp_loop_ms": med(td) * 1e3, "osqp_loop_ms": med(to) * 1e3,
        "batched_cpu_ms": med(cb) * 1e3, "daqp_loop_cpu_ms": med(cd) * 1e3, "osqp_loop_cpu_ms": med(co) * 1e3,
        "speedup_vs_daqp": med(td) / med(tb), "speedup_vs_osqp": med(to) / med(tb),
        "cpu_speedup_vs_daqp": med(cd) / med(cb), "cpu_speedup_vs_osqp": med(co) / med(cb),
        "max_diff_batched_vs_daqp": err_b, "max_diff_osqp_vs_daqp": err_o, **{f"last_{k}": v for k, v in stats.items()},
    }  # fmt: skip
