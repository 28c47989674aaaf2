"""Run the three physics scenarios, save their results, and write the figures, animations and tables of docs/physics.md.

For each of ``physics-track``, ``physics-leader-follower`` and
``physics-swap`` (default parameters, or ``--set KEY=VALUE`` applied to every
scenario that declares the key): the results are saved with ``result.save``
under ``--results/<scenario>/<label>`` (refused when they exist, unless
``--overwrite``), the scenario's figures are written as PNG and the comparison
(``meta["comparison"]``) as a Markdown table into ``--out``, with the wall
time of every scenario in ``timings.json`` and the wall times of every run (``meta["timing"]``) in
``timings.md``; the top-view GIFs are made by
:mod:`experiments.physics_animations`.

Usage::

    python experiments/physics_report.py --out docs/physics --results results/physics --overwrite
    python experiments/physics_report.py --only physics-track --set t_final=10 --out /tmp/phys --results /tmp/phys/r
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

try:
    from experiments.physics_animations import ANIMATIONS, animate
except ModuleNotFoundError:  # run as a script: its own directory is on the path
    from physics_animations import ANIMATIONS, animate  # type: ignore[no-redef]

SCENARIOS = ("physics-track", "physics-leader-follower", "physics-swap")
#: Columns of the Markdown tables: key in the comparison -> header.
RUN_COLUMNS = {
    "settling_time_s": "settling (s)",
    "final_error_m": "final error (m)",
    "rms_error_m": "RMS error (m)",
    "min_distance_m": "min distance (m)",
    "peak_abs_v": "peak abs v (m/s)",
    "peak_abs_omega": "peak abs omega (rad/s)",
    "input_energy": "input energy",
    "band_m": "band, last 5 s (m)",
    "settling_bound": "settling bound (s)",
    "peak_wheel_torque_Nm": "peak torque (N m)",
    "saturated_share": "at torque limit",
    "peak_wheel_slip_m_s": "peak slip (m/s)",
    "peak_lateral_slip_m_s": "peak lateral slip (m/s)",
    "contact_pairs": "pairs in contact",
    "contact_steps": "contact (pair x ms)",
    "footprint_overlap_pairs": "footprint overlaps",
    "max_speed_step_m_s": "largest v step (m/s)",
    "speed_steps_beyond_motor": "v steps beyond the motors",
    "wheel_lag_rms_m_s": "wheel lag RMS (m/s)",
    "odometry_drift_m": "odometry drift (m)",
    "median_solve_ms": "median solve (ms)",
}
GAP_COLUMNS = {
    "max_position_gap_m": "max gap (m)",
    "rms_position_gap_m": "RMS gap (m)",
    "settling_time_change_s": "settling change (s)",
    "final_error_change_m": "final error change (m)",
    "rms_error_change_m": "RMS error change (m)",
}


def _cell(value: Any) -> str:
    if value is None or value == "":
        return ""
    if isinstance(value, float):
        if math.isnan(value):
            return "n/a"
        if math.isinf(value):
            return "never" if value > 0 else "-inf"
        if value == 0:
            return "0"
        return f"{value:.3g}" if abs(value) >= 1e-3 else f"{value:.1e}"
    return str(value)


def _gap_cell(column: str, value: Any) -> str:
    if column == "settling_time_change_s" and isinstance(value, float) and not math.isfinite(value):
        return "neither settles" if math.isnan(value) else ("no longer settles" if value > 0 else "now settles")
    return _cell(value)


def tables(comparison: Mapping[str, Any]) -> str:
    """Markdown tables of one scenario's ``meta["comparison"]``: the runs, then the kinematic-physical gaps."""
    runs = comparison["runs"]
    cols = [c for c in RUN_COLUMNS if any(c in row for row in runs.values())]
    lines = ["| run | " + " | ".join(RUN_COLUMNS[c] for c in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for label, row in runs.items():
        lines.append(f"| {label} | " + " | ".join(_cell(row.get(c, "")) for c in cols) + " |")
    gap = comparison["gap"]
    if gap:
        lines += [
            "",
            "| controller | " + " | ".join(GAP_COLUMNS.values()) + " |",
            "|---" * (len(GAP_COLUMNS) + 1) + "|",
        ]
        for ctrl, row in gap.items():
            lines.append(f"| {ctrl} | " + " | ".join(_gap_cell(c, row.get(c)) for c in GAP_COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def timing_table(results_by_scenario: Mapping[str, Mapping[str, Any]]) -> str:
    """Markdown table of the wall times of every run (``meta["timing"]``, see ``dmpc.scenarios.physics``)."""
    lines = [
        "| scenario | run | steps | N | run, wall (s) | run, CPU (s) | per step, wall (ms) | per step, CPU (ms) "
        "| plant step, median wall (ms) | plant step, median CPU (ms) | controllers, median wall (ms) |",
        "|---" * 11 + "|",
    ]
    for name, results in results_by_scenario.items():
        for label, r in results.items():
            t = r.meta.get("timing")
            if not t:
                continue
            keys = ("wall_s", "cpu_s", "per_step_ms", "cpu_per_step_ms", "plant_step_median_ms",
                    "plant_step_median_cpu_ms", "controllers_median_ms")  # fmt: skip
            cells = [t.get(k) for k in keys]
            lines.append(f"| {name} | {label} | {t['steps']} | {r.N} | " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


def _overrides(scenario: Any, items: Sequence[str]) -> dict[str, Any]:
    declared = {p.name: p for p in scenario.params}
    out = {}
    for item in items:
        key, _, text = item.partition("=")
        if key in declared:
            out[key] = declared[key].parse(text)
    return out


def _reload(directory: Path) -> dict[str, Any]:
    """Load a scenario's saved results in their run order and recompute their comparison."""
    import dmpc
    from dmpc.scenarios.physics import compare

    first = dmpc.load(next(p for p in sorted(directory.iterdir()) if p.is_dir()))
    order = list(first.meta["comparison"]["runs"])
    results = {label: dmpc.load(directory / label) for label in order}
    table = compare(results, float(first.meta["tol"]))
    for r in results.values():
        r.meta["comparison"] = table
    return results


def main(argv: Sequence[str] | None = None) -> int:
    from dmpc.experiment_cli import experiment_parser

    parser = experiment_parser(__doc__, out="results/physics/report", out_help="figures, animations and tables",
                               dpi=110, dpi_help="resolution of the PNG figures (>= 400 px a side)")  # fmt: skip
    parser.add_argument("--results", default="results/physics", help="saved results: DIR/<scenario>/<label>")
    parser.add_argument("--only", nargs="*", choices=SCENARIOS, help="scenarios to run (default all)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--overwrite", action="store_true", help="replace saved results")
    parser.add_argument("--from-results", action="store_true",
                        help="do not run: rebuild tables, figures and animations from the saved results")  # fmt: skip
    parser.add_argument("--no-animations", action="store_true")
    args = parser.parse_args(argv)
    from dmpc import scenarios

    out, saved = Path(args.out), Path(args.results)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    every: dict[str, Any] = {}
    timings_path = out / "timings.json"
    if timings_path.exists():
        timings.update(json.loads(timings_path.read_text()))
    for name in args.only or SCENARIOS:
        scenario = scenarios.get(name)
        if args.from_results:
            results = _reload(saved / name)
        else:
            start = time.perf_counter()
            results = scenario.run(**_overrides(scenario, args.overrides))
            timings[name] = time.perf_counter() - start
            for label, result in results.items():
                result.save(saved / name / label, overwrite=args.overwrite)
        for fname, fig in (scenario.figures(results) if scenario.figures else {}).items():
            fig.savefig(out / f"{fname}.png", dpi=args.dpi)
        every[name] = results
        comparison = next(iter(results.values())).meta["comparison"]
        (out / f"{name}.md").write_text(tables(comparison))
        print(f"{name}: {timings.get(name, float('nan')):.0f} s\n{tables(comparison)}")
        if not args.no_animations:
            for stem, (scen, labels, frame_every) in ANIMATIONS.items():
                if scen == name and all(label in results for label in labels):
                    path = animate({label: results[label] for label in labels}, out / f"{stem}.gif", every=frame_every,
                                   title=f"{name}: kinematic plant (left) and MuJoCo (right)")  # fmt: skip
                    print(f"{path}: {path.stat().st_size / 1024:.0f} kB")
    if timings:
        timings_path.write_text(json.dumps(timings, indent=2) + "\n")
    (out / "timings.md").write_text(timing_table(every))
    print(timing_table(every))
    return 0


if __name__ == "__main__":
    sys.exit(main())
