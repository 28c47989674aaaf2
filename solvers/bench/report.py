"""Write the benchmark report: Markdown, CSV files and figures, with the machine and package versions."""

from __future__ import annotations

import csv
import dataclasses
import gzip
import os
import platform
import sys
from collections.abc import Sequence
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

PACKAGES = (
    "dmpc",
    "numpy",
    "scipy",
    "osqp",
    "daqp",
    "qpsolvers",
    "quadprog",
    "clarabel",
    "highspy",
    "proxsuite",
    "piqp",
)


def environment() -> dict[str, str]:
    """Return CPU, Python, thread settings and package versions."""
    cpu = platform.processor() or platform.machine()
    try:
        import cpuinfo

        cpu = cpuinfo.get_cpu_info().get("brand_raw", cpu)
    except Exception:  # cpuinfo is optional
        pass
    env = {
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "(unset)"),
    }
    for pkg in PACKAGES:
        try:
            env[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            env[pkg] = "not installed"
    return env


def write_csv(path: Path, rows: Sequence[Any]) -> Path:
    """Write dataclass or dict rows to ``path`` (gzip-compressed when the name ends in ``.gz``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    dicts = [dataclasses.asdict(r) if dataclasses.is_dataclass(r) else dict(r) for r in rows]
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "wt", newline="") as f:
        if not dicts:
            return path
        w = csv.DictWriter(f, fieldnames=list(dicts[0]))
        w.writeheader()
        w.writerows(dicts)
    return path


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if v != v:
            return "-"
        if v == 0:
            return "0"
        if abs(v) >= 1e4 or abs(v) < 1e-2:
            return f"{v:.1e}"
        return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"
    return str(v)


def markdown_table(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None) -> str:
    """Return a Markdown table of dict rows."""
    if not rows:
        return "(no rows)\n"
    cols = list(columns or rows[0].keys())
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(_fmt(r.get(c, "")) for c in cols) + " |")
    return "\n".join(out) + "\n"


def figures(rows: Sequence[Any], summary: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    """Save ``time_vs_horizon.png`` (mid preset) and ``accuracy_vs_time.png``; return the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    mid = [r for r in rows if r.preset == "mid"]
    panels = ((axes[0], "wall_time", "wall time per call (wrapper included)"),
              (axes[1], "solver_time", "solver-internal time"))  # fmt: skip
    for ax, attr, title in panels:
        for j, solver in enumerate(sorted({r.solver for r in mid})):
            hp = sorted({r.Hp for r in mid if r.solver == solver})
            med = [np.median([getattr(r, attr) for r in mid if r.solver == solver and r.Hp == h]) * 1e6 for h in hp]
            ax.plot(hp, med, marker="osD^v<>ph*X"[j % 11], color=plt.cm.tab20(j % 20), label=solver)
        ax.set_xlabel("prediction horizon Hp")
        ax.set_yscale("log")
        ax.set_title(f"Median {title} vs horizon (mid preset)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("microseconds")
    axes[0].legend(fontsize=7, ncol=2)
    p = out / "time_vs_horizon.png"
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    fig = accuracy_figure(summary)
    p = out / "accuracy_vs_time.png"
    fig.savefig(p, dpi=110)
    paths.append(p)
    return paths


#: Marker of each accuracy preset in :func:`accuracy_figure`.
PRESET_MARKERS = {"low": "v", "mid": "o", "high": "^"}


def accuracy_figure(summary: Sequence[dict[str, Any]]) -> Any:
    """Draw the worst first-move error against the median wall time: a colour per solver, a marker per preset.

    Parameters
    ----------
    summary : sequence of dict
        Rows with ``solver``, ``preset``, ``median_wall_us`` and ``max_first_move_error`` (NaN rows are left out).

    Returns
    -------
    matplotlib.figure.Figure
        Two legends (solvers, presets) outside the axes instead of a label at every point.
    """
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    fig = Figure(figsize=(9, 5), layout="constrained")
    ax = fig.subplots()
    solvers = sorted({s["solver"] for s in summary})
    colours = {name: plt.cm.tab20(j % 20) for j, name in enumerate(solvers)}
    for s in summary:
        err = float(s["max_first_move_error"])
        if err == err:
            ax.scatter(float(s["median_wall_us"]), max(err, 1e-16), marker=PRESET_MARKERS.get(s["preset"], "o"),
                       color=colours[s["solver"]], s=30)  # fmt: skip
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("median wall time per call [us]")
    ax.axhline(1e-4, color="gray", lw=0.8, ls="--")
    ax.set_ylabel("worst first-move error vs reference")
    ax.set_title("Accuracy vs time (each solver x preset; dashed: 1e-4)")
    ax.grid(True, which="both", alpha=0.3)
    by_solver = [Line2D([], [], ls="", marker="s", color=colours[name], label=name) for name in solvers]
    by_preset = [Line2D([], [], ls="", marker=m, color="black", label=f"{p} preset") for p, m in PRESET_MARKERS.items()]
    # figure legends "outside": the constrained layout makes room for them
    fig.legend(handles=by_solver, title="solver", fontsize=7, loc="outside right upper")
    fig.legend(handles=by_preset, title="accuracy", fontsize=7, loc="outside right lower")
    return fig
