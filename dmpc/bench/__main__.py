"""``dmpc bench``: record the test sets with the real team loop, run ``solvers.bench`` on them, add dmpc's tables.

::

    dmpc bench --quick                      # sets -> results/bench/sets/quick, report -> results/bench/quick
    dmpc bench                              # full grid: results/bench/sets/full, report -> results/bench
    dmpc bench --out docs/benchmarks        # regenerate the committed report (explicitly)
    dmpc bench --quick --record-only --sets solvers/bench/data/quick   # regenerate the packaged quick sets

Steps: (1) :func:`dmpc.bench.sets.record_all` writes one recording per
(test set, Hp, Hu), the team sequences and the headline table's sequence
into ``--sets`` (skipping files whose specification and loop code are
unchanged); (2) the controller-side measurements, which are dmpc's and not
the solvers': the ``CondensedMPC`` wrapper overhead and the default ``osqp``
backend's first move on the thesis's closed loops; (3)
``solvers.bench.__main__.run`` on the recordings, which writes the report
(``README.md``, CSV files, figures) into ``--out`` with (2) included.
"""

from __future__ import annotations

import shlex
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from solvers.bench.__main__ import default_out, pinned_environment, quiet_stdout
from solvers.bench.__main__ import parser as solvers_parser
from solvers.bench.__main__ import run as run_solvers_bench

__all__ = ["default_sets", "dmpc_tables", "main", "overhead_report", "parser", "pinned_environment", "thesis_report"]


#: What ``dmpc bench --help`` says (plain text; the module docstring is the reference page's).
DESCRIPTION = """\
Recording plus harness: record the QP test sets along real runs of dmpc's team loop, then
run the solver harness (python -m solvers.bench) on them and add dmpc's own tables.

Steps: (1) record one set per (test set, Hp, Hu), the team sequences and the headline
table's sequence into --sets (a file whose specification and loop code are unchanged is
kept); (2) measure what is dmpc's and not the solvers': the CondensedMPC wrapper's overhead
and the default osqp backend's first move on the thesis's closed loops; (3) run the harness
on the recordings, which writes the report (README.md, CSV files, figures) into --out.

examples:
  dmpc bench --quick                  # sets -> results/bench/sets/quick, report -> results/bench/quick
  dmpc bench                          # the full grid: results/bench/sets/full, report -> results/bench
  dmpc bench --out docs/benchmarks    # regenerate the committed report (explicitly)
  dmpc bench --quick --record-only --sets solvers/bench/data/quick   # the packaged quick sets
"""

#: The other of the two benchmark commands, named at the end of ``--help``.
EPILOG = "To run the harness alone on sets already recorded (no dmpc): python -m solvers.bench --sets DIR."


def default_sets(quick: bool) -> Path:
    """``results/bench/sets/quick`` or ``results/bench/sets/full``, relative to the current directory."""
    return Path("results/bench/sets") / ("quick" if quick else "full")


def parser():
    """``dmpc bench``'s options: those of ``python -m solvers.bench`` plus recording control."""
    ap = solvers_parser(prog="dmpc bench")
    ap.description, ap.epilog = DESCRIPTION, EPILOG
    for action in ap._actions:
        if action.dest == "sets":
            action.help = ("where the recordings are written and read (default results/bench/sets/full, "
                           "results/bench/sets/quick with --quick)")  # fmt: skip
        if action.dest == "quick":
            action.help = "the quick grid (2 horizons, short runs, a team of N = 100) and one replay per timing"
    ap.add_argument("--record-only", action="store_true", help="record the sets and stop")
    ap.add_argument("--force-record", action="store_true", help="re-record every set, even when up to date")
    return ap


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


#: Headings of dmpc's sections of the report (the tests look for their first words).
OVERHEAD_HEADING = "Wrapper overhead per agent (dmpc): what `CondensedMPC.solve` adds to the solver"
THESIS_HEADING = "OSQP defaults on the thesis scenarios: accuracy in the closed loop (dmpc)"


def overhead_report(name: str, n_qps: int, over: Sequence[dict]) -> tuple[tuple[str, str], list[str]]:
    """Return the wrapper-overhead section ``(heading, markdown)`` and its rows of the targets table.

    Parameters
    ----------
    name : str
        The recording the overhead was measured on.
    n_qps : int
        Its number of QPs.
    over : sequence of dict
        :func:`dmpc.bench.overhead.wrapper_overhead`'s rows (or ``overhead.csv`` read back).
    """
    from solvers.bench.report import markdown_table

    text = ("An agent does not call its solver directly: `CondensedMPC.solve(x, u_prev, ref, solver=...)` checks "
            "its inputs, builds the step's `q, l, u` from the state, the previous input and the reference, calls "
            "the backend and packs the plan. This table compares that call with the native solver's own update "
            f"+ solve on the same {n_qps} QPs of `{name}` (the native call gets the recorded `q, l, u`, the wrapper "
            "the recorded `x, u_prev, ref`), interleaved QP by QP, one workspace per agent on both sides; wall "
            "time per call in microseconds. `ratio` is `wrapper_us / native_us` and `target` its goal. The last "
            "four columns split the wrapper's time on one QP (medians; `dmpc/bench/overhead.py`): checking the "
            "inputs, building the vectors, the backend's bare solve, and the workspace's solve from the vectors "
            "(backend solve and plan).\n\n")  # fmt: skip
    rows = []
    for o in over:
        ratio, goal = float(o["ratio"]), float(o["target"])
        verdict = "met" if ratio <= goal else f"not met: a factor {ratio / goal:.2f} above the goal"
        rows.append(f"| `CondensedMPC.solve(..., solver='{o['solver']}')` costs at most {goal}x the native call "
                    f"| **{ratio:.2f}x** | {verdict} |")  # fmt: skip
    return (OVERHEAD_HEADING, text + markdown_table(list(over))), rows


def thesis_report(thesis: Sequence[dict]) -> tuple[tuple[str, str], list[str]]:
    """Return the closed-loop accuracy section ``(heading, markdown)`` and its row of the targets table.

    Parameters
    ----------
    thesis : sequence of dict
        :func:`dmpc.bench.thesis.first_move_errors_thesis`'s rows (or ``thesis_first_move.csv`` read back).
    """
    from solvers.bench.report import markdown_table

    from .thesis import REQUIREMENT

    worst = max(float(r["max_first_move_error"]) for r in thesis)
    text = ("Is the default `osqp` backend accurate enough in the loop? The thesis scenarios run through "
            "`dmpc.simulate` with `solver=\"osqp\"` and its defaults (Hu = 2, |u| <= 20, |du| <= 5, switching "
            "graphs G1 -> G2 -> G3); every agent's QP of every step is solved again with raw `daqp.solve` at "
            "`primal_tol = 1e-12`, and the first moves (the inputs actually applied) are compared. `qps` is the "
            f"number of decisions checked, `fallbacks` the failed solves. The requirement is {REQUIREMENT:g} "
            "(`dmpc/bench/thesis.py`).\n\n")  # fmt: skip
    row = (f"| the default `osqp` backend's first move within {REQUIREMENT:g} of the exact one on the thesis "
           f"scenarios | max error **{worst:.1e}** | {'met' if worst <= REQUIREMENT else 'not met'} |")  # fmt: skip
    return (THESIS_HEADING, text + markdown_table(list(thesis))), [row]


def dmpc_tables(
    quick: bool, sets: Path, out: Path, log: Callable[[str], None] = _log
) -> tuple[list[tuple[str, str]], list[str]]:
    """Measure the dmpc-side tables, write their CSV files into ``out``, and return report sections and targets.

    Returns
    -------
    sections : list of (str, str)
        ``(heading, markdown)`` of the wrapper-overhead and thesis first-move tables.
    targets : list of str
        Rows of the report's targets table.
    """
    from solvers.bench.report import write_csv
    from solvers.bench.sets import load

    from .overhead import wrapper_overhead
    from .thesis import first_move_errors_thesis

    sections: list[tuple[str, str]] = []
    targets: list[str] = []
    tables = sorted(Path(sets).glob("table-*.npz"))
    if tables:
        rec = load(tables[0])
        log(f"[bench] wrapper overhead ({rec.name})")
        over = wrapper_overhead(rec, repeats=1 if quick else 3)
        write_csv(out / "overhead.csv", over)
        section, rows = overhead_report(rec.name, len(rec), over)
        sections.append(section)
        targets += rows
    log("[bench] thesis scenarios with the default osqp backend")
    thesis = first_move_errors_thesis(steps=60 if quick else 150)
    write_csv(out / "thesis_first_move.csv", thesis)
    section, rows = thesis_report(thesis)
    sections.append(section)
    targets += rows
    engines = Path(out) / "engines"
    if (engines / "team.csv").exists() and (engines / "engines.json").exists():
        from .engines_report import section as engines_section  # measured by python -m dmpc.bench.engines (long)

        section, rows = engines_section(engines)
        sections.append(section)
        targets += rows
    from .ros2 import ros2_section_from

    more, rows = ros2_section_from(Path(out) / "ros2" / "latency.json")  # measured by benchmarks/ros2_latency.py
    return sections + more, targets + rows


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``dmpc bench`` in this process (BLAS threads as they are; ``dmpc bench`` pins them first)."""
    from .sets import record_all

    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser().parse_args(argv)
    sets = args.sets or default_sets(args.quick)
    out = args.out or default_out(args.quick)
    t_start = time.perf_counter()
    record_all(sets, quick=args.quick, force=args.force_record, log=_log)
    if args.record_only:
        print(f"recordings in {sets} ({time.perf_counter() - t_start:.1f} s)")
        return 0
    out.mkdir(parents=True, exist_ok=True)
    with quiet_stdout():
        sections, targets = dmpc_tables(args.quick, sets, out)
        path = run_solvers_bench(args.quick, out, sets, args.save_problems, not args.no_team, args.solvers,
                                 command=shlex.join(["dmpc", "bench", *argv]), sections=sections,
                                 targets=targets)  # fmt: skip
    print(f"report written to {path} in {time.perf_counter() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
