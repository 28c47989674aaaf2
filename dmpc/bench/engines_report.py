"""The engines benchmark in the report: its figure, its section and its rows of the targets table.

:func:`section` reads what :mod:`dmpc.bench.engines` wrote (``team.csv``, ``engines.json``) and returns
the report's section and target rows; ``dmpc bench`` adds them to the report it writes when the
directory is there (``<report>/engines``), and :func:`write_report` puts them into an existing report.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

__all__ = ["HEADING", "TARGETS", "figure", "section", "write_report"]

HEADING = "Team engines (dmpc): the array engine against the per-agent loop, and a Monte Carlo study as one batch"
#: The targets of the array engine: CPU us per agent-step, speed-up over per-agent DAQP, peak memory, batch speed-up;
#: and of the per-agent loop with DAQP at N = 1000 (what every runtime process runs): CPU us per agent-step.
TARGETS = {"cpu_us": 5.0, "speedup": 10.0, "peak_mb": 400.0, "mc_speedup": 30.0, "agents_cpu_us": 60.0}


def _verdict(ok: bool, factor: float) -> str:
    return "met" if ok else f"not met: a factor {factor:.2f} from the goal"


def figure(rows: list[dict[str, Any]], path: Path) -> Path:
    """CPU time per agent-step against N for both engines (log-log, p10-p90 band) and peak memory; save as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, mem) = plt.subplots(1, 2, figsize=(11, 4.5))
    styles = {"arrays": ("tab:blue", "array engine (compiled kernel)"),
              "agents": ("tab:orange", "per-agent loop, DAQP (engine='agents')")}  # fmt: skip
    for engine, (color, label) in styles.items():
        mine = sorted((r for r in rows if r["engine"] == engine), key=lambda r: int(r["N"]))
        if not mine:
            continue
        n = [int(r["N"]) for r in mine]
        ax.plot(n, [float(r["cpu_us_per_agent_step"]) for r in mine], "o-", color=color, label=label)
        ax.fill_between(n, [float(r["cpu_p10"]) for r in mine], [float(r["cpu_p90"]) for r in mine], color=color,
                        alpha=0.2)  # fmt: skip
        mem.plot(n, [float(r["peak_rss_mb"]) for r in mine], "o-", color=color, label=label)
    ax.axhline(TARGETS["cpu_us"], color="gray", ls="--", label=f"target: {TARGETS['cpu_us']:g} us (array engine)")
    ax.set(xscale="log", yscale="log", xlabel="agents N", ylabel="CPU time per agent-step (us, median; p10-p90)",
           title="one whole step, recording included")  # fmt: skip
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    mem.axhline(TARGETS["peak_mb"], color="gray", ls="--", label=f"target at N = 10,000: {TARGETS['peak_mb']:g} MB")
    mem.set(xscale="log", xlabel="agents N", ylabel="peak resident memory of the run (MB)",
            title="whole process (interpreter, libraries, team, record)")  # fmt: skip
    mem.grid(True, which="both", alpha=0.3)
    mem.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _read(directory: Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    with open(directory / "team.csv") as f:
        rows = list(csv.DictReader(f))
    meta = json.loads((directory / "engines.json").read_text())
    return rows, meta


def section(directory: Path, link: str = "engines") -> tuple[tuple[str, str], list[str]]:
    """Return ``((heading, markdown), target_rows)`` from the files of :mod:`dmpc.bench.engines` in ``directory``.

    Parameters
    ----------
    directory : Path
        Where the benchmark wrote ``team.csv`` and ``engines.json``.
    link : str
        The directory's path relative to the report (for its links and the figure).
    """
    rows, meta = _read(directory)
    by = {(int(r["N"]), r["engine"]): r for r in rows}
    sizes = sorted({int(r["N"]) for r in rows})
    p = meta["parameters"]
    env = meta["environment"]
    lines = [
        "Both engines of `dmpc.simulate` run the same team: planar double integrators, Hp = 10, Hu = 5, |u| <= 1, "
        "|du| <= 0.2, a two-way ring with one chord, a moving leader pinned to every 10th agent (with preview). "
        "The array engine solves with the compiled kernel (what `dmpc.simulate` chooses for this team), the "
        'per-agent loop (`engine="agents"`) with DAQP. A step is timed whole (messages, references, vectors, '
        "solves, fallback, plant, commit, record) and divided by N; CPU time of the process (`time.process_time`), "
        f"median over the steps of every run but its first {p['warmup_steps']} ({p['steps']} steps per run), with "
        "the 10th-90th percentiles; each run is a process of its own (its peak memory is its own), one BLAS thread, "
        "the engines alternating at every size, so each ratio is measured side by side. "
        f"Measured {env.get('date', '')} on a shared machine ({env.get('cpu', '')}, {env.get('cores', '')} cores); "
        f"data in [`{link}/`]({link}/team.csv) ([`team_steps.csv`]({link}/team_steps.csv), "
        f"[`engines.json`]({link}/engines.json)); `{meta.get('command', 'python -m dmpc.bench.engines')}`.\n",
        f"![CPU time per agent-step against N, both engines; peak memory]({link}/engines.png)\n",
        "| N | array engine: CPU us/agent-step (p10-p90) | per-agent DAQP: CPU us/agent-step (p10-p90) | ratio | "
        "wall us/agent-step (arrays, agents) | peak RSS MB (arrays, agents) | runs |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for N in sizes:
        a, g = by.get((N, "arrays")), by.get((N, "agents"))

        def cell(r: dict[str, Any] | None) -> str:
            if r is None:
                return "-"
            return f"{float(r['cpu_us_per_agent_step']):.2f} ({float(r['cpu_p10']):.2f}-{float(r['cpu_p90']):.2f})"

        ratio = f"{float(g['cpu_us_per_agent_step']) / float(a['cpu_us_per_agent_step']):.0f}x" if a and g else "-"
        wall = ", ".join(f"{float(r['wall_us_per_agent_step']):.1f}" if r else "-" for r in (a, g))
        rss = ", ".join(f"{float(r['peak_rss_mb']):.0f}" if r else "-" for r in (a, g))
        runs = ", ".join(str(r["runs"]) if r else "-" for r in (a, g))
        lines.append(f"| {N} | {cell(a)} | {cell(g)} | {ratio} | {wall} | {rss} | {runs} |")
    agree = meta.get("arrays_vs_agents_max_output_difference", {})
    if agree:
        worst = max(agree.values())
        lines.append(f"\nThe two engines' outputs agree within {worst:.1e} over these runs (compared up to N = 200; "
                     "the property tests compare random teams with loss, delay, dropout, plans and bounds at "
                     "1e-9).")  # fmt: skip
    mc = meta["montecarlo"]
    mp = p["montecarlo"]
    lines += [
        f"\n**Monte Carlo as one batch.** `{mp['scenario']}` (Hp = {mp['Hp']}, Hu = {mp['Hu']}, {mp['steps']} steps, "
        f"initial states {mp['x0']}, solver {mp['solver']}) over {mc['runs']} runs: one "
        "`dmpc.studies.simulate_batch` call against separate `dmpc.simulate` calls (on the array engine, which "
        '`dmpc.simulate` now chooses for this team) and against the per-agent loop (`engine="agents"`), in '
        f"{mp['rounds']} rounds (a batch, then a quarter of each kind of separate call); whole calls timed "
        "(validation, teams, runs, results); the batch's time is the median of its calls, the separate calls' "
        "the sum of all.\n",
        "| runs | batch CPU s (wall) | separate calls CPU s (wall) | ratio | per-agent loop CPU s (wall) | ratio | "
        "largest state difference (separate, per-agent) |",
        "|---:|---:|---:|---:|---:|---:|---:|",
        f"| {mc['runs']} | {mc['batch_cpu_s']:.2f} ({mc['batch_wall_s']:.2f}) | {mc['separate_cpu_s']:.1f} "
        f"({mc['separate_wall_s']:.1f}) | {mc['separate_cpu_ratio']:.0f}x | {mc['separate-agents_cpu_s']:.1f} "
        f"({mc['separate-agents_wall_s']:.1f}) | {mc['separate-agents_cpu_ratio']:.0f}x | "
        f"{mc['max_difference_separate']:.1e}, {mc['max_difference_separate-agents']:.1e} |",
    ]
    targets = []
    goal = TARGETS
    for N in (1000, 10000):
        a, g = by.get((N, "arrays")), by.get((N, "agents"))
        if a is None:
            continue
        cpu = float(a["cpu_us_per_agent_step"])
        verdict = _verdict(cpu <= goal["cpu_us"], cpu / goal["cpu_us"])
        targets.append(f"| array engine <= {goal['cpu_us']:g} us CPU per agent-step at N = {N} (recording "
                       f"included) | {cpu:.2f} us | {verdict} |")  # fmt: skip
        if g is not None:
            s = float(g["cpu_us_per_agent_step"]) / cpu
            verdict = _verdict(s >= goal["speedup"], goal["speedup"] / s)
            targets.append(f"| array engine >= {goal['speedup']:g}x faster than `engine=\"agents\"` with DAQP, "
                           f"N = {N} (CPU, same run) | {s:.0f}x | {verdict} |")  # fmt: skip
    g = by.get((1000, "agents"))
    if g is not None:
        cpu = float(g["cpu_us_per_agent_step"])
        verdict = _verdict(cpu <= goal["agents_cpu_us"], cpu / goal["agents_cpu_us"])
        targets.append(f"| per-agent loop (`engine=\"agents\"`) with DAQP <= {goal['agents_cpu_us']:g} us CPU per "
                       f"agent-step at N = 1000 | {cpu:.1f} us | {verdict} |")  # fmt: skip
    a = by.get((10000, "arrays"))
    if a is not None:
        mb = float(a["peak_rss_mb"])
        targets.append(f"| array engine: peak memory at N = 10000 <= {goal['peak_mb']:g} MB | {mb:.0f} MB | "
                       f"{_verdict(mb <= goal['peak_mb'], mb / goal['peak_mb'])} |")  # fmt: skip
    s = mc["separate_cpu_ratio"]
    verdict = _verdict(s >= goal["mc_speedup"], goal["mc_speedup"] / s)
    targets.append(f"| {mc['runs']}-run Monte Carlo of `thesis-ch3-si` as one batch >= {goal['mc_speedup']:g}x "
                   f"faster than {mc['runs']} separate `dmpc.simulate` calls (CPU) | {s:.0f}x (against the per-agent "
                   f"loop: {mc['separate-agents_cpu_ratio']:.0f}x) | {verdict} |")  # fmt: skip
    return (HEADING, "\n".join(lines)), targets


def _our_row(line: str) -> bool:
    """Whether a line of the targets table is one of this benchmark's rows."""
    return line.startswith(("| array engine", "| per-agent loop")) or (
        line.startswith("| ") and "Monte Carlo of `thesis-ch3-si`" in line
    )


def write_report(directory: Path, report: Path) -> Path:
    """Put the section and target rows of ``directory`` into the report ``report`` (replacing earlier ones)."""
    link = Path(directory).resolve().relative_to(Path(report).resolve().parent).as_posix()
    (heading, body), rows = section(Path(directory), link)
    text = Path(report).read_text()
    block = f"## {heading}\n\n{body}\n\n"
    lines = text.split("\n")
    start = next((i for i, line in enumerate(lines) if line == f"## {heading}"), None)
    if start is not None:  # replace the earlier section, up to the next one
        end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
        lines[start:end] = [*block.rstrip("\n").split("\n"), ""]
    else:  # before the targets table
        at = next((i for i, line in enumerate(lines) if line.startswith("## Targets")), len(lines))
        lines[at:at] = [*block.rstrip("\n").split("\n"), ""]
    table = next(i for i, line in enumerate(lines) if line.startswith("## Targets"))
    ours = [i for i in range(table, len(lines)) if _our_row(lines[i])]
    for i in reversed(ours):
        del lines[i]
    last = next(i for i in range(table, len(lines)) if lines[i].startswith("|") and not lines[i + 1].startswith("|"))
    lines[last + 1 : last + 1] = rows
    Path(report).write_text("\n".join(lines))
    return Path(report)
