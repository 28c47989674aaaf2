"""The :class:`~dmpc.transports.base.Transport` over Eclipse Zenoh, peer to peer on explicit endpoints (SPEC section 8).

Every member of a fleet (agents ``0..N-1``, optionally the leader and the
recorder) opens one Zenoh session in ``peer`` mode that listens on its own
endpoint and connects to the endpoints of the members ranked before it
(agents by index, then the leader, then the recorder): one link per pair,
opened by the later member, a full mesh.  The endpoints are
given per member (``{member: "host:port"}``, e.g. from a fleet file), or as a
block of loopback ports (``base_port + id``; the leader uses ``base_port + N``,
the recorder ``base_port + N + 1``).  Multicast scouting is off and gossip
connects to no one, so discovery needs no multicast route (sandboxes, containers, robot Wi-Fi
that filters it); the mesh comes from the explicit endpoints alone, and a
link whose peer comes up late is retried in the background every
:data:`RETRY_MAX_MS` milliseconds at most.

Key expressions (``<id>`` is the agent index, ``leader`` or ``recorder``):

- ``fleet/<id>/state``: the member's :class:`~dmpc.messages.StateMessage`
  (:meth:`~dmpc.messages.StateMessage.to_bytes`); the Zenoh attachment carries
  the sender's wall clock at publication (little-endian float64, seconds since
  the epoch), so receivers on a shared clock measure the transit latency;
- ``fleet/<id>/hello``: start and stop handshakes (:meth:`ZenohTransport.barrier`,
  :meth:`ZenohTransport.finish`);
- ``fleet/<id>/record``: an agent's step records, for the recorder
  (:mod:`dmpc.runtime.recorder`).

Every payload travels in an :class:`~dmpc.messages.Envelope` that names its
run, sender and key expression and carries an authenticator (``"none"`` on an
insecure fleet; HMAC-SHA256 or Ed25519 with :mod:`dmpc.runtime.security`).
Every received payload is checked before it is stored, in this order, and
refused (counted per reason in :attr:`ZenohTransport.refused`, never raised in
Zenoh's callback threads) when it is not: decodable (``"undecodable"``), of a
known version (``"unknown_version"``), from a fleet member's key expression
(``"unknown_sender"``), sent by the member of that key expression
(``"sender_mismatch"``), of this member's run (``"other_run"``), authentic (``"unauthenticated"``), of the sender's
dimensions (``"wrong_length"``), finite (``"nonfinite"``), of a plausible step
(``"step_window"``: within ``step_window`` steps of the receiver's own step)
and new (``"replayed"``: a second message for a step already received).

A transport subscribes to the state topics of the sources it was given and
keeps, per source, the newest message with its receive time, plus a bounded
history by step (a synchronous agent needs the state of step ``k`` even when
the sender is already at ``k + 1``).

As a :class:`~dmpc.transports.base.Transport` (what the
:class:`~dmpc.scheduler.Scheduler` of each runtime process uses),
:meth:`ZenohTransport.collect` is where the synchrony mode lives:

- ``mode="sync"``: wait (at most ``timeout``) for the step-``k`` messages of
  the sources still alive (not silent for more than ``max_age`` steps), then
  give each source's message of step ``k``, else its newest of step ``<= k``;
- ``mode="async"``: never wait, give each source's newest message.

:meth:`ZenohTransport.stats` returns what that collect saw (message ages,
latencies, the wait, the messages refused since the previous collect), which
the scheduler records per step.

The run's identity (:attr:`ZenohTransport.run`) is given to every member (``dmpc fleet up``
draws a fresh one per run), or, for a member started without one, adopted from the first
authentic payload of agent 0, which draws one when it has none (:func:`new_run_id`).

Opening a session checks that the member's endpoint is free first: an endpoint
another process holds (another run of the same fleet, say) is an
:class:`EndpointInUseError` naming the member and the endpoint, at once.

Needs the ``runtime`` extra (``pip install 'dmpc[runtime]'``); importing this
module without Eclipse Zenoh raises :class:`ImportError`.
"""

from __future__ import annotations

import errno
import ipaddress
import json
import math
import re
import secrets
import socket
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

try:
    import zenoh
except ImportError as exc:  # pragma: no cover - depends on the installed extras
    raise ImportError("dmpc.transports.zenoh needs Eclipse Zenoh: pip install 'dmpc[runtime]' (eclipse-zenoh)") from exc

from ..errors import DMPCError, ParameterError
from ..messages import ENVELOPE_VERSION, LEADER, Envelope, EnvelopeError, StateMessage

__all__ = [
    "HOST",
    "MODES",
    "PREFIX",
    "RECORDER",
    "REFUSALS",
    "RETRY_MAX_MS",
    "ZENOH_LOG",
    "Authenticator",
    "EndpointInUseError",
    "PlainAuthenticator",
    "Received",
    "TransportError",
    "TransportInterrupted",
    "TransportTimeout",
    "ZenohTransport",
    "check_endpoint_free",
    "check_run_id",
    "describe_member",
    "describe_transport",
    "endpoint",
    "ephemeral_ports",
    "free_port_block",
    "hello_topic",
    "is_loopback",
    "member_from_name",
    "member_name",
    "member_port",
    "new_run_id",
    "record_topic",
    "session_config",
    "split_endpoint",
    "state_topic",
    "zenoh_version",
]

#: Loopback host used by default (tests and single-machine fleets).
HOST = "127.0.0.1"
#: Root of every key expression of the fleet.
PREFIX = "fleet"
#: Synchrony modes of :meth:`ZenohTransport.collect`.
MODES = ("sync", "async")
#: Member id of the recorder (agents are ``0..N-1``, the leader is :data:`~dmpc.messages.LEADER`).
RECORDER = -2
#: Why a received payload was refused, in the order the checks run (see the module docstring).
REFUSALS = ("undecodable", "unknown_version", "unknown_sender", "sender_mismatch", "other_run", "unauthenticated",
            "wrong_length", "nonfinite", "step_window", "replayed", "internal")  # fmt: skip
#: Longest pause between two attempts to connect to a peer that is not up yet (ms).
RETRY_MAX_MS = 250
#: Zenoh's log filter in member processes (``RUST_LOG`` overrides it): errors only, without the
#: "Received Data for unknown key_expr" that a peer closing its session mid-flight causes.
ZENOH_LOG = "error,zenoh::api::session=off"

_STAMP = struct.Struct("<d")
_HELLO_PERIOD = 0.02


class TransportTimeout(DMPCError, TimeoutError):
    """A handshake did not complete in time (the message names the missing members)."""


class TransportInterrupted(Exception):
    """:meth:`ZenohTransport.collect` was interrupted (:meth:`ZenohTransport.interrupt`: the member is stopping)."""


class TransportError(DMPCError, OSError):
    """A member's Zenoh session cannot be opened (the message names the member and why)."""


class EndpointInUseError(TransportError):
    """A member's endpoint is held by another process, or is not an address of this machine."""


#: What a run identity may hold (it travels in every envelope and names files).
RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")


def new_run_id(prefix: str = "") -> str:
    """Return a fresh run identity: ``<prefix>-<UTC time>-<64 random bits>`` (``prefix`` sanitised)."""
    stem = re.sub(r"[^A-Za-z0-9._-]", "-", str(prefix))[:48].strip("-.")
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return f"{stem + '-' if stem else ''}{stamp}-{secrets.token_hex(8)}"


def check_run_id(run: object, where: str = "run") -> str:
    """Return ``run`` if it is a valid run identity (letters, digits, ``._-``, at most 128), else raise.

    Raises
    ------
    ParameterError
        If it is not.
    """
    if not isinstance(run, str) or not RUN_ID.fullmatch(run):
        raise ParameterError(f"{where} must be 1 to 128 letters, digits, '.', '_' or '-' (starting with a letter or "
                             f"digit), got {run!r}")  # fmt: skip
    return run


class Authenticator(Protocol):
    """Seals outgoing payloads in an :class:`~dmpc.messages.Envelope` and checks incoming ones."""

    alg: str

    def seal(self, sender: str, key: str, body: bytes, run: str = "") -> bytes:
        """Return the envelope of ``body`` published by ``sender`` on ``key`` in run ``run``, serialised."""
        ...

    def verify(self, envelope: Envelope) -> bool:
        """Return whether ``envelope``'s authenticator is valid for its sender."""
        ...


class PlainAuthenticator:
    """The authenticator of an unsecured fleet: envelopes carry no tag, and only such envelopes are accepted."""

    alg = "none"

    def seal(self, sender: str, key: str, body: bytes, run: str = "") -> bytes:
        """Return the untagged envelope of ``body``."""
        return Envelope(ENVELOPE_VERSION, sender, key, body, run=run).to_bytes()

    def verify(self, envelope: Envelope) -> bool:
        """Accept untagged envelopes only (a tagged one means a secured sender: a misconfigured fleet)."""
        return envelope.alg == "none" and not envelope.tag


def zenoh_version() -> str:
    """Return the installed ``eclipse-zenoh`` version (``"unknown"`` when not found)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("eclipse-zenoh")
    except PackageNotFoundError:  # pragma: no cover
        return "unknown"


def describe_transport(
    mode: str,
    timeout: float,
    max_age: int | None,
    host: str,
    base_port: int | None,
    endpoints: Mapping[int, str] | None = None,
    security: str = "off",
) -> dict[str, Any]:
    """Return the JSON-able description of a fleet's transports (the same for every member)."""
    out = {"type": "ZenohTransport", "middleware": f"zenoh {zenoh_version()}", "mode": mode, "timeout": float(timeout),
           "max_age": max_age, "host": host, "base_port": None if base_port is None else int(base_port),
           "security": security}  # fmt: skip
    if endpoints is not None:
        out["endpoints"] = {member_name(m): e for m, e in sorted(endpoints.items())}
    return out


def member_name(member: int) -> str:
    """Return the key-expression chunk of a member: ``"3"`` for agent 3, ``"leader"``, ``"recorder"``."""
    if member == LEADER:
        return "leader"
    if member == RECORDER:
        return "recorder"
    return str(int(member))


def member_from_name(name: str) -> int | None:
    """Inverse of :func:`member_name` (``None`` for a name that is no member's)."""
    if name == "leader":
        return LEADER
    if name == "recorder":
        return RECORDER
    return int(name) if name.isdigit() and (name == "0" or not name.startswith("0")) else None


def state_topic(member: int) -> str:
    """Return ``fleet/<id>/state``."""
    return f"{PREFIX}/{member_name(member)}/state"


def hello_topic(member: int) -> str:
    """Return ``fleet/<id>/hello``."""
    return f"{PREFIX}/{member_name(member)}/hello"


def record_topic(member: int) -> str:
    """Return ``fleet/<id>/record``."""
    return f"{PREFIX}/{member_name(member)}/record"


def member_port(member: int, base_port: int, N: int) -> int:
    """Return a member's port in a loopback block: ``base_port + id``.

    The leader uses ``base_port + N`` and the recorder ``base_port + N + 1``.
    """
    if member == LEADER:
        return int(base_port) + int(N)
    if member == RECORDER:
        return int(base_port) + int(N) + 1
    return int(base_port) + int(member)


def endpoint(port: int, host: str = HOST, protocol: str = "tcp") -> str:
    """Return the Zenoh endpoint ``<protocol>/<host>:<port>``."""
    return f"{protocol}/{host}:{int(port)}"


def split_endpoint(address: str) -> tuple[str, int]:
    """Split ``"host:port"`` (``"[::1]:7447"`` for IPv6) into its host and port.

    Raises
    ------
    ParameterError
        If ``address`` is not ``host:port`` with a port in 1..65535.
    """
    host, sep, port = str(address).rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ParameterError(f"endpoint must be 'host:port' with a port in 1..65535, got {address!r}")
    return host, int(port)


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (``127.0.0.0/8``, ``::1``) or ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _bindable(host: str, port: int) -> OSError | None:
    """Return why ``host:port`` cannot be listened on now (``None`` if it can)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Zenoh's listener: TIME_WAIT does not count
            s.bind((host, int(port)))
    except OSError as exc:
        return exc
    return None


def check_endpoint_free(address: str, who: str = "member", *, hint: str = "") -> None:
    """Raise :class:`EndpointInUseError` when ``who`` cannot listen on ``address`` now.

    Parameters
    ----------
    address : str
        ``"host:port"``.
    who : str
        The member, for the message (``"agent 2"``).
    hint : str
        Appended to the message (how to move the endpoint).
    """
    host, port = split_endpoint(address)
    try:
        socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError as exc:
        raise EndpointInUseError(f"{who}: endpoint {address}: host {host!r} cannot be resolved ({exc})") from exc
    why = _bindable(host, port)
    if why is None:
        return
    if why.errno == errno.EADDRINUSE:
        text = f"{who}: endpoint {address} is already in use (another run of this fleet, or another program)"
    elif why.errno in (errno.EADDRNOTAVAIL, errno.EAFNOSUPPORT):
        text = f"{who}: endpoint {address} is not an address of this machine"
    elif why.errno == errno.EACCES:
        text = f"{who}: endpoint {address} needs privileges to listen on (a port below 1024?)"
    else:
        text = f"{who}: cannot listen on endpoint {address}: {why.strerror or why}"
    raise EndpointInUseError(text + (f"; {hint}" if hint else "")) from why


#: Ports below this are not drawn for a fleet (the well-known and commonly registered services' ports).
_FIRST_UNPRIVILEGED_BLOCK = 10000

#: The kernel's ephemeral port range where it cannot be read: Linux's default.
_DEFAULT_EPHEMERAL = (32768, 60999)


def ephemeral_ports(path: str = "/proc/sys/net/ipv4/ip_local_port_range") -> tuple[int, int]:
    """Return the kernel's ephemeral port range ``(first, last)``: where outgoing connections get their port.

    Read from ``path`` (Linux); Linux's default ``(32768, 60999)`` where it cannot be read or parsed.
    """
    try:
        with open(path, encoding="ascii") as f:
            first, last = (int(v) for v in f.read().split())
    except (OSError, ValueError):
        return _DEFAULT_EPHEMERAL
    if not 1 <= first <= last <= 65535:
        return _DEFAULT_EPHEMERAL
    return first, last


def free_port_block(count: int, host: str = HOST, attempts: int = 64, *, hosts: Sequence[str] | None = None) -> int:
    """Find ``count`` consecutive free TCP ports on ``host`` (on every one of ``hosts``) and return the first.

    The block is drawn below the kernel's ephemeral port range (:func:`ephemeral_ports`), from which the
    kernel takes the source port of every outgoing connection: the members of a fleet connect to each
    other while the later ones start, and a block inside that range could lose a port to one of those
    connections before its member listens on it.  Each candidate block is probed by binding its ports;
    they are released before returning, so another program may still take one, and the caller should
    use them at once.  When no block below the range is free, the kernel's own pick (inside it) is
    probed as before.

    Parameters
    ----------
    count : int
        Number of consecutive ports wanted (>= 1).
    host : str
        Address to probe; loopback by default.
    attempts : int
        Candidate blocks to try (each way) before giving up.
    hosts : sequence of str, optional
        Probe every one of these addresses instead of ``host`` (the block must be free on each).

    Returns
    -------
    int
        The first port of the block.

    Raises
    ------
    OSError
        If no block was found.
    """
    low = ephemeral_ports()[0]
    below = range(_FIRST_UNPRIVILEGED_BLOCK, low - count + 1)
    # drawn at random, so that runs started together draw different blocks
    candidates = [below[secrets.randbelow(len(below))] for _ in range(attempts)] if len(below) else []
    for base in [*candidates, *(None for _ in range(attempts))]:
        if base is None:  # below the range nothing was free: the kernel's pick, as before
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
                probe.bind((host, 0))
                base = probe.getsockname()[1]
        if base + count > 65535:
            continue
        if hosts is not None:
            if all(_bindable(h, p) is None for h in hosts for p in range(base, base + count)):
                return base
            continue
        held: list[socket.socket] = []
        try:
            for port in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                held.append(s)
                s.bind((host, port))
            return base
        except OSError:
            continue
        finally:
            for s in held:
                s.close()
    raise OSError(f"no block of {count} consecutive free TCP ports found on {host} after {attempts} attempts")


def session_config(
    listen: str | None,
    connect: Sequence[str],
    *,
    tls: Mapping[str, Any] | None = None,
    access_control: Mapping[str, Any] | None = None,
) -> zenoh.Config:
    """Return the Zenoh configuration of one member.

    Peer mode, listening on ``listen`` and connecting to every endpoint of
    ``connect`` (``"host:port"``); no multicast scouting, no gossip autoconnect; no
    initial scouting delay.  ``zenoh.open`` does not wait for the connections
    (members start in any order): each is retried in the background every
    50 ms at first, backing off to :data:`RETRY_MAX_MS`, so a peer that comes
    up late is connected within about that time.

    Parameters
    ----------
    listen : str or None
        ``"host:port"`` to listen on (``None``: listen nowhere).
    connect : sequence of str
        ``"host:port"`` of the peers.
    tls : mapping, optional
        Zenoh's ``transport/link/tls`` section (:mod:`dmpc.runtime.security`):
        every link is then TLS (with mutual authentication when it says so),
        and plain TCP is refused.
    access_control : mapping, optional
        Zenoh's ``access_control`` section (who may publish on which key expression).
    """
    proto = "tls" if tls else "tcp"

    def ep(address: str) -> str:
        host, port = split_endpoint(address)
        return endpoint(port, f"[{host}]" if ":" in host else host, proto)

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("listen/endpoints", json.dumps([ep(listen)] if listen else []))
    cfg.insert_json5("connect/endpoints", json.dumps([ep(a) for a in connect]))
    # A positive timeout: zenoh.open returns at once and keeps retrying in the background
    # (0 would mean "try once": a peer that dials before the other listens would never connect).
    cfg.insert_json5("connect/timeout_ms", "1")
    cfg.insert_json5("connect/exit_on_failure", "false")
    cfg.insert_json5("connect/retry", json.dumps({"period_init_ms": 50, "period_max_ms": RETRY_MAX_MS,
                                                  "period_increase_factor": 1.5}))  # fmt: skip
    cfg.insert_json5("scouting/multicast/enabled", "false")
    # Gossip on (Zenoh de-duplicates data with it), but it connects to no one by itself: the mesh is the
    # explicit endpoints only.
    cfg.insert_json5("scouting/gossip/enabled", "true")
    cfg.insert_json5("scouting/gossip/multihop", "false")
    cfg.insert_json5("scouting/gossip/autoconnect", "[]")
    cfg.insert_json5("scouting/delay", "0")
    # A blocking publisher closes its link after 5 s by default: on a loaded machine a starved peer may not read
    # for that long, and the link would go with the declarations sent on it.  Larger queues, and a link is only
    # closed when the peer's lease (10 s without a word) runs out.
    cfg.insert_json5("transport/link/tx/queue/size/data", "16")
    cfg.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close", "60000000")
    # No shared-memory transport between processes of one machine: under load a receiver was seen to hold one
    # peer's data on that path for a whole run (hellos delivered, states not; 9 of 63 loaded runs with it on,
    # 0 of 30 with it off).  The messages are a few hundred bytes: TCP/TLS loses nothing measurable.
    cfg.insert_json5("transport/shared_memory/enabled", "false")
    if tls:
        cfg.insert_json5("transport/link/tls", json.dumps(dict(tls)))
        cfg.insert_json5("transport/link/protocols", '["tls"]')
    if access_control:
        cfg.insert_json5("access_control", json.dumps(dict(access_control)))
    return cfg


@dataclass(frozen=True)
class Received:
    """A state message as received.

    Attributes
    ----------
    message : StateMessage
        The decoded message.
    recv_time : float
        Receiver wall clock at arrival (seconds since the epoch).
    send_time : float
        Sender wall clock at publication, from the attachment (``nan`` when absent).
    """

    message: StateMessage
    recv_time: float
    send_time: float = math.nan

    @property
    def transit(self) -> float:
        """Seconds from publication to arrival (meaningful on a shared or synchronised clock)."""
        return self.recv_time - self.send_time


def describe_member(member: int) -> str:
    """Return ``"agent 3"``, ``"leader"`` or ``"recorder"`` (for messages)."""
    name = member_name(member)
    return f"agent {name}" if name.isdigit() else name


def _rank(member: int, N: int) -> int:
    """Order of the members for who dials whom: agents by index, then the leader, then the recorder."""
    return N if member == LEADER else N + 1 if member == RECORDER else int(member)


class _Refused(Exception):
    """A received payload fails a check (``args[0]`` is one of :data:`REFUSALS`)."""


def _finite(msg: StateMessage) -> bool:
    values = [msg.state, msg.output or (), *(msg.plan or ()), *(msg.output_plan or ()), *msg.extras.values()]
    return all(math.isfinite(v) for row in values for v in row)


def _check_shape(msg: StateMessage, shape: tuple[int, int] | None) -> None:
    """Refuse a message whose state, output or plan do not have the sender's dimensions ``(n, p)``."""
    if shape is None:
        return
    n, p = shape
    ok = len(msg.state) == n and (msg.output is None or len(msg.output) == p)
    ok = ok and all(len(r) == n for r in msg.plan or ()) and all(len(r) == p for r in msg.output_plan or ())
    if not ok:
        raise _Refused("wrong_length")


class ZenohTransport:
    """One fleet member's Zenoh session: a publisher on its state topic, subscribers on its sources.

    Implements the :class:`~dmpc.transports.base.Transport` contract for the
    member's one local agent (see the module docstring for the modes and the
    checks every received payload passes).

    Parameters
    ----------
    member : int
        This member's id (agent index, :data:`~dmpc.messages.LEADER` or :data:`RECORDER`).
    sources : iterable of int
        Members whose state topics to subscribe to (for an agent: every member
        it may collect from, i.e. its in-neighbours over the topology schedule,
        the robots it avoids, and the leader if pinned).
    members : sequence of int
        Every member of the start and stop handshakes (this one included).
    base_port : int, optional
        Port of agent 0 on ``host`` when ``endpoints`` is not given; see :func:`member_port`.
    N : int
        Number of agents ``N`` (fixes the length of the age rows).
    endpoints : mapping of int to str, optional
        ``{member: "host:port"}`` of every member (this one's is where it
        listens; it connects to those ranked before it).  Overrides ``base_port``/``host``.
    host : str
        Address of every endpoint with ``base_port``; loopback by default.
    history : int
        Steps of history kept per source (>= 1).
    block : bool
        Congestion control of the state publisher: block when the link
        queue is full (no local drop; for synchronous runs) or drop.
    mode : {"sync", "async"}
        What :meth:`collect` does: wait for the messages of the step, or take the newest.
    timeout : float
        ``"sync"``: seconds :meth:`collect` waits at most.
    max_age : int, optional
        ``"sync"``: a source whose newest message is more than ``max_age``
        steps old is not waited for (until it is heard again).  Which messages
        are *used* is the loop's business (:attr:`dmpc.scheduler.Team.max_age`).
    authenticator : Authenticator, optional
        Seals this member's payloads and checks the others' (a
        :class:`PlainAuthenticator` by default: an unsecured fleet).
    tls, access_control : mapping, optional
        Zenoh's TLS and access-control sections (see :func:`session_config`).
    shapes : mapping of int to (int, int), optional
        ``{member: (n, p)}``: state and output sizes; messages of other sizes are refused.
    step_window : int, optional
        Refuse messages whose step is more than this many steps from this
        member's own step (:attr:`step`); no check when ``None``.
    max_step : int, optional
        Refuse messages of a step after this one (the run's last); steps below 0 are always refused.
    on_record : callable, optional
        Subscribe to every member's ``fleet/*/record`` (the recorder) and call
        ``on_record(member, body, recv_time)`` with each authentic record body.
    on_state : callable, optional
        Called as ``on_state(received)`` with every state message accepted (the recorder).
    subscribe_all : bool
        Subscribe to every state topic, ``fleet/*/state``, not only the sources' (the recorder).
    run : str or None
        The run's identity (:func:`new_run_id`): every payload is sealed with it, and payloads of
        any other run are refused (``"other_run"``).  ``None``: adopt the run of the first authentic
        payload of agent 0 (agent 0 itself draws a fresh one).  ``""`` (the default): a session
        without a run identity, which takes only payloads without one.

    Raises
    ------
    EndpointInUseError
        This member's endpoint is held by another process (named in the message), at once.
    TransportError
        Zenoh cannot open the session (the message names the member and Zenoh's reason).

    Notes
    -----
    Zenoh delivers samples on its own threads; the store is guarded by a
    condition variable, which :meth:`wait_for` waits on.
    """

    def __init__(
        self,
        member: int,
        sources: Iterable[int],
        members: Sequence[int],
        base_port: int | None = None,
        N: int = 0,
        *,
        endpoints: Mapping[int, str] | None = None,
        host: str = HOST,
        history: int = 256,
        block: bool = True,
        mode: str = "sync",
        timeout: float = 2.0,
        max_age: int | None = None,
        authenticator: Authenticator | None = None,
        tls: Mapping[str, Any] | None = None,
        access_control: Mapping[str, Any] | None = None,
        shapes: Mapping[int, tuple[int, int]] | None = None,
        step_window: int | None = None,
        max_step: int | None = None,
        on_record: Callable[[int, bytes, float], None] | None = None,
        on_state: Callable[[Received], None] | None = None,
        subscribe_all: bool = False,
        run: str | None = "",
    ):
        if mode not in MODES:
            raise ParameterError(f"mode must be one of {MODES}, got {mode!r}")
        self.member = int(member)
        self.name = member_name(self.member)
        self.sources = tuple(int(s) for s in sources)
        self.members = tuple(int(m) for m in members)
        if self.member not in self.members:
            raise ParameterError(f"member {self.member} is not in members {self.members}")
        self.others = tuple(m for m in self.members if m != self.member)
        self.N = int(N)
        self.history = max(1, int(history))
        self.mode = mode
        self.timeout = float(timeout)
        self.max_age = None if max_age is None else int(max_age)
        self.host = host
        self.base_port = None if base_port is None else int(base_port)
        if endpoints is None:
            if base_port is None:
                raise ParameterError("ZenohTransport needs endpoints= or base_port=")
            everyone = set(self.members) | {self.member}
            endpoints = {m: f"{host}:{member_port(m, base_port, N)}" for m in everyone}
        self.endpoints = {int(m): str(e) for m, e in endpoints.items()}
        if self.member not in self.endpoints:
            raise ParameterError(f"endpoints has no entry for this member ({self.name})")
        if run is None and self.member == 0:
            run = new_run_id()
        if run:
            check_run_id(run)
        #: The run's identity (``None`` while a member started without one waits to adopt agent 0's).
        self.run: str | None = run
        #: Payloads refused as ``"other_run"``, per run identity they carried (what a handshake timeout reports).
        self.foreign_runs: Counter[str] = Counter()
        self.auth: Authenticator = authenticator or PlainAuthenticator()
        self.secured = bool(tls)
        self.shapes = {int(m): (int(s[0]), int(s[1])) for m, s in (shapes or {}).items()}
        self.step_window = None if step_window is None else int(step_window)
        self.max_step = None if max_step is None else int(max_step)
        self._on_state_hook = on_state
        #: This member's own step, the centre of the step window (``None``: no check yet).
        self.step: int | None = 0
        self._on_record = on_record
        self._cond = threading.Condition()
        self._newest: dict[int, Received] = {}
        self._by_step: dict[int, dict[int, Received]] = {s: {} for s in self.sources}
        self._hellos: dict[int, dict[str, Any]] = {}
        self._stats: dict[int, dict[str, Any]] = {}
        #: Payloads refused since the session opened, per reason (:data:`REFUSALS`).
        self.refused: Counter[str] = Counter()
        self._refused_since: Counter[str] = Counter()
        self.received_count = 0
        self.published_count = 0
        self._interrupted = False
        self.t_open = time.time()
        # Each pair of members has one link, opened by the later-ranked member (agents by index, then the
        # leader, then the recorder): two members dialling each other at once race to open two links, and
        # the one that loses takes the declarations sent on it along (seen with TLS, whose handshake is slow).
        # The dialler retries until the other listens, also after it restarted.
        mine = _rank(self.member, self.N)
        peers = [e for m, e in sorted(self.endpoints.items()) if _rank(m, self.N) < mine]
        who = describe_member(self.member)
        listen = self.endpoints[self.member]
        check_endpoint_free(listen, who)
        try:
            self.session = zenoh.open(session_config(listen, peers, tls=tls, access_control=access_control))
        except zenoh.ZError as exc:
            reason = str(exc).split(" at /")[0].split(" at C:")[0]
            if "in use" in reason:
                raise EndpointInUseError(f"{who}: endpoint {listen} is already in use: {reason}") from exc
            raise TransportError(f"{who}: Zenoh cannot open its session on {listen}: {reason}") from exc
        try:
            cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
            self._state_pub = self.session.declare_publisher(state_topic(self.member), congestion_control=cc)
            self._hello_pub = self.session.declare_publisher(hello_topic(self.member))
            block_cc = zenoh.CongestionControl.BLOCK
            self._record_pub = self.session.declare_publisher(record_topic(self.member), congestion_control=block_cc)
            # State subscriptions first: a peer that hears our hellos has seen these declarations.
            if subscribe_all:
                self._subs = [self.session.declare_subscriber(f"{PREFIX}/*/state", self._on_state)]
            else:
                self._subs = [self.session.declare_subscriber(state_topic(s), self._on_state) for s in self.sources]
            if on_record is not None:
                self._subs.append(self.session.declare_subscriber(f"{PREFIX}/*/record", self._on_record_sample))
            self._subs.append(self.session.declare_subscriber(f"{PREFIX}/*/hello", self._on_hello))
        except Exception:
            self.session.close()
            raise

    # ------------------------------------------------------------------ checks (Zenoh threads)
    def count_refused(self, reason: str) -> None:
        """Count one refused payload under ``reason`` (one of :data:`REFUSALS`)."""
        with self._cond:
            self.refused[reason] += 1
            self._refused_since[reason] += 1

    def _sealed(self, key: str, body: bytes) -> bytes:
        return self.auth.seal(self.name, key, body, self.run or "")

    def _check_run(self, env: Envelope, sender: int) -> None:
        """Refuse another run's payload; adopt agent 0's run when this member has none yet."""
        if env.run == self.run:
            return
        if self.run is None and sender == 0 and RUN_ID.fullmatch(env.run) and self.auth.verify(env):
            with self._cond:
                if self.run is None:
                    self.run = env.run
                self._cond.notify_all()
            if env.run == self.run:
                return
        with self._cond:
            self.foreign_runs[env.run] += 1
        raise _Refused("other_run")

    def _open(self, sample: zenoh.Sample, topic: Callable[[int], str]) -> tuple[int, bytes]:
        """Return ``(sender, body)`` of an authentic envelope of this run, or raise :class:`_Refused`."""
        key = str(sample.key_expr)
        parts = key.split("/")
        sender = member_from_name(parts[1]) if len(parts) == 3 and parts[0] == PREFIX else None
        try:
            env = Envelope.from_bytes(sample.payload.to_bytes())
        except EnvelopeError:
            raise _Refused("undecodable") from None
        if env.version != ENVELOPE_VERSION:
            raise _Refused("unknown_version")
        if sender is None or (sender >= self.N and self.N) or sender < RECORDER:
            raise _Refused("unknown_sender")
        if env.sender != member_name(sender) or env.key != key or key != topic(sender):
            raise _Refused("sender_mismatch")
        self._check_run(env, sender)
        if not self.auth.verify(env):
            raise _Refused("unauthenticated")
        return sender, env.body

    def _check_step(self, step: int) -> None:
        if step < 0 or (self.max_step is not None and step > self.max_step):
            raise _Refused("step_window")
        ref, window = self.step, self.step_window
        if window is not None and ref is not None and abs(step - ref) > window:
            raise _Refused("step_window")

    def _on_state(self, sample: zenoh.Sample) -> None:
        now = time.time()
        try:
            sender, body = self._open(sample, state_topic)
            try:
                msg = StateMessage.from_bytes(body)
            except (ValueError, KeyError, TypeError, AttributeError):
                raise _Refused("undecodable") from None
            if msg.agent != sender:
                raise _Refused("sender_mismatch")
            _check_shape(msg, self.shapes.get(sender))
            if not _finite(msg) or not math.isfinite(msg.time):
                raise _Refused("nonfinite")
            self._check_step(msg.step)
            att = sample.attachment
            sent = _STAMP.unpack(att.to_bytes())[0] if att is not None and len(att.to_bytes()) == 8 else math.nan
            rec = Received(msg, now, sent)
            self._store(rec)
            if self._on_state_hook is not None:
                self._on_state_hook(rec)
        except _Refused as why:
            self.count_refused(why.args[0])
        except Exception:  # never raise in Zenoh's thread: count it
            self.count_refused("internal")

    def _store(self, rec: Received) -> None:
        msg = rec.message
        with self._cond:
            steps = self._by_step.setdefault(msg.agent, {})
            if msg.step in steps:
                raise _Refused("replayed")
            self.received_count += 1
            newest = self._newest.get(msg.agent)
            if newest is None or msg.step >= newest.message.step:
                self._newest[msg.agent] = rec
            steps[msg.step] = rec
            if len(steps) > self.history:
                cutoff = self._newest[msg.agent].message.step - self.history
                for k in [k for k in steps if k <= cutoff]:
                    del steps[k]
            self._cond.notify_all()

    def _on_hello(self, sample: zenoh.Sample) -> None:
        try:
            sender, body = self._open(sample, hello_topic)
            try:
                data = json.loads(body)
                if not isinstance(data, dict) or data.get("member") != member_name(sender):
                    raise TypeError
            except (ValueError, TypeError):
                raise _Refused("undecodable") from None
            with self._cond:
                # Merge: a later "done" must not erase an earlier "ready".
                self._hellos.setdefault(sender, {}).update(data)
                self._cond.notify_all()
        except _Refused as why:
            self.count_refused(why.args[0])
        except Exception:
            self.count_refused("internal")

    def _on_record_sample(self, sample: zenoh.Sample) -> None:
        now = time.time()
        try:
            sender, body = self._open(sample, record_topic)
            if sender < 0:
                raise _Refused("unknown_sender")
            assert self._on_record is not None
            self._on_record(sender, body, now)
        except _Refused as why:
            self.count_refused(why.args[0])
        except Exception:
            self.count_refused("internal")

    # ------------------------------------------------------------------ state exchange
    def publish(self, message: StateMessage) -> None:
        """Publish ``message`` on this member's state topic, sealed and stamped with the wall clock."""
        key = state_topic(self.member)
        self._state_pub.put(self._sealed(key, message.to_bytes()), attachment=_STAMP.pack(time.time()))
        self.published_count += 1

    def publish_record(self, body: bytes) -> None:
        """Publish a step record (JSON bytes) on ``fleet/<id>/record`` for the recorder."""
        self._record_pub.put(self._sealed(record_topic(self.member), body))

    def newest(self, source: int) -> Received | None:
        """Return the newest message received from ``source`` (``None`` if none yet)."""
        with self._cond:
            return self._newest.get(source)

    def at_step(self, source: int, step: int) -> Received | None:
        """Return the message ``source`` sent for ``step``, if it arrived and is still in the history."""
        with self._cond:
            return self._by_step.get(source, {}).get(step)

    def newest_upto(self, source: int, step: int) -> Received | None:
        """Return the newest message from ``source`` with ``message.step <= step`` (``None`` if none)."""
        with self._cond:
            steps = self._by_step.get(source, {})
            best = max((k for k in steps if k <= step), default=None)
            return None if best is None else steps[best]

    def wait_for(self, sources: Iterable[int], step: int, timeout: float) -> bool:
        """Block until every one of ``sources`` has delivered its message of ``step``.

        Parameters
        ----------
        sources : iterable of int
            Members to wait for.
        step : int
            The step whose messages are needed.
        timeout : float
            Seconds to wait at most.

        Returns
        -------
        bool
            ``True`` if all arrived, ``False`` on timeout.
        """
        wanted = tuple(sources)
        deadline = time.monotonic() + max(0.0, timeout)
        with self._cond:
            while True:
                if all(step in self._by_step.get(s, {}) for s in wanted):
                    return True
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._interrupted:
                    return False
                self._cond.wait(remaining)

    @property
    def interrupted(self) -> bool:
        """Whether :meth:`interrupt` was called."""
        return self._interrupted

    def interrupt(self) -> None:
        """Stop waiting: a :meth:`wait_for` in progress returns ``False`` and :meth:`collect` raises.

        Safe to call from a signal handler of the thread that waits (``SIGTERM``/``SIGINT``: the member stops
        between two steps instead of waiting ``timeout`` for a neighbour that has already stopped).  The
        stop handshake (:meth:`finish`) still works.
        """
        with self._cond:
            self._interrupted = True
            self._cond.notify_all()

    def wait_any(self, sources: Iterable[int], timeout: float) -> dict[int, Received]:
        """Block until at least one of ``sources`` was heard (at most ``timeout``); return the newest of each heard."""
        wanted = tuple(sources)
        deadline = time.monotonic() + max(0.0, timeout)
        with self._cond:
            while True:
                heard = {s: self._newest[s] for s in wanted if s in self._newest}
                remaining = deadline - time.monotonic()
                if heard or remaining <= 0 or self._interrupted:
                    return heard
                self._cond.wait(remaining)

    # ------------------------------------------------------------------ the Transport contract
    def alive(self, source: int, step: int) -> bool:
        """Return whether a synchronous wait at ``step`` still waits for ``source``.

        Not once its newest message is more than ``max_age`` steps old (a
        source never heard is waited for); always without ``max_age``.
        """
        if self.max_age is None:
            return True
        newest = self.newest(source)
        return newest is None or step - newest.message.step <= self.max_age

    def _pick(self, source: int, step: int) -> Received | None:
        if self.mode == "sync":
            return self.at_step(source, step) or self.newest_upto(source, step)
        return self.newest(source)

    def collect(self, receiver: int, sources: Iterable[int], step: int) -> dict[int, StateMessage]:
        """Return ``{source: message}`` for ``receiver`` at ``step`` (waiting first in ``"sync"`` mode).

        Parameters
        ----------
        receiver : int
            The local agent (this member).
        sources : iterable of int
            Members to hear from at this step (:data:`~dmpc.messages.LEADER` for the leader).
        step : int
            The step ``k``; it becomes this member's own :attr:`step`.

        Returns
        -------
        dict of int to StateMessage
            ``"sync"``: each source's message of step ``k`` if it arrived within
            ``timeout``, else its newest of step ``<= k``; ``"async"``: its
            newest.  Sources never heard are missing.
        """
        self.step = int(step)
        wanted = [int(j) for j in sources]
        waited, timed_out = 0.0, False
        if self.mode == "sync":
            w0 = time.perf_counter()
            timed_out = not self.wait_for([j for j in wanted if self.alive(j, step)], step, self.timeout)
            waited = time.perf_counter() - w0
        if self._interrupted:
            raise TransportInterrupted(f"member {self.name}: interrupted at step {step}")
        now = time.time()
        age_steps = np.full(self.N, np.nan)
        age_seconds = np.full(self.N, np.nan)
        transit = np.full(self.N, np.nan)
        leader_age = np.nan
        out: dict[int, StateMessage] = {}
        for j in wanted:
            got = self._pick(j, step)
            age = np.inf if got is None else float(step - got.message.step)
            if j == LEADER:
                leader_age = age
            elif 0 <= j < self.N:
                age_steps[j] = age
                if got is not None:
                    age_seconds[j], transit[j] = now - got.send_time, got.transit
                else:
                    age_seconds[j] = np.inf
            if got is not None:
                out[j] = got.message
        with self._cond:
            refused = np.array([self._refused_since[r] for r in REFUSALS], dtype=float)
            self._refused_since.clear()
        self._stats[int(receiver)] = {
            "age_steps": age_steps, "age_seconds": age_seconds, "transit": transit, "leader_age": leader_age,
            "wait_time": waited, "timed_out": timed_out, "refused": refused,
        }  # fmt: skip
        return out

    def stats(self, receiver: int) -> dict[str, Any]:
        """Return what the last :meth:`collect` for ``receiver`` saw (consumed: ``{}`` until the next collect).

        Returns
        -------
        dict
            ``age_steps`` (N,): ``k - step`` of the message of each agent
            collected (``nan`` for non-sources, ``inf`` when nothing had
            arrived); ``age_seconds`` (N,): wall seconds from its publication
            to its collection; ``transit`` (N,): from publication to arrival;
            ``leader_age``: the same age for the leader (``nan`` when not a
            source); ``wait_time``: seconds waited; ``timed_out``: whether a
            synchronous wait ran out; ``refused`` (len(REFUSALS),): payloads
            refused since the previous collect, per reason.
        """
        return self._stats.pop(int(receiver), {})

    def describe(self) -> dict[str, Any]:
        """JSON-able description, stored as ``result.meta["transport"]`` (see :func:`describe_transport`)."""
        out = describe_transport(self.mode, self.timeout, self.max_age, self.host, self.base_port, self.endpoints,
                                 self.auth.alg if self.secured or self.auth.alg != "none" else "off")  # fmt: skip
        out["run"] = self.run
        return out

    # ------------------------------------------------------------------ handshakes
    def say(self, **fields: Any) -> None:
        """Publish a hello ``{"member": <name>, **fields}`` on this member's hello topic."""
        body = json.dumps({"member": self.name, **fields}).encode()
        self._hello_pub.put(self._sealed(hello_topic(self.member), body))

    def hellos(self) -> dict[int, dict[str, Any]]:
        """Return a copy of the newest hello fields heard from each member."""
        with self._cond:
            return {m: dict(h) for m, h in self._hellos.items()}

    def barrier(self, timeout: float) -> float:
        """Start handshake: return once every member knows that every member hears everyone.

        Each member repeats a hello listing whom it hears.  When it hears all
        others it stamps a ready time; it returns when it has every member's
        ready time.  Hearing a member's hello implies that member also knows
        our state subscriptions (declared before the hello subscription), so
        no state message published afterwards is lost for want of a route.

        Parameters
        ----------
        timeout : float
            Seconds to wait at most.

        Returns
        -------
        float
            The latest ready time over all members (wall clock, the same
            value on every member): a common time origin.

        Raises
        ------
        TransportTimeout
            If the handshake did not complete; the message lists who was not heard.
        TransportInterrupted
            If :meth:`interrupt` was called (the member is stopping).
        """
        deadline = time.monotonic() + timeout
        ready_at: float | None = None
        while True:
            if self._interrupted:
                raise TransportInterrupted(f"{describe_member(self.member)}: interrupted in the start handshake")
            with self._cond:
                heard = sorted(m for m in self._hellos if m in self.others)
                if ready_at is None and len(heard) == len(self.others):
                    ready_at = time.time()
            self.say(heard=[member_name(m) for m in heard], ready=ready_at)
            with self._cond:
                readies = [self._hellos.get(m, {}).get("ready") for m in self.others]
                if ready_at is not None and all(r is not None for r in readies):
                    return max([ready_at, *readies])
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    missing = [m for m in self.others if m not in self._hellos]
                    unready = [m for m, r in zip(self.others, readies) if r is None]
                    raise TransportTimeout(
                        f"{describe_member(self.member)}: start handshake timed out after {timeout:.1f} s; "
                        f"not heard: {[member_name(m) for m in missing]}, "
                        f"not ready: {[member_name(m) for m in unready]}{self._foreign_note()}"
                    )
                self._cond.wait(min(_HELLO_PERIOD, remaining))

    def _foreign_note(self) -> str:
        """Return what the refusals say about a failed handshake (another run's messages, unauthenticated ones)."""
        notes = []
        if self.foreign_runs:
            run, count = self.foreign_runs.most_common(1)[0]
            notes.append(f"refused {sum(self.foreign_runs.values())} messages of another run ({run or 'none'!r}, "
                         f"{count}; ours {self.run!r})")  # fmt: skip
        if self.refused["unauthenticated"]:
            notes.append(f"refused {self.refused['unauthenticated']} unauthenticated messages (other credentials?)")
        return ("; " + "; ".join(notes)) if notes else ""

    def finish(self, timeout: float, completed: int | None = None) -> list[int]:
        """Stop handshake: announce completion and wait (at most ``timeout``) for the others'.

        Keeps the session open until the others have finished, so the last
        state messages are not cut off by closing early.  The recorder (a
        member :data:`RECORDER`) counts as finished for this member once it
        says it holds ``completed`` of this member's step records.

        Returns
        -------
        list of int
            Members not heard finishing (crashed or late).
        """
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            self.say(done=True, completed=completed)
            with self._cond:
                pending = []
                for m in self.others:
                    hello = self._hellos.get(m, {})
                    if m == RECORDER:
                        have = (hello.get("have") or {}).get(self.name, -1)
                        if completed is not None and have < completed:
                            pending.append(m)
                    elif not hello.get("done"):
                        pending.append(m)
                remaining = deadline - time.monotonic()
                if not pending or remaining <= 0:
                    return pending
                self._cond.wait(min(_HELLO_PERIOD, remaining))

    def peers(self) -> int:
        """Return the number of Zenoh peers this session is connected to."""
        return len(self.session.info.peers_zid())

    def wait_peers(self, count: int, timeout: float) -> float | None:
        """Wait until ``count`` peers are connected; return the seconds waited (``None`` on timeout)."""
        t0 = time.monotonic()
        while self.peers() < count:
            if time.monotonic() - t0 > timeout:
                return None
            time.sleep(0.005)
        return time.monotonic() - t0

    def close(self) -> None:
        """Close the Zenoh session (undeclares the publisher and subscribers)."""
        self.session.close()

    def __enter__(self) -> ZenohTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
