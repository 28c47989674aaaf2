"""A :class:`~dmpc.ros2.wire.Wire` over Zenoh: robots on ``rmw_zenoh`` (Jazzy and later) or behind the DDS bridge.

Both routes carry the same CDR bytes as DDS (:mod:`dmpc.ros2.msgs`); they
differ in the key expressions and the attachment (:mod:`dmpc.ros2.zenoh_format`
has the formats and where in rmw_zenoh's and the bridge's sources they come from):

- ``route="rmw_zenoh"``: keys ``<domain>/<topic>/<DDS type>/<RIHS01 hash>``;
  every sample carries rmw_zenoh's 33-byte attachment (sequence number from 1,
  source timestamp, publisher GID), and every sample received must carry one
  (a sample without, or with another layout, is refused and counted: a ROS
  subscriber drops it too).  The wire declares liveliness tokens for a node
  (``node_name``, default ``dmpc``) and for each of its publishers and
  subscriptions, so they appear in ``ros2 node list`` and ``ros2 topic list``
  of the robots.  It connects to the robots' Zenoh router (``rmw_zenohd``, TCP
  port 7447 by default): ``connect=["robot1.local:7447"]``.
- ``route="bridge"``: keys ``[<bridge namespace>/]<topic>``, CDR payloads,
  no attachment (``zenoh-bridge-ros2dds`` on the robot, listening on its
  ``--listen`` endpoint).

A subscription hears every type on its topic (rmw_zenoh route) and delivers
only the samples of its own DDS type and RIHS01 hash, as an rmw_zenoh
subscriber would; the others are counted (``"type"``, ``"type_hash"``), so a
robot whose message definitions differ shows up in :meth:`ZenohWire.stats`
instead of as silence.  Samples that do not decode are counted
(``"undecodable"``), and so are callbacks that raise (``"callback"``); nothing
raises in Zenoh's threads.

Sessions are configured as dmpc's Zenoh fleets are
(:func:`dmpc.transports.zenoh.session_config`): peer mode, multicast scouting
off, explicit endpoints only, retried in the background.  Transient-local
durability (late joiners get history) is not offered on Zenoh and is refused;
best effort maps to Zenoh's best-effort reliability; keep-last depth applies to
ROS subscribers, not to Zenoh's callbacks.

Needs the ``runtime`` extra (``eclipse-zenoh``) and the ``ros2`` extra (``cyclonedds`` for the message classes).
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

from ..errors import ParameterError
from .msgs.base import RosMessage
from .msgs.names import validate_topic_name
from .wire import QoS, WireError
from .zenoh_format import (
    Attachment,
    AttachmentError,
    bridge_key,
    check_domain,
    entity_token,
    gid_of,
    node_token,
    rmw_zenoh_key,
)

try:
    import zenoh

    from ..transports.zenoh import session_config, zenoh_version
except ImportError as exc:  # pragma: no cover - the runtime extra is missing
    raise ImportError("dmpc.ros2.zenoh_wire needs Eclipse Zenoh: pip install 'dmpc[runtime]' (eclipse-zenoh)") from exc

__all__ = ["REFUSALS", "ROUTES", "ZenohPublisher", "ZenohSubscription", "ZenohWire"]

#: The two ways to reach ROS 2 robots over Zenoh.
ROUTES = ("rmw_zenoh", "bridge")
#: How a wire joins the robots' Zenoh network (:class:`ZenohWire`'s ``mode``).
MODES = ("client", "peer")
#: Seconds a client wire waits at start for one of its endpoints (the robots' router) to answer.
CLIENT_TIMEOUT_S = 10.0
#: Why a received sample was not delivered.
REFUSALS = ("attachment", "type", "type_hash", "undecodable", "callback")


def _wire_config(mode: str, listen: str | None, connect: Sequence[str]) -> zenoh.Config:
    """Return the session configuration of a wire: the project's (:func:`session_config`), as a client or a peer.

    A client keeps retrying its endpoints in the background (a router that starts later is still reached); a
    peer connects to the routers and peers the gossip announces, like rmw_zenoh's nodes.
    """
    cfg = session_config(listen, connect)
    if mode == "client":
        cfg.insert_json5("mode", '"client"')
        # A client's session opens once it reaches one of its endpoints: wait for it up to CLIENT_TIMEOUT_S.
        cfg.insert_json5("connect/timeout_ms", str(int(CLIENT_TIMEOUT_S * 1000)))
    else:
        cfg.insert_json5("scouting/gossip/autoconnect", '["router", "peer"]')
    return cfg


def _message_class(msgtype: object) -> type:
    if not (isinstance(msgtype, type) and issubclass(msgtype, RosMessage)):
        raise ParameterError(f"{msgtype!r} is not a message class of dmpc.ros2.msgs")
    return msgtype


def _check_qos(qos: QoS) -> QoS:
    if not isinstance(qos, QoS):
        raise ParameterError(f"qos must be a dmpc.ros2.wire.QoS, got {qos!r}")
    if qos.transient_local:
        raise ParameterError("transient-local durability is not offered on the Zenoh route; use volatile QoS")
    return qos


class ZenohPublisher:
    """One topic's Zenoh publisher (made by :meth:`ZenohWire.publisher`)."""

    def __init__(self, wire: ZenohWire, topic: str, msgtype: type, qos: QoS, entity_id: int):
        self.topic, self.msgtype, self.qos = topic, msgtype, qos
        self._wire = wire
        self._lock = threading.Lock()
        self._seq = 0
        self.key = wire.key(topic, msgtype)
        reliability = zenoh.Reliability.RELIABLE if qos.reliable else zenoh.Reliability.BEST_EFFORT
        self._publisher = wire.session.declare_publisher(self.key, congestion_control=zenoh.CongestionControl.DROP,
                                                         reliability=reliability)  # fmt: skip
        self.token = wire.entity_token("MP", entity_id, topic, msgtype, qos)
        self.gid = gid_of(self.token or self.key)
        self._token = wire.declare_token(self.token)
        self._closed = False

    @property
    def sequence_number(self) -> int:
        """The sequence number of the last message sent (0 before the first)."""
        return self._seq

    def matched(self) -> bool:
        """Whether a Zenoh subscriber currently matches the key."""
        return bool(self._publisher.matching_status.matching)

    def publish(self, message: Any) -> None:
        """Send ``message`` (an instance of the topic's class, or its CDR bytes)."""
        if isinstance(message, (bytes, bytearray, memoryview)):
            payload = bytes(message)
        elif isinstance(message, self.msgtype):
            payload = message.serialize()
        else:
            raise ParameterError(f"{self.topic} publishes {self.msgtype.__name__}, got {type(message).__name__}")
        with self._lock:
            if self._closed:
                raise WireError(f"the publisher of {self.topic} is closed")
            attachment = None
            if self._wire.route == "rmw_zenoh":
                self._seq += 1
                attachment = Attachment(self._seq, time.time_ns(), self.gid).to_bytes()
            try:
                self._publisher.put(payload, attachment=attachment)
            except zenoh.ZError as exc:
                raise WireError(f"publishing on {self.key} failed: {exc}") from exc

    def close(self) -> None:
        """Undeclare the publisher and its liveliness token (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for entity in (self._token, self._publisher):
                if entity is not None:
                    try:
                        entity.undeclare()
                    except zenoh.ZError:
                        pass  # the session is closing already


class ZenohSubscription:
    """One topic's Zenoh subscription (made by :meth:`ZenohWire.subscribe`)."""

    def __init__(self, wire: ZenohWire, topic: str, msgtype: type, callback: Callable[[Any, float], None], qos: QoS,
                 entity_id: int):  # fmt: skip
        self.topic, self.msgtype, self.qos = topic, msgtype, qos
        self._wire, self._callback = wire, callback
        self._dds_type, self._hash = msgtype.dds_type_name(), msgtype.ros_type_hash()  # type: ignore[attr-defined]
        self.key = wire.key(topic, msgtype)
        listen = self.key.rsplit("/", 2)[0] + "/*/*" if wire.route == "rmw_zenoh" else self.key
        self._closed = False
        self._subscriber = wire.session.declare_subscriber(listen, self._on_sample)
        self._token = wire.declare_token(wire.entity_token("MS", entity_id, topic, msgtype, qos))

    def _on_sample(self, sample: Any) -> None:
        if self._closed:
            return
        received = time.time()
        try:
            if self._wire.route == "rmw_zenoh":
                *_, dds_type, type_hash = str(sample.key_expr).split("/")
                if dds_type != self._dds_type:
                    self._wire.refuse("type")
                    return
                if type_hash != self._hash:
                    self._wire.refuse("type_hash")
                    return
                attachment = sample.attachment
                Attachment.from_bytes(None if attachment is None else attachment.to_bytes())
            message = self.msgtype.deserialize(sample.payload.to_bytes())  # type: ignore[attr-defined]
        except AttachmentError:
            self._wire.refuse("attachment")
            return
        except Exception:
            self._wire.refuse("undecodable")
            return
        try:
            self._callback(message, received)
        except Exception:
            self._wire.refuse("callback")
            return
        self._wire.count_received()

    def close(self) -> None:
        """Stop delivering and undeclare the subscriber and its token (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for entity in (self._token, self._subscriber):
            if entity is not None:
                try:
                    entity.undeclare()
                except zenoh.ZError:
                    pass


class ZenohWire:
    """The ROS 2 graph over Zenoh, without a ROS installation.

    Parameters
    ----------
    connect : sequence of str
        ``"host:port"`` endpoints to connect to: the robots' ``rmw_zenohd`` router (port 7447 by default) or
        their bridge's listening endpoint.
    mode : {"client", "peer"}
        ``"client"`` (default): every sample goes through the endpoints of ``connect`` (the robots' router
        routes it to their nodes; a Zenoh 1.x router does not broker data between two *peers* that are not
        connected to each other, measured: 0 of 20 samples, against 20 of 20 for clients). ``"peer"``:
        a peer that also listens on ``listen`` and connects to the peers the router's gossip announces, as
        rmw_zenoh's own nodes do.
    listen : str, optional
        ``"host:port"`` to listen on (``mode="peer"`` only; other peers may then connect to this process).
    route : {"rmw_zenoh", "bridge"}
        The robots' side: ROS 2 on ``rmw_zenoh``, or ROS 2 on DDS behind ``zenoh-bridge-ros2dds``.
    domain : int
        ``ROS_DOMAIN_ID`` (rmw_zenoh puts it first in every key; the bridge route ignores it).
    bridge_namespace : str
        The bridge's ``namespace`` setting (``"/"``: none).
    node_name, node_namespace : str
        The ROS node the liveliness tokens declare (rmw_zenoh route).

    Raises
    ------
    ParameterError
        A bad route, domain, endpoint or name.
    WireError
        Zenoh could not open the session.
    """

    def __init__(
        self,
        connect: Sequence[str],
        *,
        mode: str = "client",
        listen: str | None = None,
        route: str = "rmw_zenoh",
        domain: int = 0,
        bridge_namespace: str = "/",
        node_name: str = "dmpc",
        node_namespace: str = "/",
    ):
        if route not in ROUTES:
            raise ParameterError(f"route must be one of {ROUTES}, got {route!r}")
        if isinstance(connect, str):
            raise ParameterError(f"connect must be a sequence of 'host:port' endpoints, got the string {connect!r}")
        self.route, self.domain = route, check_domain(domain)
        if mode not in MODES:
            raise ParameterError(f"mode must be one of {MODES}, got {mode!r}")
        if mode == "client" and listen is not None:
            raise ParameterError("listen= needs mode='peer' (a Zenoh client listens nowhere)")
        self.mode, self.connect, self.listen = mode, [str(c) for c in connect], listen
        self.bridge_namespace = "/" if bridge_namespace in ("", "/") else validate_topic_name(bridge_namespace)
        self.node_name = validate_topic_name(node_name)[1:]
        if "/" in self.node_name:
            raise ParameterError(f"node_name must be one name without '/', got {node_name!r}")
        self.node_namespace = "/" if node_namespace in ("", "/") else validate_topic_name(node_namespace)
        try:
            self.session = zenoh.open(_wire_config(mode, listen, self.connect))
        except (zenoh.ZError, ValueError) as exc:
            raise WireError(f"Zenoh could not open a session (connect={self.connect}, listen={listen}): {exc}") from exc
        self.zid = str(self.session.info.zid())
        self._lock = threading.Lock()
        self._entities: list[ZenohPublisher | ZenohSubscription] = []
        self._next_id = 1
        self.refused: Counter[str] = Counter()
        self.received = 0
        self._closed = False
        self._node_token = self.declare_token(self._node_token_text())

    # ------------------------------------------------------------------ names
    def key(self, topic: str, msgtype: type) -> str:
        """Return the Zenoh key of ``topic`` for messages of ``msgtype`` on this wire's route."""
        cls = _message_class(msgtype)
        if self.route == "bridge":
            return bridge_key(topic, self.bridge_namespace)
        return rmw_zenoh_key(self.domain, topic, cls.dds_type_name(), cls.ros_type_hash())  # type: ignore[attr-defined]

    def _node_token_text(self) -> str | None:
        if self.route != "rmw_zenoh":
            return None
        return node_token(self.domain, self.zid, 0, self.node_name, self.node_namespace)

    def entity_token(self, kind: str, entity_id: int, topic: str, msgtype: type, qos: QoS) -> str | None:
        """Return the liveliness token of a publisher or subscription of this wire (``None`` on the bridge route)."""
        if self.route != "rmw_zenoh":
            return None
        cls = _message_class(msgtype)
        return entity_token(kind, self.domain, self.zid, 0, entity_id, self.node_name, topic, cls.dds_type_name(),
                            cls.ros_type_hash(), qos, namespace=self.node_namespace)  # type: ignore[attr-defined]  # fmt: skip

    def declare_token(self, token: str | None) -> Any:
        """Declare a liveliness token (nothing for ``None``); return it."""
        if token is None:
            return None
        try:
            return self.session.liveliness().declare_token(token)
        except zenoh.ZError as exc:
            raise WireError(f"Zenoh refused the liveliness token {token!r}: {exc}") from exc

    # ------------------------------------------------------------------ the Wire contract
    def _entity_id(self) -> int:
        with self._lock:
            if self._closed:
                raise WireError("the Zenoh wire is closed")
            self._next_id += 1
            return self._next_id

    def publisher(self, topic: str, msgtype: type, qos: QoS) -> ZenohPublisher:
        """Return a publisher of ``msgtype`` on the ROS topic ``topic``."""
        name = validate_topic_name(topic)
        publisher = ZenohPublisher(self, name, _message_class(msgtype), _check_qos(qos), self._entity_id())
        with self._lock:
            self._entities.append(publisher)
        return publisher

    def subscribe(
        self, topic: str, msgtype: type, callback: Callable[[Any, float], None], qos: QoS
    ) -> ZenohSubscription:
        """Subscribe to ``topic``: ``callback(message, receive_wall_time_s)`` for every sample of ``msgtype``."""
        name = validate_topic_name(topic)
        if not callable(callback):
            raise ParameterError(f"callback must be callable, got {callback!r}")
        subscription = ZenohSubscription(self, name, _message_class(msgtype), callback, _check_qos(qos),
                                         self._entity_id())  # fmt: skip
        with self._lock:
            self._entities.append(subscription)
        return subscription

    def refuse(self, reason: str) -> None:
        """Count a sample that was not delivered, by reason (:data:`REFUSALS`)."""
        with self._lock:
            self.refused[reason] += 1

    def count_received(self) -> None:
        """Count a delivered sample."""
        with self._lock:
            self.received += 1

    def stats(self) -> dict[str, Any]:
        """Return the samples delivered and refused (per reason) so far."""
        with self._lock:
            return {"received": self.received, "refused": {r: self.refused.get(r, 0) for r in REFUSALS}}

    def describe(self) -> dict[str, Any]:
        """Return the middleware, route, domain, endpoints and Zenoh id, JSON-able."""
        node = f"{self.node_namespace.rstrip('/')}/{self.node_name}" if self.route == "rmw_zenoh" else None
        namespace = self.bridge_namespace if self.route == "bridge" else None
        return {"middleware": "zenoh", "zenoh": zenoh_version(), "route": self.route, "domain": self.domain,
                "mode": self.mode, "connect": list(self.connect), "listen": self.listen, "zid": self.zid,
                "bridge_namespace": namespace, "node": node}  # fmt: skip

    def close(self) -> None:
        """Close every publisher and subscription, the node's token and the session (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            entities, self._entities = self._entities, []
        for entity in entities:
            entity.close()
        if self._node_token is not None:
            try:
                self._node_token.undeclare()
            except zenoh.ZError:
                pass
        try:
            self.session.close()
        except zenoh.ZError:
            pass

    def __enter__(self) -> ZenohWire:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
