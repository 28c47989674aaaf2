"""How a ROS 2 member finds the others: DDS domains and Cyclone DDS discovery settings.

Cyclone DDS reads its configuration when a process creates its first
participant, from the environment variable ``CYCLONEDDS_URI``.
:func:`configure_discovery` renders a :class:`Discovery` (network interface,
unicast peers, multicast on or off) as Cyclone XML and sets it there, unless
``CYCLONEDDS_URI`` is already set: a configuration of the user's own always
wins.  :data:`LOOPBACK` is the configuration of tests and single-machine runs
(interface ``lo``, multicast off, peer ``127.0.0.1``).  With multicast off,
Cyclone finds the participants of a peer by probing its unicast discovery
ports, one per participant index; :attr:`Discovery.max_participants` bounds
the indices probed (and so the participants one machine may hold on one
domain).

This module needs no third-party package (fleet files are parsed without DDS).
"""

from __future__ import annotations

import ipaddress
import os
import threading
from dataclasses import dataclass
from typing import Any
from xml.sax.saxutils import quoteattr

from ..errors import ParameterError
from .wire import WireError

__all__ = ["ENV", "LOOPBACK", "MAX_DOMAIN", "Discovery", "check_domain", "configure_discovery", "domain_from_env"]

#: The environment variable Cyclone DDS reads its configuration from.
ENV = "CYCLONEDDS_URI"
#: Largest ROS 2 domain id (ROS 2 allows 0..232 on Linux: the DDS port mapping of higher ids overflows).
MAX_DOMAIN = 232

_state: dict[str, Any] = {"xml": None, "source": None, "participants": 0}
_lock = threading.Lock()


def check_domain(name: str, value: object) -> int:
    """Return ``value`` as a ROS 2 domain id, or raise :class:`~dmpc.errors.ParameterError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_DOMAIN:
        raise ParameterError(f"{name} must be an integer in 0..{MAX_DOMAIN} (a ROS 2 domain id), got {value!r}")
    return int(value)


def domain_from_env(default: int = 0) -> int:
    """Return ``ROS_DOMAIN_ID`` from the environment (``default`` when unset or empty).

    Raises
    ------
    ParameterError
        ``ROS_DOMAIN_ID`` is not an integer in ``0..MAX_DOMAIN``.
    """
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return check_domain("the default domain", default)
    try:
        value = int(text)
    except ValueError:
        raise ParameterError(f"ROS_DOMAIN_ID must be an integer in 0..{MAX_DOMAIN}, got {text!r}") from None
    return check_domain("ROS_DOMAIN_ID", value)


def _is_address(text: str) -> bool:
    try:
        ipaddress.ip_address(text)
    except ValueError:
        return False
    return True


@dataclass(frozen=True)
class Discovery:
    """Discovery settings of Cyclone DDS, given before the first participant.

    Attributes
    ----------
    interface : str, optional
        Network interface name (``"lo"``, ``"wlan0"``) or address; Cyclone's choice when ``None``
        (a multicast-capable interface).
    peers : tuple of str
        Unicast addresses (hosts or IPs) probed for participants: the robots' addresses when the
        network drops multicast.
    multicast : bool, optional
        Allow multicast (discovery and data); Cyclone's default (on) when ``None``.
    max_participants : int
        Highest participant index probed on each peer when multicast is off (Cyclone's
        ``MaxAutoParticipantIndex``), 1..115: the participants one machine may hold on one domain.

    Raises
    ------
    ParameterError
        An empty interface, peers that are not a list of addresses, a ``multicast`` that is not a
        boolean, or ``max_participants`` outside 1..115 (the ports of a domain's participants must
        stay in its block of 250).
    """

    interface: str | None = None
    peers: tuple[str, ...] = ()
    multicast: bool | None = None
    max_participants: int = 100

    def __post_init__(self) -> None:
        if self.interface is not None and (not isinstance(self.interface, str) or not self.interface.strip()):
            raise ParameterError(f"discovery interface must be a non-empty string or absent, got {self.interface!r}")
        peers = self.peers
        if isinstance(peers, str) or not isinstance(peers, tuple | list):
            raise ParameterError(f"discovery peers must be a list of addresses, got {peers!r}")
        if not all(isinstance(p, str) and p.strip() for p in peers):
            raise ParameterError(f"discovery peers must be a list of addresses (non-empty strings), got {peers!r}")
        object.__setattr__(self, "peers", tuple(p.strip() for p in peers))
        if self.multicast is not None and not isinstance(self.multicast, bool):
            raise ParameterError(f"discovery multicast must be true, false or absent, got {self.multicast!r}")
        m = self.max_participants
        if isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= 115:
            raise ParameterError(f"discovery max_participants must be an integer in 1..115, got {m!r}")

    def to_xml(self) -> str:
        """Return the Cyclone DDS configuration (XML) of these settings, for every domain."""
        general = []
        if self.interface is not None:
            attr = "address" if _is_address(self.interface) else "name"
            general.append(f"<Interfaces><NetworkInterface {attr}={quoteattr(self.interface)}/></Interfaces>")
        if self.multicast is not None:
            general.append(f"<AllowMulticast>{'true' if self.multicast else 'false'}</AllowMulticast>")
        discovery = ["<ParticipantIndex>auto</ParticipantIndex>",
                     f"<MaxAutoParticipantIndex>{self.max_participants}</MaxAutoParticipantIndex>"]  # fmt: skip
        if self.peers:
            discovery.append("<Peers>" + "".join(f"<Peer address={quoteattr(p)}/>" for p in self.peers) + "</Peers>")
        return ('<CycloneDDS xmlns="https://cdds.io/config"><Domain Id="any">'
                f"<General>{''.join(general)}</General><Discovery>{''.join(discovery)}</Discovery>"
                "</Domain></CycloneDDS>")  # fmt: skip

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"interface": self.interface, "peers": list(self.peers), "multicast": self.multicast,
                "max_participants": self.max_participants}  # fmt: skip


#: Loopback only (tests, one machine): interface ``lo``, multicast off, peer ``127.0.0.1``.
LOOPBACK = Discovery(interface="lo", peers=("127.0.0.1",), multicast=False)


def configure_discovery(discovery: Discovery | None) -> str:
    """Tell Cyclone DDS how to discover, before this process creates its first participant.

    Parameters
    ----------
    discovery : Discovery or None
        The settings; ``None`` leaves Cyclone's defaults (or ``CYCLONEDDS_URI``).

    Returns
    -------
    str
        Where the configuration comes from: ``"environment"`` (``CYCLONEDDS_URI`` was set
        before: it wins), ``"fleet"`` (``discovery`` was rendered into it) or ``"default"``.

    Raises
    ------
    WireError
        A participant already exists in this process with other settings (Cyclone reads them once).
    """
    with _lock:
        if _state["source"] == "environment" or (_state["source"] is None and ENV in os.environ):
            _state["source"] = "environment"
            return "environment"
        xml = None if discovery is None else discovery.to_xml()
        if _state["participants"] and xml != _state["xml"]:
            if xml is None:
                return str(_state["source"])
            raise WireError("the DDS discovery settings must be given before this process creates its first "
                            f"participant; it already runs with {_state['xml'] or 'the defaults'}")  # fmt: skip
        if xml is not None:
            os.environ[ENV] = xml
        elif _state["xml"] is not None:
            os.environ.pop(ENV, None)
        _state["xml"] = xml
        _state["source"] = "fleet" if xml is not None else "default"
        return str(_state["source"])


def participant_opened() -> None:
    """Count a participant of this process (after it is created: the settings are fixed from then on)."""
    with _lock:
        _state["participants"] += 1


def participant_closed() -> None:
    """Count a participant of this process as deleted (once none is left, new settings may be given)."""
    with _lock:
        _state["participants"] = max(0, _state["participants"] - 1)
