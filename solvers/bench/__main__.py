"""``python -m solvers.bench [--quick] [--sets DIR] [--out DIR] [--save-problems DIR] [--no-team] [--solvers LIST]``.

Reads recorded QPs (``.npz`` files of the layout in :mod:`solvers.bench.sets`)
from ``--sets`` (default: the quick recordings shipped in
``solvers/bench/data/quick``) and runs the test-set benchmark (every
installed backend x tolerance presets), the headline table and the team
benchmark (one QP shape over N agents) on them; writes ``README.md``, CSV files and figures to ``--out``
(default ``results/bench``, ``results/bench/quick`` with ``--quick``).
Nothing here runs a controller or imports ``dmpc``: ``dmpc bench`` records
the sets with the real team loop and calls :func:`run`.  BLAS is pinned to
one thread (re-executing with ``OPENBLAS_NUM_THREADS=1``) so that every
method is measured single-threaded.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

#: What ``--help`` says (plain text; the module docstring is the reference page's).
DESCRIPTION = """\
The QP solver harness over recorded test sets: it runs no controller and never imports dmpc.

Reads recorded QPs (.npz files) from --sets (default: the quick recordings shipped in
solvers/bench/data/quick) and runs the test-set benchmark (every installed backend x
tolerance presets), the headline table and the team benchmark on them; writes README.md,
CSV files and figures to --out. BLAS is pinned to one thread, so that every method is
measured single-threaded.

examples:
  python -m solvers.bench --quick                  # the shipped quick sets, under a minute
  python -m solvers.bench --sets results/bench/sets/full --out results/bench
"""

#: The other of the two benchmark commands, named at the end of ``--help``.
EPILOG = "To record fresh test sets with dmpc's team loop and then run this harness on them: dmpc bench."


@contextlib.contextmanager
def quiet_stdout():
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


def pinned_environment() -> dict[str, str] | None:
    """Return the environment with BLAS pinned to one thread, or ``None`` when it already is (or re-exec is off)."""
    if all(os.environ.get(v) is not None for v in _THREAD_VARS) or os.environ.get("DMPC_BENCH_NO_REEXEC"):
        return None
    return {**os.environ, **{v: "1" for v in _THREAD_VARS}, "DMPC_BENCH_NO_REEXEC": "1"}


def parser(prog: str = "python -m solvers.bench") -> argparse.ArgumentParser:
    """Return the command line's parser (``dmpc bench`` extends it)."""
    ap = argparse.ArgumentParser(prog=prog, description=DESCRIPTION, epilog=EPILOG,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--quick", action="store_true", help="one replay per timing, quick report title (CI, < 1 minute)")
    ap.add_argument("--sets", type=Path, default=None, metavar="DIR",
                    help="directory of recordings (*.npz); default: the quick sets shipped in the package")  # fmt: skip
    ap.add_argument("--out", type=Path, default=None, metavar="DIR",
                    help="report directory (default results/bench, results/bench/quick with --quick)")  # fmt: skip
    ap.add_argument("--save-problems", type=Path, default=None, metavar="DIR",
                    help="also write every test-set QP as its own .npz (qpbenchmark layout)")  # fmt: skip
    ap.add_argument("--no-team", action="store_true", help="skip the team benchmark (one QP shape over N agents)")
    ap.add_argument("--no-fleet", action=_NoFleet, nargs=0, dest="no_team", default=False, help=argparse.SUPPRESS)
    ap.add_argument("--solvers", default=None, help="comma-separated backends (default: all installed)")
    return ap


class _NoFleet(argparse.Action):
    """``--no-fleet``: the former spelling of ``--no-team``, kept for one release with a deprecation note."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:  # type: ignore[no-untyped-def]
        message = "--no-fleet is deprecated: use --no-team (it skips the team benchmark, as --no-fleet did)"
        print(message, file=sys.stderr)
        warnings.warn(message, DeprecationWarning, stacklevel=2)
        setattr(namespace, self.dest, True)


def default_out(quick: bool) -> Path:
    """``results/bench`` (``results/bench/quick`` with ``quick``), relative to the current directory."""
    return Path("results/bench/quick" if quick else "results/bench")


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    argv = sys.argv[1:] if argv is None else argv
    env = pinned_environment()
    if env is not None:
        os.execve(sys.executable, [sys.executable, "-m", "solvers.bench", *argv], env)
    args = parser().parse_args(argv)
    out = args.out or default_out(args.quick)
    t_start = time.perf_counter()
    with quiet_stdout():
        result = run(args.quick, out, args.sets, args.save_problems, not args.no_team, args.solvers)
    print(f"report written to {result} in {time.perf_counter() - t_start:.1f} s")
    return 0


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def run(
    quick: bool,
    out: Path,
    sets: Path | None = None,
    save_problems: Path | None = None,
    team: bool = True,
    solver_list: str | None = None,
    *,
    fleet: bool | None = None,
    command: str | None = None,
    sections: Sequence[tuple[str, str]] = (),
    targets: Sequence[str] = (),
    log: Callable[[str], None] = _log,
) -> Path:
    """Run everything on the recordings of ``sets`` and write the report; return the path of ``README.md``.

    Parameters
    ----------
    quick : bool
        One replay per timing instead of three; the report says "quick mode".
    out : Path
        Report directory.
    sets : Path, optional
        Directory of recordings (default :data:`solvers.bench.sets.QUICK_SETS`).
    save_problems : Path, optional
        Also export every test-set QP in qpbenchmark's layout there.
    team : bool
        Run the team benchmark (one QP shape over N agents, on the ``kind="team"`` recordings).
    solver_list : str, optional
        Comma-separated backends (default: every installed one and ``osqp-sparse``).
    command : str, optional
        The command line named in the report (default ``python -m solvers.bench ...``).
    sections : sequence of (str, str)
        Extra report sections ``(heading, markdown)``, placed after the results
        and before the targets (``dmpc bench`` adds its controller-side measurements).
    targets : sequence of str
        Extra rows of the targets table, ``| goal | measured | verdict |``.
    log : callable
        Progress lines.
    fleet : bool, optional
        Deprecated spelling of ``team`` (a :class:`DeprecationWarning` names it).
    """
    from . import harness, metrics, report, table
    from . import team as team_mod
    from .sets import QUICK_SETS, export_qpbenchmark, load_dir

    if fleet is not None:
        warnings.warn("run(fleet=...) is deprecated: use run(team=...) (the team benchmark, the same switch)",
                      DeprecationWarning, stacklevel=2)  # fmt: skip
        team = fleet
    sets_dir = QUICK_SETS if sets is None else Path(sets)
    out.mkdir(parents=True, exist_ok=True)
    env = report.environment()
    recs = load_dir(sets_dir)
    test_sets = [r for r in recs if r.kind == "set"]
    if not test_sets:
        raise FileNotFoundError(f"{sets_dir} holds no test-set recordings (kind 'set')")
    solvers_ = solver_list.split(",") if solver_list else harness.default_solvers()
    presets = list(harness.PRESETS)
    repeats = 1 if quick else 3
    if save_problems is not None:
        export_qpbenchmark(test_sets, save_problems)
    rows, set_rows = [], []
    for rec in test_sets:
        log(f"[bench] {rec.name}: {len(rec)} QPs")
        rows += harness.run_set(rec, solvers_, presets)
        set_rows.append({"set": rec.family, "Hp": rec.Hp, "Hu": rec.Hu, "nz": rec.nz, "nc": rec.nc, "qps": len(rec),
                         "steps": int(rec.meta.get("steps", 0)), "stride": int(rec.meta.get("stride", 0)),
                         "description": rec.description})  # fmt: skip
    report.write_csv(out / "data" / "results.csv.gz", rows)
    summary = metrics.summarize(rows)
    report.write_csv(out / "summary.csv", summary)
    head, head_rec = [], next((r for r in recs if r.kind == "table"), None)
    if head_rec is not None:
        log(f"[bench] headline table ({head_rec.name})")
        head = table.headline(head_rec, repeats=repeats)
        report.write_csv(out / "headline.csv", head)
    team_rows, peak = [], None
    if team:
        for rec in (r for r in recs if r.kind == "team"):
            log(f"[bench] team {rec.name}")
            team_rows.append(team_mod.team_benchmark(rec))
        if team_rows:
            report.write_csv(out / "team.csv", team_rows)
        big = [r for r in recs if r.kind == "team" and r.N >= 10000 and r.Hp == 10]
        if big:
            log("[bench] peak memory at N = 10000")
            rec = big[0]
            first3 = np.isin(rec.step, np.unique(rec.step)[:3])
            peak = team_mod.peak_memory_batched(rec.subset(np.flatnonzero(first3)).stepwise())
    figs = report.figures(rows, summary, out)
    cmd = command or " ".join(["python -m solvers.bench", *(["--quick"] if quick else []),
                               *([] if sets is None else ["--sets", str(sets)])])  # fmt: skip
    md = _markdown(env, quick, cmd, sets_dir, recs, set_rows, summary, rows, head, head_rec, team_rows, peak, figs,
                   sections, targets)  # fmt: skip
    path = out / "README.md"
    path.write_text(md)
    return path


TIMES = """\
Two kinds of time appear in the tables, and the column name says which:

- **wall time** (`*_wall_us`, `*_ms`): the clock around the whole call, as an agent makes it. For a backend that is
  `workspace.solve(q, l, u)`: the backend's Python wrapper, any conversion of the problem (qpsolvers' `G, h`), the
  solver itself and the checks of its answer. This is what an agent pays per QP, and the column to compare.
- **solver time** (`*_solver_us`): the solver's own timer as the backend reports it (`Solution.solve_time`): DAQP's
  and OSQP's internal clocks, qpsolvers' `solve_problem` call. It leaves the wrapper out, so for fast solvers (DAQP
  on these small QPs) it is a small fraction of the wall time; never compare it with a wall time.

The team tables also give `*_cpu_ms`, the CPU time of the benchmark process, which other jobs on the machine do not
inflate. Medians are taken over the QPs (or over the team's steps); `p95` is the 95th percentile.
"""

#: The report's advice: (situation, use, why), each backed by a section of the report.
GUIDE = (
    ("one agent's QP in the loop: `dmpc.simulate`'s default strategy, one process per robot", '`solver="daqp"`',
     "the fastest per call and exact (active set, warm-started working set): headline table, results by tolerance"),
    ("the default; large or sparse problems; infeasibility certificates", '`solver="osqp"`',
     "an ADMM solver, slower on these small dense QPs but general; the backend checks and repairs its answers "
     "(KKT conditions), so its first move matches the exact one (closed-loop accuracy section)"),
    ("many agents sharing one controller, in one process", '`strategy="batched"` (`solvers.BatchedQP`)',
     "one vectorised call per step of the team, exact; it pays off for large teams at short horizons (team benchmark)"),
    ("an independent reference in tests and benchmarks", "`qpsolvers:quadprog`, `qpsolvers:clarabel`, ...",
     "other algorithms through qpsolvers; converting the problem on each call dominates their time here"),
    ("no constraints at all", "automatic (`explicit`)",
     "the precomputed gain is exact and costs one matrix-vector product"),
)  # fmt: skip


def _at_a_glance(summary, head, team_rows) -> list[str]:
    """Return the report's opening bullets, computed from this run's numbers (empty parts are left out)."""
    from .report import _fmt

    lines = []
    winners = {}
    for preset in ("low", "mid", "high"):
        rows = sorted([s for s in summary if s["preset"] == preset], key=lambda s: s["shgeom_wall_us"])
        if rows:
            winners[preset] = rows
    if winners:
        first = {p: rows[0] for p, rows in winners.items()}
        names = {r["solver"] for r in first.values()}
        times = " / ".join(f"{_fmt(r['shgeom_wall_us'])} µs ({p})" for p, r in first.items())
        rates = " / ".join(_fmt(r["success_rate"]) for r in first.values())
        if len(names) == 1:
            name = names.pop()
            runner = [rows[1] for rows in winners.values() if len(rows) > 1]
            second = (f"; the next, `{runner[0]['solver']}`, takes {_fmt(runner[0]['shgeom_wall_us'])} µs at the "
                      f"{runner[0]['preset']} preset") if runner else ""  # fmt: skip
            lines.append(f"- **Per-agent QPs.** `{name}` is the fastest solver at every tolerance on the recorded "
                         f"QPs: {times} per call (shifted geometric mean of the wall time), success rate {rates}"
                         f"{second}.")  # fmt: skip
        else:
            lines.append("- **Per-agent QPs.** Fastest solver per tolerance (shifted geometric mean of the wall "
                         "time): " + ", ".join(f"{p}: `{r['solver']}` {_fmt(r['shgeom_wall_us'])} µs"
                                               for p, r in first.items()) + ".")  # fmt: skip
    by_method = {h["method"]: h for h in head}
    daqp = next((h for m, h in by_method.items() if m.startswith("'daqp' backend")), None)
    osqp = next((h for m, h in by_method.items() if m.startswith("'osqp' backend")), None)
    if daqp and osqp:
        exact = max(daqp["max_error"], osqp["max_error"]) <= 1e-8
        lines.append("- **One agent's step** (the headline QP): the `daqp` backend takes "
                     f"{_fmt(daqp['median_wall_us'])} µs per call, the default `osqp` backend "
                     f"{_fmt(osqp['median_wall_us'])} µs (medians, wrapper included); "
                     f"{'both return the exact solution (' if exact else '('}max error "
                     f"{_fmt(daqp['max_error'])} and {_fmt(osqp['max_error'])}).")  # fmt: skip
    if team_rows:
        groups: dict[tuple[int, int], list[dict]] = {}
        for f in team_rows:
            groups.setdefault((f["Hp"], f["Hu"]), []).append(f)
        parts = []
        for (hp, hu), rows in groups.items():
            speed = ", ".join(f"{_fmt(f['cpu_speedup_vs_daqp'])}x at N = {f['N']}" for f in rows)
            parts.append(f"{speed} with Hp = {hp}, Hu = {hu}")
        lo = min(f["cpu_speedup_vs_osqp"] for f in team_rows)
        hi = max(f["cpu_speedup_vs_osqp"] for f in team_rows)
        span = f"{_fmt(lo)}x" if _fmt(lo) == _fmt(hi) else f"{_fmt(lo)}x to {_fmt(hi)}x"
        lines.append("- **Teams in one call.** One `BatchedQP` call for all agents against a loop of per-agent "
                     f"DAQP workspaces, speedup in CPU time per step of the team: {'; '.join(parts)}. Below 1 the "
                     f"loop is faster. Against a loop of OSQP workspaces the batched call is {span} "
                     "faster.")  # fmt: skip
    return lines


def _markdown(env, quick, cmd, sets_dir, recs, set_rows, summary, rows, head, head_rec, team_rows, peak, figs,
              sections, targets) -> str:  # fmt: skip
    from .report import markdown_table
    from .sets import QUICK_SETS

    n_qps = sum(r["qps"] for r in set_rows)
    n_solvers = len({s["solver"] for s in summary})
    L = [f"# Solver benchmark{' (quick mode)' if quick else ''}\n"]
    L.append("How fast and how exactly each QP solver available to dmpc solves the quadratic programs that DMPC "
             "agents actually produce, and what a whole team costs per step. Every QP was recorded along real "
             "closed-loop runs of dmpc's team loop (`dmpc.simulate` with the `dmpc.bench.QPCapture` hook); "
             f"{n_solvers} solver configurations then solved the same {n_qps} recorded QPs at three accuracy "
             "levels.\n")  # fmt: skip
    L.append(f"Generated by `{cmd}` on {env.get('date', 'an unrecorded date')}. All timings are single-threaded "
             "(BLAS pinned to one thread) and the methods being compared were measured side by side in the same "
             f"run. The machine was shared ({env.get('cores', '?')} cores, other jobs running), so absolute times "
             "are noisy; the ratios between methods are the robust part.\n")  # fmt: skip
    if quick:
        L.append("This is a **quick-mode** report (small test sets, one replay per timing), meant to check that "
                 "the harness works; the committed report in `docs/benchmarks/` is the full run.\n")  # fmt: skip
    glance = _at_a_glance(summary, head, team_rows)
    if glance:
        L.append("## At a glance\n")
        L.append("\n".join(glance) + "\n")
    L.append("## Which solver to use when\n")
    L.append(markdown_table([{"situation": a, "use": b, "why (in this report)": c} for a, b, c in GUIDE]))
    L.append("## How the measurements were made\n")
    hp_span = f"{min(r['Hp'] for r in set_rows)} to {max(r['Hp'] for r in set_rows)}" if set_rows else "several"
    L.append(f"**The problems.** {n_qps} QPs from closed-loop DMPC consensus runs (four agents on the thesis's "
             "switching graphs G1 -> G2 -> G3, single and double integrators, with bounds that are active or not, "
             f"horizons from {hp_span} steps; the [test sets](#test-sets) section lists them). Each QP is "
             "`min 0.5 z'Pz + q'z` subject to `l <= Cz <= u`, with `P` and `C` fixed per controller and `q, l, u` "
             "changing every step. As in the loop, every backend keeps one workspace per agent, set up once, and "
             "sees the QPs in the order the agent produced them (warm-started where the solver supports it; the "
             "qpsolvers backends solve each QP cold).\n")  # fmt: skip
    L.append("**Correctness.** A solve counts as a success only if the solver reports a solution *and* its primal "
             "residual, dual residual and duality gap are below the tolerance of the preset (qpbenchmark's "
             "rule); errors are measured against an exact reference solution.\n")  # fmt: skip
    L.append("### How times are measured\n")
    L.append(TIMES)
    L.append("### Machine and versions\n")
    recorded = sorted({str(r.meta.get("dmpc_version", "")) for r in recs} - {""})
    shown = "solvers/bench/data/quick (package data)" if sets_dir == QUICK_SETS else str(sets_dir)
    items = {**env, "sets directory": shown, "recordings": str(len(recs))}
    if recorded:
        items["recorded by dmpc"] = ", ".join(recorded)
    L.append(markdown_table([{"item": k, "value": v} for k, v in items.items()]))
    if head:
        L.append("\n## Headline table: every way to solve one agent's QP\n")
        L.append(f"The same {len(head_rec)} QPs of one controller (2D double integrator, condensed Delta-u QP, "
                 f"Hp = {head_rec.Hp}, Hu = {head_rec.Hu}: {head_rec.nz} variables, {head_rec.nc} two-sided "
                 f"constraint rows), recorded along the closed loop of a {head_rec.N}-agent team, solved by every "
                 "method with one persistent workspace per agent. How to read the rows:\n")  # fmt: skip
        L.append("- *unconstrained gain* is not a solver: it ignores the bounds, so it is only right when no bound "
                 "is active (the last row gives the share of QPs where one is);\n"
                 "- *native* rows call the solver's own Python API with a workspace set up once: the floor that "
                 "a wrapper adds to;\n"
                 "- *qpsolvers* rows (*cold*) rebuild the problem on every call, as a direct qpsolvers user would; "
                 "the conversion is part of their wall time;\n"
                 "- the *backend* rows are what dmpc's agents run (`solver=` `\"daqp\"`, `\"osqp\"`, "
                 "`\"batched\"`).\n")  # fmt: skip
        L.append("`max_error` is `max ||z - z_ref||_inf` against DAQP at `primal_tol = 1e-12`; `median_solver_us` "
                 "is `-` for a method without its own timer.\n")  # fmt: skip
        L.append(markdown_table(head, ["method", "median_wall_us", "p95_wall_us", "median_solver_us", "max_error",
                                       "note"]))  # fmt: skip
    if team_rows:
        L.append("\n## Team benchmark: one batched solve against a loop of per-agent solvers\n")
        L.append("One step of the team solves the QPs of all N agents. The loops keep one native workspace per agent "
                 "(a DAQP model with its working set warm-started; an OSQP object with the backend's default "
                 "settings, updated and warm-solved); `BatchedQP` solves every agent's QP in one vectorised call. "
                 "Steps are interleaved method by method, and the medians are over the steps after the first "
                 "(which primes the warm starts). `*_ms` columns are wall time, `*_cpu_ms` the CPU time of the "
                 "process; `speedup` columns divide a loop's time by the batched time (above 1: the batched call "
                 "is faster).\n")  # fmt: skip
        cols = ["N", "Hp", "Hu", "batched_ms", "daqp_loop_ms", "osqp_loop_ms", "batched_cpu_ms", "daqp_loop_cpu_ms",
                "osqp_loop_cpu_ms", "cpu_speedup_vs_daqp", "cpu_speedup_vs_osqp", "speedup_vs_daqp",
                "speedup_vs_osqp"]  # fmt: skip
        L.append(markdown_table(team_rows, cols))
        L.append("\nHow exact the answers are, and how `BatchedQP` found them. The first two columns are the largest "
                 "distance of the batched and the OSQP loop's answers to the DAQP loop's. The others count, at the "
                 "last step, the agents whose unconstrained minimiser was feasible (`last_unconstrained`), whose "
                 "previous active set was still optimal (`last_warm_hits`), which the batched primal-dual "
                 "active-set rounds solved (`last_enumerated`, in `last_rounds` rounds) and which were left to a "
                 "warm-started DAQP solve (`last_fallbacks`):\n")  # fmt: skip
        cols = ["N", "Hp", "Hu", "max_diff_batched_vs_daqp", "max_diff_osqp_vs_daqp", "last_unconstrained",
                "last_warm_hits", "last_enumerated", "last_fallbacks", "last_rounds"]  # fmt: skip
        L.append(markdown_table(team_rows, cols))
        if peak is not None:
            L.append(f"\nMemory: building `BatchedQP` and solving the first 3 recorded steps at N = 10000 (Hp = 10, "
                     f"Hu = 5) peaks at **{peak / 2**20:.1f} MiB** of traced allocations (tracemalloc).\n")  # fmt: skip
    L.append("\n## Results by tolerance preset\n")
    L.append("Every solver on every recorded QP, at the three accuracy levels of qpbenchmark: low (1e-3), mid "
             "(1e-6) and high (1e-9), absolute tolerances on the primal residual, dual residual and duality gap. "
             "Rows are sorted by `shgeom_wall_us`, the shifted geometric mean of the wall times in microseconds "
             "(shift 10, a failure counted as 1 s), which rewards being fast *and* reliable. `success_rate` is the "
             "share of QPs solved to the preset's tolerance. `osqp-sparse` (OSQP on the recorded non-condensed "
             "QP) returns no condensed multipliers, so its success uses the primal residual and "
             "`error <= sqrt(eps)`. Errors are `||z - z_ref||_inf` against the reference solution; first-move "
             "errors are over the first `m` entries, the input the agent applies.\n")  # fmt: skip
    cols = ["solver", "problems", "success_rate", "median_wall_us", "p95_wall_us", "shgeom_wall_us",
            "median_solver_us", "median_primal_residual", "median_dual_residual", "median_duality_gap",
            "median_error", "max_error", "max_first_move_error"]  # fmt: skip
    from .harness import PRESETS

    for preset in ("low", "mid", "high"):
        L.append(f"\n### {preset} (tolerance {PRESETS[preset]:.0e})\n".replace("e-0", "e-"))
        L.append(markdown_table(sorted([s for s in summary if s["preset"] == preset],
                                       key=lambda s: s["shgeom_wall_us"]), cols))  # fmt: skip
    hps = sorted({r.Hp for r in rows})
    L.append("\n## How the time per call grows with the horizon\n")
    L.append("Medians over the QPs of each horizon at the mid preset, in microseconds; a column mixes the test "
             "sets of that horizon, whose share of active bounds differs, so the growth is not monotonic for "
             "every solver.\n")  # fmt: skip
    for attr, what in (("wall_time", "Wall time per call"), ("solver_time", "Solver-internal time")):
        L.append(f"\n### {what} (mid preset, microseconds)\n")
        by = []
        for solver in sorted({r.solver for r in rows}):
            d = {"solver": solver}
            for hp in hps:
                v = [getattr(r, attr) for r in rows if r.solver == solver and r.preset == "mid" and r.Hp == hp]
                d[f"Hp={hp}"] = float(np.median(v) * 1e6) if v else float("nan")
            by.append(d)
        L.append(markdown_table(by))
    captions = {"time_vs_horizon": "Median time per call against the horizon (mid preset): wall time, left; "
                                   "solver-internal time, right.",
                "accuracy_vs_time": "Accuracy against time: each solver at each preset, worst first-move error "
                                    "against median wall time per call (dashed: the 1e-4 requirement); down and "
                                    "to the left is better."}  # fmt: skip
    if figs:
        L.append("\n## Figures\n")
        for f in figs:
            L.append(f"![{f.stem}]({f.name})\n")
            if f.stem in captions:
                L.append(f"*{captions[f.stem]}*\n")
    for heading, body in sections:
        L.append(f"\n## {heading}\n")
        L.append(body)
    lines = _targets(team_rows) + list(targets)
    if lines:
        L.append("\n## Targets: the performance goals and where they stand\n")
        L.append("Goals the project set for the batched solver and for the cost of `CondensedMPC`'s wrapper, "
                 "with this run's measurements. Goals not met are reported as measured: they are open work, and "
                 "the tables above say where the time goes.\n")  # fmt: skip
        L.append("| goal | measured | verdict |\n|---|---|---|")
        L.append("\n".join(lines) + "\n")
    L.append("\n## Test sets\n")
    L.append(f"The {n_qps} QPs, recorded along closed-loop DMPC consensus runs through `dmpc.simulate` (4 agents, "
             "the thesis's switching graphs G1 -> G2 -> G3, exact DAQP in the loop, every `stride`-th step of "
             "`steps`). `nz` is the number of variables, `nc` of constraint rows. Definitions: "
             "`dmpc/bench/sets.py`; file layout: `solvers/bench/sets.py`. The files are in the sets directory named "
             "above (`dmpc bench` writes them there, or reuses them when up to date; only the quick grid ships with "
             "the package); `--save-problems DIR` writes every QP as its own qpbenchmark-style `.npz`.\n")  # fmt: skip
    L.append(markdown_table(set_rows))
    L.append("\n## Known solver issues seen in these runs\n")
    L.append("- ProxQP 0.8 (through qpsolvers) declares the soft-state QPs of `di-active` primal infeasible, also "
             "when called directly on qpsolvers' `G, h`; they are feasible (DAQP, quadprog, Clarabel agree). This "
             "is its low success rate above.\n"
             "- OSQP 1.1 prints \"Polishing not needed - no active set detected\" on stdout on every solve without "
             "an active constraint when polishing is on, even with `verbose=False` (osqp/osqp#785); the `osqp` "
             "backend therefore turns OSQP's polishing off and repairs the answer with its own KKT solve, and the "
             "harness silences fd 1 for the native polishing rows.\n"
             "- OSQP can report a polish as successful that is not (osqp/osqp#790); the `osqp` backend checks "
             "the KKT conditions of OSQP's answers and records the outcome in `extras[\"verified\"]`.\n")  # fmt: skip
    files = ["`data/results.csv.gz` (one row per solve: `wall_time`, `solver_time` in seconds)", "`summary.csv`"]
    files += ["`headline.csv`"] if head else []
    files += ["`team.csv`"] if team_rows else []
    L.append("\n## Raw data\n")
    L.append("Next to this report: " + ", ".join(files) + ".\n")
    return "\n".join(L)


def _verdict(measured: float, goal: float, higher_is_better: bool) -> str:
    """Return ``met`` or how far from the goal ``measured`` is, for a reader."""
    if (measured >= goal) if higher_is_better else (measured <= goal):
        return "met"
    gap = goal / measured if higher_is_better else measured / goal
    return f"not met: a factor {gap:.1f} {'below' if higher_is_better else 'above'} the goal"


def _targets(team_rows: list[dict]) -> list[str]:
    """Return the team benchmark's rows of the targets table (``| goal | measured | verdict |``)."""
    lines = []
    for f in team_rows:
        if f["N"] == 1000 or f["N"] == 10000:
            d, o, diff = f["cpu_speedup_vs_daqp"], f["cpu_speedup_vs_osqp"], f["max_diff_batched_vs_daqp"]
            where = f"N = {f['N']}, Hp = {f['Hp']}, Hu = {f['Hu']}"
            lines.append(f"| `BatchedQP` at least 5x faster than the DAQP loop ({where}; CPU time) | {d:.2f}x "
                         f"(wall time {f['speedup_vs_daqp']:.2f}x) | {_verdict(d, 5, True)} |")  # fmt: skip
            lines.append(f"| `BatchedQP` at least 50x faster than the OSQP loop ({where}; CPU time) | {o:.1f}x "
                         f"(wall time {f['speedup_vs_osqp']:.1f}x) | {_verdict(o, 50, True)} |")  # fmt: skip
            lines.append(f"| `BatchedQP` within 1e-8 of the DAQP loop ({where}) | max \\|z - z_DAQP\\| = {diff:.1e} "
                         f"| {'met' if diff <= 1e-8 else 'not met'} |")  # fmt: skip
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
