"""dmpc's records as ``dmpc_msgs`` messages and back.

- :func:`to_agent_state` / :func:`from_agent_state`: a
  :class:`~dmpc.messages.StateMessage` as an ``AgentState`` (the run id, the
  sequence number and the stamp travel beside it); every float survives exactly,
  the time to the nanosecond (it is the header stamp).
- :func:`step_record` / :func:`step_row`: the per-step record an agent sends
  its recorder (the JSON row of the Zenoh runtime, ``dmpc.runtime.node``) as a
  ``StepRecord`` and back.

Malformed messages (lengths that do not match the horizon, a repeated extra, a
malformed stamp) raise :class:`~dmpc.errors.DimensionError` or
:class:`~dmpc.errors.ParameterError`: a receiver refuses them and counts.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from ...errors import DimensionError, ParameterError
from ...messages import LEADER, StateMessage
from .clock import NS_PER_S, time_from_ns, time_from_seconds, time_to_ns
from .dmpc_msgs import AgentState, Extra, StepRecord
from .spec import check_int
from .std import Header, Time

__all__ = ["from_agent_state", "step_record", "step_row", "to_agent_state"]


def _floats(values: Any) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]


def _rows(flat: Sequence[float], horizon: int, name: str) -> tuple[tuple[float, ...], ...] | None:
    if not flat:
        return None
    if horizon == 0 or len(flat) % horizon:
        raise DimensionError(f"AgentState.{name} has {len(flat)} values, not a multiple of horizon = {horizon}")
    width = len(flat) // horizon
    return tuple(tuple(float(v) for v in flat[r * width : (r + 1) * width]) for r in range(horizon))


def _extras(values: Mapping[str, Any]) -> list[Extra]:
    out = []
    for name, value in values.items():
        array = np.asarray(value, dtype=float)
        out.append(Extra(name=str(name), values=_floats(array), shape=[int(s) for s in array.shape]))
    return out


def _extra_value(extra: Extra, owner: str) -> np.ndarray:
    """Return the array an ``Extra`` holds: ``values`` in ``shape`` (empty: a scalar if one value, else a vector)."""
    values = np.array(extra.values, dtype=float)
    shape = tuple(int(s) for s in extra.shape)
    if not shape:
        return values.reshape(()) if values.size == 1 else values
    if math.prod(shape) != values.size:
        raise DimensionError(f"{owner}.extras[{extra.name!r}] has {values.size} values but shape {list(shape)}")
    return values.reshape(shape)


def _extras_back(extras: Iterable[Extra], owner: str) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for extra in extras:
        if extra.name in out:
            raise ParameterError(f"{owner}.extras names {extra.name!r} twice")
        out[extra.name] = _extra_value(extra, owner)
    return out


def _stamp(stamp_ns: int | None, seconds: float) -> Time:
    return time_from_seconds(seconds) if stamp_ns is None else time_from_ns(stamp_ns)


def to_agent_state(
    message: StateMessage, *, run_id: str, seq: int, stamp_ns: int | None = None, frame_id: str = ""
) -> AgentState:
    """Return ``message`` as a ``dmpc_msgs/AgentState``.

    Parameters
    ----------
    message : StateMessage
        The broadcast; ``plan`` (Hp, n) and ``output_plan`` (Hp, p) go row-major with ``horizon = Hp``.
    run_id : str
        The run's identity.
    seq : int
        The sender's sequence number (from 1).
    stamp_ns : int, optional
        The header stamp (ns): the sample time of the state; by default ``message.time`` (s).
    frame_id : str
        The fleet's world frame.

    Raises
    ------
    ParameterError
        ``seq`` is not a uint64 >= 1, ``message.agent`` not >= -1 or ``message.step`` not a uint32.
    DimensionError
        ``plan`` and ``output_plan`` have different numbers of rows.
    """
    if check_int("seq", seq, "uint64") < 1:
        raise ParameterError(f"seq numbers start at 1, got {seq}")
    if check_int("StateMessage.agent", message.agent, "int32") < LEADER:
        raise ParameterError(f"StateMessage.agent must be >= {LEADER} (the leader), got {message.agent}")
    plan = () if message.plan is None else message.plan
    output_plan = () if message.output_plan is None else message.output_plan
    if plan and output_plan and len(plan) != len(output_plan):
        raise DimensionError(f"StateMessage.plan has {len(plan)} rows but output_plan {len(output_plan)}")
    return AgentState(
        header=Header(stamp=_stamp(stamp_ns, message.time), frame_id=str(frame_id)), run_id=str(run_id),
        agent=int(message.agent), step=check_int("StateMessage.step", message.step, "uint32"), seq=int(seq),
        kind=str(message.kind), state=_floats(message.state),
        output=[] if message.output is None else _floats(message.output), horizon=len(plan or output_plan),
        plan=[float(v) for row in plan for v in row], output_plan=[float(v) for row in output_plan for v in row],
        extras=_extras(message.extras),
    )  # fmt: skip


def from_agent_state(msg: AgentState) -> StateMessage:
    """Return the :class:`~dmpc.messages.StateMessage` an ``AgentState`` carries (``time`` = the header stamp, s).

    ``msg.run_id``, ``msg.seq`` and ``msg.header`` are the caller's to check.

    Raises
    ------
    DimensionError
        ``plan`` or ``output_plan`` is not ``horizon`` rows, or ``horizon`` is set without either.
    ParameterError
        The stamp is malformed, ``agent`` is below -1, or an extra is named twice.
    """
    horizon = int(msg.horizon)
    if horizon and not msg.plan and not msg.output_plan:
        raise DimensionError(f"AgentState.horizon = {horizon} but plan and output_plan are empty")
    if msg.agent < LEADER:
        raise ParameterError(f"AgentState.agent must be >= {LEADER} (the leader), got {msg.agent}")
    return StateMessage(
        agent=int(msg.agent), step=int(msg.step), state=tuple(float(v) for v in msg.state),
        plan=_rows(msg.plan, horizon, "plan"), time=time_to_ns(msg.header.stamp) / NS_PER_S,
        output=tuple(float(v) for v in msg.output) if msg.output else None,
        output_plan=_rows(msg.output_plan, horizon, "output_plan"), kind=str(msg.kind),
        extras={name: tuple(float(v) for v in value.reshape(-1))
                for name, value in _extras_back(msg.extras, "AgentState").items()},
    )  # fmt: skip


def step_record(
    row: Mapping[str, Any], *, run_id: str, agent: int, seq: int, stamp_ns: int, frame_id: str = ""
) -> StepRecord:
    """Return the ``dmpc_msgs/StepRecord`` of one step record ``row``.

    Parameters
    ----------
    row : mapping
        The step record as the Zenoh runtime's agents publish it (``dmpc.runtime.node``): ``k`` (the
        step), ``x``, ``y``, ``u``, ``du``, ``status``, ``solve_time``, ``iterations``, ``fallback``,
        ``alive`` and ``extras`` (name -> a scalar or an array, sent row-major with its shape), and
        optionally the watchdog's ``odom_refused`` (count since the start, default 0), ``watchdog``
        (default false) and ``odom_age`` (s, default NaN: no odometry).
    run_id, agent, seq, stamp_ns, frame_id
        As for :func:`to_agent_state`; ``agent`` is 0..N-1.

    Raises
    ------
    ParameterError
        A required key is missing, a count is negative or out of range, ``agent`` is negative.
    """
    missing = [k for k in ("k", "x", "y", "u", "du", "status") if k not in row]
    if missing:
        raise ParameterError(f"step record has no {missing} (keys: {sorted(row)})")
    if check_int("agent", agent, "int32") < 0 or check_int("seq", seq, "uint64") < 1:
        raise ParameterError(f"a step record needs agent >= 0 and seq >= 1, got agent={agent}, seq={seq}")
    return StepRecord(
        header=Header(stamp=time_from_ns(stamp_ns), frame_id=str(frame_id)), run_id=str(run_id), agent=int(agent),
        step=check_int("step record k", row["k"], "uint32"), seq=int(seq), x=_floats(row["x"]), y=_floats(row["y"]),
        u=_floats(row["u"]), du=_floats(row["du"]), status=str(row["status"]),
        solve_time=float(row.get("solve_time", math.nan)),
        iterations=check_int("step record iterations", row.get("iterations", 0), "uint32"),
        fallback=bool(row.get("fallback", False)), alive=bool(row.get("alive", True)),
        extras=_extras(row.get("extras") or {}),
        odom_refused=check_int("step record odom_refused", row.get("odom_refused", 0), "uint32"),
        watchdog=bool(row.get("watchdog", False)), odom_age=float(row.get("odom_age", math.nan)),
    )  # fmt: skip


def step_row(msg: StepRecord) -> dict[str, Any]:
    """Return the step record a ``StepRecord`` carries, as :func:`step_record` takes it (JSON-able but for NaN).

    ``kind`` is ``"step"``; ``run_id``, ``agent``, ``seq`` and ``header`` stay with the message.
    """
    return {
        "kind": "step", "k": int(msg.step), "x": [float(v) for v in msg.x], "y": [float(v) for v in msg.y],
        "u": [float(v) for v in msg.u], "du": [float(v) for v in msg.du], "status": str(msg.status),
        "solve_time": float(msg.solve_time), "iterations": int(msg.iterations), "fallback": bool(msg.fallback),
        "alive": bool(msg.alive), "extras": {k: v.tolist() for k, v in _extras_back(msg.extras, "StepRecord").items()},
        "odom_refused": int(msg.odom_refused), "watchdog": bool(msg.watchdog), "odom_age": float(msg.odom_age),
    }  # fmt: skip
