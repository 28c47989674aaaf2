r"""Monte Carlo of the bounded fixed-time unicycle tracker under the Minilab's limits: measured settling vs the bound.

Two references of constant curvature (the class of the bound, ``docs/fixedtime_unicycle.md``
section 7): the straight line of thesis 5.4.1 (``v_d = 0.3 m/s``) and the circle of the
5.4.2 leader (``v_d = 0.2 m/s``, ``omega_d = 0.8 rad/s``, radius 0.25 m).  For each, ``--n``
initial poses (default 100, so 200 in all): positions uniform in a disc of radius ``R``
(2 m for the line, 1.5 m for the circle) around the reference's start, headings uniform
in ``[-pi, pi)``; the robot starts at rest.  Each pose is tracked by
:class:`dmpc.fixedtime.BoundedUnicycleTracking` (default gains, ``|v| <= 0.8 m/s``,
``|omega| <= 2 rad/s``) at 10 Hz on the exact unicycle (the robots as agents of
:func:`dmpc.simulate`, the plant clipping nothing it does not have to) and, for
``--n-continuous`` of them, in continuous time (step ``1e-3 s``).

Measured: the settling time of the pose error ``max(|p - p_d|, |wrap(theta - theta_d)|)``
at ``--tol`` (0.01 m and rad), the final error, the peak commands, the samples where the
turn-rate cap lowered the speed.  Compared with the bound of each start
(:meth:`~dmpc.fixedtime.pathframe.PathFrameLaw.settling_bound`, with ``3 h`` added at
10 Hz) and with the bound of the whole set (its supremum over a grid of the disc and of
the headings).

Outputs in ``--out`` (default ``docs/fixedtime/bounded``): ``montecarlo.csv`` (one row per
run), ``montecarlo_meta.json`` (parameters, versions, seed), ``montecarlo_table.md``,
``montecarlo.png``.

Usage::

    python experiments/bounded_unicycle_montecarlo.py                 # 200 poses at 10 Hz + 40 continuous
    python experiments/bounded_unicycle_montecarlo.py --quick         # a few poses
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

import dmpc
from dmpc import fixedtime as ft
from dmpc.errors import GainConditionWarning
from dmpc.experiment_cli import experiment_parser
from dmpc.fixedtime.pathframe import wrap_angle
from dmpc.io import to_jsonable, versions
from dmpc.metrics import settling_time

T = 0.1  # Minilab: 10 Hz
#: The two references: initial state (x, y, theta, v, omega), the disc radius of the starts, the horizon.
REFERENCES = {
    "line": {"x0": (0.0, 0.0, 0.0, 0.3, 0.0), "radius": 2.0, "t_final": 40.0,
             "what": "thesis 5.4.1 line, v_d = 0.3 m/s"},
    "circle": {"x0": (0.0, 0.0, 0.0, 0.2, 0.8), "radius": 1.5, "t_final": 40.0,
               "what": "thesis 5.4.2 leader circle, v_d = 0.2 m/s, omega_d = 0.8 rad/s (radius 0.25 m)"},
}  # fmt: skip


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a sibling temporary file and one rename (no half-written file)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def draw_poses(rng: np.random.Generator, n: int, radius: float, centre: np.ndarray) -> np.ndarray:
    """``n`` poses: positions uniform in the disc of ``radius`` around ``centre`` (2,), headings uniform."""
    r = radius * np.sqrt(rng.uniform(size=n))
    a = rng.uniform(-math.pi, math.pi, size=n)
    th = rng.uniform(-math.pi, math.pi, size=n)
    return np.column_stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a), th])


def set_bound(law: ft.PathFrameLaw, ref0: np.ndarray, radius: float, h: float) -> float:
    """Supremum of the bound over the disc of starts and every heading (a polar grid, 41 x 121 x 37)."""
    r = np.linspace(0.0, radius, 41)
    a = np.linspace(-math.pi, math.pi, 121)
    th = np.linspace(-math.pi, math.pi, 37)
    R, A, TH = np.meshgrid(r, a, th, indexing="ij")
    poses = np.column_stack([ref0[0] + (R * np.cos(A)).ravel(), ref0[1] + (R * np.sin(A)).ravel(), TH.ravel()])
    v = float(ref0[3])
    return float(np.max(law.settling_bound(poses, np.broadcast_to(ref0, (poses.shape[0], 5)), (v, v), h)))


def pose_error(res: Any) -> np.ndarray:
    """``max(|p - p_d|, |wrap(theta - theta_d)|)`` per sample and robot, (K, N)."""
    x, lead = res.x, res.x_leader
    pos = np.linalg.norm(x[..., :2] - lead[:, None, :2], axis=2)
    ang = np.abs(wrap_angle(x[..., 2] - lead[:, None, 2]))
    return np.maximum(pos, ang)


def run_reference(name: str, poses: np.ndarray, mode: str, tol: float) -> list[dict[str, Any]]:
    """Track the reference ``name`` from every pose (one team of independent robots); one row per robot."""
    spec = REFERENCES[name]
    tr = ft.BoundedUnicycleTracking()
    ref0 = np.asarray(spec["x0"], dtype=float)
    kw: dict[str, Any] = {"sample_period": T, "dt": T} if mode == "sampled" else {"dt": 1e-3}
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GainConditionWarning)
        res = tr.simulate(poses, ref0, spec["t_final"], **kw)
    wall = time.perf_counter() - start
    err = pose_error(res)
    bounds = tr.law.settling_bound(poses, np.broadcast_to(ref0, (poses.shape[0], 5)), (ref0[3], ref0[3]),
                                   T if mode == "sampled" else 0.0)  # fmt: skip
    capped = res.extras.get("capped")
    rows = []
    for i in range(poses.shape[0]):
        rows.append({
            "reference": name, "mode": mode, "index": i, "x0": poses[i, 0], "y0": poses[i, 1], "theta0": poses[i, 2],
            "initial_distance_m": float(np.hypot(poses[i, 0] - ref0[0], poses[i, 1] - ref0[1])),
            "tol": tol, "settling_time_s": settling_time(res.t, err[:, i], tol), "final_error": float(err[-1, i]),
            "peak_abs_v": float(np.max(np.abs(res.u[:, i, 0]))),
            "peak_abs_omega": float(np.max(np.abs(res.u[:, i, 1]))),
            "capped_samples": int(np.sum(capped[:, i])) if capped is not None else -1,
            "bound_s": float(bounds[i]), "runtime_s": wall / poses.shape[0],
        })  # fmt: skip
    return rows


def table(rows: list[dict[str, Any]], bounds: dict[str, dict[str, float]]) -> str:
    """Markdown table: per reference and mode, worst and median settling, worst ratio to the bound, the set bound."""
    lines = ["| reference | mode | runs | settled | median settling (s) | worst settling (s) | worst of settling / "
             "own bound | set bound (s) | peak abs v (m/s) | peak abs omega (rad/s) | final error (max) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name in REFERENCES:
        for mode in ("sampled", "continuous"):
            sel = [r for r in rows if r["reference"] == name and r["mode"] == mode]
            if not sel:
                continue
            st = np.array([r["settling_time_s"] for r in sel])
            ratio = np.array([r["settling_time_s"] / r["bound_s"] for r in sel])
            fin = np.isfinite(st)
            lines.append(
                f"| {name} | {'10 Hz' if mode == 'sampled' else 'continuous'} | {len(sel)} | {int(fin.sum())} | "
                f"{np.median(st):.2f} | {np.max(st):.2f} | {np.max(ratio):.3f} | {bounds[name][mode]:.2f} | "
                f"{max(r['peak_abs_v'] for r in sel):.3g} | {max(r['peak_abs_omega'] for r in sel):.3g} | "
                f"{max(r['final_error'] for r in sel):.1e} |"
            )
    return "\n".join(lines) + "\n"


def figure(rows: list[dict[str, Any]], bounds: dict[str, dict[str, float]], path: Path) -> None:
    """Measured settling against each start's bound, per reference (10 Hz and continuous)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.5), constrained_layout=True)
    axes = fig.subplots(1, len(REFERENCES))
    for ax, name in zip(np.atleast_1d(axes), REFERENCES, strict=True):
        for mode, marker, color in (("sampled", "o", "C0"), ("continuous", "x", "C1")):
            sel = [r for r in rows if r["reference"] == name and r["mode"] == mode]
            if sel:
                ax.plot([r["bound_s"] for r in sel], [r["settling_time_s"] for r in sel], marker, ms=4, color=color,
                        label=f"{'10 Hz' if mode == 'sampled' else 'continuous'} ({len(sel)} starts)")  # fmt: skip
        top = max(r["bound_s"] for r in rows if r["reference"] == name)
        ax.plot([0, top], [0, top], "k--", lw=1, label="settling = bound")
        ax.axvline(bounds[name]["sampled"], color="tab:red", ls=":", lw=1,
                   label=f"bound of the set (10 Hz) {bounds[name]['sampled']:.1f} s")  # fmt: skip
        ax.set_xlabel("settling bound of the start (s)")
        ax.set_ylabel("measured settling time (s)")
        ax.set_title(REFERENCES[name]["what"], fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Bounded fixed-time tracker, |v| <= 0.8 m/s, |omega| <= 2 rad/s: settling vs bound")
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = experiment_parser(__doc__, out="docs/fixedtime/bounded", quick="5 starts per reference, 2 continuous", seed=0)
    ap.add_argument("--n", type=int, default=100, help="starts per reference at 10 Hz (default 100: 200 in all)")
    ap.add_argument("--n-continuous", type=int, default=20, help="of those, run in continuous time too (default 20)")
    ap.add_argument("--tol", type=float, default=0.01, help="settling tolerance on the pose error (m and rad)")
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.n_continuous = 5, 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    law = ft.PathFrameLaw()
    rows: list[dict[str, Any]] = []
    bounds: dict[str, dict[str, float]] = {}
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        tqdm = None
    jobs = [(name, mode) for name in REFERENCES for mode in ("sampled", "continuous")]
    bar = tqdm(total=len(jobs), desc="bounded unicycle Monte Carlo") if tqdm else None
    for name in REFERENCES:
        spec = REFERENCES[name]
        ref0 = np.asarray(spec["x0"], dtype=float)
        poses = draw_poses(rng, args.n, spec["radius"], ref0[:2])
        bounds[name] = {"sampled": set_bound(law, ref0, spec["radius"], T), "continuous":
                        set_bound(law, ref0, spec["radius"], 0.0)}  # fmt: skip
        for mode, sel in (("sampled", poses), ("continuous", poses[: args.n_continuous])):
            if sel.shape[0]:
                rows += run_reference(name, sel, mode, args.tol)
            if bar:
                bar.update(1)
    if bar:
        bar.close()
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(out / "montecarlo.csv", buf.getvalue())
    meta = {"script": "experiments/bounded_unicycle_montecarlo.py", "seed": args.seed, "n": args.n,
            "n_continuous": args.n_continuous, "tol": args.tol, "sample_period": T, "references": REFERENCES,
            "law": law.describe(), "set_bounds": bounds, "versions": versions(), "dmpc": dmpc.__version__}  # fmt: skip
    write_atomic(out / "montecarlo_meta.json", json.dumps(to_jsonable(meta), indent=2))
    write_atomic(out / "montecarlo_table.md", table(rows, bounds))
    tmp_png = out / ".montecarlo.png.tmp.png"
    figure(rows, bounds, tmp_png)
    os.replace(tmp_png, out / "montecarlo.png")
    print(table(rows, bounds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
