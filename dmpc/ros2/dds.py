"""The DDS :class:`~dmpc.ros2.wire.Wire`: ROS 2 topics through Cyclone DDS, without a ROS installation.

ROS 2's default middlewares (``rmw_cyclonedds_cpp``, ``rmw_fastrtps_cpp``) put
a topic ``/minilab1/cmd_vel`` on the DDS topic ``rt/minilab1/cmd_vel`` with the
type ``geometry_msgs::msg::dds_::Twist_`` (:mod:`dmpc.ros2.msgs.names`), in
the DDS domain ``ROS_DOMAIN_ID``.  A :class:`DdsWire` is one DDS
``DomainParticipant`` of the ``cyclonedds`` package (whose wheel bundles the C
library): one data writer per :meth:`~DdsWire.publisher`, one data reader per
:meth:`~DdsWire.subscribe`, with the ROS 2 QoS of :class:`~dmpc.ros2.wire.QoS`
mapped to DDS policies one to one (reliability, durability, keep-last depth).

Samples are taken on one thread of the wire's own (a DDS wait set over every
reader), never in Cyclone's receive threads, and handed to the callbacks
there; an exception of a callback is counted (:attr:`DdsWire.callback_errors`)
and never reaches the middleware.

Discovery settings (interface, peers, multicast) come from
:mod:`dmpc.ros2.discovery`, set before the first participant;
``CYCLONEDDS_URI`` wins when the environment has it.

Needs the ``ros2`` extra (``pip install 'dmpc[ros2]'``); importing this module
without ``cyclonedds`` raises :class:`ImportError`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

try:
    from cyclonedds.core import (
        DDSException,
        GuardCondition,
        InstanceState,
        Policy,
        Qos,
        ReadCondition,
        SampleState,
        ViewState,
        WaitSet,
    )
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration
except ImportError as exc:  # pragma: no cover - depends on the installed extras
    raise ImportError("dmpc.ros2.dds needs Cyclone DDS: pip install 'dmpc[ros2]' (cyclonedds)") from exc

from ..errors import ParameterError
from .discovery import (
    ENV,
    Discovery,
    check_domain,
    configure_discovery,
    domain_from_env,
    participant_closed,
    participant_opened,
)
from .msgs.names import dds_topic_name
from .wire import QoS, WireError

__all__ = ["MAX_BLOCKING", "DdsWire", "cyclonedds_version", "wait_matched"]

#: Seconds a reliable writer may block when a reader's history is full, before ``publish`` fails.
MAX_BLOCKING = 0.1
#: Samples taken from one reader per wake-up (more wait for the next wake-up).
_TAKE = 64


def cyclonedds_version() -> str:
    """Return the installed ``cyclonedds`` version (``"unknown"`` when not found)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("cyclonedds")
    except PackageNotFoundError:  # pragma: no cover
        return "unknown"


def _qos(qos: QoS, writer: bool) -> Qos:
    reliability = (Policy.Reliability.Reliable(max_blocking_time=duration(seconds=MAX_BLOCKING)) if qos.reliable
                   else Policy.Reliability.BestEffort)  # fmt: skip
    durability = Policy.Durability.TransientLocal if qos.transient_local else Policy.Durability.Volatile
    policies = [reliability, durability, Policy.History.KeepLast(qos.depth)]
    if writer:
        # What rclcpp's writers do: an unregistered instance is not disposed (late readers of a
        # transient-local topic still get it).
        policies.append(Policy.WriterDataLifecycle(autodispose=False))
    return Qos(*policies)


#: Longest wait, in seconds, for the acknowledgement of written samples when a wire closes (:meth:`DdsWire.close`).
LINGER_S = 2.0


class _Publisher:
    """One DDS data writer (:class:`~dmpc.ros2.wire.Publisher`)."""

    def __init__(self, wire: DdsWire, topic: str, writer: DataWriter):
        self._wire = wire
        self.topic = topic
        self._writer = writer
        self.published = 0

    def publish(self, message: Any) -> None:
        """Write ``message``.

        Raises
        ------
        WireError
            The writer is closed, or Cyclone refused the sample (a reliable writer blocked
            longer than :data:`MAX_BLOCKING`, a message of another type).
        """
        if self._wire.closed:
            raise WireError(f"publish on {self.topic}: the wire is closed")
        try:
            self._writer.write(message)
        except DDSException as exc:
            raise WireError(f"publish on {self.topic} failed: {exc}") from exc
        except (TypeError, AttributeError, ValueError, KeyError) as exc:
            raise WireError(f"publish on {self.topic}: {type(message).__name__} cannot be written as this "
                            f"topic's type: {exc}") from exc  # fmt: skip
        self.published += 1


class _Subscription:
    """One DDS data reader feeding a callback from the wire's thread (:class:`~dmpc.ros2.wire.Subscription`)."""

    def __init__(self, wire: DdsWire, topic: str, reader: DataReader, condition: ReadCondition,
                 callback: Callable[[Any, float], None]):  # fmt: skip
        self._wire = wire
        self.topic = topic
        self.reader = reader
        self.condition = condition
        self.callback = callback
        self.closed = False
        self.received = 0

    def close(self) -> None:
        """Stop the callbacks and delete the reader."""
        self._wire._drop(self)


class DdsWire:
    """One DDS participant on a ROS 2 domain: publishers and subscriptions on ROS names.

    Parameters
    ----------
    domain : int, optional
        The DDS domain (``ROS_DOMAIN_ID``; from the environment when ``None``, else 0).
    discovery : Discovery, optional
        Discovery settings (:func:`configure_discovery`; ``CYCLONEDDS_URI`` wins when set).
    name : str
        A label of the member (logs, :meth:`describe`).

    Raises
    ------
    ParameterError
        ``domain`` is not a ROS 2 domain id.
    WireError
        Cyclone refused the participant (an unreadable configuration, no usable interface).
    """

    def __init__(self, domain: int | None = None, discovery: Discovery | None = None, name: str = ""):
        self.domain = domain_from_env() if domain is None else check_domain("domain", domain)
        self.name = str(name)
        self.discovery = discovery
        self.config_source = configure_discovery(discovery)
        try:
            self.participant = DomainParticipant(self.domain)
        except DDSException as exc:
            raise WireError(f"Cyclone DDS refused a participant on domain {self.domain} ({exc}); check "
                            f"{ENV} and the network interface") from exc  # fmt: skip
        participant_opened()
        self.closed = False
        #: Exceptions raised by subscription callbacks (counted, never raised in the middleware).
        self.callback_errors = 0
        self.last_error: str | None = None
        self._topics: dict[str, Topic] = {}
        self._subs: list[_Subscription] = []
        self._pubs: list[_Publisher] = []
        self._mutex = threading.Lock()
        self._waitset = WaitSet(self.participant)
        self._wake = GuardCondition(self.participant)
        self._waitset.attach(self._wake)
        self._thread = threading.Thread(target=self._run, name=f"dds-{self.name or self.domain}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ entities
    def _topic(self, topic: str, msgtype: type) -> Topic:
        dds_name = dds_topic_name(topic)
        with self._mutex:
            found = self._topics.get(dds_name)
            if found is not None:
                if found.data_type is not msgtype:
                    raise ParameterError(f"topic {topic} is already used with {found.data_type.__name__} in this "
                                         f"wire, not {msgtype.__name__}")  # fmt: skip
                return found
            try:
                made = Topic(self.participant, dds_name, msgtype)
            except DDSException as exc:
                raise WireError(f"Cyclone DDS refused topic {dds_name} of {msgtype.__name__}: {exc}") from exc
            except (TypeError, AttributeError) as exc:
                raise ParameterError(f"{msgtype!r} is not a DDS message type (an IdlStruct class): {exc}") from exc
            self._topics[dds_name] = made
            return made

    def publisher(self, topic: str, msgtype: type, qos: QoS) -> _Publisher:
        """Return a data writer of ``msgtype`` on the ROS topic ``topic`` (DDS ``rt/...``) with ROS 2 QoS ``qos``."""
        self._check_open()
        t = self._topic(topic, msgtype)
        try:
            writer = DataWriter(self.participant, t, qos=_qos(qos, writer=True))
        except DDSException as exc:
            raise WireError(f"Cyclone DDS refused a writer on {topic}: {exc}") from exc
        pub = _Publisher(self, topic, writer)
        with self._mutex:
            self._pubs.append(pub)
        return pub

    def subscribe(self, topic: str, msgtype: type, callback: Callable[[Any, float], None], qos: QoS) -> _Subscription:
        """Subscribe to ``topic``: ``callback(message, receive_wall_time_s)`` on the wire's thread for every sample."""
        self._check_open()
        if not callable(callback):
            raise ParameterError(f"callback must be callable, got {callback!r}")
        t = self._topic(topic, msgtype)
        try:
            reader = DataReader(self.participant, t, qos=_qos(qos, writer=False))
            cond = ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any)
        except DDSException as exc:
            raise WireError(f"Cyclone DDS refused a reader on {topic}: {exc}") from exc
        sub = _Subscription(self, topic, reader, cond, callback)
        with self._mutex:
            self._subs.append(sub)
            self._waitset.attach(cond)
        self._wake.set(True)
        return sub

    def matched(self, topic: str) -> int:
        """Return how many remote readers and writers match this wire's entities on ``topic`` (discovery is done)."""
        count = 0
        with self._mutex:
            for pub in self._pubs:
                if pub.topic == topic:
                    count += _matched_count(pub._writer.get_matched_subscriptions)
            for sub in self._subs:
                if sub.topic == topic and not sub.closed:
                    count += _matched_count(sub.reader.get_matched_publications)
        return count

    def _drop(self, sub: _Subscription) -> None:
        with self._mutex:
            if sub.closed:
                return
            sub.closed = True
            if sub in self._subs:
                self._subs.remove(sub)
            try:
                self._waitset.detach(sub.condition)
            except DDSException:  # pragma: no cover - already detached
                pass
        self._wake.set(True)

    def _check_open(self) -> None:
        if self.closed:
            raise WireError(f"the DDS wire {self.name or self.domain} is closed")

    # ------------------------------------------------------------------ the reader thread
    def _run(self) -> None:
        timeout = duration(milliseconds=200)
        while not self.closed:
            try:
                self._waitset.wait(timeout)
            except DDSException:  # pragma: no cover - the wait set went away at close
                break
            self._wake.set(False)
            with self._mutex:
                subs = list(self._subs)
            for sub in subs:
                self._drain(sub)

    def _drain(self, sub: _Subscription) -> None:
        while not sub.closed and not self.closed:
            try:
                samples = sub.reader.take(_TAKE, condition=sub.condition)
            except DDSException:  # pragma: no cover - the reader was deleted meanwhile
                return
            except Exception as exc:  # an undecodable sample: counted, never raised here
                self._count(f"{sub.topic}: {type(exc).__name__}: {exc}")
                return
            if not samples:
                return
            now = time.time()
            for sample in samples:
                if not getattr(getattr(sample, "sample_info", None), "valid_data", True):
                    continue  # a dispose or unregister notice
                sub.received += 1
                try:
                    sub.callback(sample, now)
                except Exception as exc:  # never let a callback's exception escape
                    self._count(f"{sub.topic}: {type(exc).__name__}: {exc}")
            if len(samples) < _TAKE:
                return

    def _count(self, what: str) -> None:
        with self._mutex:
            self.callback_errors += 1
            self.last_error = what

    # ------------------------------------------------------------------ the contract
    def _linger(self) -> None:
        """Wait (at most :data:`LINGER_S` in all) until the matched reliable readers acknowledged what was written.

        Deleting a writer drops the samples it has not delivered yet: a member's last step record, written
        just before it ends, would be lost to the recorder on a busy machine.
        """
        deadline = time.monotonic() + LINGER_S
        with self._mutex:
            pubs = [p for p in self._pubs if p.published]
        for pub in pubs:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            try:
                pub._writer.wait_for_acks(int(left * 1e9))
            except DDSException:  # pragma: no cover - a writer already gone
                continue

    def close(self) -> None:
        """Stop the reader thread and delete the participant with every writer and reader (idempotent)."""
        if self.closed:
            return
        self._linger()
        self.closed = True
        self._wake.set(True)
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        with self._mutex:
            self._subs.clear()
            self._pubs.clear()
            self._topics.clear()
        # Deleting the participant deletes its children (writers, readers, conditions, the wait set).
        try:
            self.participant.__del__()
        except Exception:  # pragma: no cover - already deleted
            pass
        participant_closed()

    def describe(self) -> dict[str, Any]:
        """JSON-able description: middleware, domain, discovery and where its configuration came from."""
        return {"type": "DdsWire", "middleware": f"cyclonedds {cyclonedds_version()}", "domain": self.domain,
                "discovery": None if self.discovery is None else self.discovery.describe(),
                "config": self.config_source,
                "security": "none (DDS Security / SROS2 not configured: traffic is unsecured)"}  # fmt: skip

    def __enter__(self) -> DdsWire:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def wait_matched(wire: DdsWire, topics: Sequence[str], timeout: float) -> list[str]:
    """Wait until every topic of ``topics`` has a matched peer; return those still unmatched after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        missing = [t for t in topics if wire.matched(t) == 0]
        if not missing or time.monotonic() >= deadline:
            return missing
        time.sleep(0.01)


#: How many times a matched-entities query is asked again when an entity matched during it.
_MATCH_RETRIES = 50


def _matched_count(query: Callable[[], list[Any]]) -> int:
    """Return ``len(query())`` of a cyclonedds matched-entities query, asked again while discovery races it.

    cyclonedds sizes the list by one call and fills it by a second, which returns the count of *now*: an
    entity that matched in between makes it index past its buffer (``IndexError: invalid index``).  Each
    retry is a fresh pair of calls; the race needs a match inside that window, so it ends within a few.
    """
    for _ in range(_MATCH_RETRIES - 1):
        try:
            return len(query())
        except IndexError:
            continue
    return len(query())
