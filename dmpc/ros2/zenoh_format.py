"""How ROS 2 topics look on Zenoh: rmw_zenoh's keys, attachment and liveliness tokens, and the bridge's keys.

Read from ``rmw_zenoh_cpp`` (``ros2/rmw_zenoh``, the Jazzy/Kilted/Rolling line
built on Zenoh 1.x), ``src/detail``:

- **Data key** (``liveliness_utils.cpp``, ``TopicInfo::TopicInfo``):
  ``<domain>/<topic name without its leading and trailing slash>/<type>/<type hash>``,
  where ``<type>`` is the DDS type name (``type_support_common.cpp``,
  ``_create_type_name``: ``geometry_msgs::msg::dds_::Twist_``) and the hash is
  the RIHS01 string (``rosidl_stringify_type_hash``).  A subscriber declares
  exactly its own key, so a publisher of another type hash is never delivered.
- **Payload**: the CDR message with its 4-byte encapsulation header
  (``type_support.cpp``, ``serialize_ros_message`` writes the encapsulation
  first), what a DDS writer sends.
- **Attachment** (``attachment_helpers.cpp``, ``serialize_to_zbytes``; written by
  ``rmw_publisher_data.cpp``, ``publish``): the zenoh-ext serialisation of
  ``int64 sequence_number``, ``int64 source_timestamp``,
  ``std::array<uint8_t, 16> source_gid``: 8 bytes little endian, 8 bytes
  little endian, the sequence length 16 as one LEB128 byte ``0x10``, 16 bytes;
  33 bytes.  The sequence number starts at 1 and grows by one per message of
  the publisher; the timestamp is the system clock in ns at publication; the
  GID is constant per publisher (rmw_zenoh hashes the publisher's liveliness
  key expression with XXH3-128; subscribers use it only to tell publishers
  apart when counting lost messages, so any constant 16 bytes serve: dmpc takes
  the first 16 bytes of the SHA-256 of its token).  A subscriber drops a sample
  without an attachment (``rmw_subscription_data.cpp``, ``"Unable to obtain
  attachment"``).  Older releases (Zenoh 0.11, Humble's first binaries) used
  another layout, which this module does not speak.
- **Liveliness tokens** (``liveliness_utils.cpp``, ``Entity::Entity``), which
  make nodes and topics visible to ``ros2 node list`` / ``ros2 topic list``:
  ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/<namespace>/<node name>``
  and, for a publisher (``MP``) or a subscription (``MS``),
  ``/<topic>/<type>/<type hash>/<qos>``; names have their ``/`` replaced by ``%``
  (``mangle_name``; the root namespace ``/`` is ``%``), a node's entity id is its
  node id (``rmw_node_data.cpp``), and the QoS part (``qos_to_keyexpr``) is
  ``reliability:durability:history,depth:deadline_s,deadline_ns:lifespan_s,lifespan_ns:liveliness,lease_s,lease_ns``
  with every field equal to rmw_zenoh's default left empty (defaults, ``qos.cpp``:
  reliable, volatile, keep-last, depth 42, infinite durations, automatic
  liveliness; enum values of ``rmw/types.h``).

``zenoh-bridge-ros2dds`` (``eclipse-zenoh/zenoh-plugin-ros2dds``, ``ros2_utils.rs``,
``ros2_name_to_key_expr``): the key is the ROS name without its leading slash,
under the bridge's ``namespace`` when it has one (``/robot1`` makes
``/cmd_vel`` the key ``robot1/cmd_vel``); the payload is the DDS sample's CDR;
no attachment.

This module only builds and parses these formats; it needs no Zenoh.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass

from ..errors import ParameterError
from .msgs.names import validate_topic_name
from .wire import QoS

__all__ = [
    "ATTACHMENT_SIZE",
    "GID_SIZE",
    "Attachment",
    "AttachmentError",
    "bridge_key",
    "check_domain",
    "entity_token",
    "gid_of",
    "mangle",
    "node_token",
    "qos_token",
    "rmw_zenoh_key",
]

#: ``RMW_GID_STORAGE_SIZE`` of the rmw releases rmw_zenoh 1.x builds against.
GID_SIZE = 16
#: Bytes of an rmw_zenoh attachment: two int64, the LEB128 length byte, the GID.
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE
_HEAD = struct.Struct("<qq")
#: rmw_zenoh's default QoS (``qos.cpp``), against which the QoS part of a token is written.
_DEFAULT_DEPTH = 42
#: ``rmw_qos_*_policy_e`` values (``rmw/types.h``).
_RELIABLE, _BEST_EFFORT = 1, 2
_TRANSIENT_LOCAL, _VOLATILE = 1, 2
#: ROS 2's range of ``ROS_DOMAIN_ID``.
MAX_DOMAIN = 232


class AttachmentError(ParameterError):
    """A sample's attachment is not rmw_zenoh's (missing, of another length or layout, a sequence number < 1)."""


def check_domain(domain: object) -> int:
    """Return ``domain`` if it is a ROS 2 domain id (an integer in ``[0, 232]``), or raise ``ParameterError``."""
    if isinstance(domain, bool) or not isinstance(domain, int) or not 0 <= domain <= MAX_DOMAIN:
        raise ParameterError(f"ROS domain id must be an integer in [0, {MAX_DOMAIN}], got {domain!r}")
    return domain


@dataclass(frozen=True)
class Attachment:
    """rmw_zenoh's per-sample attachment.

    Attributes
    ----------
    sequence_number : int
        The publisher's count of its messages, from 1.
    source_timestamp : int
        The publisher's system clock at publication, ns since the epoch.
    gid : bytes
        The publisher's 16-byte id.
    """

    sequence_number: int
    source_timestamp: int
    gid: bytes

    def to_bytes(self) -> bytes:
        """Return the 33 bytes rmw_zenoh attaches."""
        if len(self.gid) != GID_SIZE:
            raise ParameterError(f"an rmw_zenoh GID has {GID_SIZE} bytes, got {len(self.gid)}")
        return _HEAD.pack(self.sequence_number, self.source_timestamp) + bytes([GID_SIZE]) + bytes(self.gid)

    @classmethod
    def from_bytes(cls, data: bytes | None) -> Attachment:
        """Parse an attachment; raise :class:`AttachmentError` if it is not rmw_zenoh's."""
        if data is None:
            raise AttachmentError("the sample has no attachment (rmw_zenoh drops such samples)")
        if len(data) != ATTACHMENT_SIZE or data[16] != GID_SIZE:
            raise AttachmentError(f"an rmw_zenoh attachment is {ATTACHMENT_SIZE} bytes with 0x10 at offset 16, got "
                                  f"{len(data)} bytes: {bytes(data[:20]).hex()}...")  # fmt: skip
        sequence, stamp = _HEAD.unpack_from(data)
        if sequence < 1:
            raise AttachmentError(f"rmw_zenoh sequence numbers start at 1, got {sequence}")
        return cls(sequence, stamp, bytes(data[17:]))


def rmw_zenoh_key(domain: int, topic: str, dds_type: str, type_hash: str) -> str:
    """Return rmw_zenoh's data key of ``topic`` (``0/minilab1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_...``)."""
    return f"{check_domain(domain)}/{validate_topic_name(topic).strip('/')}/{dds_type}/{type_hash}"


def bridge_key(topic: str, namespace: str = "/") -> str:
    """Return zenoh-bridge-ros2dds' key of ``topic``: the ROS name without its slash, under the bridge's namespace."""
    name = validate_topic_name(topic)[1:]
    if namespace in ("", "/"):
        return name
    return f"{validate_topic_name(namespace)[1:]}/{name}"


def mangle(name: str) -> str:
    """Return ``name`` as a liveliness token writes it: every ``/`` replaced by ``%``."""
    return name.replace("/", "%")


def qos_token(qos: QoS) -> str:
    """Return the QoS part of an rmw_zenoh liveliness token (fields equal to rmw_zenoh's defaults left empty)."""
    reliability = "" if qos.reliable else str(_BEST_EFFORT)
    durability = str(_TRANSIENT_LOCAL) if qos.transient_local else ""
    depth = "" if qos.depth == _DEFAULT_DEPTH else str(qos.depth)
    # history keep-last is the default; deadline, lifespan and the liveliness lease are left infinite
    return f"{reliability}:{durability}:,{depth}:,:,:,,"


def node_token(domain: int, zid: str, node_id: int, name: str, namespace: str = "/", enclave: str = "/") -> str:
    """Return the liveliness token of a node (``NN``)."""
    return (f"@ros2_lv/{check_domain(domain)}/{zid}/{node_id}/{node_id}/NN/{mangle(enclave)}/{mangle(namespace)}/"
            f"{mangle(name)}")  # fmt: skip


def entity_token(
    kind: str,
    domain: int,
    zid: str,
    node_id: int,
    entity_id: int,
    node: str,
    topic: str,
    dds_type: str,
    type_hash: str,
    qos: QoS,
    namespace: str = "/",
    enclave: str = "/",
) -> str:
    """Return the liveliness token of a publisher (``kind="MP"``) or a subscription (``"MS"``) of ``node``."""
    if kind not in ("MP", "MS"):
        raise ParameterError(f"kind must be 'MP' (publisher) or 'MS' (subscription), got {kind!r}")
    return (f"@ros2_lv/{check_domain(domain)}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/"
            f"{mangle(namespace)}/{mangle(node)}/{mangle(validate_topic_name(topic))}/{mangle(dds_type)}/"
            f"{mangle(type_hash)}/{qos_token(qos)}")  # fmt: skip


def gid_of(token: str) -> bytes:
    """Return a publisher's 16-byte GID: the first 16 bytes of the SHA-256 of its liveliness token."""
    return hashlib.sha256(token.encode()).digest()[:GID_SIZE]
