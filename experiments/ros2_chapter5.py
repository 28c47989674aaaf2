"""Thesis chapter 5 (section 5.4.2) on ROS 2 topics with simulated robots: the run, its figure and its numbers.

Runs ``dmpc ros2 up experiments/fleets/minilab-ros2.toml --sim`` (three
simulated Minilabs, the leader's controller, two NMPC followers and the
recorder, every message on ROS 2 topics over Cyclone DDS on loopback), or
reads a run made before (``--run DIR``), and writes

- ``<out>/ros2_chapter5.png``: the robots' paths in the world frame (m) with
  their formation places, and the formation error over time (m);
- ``<out>/ros2_chapter5.json``: the formation error (start, last 100 steps'
  maximum), the odometry-in to cmd_vel-out latency per agent (p50, p99),
  message ages and the run's metadata (versions, run id, steps).

Usage::

    python experiments/ros2_chapter5.py --out docs/figures --steps 300 --results results/ros2/chapter5
    python experiments/ros2_chapter5.py --run results/ros2/ch5 --out /tmp/fig     # an earlier run
"""

from __future__ import annotations

import json
import os
import random
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FLEET = ROOT / "experiments" / "fleets" / "minilab-ros2.toml"


def summary(res) -> dict:
    """Return the numbers of a run: formation error, latency per agent, message ages."""
    from dmpc.io import versions

    err = res.tracking_error()
    lat = res.extras["odom_latency"]
    out = {
        "steps": int(res.steps),
        "formation_error_start_m": float(err[0]),
        "formation_error_last100_max_m": float(np.nanmax(err[-100:])),
        "formation_error_final_m": float(err[-1]),
        "latency_ms": {
            f"agent {i}": {
                "p50": float(np.nanpercentile(lat[:, i], 50) * 1e3),
                "p99": float(np.nanpercentile(lat[:, i], 99) * 1e3),
            }
            for i in range(res.N)
        },
        "solve_ms_median": float(np.nanmedian(res.solve_time) * 1e3),
        "message_ages_steps": {str(k): int(v) for k, v in res.age_histogram().items()},
        "watchdog_steps": int(np.nansum(res.extras["watchdog"])),
        "odometry_refused": int(np.nansum(res.extras["odom_refused"])),
        "run_id": res.meta.get("runtime", {}).get("run_id"),
        "versions": versions(),
    }
    return out


def figure(res, path: Path) -> None:
    """Paths in the world frame with the formation places, and the formation error over time."""
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.6), gridspec_kw={"width_ratios": [1.1, 1]})
    lead = res.leader
    ax.plot(lead[:, 0], lead[:, 1], "k-", lw=1.5, label="leader minilab3 (measured)")
    off = res.offsets
    for i, color in zip(range(res.N), ("tab:blue", "tab:orange")):
        ax.plot(res.x[:, i, 0], res.x[:, i, 1], color=color, lw=1.2, label=f"follower minilab{i + 1}")
        ax.plot(res.x[0, i, 0], res.x[0, i, 1], "o", color=color)
        place = lead[:, :2] + off[i]
        ax.plot(place[-60:, 0], place[-60:, 1], ":", color=color, lw=1.0)
    ax.plot(lead[0, 0], lead[0, 1], "ko")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title("paths in the world frame (dots: start; dotted: formation places)", fontsize=9)
    err = res.tracking_error()
    ax2.semilogy(res.t, np.maximum(err, 1e-6), "k-")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("formation error max_i |y_i - delta_i - y_0| (m)")
    ax2.grid(alpha=0.3, which="both")
    ax2.set_title("formation error (all traffic on ROS 2 topics, 10 Hz)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    from dmpc.experiment_cli import experiment_parser

    parser = experiment_parser(__doc__, out="results/ros2", out_help="where the PNG and JSON go")
    parser.add_argument("--run", type=Path, default=None, help="an earlier run's bag directory (skip the run)")
    parser.add_argument(
        "--results",
        type=Path,
        default=Path("results/ros2/chapter5"),
        help="where the run goes (its bag and record; replaced)",
    )
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--physics", choices=("kinematic", "mujoco"), default="kinematic")
    args = parser.parse_args(argv)
    import dmpc

    args.out.mkdir(parents=True, exist_ok=True)
    if args.run is None:
        from dmpc.ros2.launch import ros2_up

        os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 200)))
        res = ros2_up(FLEET, steps=args.steps, out=args.results, sim=True, physics=args.physics, overwrite=True)
    else:
        res = dmpc.load(args.run / "record")
    figure(res, args.out / "ros2_chapter5.png")
    numbers = summary(res)
    (args.out / "ros2_chapter5.json").write_text(json.dumps(numbers, indent=2, default=str))
    print(json.dumps({k: v for k, v in numbers.items() if k != "versions"}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
