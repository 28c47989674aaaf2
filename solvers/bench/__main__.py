"""``python -m solvers.bench [--quick] [--out DIR] [--save-problems DIR] [--no-fleet]``.

Runs the test-set benchmark (every installed backend x tolerance presets), the
headline table, the wrapper overheads and the fleet benchmark, and writes
``README.md``, CSV files and figures to ``--out`` (default
``docs/benchmarks``; ``docs/benchmarks/quick`` with ``--quick``).  BLAS is
pinned to one thread (re-executing with ``OPENBLAS_NUM_THREADS=1``) so that
every method is measured single-threaded.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from pathlib import Path

_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level prints on fd 1 (OSQP 1.1 prints a polishing note on every unconstrained solve)."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(devnull)
        os.close(saved)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    argv = sys.argv[1:] if argv is None else argv
    if any(os.environ.get(v) is None for v in _THREAD_VARS) and os.environ.get("DMPC_BENCH_NO_REEXEC") is None:
        env = {**os.environ, **{v: "1" for v in _THREAD_VARS}, "DMPC_BENCH_NO_REEXEC": "1"}
        os.execve(sys.executable, [sys.executable, "-m", "solvers.bench", *argv], env)
    ap = argparse.ArgumentParser(prog="python -m solvers.bench", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="small sets, N=100 fleet only (CI, < 1 minute)")
    ap.add_argument("--out", type=Path, default=None, help="report directory")
    ap.add_argument("--save-problems", type=Path, default=None, help="also write every QP as .npz (qpbenchmark layout)")
    ap.add_argument("--no-fleet", action="store_true", help="skip the fleet benchmark")
    ap.add_argument("--solvers", default=None, help="comma-separated backends (default: all installed)")
    args = ap.parse_args(argv)
    out = args.out or Path("docs/benchmarks/quick" if args.quick else "docs/benchmarks")
    t_start = time.perf_counter()
    with _quiet_stdout():
        result = run(args.quick, out, args.save_problems, not args.no_fleet, args.solvers)
    print(f"report written to {result} in {time.perf_counter() - t_start:.1f} s")
    return 0


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def run(quick: bool, out: Path, save_problems: Path | None, fleet: bool, solver_list: str | None) -> Path:
    """Run everything and write the report; return the path of ``README.md``."""
    from . import fleet as fleet_mod
    from . import harness, metrics, report, sets, table

    out.mkdir(parents=True, exist_ok=True)
    env = report.environment()
    solvers_ = solver_list.split(",") if solver_list else harness.default_solvers()
    horizons = sets.QUICK_HORIZONS if quick else sets.HORIZONS
    presets = list(harness.PRESETS)
    rows = []
    n_qps = 0
    set_rows = []
    for name, ts in sets.SETS.items():
        for Hp, Hu in horizons:
            mpc, recs = ts.records(Hp, Hu, quick=quick)
            n_qps += len(recs)
            _log(f"[bench] {name} Hp={Hp} Hu={Hu}: {len(recs)} QPs")
            if save_problems is not None:
                sets.save({(name, Hp, Hu): sets.to_qps(mpc, recs, f"{name}-Hp{Hp}-Hu{Hu}")}, save_problems)
            rows += harness.run_set(mpc, recs, (name, Hp, Hu), solvers_, presets)
            set_rows.append({"set": name, "Hp": Hp, "Hu": Hu, "nz": mpc.nz, "nc": mpc.nc, "qps": len(recs),
                             "description": ts.description})  # fmt: skip
    report.write_csv(out / "data" / "results.csv.gz", rows)
    summary = metrics.summarize(rows)
    report.write_csv(out / "summary.csv", summary)
    _log("[bench] headline table")
    head = table.headline(quick, repeats=1 if quick else 3)
    report.write_csv(out / "headline.csv", head)
    _log("[bench] wrapper overhead")
    over = table.wrapper_overhead(quick, repeats=1 if quick else 3)
    report.write_csv(out / "overhead.csv", over)
    thesis = [] if quick else table.first_move_errors_thesis()
    fleet_rows, peak = [], None
    if fleet:
        configs = (
            [(100, 10, 5)] if quick else [(n, hp, hu) for hp, hu in ((10, 5), (30, 10)) for n in (100, 1000, 10000)]
        )
        for N, Hp, Hu in configs:
            _log(f"[bench] fleet N={N} Hp={Hp} Hu={Hu}")
            steps = 3 if quick else (4 if N >= 10000 else 8)
            fleet_rows.append(fleet_mod.fleet_benchmark(N, Hp, Hu, steps=steps))
        report.write_csv(out / "fleet.csv", fleet_rows)
        if not quick:
            _log("[bench] peak memory at N=10000")
            seq = fleet_mod.record_fleet(10000, 3)
            peak = fleet_mod.peak_memory_batched(seq)
    figs = report.figures(rows, summary, out)
    md = _markdown(env, quick, set_rows, n_qps, summary, rows, head, over, thesis, fleet_rows, peak, figs)
    path = out / "README.md"
    path.write_text(md)
    return path


def _markdown(env, quick, set_rows, n_qps, summary, rows, head, over, thesis, fleet_rows, peak, figs) -> str:
    import numpy as np

    from .report import markdown_table

    L = [f"# Solver benchmark{' (quick mode)' if quick else ''}\n"]
    L.append("Generated by `python -m solvers.bench" + (" --quick" if quick else "") + "`. All timings are "
             "single-threaded (BLAS pinned to one thread), medians over the problems; ratios are measured side by "
             "side in the same run. The machine is shared (2 cores), so absolute numbers are noisy; ratios are "
             "the robust part.\n")  # fmt: skip
    L.append("## Machine and versions\n")
    L.append(markdown_table([{"item": k, "value": v} for k, v in env.items()]))
    L.append("\n## Headline table (the issue's, re-measured)\n")
    L.append("2D double integrator, condensed Delta-u QP, Hp = 10, Hu = 5 (10 variables, 20 two-sided rows), "
             "QPs recorded along the fleet's closed loop; one persistent workspace per agent. `max_error` is "
             "`max ||z - z_ref||_inf` against DAQP at `primal_tol = 1e-12`. qpsolvers rows time the solver call "
             "only (conversions excluded).\n")  # fmt: skip
    L.append(markdown_table(head, ["method", "median_us", "p95_us", "max_error", "note"]))
    if fleet_rows:
        L.append("\n## Fleet benchmark: BatchedQP versus per-agent loops\n")
        L.append("One fleet step = all N agents' QPs. Loops use one native workspace per agent (DAQP model with "
                 "working-set warm start; OSQP object with the backend's default settings, update + warm solve). "
                 "Steps are interleaved method by method; medians over the steps. `*_ms` is wall time, `*_cpu_ms` "
                 "the CPU time of the benchmark process (robust to the other load on this shared machine); the "
                 "targets below are judged on CPU time and the wall-time ratios are given beside them.\n")  # fmt: skip
        cols = ["N", "Hp", "Hu", "batched_ms", "daqp_loop_ms", "osqp_loop_ms", "batched_cpu_ms", "daqp_loop_cpu_ms",
                "osqp_loop_cpu_ms", "cpu_speedup_vs_daqp", "cpu_speedup_vs_osqp", "speedup_vs_daqp",
                "speedup_vs_osqp"]  # fmt: skip
        L.append(markdown_table(fleet_rows, cols))
        L.append("\nExactness and how the batched solver found each agent's answer (last step):\n")
        cols = ["N", "Hp", "Hu", "max_diff_batched_vs_daqp", "max_diff_osqp_vs_daqp", "last_unconstrained",
                "last_warm_hits", "last_enumerated", "last_fallbacks", "last_rounds"]  # fmt: skip
        L.append(markdown_table(fleet_rows, cols))
        if peak is not None:
            L.append(f"\nPeak traced memory (tracemalloc) of building BatchedQP and solving 3 steps at N = 10000 "
                     f"(Hp = 10, Hu = 5): **{peak / 2**20:.1f} MiB**.\n")  # fmt: skip
    L.append("\n## Targets\n")
    L.append(_targets(over, fleet_rows))
    L.append("\n## Wrapper overhead per agent\n")
    L.append("`CondensedMPC.solve(x, u_prev, ref, solver=...)` versus the native solver's update + solve on the "
             "same QP (native gets precomputed q, l, u), interleaved QP by QP. The attribution columns are medians "
             "of the wrapper's parts on one QP.\n")  # fmt: skip
    L.append(markdown_table(over))
    if thesis:
        L.append("\n## OSQP defaults on the thesis scenarios\n")
        L.append("First-move error of the default `osqp` backend against exact DAQP along closed-loop runs "
                 "(Hu = 2, |u| <= 20, |du| <= 5). The requirement is 1e-4.\n")  # fmt: skip
        L.append(markdown_table(thesis))
    L.append("\n## Test sets\n")
    L.append(f"{n_qps} QPs recorded along closed-loop DMPC consensus runs (4 agents, the thesis's switching graphs "
             "G1 -> G2 -> G3). Generators: `solvers/bench/sets.py` (one `TestSet` per family); "
             "`python -m solvers.bench --save-problems DIR` writes them as qpbenchmark-style `.npz`.\n")  # fmt: skip
    L.append(markdown_table(set_rows))
    L.append("\n## Results by tolerance preset\n")
    L.append("Success follows qpbenchmark: found, and primal residual, dual residual and duality gap all below the "
             "preset's absolute tolerance (low 1e-3, mid 1e-6, high 1e-9). `osqp-sparse` returns no condensed "
             "multipliers, so its success uses the primal residual and `error <= sqrt(eps)`. Shifted geometric "
             "mean in microseconds, shift 10, failures counted as 1 s.\n")  # fmt: skip
    cols = ["solver", "problems", "success_rate", "median_solve_us", "p95_solve_us", "median_wall_us", "shgeom_us",
            "median_primal_residual", "median_dual_residual", "median_duality_gap", "median_error", "max_error",
            "max_first_move_error"]  # fmt: skip
    for preset in ("low", "mid", "high"):
        L.append(f"\n### {preset}\n")
        L.append(markdown_table(sorted([s for s in summary if s["preset"] == preset], key=lambda s: s["shgeom_us"]),
                                cols))  # fmt: skip
    L.append("\n## Median solve time by horizon (mid preset, microseconds)\n")
    hps = sorted({r.Hp for r in rows})
    by = []
    for solver in sorted({r.solver for r in rows}):
        d = {"solver": solver}
        for hp in hps:
            v = [r.solve_time for r in rows if r.solver == solver and r.preset == "mid" and r.Hp == hp]
            d[f"Hp={hp}"] = float(np.median(v) * 1e6) if v else float("nan")
        by.append(d)
    L.append(markdown_table(by))
    L.append("\n## Figures\n")
    for f in figs:
        L.append(f"![{f.stem}]({f.name})\n")
    L.append("\n## Known solver limitations seen here\n")
    L.append("- ProxQP 0.8 (through qpsolvers) declares the soft-state QPs of `di-active` primal infeasible, also "
             "when called directly on qpsolvers' `G, h`; they are feasible (DAQP, quadprog, Clarabel agree).\n"
             "- OSQP 1.1 prints \"Polishing not needed - no active set detected\" on stdout on every solve without "
             "an active constraint when polishing is on, even with `verbose=False` (osqp/osqp#785); the `osqp` "
             "backend therefore turns OSQP's polishing off and repairs the answer with its own KKT solve, and the "
             "harness silences fd 1 for the native polishing rows.\n"
             "- OSQP can report a polish as successful that is not (osqp/osqp#790); the `osqp` backend checks "
             "the KKT conditions of OSQP's answers and records the outcome in `extras[\"verified\"]`.\n")  # fmt: skip
    L.append("\nRaw data: `data/results.csv.gz` (one row per solve), `summary.csv`, `headline.csv`, "
             "`overhead.csv`, `fleet.csv`.\n")  # fmt: skip
    return "\n".join(L)


def _targets(over, fleet_rows) -> str:
    lines = []
    for o in over:
        goal = 3.0 if o["solver"] == "daqp" else 1.5
        ratio = o["ratio"]
        verdict = "met" if ratio <= goal else f"missed by {ratio / goal:.2f}x"
        lines.append(f"- `CondensedMPC.solve(..., solver='{o['solver']}')` / native: **{ratio:.2f}x** "
                     f"(target <= {goal}x): {verdict}.")  # fmt: skip
    for f in fleet_rows:
        if f["N"] == 1000 or f["N"] == 10000:
            d, o = f["cpu_speedup_vs_daqp"], f["cpu_speedup_vs_osqp"]
            lines.append(
                f"- Fleet N = {f['N']}, Hp = {f['Hp']}, Hu = {f['Hu']}: BatchedQP {d:.2f}x faster than the DAQP loop "
                f"(target 5x: {'met' if d >= 5 else f'missed by {5 / d:.1f}x'}; wall {f['speedup_vs_daqp']:.2f}x), "
                f"{o:.1f}x faster than the OSQP loop (target 50x: {'met' if o >= 50 else f'missed by {50 / o:.1f}x'}"
                f"; wall {f['speedup_vs_osqp']:.1f}x); max |z - z_DAQP| = "
                f"{f['max_diff_batched_vs_daqp']:.1e} (target 1e-8: "
                f"{'met' if f['max_diff_batched_vs_daqp'] <= 1e-8 else 'missed'})."
            )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
