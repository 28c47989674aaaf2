"""The ROS 2 recorder: hears every odom, cmd_vel and dmpc topic of a fleet, writes a rosbag2 and the result.

``dmpc ros2 record FLEET --out DIR`` (:func:`run_recorder`) is the thesis's
recorder node on ROS 2.  It subscribes, for every member (agents and leader),
to ``/<ns>/odom`` and ``/<ns>/cmd_vel`` (best effort: it matches reliable and
best-effort publishers), ``/<ns>/dmpc/state`` and, for the agents,
``/<ns>/dmpc/record``.  Every message goes, as it arrives, into

- ``DIR`` itself: a rosbag2 (``metadata.yaml`` and MCAP storage, CDR, with the
  full ``ros2msg`` definitions and type hashes: :mod:`dmpc.ros2.bag`), which
  ``ros2 bag``, ``rosbags`` and ``mcap`` open;
- a :class:`~dmpc.ros2.assemble.RunAssembler`, whose result is saved at the end
  to ``DIR/record`` (``dmpc.load(DIR / "record")``): the same result type as a
  Zenoh fleet's, with the leader's measured trajectory and the offsets.

It stops when every agent has sent its last step's record, when the agents it
heard have been silent for ``linger`` seconds, or on ``SIGINT``/``SIGTERM``,
and saves what it has (a run stopped early is saved with the steps it reached).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from ..errors import ParameterError
from ..runtime.node import _Stop
from ..scheduler import run_meta
from .assemble import RunAssembler
from .fleet import Ros2Settings
from .member import _wait_matched, fleet_period, open_wire, write_json
from .msgs.dmpc_msgs import AgentState, StepRecord
from .msgs.geometry import Twist, TwistStamped
from .msgs.nav import Odometry
from .transport import RECORDS
from .wire import SENSOR, STATE

__all__ = ["BagSink", "robots_plant", "run_recorder", "topics_of"]


class BagSink(Protocol):
    """Where the recorder writes every message (:class:`dmpc.ros2.bag.BagWriter`)."""

    def add_topic(self, topic: str, msgtype: type, qos: Any = None) -> None:
        """Declare ``topic`` with its message class and QoS."""
        ...

    def write(self, topic: str, message: Any, t_ns: int) -> None:
        """Write ``message`` received on ``topic`` at ``t_ns``."""
        ...

    def close(self) -> Any:
        """Finish the bag and put it in place."""
        ...

    def abort(self) -> None:
        """Drop the bag."""
        ...


def robots_plant(settings: Ros2Settings) -> dict[str, Any]:
    """Return ``meta["plant"]`` of a ROS 2 run: the robots (not a model), with their limits and frames."""
    return {"type": "RobotPlant", "robots": [m.describe() for m in settings.agents], "v_max": settings.v_max,
            "omega_max": settings.omega_max, "watchdog": settings.watchdog,
            "frames": [settings.odom_frame, settings.base_frame]}  # fmt: skip


def topics_of(settings: Ros2Settings) -> list[tuple[str, type, Any]]:
    """Return ``(topic, message class, QoS)`` of every topic the recorder hears."""
    out: list[tuple[str, type, Any]] = []
    for m in settings.members():
        out.append((m.odom, Odometry, SENSOR))
        out.append((m.cmd_vel, TwistStamped if m.twist_stamped else Twist, SENSOR))
        out.append((m.state, AgentState, STATE))
        if m.name != "leader":
            out.append((m.record, StepRecord, RECORDS))
    return out


#: Longest wait (s), once every step record is in, for the states of the run's last sample.
FINAL_GRACE_S = 2.0


def _final_states_in(assembler: RunAssembler, steps: int) -> bool:
    """Whether the recorder holds every agent's state of sample ``steps`` (and the leader's, with a leader)."""
    team = assembler.team
    agents = all(steps in assembler.builder.states.get(i, {}) for i in range(team.N))
    return agents and (team.leader is None or steps in assembler.leader)


def run_recorder(fleet: Any, out: str | Path, *, run_id: str | None = None, steps: int | None = None,
                 overwrite: bool = False, ready: str | Path | None = None, stop: _Stop | None = None,
                 linger: float | None = None, bag: Callable[..., BagSink] | None = None) -> Path:  # fmt: skip
    """Record a ROS 2 fleet's run into ``out`` (a rosbag2) and ``out/record`` (the result).

    Parameters
    ----------
    fleet : Fleet
        The fleet file with a ``[ros2]`` table.
    out : path
        The bag directory (created; it must not hold a run unless ``overwrite``).
    run_id : str, optional
        The run to record; ``None``: the leader's (the first heard).
    steps : int, optional
        Steps of the run (the file's by default).
    overwrite : bool
        Replace a run already in ``out``.
    ready : path, optional
        A file written once every member's topics are discovered (for the launcher); the recorder
        also writes ``progress.json`` next to it while it runs.
    stop : _Stop, optional
        The stop flag (one is installed when ``None``).
    linger : float, optional
        Seconds of silence of every agent heard before it stops (default ``watchdog + 5``).
    bag : callable, optional
        ``bag(out, overwrite=, custom_data=) -> BagSink`` (default: :class:`dmpc.ros2.bag.BagWriter`, which
        writes the bag aside and puts it at ``out`` when it is closed).

    Returns
    -------
    Path
        ``out / "record"``.

    Raises
    ------
    ParameterError
        The fleet has no ``[ros2]`` table.
    BagError
        ``out`` exists and ``overwrite`` is false.
    """
    settings: Ros2Settings = fleet.ros2
    if settings is None:
        raise ParameterError(f"fleet {fleet.name!r} has no [ros2] table")
    team = fleet.team
    steps = fleet.steps if steps is None else int(steps)
    period = fleet_period(team, settings, fleet.rate)
    outdir = Path(out)
    outdir.parent.mkdir(parents=True, exist_ok=True)
    stop = stop or _Stop()
    linger = settings.watchdog + 5.0 if linger is None else float(linger)
    if bag is None:
        from .bag import BagWriter

        bag = BagWriter
    sink = bag(outdir, overwrite=overwrite, custom_data={"dmpc.run_id": run_id or "", "dmpc.fleet": fleet.name})
    for topic, kind, qos in topics_of(settings):
        sink.add_topic(topic, kind, qos)
    assembler = RunAssembler(team, steps, run_id)
    lock = threading.Lock()
    counts: dict[str, int] = {}

    def hear(topic: str, kind: type) -> Callable[[Any, float], None]:
        def on_message(msg: Any, recv: float) -> None:
            with lock:
                if kind is AgentState:
                    if not assembler.add_state(msg, recv):
                        return
                elif kind is StepRecord:
                    if not assembler.add_record(msg, recv):
                        return
                sink.write(topic, msg, int(recv * 1e9))
                counts[topic] = counts.get(topic, 0) + 1

        return on_message

    wire = open_wire(settings, "recorder")
    t_start = time.time()
    try:
        for topic, kind, qos in topics_of(settings):
            wire.subscribe(topic, kind, hear(topic, kind), qos)
        writers = [m.state for m in settings.members()] + [m.record for m in settings.agents]
        _wait_matched(wire, writers, settings.start_timeout, stop)
        if ready is not None:
            write_json(ready, {"member": "recorder", "t": time.time()})
        progress = Path(ready).with_name("progress.json") if ready is not None else None
        t_progress = 0.0
        done_at: float | None = None
        while not stop:
            with lock:
                completed, heard = assembler.completed(), dict(assembler.heard_at)
            now = time.time()
            if progress is not None and now - t_progress > 0.5:
                t_progress = now
                write_json(progress, {"steps": steps, "t": now,
                                      "completed": {str(i): c for i, c in enumerate(completed)},
                                      "ended": [str(i) for i, c in enumerate(completed) if c >= steps]})  # fmt: skip
            if all(c >= steps for c in completed):
                # every step record is in; the states of the last sample travel on other topics and may come
                # later (no order across topics): wait for them a little, or the result ends on NaN
                with lock:
                    final = _final_states_in(assembler, steps)
                done_at = now if done_at is None else done_at
                if final or now - done_at > FINAL_GRACE_S:
                    break
            if heard and now - max(heard.values()) > linger:
                break  # every agent it heard has been silent for a while: the fleet is gone
            stop.flag.wait(0.05)
    finally:
        wire.close()
        with lock:
            sink.close()  # the bag goes into place (a run stopped early keeps what it had)
    with lock:
        planned = assembler.builder.truncate()
        runtime = {"middleware": wire.describe()["middleware"], "mode": "free", "period": period,
                   "run_id": assembler.run_id, "t0": assembler.grid_origin(period),
                   "steps_heard": assembler.completed(),
                   "wall_seconds": time.time() - t_start}  # fmt: skip
        if planned is not None:
            runtime["planned_steps"] = planned
        meta = run_meta(team, label=fleet.name, steps=assembler.builder.steps, solver=fleet.spec.get("solver"),
                        solver_settings=dict(fleet.spec.get("solver_settings") or {}),
                        exchange=fleet.spec.get("exchange"), strategy={"type": "PerAgent"},
                        leader=repr(team.leader) if team.leader is not None else None, channel=None,
                        transport={"type": "Ros2Transport", "wire": wire.describe()}, seed=None, tol=None,
                        disturbance=None, estimate_disturbance=False, collision_graph=fleet.spec.get("collision_graph"),
                        runtime=runtime, ros2=settings.describe(), fleet=str(fleet.path) if fleet.path else None,
                        recorder={"messages": dict(counts), "bag": str(outdir)})  # fmt: skip
        meta["plant"] = robots_plant(settings)
        result = assembler.result(meta)
    return result.save(outdir / "record", overwrite=overwrite)
