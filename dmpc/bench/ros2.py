"""The ROS 2 latency section of the benchmark report, from ``benchmarks/ros2_latency.py``'s committed numbers.

``benchmarks/ros2_latency.py --out docs/benchmarks/ros2/latency.json`` measures
(it runs fleets of processes for a minute or two, so ``dmpc bench`` does not
rerun it); :func:`ros2_report` turns that file into the report's section and
its row of the targets table, each time the report is written.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["ROS2_HEADING", "TARGET_P99_MS", "ros2_report", "ros2_section_from", "splice_report"]

#: Heading of the section (the tests look for its first words).
ROS2_HEADING = "ROS 2: odometry-in to cmd_vel-out latency per agent (dmpc)"
#: The goal: p99 of every agent of the 3-robot fleet at 10 Hz, milliseconds.
TARGET_P99_MS = 20.0

_CASES = {
    "fleet3": "thesis chapter 5: 2 NMPC followers + the leader on 3 simulated robots (a process each, 50 Hz odometry)",
    "fleet20": "19 RTI followers on a ring + the leader on 20 simulated robots (one process, 20 Hz odometry)",
}


def _fmt(value: Any, digits: int = 2) -> str:
    return "n/a" if value is None else f"{float(value):.{digits}f}"


def ros2_report(doc: dict[str, Any]) -> tuple[tuple[str, str], list[str]]:
    """Return the section ``(heading, markdown)`` and the targets rows of ``benchmarks/ros2_latency.py``'s numbers."""
    from solvers.bench.report import markdown_table

    machine = doc.get("machine", {})
    text = (
        "Each agent of a ROS 2 fleet (`dmpc ros2 agent`) measures, every step, the time from the arrival of the "
        "odometry sample its state came from (taken off DDS by its wire's thread) to its next `cmd_vel` going out: "
        "the ROS 2 transport, the loop's bookkeeping, the reference, the RTI solve, the command's clamping and DDS "
        'write (`extras["odom_latency"]` of the recorded result; the leader, which runs a tracking law, reports '
        "its own at exit). Everything runs on this machine, one process per agent, the leader and the recorder, "
        "Cyclone DDS on loopback, a fleet at 10 Hz, with the other jobs of the shared machine going on: its load "
        "average is given with each case, before and after (20 robots are 22 Python processes on the 2 cores, "
        "which load the machine themselves: their tail is the time an agent waits for a core). "
        f"Machine: {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores, "
        f"Python {machine.get('python', '?')}. Measured by `benchmarks/ros2_latency.py` (not a timed test); "
        "numbers in `ros2/latency.json`.\n\n"
    )
    rows, targets = [], []
    for r in doc.get("results", []):
        every, leader = r.get("latency_all_agents", {}), r.get("latency_leader") or {}
        per = r.get("latency_per_agent", {})
        worst = max((a.get("p99_ms", 0.0) for a in per.values()), default=None)
        rows.append({
            "case": r["case"], "what": _CASES.get(r["case"], ""), "steps": r["steps"],
            "load (1 min)": f"{r['load_average_before'][0]:.1f} -> {r['load_average_after'][0]:.1f}",
            "agents p50 (ms)": _fmt(every.get("p50_ms")), "agents p99 (ms)": _fmt(every.get("p99_ms")),
            "worst agent p99 (ms)": _fmt(worst), "leader p50 / p99 (ms)":
                f"{_fmt(leader.get('p50_ms'))} / {_fmt(leader.get('p99_ms'))}",
            "RTI solve median (ms)": _fmt(r["solve_ms"]["median"]),
            "formation error, last 100 steps (m)": _fmt(r["formation_error_last100_max_m"], 4),
        })  # fmt: skip
        if r["case"] == "fleet3" and worst is not None:
            verdict = "met" if worst <= TARGET_P99_MS else f"not met: a factor {worst / TARGET_P99_MS:.2f} above"
            targets.append(f"| ROS 2, 3-robot fleet at 10 Hz: every agent's odometry-in to cmd_vel-out p99 <= "
                           f"{TARGET_P99_MS:g} ms | **{worst:.1f} ms** (load {r['load_average_before'][0]:.1f}) | "
                           f"{verdict} |")  # fmt: skip
    return (ROS2_HEADING, text + markdown_table(rows)), targets


def ros2_section_from(path: str | Path) -> tuple[list[tuple[str, str]], list[str]]:
    """Return ``([section], targets)`` from a ``latency.json`` (nothing when the file is absent)."""
    file = Path(path)
    if not file.exists():
        return [], []
    section, targets = ros2_report(json.loads(file.read_text()))
    return [section], targets


def splice_report(readme: str | Path, doc: dict[str, Any]) -> None:
    """Put the ROS 2 section and target row of ``doc`` into a written report (what ``dmpc bench`` would write).

    The section replaces an earlier one, or goes before the targets table; the target row replaces an
    earlier ROS 2 row, or ends the table.  Used by ``benchmarks/ros2_latency.py --report`` so that the
    committed report holds the new numbers without rerunning the solver benchmark.
    """
    path = Path(readme)
    text = path.read_text()
    (heading, body), targets = ros2_report(doc)
    section = f"\n## {heading}\n\n{body}\n"
    start = text.find(f"\n## {heading}\n")
    if start >= 0:
        end = text.find("\n## ", start + 1)
        text = text[:start] + section + text[end:]
    else:
        at = text.find("\n## Targets: ")
        text = text[:at] + section + text[at:] if at >= 0 else text + section
    lines = [line for line in text.split("\n") if not line.startswith("| ROS 2, 3-robot fleet")]
    try:
        head = next(i for i, line in enumerate(lines) if line.startswith("## Targets: "))
        end = next(i for i in range(head + 1, len(lines)) if lines[i].startswith("|") and
                   (i + 1 == len(lines) or not lines[i + 1].startswith("|")))  # fmt: skip
        lines[end + 1 : end + 1] = targets
    except StopIteration:
        pass
    path.write_text("\n".join(lines))
