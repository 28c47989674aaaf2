"""The message agents exchange: an explicit, serialisable record.

The same record travels through the in-process bus of the simulator and,
serialised with :meth:`StateMessage.to_bytes`, over a network middleware.
An agent learns about the others only from these records.

Over a network every payload travels in an :class:`Envelope`: a versioned
wrapper that names the run it belongs to, the sender and the key expression it
was published on, and carries an authenticator over all of them and the body
(computed and checked by :mod:`dmpc.runtime.security`; this module holds no
cryptography).
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import chain
from typing import Any, Protocol

import numpy as np

from .frozen import maker
from .validation import FLOAT64, MAX_MAGNITUDE, in_range

#: Agent id used by the leader (agents are 0..N-1).
LEADER = -1

__all__ = [
    "ENVELOPE_VERSION", "LEADER", "Envelope", "EnvelopeError", "StateMessage", "decide_in_range", "numbers_in_range",
    "plan_arrays", "predicted_states",
]  # fmt: skip

#: Version of the :class:`Envelope` format written by this code (receivers refuse any other).
#: Version 2 added the run identity (:attr:`Envelope.run`).
ENVELOPE_VERSION = 2


def _vector(values: object) -> tuple[float, ...]:
    if type(values) is np.ndarray and values.dtype is FLOAT64 and values.ndim == 1:  # an agent's state
        return tuple(values.tolist())
    return tuple(np.asarray(values, dtype=float).reshape(-1).tolist())  # tolist: Python floats, exactly


def _matrix(values: object) -> tuple[tuple[float, ...], ...]:
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 2:
        return tuple(map(tuple, arr.tolist()))  # tolist: Python floats, exactly
    return tuple(tuple(float(v) for v in row) for row in arr)


@dataclass(frozen=True, slots=True)
class StateMessage:
    """What one agent (or the leader) broadcasts at one step.

    Attributes
    ----------
    agent : int
        Sender id (``LEADER`` for the leader).
    step : int
        Step ``k`` at which ``state`` was sampled.
    state : tuple of float
        ``x(k)``, length ``n`` of the sender.
    plan : tuple of tuple of float, optional
        Predicted states ``x(k+1..k+Hp)`` of the sender, shape (Hp, n).
    time : float
        Simulation (or wall) time of the sample, in seconds.
    output : tuple of float, optional
        The shared output ``y(k) = C x(k)`` (length ``p``); ``None`` when it is the state itself.
    output_plan : tuple of tuple of float, optional
        Predicted outputs (Hp, p); ``None`` when there is no plan or the output is the state.
    kind : str
        Controller kind of the sender (``"linear-mpc"``, ``"unicycle-nmpc"``...; ``"leader"``).
    extras : mapping of str to tuple of float
        Controller-specific values (e.g. ``"estimate"``, a fixed-time observer's estimate of the leader).

    Notes
    -----
    A message made by :meth:`from_arrays` keeps copies of its predictions as arrays (what receivers in
    process read: :func:`plan_arrays`, :func:`predicted_states`) and forms the tuples of ``plan`` and
    ``output_plan`` when they are first read: every reader (the attributes, ``==``, ``repr``,
    :func:`dataclasses.replace`, pickling, :meth:`to_dict`) sees exactly the tuples an eager conversion
    gives.
    """

    agent: int
    step: int
    state: tuple[float, ...]
    plan: tuple[tuple[float, ...], ...] | None = None
    time: float = 0.0
    output: tuple[float, ...] | None = None
    output_plan: tuple[tuple[float, ...], ...] | None = None
    kind: str = ""
    extras: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    #: The numbers as arrays, made once per message (from the sender's arrays, or from the tuples on first use)
    #: and shared by its receivers; in process only (never on a wire, not compared, not copied by ``replace``).
    _arrays: tuple[np.ndarray | None, ...] | None = field(default=None, init=False, repr=False, compare=False)
    #: Whether every number is finite and in range (:func:`numbers_in_range`), decided once per message.
    _in_range: bool | None = field(default=None, init=False, repr=False, compare=False)

    @classmethod
    def from_arrays(
        cls,
        agent: int,
        step: int,
        state: np.ndarray,
        plan: np.ndarray | None = None,
        time: float = 0.0,
        *,
        output: np.ndarray | None = None,
        output_plan: np.ndarray | None = None,
        kind: str = "",
        extras: Mapping[str, np.ndarray] | None = None,
    ) -> StateMessage:
        """Build a message from numpy arrays.

        ``state`` (n,), ``plan`` (Hp, n), ``output`` (p,), ``output_plan`` (Hp, p).
        """
        if cls is not StateMessage:
            return cls(int(agent), int(step), _vector(state), None if plan is None else _matrix(plan), float(time),
                       None if output is None else _vector(output),
                       None if output_plan is None else _matrix(output_plan), str(kind),
                       {str(k): _vector(v) for k, v in extras.items()} if extras else {})  # fmt: skip
        # The sender's predictions, copied: receivers in process read these arrays, and the tuples of ``plan`` and
        # ``output_plan`` are formed from them when first read (by then the sender may have changed its arrays).
        # A prediction that is not a float64 array of two dimensions is converted now (a vector's array is made
        # from its tuple on first use: as cheap as the copy, and often not asked for).
        plan_arr = None if plan is None else _copy(plan, 2)
        out_arr = None if output_plan is None else _copy(output_plan, 2)
        arrays = None if plan is None and output_plan is None else (None, plan_arr, None, out_arr)
        return _make_message(
            int(agent), int(step), _vector(state),
            None if plan is None else _ON_READ if plan_arr is not None else _matrix(plan), float(time),
            None if output is None else _vector(output),
            None if output_plan is None else _ON_READ if out_arr is not None else _matrix(output_plan),
            str(kind), {str(k): _vector(v) for k, v in extras.items()} if extras else {}, arrays, None,
        )  # fmt: skip

    @property
    def state_array(self) -> np.ndarray:
        """``state`` as an array of shape (n,) (a new array)."""
        return _cached(self, 0).copy()

    @property
    def plan_array(self) -> np.ndarray | None:
        """``plan`` as an array of shape (Hp, n) (a new array), or ``None``."""
        return None if _RAW_PLAN.__get__(self) is None else _cached(self, 1).copy()

    @property
    def output_array(self) -> np.ndarray:
        """The shared output (p,): ``output``, or the state when the output is the state (a new array)."""
        return _cached(self, 0 if self.output is None else 2).copy()

    @property
    def output_plan_array(self) -> np.ndarray | None:
        """Predicted outputs (Hp, p) (a new array), or ``None`` without a plan."""
        index, _ = _output_plan_field(self)
        return None if index is None else _cached(self, index).copy()

    @property
    def output_plan_length(self) -> int:
        """The number of predicted outputs (the rows of :attr:`output_plan_array`), 0 without a plan; nothing formed."""
        index, raw = _output_plan_field(self)
        if index is None:
            return 0
        return len(self._arrays[index]) if raw is _ON_READ else len(raw)  # type: ignore[index]

    def extra(self, name: str) -> np.ndarray | None:
        """Return ``extras[name]`` as an array, or ``None``."""
        value = self.extras.get(name)
        return None if value is None else np.array(value, dtype=float)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-able dict."""

        def rows(raw: _RawSlot, index: int) -> Any:
            p = raw.__get__(self)  # a prediction formed on read is read from its array: the same lists
            return None if p is None else self._arrays[index].tolist() if p is _ON_READ else [list(r) for r in p]

        return {"agent": self.agent, "step": self.step, "state": list(self.state), "plan": rows(_RAW_PLAN, 1),
                "time": self.time, "output": None if self.output is None else list(self.output),
                "output_plan": rows(_RAW_OUTPUT_PLAN, 3), "kind": self.kind,
                "extras": {k: list(v) for k, v in self.extras.items()}}  # fmt: skip

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> StateMessage:
        """Inverse of :meth:`to_dict`."""

        def rows(p: Any) -> Any:
            return None if p is None else tuple(tuple(float(v) for v in r) for r in p)

        out = data.get("output")
        return cls(int(data["agent"]), int(data["step"]), tuple(float(v) for v in data["state"]),
                   rows(data.get("plan")), float(data.get("time", 0.0)),
                   None if out is None else tuple(float(v) for v in out), rows(data.get("output_plan")),
                   str(data.get("kind", "")),
                   {str(k): tuple(float(x) for x in v) for k, v in (data.get("extras") or {}).items()})  # fmt: skip

    def to_bytes(self) -> bytes:
        """Serialise to UTF-8 JSON."""
        return json.dumps(self.to_dict(), separators=(",", ":")).encode()

    @classmethod
    def from_bytes(cls, payload: bytes) -> StateMessage:
        """Inverse of :meth:`to_bytes`."""
        return cls.from_dict(json.loads(payload.decode()))


class _OnRead:
    """The value of a prediction field whose tuples are not formed yet (they are formed from its array when read)."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "<formed on read>"


_ON_READ = _OnRead()


class _RawSlot(Protocol):
    def __get__(self, obj: Any, owner: Any = None) -> Any: ...

    def __set__(self, obj: Any, value: Any) -> None: ...


class _FormedOnRead:
    """The field ``plan`` or ``output_plan`` of :class:`StateMessage`: its slot, its tuples formed on first read.

    A message made by :meth:`StateMessage.from_arrays` keeps its predictions as arrays (``_arrays``, what the
    receivers in process read) and holds :data:`_ON_READ` in the field's slot; the first read of the field
    forms the tuples from the array (``tolist``: Python floats, exactly the values the eager conversion gives)
    and stores them in the slot.  Every reader (attribute access, ``==``, ``repr``, ``dataclasses.replace``,
    ``asdict``, pickling) sees the tuples; the value is never anything else.
    """

    def __init__(self, raw_slot: _RawSlot, index: int, doc: str) -> None:
        self.raw_slot, self.index, self.__doc__ = raw_slot, index, doc

    def __get__(self, msg: Any, owner: Any = None) -> Any:
        if msg is None:
            return self
        value = self.raw_slot.__get__(msg, owner)
        if value is _ON_READ:
            value = tuple(map(tuple, msg._arrays[self.index].tolist()))  # tolist: Python floats, exactly
            self.raw_slot.__set__(msg, value)
        return value

    def __set__(self, msg: Any, value: Any) -> None:
        self.raw_slot.__set__(msg, value)

    def __delete__(self, msg: Any) -> None:
        raise AttributeError("cannot delete a field of a StateMessage")


#: The slots of the predictions, read as they are (``_ON_READ`` before the tuples are formed).
_RAW_PLAN: _RawSlot = StateMessage.__dict__["plan"]
_RAW_OUTPUT_PLAN: _RawSlot = StateMessage.__dict__["output_plan"]
StateMessage.plan = _FormedOnRead(_RAW_PLAN, 1, "Predicted states (Hp, n) as tuples, or ``None``.")  # type: ignore[assignment, misc]
StateMessage.output_plan = _FormedOnRead(_RAW_OUTPUT_PLAN, 3, "Predicted outputs (Hp, p) as tuples, or ``None``.")  # type: ignore[assignment, misc]

_make_message = maker(StateMessage)

#: The fields ``StateMessage._arrays`` holds, by index.
_FIELDS = ("state", "plan", "output", "output_plan")


def _copy(values: object, ndim: int) -> np.ndarray | None:
    """Return a read-only copy of a float64 array of ``ndim`` dimensions (``None`` for anything else)."""
    if type(values) is not np.ndarray or values.dtype is not FLOAT64 or values.ndim != ndim:
        return None  # made from the tuple on first use
    out = values.copy()
    out.setflags(write=False)
    return out


def _output_plan_field(msg: StateMessage) -> tuple[int | None, Any]:
    """Return the index in ``_FIELDS`` of the field holding ``msg``'s predicted outputs and its raw slot value.

    ``output_plan`` (3), or the predicted states (1) when the output is the state; ``(None, None)`` without one.
    """
    raw = _RAW_OUTPUT_PLAN.__get__(msg)
    if raw is not None:
        return 3, raw
    if msg.output is None:
        raw = _RAW_PLAN.__get__(msg)
        if raw is not None:
            return 1, raw
    return None, None


def _cached(msg: StateMessage, index: int) -> np.ndarray:
    """Return field ``_FIELDS[index]`` of ``msg`` (not ``None``) as a read-only array, made once per message.

    Raises what ``numpy.array(field, dtype=float)`` raises (a ragged plan), every time it is asked.
    """
    cache = msg._arrays
    arr = None if cache is None else cache[index]
    if arr is None:
        arr = np.array(getattr(msg, _FIELDS[index]), dtype=float)
        arr.flags.writeable = False
        values = list(cache or (None,) * len(_FIELDS))
        values[index] = arr
        object.__setattr__(msg, "_arrays", tuple(values))  # one tuple of arrays: no container for the collector
    return arr


def plan_arrays(msg: StateMessage) -> list[np.ndarray]:
    """Return the message's predicted states and outputs present, as read-only arrays (not to be written).

    Raises
    ------
    ValueError
        If a plan is ragged (rows of different lengths).
    """
    out = []
    if _RAW_PLAN.__get__(msg) is not None:
        out.append(_cached(msg, 1))
    if _RAW_OUTPUT_PLAN.__get__(msg) is not None:
        out.append(_cached(msg, 3))
    return out


def predicted_states(msg: StateMessage) -> np.ndarray | None:
    """Return the message's predicted states (Hp, n) as its read-only array (not to be written), or ``None``.

    Raises
    ------
    ValueError
        If the plan is ragged (rows of different lengths).
    """
    return None if _RAW_PLAN.__get__(msg) is None else _cached(msg, 1)


def numbers_in_range(msg: StateMessage) -> bool:
    """Whether every number a message carries is finite and within :data:`~dmpc.validation.MAX_MAGNITUDE`.

    Decided once per message (its receivers share the answer).  The vectors are read one number at a
    time; the predictions as the message's arrays: a sum of squares at most :data:`_SURE_SQUARE` has every
    entry in range, anything else (NaN included) is decided by :func:`~dmpc.validation.in_range`.  Messages
    made together (a team's broadcasts of one step) can be decided together first: :func:`decide_in_range`.
    """
    ok = msg._in_range
    if ok is None:
        ok = _numbers_in_range(msg)
        _set_in_range(msg, ok)
    return ok


def _values_in_range(values: Sequence[float]) -> bool:
    """Whether every float of ``values`` is finite and within MAX_MAGNITUDE (an empty sequence is)."""
    # min and max bound every entry but skip a NaN they meet late; the sum of entries that are all within
    # MAX_MAGNITUDE is finite, and is NaN exactly when an entry is
    return not values or (-MAX_MAGNITUDE <= min(values) and max(values) <= MAX_MAGNITUDE and (t := sum(values)) == t)


def _vectors_in_range(msg: StateMessage) -> bool:
    return all(_values_in_range(row) for row in (msg.state, msg.output or (), *msg.extras.values()))


def _numbers_in_range(msg: StateMessage) -> bool:
    if not _vectors_in_range(msg):
        return False
    if _RAW_PLAN.__get__(msg) is None and _RAW_OUTPUT_PLAN.__get__(msg) is None:
        return True
    try:
        plans = plan_arrays(msg)
    except ValueError:  # ragged predictions: every number read alone
        rows = [*(msg.plan or ()), *(msg.output_plan or ())]
        return all(-MAX_MAGNITUDE <= v <= MAX_MAGNITUDE for row in rows for v in row)
    with np.errstate(over="ignore", invalid="ignore"):  # one floating-point context for the message's plans
        for arr in plans:
            flat = arr.reshape(-1)
            if not flat.dot(flat) <= _SURE_SQUARE and not in_range(arr):
                return False
    return True


_set_in_range = StateMessage.__dict__["_in_range"].__set__


def decide_in_range(messages: Sequence[StateMessage]) -> None:
    """Decide :func:`numbers_in_range` of several messages together (each one's answer kept on it).

    For the messages not decided yet whose predictions are arrays of their own (what
    :meth:`StateMessage.from_arrays` makes from float arrays; messages without predictions too): one sum of
    squares over all their predictions and the least and greatest number and the sum
    over all their vectors (as :func:`numbers_in_range` reads one vector).  When the predictions are surely in
    range and so are the vectors, every such message is in range; when only the vectors are not, each
    message's vectors are read alone; when the predictions are not surely in range (a NaN, an infinity, large
    numbers anywhere), nothing is decided here and each message is decided alone when asked.  The answers
    are those of :func:`numbers_in_range` on each message alone.

    Parameters
    ----------
    messages : sequence of StateMessage
        The messages (the loop passes the broadcasts of one step, before they are published).
    """
    batch = [m for m in messages if m._in_range is None and _own_prediction_arrays(m)]
    if not batch:
        return
    total = 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        for index in (1, 3):  # the predicted states, then the predicted outputs (the vectors are read below)
            arrays = [own[index] for m in batch if (own := m._arrays) is not None and own[index] is not None]
            if not arrays:
                continue
            flat = np.concatenate([a.reshape(-1) for a in arrays])  # of any shapes
            total += flat.dot(flat)
    if not total <= _SURE_SQUARE:  # a NaN, an infinity or large numbers somewhere: each message alone
        return
    rows = [m.state for m in batch]
    rows += [m.output for m in batch if m.output]
    rows += [v for m in batch if m.extras for v in m.extras.values()]
    together = _values_in_range(list(chain.from_iterable(rows)))
    for m in batch:
        _set_in_range(m, True if together else _vectors_in_range(m))


def _own_prediction_arrays(msg: StateMessage) -> bool:
    """Whether each prediction the message carries is an array of its own (``_arrays``), or it carries none."""
    arrays = msg._arrays
    plan, out = _RAW_PLAN.__get__(msg), _RAW_OUTPUT_PLAN.__get__(msg)
    if plan is None and out is None:
        return True
    return arrays is not None and (plan is None or arrays[1] is not None) and (out is None or arrays[3] is not None)


#: A sum of squares at most this has every entry within MAX_MAGNITUDE (with room for the rounding of the squares).
_SURE_SQUARE = 0.25 * MAX_MAGNITUDE**2


class EnvelopeError(ValueError):
    """A payload is not an :class:`Envelope` (not JSON, missing or mistyped fields)."""


@dataclass(frozen=True)
class Envelope:
    """A payload as it travels over the network: versioned, bound to its run, its sender and key expression.

    Attributes
    ----------
    version : int
        Format version (:data:`ENVELOPE_VERSION`); receivers refuse others.
    sender : str
        Sender's name: ``"3"`` for agent 3, ``"leader"``, ``"recorder"``.
    key : str
        The key expression the payload was published on (``fleet/3/state``);
        receivers check it against the key expression it arrived on.
    body : bytes
        The message itself (``StateMessage.to_bytes()``, a handshake, a step record).
    alg : str
        Authenticator algorithm: ``"ed25519"``, ``"hmac-sha256"`` or ``"none"``.
    tag : bytes
        The authenticator over :meth:`signed_bytes` (empty with ``"none"``).
    run : str
        The identity of the run it belongs to (``""``: a session without one); receivers of a
        run take no other run's payloads.
    """

    version: int
    sender: str
    key: str
    body: bytes
    alg: str = "none"
    tag: bytes = b""
    run: str = ""

    def signed_bytes(self) -> bytes:
        """Return the bytes the authenticator covers: version, algorithm, run, sender, key expression and body."""
        head = f"dmpc-envelope\n{self.version}\n{self.alg}\n{self.run}\n{self.sender}\n{self.key}\n".encode()
        return head + self.body

    def to_bytes(self) -> bytes:
        """Serialise to UTF-8 JSON (the body and tag base64-encoded)."""
        return json.dumps({"v": self.version, "run": self.run, "sender": self.sender, "key": self.key,
                           "alg": self.alg, "body": base64.b64encode(self.body).decode(),
                           "tag": base64.b64encode(self.tag).decode()}, separators=(",", ":")).encode()  # fmt: skip

    @classmethod
    def from_bytes(cls, payload: bytes) -> Envelope:
        """Inverse of :meth:`to_bytes`.

        Raises
        ------
        EnvelopeError
            If ``payload`` is not an envelope (the version is not checked here).
        """
        try:
            data = json.loads(payload)
            if not isinstance(data, dict):
                raise TypeError("not an object")
            version = data["v"]
            if not isinstance(version, int) or isinstance(version, bool):
                raise TypeError("version is not an integer")
            fields = [data[k] for k in ("sender", "key", "alg", "body", "tag")] + [data.get("run", "")]
            if not all(isinstance(f, str) for f in fields):
                raise TypeError("a field is not a string")
            sender, key, alg, body, tag, run = fields
            return cls(version, sender, key, base64.b64decode(body, validate=True), alg,
                       base64.b64decode(tag, validate=True), run)  # fmt: skip
        except (ValueError, KeyError, TypeError) as exc:
            raise EnvelopeError(f"not a dmpc envelope: {exc}") from None
