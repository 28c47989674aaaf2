"""Odometry-in to cmd_vel-out latency of dmpc's ROS 2 agents, per agent, p50 and p99 (not a timed test).

Each agent measures, every step, the time from the arrival of the odometry
sample its state came from (taken by the DDS wire's thread) to its next
``cmd_vel`` going out: everything on its path, the ROS 2 transport, the
scheduler's bookkeeping, the reference, the RTI solve and the command's
clamping and DDS write (``extras["odom_latency"]`` of the recorded result; the
leader prints its own at exit).  Two cases, one after the other in one run:

- ``fleet3``: thesis chapter 5 (``experiments/fleets/minilab-ros2.toml``): two
  NMPC followers and the leader on three simulated robots (one process per
  robot, 50 Hz odometry), the recorder: ``dmpc ros2 up --sim``;
- ``fleet20``: 20 simulated robots (all in one process, 20 Hz odometry): 19 RTI
  followers on a ring (each hears two neighbours) in formation around the
  leader, one process per agent, the recorder.

Everything runs on this machine on loopback; the machine's load average, CPU
and versions go into the output with the numbers.

Usage::

    python benchmarks/ros2_latency.py --out results/ros2_latency.json                 # both cases
    python benchmarks/ros2_latency.py --report docs/benchmarks     # the committed numbers and report section
    python benchmarks/ros2_latency.py --cases fleet3 --steps 300
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CH5 = ROOT / "experiments" / "fleets" / "minilab-ros2.toml"


def fleet20_text(followers: int = 19) -> str:
    """Return a fleet file of ``followers`` RTI unicycles on a ring around a circling leader (20 robots in all)."""
    ring = np.zeros((followers, followers))
    for i in range(followers):
        ring[i, (i - 1) % followers] = ring[i, (i + 1) % followers] = 1.0
    lines = [
        'name = "ros2-bench-20"', "steps = 300", "rate = 10.0", "max_age = 5",
        "[topology]", 'kind = "fixed"', f"graphs = {ring.astype(int).tolist()}",
        "[controllers.nmpc]", 'type = "UnicycleNMPC"', "T = 0.1", "Hp = 10", 'method = "rti"',
    ]  # fmt: skip
    for i in range(followers):
        a = 2 * math.pi * i / followers
        place = (1.6 * math.cos(a), 1.6 * math.sin(a))
        start = (2.4 * math.cos(a), 2.4 * math.sin(a), a + math.pi / 2)
        lines += ["[[agents]]", 'controller = "nmpc"', f'namespace = "robot{i + 1}"', f"x0 = {list(start)}",
                  f"offset = {list(place)}", "pinning = 1.0"]  # fmt: skip
    lines += ["[leader]", 'namespace = "leader"', 'kind = "unicycle"', "v = 0.2", "omega = 0.8",
              "pose = [0.0, 0.0, 0.0]", "[ros2]", "watchdog = 0.5", "start_timeout = 60.0",
              "[ros2.discovery]", 'interface = "lo"', "multicast = false", 'peers = ["127.0.0.1"]']  # fmt: skip
    return "\n".join(lines) + "\n"


def _percentiles(values: np.ndarray) -> dict[str, float]:
    v = values[np.isfinite(values)]
    if not v.size:
        return {"count": 0}
    return {"count": int(v.size), "p50_ms": float(np.percentile(v, 50) * 1e3),
            "p99_ms": float(np.percentile(v, 99) * 1e3), "max_ms": float(v.max() * 1e3)}  # fmt: skip


def _leader_latency(log: Path) -> dict[str, Any] | None:
    for line in log.read_text(errors="replace").splitlines():
        if "odometry-in to cmd_vel-out" in line:
            parts = line.split(":")[-1].replace("ms", "").split(",")
            vals = {p.split()[0]: float(p.split()[1]) for p in parts}
            return {"p50_ms": vals["p50"], "p99_ms": vals["p99"], "max_ms": vals["max"]}
    return None


def run_case(name: str, steps: int, workdir: Path) -> dict[str, Any]:
    """Run one case and return its latency per agent (p50, p99), solve times and the formation error."""
    import dmpc
    from dmpc.ros2.launch import ros2_up

    out = workdir / name
    load_before = os.getloadavg()
    t = time.monotonic()
    robots = None
    if name == "fleet3":
        res = ros2_up(CH5, steps=steps, out=out, sim=True, say=lambda *_: None)
    else:
        fleet = workdir / "fleet20.toml"
        fleet.write_text(fleet20_text())
        names = [f"robot{i + 1}" for i in range(19)] + ["leader"]
        robots = subprocess.Popen([sys.executable, "-m", "dmpc.cli", "ros2", "robot", *names, "--fleet", str(fleet),
                                   "--rate", "20"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  start_new_session=True)  # fmt: skip
        try:
            res = ros2_up(fleet, steps=steps, out=out, sim=False, say=lambda *_: None)
        finally:
            robots.terminate()
            robots.wait(timeout=10)
    wall = time.monotonic() - t
    lat = res.extras["odom_latency"]
    per_agent = {f"agent {i}": _percentiles(lat[:, i]) for i in range(res.N)}
    every = _percentiles(lat.reshape(-1))
    err = res.tracking_error()
    return {
        "case": name, "agents": res.N, "robots": res.N + 1, "steps": res.steps, "wall_s": wall,
        "load_average_before": load_before, "load_average_after": os.getloadavg(),
        "latency_per_agent": per_agent, "latency_all_agents": every,
        "latency_leader": _leader_latency(out / "logs" / "leader.log"),
        "solve_ms": {"median": float(np.nanmedian(res.solve_time) * 1e3),
                     "p99": float(np.nanpercentile(res.solve_time, 99) * 1e3)},
        "step_ms_median": float(np.nanmedian(res.extras["step_time"]) * 1e3),
        "odom_lateness_ms_median": float(np.nanmedian(res.extras["odom_lateness"]) * 1e3),
        "message_ages_steps": {str(k): int(v) for k, v in res.age_histogram().items()},
        "formation_error_last100_max_m": float(np.nanmax(err[-100:])),
        "watchdog_steps": int(np.nansum(res.extras["watchdog"])),
        "fallbacks": int(res.fallback.sum()), "versions": res.meta.get("versions"),
        "dmpc": dmpc.__version__,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Run the cases and print (and write) their numbers."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", default="fleet3,fleet20", help="comma-separated: fleet3, fleet20")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--out", type=Path, default=None, help="write the numbers as JSON here")
    parser.add_argument(
        "--report",
        type=Path,
        default=None,
        help="a benchmark report directory (docs/benchmarks): write ros2/latency.json there and put "
        "the section and target row into its README.md",
    )
    args = parser.parse_args(argv)
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 200)))
    machine = {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
               "python": platform.python_version(), "platform": platform.platform()}  # fmt: skip
    try:
        with open("/proc/cpuinfo") as fh:
            machine["cpu"] = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    results = []
    with tempfile.TemporaryDirectory(prefix="dmpc-ros2-bench-") as tmp:
        for case in [c.strip() for c in args.cases.split(",") if c.strip()]:
            if case not in ("fleet3", "fleet20"):
                parser.error(f"unknown case {case!r}")
            results.append(run_case(case, args.steps, Path(tmp)))
            r = results[-1]
            print(f"{case}: {r['agents']} agents, {r['steps']} steps, load {r['load_average_before'][0]:.1f}: "
                  f"latency all agents p50 {r['latency_all_agents']['p50_ms']:.2f} ms, "
                  f"p99 {r['latency_all_agents']['p99_ms']:.2f} ms; leader {r['latency_leader']}; "
                  f"solve median {r['solve_ms']['median']:.2f} ms; formation error (last 100) "
                  f"{r['formation_error_last100_max_m']:.4f} m")  # fmt: skip
    doc = {"machine": machine, "results": results}
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(doc, indent=2, default=str))
    if args.report is not None:
        from dmpc.bench.ros2 import splice_report

        (args.report / "ros2").mkdir(parents=True, exist_ok=True)
        (args.report / "ros2" / "latency.json").write_text(json.dumps(doc, indent=2, default=str))
        splice_report(args.report / "README.md", json.loads(json.dumps(doc, default=str)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
