"""Horizon sweep: DMPC consensus over a grid of prediction and control horizons.

For single and double integrators on the thesis chapter 3 setup (four agents,
x0 of SPEC section 5, the stand-in graphs G1 -> G2 -> G3 switched every
``dwell`` steps, Q = R = I), every cell (model, Hp, Hu, T, dwell) of the grid is
simulated and measured:

- ``settling_time_s``: first time after which the spread max_ij ||x_i - x_j||
  stays <= tol, with tol = ``tol_frac`` (default 1%) of the initial spread, on
  positions only for the double integrator; ``inf`` if never within the run;
- ``input_energy``: T sum_k sum_i ||u_i(k)||^2;
- ``peak_abs_u``: max |u|;
- ``median_solve_us``: median per-agent solve time in microseconds (the
  unconstrained problem is solved by the exact precomputed gain; pass
  ``--u-bound`` to make it a constrained QP solved by ``--solver``).

Outputs in ``--out`` (default ``results/horizon_sweep``): ``sweep.csv`` (one
row per cell), ``sweep.json`` (parameters, versions, seed, wall time, where the
cells ran) and one heatmap PNG per model, metric and (T, dwell) pair.

The cells run on worker processes (``--workers N``, default: the CPU count) or
on Dask (``--dask local`` or ``--dask tcp://HOST:PORT``) through
:func:`dmpc.studies.run`; each worker builds its own controller from the cell.

Usage::

    python experiments/horizon_sweep.py --quick          # CI grid, a few seconds
    python experiments/horizon_sweep.py                  # full Hp x Hu grid
    python experiments/horizon_sweep.py --T 0.05 0.1 0.2 --dwell 1 3 --hu 2
    python experiments/horizon_sweep.py --dask local --workers 4   # on a Dask LocalCluster
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

import dmpc
from dmpc import graphs, io, models, studies
from dmpc.experiment_cli import experiment_parser

MODELS = ("si", "di")
METRICS = ("settling_time_s", "input_energy", "peak_abs_u", "median_solve_us")
METRIC_LABELS = {
    "settling_time_s": "settling time of the spread (s)",
    "input_energy": "input energy",
    "peak_abs_u": "peak |u|",
    "median_solve_us": "median solve time (us)",
}
X0 = {"si": [[50.0], [-35.0], [60.0], [-200.0]], "di": [[10.0, 0.0], [0.0, 0.0], [-2.0, 0.0], [6.0, 0.0]]}
COLUMNS = ("model", "Hp", "Hu", "T", "dwell", "topology", "steps", "tol", *METRICS, "fallbacks", "wall_s")

FULL = {"hp": [1, 2, 3, 4, 6, 8, 10, 12, 15, 20], "hu": [1, 2, 3, 4, 6, 8, 10]}
QUICK = {"hp": [3, 6], "hu": [1, 2]}


@dataclass(frozen=True)
class Cell:
    """One grid point; everything a worker needs to rebuild the run from scratch."""

    model: str
    Hp: int
    Hu: int
    T: float
    dwell: int
    duration: float
    tol_frac: float = 0.01
    topology: str = "periodic"
    seed: int = 0
    u_bound: float | None = None
    solver: str = "osqp"

    @property
    def steps(self) -> int:
        """Number of steps covering ``duration`` seconds."""
        return round(self.duration / self.T)


def build_grid(
    model_names: Iterable[str],
    hps: Iterable[int],
    hus: Iterable[int],
    Ts: Iterable[float] = (0.1,),
    dwells: Iterable[int] = (1,),
    durations: dict[str, float] | None = None,
    **options: Any,
) -> list[Cell]:
    """Return the cells of the grid, skipping ``Hu > Hp``.

    Parameters
    ----------
    model_names : iterable of {"si", "di"}
    hps, hus : iterable of int
        Prediction and control horizons.
    Ts : iterable of float
        Sampling periods in seconds.
    dwells : iterable of int
        Steps each graph stays active.
    durations : dict, optional
        Simulated seconds per model (default si 40 s, di 100 s).
    **options
        Further :class:`Cell` fields (``tol_frac``, ``topology``, ``seed``, ``u_bound``, ``solver``).

    Returns
    -------
    list of Cell
    """
    durations = {"si": 40.0, "di": 100.0, **(durations or {})}
    cells = []
    for name in model_names:
        if name not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {name!r}")
        for T in Ts:
            for dwell in dwells:
                for hp in hps:
                    for hu in hus:
                        if hu <= hp:
                            cells.append(Cell(name, int(hp), int(hu), float(T), int(dwell), durations[name], **options))
    return cells


def run_cell(cell: Cell) -> dict[str, Any]:
    """Simulate one cell and return its CSV row (runs in a worker process).

    Parameters
    ----------
    cell : Cell

    Returns
    -------
    dict
        The :data:`COLUMNS` of the row.
    """
    start = time.perf_counter()
    model = models.single_integrator(cell.T) if cell.model == "si" else models.double_integrator(cell.T, output="state")
    bounds = None if cell.u_bound is None else (-cell.u_bound, cell.u_bound)
    mpc = dmpc.CondensedMPC(model, Hp=cell.Hp, Hu=cell.Hu, u_bounds=bounds)
    mats = graphs.thesis_ch3_switching()
    if cell.topology == "random":
        topo = graphs.random_switching(mats, seed=cell.seed, dwell=cell.dwell)
    else:
        topo = graphs.periodic(mats, dwell=cell.dwell)
    x0 = np.asarray(X0[cell.model])
    comps = [0] if cell.model == "di" else None
    p0 = x0[:, :1]
    tol = cell.tol_frac * float(p0.max() - p0.min())
    res = dmpc.simulate(mpc, topo, x0, cell.steps, dmpc.TeamOptions(solver=cell.solver, tol=tol), progress=False,
                        seed=cell.seed)  # fmt: skip
    return {
        "model": cell.model, "Hp": cell.Hp, "Hu": cell.Hu, "T": cell.T, "dwell": cell.dwell,
        "topology": cell.topology, "steps": cell.steps, "tol": tol,
        "settling_time_s": res.consensus_time(tol, comps),
        "input_energy": res.input_energy(), "peak_abs_u": res.peak_input(),
        "median_solve_us": float(np.median(res.solve_time) * 1e6), "fallbacks": res.solver_failures(),
        "wall_s": time.perf_counter() - start,
    }  # fmt: skip


def run_sweep(
    cells: Sequence[Cell],
    workers: int | None = None,
    progress: bool | None = None,
    *,
    dask: Any = None,
    retries: int = 2,
    report: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Run every cell with :func:`dmpc.studies.run`: worker processes (``1``: in this process) or Dask.

    Parameters
    ----------
    cells : sequence of Cell
    workers : int, optional
        Worker processes (default: the CPU count); each builds its own controllers and solvers.
    progress : bool, optional
        Show a tqdm bar (default: only on a terminal).
    dask : {"local"} or str, optional
        Run on a Dask LocalCluster (``"local"``) or the cluster at ``tcp://HOST:PORT``.
    retries : int
        Times a cell whose worker died is run again.
    report : dict, optional
        Filled with where and how the cells ran (see :func:`dmpc.studies.run`).

    Returns
    -------
    list of dict
        One row per cell, in grid order.
    """
    return studies.run(run_cell, cells, workers=workers, dask=dask, retries=retries, progress=progress,
                       desc="horizon sweep", report=report)  # fmt: skip


def write_csv(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Write the rows to ``path`` with the :data:`COLUMNS` header (``inf`` for no consensus)."""
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: row[k] for k in COLUMNS})
    return path


def heatmap(rows: Sequence[dict[str, Any]], metric: str, title: str) -> Figure:
    """Draw ``metric`` over Hp (columns) x Hu (rows); cells with Hu > Hp are blank, ``inf`` is marked.

    Parameters
    ----------
    rows : sequence of dict
        Rows of one model and one (T, dwell) pair.
    metric : str
        One of :data:`METRICS`.
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    hps = sorted({r["Hp"] for r in rows})
    hus = sorted({r["Hu"] for r in rows})
    grid = np.full((len(hus), len(hps)), np.nan)
    for r in rows:
        grid[hus.index(r["Hu"]), hps.index(r["Hp"])] = r[metric]
    finite = np.where(np.isfinite(grid), grid, np.nan)
    # at least 5.5 x 4.5 in (605 x 495 px at 110 dpi): room for the two-line title and the colour bar's label
    fig = Figure(figsize=(max(5.5, 1.0 + 0.75 * len(hps)), max(4.5, 1.2 + 0.55 * len(hus))), layout="constrained")
    ax = fig.subplots()
    im = ax.imshow(np.ma.masked_invalid(finite), origin="lower", aspect="auto", cmap="viridis")
    fig.colorbar(im, ax=ax, label=METRIC_LABELS.get(metric, metric))
    vmax = np.nanmax(finite) if np.any(np.isfinite(finite)) else 1.0
    for a in range(len(hus)):
        for b in range(len(hps)):
            v = grid[a, b]
            if np.isnan(v):
                continue
            text = "inf" if np.isinf(v) else f"{v:.3g}"
            dark = np.isfinite(v) and v < 0.6 * vmax
            ax.text(b, a, text, ha="center", va="center", fontsize=7, color="white" if dark else "black")
    ax.set_xticks(range(len(hps)), [str(h) for h in hps])
    ax.set_yticks(range(len(hus)), [str(h) for h in hus])
    ax.set_xlabel("prediction horizon Hp")
    ax.set_ylabel("control horizon Hu")
    ax.set_title(title, fontsize=9)
    return fig


def write_heatmaps(rows: Sequence[dict[str, Any]], out: Path, dpi: int = 110) -> list[Path]:
    """Write one heatmap PNG per model, metric and (T, dwell, topology); return the paths."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["model"], r["T"], r["dwell"], r["topology"]), []).append(r)
    several = len({k[1:] for k in groups}) > 1
    paths = []
    names = {"si": "single integrator", "di": "double integrator (positions)"}
    for (model, T, dwell, topo), group in sorted(groups.items()):
        suffix = f"_T{T:g}_dwell{dwell}_{topo}" if several else ""
        pct = 100.0 * group[0]["tol"] / _initial_spread(model)
        for metric in METRICS:
            setup = f"T={T:g} s, dwell={dwell}, {topo}, tol={pct:g}% of initial spread"
            title = f"{names[model]}: {METRIC_LABELS[metric]}\n{setup}"
            path = out / f"heatmap_{model}_{metric}{suffix}.png"
            heatmap(group, metric, title).savefig(path, dpi=dpi)
            paths.append(path)
    return paths


def _initial_spread(model: str) -> float:
    p0 = np.asarray(X0[model])[:, 0]
    return float(p0.max() - p0.min())


def _parser() -> argparse.ArgumentParser:
    p = experiment_parser(__doc__, out="results/horizon_sweep", quick="small CI grid: Hp 3 6, Hu 1 2, shorter runs",
                          seed=0, seed_help="seed (random topology; recorded)", progress=True)  # fmt: skip
    p.add_argument("--models", nargs="+", choices=MODELS, default=list(MODELS))
    p.add_argument("--hp", nargs="+", type=int, help=f"prediction horizons (default {FULL['hp']})")
    p.add_argument("--hu", nargs="+", type=int, help=f"control horizons (default {FULL['hu']})")
    p.add_argument("--T", nargs="+", type=float, default=[0.1], help="sampling periods in s (default 0.1)")
    p.add_argument("--dwell", nargs="+", type=int, default=[1], help="steps per active graph (default 1)")
    p.add_argument("--topology", choices=("periodic", "random"), default="periodic")
    p.add_argument("--duration-si", type=float, default=None, help="simulated seconds, single integrator (40)")
    p.add_argument("--duration-di", type=float, default=None, help="simulated seconds, double integrator (100)")
    p.add_argument("--tol-frac", type=float, default=0.01, help="tolerance as a fraction of the initial spread")
    p.add_argument("--u-bound", type=float, default=None, help="|u| <= U_BOUND (makes the QP constrained)")
    p.add_argument("--solver", default="osqp", help="QP backend for constrained cells (default osqp)")
    p.add_argument("--no-plots", action="store_true", help="skip the heatmaps")
    studies.add_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the sweep from the command line; return the exit code."""
    args = _parser().parse_args(argv)
    base = QUICK if args.quick else FULL
    durations = {"si": 20.0, "di": 60.0} if args.quick else {"si": 40.0, "di": 100.0}
    if args.duration_si:
        durations["si"] = args.duration_si
    if args.duration_di:
        durations["di"] = args.duration_di
    cells = build_grid(
        args.models, args.hp or base["hp"], args.hu or base["hu"], args.T, args.dwell, durations,
        tol_frac=args.tol_frac, topology=args.topology, seed=args.seed, u_bound=args.u_bound, solver=args.solver,
    )  # fmt: skip
    if not cells:
        print("empty grid (every Hu > Hp)", file=sys.stderr)
        return 2
    report: dict[str, Any] = {}
    start = time.perf_counter()
    rows = run_sweep(cells, progress=False if args.no_progress else None, report=report, **studies.options(args))
    wall = time.perf_counter() - start
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, out / "sweep.csv")
    params = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    doc = {
        "script": "experiments/horizon_sweep.py",
        "parameters": params,
        "durations_s": durations,
        "grid": [asdict(c) for c in cells],
        "weights": {"Q": "identity", "R": "identity"},
        "tolerance": f"{args.tol_frac:g} x initial spread (positions for the double integrator)",
        "topology": "thesis_ch3_switching G1 -> G2 -> G3 (SPEC 5 stand-ins)",
        "seed": args.seed,
        "workers": report.get("workers"),
        "runner": report,
        "wall_time_s": wall,
        "versions": io.versions(),
    }
    (out / "sweep.json").write_text(json.dumps(doc, indent=2, default=str))
    if not args.no_plots:
        write_heatmaps(rows, out)
    n_inf = sum(1 for r in rows if math.isinf(r["settling_time_s"]))
    print(f"{len(rows)} cells in {wall:.1f} s {studies.ran_on(report)} -> {out} ({n_inf} without consensus)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
