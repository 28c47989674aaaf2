"""One ROS 2 fleet member: an agent's controller on its robot, or the leader's, on the fleet's wall-clock grid.

An agent runs the same :class:`~dmpc.scheduler.Scheduler` as :func:`dmpc.simulate`
and the Zenoh runtime, for its one agent, with the ROS 2 transport
(:class:`~dmpc.ros2.transport.Ros2Transport`) and its robot as the plant
(:class:`~dmpc.ros2.plant.RobotPlant`)::

    wire      = DdsWire(domain, discovery)                    # one DDS participant
    plant     = RobotPlant(wire, member, body, T, limits)     # /<ns>/odom in, /<ns>/cmd_vel out, watchdog
    transport = Ros2Transport(wire, i, topics, sources, ...)  # /<ns>/dmpc/state, /<ns>/dmpc/record
    plant.wait_first(start_timeout)                           # a robot that never appears: RobotNotFound
    t0 = the run's start (given, from the launcher, or the leader's clock)
    x(k0) = plant.sample(k0 T); publish it
    for k in k0..steps-1:                                     # free-running: step k belongs to t0 + k T
        scheduler.step(k)      # collect (newest), decide, plant.step: send u, wait for x(k+1) by the clock rule
        publish the step record
    plant.halt()                                              # zero Twists last, on every way out

The leader is a message source with a robot: it drives its robot along its
reference with a tracking law (:class:`TrackingLaw`, feedforward plus
feedback) and publishes the leader's message of each step with its measured
state and, as its plan, its own prediction (the law and the unicycle rolled
out from the measured state over the preview).

Timing is the Zenoh runtime's free-running mode (its pacing, ``_Stop`` and
step records are reused from :mod:`dmpc.runtime.node`): a common wall-clock
grid ``t0 + k T``.  ``t0`` comes from ``--start`` (wall seconds, or a file
the launcher writes once every member is ready), else the leader picks the
next grid point and a follower takes the leader's clock from its messages and
joins at the current step (a restarted agent rejoins the same way).
``SIGINT``/``SIGTERM`` stop a member between two steps (or in a wait for
odometry); its robot's last commands are zero Twists.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DMPCError, ParameterError
from ..messages import LEADER
from ..plants.kinematics import exact_step
from ..runtime.node import _last_row, _sleep_until, _Stop, member_sources, shapes
from ..scheduler import Scheduler, Team
from .body import Body, body_for
from .fleet import Member, Ros2Settings
from .odometry import PlantInterrupted
from .plant import RobotPlant
from .transport import Ros2Transport

__all__ = ["PLANT_FIELDS", "StartTimeout", "TrackingLaw", "fleet_period", "open_wire", "run_agent", "run_leader",
           "write_json"]  # fmt: skip

#: Step-record fields the plant contributes (besides the transport's), sent as the StepRecord's own fields.
PLANT_FIELDS = ("odom_refused", "watchdog", "odom_age")
#: Seconds between the last member's readiness and the first step (every member must see the start file).
START_MARGIN = 0.5


class StartTimeout(DMPCError, TimeoutError):
    """The run's start (a start file, the leader's clock) did not come within the start timeout."""


@dataclass(frozen=True)
class TrackingLaw:
    """The leader's tracking law: a unicycle following a reference pose (Kanayama et al., 1990).

    With the tracking error in the robot's frame ``e = R(theta)^T (p_ref - p)`` and ``e_theta = theta_ref - theta``::

        v     = v_ref cos(e_theta) + kx e_x
        omega = omega_ref + v_ref (ky e_y + ktheta sin(e_theta))

    where ``v_ref`` and ``omega_ref`` are the reference's own speeds (finite differences over one period).

    Attributes
    ----------
    kx : float
        Along-track gain (1/s).
    ky : float
        Cross-track gain (1/m^2).
    ktheta : float
        Heading gain (1/m).
    """

    kx: float = 1.5
    ky: float = 4.0
    ktheta: float = 3.0

    def __call__(self, pose: np.ndarray, ref: np.ndarray, ref_next: np.ndarray, T: float) -> np.ndarray:
        """Return ``(v, omega)`` for the measured ``pose`` (3,), the reference now ``ref`` and one period on."""
        dx, dy = ref_next[0] - ref[0], ref_next[1] - ref[1]
        v_ref = math.hypot(dx, dy) / T
        dth = ref_next[2] - ref[2]
        omega_ref = math.atan2(math.sin(dth), math.cos(dth)) / T
        c, s = math.cos(pose[2]), math.sin(pose[2])
        ex = c * (ref[0] - pose[0]) + s * (ref[1] - pose[1])
        ey = -s * (ref[0] - pose[0]) + c * (ref[1] - pose[1])
        et = math.atan2(math.sin(ref[2] - pose[2]), math.cos(ref[2] - pose[2]))
        return np.array([v_ref * math.cos(et) + self.kx * ex, omega_ref + v_ref * (self.ky * ey + self.ktheta *
                                                                                       math.sin(et))])  # fmt: skip

    def predict(self, pose: np.ndarray, reference: Any, k: int, T: float, steps: int, v_max: float,
                omega_max: float) -> np.ndarray | None:  # fmt: skip
        """Return the leader's own prediction ``(steps, 3)``: this law and the unicycle from ``pose`` at step ``k``.

        What the leader will do, from where it is (not its reference): its followers' preview.
        """
        if steps == 0:
            return None
        out, x = [], np.asarray(pose, dtype=float)
        for j in range(steps):
            u = self(x, reference((k + j) * T), reference((k + j + 1) * T), T)
            x = exact_step(x, np.clip(u, [-v_max, -omega_max], [v_max, omega_max]), T)
            out.append(x)
        return np.array(out)


def fleet_period(team: Team, settings: Ros2Settings, rate: float | None) -> float:
    """Return the fleet's step period: ``1 / rate`` (``[ros2] rate``, else the file's ``rate``), which must be ``T``.

    Raises
    ------
    ParameterError
        The rate is not ``1 / T`` of the team's controllers.
    """
    hz = settings.rate if settings.rate is not None else rate
    if hz is not None and abs(hz * team.dt - 1.0) > 1e-9:
        raise ParameterError(f"the fleet's rate ({hz:g} Hz) must be 1 / T of its controllers (T = {team.dt:g} s): "
                             "each step is one sampling period on the robots")  # fmt: skip
    return team.dt


def open_wire(settings: Ros2Settings, name: str) -> Any:
    """Open this member's wire on the fleet's domain (``ROS_DOMAIN_ID`` when the file names none).

    DDS (:class:`~dmpc.ros2.dds.DdsWire`) by default; with ``[ros2] middleware = "zenoh"`` a
    :class:`~dmpc.ros2.zenoh_wire.ZenohWire` to the routers of ``[ros2.zenoh]``.
    """
    if settings.middleware == "zenoh" and settings.zenoh is not None:
        from .discovery import domain_from_env
        from .zenoh_wire import ZenohWire

        z = settings.zenoh
        domain = settings.domain if settings.domain is not None else domain_from_env()
        node = "dmpc_" + "".join(c if c.isalnum() else "_" for c in name)
        return ZenohWire(list(z.connect), route=z.route, domain=domain, bridge_namespace=z.bridge_namespace,
                         node_name=node)  # fmt: skip
    from .dds import DdsWire

    return DdsWire(settings.domain, settings.discovery, name=name)


def write_json(path: str | Path, doc: dict[str, Any]) -> None:
    """Write ``doc`` to ``path`` atomically (a temporary file, then a rename)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + ".tmp")
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, target)


def _member_topics(settings: Ros2Settings, ids: list[int]) -> dict[int, str]:
    out = {}
    for j in ids:
        m = settings.leader if j == LEADER else settings.agents[j]
        if m is None:
            raise ParameterError("the fleet's agents are pinned to a leader, but its [leader] has no namespace")
        out[j] = m.state
    return out


def _wait_matched(wire: Any, topics: list[str], timeout: float, stop: _Stop) -> list[str]:
    """Wait until every topic has a matched peer (DDS discovery done); return those still unmatched."""
    matched = getattr(wire, "matched", None)
    if matched is None:
        return []
    deadline = time.monotonic() + timeout
    while True:
        missing = [t for t in topics if matched(t) == 0]
        if not missing or time.monotonic() >= deadline or stop:
            return missing
        stop.flag.wait(0.01)


def _start(start: str | None, period: float, timeout: float, stop: _Stop, *, leader: bool,
           transport: Ros2Transport) -> tuple[float, str | None]:  # fmt: skip
    """Return ``(t0, run_id or None)``: the grid origin of the run (see the module docstring)."""
    if start is not None:
        try:
            return float(start), None
        except ValueError:
            pass
        path = Path(start)
        deadline = time.monotonic() + timeout
        while not path.exists():
            if stop or time.monotonic() > deadline:
                raise StartTimeout(f"the start file {path} did not appear within {timeout:g} s")
            stop.flag.wait(0.02)
        doc = json.loads(path.read_text())
        return float(doc["t0"]), doc.get("run_id")
    if leader:
        return math.ceil((time.time() + 1.0) / period) * period, None
    heard = transport.wait_any([LEADER], timeout).get(LEADER)
    if heard is None:
        raise StartTimeout(f"no leader message within {timeout:g} s to take the run's clock from (or give --start)")
    return period * math.floor((heard.stamp - heard.message.step * period) / period + 1e-6), None


def _first_step(t0: float, period: float) -> int:
    """Return the step a member starting now joins: 0 before ``t0``, else the next grid point's."""
    late = time.time() - t0
    return 0 if late <= 0 else math.ceil(late / period)


def _plant(wire: Any, member: Member, body: Body, period: float, settings: Ros2Settings) -> RobotPlant:
    return RobotPlant(wire, member, body, period, v_max=settings.v_max, omega_max=settings.omega_max,
                      watchdog=settings.watchdog, odom_frame=settings.odom_frame, base_frame=settings.base_frame,
                      max_skew=settings.max_skew)  # fmt: skip


def _ready(path: str | Path | None, **fields: Any) -> None:
    if path is not None:
        write_json(path, {"pid": os.getpid(), "t": time.time(), **fields})


def _close(plant: RobotPlant | None, transport: Ros2Transport | None, wire: Any) -> None:
    """End a member on every way out: the robot's last commands are zero Twists, then the wire closes."""
    if plant is not None:
        plant.halt()
    if transport is not None:
        transport.close()
    wire.close()


def run_agent(fleet: Any, i: int, *, run_id: str | None = None, start: str | None = None, steps: int | None = None,
              ready: str | Path | None = None, stop: _Stop | None = None) -> dict[str, Any]:  # fmt: skip
    """Run agent ``i`` of a ROS 2 fleet on its robot until the last step (or a stop).

    Parameters
    ----------
    fleet : Fleet
        The fleet file (:func:`~dmpc.runtime.fleetfile.load_fleet`) with a ``[ros2]`` table.
    i : int
        The agent.
    run_id : str, optional
        The run's identity; ``None``: the leader's (adopted from its first message).
    start : str, optional
        The run's start: wall seconds, or a JSON file ``{"t0", "run_id"}`` to wait for; ``None``: the leader's clock.
    steps : int, optional
        Steps of the run (the file's by default).
    ready : path, optional
        A file written once the robot answered and the sources were discovered (for the launcher).
    stop : _Stop, optional
        The stop flag (``SIGINT``/``SIGTERM``); one is installed when ``None``.

    Returns
    -------
    dict
        ``first`` (the step it joined at), ``completed``, ``stopped``, the plant's and transport's descriptions.

    Raises
    ------
    RobotNotFound
        The robot's odometry did not appear within ``[ros2] start_timeout`` (the message names the topic).
    StartTimeout
        The run's start did not come.
    """
    settings: Ros2Settings = fleet.ros2
    if settings is None:
        raise ParameterError(f"fleet {fleet.name!r} has no [ros2] table")
    team: Team = fleet.team
    if not 0 <= i < team.N:
        raise ParameterError(f"--id must be an agent index in 0..{team.N - 1}, got {i}")
    stop = stop or _Stop()
    steps = fleet.steps if steps is None else int(steps)
    period = fleet_period(team, settings, fleet.rate)
    agent = team.agents[i]
    body = body_for(agent.controller)
    sources = member_sources(team, i)
    wire = open_wire(settings, f"agent-{i}")
    plant = transport = None
    first = completed = 0
    try:
        plant = _plant(wire, settings.agents[i], body, period, settings)
        stop.on_stop.append(plant.interrupt)
        transport = Ros2Transport(wire, i, _member_topics(settings, [i, *sources]), sources, team.N, run_id=run_id,
                                  shapes=shapes(team), record_topic=settings.agents[i].record,
                                  sample_info=plant.fresh, local_stats=plant.stats)  # fmt: skip
        try:
            plant.wait_first(settings.start_timeout)
            _wait_matched(wire, [settings.agents[i].cmd_vel, *transport.topics.values()], settings.start_timeout,
                          stop)  # fmt: skip
            _ready(ready, member=str(i))
            t0, given_id = _start(start, period, settings.start_timeout + 60.0, stop, leader=False, transport=transport)
            if given_id is not None and transport.run_id is None:
                transport.run_id = given_id
            if transport.run_id is None:
                heard = transport.wait_any([LEADER], settings.start_timeout)
                if not heard:
                    raise StartTimeout("the run's identity is unknown: give --run-id, or start the leader")
            first = _first_step(t0, period)
            _sleep_until(t0 + first * period, stop)
            if stop:
                return {"first": first, "completed": first, "stopped": True}
            plant.start(t0)  # the watchdog from the first step on (no command was sent before)
            agent.x = plant.sample(first * period)
            sched = Scheduler(team, transport, local=[i], publish_leader=False, plant=plant)
            transport.publish(agent.message(first, first * period))
            completed = first
            for k in range(first, steps):
                _sleep_until(t0 + k * period, stop)
                if stop:
                    break
                lag = time.time() - (t0 + k * period)
                tick = time.perf_counter()
                sched.step(k)
                row = _last_row(sched, k, time.perf_counter() - tick, lag)
                for name in PLANT_FIELDS:
                    value = row["extras"].pop(name, None)
                    if value is not None:
                        row[name] = bool(value) if name == "watchdog" else value
                row["odom_refused"] = int(row.get("odom_refused", 0))
                transport.publish_record(row)
                completed = k + 1
        except PlantInterrupted:
            pass
        return {"first": first, "completed": completed, "stopped": bool(stop), "plant": plant.describe(),
                "transport": transport.describe()}  # fmt: skip
    finally:
        _close(plant, transport, wire)


def run_leader(fleet: Any, *, run_id: str | None = None, start: str | None = None, steps: int | None = None,
               ready: str | Path | None = None, stop: _Stop | None = None,
               law: TrackingLaw | None = None) -> dict[str, Any]:  # fmt: skip
    """Run the leader of a ROS 2 fleet: drive its robot along its reference and publish its messages.

    The message of step ``k`` is the team's leader message (``Team.leader_message(k)``) with the robot's
    measured state and output, stamped with its odometry's sample time, and as its plan the leader's own
    prediction from there (:meth:`TrackingLaw.predict`).  Parameters as :func:`run_agent` (``run_id`` is
    made up when ``None``).

    Raises
    ------
    RobotNotFound
        The leader's robot did not answer within the start timeout.
    """
    settings: Ros2Settings = fleet.ros2
    team: Team = fleet.team
    if settings is None or settings.leader is None or team.leader is None:
        raise ParameterError(f"fleet {fleet.name!r} has no [leader] with a namespace in a [ros2] fleet")
    stop = stop or _Stop()
    steps = fleet.steps if steps is None else int(steps)
    period = fleet_period(team, settings, fleet.rate)
    law = law or TrackingLaw()
    ref0 = np.asarray(team.leader(0.0), dtype=float)
    if ref0.shape != (3,):
        raise ParameterError(f"a ROS 2 leader follows a pose reference (x, y, theta), got one of shape {ref0.shape}")
    body = Body("unicycle", 2)
    wire = open_wire(settings, "leader")
    plant = transport = None
    completed = 0
    try:
        plant = _plant(wire, settings.leader, body, period, settings)
        stop.on_stop.append(plant.interrupt)
        transport = Ros2Transport(wire, LEADER, {LEADER: settings.leader.state}, [], team.N,
                                  run_id=run_id or f"{fleet.name}-{os.getpid()}-{time.time_ns():x}",
                                  sample_info=plant.fresh)  # fmt: skip
        out = team.leader_output
        try:
            plant.wait_first(settings.start_timeout)
            _wait_matched(wire, [settings.leader.cmd_vel], settings.start_timeout, stop)
            _ready(ready, member="leader")
            t0, given_id = _start(start, period, settings.start_timeout + 60.0, stop, leader=True, transport=transport)
            if given_id is not None:
                transport.run_id = given_id
            first = _first_step(t0, period)
            _sleep_until(t0 + first * period, stop)
            plant.start(t0)  # the watchdog from the first step on (no command was sent before)

            def publish(k: int, x: np.ndarray) -> None:
                msg = team.leader_message(k)
                assert msg is not None
                # The measured heading on the reference's branch (the reference's headings are continuous).
                ref_th = msg.state[2]
                x = np.array([x[0], x[1], ref_th + math.remainder(float(x[2]) - ref_th, 2.0 * math.pi)])
                plan = law.predict(x, team.leader, k, period, len(msg.plan or ()), settings.v_max, settings.omega_max)
                transport.publish(replace(msg, state=tuple(float(v) for v in x), time=t0 + k * period,
                                          output=None if out is None else tuple(float(v) for v in out(x)),
                                          plan=None if plan is None else tuple(tuple(map(float, r)) for r in plan),
                                          output_plan=None if plan is None or out is None else
                                          tuple(tuple(map(float, out(r))) for r in plan)))  # fmt: skip

            if stop:
                return {"completed": 0, "stopped": True}
            x = plant.sample(first * period)
            publish(first, x)
            completed = first
            for k in range(first, steps):
                if stop:
                    break
                ref, ref_next = team.leader(k * period), team.leader((k + 1) * period)
                x = plant.step(k * period, period, [x], [law(x, ref, ref_next, period)])[0]
                publish(k + 1, x)
                completed = k + 1
        except PlantInterrupted:
            pass
        return {"completed": completed, "stopped": bool(stop), "run_id": transport.run_id,
                "plant": plant.describe()}  # fmt: skip
    finally:
        _close(plant, transport, wire)
