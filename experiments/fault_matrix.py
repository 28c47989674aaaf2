"""Fault matrix: chapter 3 DMPC consensus over lossy, delayed links with dropouts, against the consensus condition.

For the chapter 3 single-integrator (Hp 6, Hu 2) and double-integrator (Hp 9,
Hu 2) setups, every run of the grid link loss {0, 0.1, 0.3, 0.5} x link delay
{0, 1, 3, 5} steps x dropout {none, agent 3 leaves, agent 3 leaves and
rejoins, agent 1 (the hub) leaves, agent 1 leaves and rejoins} x 3 seeds is
simulated (:mod:`dmpc.scenarios.fault_matrix`), and each run is checked
against the condition under which consensus is expected: a directed spanning
tree in the union of the received graphs over bounded windows, computed from
the recorded communication statistics.

Outputs in ``--out`` (default ``docs/fault_matrix``): ``runs.csv`` (one row
per run), ``cells.csv`` (one row per cell, over its seeds), ``table.md`` (the
tables and the flagged runs), ``fault_matrix.json`` (parameters, grid, seeds,
versions, wall time, where the runs ran) and ``heatmap_si.png``,
``heatmap_di.png``.

Usage::

    python experiments/fault_matrix.py --quick --out /tmp/fm     # reduced grid, 2 seeds
    python experiments/fault_matrix.py                           # full grid, 3 seeds, CPU-count workers
    python experiments/fault_matrix.py --dask local --workers 4  # the same on a Dask LocalCluster
    python experiments/fault_matrix.py --dask tcp://HOST:8786    # on a running Dask cluster
    python experiments/fault_matrix.py --tables-only             # tables and heatmaps again from runs.csv
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

from dmpc import io, studies
from dmpc.experiment_cli import experiment_parser
from dmpc.scenarios import fault_matrix as fm


def _parser() -> argparse.ArgumentParser:
    p = experiment_parser(__doc__, out="docs/fault_matrix", progress=True,
                          quick="reduced grid (loss 0 0.3, delay 0 3, agent 3 dropouts), 2 seeds")  # fmt: skip
    p.add_argument("--models", nargs="+", choices=fm.MODELS, default=list(fm.MODELS))
    p.add_argument("--loss", nargs="+", type=float, help=f"loss probabilities (default {list(fm.FULL['loss'])})")
    p.add_argument("--delay", nargs="+", type=int, help=f"delays in steps (default {list(fm.FULL['delay'])})")
    p.add_argument("--dropout", nargs="+", choices=fm.DROPOUT_CHOICES, help="dropouts (default: none, leave:3, "
                   "rejoin:3, leave:1, rejoin:1)")  # fmt: skip
    p.add_argument("--seeds", nargs="+", type=int, default=None, help="seeds (default 0 1 2; quick 0 1)")
    p.add_argument("--duration-si", type=float, default=None, help="simulated seconds, single integrator (30)")
    p.add_argument("--duration-di", type=float, default=None, help="simulated seconds, double integrator (60)")
    p.add_argument("--max-age", type=int, default=20, help="messages older than this many steps are not used (20)")
    p.add_argument("--window", type=int, default=50, help="window bound of the condition, steps (50)")
    p.add_argument(
        "--burst-length",
        type=float,
        default=0.0,
        help="mean burst length (steps) of a Gilbert channel of the same mean loss (0: independent)",
    )
    p.add_argument("--noise", type=float, default=0.0, help="measurement noise on received states (std)")
    p.add_argument("--process-noise", type=float, default=0.0, help="process noise per component and step (std)")
    p.add_argument("--no-plots", action="store_true", help="skip the heatmaps")
    p.add_argument(
        "--tables-only", action="store_true", help="rewrite cells.csv, table.md and the heatmaps from --out/runs.csv"
    )
    studies.add_arguments(p)
    return p


def _tables(rows: Sequence[dict], out: Path, plot_models: Sequence[str]) -> None:
    """Write ``cells.csv``, ``table.md`` and one ``heatmap_<model>.png`` per model of ``plot_models``."""
    fm.write_csv(fm.aggregate(rows), out / "cells.csv", fm.CELL_COLUMNS)
    (out / "table.md").write_text(fm.markdown(rows))
    for model in plot_models:
        fm.heatmap(rows, model).savefig(out / f"heatmap_{model}.png", dpi=110)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the matrix from the command line; return the exit code."""
    args = _parser().parse_args(argv)
    if args.tables_only:
        rows = fm.read_csv(args.out / "runs.csv")
        _tables(rows, args.out, [] if args.no_plots else list(dict.fromkeys(r["model"] for r in rows)))
        print(f"{len(rows)} runs read from {args.out / 'runs.csv'}: tables and heatmaps rewritten")
        return 0
    base = fm.REDUCED if args.quick else fm.FULL
    seeds = args.seeds if args.seeds is not None else ([0, 1] if args.quick else [0, 1, 2])
    durations = {m: fm.SETUPS[m]["duration"] for m in fm.MODELS}
    if args.duration_si:
        durations["si"] = args.duration_si
    if args.duration_di:
        durations["di"] = args.duration_di
    cells = fm.build_cells(
        args.models, args.loss or base["loss"], args.delay or base["delay"], args.dropout or base["dropout"], seeds,
        durations, max_age=args.max_age, window=args.window, burst_length=args.burst_length, noise=args.noise,
        process_noise=args.process_noise,
    )  # fmt: skip
    report: dict = {}
    start = time.perf_counter()
    rows = fm.run_grid(cells, progress=False if args.no_progress else None, report=report, **studies.options(args))
    wall = time.perf_counter() - start
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    fm.write_csv(rows, out / "runs.csv")
    _tables(rows, out, [] if args.no_plots else args.models)
    meta = {
        "script": "experiments/fault_matrix.py",
        "parameters": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        **fm.grid_meta(cells, report),
        "seeds": seeds,
        "runs": len(rows),
        "wall_time_s": wall,
        "sum_of_run_wall_s": sum(float(r["wall_s"]) for r in rows),
        "process_cpu_s": time.process_time(),
        "process_cpu_covers": "this process only: the runs themselves only with --workers 1",
        "columns": list(fm.COLUMNS),
        "cell_columns": list(fm.CELL_COLUMNS),
        "first_run": asdict(cells[0]) if cells else None,
    }
    (out / "fault_matrix.json").write_text(json.dumps(io.to_jsonable(meta), indent=2))
    reached = sum(bool(r["consensus"]) for r in rows)
    flagged = sum(r["agree"] is not True for r in rows)
    print(f"{len(rows)} runs in {wall:.1f} s {studies.ran_on(report)} -> {out}: {reached} reached consensus, "
          f"{flagged} where condition and outcome disagree")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
