"""The ROS 2 :class:`~dmpc.transports.base.Transport`: agents' messages as ``dmpc_msgs/AgentState`` topics.

Each member publishes its :class:`~dmpc.messages.StateMessage` on
``/<namespace>/dmpc/state`` (reliable, volatile, keep-last 10) as a
``dmpc_msgs/AgentState`` whose header stamp is the sample time of the state
(its odometry's stamp) and whose frame is the fleet's world frame, with the
run's identity and a sequence number per sender (from 1); agents also publish
their step records on ``/<namespace>/dmpc/record`` (``dmpc_msgs/StepRecord``)
for the recorder.  A receiver keeps, per source, the newest message with its
receive time and information age, and refuses (counting per reason in
:attr:`Ros2Transport.refused`, never raising in the wire's thread):

- ``"other_run"``: another run's message (its ``run_id`` differs);
- ``"undecodable"``: a message :func:`~dmpc.ros2.msgs.convert.from_agent_state` cannot read;
- ``"sender_mismatch"``: an ``agent`` field that is not the member of its topic;
- ``"wrong_length"``: a state, output or plan of other sizes than the sender's;
- ``"nonfinite"``: a number that is not finite;
- ``"replayed"``: a sequence number not above the newest one of that sender.

:meth:`Ros2Transport.collect` is free-running: it never waits, and gives each
source's newest message (robots step on a common wall-clock grid; a message
of the same step that is not there yet is the previous one, age 1).  A
message of an earlier step ``j < k`` that carries a plan is given with its
plan (and output plan) advanced to step ``k``: rows ``k - j`` on, the last row
held, so that row 0 is the sender's prediction of ``k + 1``, as for a message
of step ``k``; its step, state and the recorded ages are its own (``max_age``
still counts from its step).  Without this, a reference built from the
plan of a message one step old lags by one step (on the chapter 5 circle,
about ``v T = 2 cm``).  A
member whose own state is stale (its plant says so) does not broadcast it as
the state of a new step: its neighbours keep its last good message, whose age
then grows until ``max_age`` drops it.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..errors import DMPCError, ParameterError
from ..messages import LEADER, StateMessage
from .msgs.clock import NS_PER_S, time_to_ns
from .msgs.convert import from_agent_state, step_record, to_agent_state
from .msgs.dmpc_msgs import AgentState, StepRecord
from .wire import STATE, QoS, Wire

__all__ = ["RECORDS", "REFUSALS", "Heard", "Ros2Transport"]

#: Why a received ``AgentState`` was refused, in the order the checks run.
REFUSALS = ("other_run", "undecodable", "sender_mismatch", "wrong_length", "nonfinite", "replayed")
#: QoS of the step records: reliable, volatile, a deep keep-last (a recorder busy writing must not lose them).
RECORDS = QoS(reliable=True, transient_local=False, depth=100)


@dataclass(frozen=True)
class Heard:
    """A state message as received.

    Attributes
    ----------
    message : StateMessage
        The decoded message (``time``: its sample time, wall s).
    recv_time : float
        Receive wall time (s).
    stamp : float
        Header stamp (the sample time, wall s).
    seq : int
        The sender's sequence number.
    run_id : str
        The run it belongs to.
    """

    message: StateMessage
    recv_time: float
    stamp: float
    seq: int
    run_id: str


def _advanced(msg: StateMessage, step: int) -> StateMessage:
    """Return ``msg`` with its plans advanced from its step to ``step`` (module docstring); itself when current."""
    shift = int(step) - int(msg.step)
    if shift <= 0 or (msg.plan is None and msg.output_plan is None):
        return msg

    def advance(rows: tuple[tuple[float, ...], ...] | None) -> tuple[tuple[float, ...], ...] | None:
        if not rows:
            return rows
        H = len(rows)
        return tuple(rows[min(shift + r, H - 1)] for r in range(H))

    return replace(msg, plan=advance(msg.plan), output_plan=advance(msg.output_plan))


def _finite(msg: StateMessage) -> bool:
    values = [msg.state, msg.output or (), *(msg.plan or ()), *(msg.output_plan or ()), *msg.extras.values()]
    return all(math.isfinite(v) for row in values for v in row)


class Ros2Transport:
    """One member's ``dmpc/state`` publisher and its sources' subscriptions: a ``Transport``.

    Parameters
    ----------
    wire : Wire
        The member's connection.
    member : int
        This member (agent index, or :data:`~dmpc.messages.LEADER`; ``None`` for a listener that publishes nothing).
    topics : mapping of int to str
        ``{member: its dmpc/state topic}`` of every member this one publishes as or listens to.
    sources : iterable of int
        Members whose states to subscribe to.
    N : int
        Number of agents (length of the age rows).
    run_id : str, optional
        The run's identity; ``None``: adopt the first one heard from the leader (or any source).
    shapes : mapping of int to (int, int), optional
        ``{member: (n, p)}``: messages of other sizes are refused.
    frame_id : str
        The world frame stamped on the messages.
    record_topic : str, optional
        Where this agent publishes its step records.
    sample_info : callable, optional
        ``sample_info(step) -> (stamp_ns, fresh)`` of this member's own state at ``step`` (its plant's
        :meth:`~dmpc.ros2.plant.RobotPlant.fresh`); a state that is not fresh is not broadcast.
    local_stats : callable, optional
        ``local_stats() -> dict`` merged into :meth:`stats` (the plant's odometry and command statistics).
    on_state : callable, optional
        Called as ``on_state(heard)`` with every accepted message (the recorder).
    """

    def __init__(self, wire: Wire, member: int | None, topics: Mapping[int, str], sources: Iterable[int], N: int, *,
                 run_id: str | None = None, shapes: Mapping[int, tuple[int, int]] | None = None,
                 frame_id: str = "world", record_topic: str | None = None,
                 sample_info: Callable[[int], tuple[int, bool] | None] | None = None,
                 local_stats: Callable[[], Mapping[str, Any]] | None = None,
                 on_state: Callable[[Heard], None] | None = None):  # fmt: skip
        self.wire = wire
        self.member = member
        self.topics = {int(m): str(t) for m, t in topics.items()}
        self.sources = tuple(int(s) for s in sources)
        self.N = int(N)
        self.run_id = run_id
        self.shapes = {int(m): (int(s[0]), int(s[1])) for m, s in (shapes or {}).items()}
        self.frame_id = str(frame_id)
        self.sample_info = sample_info
        self.local_stats = local_stats
        self.on_state = on_state
        self.refused: Counter[str] = Counter()
        self._refused_since: Counter[str] = Counter()
        self.received = 0
        self.published = 0
        self.withheld = 0
        self._seq = 0
        self._record_seq = 0
        self._cond = threading.Condition()
        self._newest: dict[int, Heard] = {}
        self._last_seq: dict[int, int] = {}
        self._stats: dict[int, dict[str, Any]] = {}
        missing = [s for s in self.sources if s not in self.topics]
        if missing:
            raise ParameterError(f"sources {missing} have no dmpc/state topic in topics")
        self._pub = None
        if member is not None:
            if int(member) not in self.topics:
                raise ParameterError(f"member {member} has no dmpc/state topic in topics")
            self._pub = wire.publisher(self.topics[int(member)], AgentState, STATE)
        self._record_pub = wire.publisher(record_topic, StepRecord, RECORDS) if record_topic else None
        self._records: queue.Queue | None = None
        self._record_thread: threading.Thread | None = None
        self.record_errors = 0
        self.last_record_error: str | None = None
        self._subs = [wire.subscribe(self.topics[s], AgentState, self._receiver(s), STATE) for s in self.sources]

    # ------------------------------------------------------------------ intake (the wire's thread)
    def _refuse(self, reason: str) -> None:
        with self._cond:
            self.refused[reason] += 1
            self._refused_since[reason] += 1

    def _receiver(self, source: int) -> Callable[[AgentState, float], None]:
        def on_message(msg: AgentState, recv: float) -> None:
            self._on_state(source, msg, recv)

        return on_message

    def _on_state(self, source: int, msg: AgentState, recv: float) -> None:
        try:
            with self._cond:
                if self.run_id is None and (source == LEADER or LEADER not in self.sources):
                    self.run_id = str(msg.run_id)  # adopted: from now on only this run's messages are taken
                    self._cond.notify_all()
            if self.run_id is None or msg.run_id != self.run_id:
                self._refuse("other_run")
                return
            try:
                message = from_agent_state(msg)
                stamp = time_to_ns(msg.header.stamp) / NS_PER_S
            except (DMPCError, ValueError, TypeError, AttributeError):
                self._refuse("undecodable")
                return
            if message.agent != source:
                self._refuse("sender_mismatch")
                return
            shape = self.shapes.get(source)
            if shape is not None:
                n, p = shape
                ok = len(message.state) == n and (message.output is None or len(message.output) == p)
                ok = ok and all(len(r) == n for r in message.plan or ()) and \
                    all(len(r) == p for r in message.output_plan or ())  # fmt: skip
                if not ok:
                    self._refuse("wrong_length")
                    return
            if not _finite(message) or not math.isfinite(stamp):
                self._refuse("nonfinite")
                return
            heard = Heard(message, recv, stamp, int(msg.seq), str(msg.run_id))
            with self._cond:
                if int(msg.seq) <= self._last_seq.get(source, 0):
                    self.refused["replayed"] += 1
                    self._refused_since["replayed"] += 1
                    return
                self._last_seq[source] = int(msg.seq)
                self.received += 1
                newest = self._newest.get(source)
                if newest is None or message.step >= newest.message.step:
                    self._newest[source] = heard
                self._cond.notify_all()
            if self.on_state is not None:
                self.on_state(heard)
        except Exception:  # never raise in the wire's thread
            self._refuse("undecodable")

    # ------------------------------------------------------------------ publishing
    def publish(self, message: StateMessage) -> None:
        """Publish this member's ``message`` as an ``AgentState`` (not a stale state: see the module docstring)."""
        if self._pub is None:
            raise ParameterError("this transport publishes nothing (member=None)")
        if self.run_id is None:
            raise ParameterError("the run's identity is not known yet: give run_id= or wait for the leader")
        stamp_ns = None
        if self.sample_info is not None:
            info = self.sample_info(message.step)
            if info is not None:
                stamp_ns, fresh = info
                if not fresh:
                    self.withheld += 1
                    return
        self._seq += 1
        self._pub.publish(to_agent_state(message, run_id=self.run_id, seq=self._seq,
                                         stamp_ns=stamp_ns if stamp_ns is not None and stamp_ns >= 0 else None,
                                         frame_id=self.frame_id))  # fmt: skip
        self.published += 1

    def publish_record(self, row: Mapping[str, Any]) -> None:
        """Publish one step record (a row of :func:`~dmpc.runtime.node._last_row`) as a ``StepRecord``.

        The record is converted and written on a thread of its own, off the loop's path from the
        odometry to the next command; :meth:`close` sends what is still queued.
        """
        if self._record_pub is None or self.member is None or self.member < 0:
            raise ParameterError("only an agent with a record topic publishes step records")
        self._record_seq += 1
        if self._records is None:
            self._records = queue.Queue()
            self._record_thread = threading.Thread(target=self._send_records, name="dmpc-records", daemon=True)
            self._record_thread.start()
        self._records.put((dict(row), self._record_seq, time.time_ns()))

    def _send_records(self) -> None:
        assert self._records is not None and self._record_pub is not None
        while True:
            item = self._records.get()
            if item is None:
                return
            row, seq, stamp = item
            try:
                self._record_pub.publish(step_record(row, run_id=self.run_id or "", agent=int(self.member or 0),
                                                     seq=seq, stamp_ns=stamp, frame_id=self.frame_id))  # fmt: skip
            except Exception as exc:  # counted, never raised in this thread
                self.record_errors += 1
                self.last_record_error = f"{type(exc).__name__}: {exc}"

    # ------------------------------------------------------------------ the Transport contract
    def newest(self, source: int) -> Heard | None:
        """Return the newest accepted message of ``source``."""
        with self._cond:
            return self._newest.get(source)

    def wait_any(self, sources: Iterable[int], timeout: float) -> dict[int, Heard]:
        """Wait (at most ``timeout`` s) until one of ``sources`` was heard; return the newest of each heard."""
        wanted = tuple(sources)
        with self._cond:
            self._cond.wait_for(lambda: any(s in self._newest for s in wanted), max(0.0, timeout))
            return {s: self._newest[s] for s in wanted if s in self._newest}

    def collect(self, receiver: int, sources: Iterable[int], step: int) -> dict[int, StateMessage]:
        """Return ``{source: newest message}`` for ``receiver`` at ``step`` (never waits); record the ages."""
        now = time.time()
        age_steps = np.full(self.N, np.nan)
        age_seconds = np.full(self.N, np.nan)
        transit = np.full(self.N, np.nan)
        leader_age = np.nan
        out: dict[int, StateMessage] = {}
        with self._cond:
            for j in (int(s) for s in sources):
                got = self._newest.get(j)
                age = np.inf if got is None else float(step - got.message.step)
                if j == LEADER:
                    leader_age = age
                elif 0 <= j < self.N:
                    age_steps[j] = age
                    if got is not None:
                        age_seconds[j], transit[j] = now - got.stamp, got.recv_time - got.stamp
                    else:
                        age_seconds[j] = np.inf
                if got is not None:
                    out[j] = _advanced(got.message, step)
            refused = np.array([self._refused_since[r] for r in REFUSALS], dtype=float)
            self._refused_since.clear()
        self._stats[int(receiver)] = {"age_steps": age_steps, "age_seconds": age_seconds, "transit": transit,
                                      "leader_age": leader_age, "refused": refused}  # fmt: skip
        return out

    def stats(self, receiver: int) -> dict[str, Any]:
        """Return what the last :meth:`collect` for ``receiver`` saw, with the plant's statistics (consumed).

        Returns
        -------
        dict
            ``age_steps`` (N,): ``k - step`` of each agent's message collected (``nan`` for
            non-sources, ``inf`` when none had arrived); ``age_seconds`` (N,): seconds from its sample
            time (stamp) to its collection; ``transit`` (N,): from its stamp to its arrival;
            ``leader_age``: the leader's age in steps; ``refused`` (len(REFUSALS),): messages refused
            since the previous collect, per reason; and the plant's ``local_stats()``.
        """
        out = self._stats.pop(int(receiver), {})
        if self.local_stats is not None:
            out.update(self.local_stats())
        return out

    def describe(self) -> dict[str, Any]:
        """JSON-able description (``result.meta["transport"]``)."""
        return {"type": "Ros2Transport", "wire": self.wire.describe(), "run_id": self.run_id, "mode": "free",
                "frame_id": self.frame_id, "topics": {str(m): t for m, t in sorted(self.topics.items())},
                "refusals": list(REFUSALS)}  # fmt: skip

    def close(self) -> None:
        """Send the step records still queued, and unsubscribe (the wire is the caller's to close)."""
        if self._records is not None and self._record_thread is not None:
            self._records.put(None)
            self._record_thread.join(timeout=5.0)
            self._records = None
        for sub in self._subs:
            sub.close()
        self._subs = []
