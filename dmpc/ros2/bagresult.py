"""A rosbag2 of a fleet's run turned into the result ``dmpc.load`` gives, given the fleet file.

``dmpc.load(BAG, fleet=FILE)`` calls :func:`load_bag`.  Two kinds of bags:

- a bag with the agents' ``dmpc_msgs/StepRecord`` topics (dmpc's recorder,
  or ``ros2 bag record`` of every topic): its ``AgentState`` and ``StepRecord``
  messages are assembled exactly as the recorder assembles them live
  (:class:`~dmpc.ros2.assemble.RunAssembler`), so the result equals
  ``dmpc.load(BAG / "record")`` of the recorder's own run;
- a bag of the robots' own topics only (``ros2 bag record /minilab1/odom
  /minilab1/cmd_vel ...``): the states are the odometry sampled on the fleet's
  grid by the clock rule (:mod:`dmpc.ros2.odometry`: the first accepted sample
  stamped at or after ``t0 + k T``, refusals applied, ``odom_origin`` and
  heading unwrapping as in the loop), the inputs the commands in force over each
  step (the last ``cmd_vel`` received in it, held when none came; zero before the
  first), the leader's trajectory its robot's odometry.  ``t0`` is the leader's
  clock when the bag has its ``AgentState`` messages, else the first grid point
  at which every robot has odometry; the run ends at the last grid point every
  robot's odometry reaches.  The solver record is status ``"measured"``, no solve
  time: nothing was decided in view of the recorder.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..messages import LEADER
from ..results import SimulationResult
from ..scheduler import run_meta, team_result
from .assemble import RunAssembler
from .bag import bag_topics, read_bag
from .body import Body, body_for
from .fleet import Member, Ros2Settings
from .msgs.clock import NS_PER_S, time_to_ns
from .odometry import OdometryFeed, OdometrySample

__all__ = ["is_bag", "load_bag"]


def is_bag(path: str | Path) -> bool:
    """Whether ``path`` is a rosbag2 folder (it has ``metadata.yaml``) rather than a saved result."""
    p = Path(path)
    return (p / "metadata.yaml").is_file() and not (p / "meta.json").is_file()


def _fleet(fleet: Any) -> Any:
    if isinstance(fleet, str | Path):
        from ..runtime.fleetfile import load_fleet

        return load_fleet(fleet)
    if getattr(fleet, "ros2", None) is None:
        raise ParameterError("a bag is read with its fleet file: fleet= must be a fleet file with a [ros2] table "
                             f"(or its loaded Fleet), got {fleet!r}")  # fmt: skip
    return fleet


def load_bag(path: str | Path, fleet: Any) -> SimulationResult:
    """Return the result of the run recorded in the rosbag2 at ``path`` (see the module docstring).

    Parameters
    ----------
    path : path
        The bag folder.
    fleet : path or Fleet
        The fleet file of the run (namespaces, topics, frames, the team).

    Raises
    ------
    ParameterError
        No fleet file, or the bag holds none of the fleet's odometry or record topics.
    BagError
        ``path`` is not a readable rosbag2.
    """
    fl = _fleet(fleet)
    settings: Ros2Settings = fl.ros2
    topics = bag_topics(path)
    records = [m.record for m in settings.agents if m.record in topics]
    meta_extra = {"source": {"bag": str(path), "topics": {t: topics[t].count for t in sorted(topics)}}}
    if records:
        return _from_records(Path(path), fl, topics, meta_extra)
    if not any(m.odom in topics for m in settings.members()):
        raise ParameterError(f"the bag {path} holds none of the fleet's odometry or step-record topics "
                             f"({[m.odom for m in settings.members()]}); its topics: {sorted(topics)}")  # fmt: skip
    return _from_odometry(Path(path), fl, topics, meta_extra)


def _meta(fl: Any, steps: int, extra: Mapping[str, Any], **runtime: Any) -> dict[str, Any]:
    from .recorder import robots_plant

    team = fl.team
    meta = run_meta(team, label=fl.name, steps=steps, solver=fl.spec.get("solver"),
                    solver_settings=dict(fl.spec.get("solver_settings") or {}), exchange=fl.spec.get("exchange"),
                    strategy={"type": "PerAgent"}, leader=repr(team.leader) if team.leader is not None else None,
                    channel=None, transport={"type": "Ros2Transport", "from": "bag"}, seed=None, tol=None,
                    disturbance=None, estimate_disturbance=False,
                    collision_graph=fl.spec.get("collision_graph"), runtime={"mode": "free", **runtime},
                    ros2=fl.ros2.describe(), fleet=str(fl.path) if fl.path else None, **extra)  # fmt: skip
    meta["plant"] = robots_plant(fl.ros2)
    return meta


def _from_records(path: Path, fl: Any, topics: Mapping[str, Any], extra: Mapping[str, Any]) -> SimulationResult:
    settings: Ros2Settings = fl.ros2
    record_topics = {m.record: int(m.name) for m in settings.agents}
    state_topics = {m.state for m in settings.members()}
    steps = 0
    for msg in read_bag(path, [t for t in record_topics if t in topics]):
        steps = max(steps, int(msg.message.step) + 1)
    assembler = RunAssembler(fl.team, max(steps, 1))
    wanted = [t for t in (*record_topics, *state_topics) if t in topics]
    # The leader's states first: its run identity is the one adopted (as the recorder adopts it live).
    ordered = sorted(read_bag(path, wanted), key=lambda m: (m.topic not in state_topics, m.t_ns))
    for msg in ordered:
        if msg.topic in record_topics:
            assembler.add_record(msg.message, msg.t_ns / NS_PER_S)
        else:
            assembler.add_state(msg.message, msg.t_ns / NS_PER_S)
    meta = _meta(fl, assembler.builder.steps, {**extra, "recorder": {}}, run_id=assembler.run_id,
                 t0=assembler.grid_origin(fl.team.dt), period=fl.team.dt)  # fmt: skip
    return assembler.result(meta)


def _feed(path: Path, member: Member, settings: Ros2Settings) -> OdometryFeed:
    feed = OdometryFeed(None, member.odom, odom_frame=settings.odom_frame, base_frame=settings.base_frame,
                        origin=member.odom_origin, max_skew=settings.max_skew, history=None)  # fmt: skip
    for msg in read_bag(path, [member.odom]):
        feed.feed(msg.message, msg.t_ns / NS_PER_S)
    return feed


def _at(samples: list[OdometrySample], stamps: list[int], t_ns: int, T: float,
        watchdog: float) -> OdometrySample | None:  # fmt: skip
    """Return the sample of grid time ``t_ns`` by the clock rule (``None``: stale or none)."""
    j = bisect.bisect_left(stamps, t_ns)
    if j < len(samples) and samples[j].stamp_ns <= t_ns + T * NS_PER_S:
        return samples[j]
    if j > 0 and (t_ns - samples[j - 1].stamp_ns) / NS_PER_S <= watchdog:
        return samples[j - 1]
    return None


def _commands(path: Path, member: Member) -> tuple[list[int], list[np.ndarray]]:
    times, cmds = [], []
    for msg in read_bag(path, [member.cmd_vel]):
        tw = getattr(msg.message, "twist", msg.message)
        cmd = np.array([tw.linear.x, tw.linear.y, tw.angular.z], dtype=float)
        if np.all(np.isfinite(cmd)):
            times.append(msg.t_ns)
            cmds.append(cmd)
    return times, cmds


def _input(body: Body, cmd: np.ndarray, s: OdometrySample | None, T: float) -> np.ndarray:
    """Return the controller input of a base-frame command (the inverse of :meth:`Body.command`)."""
    if body.kind == "unicycle":
        return np.array([cmd[0], cmd[2]])
    theta = float(s.pose[2]) if s is not None else 0.0
    c, si = math.cos(theta), math.sin(theta)
    world = np.array([c * cmd[0] - si * cmd[1], si * cmd[0] + c * cmd[1]])[: body.dim]
    if body.kind == "holonomic":
        return world
    v = s.velocity[: body.dim] if s is not None else np.zeros(body.dim)
    return (world - v) / T


def _from_odometry(path: Path, fl: Any, topics: Mapping[str, Any], extra: Mapping[str, Any]) -> SimulationResult:
    settings: Ros2Settings = fl.ros2
    team = fl.team
    T = team.dt
    members = [(i, m) for i, m in enumerate(settings.agents)] + (
        [(LEADER, settings.leader)] if settings.leader is not None and team.leader is not None else [])  # fmt: skip
    feeds = {i: _feed(path, m, settings) for i, m in members if m.odom in topics}
    missing = [m.odom for i, m in members if i not in feeds or not feeds[i].samples()]
    if missing:
        raise ParameterError(f"the bag {path} has no usable odometry on {missing}")
    samples = {i: f.samples() for i, f in feeds.items()}
    stamps = {i: [s.stamp_ns for s in ss] for i, ss in samples.items()}
    leader_states = [m.message for m in read_bag(path, [settings.leader.state])] \
        if settings.leader is not None and settings.leader.state in topics else []  # fmt: skip
    if leader_states:
        first = leader_states[0]
        t0 = T * math.floor((time_to_ns(first.header.stamp) / NS_PER_S - first.step * T) / T + 1e-6)
    else:
        t0 = T * math.ceil(max(ss[0].stamp for ss in samples.values()) / T - 1e-9)
    t_end = min(ss[-1].stamp for ss in samples.values())
    steps = math.floor((t_end - t0) / T + 1e-9)
    if steps < 1:
        raise ParameterError(f"the bag {path} holds less than one step of odometry of every robot")
    N = team.N
    ctrls = [a.controller for a in team.agents]
    bodies = [body_for(c) for c in ctrls]
    grid = [round((t0 + k * T) * NS_PER_S) for k in range(steps + 1)]
    xs = [np.full((steps + 1, c.n), np.nan) for c in ctrls]
    us = [np.zeros((steps, c.m)) for c in ctrls]
    odom_age = np.full((steps + 1, N), np.nan)
    used: dict[int, list[OdometrySample | None]] = {}
    for i, m in enumerate(settings.agents):
        used[i] = [_at(samples[i], stamps[i], t, T, settings.watchdog) for t in grid]
        for k, s in enumerate(used[i]):
            if s is not None:
                xs[i][k] = bodies[i].state(s.pose, s.velocity)
                odom_age[k, i] = (grid[k] - s.stamp_ns) / NS_PER_S
        times, cmds = _commands(path, m)
        for k in range(steps):
            j = bisect.bisect_left(times, grid[k + 1]) - 1
            cmd = cmds[j] if j >= 0 else np.zeros(3)
            us[i][k] = _input(bodies[i], cmd, used[i][k], T)
    leader = None
    if LEADER in samples:
        n = len(np.asarray(team.leader(0.0)))
        leader = np.full((steps + 1, n), np.nan)
        for k, t in enumerate(grid):
            s = _at(samples[LEADER], stamps[LEADER], t, T, settings.watchdog)
            if s is not None:
                leader[k] = s.pose[:n]
    same_n, same_m = len({c.n for c in ctrls}) == 1, len({c.m for c in ctrls}) == 1
    y = np.stack([np.array([c.output(x) if np.all(np.isfinite(x)) else np.full(c.p, np.nan) for x in xi])
                  for c, xi in zip(ctrls, xs)], axis=1)  # fmt: skip
    du = [np.diff(np.vstack([np.zeros((1, c.m)), u]), axis=0) for c, u in zip(ctrls, us)]
    arrays = {
        "graph_index": np.asarray(team.topology.indices(steps), dtype=int), "y": y,
        "x": np.stack(xs, axis=1) if same_n else None, "agent_states": None if same_n else tuple(xs),
        "u": np.stack(us, axis=1) if same_m else None, "du": np.stack(du, axis=1) if same_m else None,
        "agent_inputs": None if same_m else tuple(us),
        "status": np.full((steps, N), "measured", dtype="<U32"), "solve_time": np.full((steps, N), np.nan),
        "iterations": np.zeros((steps, N), dtype=int), "fallback": np.zeros((steps, N), dtype=bool),
        "extras": {"odom_age": odom_age[1:]},
    }  # fmt: skip
    meta = _meta(fl, steps, extra, t0=t0, period=T, from_odometry=True,
                 odom_refused={m.odom: dict(feeds[i].refused) for i, m in members})  # fmt: skip
    return team_result(team, arrays, meta, leader)
