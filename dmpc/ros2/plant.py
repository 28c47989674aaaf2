"""The ROS 2 :class:`~dmpc.plants.base.Plant`: an agent's robot, driven through ``cmd_vel``, observed through ``odom``.

``RobotPlant.step(t, dt, [x], [u])`` is the loop's plant call for one agent
on a real (or simulated) base: it sends the command for ``u`` on the robot's
``cmd_vel``, then returns the state the robot's odometry gives at the next
grid time ``t0 + t + dt`` (the clock rule of :mod:`dmpc.ros2.odometry`).  The
wall clock does the integrating; the loop (:mod:`dmpc.ros2.member`) is the
same :class:`~dmpc.scheduler.Scheduler` as everywhere else.

Safety, as on a real robot
--------------------------
- every command is clamped to the fleet's ``v_max`` and ``omega_max``
  (:func:`~dmpc.ros2.body.clamp_command`); a non-finite command is sent as zero
  (and counted);
- a watchdog thread sends zero Twists (every ``period``, for as long as it
  lasts) when the robot's newest accepted odometry is older than ``watchdog``
  seconds, or when no decision came for that long (a stalled loop); a step
  whose own odometry is stale sends zero too;
- :meth:`RobotPlant.halt` (end of run, ``SIGINT``/``SIGTERM``) stops the
  watchdog and sends zero Twists last: nothing else is sent after them;
- refused odometry is counted per reason and never used (``odom_refused`` in the step record: the count since
  the start of the run).

Commands are ``geometry_msgs/Twist`` on ``cmd_vel`` (``TwistStamped`` when the
member asks), with ROS 2's default QoS: reliable, volatile, keep-last 10.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import DimensionError, ParameterError
from .body import Body, clamp_command
from .fleet import Member
from .msgs.clock import NS_PER_S, time_from_ns
from .msgs.geometry import Twist, TwistStamped, Vector3
from .msgs.std import Header
from .odometry import OdometryFeed, OdometrySample
from .wire import COMMANDS, Wire

__all__ = ["RobotPlant"]

#: Zero Twists :meth:`RobotPlant.halt` sends, spaced by :data:`HALT_SPACING` seconds (the first may be lost).
HALT_COUNT = 3
HALT_SPACING = 0.02


class RobotPlant:
    """One agent's robot over ROS 2 (a :class:`~dmpc.plants.base.Plant` of one agent).

    Parameters
    ----------
    wire : Wire
        The member's connection.
    member : Member
        The robot's topics, frames and odometry origin (:mod:`dmpc.ros2.fleet`).
    body : Body
        How the agent's state and input sit on the base (:func:`~dmpc.ros2.body.body_for`).
    period : float
        The fleet's step period ``T`` (s).
    v_max, omega_max : float
        Command limits (m/s, rad/s).
    watchdog : float
        Seconds of odometry age, or without a decision, before zero Twists.
    odom_frame, base_frame : str
        Frames every odometry message must carry.
    max_skew : float
        Seconds an odometry stamp may be ahead of this machine's clock.
    """

    def __init__(self, wire: Wire, member: Member, body: Body, period: float, *, v_max: float = 0.8,
                 omega_max: float = 2.0, watchdog: float = 0.5, odom_frame: str = "odom",
                 base_frame: str = "base_link", max_skew: float = 0.1):  # fmt: skip
        for name, value in (("period", period), ("v_max", v_max), ("omega_max", omega_max), ("watchdog", watchdog)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ParameterError(f"{name} must be a positive number, got {value!r}")
        self.member = member
        self.body = body
        self.period = float(period)
        self.v_max, self.omega_max, self.timeout = float(v_max), float(omega_max), float(watchdog)
        self.base_frame = base_frame
        self.feed = OdometryFeed(wire, member.odom, odom_frame=odom_frame, base_frame=base_frame,
                                 origin=member.odom_origin, max_skew=max_skew)  # fmt: skip
        self._msgtype = TwistStamped if member.twist_stamped else Twist
        self._pub = wire.publisher(member.cmd_vel, self._msgtype, COMMANDS)
        self.t0: float | None = None
        self._lock = threading.Lock()
        self._halted = False
        self._last_decision = -math.inf
        self._last_sample: OdometrySample | None = None
        #: Per step: ``{step: (stamp_ns, fresh)}`` of the state it returned.
        self.samples: dict[int, tuple[int, bool]] = {}
        self.sent = 0
        self.zeros = 0
        self.clamped = 0
        self.nonfinite_commands = 0
        self.watchdog_trips = 0
        self._tripped = False
        self._stats: dict[str, Any] = {}
        #: Seconds from the arrival of each step's odometry sample to its command going out.
        self.latencies: list[float] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ commands
    def _send(self, cmd: np.ndarray) -> float:
        """Publish ``cmd`` (3,) as this robot's Twist (under the lock); return the wall time it went out."""
        now_ns = time.time_ns()
        tw = Twist(linear=Vector3(x=float(cmd[0]), y=float(cmd[1])), angular=Vector3(z=float(cmd[2])))
        msg = tw if self._msgtype is Twist else TwistStamped(
            header=Header(stamp=time_from_ns(now_ns), frame_id=self.base_frame), twist=tw)  # fmt: skip
        self._pub.publish(msg)
        self.sent += 1
        if not np.any(cmd):
            self.zeros += 1
        return now_ns / NS_PER_S

    def zero(self) -> None:
        """Send one zero Twist (unless halted: :meth:`halt` sends the last ones)."""
        with self._lock:
            if not self._halted:
                self._send(np.zeros(3))

    def command(self, u: np.ndarray, x: np.ndarray) -> dict[str, Any]:
        """Send the command for input ``u`` at state ``x`` (clamped; zero when the odometry is stale).

        Returns
        -------
        dict
            What went out: ``command`` (3,) base-frame ``(vx, vy, wz)``, ``clamped``, ``watchdog``
            (zero sent because the own odometry is stale), ``sent_at`` (wall s).
        """
        sample = self._last_sample or self.feed.newest()
        pose = sample.pose if sample is not None else self.body.pose(x)
        velocity = sample.velocity if sample is not None else np.zeros(2)
        raw = self.body.command(np.asarray(u, dtype=float), pose, velocity, self.period)
        cmd, clamped = clamp_command(raw, self.v_max, self.omega_max, self.body)
        if not np.all(np.isfinite(raw)):
            self.nonfinite_commands += 1
        stale = self.feed.age() > self.timeout
        with self._lock:
            if self._halted:
                return {"command": np.zeros(3), "clamped": False, "watchdog": True, "sent_at": math.nan}
            out = np.zeros(3) if stale else cmd
            sent_at = self._send(out)
            if not stale:
                self._last_decision = sent_at
                self._tripped = False
        self.clamped += int(clamped and not stale)
        return {"command": out, "clamped": bool(clamped and not stale), "watchdog": stale, "sent_at": sent_at}

    # ------------------------------------------------------------------ the watchdog
    def _watch(self) -> None:
        tick = min(self.period, self.timeout) / 2.0
        last_zero = -math.inf
        while not self._stop.wait(tick):
            now = time.time()
            late = self.feed.age(now) > self.timeout or now - self._last_decision > self.timeout
            if late and now - last_zero >= self.period * 0.999:
                with self._lock:
                    if self._halted:
                        return
                    if not self._tripped:
                        self.watchdog_trips += 1
                        self._tripped = True
                    self._send(np.zeros(3))
                last_zero = now

    # ------------------------------------------------------------------ the loop's side
    def wait_first(self, timeout: float) -> OdometrySample:
        """Wait for the robot's first accepted odometry (:meth:`OdometryFeed.wait_first`; raises ``RobotNotFound``)."""
        return self.feed.wait_first(timeout)

    def start(self, t0: float) -> None:
        """Fix the grid origin ``t0`` (wall s) and start the watchdog (it counts from now)."""
        self.t0 = float(t0)
        self._last_decision = time.time()
        if self._thread is None:
            self._thread = threading.Thread(target=self._watch, name=f"watchdog-{self.member.name}", daemon=True)
            self._thread.start()

    def sample(self, t: float, fallback: np.ndarray | None = None) -> np.ndarray:
        """Return the state at grid time ``t0 + t`` (clock rule), waiting at most one period past it.

        With no accepted odometry, or only stale odometry, the state is ``fallback`` (the last good one)
        and the step is marked not fresh (:attr:`samples`).
        """
        if self.t0 is None:
            raise ParameterError("RobotPlant.start(t0) must be called before the first sample")
        k = round(t / self.period)
        grid = self.t0 + t
        s = self.feed.sample_at(round(grid * NS_PER_S), grid + self.period)
        now = time.time()
        fresh = s is not None and now - s.stamp <= self.timeout
        if s is not None and fresh:
            self._last_sample = s
            x = self.body.state(s.pose, s.velocity)
        elif fallback is not None:
            x = np.asarray(fallback, dtype=float).copy()
        elif s is not None:
            x = self.body.state(s.pose, s.velocity)
        else:
            raise ParameterError(f"no odometry on {self.member.odom} to start from")
        self.samples[k] = (s.stamp_ns if s is not None else -1, bool(fresh))
        self._stats = {"odom_age": now - s.stamp if s is not None else math.inf, "odom_fresh": float(fresh),
                       "odom_refused": float(self.feed.refused_total()), "odom_recv": s.recv if s else math.nan,
                       "odom_stamp": s.stamp if s else math.nan, "odom_lateness": now - grid}  # fmt: skip
        return x

    def step(self, t: float, dt: float, x: Sequence[np.ndarray], u: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Send ``u[0]`` to the robot, then return its state at ``t0 + t + dt`` (see the module docstring).

        Raises
        ------
        DimensionError
            Not one state and one input (this plant drives one robot).
        PlantInterrupted
            The member is stopping (raised while waiting for odometry).
        """
        if len(x) != 1 or len(u) != 1:
            raise DimensionError(f"RobotPlant drives one robot, got {len(x)} states and {len(u)} inputs")
        recv = self._stats.get("odom_recv", math.nan)
        sent = self.command(u[0], x[0])
        latency = sent["sent_at"] - recv
        if math.isfinite(latency):
            self.latencies.append(latency)
        step_stats = {"command": sent["command"], "clamped": float(sent["clamped"]),
                      "watchdog": float(sent["watchdog"]), "odom_latency": latency}  # fmt: skip
        x_next = self.sample(t + dt, fallback=x[0])
        self._stats = {**step_stats, **self._stats}
        return [x_next]

    def fresh(self, step: int) -> tuple[int, bool] | None:
        """Return ``(stamp_ns, fresh)`` of the state of ``step`` (``None`` if none was sampled)."""
        return self.samples.get(int(step))

    def stats(self) -> dict[str, Any]:
        """Return the newest step's odometry and command statistics (what the step record carries)."""
        out = dict(self._stats)
        out.pop("odom_recv", None)
        out.pop("odom_stamp", None)
        out["watchdog_trips"] = float(self.watchdog_trips)
        return out

    def interrupt(self) -> None:
        """Stop waiting for odometry (called from a signal handler)."""
        self.feed.interrupt()

    def halt(self) -> None:
        """Stop the watchdog and send the last commands: :data:`HALT_COUNT` zero Twists (idempotent)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        with self._lock:
            if self._halted:
                return
            for j in range(HALT_COUNT):
                if j:
                    time.sleep(HALT_SPACING)
                self._send(np.zeros(3))
            self._halted = True

    def latency(self) -> dict[str, float]:
        """Return the odometry-in to cmd_vel-out latency so far: ``count``, ``p50``, ``p99``, ``max`` (s)."""
        lat = np.array(self.latencies)
        if not lat.size:
            return {"count": 0, "p50": math.nan, "p99": math.nan, "max": math.nan}
        return {"count": int(lat.size), "p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                "max": float(lat.max())}  # fmt: skip

    def describe(self) -> dict[str, Any]:
        """JSON-able description (``result.meta["plant"]``)."""
        return {"type": "RobotPlant", "member": self.member.describe(), "body": self.body.describe(),
                "period": self.period, "v_max": self.v_max, "omega_max": self.omega_max, "watchdog": self.timeout,
                "commands": "TwistStamped" if self.member.twist_stamped else "Twist",
                "odometry": self.feed.describe(), "sent": self.sent, "zeros": self.zeros, "clamped": self.clamped,
                "nonfinite_commands": self.nonfinite_commands, "watchdog_trips": self.watchdog_trips,
                "latency": self.latency()}  # fmt: skip
