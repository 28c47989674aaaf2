"""The two engines side by side: CPU per agent-step of a team, and a Monte Carlo study as one batch.

**Team.** Planar double integrators (``models.double_integrator(0.1, dim=2)``, position output),
Hp = 10, Hu = 5, ``|u| <= 1``, ``|du| <= 0.2``, a two-way ring with one chord of offset
``floor(sqrt(N))``, a moving leader (``(4 + 2 sin 0.2t, 4 + 2 cos 0.2t)`` m, with preview) pinned to every
10th agent.  The array engine (:class:`dmpc.engine.TeamArrays`, what ``dmpc.simulate`` chooses for this
team: the compiled kernel) and the per-agent loop with DAQP (``engine="agents", solver="daqp"``:
:class:`dmpc.scheduler.Scheduler`) run the same team from the same state; each step is timed whole
(messages, references, vectors, solves, fallback, plant, commit, record), CPU time
(``time.process_time``) and wall time, and divided by N.  Every run is a process of its own (its peak
resident memory is its own), BLAS libraries get one thread, and the engines alternate at every size,
so the ratio at a size is measured side by side.

**Monte Carlo.** ``thesis-ch3-si`` (single integrators, Hp = 6, Hu = 2, switching G1 -> G2 -> G3,
``solver="osqp"`` as the scenario names it: the exact gain, the problem is unconstrained) over ``R``
random initial states (``U(-200, 200)``), 200 steps: one :func:`dmpc.studies.simulate_batch` call
against ``R`` separate :func:`dmpc.simulate` calls (which now run on the array engine themselves) and
against ``R`` calls on the per-agent loop, in rounds (a batch, then a share of each kind of separate
calls), whole calls timed (validation, teams, runs and results).

Usage::

    python -m dmpc.bench.engines --out docs/benchmarks/engines   # the report's measurements (about an hour)
    python -m dmpc.bench.engines --quick --out /tmp/engines        # a smoke test (seconds)

Writes ``team_runs.csv`` (one row per run), ``team_steps.csv`` (every step's times), ``team.csv`` (per
size and engine: medians over steps and runs), ``montecarlo.csv`` (every timed call), ``engines.json``
(parameters, environment, versions, results) and ``engines.png``; then the section of the benchmark
report (:mod:`dmpc.bench.engines_report`).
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
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

SIZES = {"arrays": (10, 30, 100, 300, 1000, 3000, 10000, 30000, 100000),
         "agents": (10, 30, 100, 300, 1000, 3000, 10000)}  # fmt: skip
QUICK_SIZES = {"arrays": (10, 40), "agents": (10, 40)}
ENGINES = ("arrays", "agents")
STEPS, QUICK_STEPS = 30, 6
#: Steps left out of every run's statistics (the kernel's working sets and numba's caches warm up).
WARMUP, QUICK_WARMUP = 5, 1
HP, HU = 10, 5
MC_RUNS, QUICK_MC_RUNS = 1000, 8
MC_STEPS, QUICK_MC_STEPS = 200, 20
MC_ROUNDS = 4
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

__all__ = ["controller", "leader", "main", "montecarlo", "pinning", "team_run", "topology"]


# ----------------------------------------------------------------------------- the team
def controller() -> Any:
    """Return the team's shared controller: 2-D double integrator, Hp = 10, Hu = 5, input and rate bounds."""
    from dmpc import CondensedMPC, models

    return CondensedMPC(models.double_integrator(0.1, dim=2), HP, HU, u_bounds=(-1.0, 1.0), du_bounds=(-0.2, 0.2))


def topology(N: int) -> Any:
    """Return a two-way ring with one chord of offset ``floor(sqrt(N))``, stored sparse."""
    from dmpc import graphs

    chord = max(2, math.isqrt(N)) if N > 3 else 1
    return graphs.fixed(graphs.ring(N, directed=False, chords=(chord,), sparse=True))


def leader(t: float) -> np.ndarray:
    """Return the leader's position (m): a circle of radius 2 around (4, 4), 0.2 rad/s."""
    return np.array([4.0 + 2.0 * np.sin(0.2 * t), 4.0 + 2.0 * np.cos(0.2 * t)])


def pinning(N: int) -> np.ndarray:
    """``b_i = 1`` for every 10th agent (0, 10, 20, ...)."""
    b = np.zeros(N)
    b[::10] = 1.0
    return b


def initial_states(N: int, seed: int) -> np.ndarray:
    """Positions uniform in [-2, 10]^2 m, velocities zero, (N, 4)."""
    x0 = np.zeros((N, 4))
    x0[:, :2] = np.random.default_rng(seed).uniform(-2.0, 10.0, size=(N, 2))
    return x0


def team_run(N: int, engine: str, steps: int, seed: int = 0, progress: bool = False) -> dict[str, Any]:
    """Run the team for ``steps`` steps on one engine in this process; time every step.

    Returns
    -------
    dict
        ``row`` (build, record and result times, peak memory), ``wall_s``, ``cpu_s`` (every step) and
        ``y`` (the outputs (steps + 1, N, 2), for the checks).
    """
    from dmpc.engine import TeamArrays
    from dmpc.options import TeamOptions
    from dmpc.scheduler import Scheduler, finish_run, prepare_run
    from dmpc.scheduler import initial_states as states_of
    from dmpc.strategies import PerAgent
    from dmpc.transports import InProcessBus

    t0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        options = TeamOptions(solver=None if engine == "arrays" else "daqp", leader=leader, pinning=pinning(N),
                              fallback_warning=1.0)  # fmt: skip
        run = prepare_run(controller(), topology(N), initial_states(N, seed), steps, options)
    team = run.team
    x_start = states_of(team)
    if engine == "arrays":
        arrays_engine = TeamArrays([team], [None], steps)
        step = arrays_engine.step
    else:
        bus = InProcessBus(None, N=N)
        sched = Scheduler(team, bus, strategy=PerAgent())
        sched.start()
        step = sched.step
    build_s, build_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    wall, cpu = np.empty(steps), np.empty(steps)
    for k in tqdm(range(steps), desc=f"N={N} {engine}", disable=not progress, leave=False):
        w, c = time.perf_counter(), time.process_time()
        step(k)
        wall[k], cpu[k] = time.perf_counter() - w, time.process_time() - c
    t1, c1 = time.perf_counter(), time.process_time()
    if engine == "arrays":
        record, described = arrays_engine.record.arrays(0), arrays_engine.describe()
    else:
        record, described = sched.record.arrays(), sched.strategy.describe()
    result = finish_run(team, steps, record, options, engine=engine, strategy=described, transport={}, excluded={},
                        x0=x_start, label="", solver=run.solver, channel=None, seed=seed)  # fmt: skip
    result_s, result_cpu_s = time.perf_counter() - t1, time.process_time() - c1
    row = {"N": N, "engine": engine, "steps": steps, "seed": seed, "build_s": build_s, "build_cpu_s": build_cpu_s,
           "result_s": result_s, "result_cpu_s": result_cpu_s,
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
           "load_1min_end": os.getloadavg()[0], "fallback_share": float(np.mean(result.fallback)),
           "spread_last": float(result.spread()[-1])}  # fmt: skip
    return {"row": row, "wall_s": wall.tolist(), "cpu_s": cpu.tolist(), "y": result.y}


def schedule(sizes: dict[str, tuple[int, ...]], repeats: int) -> list[tuple[int, str]]:
    """Return the order of the runs: per size, the engines alternate; fewer repeats for the largest sizes."""
    order = []
    for N in sorted(set(sizes["arrays"]) | set(sizes["agents"])):
        engines = [e for e in ENGINES if N in sizes[e]]
        times = repeats if N <= 3000 else (2 if N <= 10000 else 1)
        for _ in range(max(1, times)):
            order += [(N, e) for e in engines]
    return order


def summarise(runs: list[dict[str, Any]], steps: list[dict[str, Any]], warmup: int) -> list[dict[str, Any]]:
    """Per size and engine: the medians over every step after ``warmup`` of every run (us per agent-step)."""
    out = []
    for N, engine in sorted({(r["N"], r["engine"]) for r in runs}):
        mine = [s for s in steps if (s["N"], s["engine"]) == (N, engine) and s["step"] >= warmup]
        cpu = np.array([s["cpu_s"] for s in mine]) / N * 1e6
        wall = np.array([s["wall_s"] for s in mine]) / N * 1e6
        rs = [r for r in runs if (r["N"], r["engine"]) == (N, engine)]
        out.append({
            "N": N, "engine": engine, "runs": len(rs), "steps_counted": len(mine),
            "cpu_us_per_agent_step": float(np.median(cpu)), "cpu_p10": float(np.percentile(cpu, 10)),
            "cpu_p90": float(np.percentile(cpu, 90)), "wall_us_per_agent_step": float(np.median(wall)),
            "build_s": float(np.median([r["build_s"] for r in rs])),
            "result_s": float(np.median([r["result_s"] for r in rs])),
            "peak_rss_mb": max(r["peak_rss_mb"] for r in rs),
            "run_cpu_medians_us": " ".join(f"{r['cpu_median_us']:.2f}" for r in rs),
        })  # fmt: skip
    return out


# ----------------------------------------------------------------------------- the Monte Carlo study
def montecarlo(R: int, steps: int, rounds: int = MC_ROUNDS, seed: int = 0, progress: bool = False
               ) -> dict[str, Any]:  # fmt: skip
    """Time ``R`` runs of ``thesis-ch3-si`` (Hp = 6) as one batch and as separate calls, in rounds.

    Returns
    -------
    dict
        ``calls`` (every timed call: kind, runs, wall and CPU seconds) and ``max_difference`` (largest
        state difference of the batch against the separate array-engine calls and the per-agent calls).
    """
    import dmpc
    from dmpc import graphs, models, studies

    mpc = dmpc.CondensedMPC(models.single_integrator(0.1), Hp=6, Hu=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        topo = graphs.periodic(graphs.thesis_ch3_switching())
    x0s = np.random.default_rng(seed).uniform(-200.0, 200.0, (R, 4, 1))
    shares = np.array_split(np.arange(R), rounds)
    calls = []
    batch = separate = agents = None
    bar = tqdm(total=rounds * (1 + 2 * (R // rounds + 1)), desc="Monte Carlo", disable=not progress, leave=False)
    sep_x: dict[int, np.ndarray] = {}
    agent_x: dict[int, np.ndarray] = {}
    for share in shares:
        w, c = time.perf_counter(), time.process_time()
        batch = studies.simulate_batch(mpc, topo, x0s, steps, options={"solver": "osqp"}, progress=False)
        calls.append({"kind": "batch", "runs": R, "wall_s": time.perf_counter() - w, "cpu_s": time.process_time() - c})
        bar.update(1)
        for kind, engine, store in (("separate", None, sep_x), ("separate-agents", "agents", agent_x)):
            w, c = time.perf_counter(), time.process_time()
            for r in share.tolist():
                separate = dmpc.simulate(mpc, topo, x0s[r], steps, {"solver": "osqp"}, engine=engine, progress=False)
                store[r] = separate.x
                bar.update(1)
            calls.append({"kind": kind, "runs": int(share.size), "wall_s": time.perf_counter() - w,
                          "cpu_s": time.process_time() - c})  # fmt: skip
    bar.close()
    assert batch is not None
    diff_sep = max(float(np.max(np.abs(batch[r].x - sep_x[r]))) for r in range(R))
    diff_agents = max(float(np.max(np.abs(batch[r].x - agent_x[r]))) for r in range(R))
    del separate, agents
    return {
        "calls": calls,
        "max_difference": {"separate": diff_sep, "separate-agents": diff_agents},
        "engines": {"batch": batch[0].meta["engine"], "runs_per_batch": batch[0].meta["strategy"]["runs"]},
    }


def montecarlo_summary(mc: dict[str, Any], R: int) -> dict[str, Any]:
    """Medians of the batch calls against the sums of the separate calls (R runs each), and their ratios."""
    calls = mc["calls"]
    batch = [c for c in calls if c["kind"] == "batch"]
    out: dict[str, Any] = {"runs": R, "batch_calls": len(batch),
                           "batch_cpu_s": float(np.median([c["cpu_s"] for c in batch])),
                           "batch_wall_s": float(np.median([c["wall_s"] for c in batch]))}  # fmt: skip
    for kind in ("separate", "separate-agents"):
        mine = [c for c in calls if c["kind"] == kind]
        out[f"{kind}_cpu_s"] = float(sum(c["cpu_s"] for c in mine))
        out[f"{kind}_wall_s"] = float(sum(c["wall_s"] for c in mine))
        out[f"{kind}_cpu_ratio"] = out[f"{kind}_cpu_s"] / out["batch_cpu_s"]
        out[f"{kind}_wall_ratio"] = out[f"{kind}_wall_s"] / out["batch_wall_s"]
    out.update({f"max_difference_{k}": v for k, v in mc["max_difference"].items()})
    return out


# ----------------------------------------------------------------------------- processes and the command line
def _env() -> dict[str, str]:
    return {**os.environ, **{name: os.environ.get(name, "1") for name in BLAS_THREADS}}


def _worker(args: list[str]) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "dmpc.bench.engines", "--worker", *args]
    done = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True, env=_env())
    return json.loads(done.stdout.strip().splitlines()[-1])


def _sizes(text: str) -> tuple[int, ...]:
    """Parse ``--sizes``: positive integers, comma-separated."""
    try:
        sizes = tuple(int(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--sizes must be comma-separated integers, got {text!r}") from exc
    if not sizes or min(sizes) < 2:
        raise argparse.ArgumentTypeError(f"--sizes must be integers >= 2, got {text!r}")
    return sizes


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (see the module docstring); return the exit status."""
    from solvers.bench.report import environment, write_csv

    from .engines_report import figure, write_report

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="output directory (CSV, JSON, figure)")
    parser.add_argument("--quick", action="store_true", help="N = 10 and 40, short runs, a small Monte Carlo")
    parser.add_argument("--steps", type=int, help=f"steps per team run (default {STEPS})")
    parser.add_argument("--repeats", type=int, default=3, help="runs per engine at N <= 3000 (default 3)")
    parser.add_argument("--mc-runs", type=int, help=f"runs of the Monte Carlo study (default {MC_RUNS})")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sizes", type=_sizes, help="team sizes N of both engines, comma-separated (e.g. 1000,10000)")
    parser.add_argument(
        "--report",
        type=Path,
        default=None,
        help="benchmark report to update with the section (default: none; docs/benchmarks/README.md)",
    )
    parser.add_argument("--progress", action="store_true", help="progress bars of the runs")
    parser.add_argument("--worker", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        if args.worker[0] == "team":
            N, engine, steps, seed = args.worker[1:]
            res = team_run(int(N), engine, int(steps), int(seed), progress=args.progress)
            res["y"] = np.asarray(res["y"]).tolist() if int(N) <= 200 else None
            print(json.dumps(res))
        else:
            R, steps, seed = (int(v) for v in args.worker[1:])
            print(json.dumps(montecarlo(R, steps, seed=seed, progress=args.progress)))
        return 0
    if args.out is None:
        parser.error("--out is required")
    sizes = QUICK_SIZES if args.quick else SIZES
    if args.sizes:
        sizes = {engine: args.sizes for engine in ENGINES}
    steps = args.steps or (QUICK_STEPS if args.quick else STEPS)
    warmup = QUICK_WARMUP if args.quick else WARMUP
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    runs, per_step, outputs = [], [], {}
    order = schedule(sizes, args.repeats)
    for N, engine in tqdm(order, desc="engines: team runs", unit="run"):
        res = _worker(["team", str(N), engine, str(steps), str(args.seed)])
        run_id = len(runs)
        cpu = np.array(res["cpu_s"])
        runs.append({"run": run_id, **res["row"], "cpu_median_us": float(np.median(cpu[warmup:]) / N * 1e6)})
        per_step += [{"run": run_id, "N": N, "engine": engine, "step": k, "wall_s": w, "cpu_s": c}
                     for k, (w, c) in enumerate(zip(res["wall_s"], res["cpu_s"]))]  # fmt: skip
        if res["y"] is not None:
            outputs.setdefault(N, {})[engine] = np.asarray(res["y"])
        write_csv(out / "team_runs.csv", runs)  # the runs so far, in case a long invocation is interrupted
    rows = summarise(runs, per_step, warmup)
    agree = {str(N): float(np.max(np.abs(y["arrays"] - y["agents"]))) for N, y in outputs.items() if len(y) == 2}
    R = args.mc_runs or (QUICK_MC_RUNS if args.quick else MC_RUNS)
    mc_steps = QUICK_MC_STEPS if args.quick else MC_STEPS
    mc = _worker(["mc", str(R), str(mc_steps), str(args.seed)])
    mc_row = montecarlo_summary(mc, R)
    write_csv(out / "team.csv", rows)
    write_csv(out / "team_runs.csv", runs)
    write_csv(out / "team_steps.csv", per_step)
    write_csv(out / "montecarlo.csv", mc["calls"])
    meta = {
        "benchmark": "dmpc/bench/engines.py",
        "command": " ".join(["python -m dmpc.bench.engines", *(argv if argv is not None else sys.argv[1:])]),
        "parameters": {"sizes": {k: list(v) for k, v in sizes.items()}, "steps": steps, "warmup_steps": warmup,
                       "repeats": args.repeats, "seed": args.seed, "Hp": HP, "Hu": HU,
                       "model": "double_integrator(0.1, dim=2), position output",
                       "bounds": {"u": [-1.0, 1.0], "du": [-0.2, 0.2]},
                       "topology": "two-way ring with one chord of offset floor(sqrt(N)), sparse, fixed",
                       "leader": "(4 + 2 sin 0.2t, 4 + 2 cos 0.2t) m with preview, b_i = 1 for every 10th agent",
                       "x0": "positions U(-2, 10)^2 m, velocities 0",
                       "engines": {"arrays": "dmpc.engine.TeamArrays, compiled kernel (solver=None)",
                                   "agents": "dmpc.scheduler.Scheduler, PerAgent, DAQP per agent"},
                       "montecarlo": {"scenario": "thesis-ch3-si", "Hp": 6, "Hu": 2, "runs": R, "steps": mc_steps,
                                      "rounds": MC_ROUNDS, "x0": "U(-200, 200)", "solver": "osqp (exact gain)"},
                       "blas_threads": {name: os.environ.get(name, "1") for name in BLAS_THREADS},
                       "quick": bool(args.quick)},
        "environment": environment(),
        "team": rows,
        "arrays_vs_agents_max_output_difference": agree,
        "montecarlo": mc_row,
        "montecarlo_engines": mc["engines"],
    }  # fmt: skip
    (out / "engines.json").write_text(json.dumps(meta, indent=2) + "\n")
    figure(rows, out / "engines.png")
    if args.report is not None:
        write_report(out, args.report)
    for r in rows:
        print(f"N={r['N']:>6} {r['engine']:>6}: {r['cpu_us_per_agent_step']:9.2f} us CPU per agent-step "
              f"(p10-p90 {r['cpu_p10']:.2f}-{r['cpu_p90']:.2f}), wall {r['wall_us_per_agent_step']:.2f}, "
              f"peak {r['peak_rss_mb']:.0f} MB")  # fmt: skip
    print(json.dumps(mc_row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
