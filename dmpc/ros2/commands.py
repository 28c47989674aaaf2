"""The ``dmpc ros2`` commands, wired into :mod:`dmpc.cli`.

::

    dmpc ros2 robot NAME [--x0 X,Y,THETA] [--physics kinematic|mujoco] [--rate HZ]   # a simulated base
    dmpc ros2 agent FLEET --id I                  # agent I's controller on its robot (--id leader: the leader's)
    dmpc ros2 record FLEET --out DIR              # the recorder: DIR is a rosbag2, DIR/record the result
    dmpc ros2 up FLEET --steps N --out DIR [--sim]   # every agent, the leader and the recorder here

This module imports nothing heavy: each command imports what it runs.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from typing import Any

__all__ = ["add_parsers", "ros2_command"]


def _pose(text: str) -> tuple[float, float, float]:
    parts = [p for p in text.replace(" ", "").split(",") if p]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,THETA (three numbers), got {text!r}") from None
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected X,Y,THETA (three numbers), got {text!r}")
    return values  # type: ignore[return-value]


def add_parsers(sub: Any) -> None:
    """Add ``ros2`` (``robot``, ``agent``, ``record``, ``up``) to the ``dmpc`` command line."""
    ros2 = sub.add_parser("ros2", help="ROS 2 robots: simulated bases, agents on robots, the recorder, a whole fleet")
    rsub = ros2.add_subparsers(dest="ros2_command", metavar="ACTION")
    rsub.required = True
    robot = rsub.add_parser("robot", help="a simulated robot speaking ROS 2 as a base: /NAME/cmd_vel in, "
                                          "/NAME/odom and /NAME/pose2d out")  # fmt: skip
    robot.add_argument(
        "name",
        metavar="NAME",
        nargs="+",
        help="its namespace (e.g. minilab1); several names run several robots in one process",
    )
    robot.add_argument(
        "--x0",
        type=_pose,
        default=None,
        help="world pose at the start, X,Y,THETA (default 0,0,0; write --x0=-1,2,0 when X < 0)",
    )
    robot.add_argument("--physics", choices=("kinematic", "mujoco"), default="kinematic",
                       help="exact unicycle (default) or the Minilab in MuJoCo")  # fmt: skip
    robot.add_argument("--rate", type=float, default=50.0, help="odometry rate, Hz (default 50)")
    robot.add_argument(
        "--fleet",
        type=Path,
        default=None,
        help="take the domain, discovery, frames, limits and topics of member NAME from this fleet file",
    )
    robot.add_argument("--domain", type=int, default=None, help="ROS domain (default: the fleet's, else ROS_DOMAIN_ID)")
    robot.add_argument("--loopback", action="store_true", help="discover on loopback only (no multicast)")
    robot.add_argument("--v-max", type=float, default=None, help="its own speed limit, m/s (default 0.8)")
    robot.add_argument("--omega-max", type=float, default=None, help="its own turn-rate limit, rad/s (default 2)")
    robot.add_argument("--cmd-timeout", type=float, default=0.5, help="stop after this long without cmd_vel, s")
    robot.add_argument(
        "--odom-origin",
        type=_pose,
        default=None,
        help="world pose of its odometry frame, X,Y,THETA (default: odometry poses are world poses; write "
        "--odom-origin=-1,2,0 when X < 0)",
    )
    robot.add_argument("--twist-stamped", action="store_true", help="take geometry_msgs/TwistStamped commands")
    robot.add_argument("--drive", choices=("diff", "omni"), default="diff", help="differential or omnidirectional")
    robot.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    for name, help_ in (("agent", "one agent's controller on its robot (--id leader: the leader's controller)"),
                        ("record", "the recorder: every odom, cmd_vel and dmpc topic into DIR (a rosbag2) and "
                                   "DIR/record (the result)")):  # fmt: skip
        p = rsub.add_parser(name, help=help_)
        p.add_argument("file", metavar="FLEET", type=Path, help="fleet file with a [ros2] table (docs/ros2.md)")
        p.add_argument("--steps", type=int, default=None, help="override the file's number of steps")
        p.add_argument("--run-id", default=None, help="the run's identity (default: the leader's)")
        p.add_argument("--ready", type=Path, default=None, help=argparse.SUPPRESS)
        if name == "agent":
            p.add_argument("--id", dest="member", required=True, help="agent index, or 'leader'")
            p.add_argument(
                "--start",
                default=None,
                help="the run's start: wall-clock seconds, or a start file to wait for "
                "(default: the leader picks the next grid point; an agent takes the leader's clock)",
            )
        else:
            p.add_argument("--out", type=Path, required=True, help="the bag directory")
            p.add_argument("--overwrite", action="store_true", help="replace a run in --out")
    up = rsub.add_parser("up", help="every agent, the leader and the recorder of FLEET on this machine")
    up.add_argument("file", metavar="FLEET", type=Path, help="fleet file with a [ros2] table")
    up.add_argument("--steps", type=int, default=None, help="override the file's number of steps")
    up.add_argument("--out", type=Path, default=None, help="bag directory (default results/ros2/NAME)")
    up.add_argument("--sim", action="store_true", help="also start one simulated robot per member at its x0")
    up.add_argument("--physics", choices=("kinematic", "mujoco"), default="kinematic", help="of the --sim robots")
    up.add_argument("--overwrite", action="store_true", help="replace a run in --out")
    up.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                    help="the steps reached (default: yes; redrawn on a terminal, else a line every 2 s)")  # fmt: skip


def _stop_on_signals() -> Any:
    from ..runtime.node import _Stop

    return _Stop()


def _robot(args: argparse.Namespace) -> int:
    from .discovery import LOOPBACK
    from .robot import SimRobot, run_robots

    names = [n.strip("/") for n in args.name]
    if len(names) > 1 and (args.x0 is not None or args.odom_origin is not None):
        print("dmpc ros2 robot: --x0 and --odom-origin are for one robot; several take theirs from --fleet",
              file=sys.stderr)  # fmt: skip
        return 2
    domain, discovery, frames = args.domain, LOOPBACK if args.loopback else None, {}
    v_max, omega_max = args.v_max, args.omega_max
    members: dict[str, Any] = {}
    settings = None
    if args.fleet is not None:
        from ..runtime.fleetfile import load_fleet

        settings = load_fleet(args.fleet).ros2
        if settings is None:
            print(f"dmpc ros2 robot: {args.fleet} has no [ros2] table", file=sys.stderr)
            return 2
        members = {m.namespace: m for m in settings.members()}
        unknown = [n for n in names if n not in members]
        if unknown:
            print(f"dmpc ros2 robot: no member of {args.fleet} has namespace {unknown[0]!r} (members: "
                  f"{sorted(members)})", file=sys.stderr)  # fmt: skip
            return 2
        domain = settings.domain if domain is None else domain
        discovery = settings.discovery if discovery is None else discovery
        frames = {"odom_frame": settings.odom_frame, "base_frame": settings.base_frame}
        v_max = settings.v_max if v_max is None else v_max
        omega_max = settings.omega_max if omega_max is None else omega_max
    from dataclasses import replace

    from .dds import DdsWire
    from .member import open_wire

    stop = _stop_on_signals()
    name = f"robot-{names[0]}"
    wire = (open_wire(replace(settings, domain=domain, discovery=discovery), name) if settings is not None
            else DdsWire(domain, discovery, name=name))  # fmt: skip
    with wire:
        robots = []
        for name in names:
            member = members.get(name)
            x0 = args.x0 if args.x0 is not None else (member.x0 if member is not None else (0.0, 0.0, 0.0))
            robots.append(SimRobot(
                wire, name, x0, physics=args.physics, rate=args.rate,
                v_max=0.8 if v_max is None else v_max, omega_max=2.0 if omega_max is None else omega_max,
                cmd_timeout=args.cmd_timeout, odom_origin=args.odom_origin or (member.odom_origin if member else None),
                twist_stamped=args.twist_stamped or (member.twist_stamped if member else False), drive=args.drive,
                cmd_vel=member.cmd_vel if member else None, odom=member.odom if member else None, **frames,
            ))  # fmt: skip
            r = robots[-1]
            print(f"dmpc ros2 robot {name}: {r.topics['cmd_vel']} -> {r.topics['odom']}, {r.topics['pose2d']} at "
                  f"{args.rate:g} Hz on domain {wire.domain} ({args.physics})", flush=True)  # fmt: skip
        run_robots(robots, stop, args.duration)
    return 0


def ros2_command(args: argparse.Namespace) -> int:
    """Run ``dmpc ros2 robot | agent | record | up``."""
    try:
        import cyclonedds  # noqa: F401
        import rosbags  # noqa: F401
        import zenoh  # noqa: F401  (the members reuse the runtime's loop pieces, which import it)
    except ImportError as exc:
        print(f"dmpc ros2: needs the ros2 and runtime extras (pip install 'dmpc[ros2,runtime]'): {exc}",
              file=sys.stderr)  # fmt: skip
        return 1
    if args.ros2_command == "robot":
        return _robot(args)
    if args.ros2_command == "up":
        from .launch import ros2_up

        def interrupt(*_: object) -> None:
            raise KeyboardInterrupt

        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, interrupt)  # `kill` stops the fleet as Ctrl-C does
        try:
            res = ros2_up(args.file, steps=args.steps, out=args.out, sim=args.sim, physics=args.physics,
                          overwrite=args.overwrite, progress=args.progress)  # fmt: skip
        except KeyboardInterrupt:
            print("dmpc ros2 up: interrupted; the robots got zero Twists and the recorder saved what it had",
                  file=sys.stderr)  # fmt: skip
            return 130
        _report(res)
        return 0
    from ..runtime.fleetfile import load_fleet

    fleet = load_fleet(args.file, steps=args.steps)
    stop = _stop_on_signals()
    if args.ros2_command == "record":
        from .recorder import run_recorder

        saved = run_recorder(fleet, args.out, run_id=args.run_id, overwrite=args.overwrite, ready=args.ready,
                             stop=stop)  # fmt: skip
        print(f"recorded fleet {fleet.name!r}: bag {args.out}, result {saved}")
        return 0
    from .member import run_agent, run_leader

    # A short GIL switch interval: the loop thread gets the odometry the wire's thread just took within
    # about 1 ms (the default, 5 ms, would show in the odometry-to-command latency).
    sys.setswitchinterval(0.001)
    if str(args.member) == "leader":
        info = run_leader(fleet, run_id=args.run_id, start=args.start, ready=args.ready, stop=stop)
    elif str(args.member).isdigit():
        info = run_agent(fleet, int(args.member), run_id=args.run_id, start=args.start, ready=args.ready, stop=stop)
    else:
        print(f"dmpc ros2 agent: --id must be an agent index or 'leader', got {args.member!r}", file=sys.stderr)
        return 2
    print(f"dmpc ros2 agent {args.member}: completed step {info.get('completed')}"
          f"{' (stopped)' if info.get('stopped') else ''}")  # fmt: skip
    refused = ((info.get("plant") or {}).get("odometry") or {}).get("refused")
    if refused:
        print(f"dmpc ros2 agent {args.member}: odometry refused: {refused}")
    lat = (info.get("plant") or {}).get("latency") or {}
    if lat.get("count"):
        print(f"dmpc ros2 agent {args.member}: odometry-in to cmd_vel-out over {lat['count']} steps: p50 "
              f"{lat['p50'] * 1e3:.2f} ms, p99 {lat['p99'] * 1e3:.2f} ms, max {lat['max'] * 1e3:.2f} ms")  # fmt: skip
    return 0


def _report(res: Any) -> None:
    label = res.meta.get("label")
    completed = res.extras["completed"].tolist() if "completed" in res.extras else None
    print(f"fleet {label!r}: {type(res).__name__}, {res.steps} steps, completed {completed}")
    if res.leader is not None:
        err = res.tracking_error()
        tail = err[-max(1, len(err) // 5) :]
        print(f"formation error (max over the followers): start {err[0]:.3f} m, last fifth max {tail.max():.4f} m")
    if "odom_latency" in res.extras:
        import numpy as np

        lat = res.extras["odom_latency"]
        lat = lat[np.isfinite(lat)]
        if lat.size:
            print(f"odometry-in to cmd_vel-out: p50 {np.percentile(lat, 50) * 1e3:.2f} ms, "
                  f"p99 {np.percentile(lat, 99) * 1e3:.2f} ms")  # fmt: skip
