"""Linear in the team size: time per agent-step and peak memory of the team loop for N up to 10,000.

Each configuration runs planar double integrators (``dmpc.models.double_integrator(0.1, dim=2)``,
position output, Hp = 10, Hu = 5, ``|u| <= 1``, ``|du| <= 0.2``) on a two-way ring with one chord
of offset ``floor(sqrt(N))`` (four in-neighbours per agent, stored sparse) through the per-agent loop
(:func:`dmpc.scheduler.build_team` and :class:`dmpc.scheduler.Scheduler`, what
``dmpc.simulate(..., engine="agents")`` and every runtime process run; the array engine has its own
benchmark, :mod:`dmpc.bench.arrays`), once with per-agent DAQP (``solver="daqp"``) and once with the batched
strategy (``strategy="batched"``; labelled ``"batched"``).  Every run is a process of its own, so its peak
resident memory (``resource.getrusage`` maxrss) is its own.  The ratios between team sizes are measured side by
side in one invocation: the smaller teams run again before, between and after the largest ones
(``--repeats`` rounds, interleaved), so that a burst of load on a shared machine does not fall on
one size only, and each configuration's statistics pool the steps of all its runs.

Reported per configuration: the median over steps of the wall time of one whole step divided by N
(everything in the loop: inboxes, references, solves, plant, commits, messages, recording), the same
for the process's CPU time (``time.process_time``: on a shared machine the wall time also counts the
waits for a core, the CPU time does not), the solver-internal share of the wall time (the backends'
own ``solve_time``), the one-off costs (building the team, assembling the record, the spread and
minimum-distance measures) and the peak memory.

Usage::

    python benchmarks/scaling.py --out results/scaling            # N = 100, 1000, 10000; 100 steps
    python benchmarks/scaling.py --out /tmp/scaling --quick       # N = 10, 40; 5 steps (a smoke test)

Writes ``scaling.csv`` (one row per configuration), ``runs.csv`` (one row per run, rewritten after
every run so that an interrupted invocation keeps the finished runs), ``steps.csv``
(every step's wall, CPU and solver time), ``scaling.json`` (parameters, versions, machine, ratios) and
``scaling.png`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from dmpc import graphs, metrics, models
from dmpc.controllers.mpc import CondensedMPC
from dmpc.scheduler import Scheduler, build_team
from dmpc.strategies import Batched, PerAgent
from dmpc.transports.inprocess import InProcessBus
from solvers.bench.report import environment, write_csv

SIZES = (100, 1000, 10000)
QUICK_SIZES = (10, 40)
SOLVERS = ("daqp", "batched")
STEPS, QUICK_STEPS = 100, 5
HP, HU = 10, 5
#: Targets of the issue: time per agent-step at the largest N within this factor of the smallest N's.
TIME_RATIO_TARGET = 1.5
#: Peak resident memory allowed at the largest N, bytes.
MEMORY_TARGET = 2 * 1024**3
#: Thread counts of the BLAS libraries, set to 1 in the runs unless already set: a large batch must not
#: get more cores than a small one (the per-agent-step ratios would measure the thread pool, not the loop).
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def controller() -> CondensedMPC:
    """Return the agents' shared controller: 2-D double integrator, Hp = 10, Hu = 5, input and rate bounds."""
    return CondensedMPC(models.double_integrator(0.1, dim=2), HP, HU, u_bounds=(-1.0, 1.0), du_bounds=(-0.2, 0.2))


def topology(N: int) -> graphs.Topology:
    """Return the two-way ring with one chord of offset ``floor(sqrt(N))``, as a sparse fixed topology."""
    chord = max(2, math.isqrt(N)) if N > 3 else 1
    return graphs.fixed(graphs.ring(N, directed=False, chords=(chord,), sparse=True))


def initial_states(N: int, seed: int) -> np.ndarray:
    """Return positions uniform in [-2, 10]^2 and zero velocities, shape (N, 4)."""
    x0 = np.zeros((N, 4))
    x0[:, :2] = np.random.default_rng(seed).uniform(-2.0, 10.0, size=(N, 2))
    return x0


def run(N: int, solver: str, steps: int, seed: int = 0, progress: bool = False) -> dict[str, Any]:
    """Run one configuration in this process and measure it.

    Parameters
    ----------
    N : int
        Number of agents.
    solver : {"daqp", "batched"}
        Per-agent DAQP workspaces, or the Batched strategy (one BatchedQP call per step).
    steps : int
        Steps of the loop.
    seed : int
        Seed of the initial positions.
    progress : bool
        Show a per-step progress bar on stderr.

    Returns
    -------
    dict
        ``row`` (the run's summary, one CSV row), ``step_s`` and ``solve_s`` (wall time of every
        step and its solvers' own time, s, lists of length ``steps``), ``y`` (the outputs, shape
        (steps + 1, N, 2), for checks).
    """
    t0 = time.perf_counter()
    team = build_team(controller(), topology(N), initial_states(N, seed),
                      {"solver": None if solver == "batched" else solver})  # fmt: skip
    sched = Scheduler(team, InProcessBus(), strategy=Batched() if solver == "batched" else PerAgent())
    build_s = time.perf_counter() - t0
    step_s, cpu_s = np.empty(steps), np.empty(steps)
    sched.start()
    for k in tqdm(range(steps), desc=f"N={N} {solver}", disable=not progress, leave=False):
        start, cpu = time.perf_counter(), time.process_time()
        sched.step(k)
        step_s[k] = time.perf_counter() - start
        cpu_s[k] = time.process_time() - cpu
    t1 = time.perf_counter()
    arrays = sched.record.arrays()
    record_s = time.perf_counter() - t1
    y = arrays["y"]
    t2 = time.perf_counter()
    spread = metrics.spread(y)
    closest = metrics.min_distance(y)
    metrics_s = time.perf_counter() - t2
    solve_s = np.nansum(arrays["solve_time"], axis=1)
    per_agent = step_s / N
    cpu_per_agent = cpu_s / N
    row = {
        "N": N,
        "solver": solver,
        "steps": steps,
        "us_per_agent_step": float(np.median(per_agent)) * 1e6,
        "us_per_agent_step_p10": float(np.percentile(per_agent, 10)) * 1e6,
        "us_per_agent_step_p90": float(np.percentile(per_agent, 90)) * 1e6,
        "cpu_us_per_agent_step": float(np.median(cpu_per_agent)) * 1e6,
        "solver_share": float(np.median(solve_s / step_s)),
        "build_s": build_s,
        "loop_s": float(step_s.sum()),
        "record_s": record_s,
        "metrics_s": metrics_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "load_1min_end": os.getloadavg()[0],
        "fallback_share": float(np.mean(arrays["fallback"])),
        "spread_first": float(spread[0]),
        "spread_last": float(spread[-1]),
        "min_distance_last": float(closest[-1]),
    }
    return {"row": row, "step_s": step_s.tolist(), "cpu_s": cpu_s.tolist(), "solve_s": solve_s.tolist(), "y": y}


def schedule(sizes: Sequence[int], solvers: Sequence[str], repeats: int) -> list[tuple[int, str]]:
    """Return the order of the runs: rounds of the smaller teams, with the largest team's runs in between.

    With ``k`` configurations of the largest N, the smaller ones run ``max(repeats, k + 1)`` times
    (before, between and after the large runs); each large configuration runs once.
    """
    largest = max(sizes)
    small = [(N, s) for N in sorted(sizes) if N != largest for s in solvers]
    large = [(largest, s) for s in solvers]
    rounds = max(repeats, len(large) + 1) if small else 1
    order: list[tuple[int, str]] = []
    for r in range(rounds):
        order += small
        if r < len(large):
            order.append(large[r])
    return order + large[rounds:]


def summarise(runs: list[dict[str, Any]], per_step: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Pool the runs of each configuration: step statistics over all their steps, one-off costs as medians."""
    out = []
    for N, solver in sorted({(r["N"], r["solver"]) for r in runs}):
        mine = [r for r in runs if (r["N"], r["solver"]) == (N, solver)]
        steps = [s for s in per_step if (s["N"], s["solver"]) == (N, solver)]
        per_agent = np.array([s["wall_s"] for s in steps]) / N * 1e6
        cpu_per_agent = np.array([s["cpu_s"] for s in steps]) / N * 1e6
        share = np.array([s["solver_s"] / s["wall_s"] for s in steps])
        out.append({
            "N": N, "solver": solver, "runs": len(mine), "steps": mine[0]["steps"],
            "us_per_agent_step": float(np.median(per_agent)),
            "us_per_agent_step_p10": float(np.percentile(per_agent, 10)),
            "us_per_agent_step_p90": float(np.percentile(per_agent, 90)),
            "cpu_us_per_agent_step": float(np.median(cpu_per_agent)),
            "run_medians_us": " ".join(f"{r['us_per_agent_step']:.1f}" for r in mine),
            "solver_share": float(np.median(share)),
            **{key: float(np.median([r[key] for r in mine])) for key in ("build_s", "loop_s", "record_s", "metrics_s")},
            "peak_rss_mb": max(r["peak_rss_mb"] for r in mine),
            "fallback_share": float(np.mean([r["fallback_share"] for r in mine])),
        })  # fmt: skip
    return out


def _worker(N: int, solver: str, steps: int, seed: int, progress: bool) -> dict[str, Any]:
    """Run one configuration in a fresh interpreter (its own peak memory) and return its result."""
    cmd = [sys.executable, __file__, "--worker", str(N), solver, str(steps), str(seed)]
    if progress:
        cmd.append("--progress")
    env = {**os.environ, **{name: os.environ.get(name, "1") for name in BLAS_THREADS}}
    done = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True, env=env)
    return json.loads(done.stdout.strip().splitlines()[-1])


def ratios(rows: list[dict[str, Any]], key: str = "us_per_agent_step") -> dict[str, dict[str, float]]:
    """Return, per solver, the time per agent-step (column ``key``) at each N divided by that at the smallest N."""
    out: dict[str, dict[str, float]] = {}
    for solver in sorted({r["solver"] for r in rows}):
        mine = sorted((r for r in rows if r["solver"] == solver), key=lambda r: r["N"])
        out[solver] = {str(r["N"]): r[key] / mine[0][key] for r in mine}
    return out


def figure(rows: list[dict[str, Any]], path: Path) -> Path:
    """Plot time per agent-step (total and solver-internal) and peak memory against N; save to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, mem) = plt.subplots(1, 2, figsize=(10, 4))
    for solver, color in zip(SOLVERS, ("tab:blue", "tab:orange")):
        mine = sorted((r for r in rows if r["solver"] == solver), key=lambda r: r["N"])
        if not mine:
            continue
        n = [r["N"] for r in mine]
        total = np.array([r["us_per_agent_step"] for r in mine])
        ax.plot(n, total, "o-", color=color, label=f"{solver}: whole step")
        ax.plot(n, [r["cpu_us_per_agent_step"] for r in mine], "^:", color=color, label=f"{solver}: CPU time")
        ax.plot(n, total * np.array([r["solver_share"] for r in mine]), "s--", color=color,
                label=f"{solver}: inside the solver")  # fmt: skip
        mem.plot(n, [r["peak_rss_mb"] for r in mine], "o-", color=color, label=solver)
    ax.set(xscale="log", yscale="log", xlabel="agents N", ylabel="time per agent-step (us, median over steps)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    mem.axhline(MEMORY_TARGET / 1024**2, color="gray", ls=":", label="2 GB target")
    mem.set(xscale="log", xlabel="agents N", ylabel="peak resident memory (MB)")
    mem.grid(True, which="both", alpha=0.3)
    mem.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (see the module docstring); return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="output directory (CSV, JSON, figure)")
    parser.add_argument("--quick", action="store_true", help=f"N = {QUICK_SIZES}, {QUICK_STEPS} steps")
    parser.add_argument("--sizes", type=int, nargs="+", help="team sizes (default: 100 1000 10000)")
    parser.add_argument("--solvers", nargs="+", choices=SOLVERS, default=list(SOLVERS))
    parser.add_argument("--steps", type=int, help=f"steps per run (default {STEPS}; {QUICK_STEPS} with --quick)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3, help="rounds of the smaller teams (default 3)")
    parser.add_argument("--progress", action="store_true", help="per-step progress bars of the runs")
    parser.add_argument("--worker", nargs=4, metavar=("N", "SOLVER", "STEPS", "SEED"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        N, solver, steps, seed = args.worker
        result = run(int(N), solver, int(steps), int(seed), progress=args.progress)
        print(json.dumps({key: result[key] for key in ("row", "step_s", "cpu_s", "solve_s")}))
        return 0
    if args.out is None:
        parser.error("--out is required")
    sizes = tuple(args.sizes or (QUICK_SIZES if args.quick else SIZES))
    steps = args.steps or (QUICK_STEPS if args.quick else STEPS)
    runs, per_step = [], []
    bar = tqdm(schedule(sizes, args.solvers, args.repeats), desc="scaling", unit="run")
    for N, solver in bar:
        bar.set_postfix_str(f"N={N} {solver}")
        result = _worker(N, solver, steps, args.seed, args.progress)
        run_id = len(runs)
        runs.append({"run": run_id, **result["row"]})
        columns = zip(result["step_s"], result["cpu_s"], result["solve_s"])
        per_step += [{"run": run_id, "N": N, "solver": solver, "step": k, "wall_s": w, "cpu_s": c, "solver_s": s}
                     for k, (w, c, s) in enumerate(columns)]  # fmt: skip
        args.out.mkdir(parents=True, exist_ok=True)  # the runs so far, in case a long invocation is interrupted
        write_csv(args.out / "runs.csv", runs)
    rows = summarise(runs, per_step)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "scaling.csv", rows)
    write_csv(out / "runs.csv", runs)
    write_csv(out / "steps.csv", per_step)
    largest = [r for r in rows if r["N"] == max(sizes)]
    meta = {
        "benchmark": "benchmarks/scaling.py",
        "parameters": {"sizes": list(sizes), "solvers": list(args.solvers), "steps": steps, "seed": args.seed,
                       "repeats": args.repeats,
                       "blas_threads": {name: os.environ.get(name, "1") for name in BLAS_THREADS},
                       "Hp": HP, "Hu": HU, "model": "double_integrator(0.1, dim=2), position output",
                       "bounds": {"u": [-1.0, 1.0], "du": [-0.2, 0.2]},
                       "topology": "two-way ring with one chord of offset floor(sqrt(N)), sparse, fixed",
                       "x0": "positions U(-2, 10)^2, velocities 0", "quick": bool(args.quick)},
        "environment": environment(),
        "ratios_to_smallest_N": ratios(rows),
        "ratios_to_smallest_N_p10": ratios(rows, "us_per_agent_step_p10"),
        "cpu_ratios_to_smallest_N": ratios(rows, "cpu_us_per_agent_step"),
        "targets": {"time_ratio": TIME_RATIO_TARGET, "peak_memory_bytes": MEMORY_TARGET,
                    "peak_rss_mb_at_largest_N": {r["solver"]: r["peak_rss_mb"] for r in largest}},
        "rows": rows,
    }  # fmt: skip
    (out / "scaling.json").write_text(json.dumps(meta, indent=2) + "\n")
    figure(rows, out / "scaling.png")
    for r in rows:
        print(f"N={r['N']:>6} {r['solver']:>8}: {r['us_per_agent_step']:8.1f} us/agent-step wall, "
              f"{r['cpu_us_per_agent_step']:8.1f} CPU, over {r['runs']} run(s) (solver {r['solver_share']:.1%}), "
              f"peak {r['peak_rss_mb']:.0f} MB")  # fmt: skip
    print(json.dumps(meta["ratios_to_smallest_N"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
