"""rosbag2 files: what ``ros2 bag`` records and plays, written and read without a ROS installation.

A bag is a folder with ``metadata.yaml`` and its storage files.  :class:`BagWriter`
writes rosbag2 version 9 with MCAP storage (profile ``ros2``): CDR messages,
one ``ros2msg`` schema per type holding the *complete* message definition (the
type and every type it uses, ``dmpc_msgs`` included), so any reader decodes
every message without knowing the types (``ros2 bag``, ``rosbags``,
``mcap-ros2-support``, Foxglove); each topic's RIHS01 type hash and offered QoS
profile are in the metadata.  It is built on ``rosbags.rosbag2.Writer`` and
writes the CDR bytes it is given as they are (a message object is serialised
once).

Writing is atomic, as dmpc saves results (:mod:`dmpc.io`): the bag is written
into a hidden sibling folder (``.NAME.writing-XXXXXXXX``) and moved into place
when it is closed, so an interrupted recording never leaves a half-written bag
under the target's name.  The target folder may exist and hold other files (a
run's ``DIR`` holds the bag and ``DIR/record``): the bag's files
(``NAME.mcap``, then ``metadata.yaml``, which makes it a bag) are moved into it
and nothing else is touched; a bag already there is replaced only with
``overwrite=True``.

:func:`read_bag` reads a rosbag2 (MCAP or SQLite 3 storage, any version rosbags
reads: dmpc's bags and those of ``ros2 bag record`` on Humble, Jazzy and later)
and yields its messages decoded, in time order.
"""

from __future__ import annotations

import os
import shutil
import threading
import uuid
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

from ..errors import DMPCError, ParameterError
from .msgs import message_types, msg_text, validate_topic_name
from .msgs.base import RosMessage
from .msgs.package import MESSAGES, PACKAGE
from .wire import QoS

try:
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    from rosbags.rosbag2 import ReaderError, StoragePlugin, Writer, WriterError
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from ruamel.yaml import YAML, YAMLError  # rosbags' own YAML library
except ImportError as exc:  # pragma: no cover - the ros2 extra is missing
    raise ImportError("dmpc.ros2.bag needs rosbags: pip install 'dmpc[ros2]'") from exc

__all__ = ["BagError", "BagMessage", "BagTopic", "BagWriter", "bag_topics", "read_bag"]

#: The QoS profile a topic is recorded with when :meth:`BagWriter.add_topic` names none (ROS 2's default).
DEFAULT_QOS = QoS()
_UNSPECIFIED = QosTime(0, 0)  # rmw's "unspecified" duration: the default (no deadline, infinite lifespan)


class BagError(DMPCError, OSError):
    """A bag cannot be written or read: not a rosbag2 folder, torn or truncated storage, a target that exists."""


class BagMessage(NamedTuple):
    """One message of a bag, as :func:`read_bag` yields it.

    Attributes
    ----------
    topic : str
        ROS name (``/minilab1/odom``).
    ros_type : str
        ROS 2 type name (``nav_msgs/msg/Odometry``).
    t_ns : int
        The bag's timestamp of the message (ns since the epoch; ``ros2 bag record`` stores the receive time).
    message : object
        The message: an instance of dmpc's class (:mod:`dmpc.ros2.msgs`) when dmpc has one for the type and
        the bag's definition of it is dmpc's (same RIHS01 hash), otherwise rosbags' object for it.
    """

    topic: str
    ros_type: str
    t_ns: int
    message: Any


class BagTopic(NamedTuple):
    """One topic of a bag: its type, message count and the RIHS01 hash of the type the bag defines."""

    ros_type: str
    count: int
    type_hash: str


def _rosbags_qos(qos: QoS) -> Qos:
    return Qos(
        history=QosHistory.KEEP_LAST, depth=qos.depth,
        reliability=QosReliability.RELIABLE if qos.reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if qos.transient_local else QosDurability.VOLATILE,
        deadline=_UNSPECIFIED, lifespan=_UNSPECIFIED, liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_UNSPECIFIED, avoid_ros_namespace_conventions=False,
    )  # fmt: skip


def _cdr(data: bytes | bytearray | memoryview, topic: str) -> bytes:
    raw = bytes(data)
    if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
        raise ParameterError(f"bag topic {topic}: {raw[:4]!r}... is not a CDR message (it starts with the "
                             "encapsulation header 00 01 00 00, or 00 00 00 00 big endian)")  # fmt: skip
    return raw


class BagWriter:
    """Write a rosbag2 (version 9, MCAP storage, CDR) atomically.

    Parameters
    ----------
    path : str or Path
        The bag's folder: created at :meth:`close` (its parent must exist), or an existing folder that the
        bag's two files (``<name>.mcap``, ``metadata.yaml``) are added to.
    overwrite : bool
        Replace a bag that ``path`` holds already (its ``metadata.yaml`` and storage files; other files stay).
    custom_data : mapping of str to str, optional
        Written to the metadata's ``custom_data`` (e.g. ``{"dmpc.run_id": ...}``).

    Raises
    ------
    BagError
        ``path`` is a file, holds a bag (or a file of the bag's names) and ``overwrite`` is false, or its parent
        is not a directory.

    Examples
    --------
    Use it as a context manager: the bag appears at ``path`` when the block ends, and
    not at all if the block raises::

        with BagWriter(out / "bag") as bag:
            bag.add_topic("/minilab1/cmd_vel", msgs.Twist, COMMANDS)
            bag.write("/minilab1/cmd_vel", msgs.twist(0.2, 0.0), t_ns)

    Every method may be called from several threads (a lock orders them).
    """

    def __init__(self, path: str | Path, *, overwrite: bool = False, custom_data: Mapping[str, str] | None = None):
        self.path = Path(path)
        self.overwrite = bool(overwrite)
        self._check_target()
        if not self.path.parent.is_dir():
            raise BagError(f"cannot write a bag at {self.path}: {self.path.parent} is not a directory")
        self._tmp = self.path.parent / f".{self.path.name}.writing-{uuid.uuid4().hex[:8]}"
        self._tmp.mkdir()
        self._writer = Writer(self._tmp / self.path.name, version=Writer.VERSION_LATEST,
                              storage_plugin=StoragePlugin.MCAP)  # fmt: skip
        try:
            for key, value in (custom_data or {}).items():
                self._writer.set_custom_data(str(key), str(value))
            self._writer.open()
        except (WriterError, OSError) as exc:
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise BagError(f"cannot open a bag at {self.path}: {exc}") from exc
        self._topics: dict[str, tuple[type, Any]] = {}
        self._lock = threading.Lock()
        self._open = True
        self.message_count = 0

    def _names(self) -> tuple[str, str]:
        """Return the bag's files: its storage, then ``metadata.yaml``."""
        return f"{self.path.name}.mcap", "metadata.yaml"

    def _check_target(self) -> None:
        if self.path.exists() and not self.path.is_dir():
            raise BagError(f"{self.path} exists and is a file, not a folder for a bag")
        if self.overwrite or not self.path.is_dir():
            return
        taken = [name for name in self._names() if (self.path / name).exists()]
        if taken:
            raise BagError(f"{self.path} holds a bag already ({', '.join(taken)}); pass overwrite=True to replace "
                           "it, or choose another path")  # fmt: skip

    def add_topic(self, topic: str, msgtype: type, qos: QoS | None = None) -> None:
        """Record ``topic`` with messages of ``msgtype`` (a :mod:`dmpc.ros2.msgs` class), offered with ``qos``.

        Raises
        ------
        ParameterError
            ``topic`` is not a ROS name, ``msgtype`` not a message class of dmpc, or the topic was added
            already with another type.
        """
        name = validate_topic_name(topic)
        if not (isinstance(msgtype, type) and issubclass(msgtype, RosMessage)):
            raise ParameterError(f"bag topic {name}: {msgtype!r} is not a message class of dmpc.ros2.msgs")
        with self._lock:
            self._require_open()
            if name in self._topics:
                if self._topics[name][0] is not msgtype:
                    raise ParameterError(f"bag topic {name} records {self._topics[name][0].ros_type_name()}, "
                                         f"not {msgtype.ros_type_name()}")  # fmt: skip
                return
            connection = self._writer.add_connection(
                name, msgtype.ros_type_name(), msgdef=msgtype.ros_msgdef(), rihs01=msgtype.ros_type_hash(),
                offered_qos_profiles=[_rosbags_qos(qos or DEFAULT_QOS)],
            )  # fmt: skip
            self._topics[name] = (msgtype, connection)

    def write(self, topic: str, message: Any, t_ns: int, msgtype: type | None = None) -> None:
        """Write one message of ``topic`` at time ``t_ns`` (ns since the epoch).

        Parameters
        ----------
        topic : str
            ROS name; added with the default QoS (reliable, volatile, keep-last 10) if :meth:`add_topic` was
            not called for it.
        message : message object or bytes
            An instance of the topic's class, or its CDR bytes (with the 4-byte encapsulation header), which
            are written as they are.
        t_ns : int
            The message's timestamp in the bag (a recorder uses the receive time, as ``ros2 bag record``).
        msgtype : type, optional
            The message class; needed with bytes on a topic not added yet, checked otherwise.

        Raises
        ------
        ParameterError
            The message is not of the topic's type, bytes are not CDR, ``t_ns`` is not a non-negative int64.
        BagError
            The bag is closed, or the storage failed.
        """
        name = validate_topic_name(topic)
        if isinstance(t_ns, bool) or not isinstance(t_ns, int) or not 0 <= t_ns < 2**63:
            raise ParameterError(f"bag timestamp must be an integer number of ns in [0, 2**63), got {t_ns!r}")
        if not isinstance(message, (bytes, bytearray, memoryview)):
            msgtype = msgtype or type(message)
            if not isinstance(message, msgtype):
                raise ParameterError(f"bag topic {name}: {type(message).__name__} is not a {msgtype.__name__}")
        elif msgtype is None and name not in self._topics:
            raise ParameterError(f"bag topic {name}: give msgtype= with CDR bytes on a topic not added yet")
        self.add_topic(name, msgtype or self._topics[name][0])
        data = _cdr(message, name) if isinstance(message, (bytes, bytearray, memoryview)) else message.serialize()
        with self._lock:
            self._require_open()
            try:
                self._writer.write(self._topics[name][1], t_ns, data)
            except (WriterError, OSError) as exc:
                raise BagError(f"bag {self.path}: writing {name} failed: {exc}") from exc
            self.message_count += 1

    def _require_open(self) -> None:
        if not self._open:
            raise BagError(f"bag {self.path} is closed")

    def close(self) -> Path:
        """Finish the bag (MCAP summary, ``metadata.yaml``) and move it to ``path``; return ``path``.

        Raises
        ------
        BagError
            The storage failed, or ``path`` appeared meanwhile and ``overwrite`` is false (the finished bag is
            then kept in the temporary folder, which the message names).
        """
        with self._lock:
            if not self._open:
                return self.path
            self._open = False
            try:
                self._writer.close()
            except (WriterError, OSError) as exc:
                shutil.rmtree(self._tmp, ignore_errors=True)
                raise BagError(f"bag {self.path} could not be finished: {exc}") from exc
            built = self._tmp / self.path.name
            try:
                self._check_target()
                self._move_into_place(built)
            except (BagError, OSError) as exc:
                raise BagError(f"bag {self.path} was not put in place ({exc}); the finished bag is kept at "
                               f"{built}") from exc  # fmt: skip
            shutil.rmtree(self._tmp, ignore_errors=True)
        return self.path

    def _move_into_place(self, built: Path) -> None:
        if not self.path.exists():
            os.replace(built, self.path)
            return
        old = _storage_files(self.path)
        for name in self._names():  # metadata.yaml last: the folder is a (new) bag from that rename on
            os.replace(built / name, self.path / name)
        for name in old - set(self._names()):  # a replaced bag's other storage files
            if (self.path / name).is_file():
                (self.path / name).unlink()

    def abort(self) -> None:
        """Drop the bag: nothing is written at ``path`` (idempotent)."""
        with self._lock:
            if self._open:
                self._open = False
                self._writer.abort()
            shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()


def _storage_files(folder: Path) -> set[str]:
    """Return the storage files the bag in ``folder`` lists in its ``metadata.yaml`` (none without one)."""
    meta = folder / "metadata.yaml"
    if not meta.is_file():
        return set()
    try:
        info = YAML(typ="safe").load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        names = {str(name) for name in info.get("relative_file_paths", [])}
    except (YAMLError, KeyError, TypeError, AttributeError, OSError):
        return set()
    return {name for name in names if "/" not in name and name not in ("", ".", "..")}


# ---------------------------------------------------------------------- reading
def _reference_store() -> Any:
    """Rosbags' ROS 2 Jazzy types plus ``dmpc_msgs``: how a bag without definitions (Humble's) is decoded."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for name in MESSAGES:
        store.register(get_types_from_msg(msg_text(name), f"{PACKAGE}/msg/{name}"))
    return store


def _open_reader(path: Path) -> Any:
    if not path.is_dir():
        hint = " (give the folder that holds it and metadata.yaml)" if path.suffix in (".mcap", ".db3") else ""
        raise BagError(f"{path} is not a rosbag2 folder{hint}")
    if not (path / "metadata.yaml").is_file():
        raise BagError(f"{path} is not a rosbag2 folder: it has no metadata.yaml")
    try:
        reader = AnyReader([path], default_typestore=_reference_store())
        reader.open()
    except (AnyReaderError, ReaderError, OSError, ValueError, KeyError) as exc:
        raise BagError(f"{path} cannot be read as a rosbag2 (torn, truncated or not a bag): {exc}") from exc
    return reader


def _our_class(reader: Any, ros_type: str) -> type | None:
    """Dmpc's class for ``ros_type`` if the bag defines the type exactly as dmpc does (same RIHS01 hash)."""
    cls = message_types().get(ros_type)
    if cls is None:
        return None
    try:
        same = reader.typestore.hash_rihs01(ros_type) == cls.ros_type_hash()  # type: ignore[attr-defined]
    except Exception:
        return None
    return cls if same else None


def read_bag(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Yield the messages of the rosbag2 at ``path``, decoded, in time order.

    This is what a result is built from when a run was recorded by ``ros2 bag record``
    on the robots (MCAP or SQLite 3 storage; with or without embedded definitions) or by
    dmpc's recorder.  Messages of the types dmpc has classes for (``nav_msgs/Odometry``,
    ``geometry_msgs/Twist``, ``dmpc_msgs/AgentState``, ...; :func:`dmpc.ros2.msgs.message_types`)
    come as those classes, so :func:`dmpc.ros2.msgs.odometry_pose` and
    :func:`dmpc.ros2.msgs.from_agent_state` apply to them; a type dmpc does not have, or
    that the bag defines differently (another RIHS01 hash), comes as rosbags' object.

    Parameters
    ----------
    path : str or Path
        The bag's folder (with ``metadata.yaml``).
    topics : iterable of str, optional
        Only these ROS names (all by default).

    Yields
    ------
    BagMessage
        ``(topic, ros_type, t_ns, message)``.

    Raises
    ------
    BagError
        ``path`` is not a rosbag2 folder, its storage is torn or truncated, or a message cannot be decoded.
    """
    path = Path(path)
    wanted = None if topics is None else {validate_topic_name(t) for t in topics}
    reader = _open_reader(path)
    try:
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        classes = {c.id: _our_class(reader, c.msgtype) for c in connections}
        if not connections:
            return
        try:
            for connection, t_ns, raw in reader.messages(connections=connections):
                yield BagMessage(connection.topic, connection.msgtype, int(t_ns),
                                 _decode(reader, classes[connection.id], connection, raw, path))  # fmt: skip
        except (AnyReaderError, ReaderError, OSError, ValueError, KeyError) as exc:
            raise BagError(f"{path}: the storage is torn or truncated: {exc}") from exc
    finally:
        reader.close()


def _decode(reader: Any, cls: type | None, connection: Any, raw: bytes, path: Path) -> Any:
    try:
        if cls is not None:
            return cls.deserialize(bytes(raw))  # type: ignore[attr-defined]
        return reader.deserialize(raw, connection.msgtype)
    except Exception as exc:
        raise BagError(f"{path}: a message on {connection.topic} ({connection.msgtype}) cannot be decoded: "
                       f"{exc}") from exc  # fmt: skip


def bag_topics(path: str | Path) -> dict[str, BagTopic]:
    """Return ``{topic: BagTopic(ros_type, count, type_hash)}`` of the rosbag2 at ``path``.

    ``type_hash`` is the RIHS01 hash of the type as the bag defines it (``""`` when it cannot be computed).

    Raises
    ------
    BagError
        ``path`` is not a readable rosbag2.
    """
    reader = _open_reader(Path(path))
    try:
        out = {}
        for connection in reader.connections:
            try:
                digest = reader.typestore.hash_rihs01(connection.msgtype)
            except Exception:
                digest = ""
            previous = out.get(connection.topic)
            count = connection.msgcount + (previous.count if previous else 0)
            out[connection.topic] = BagTopic(connection.msgtype, count, digest)
        return out
    finally:
        reader.close()
