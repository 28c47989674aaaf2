"""The fleet recorder: one process that hears every topic and writes the run in the standard result format.

The recorder is a fleet member without an agent (id
:data:`~dmpc.transports.zenoh.RECORDER`, key expressions ``fleet/recorder/*``).
It subscribes to every state (``fleet/*/state``) and every agent's step records
(``fleet/*/record``: what ``Scheduler.step(k)`` recorded for that agent, with
the transport's statistics: message ages, latencies, waits and refusals),
checks each like any receiver does (:mod:`dmpc.transports.zenoh`), and
appends each to a journal, ``journal.jsonl`` in its output directory, as it
arrives.  When every agent has finished (or stopped: an agent silent for
``finish_timeout + 1`` s after another finished; or every agent silent for three
times that; or no agent heard at all for ``start_timeout`` and that, a recorder
restarted after the fleet ended), or on ``SIGTERM``/``SIGINT`` or its launcher's
death, it assembles the records with :func:`~dmpc.scheduler.team_result` into the
result of the team's kind and saves it to ``<out>/record`` with
``result.save`` (``dmpc.load`` reads it back), and, with ``mcap=True``,
``<out>/run.mcap`` (JSON messages on the fleet's topics, which Foxglove opens).

Stopped by a signal or its launcher's death (the members stop then too, each
noticing it on its own, a step or a watch period later), the recorder first keeps
listening, until every agent that started has sent its end record (with its stop
reason) or ``finish_timeout + 1`` s have passed since the stop request (a second
request ends the wait at once).  ``meta["runtime"]["ends_missing"]`` names the
agents whose end record the result lacks (so ``stop_reasons`` cannot say why they
stopped), and ``meta["recorder"]["linger"]`` says how long it listened
(``seconds``), its ``bound``, and whom it gave up on (``gave_up_on``).

Killed and restarted on the same output directory, the recorder reads its
journal back and carries on: what it heard before is kept, what was published
while it was down is missing.  The result marks that gap: the agents' rows of
those steps have status ``"unrecorded"`` and NaN values,
``meta["recorder"]["gaps"]`` lists the wall-clock intervals it was down and
``meta["recorder"]["unrecorded"]`` the steps missing per agent.  ``run.mcap``
is written from the same records as the result (:func:`write_mcap`), so the
two agree, and its metadata record ``gaps`` lists the missing steps per member.
A journal whose last line was cut by a kill is closed with a newline before
anything is appended, so the torn line costs only itself.

The journal's first line names the run (``{"run": ...}``): a recorder restarted
on it joins that run, and refuses a journal of another run.  One recorder at a
time holds an output directory (a lock on ``<out>/.recorder.lock``).

A fleet that stopped before the end (every agent interrupted, or lost) is
saved with the steps it reached, the last step any agent completed
(``meta["runtime"]["planned_steps"]`` keeps the planned number).

Every agent also writes its own record at the end of its run (``MemberConfig.record``, an
``.npz``; :func:`~dmpc.runtime.node.run_agent`).  :func:`merge_agent_files` (what
:func:`~dmpc.runtime.launch.run_fleet` and ``dmpc fleet up`` call once every member has exited) rebuilds
the result from the recorder's journal and fills every step the recorder did not hear (a whole agent,
or a gap) from that agent's own file; ``meta["runtime"]["merged_from_agent_files"]`` says how many
steps of which agent came from there.

An agent that stopped (killed) has the status ``"lost"`` after its last step,
``extras["completed"][i]`` is the step it stopped at (it ran steps
``0..completed-1``), and ``meta["runtime"]["stopped"]`` says the same.  An
agent restarted with ``dmpc agent --resume`` rejoins: its rows resume at the
step it rejoined at (``meta["runtime"]["rejoined"]``), and ``extras["alive"]``
is false in between.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import threading
import time
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..messages import LEADER, StateMessage
from ..results import SimulationResult
from ..scheduler import Team, run_meta, team_result
from ..transports.zenoh import RECORDER, REFUSALS, Received, check_run_id, member_name, zenoh_version
from .node import MemberConfig, _Stop, build_member_team, leader_from_spec, make_transport

__all__ = [
    "DROP_ENV",
    "Journal",
    "RecordBuilder",
    "agent_file_records",
    "lock_directory",
    "merge_agent_files",
    "result_from_journal",
    "run_recorder",
    "write_mcap",
]

_KINDS = ("start", "step", "end")
_PERIOD = 0.05
#: Fault injection for tests: ``DMPC_RECORDER_DROP="1,2:10:20"`` makes the recorder drop every state and
#: record of agent 1, and those of agent 2 for steps ``10 <= k < 20`` (as if it had not heard them).
DROP_ENV = "DMPC_RECORDER_DROP"


def _drop_rules(text: str | None) -> dict[int, tuple[int, int] | None]:
    """Parse :data:`DROP_ENV`: ``{agent: (first, stop) or None for everything}``."""
    rules: dict[int, tuple[int, int] | None] = {}
    for item in (text or "").replace(" ", "").split(","):
        if not item:
            continue
        parts = item.split(":")
        try:
            if len(parts) == 1:
                rules[int(parts[0])] = None
            elif len(parts) == 3:
                rules[int(parts[0])] = (int(parts[1]), int(parts[2]))
            else:
                raise ValueError
        except ValueError:
            raise ParameterError(f"{DROP_ENV} must be a comma-separated list of AGENT or AGENT:FIRST:STOP, "
                                 f"got {text!r}") from None  # fmt: skip
    return rules


def lock_directory(directory: Path, name: str, what: str) -> Any:
    """Hold an exclusive lock on ``directory / name`` for this process's life (released when it exits or dies).

    Returns the open lock file (keep it).  Raises :class:`~dmpc.errors.ParameterError` naming the holder's
    process id when another process holds it.  Without ``fcntl`` (not POSIX) nothing is locked.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        return None
    if directory.exists() and not directory.is_dir():
        raise ParameterError(f"{directory} is not a directory (an output directory is wanted)")
    directory.mkdir(parents=True, exist_ok=True)
    fh = open(directory / name, "a+", encoding="utf-8")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.seek(0)
        holder = fh.read().strip() or "?"
        fh.close()
        raise ParameterError(f"{directory} is in use by {what} (pid {holder}); wait for it to end, or use another "
                             "--out") from None  # fmt: skip
    fh.seek(0)
    fh.truncate()
    fh.write(str(os.getpid()))
    fh.flush()
    return fh


def _dropped(rules: Mapping[int, tuple[int, int] | None], agent: int, step: int | None) -> bool:
    """Whether the recorder drops a message of ``agent`` about ``step`` (``None``: a start or end record)."""
    if agent not in rules:
        return False
    window = rules[agent]
    return window is None or (step is not None and window[0] <= step < window[1])


def _numbers(value: Any, size: int | None = None, *, finite: bool = True) -> bool:
    if not isinstance(value, list) or (size is not None and len(value) != size):
        return False
    return all(
        isinstance(v, int | float) and not isinstance(v, bool) and (not finite or math.isfinite(v)) for v in value
    )


def _nested_numbers(value: Any, depth: int = 0) -> bool:
    if isinstance(value, list):
        return depth < 4 and len(value) <= 100_000 and all(_nested_numbers(v, depth + 1) for v in value)
    return value is None or (isinstance(value, int | float) and not isinstance(value, bool)) or isinstance(value, bool)


def _time(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _check_record(rec: Mapping[str, Any], ctrl: Any, steps: int) -> str | None:
    """Why a record of an agent with controller ``ctrl`` is refused (one of :data:`REFUSALS`), or ``None``."""
    n, m, p = int(ctrl.n), int(ctrl.m), int(ctrl.p)
    kind = rec["kind"]
    k = rec.get("k")
    if kind in ("step", "start") and (isinstance(k, bool) or not isinstance(k, int)):
        return "undecodable"
    if kind == "step":
        if not 0 <= k < steps:
            return "step_window"
        fields_ok = all(isinstance(rec.get(f), list) for f in ("x", "y", "u", "du")) and \
            isinstance(rec.get("status"), str) and len(rec["status"]) <= 64 and \
            isinstance(rec.get("iterations"), int) and isinstance(rec.get("fallback"), bool) and \
            (rec.get("solve_time") is None or isinstance(rec.get("solve_time"), int | float)) and \
            isinstance(rec.get("extras", {}), dict) and isinstance(rec.get("alive", True), bool) and \
            all(isinstance(name, str) and _nested_numbers(v) for name, v in rec.get("extras", {}).items())  # fmt: skip
        if not fields_ok:
            return "undecodable"
        if not (_numbers(rec["x"], n, finite=False) and _numbers(rec["y"], p, finite=False) and
                _numbers(rec["u"], m, finite=False) and _numbers(rec["du"], m, finite=False)):  # fmt: skip
            return "wrong_length"
        if not all(_numbers(rec[f]) for f in ("x", "y", "u", "du")):
            return "nonfinite"
    elif kind == "start":
        if not 0 <= k <= steps:
            return "step_window"
        if not all(_time(rec.get(f)) for f in ("t_ready", "t_open", "t0")) or not isinstance(rec.get("pid"), int):
            return "undecodable"
        if not (_numbers(rec.get("x"), n, finite=False) and _numbers(rec.get("y"), p, finite=False)):
            return "wrong_length"
        if not (_numbers(rec["x"]) and _numbers(rec["y"])):
            return "nonfinite"
    else:
        done = rec.get("completed")
        if isinstance(done, bool) or not isinstance(done, int) or not 0 <= done <= steps or not _time(rec.get("t_end")):
            return "undecodable"
        if not isinstance(rec.get("refused", {}), dict):
            return "undecodable"
    return None


class RecordBuilder:
    """Assembles the agents' step records into the result of the team's kind.

    Parameters
    ----------
    team : Team
        The team (sizes, initial states, topology schedule).
    steps : int
        Steps of the run.
    """

    def __init__(self, team: Team, steps: int):
        self.team = team
        self.steps = int(steps)
        N = team.N
        self.starts: dict[int, list[dict[str, Any]]] = {i: [] for i in range(N)}
        self.rows: dict[int, dict[int, dict[str, Any]]] = {i: {} for i in range(N)}
        self.ends: dict[int, list[dict[str, Any]]] = {i: [] for i in range(N)}
        self.states: dict[int, dict[int, StateMessage]] = {}
        self.state_times: dict[int, dict[int, float]] = {}
        #: Receive time of each record (start, step and end records, by ``id``), for the MCAP file.
        self.times: dict[int, float] = {}
        self.last_heard: dict[int, float] = {}
        #: Newest step heard from anyone (the centre of the recorder's step window).
        self.newest = 0

    def add(self, agent: int, body: bytes | str, recv_time: float) -> str | None:
        """Add one record of ``agent``; return why it was refused (one of :data:`REFUSALS`), or ``None``.

        A record is checked as a state is: a JSON object of a known kind with fields of the right types
        (``"undecodable"``), of the agent's sizes (``"wrong_length"``), finite states and inputs
        (``"nonfinite"``), of a step of the run (``"step_window"``), and new (``"replayed"``: the first
        record of a step is kept).
        """
        try:
            rec = json.loads(body)
        except ValueError:
            return "undecodable"
        if not isinstance(rec, dict) or rec.get("kind") not in _KINDS:
            return "undecodable"
        if not 0 <= agent < self.team.N:
            return "unknown_sender"
        why = _check_record(rec, self.team.agents[agent].controller, self.steps)
        if why is not None:
            return why
        if rec["kind"] == "step":
            k = rec["k"]
            if k in self.rows[agent]:
                return "replayed"
            self.rows[agent][k] = rec
            self.newest = max(self.newest, k + 1)
        elif rec["kind"] == "start":
            self.starts[agent].append(rec)
        else:
            self.ends[agent].append(rec)
        self.times[id(rec)] = float(recv_time)
        self.last_heard[agent] = recv_time
        return None

    def add_state(self, message: StateMessage, recv_time: float = math.nan) -> None:
        """Keep a state message (it fills ``x`` where no step record says it)."""
        self.states.setdefault(message.agent, {})[message.step] = message
        self.state_times.setdefault(message.agent, {})[message.step] = float(recv_time)

    def completed(self) -> list[int]:
        """Return, per agent, the step it stopped at (its last recorded step + 1; its start step without any)."""
        out = []
        for i in range(self.team.N):
            last = max(self.rows[i], default=None)
            first = [int(s["k"]) for s in self.starts[i]]
            out.append(last + 1 if last is not None else max(first, default=0))
        return out

    def have(self) -> dict[str, int]:
        """Return ``{agent name: completed}`` (what the recorder says in its hello, for the agents' stop handshake)."""
        return {member_name(i): c for i, c in enumerate(self.completed())}

    def ended(self) -> set[int]:
        """Agents that sent their end record after their last start."""
        return {i for i in range(self.team.N) if self.ends[i] and (not self.starts[i] or
                self.ends[i][-1].get("t_end", 0.0) >= self.starts[i][-1].get("t_ready", 0.0))}  # fmt: skip

    def arrays(self) -> dict[str, Any]:
        """Return the team's arrays, the input of :func:`~dmpc.scheduler.team_result` (NaN where nothing was heard)."""
        team, steps, N = self.team, self.steps, self.team.N
        ctrls = [a.controller for a in team.agents]
        p = ctrls[0].p
        xs = [np.full((steps + 1, c.n), np.nan) for c in ctrls]
        us = [np.full((steps, c.m), np.nan) for c in ctrls]
        dus = [np.full((steps, c.m), np.nan) for c in ctrls]
        y = np.full((steps + 1, N, p), np.nan)
        status = np.full((steps, N), "lost", dtype="<U32")
        solve_time = np.full((steps, N), np.nan)
        iterations = np.zeros((steps, N), dtype=int)
        fallback = np.zeros((steps, N), dtype=bool)
        alive = np.zeros((steps + 1, N), dtype=bool)
        extras: dict[str, np.ndarray] = {}
        completed = self.completed()
        for i, a in enumerate(team.agents):
            for st in self.starts[i]:
                k = int(st["k"])
                xs[i][k], y[k, i], alive[k, i] = st["x"], st["y"], True
            for k, msg in self.states.get(i, {}).items():
                if 0 <= k <= steps and np.isnan(xs[i][k]).all():
                    xs[i][k], y[k, i] = msg.state_array, msg.output_array
            if not self.starts[i] and np.isnan(xs[i][0]).all():
                xs[i][0], y[0, i] = a.x, a.y
            if not self.starts[i] and 0 in self.rows[i]:
                alive[0, i] = True
            for k, row in self.rows[i].items():
                xs[i][k + 1], y[k + 1, i] = row["x"], row["y"]
                us[i][k], dus[i][k] = row["u"], row["du"]
                status[k, i] = row["status"]
                solve_time[k, i] = np.nan if row["solve_time"] is None else row["solve_time"]
                iterations[k, i], fallback[k, i] = row["iterations"], row["fallback"]
                alive[k + 1, i] = row.get("alive", True)
                for name, value in row.get("extras", {}).items():
                    try:
                        v = np.asarray(value, dtype=float)
                    except (TypeError, ValueError):  # a ragged array: no column of its own
                        continue
                    merged = extras.setdefault(name, np.full((steps, N, *v.shape), np.nan))
                    if merged.shape[2:] == v.shape:
                        merged[k, i] = v
            ran = self._ran(i, completed[i])
            for k in range(steps):
                if ran[k] and k not in self.rows[i]:
                    status[k, i] = "unrecorded"
        if "timed_out" in extras:
            extras["timed_out"] = extras["timed_out"] == 1.0
        if "refused_messages" in extras and not np.nansum(extras["refused_messages"]):
            del extras["refused_messages"]
        extras["completed"] = np.array(completed, dtype=int)
        if not alive.all():
            extras["alive"] = alive
        same_n, same_m = len({c.n for c in ctrls}) == 1, len({c.m for c in ctrls}) == 1
        return {
            "graph_index": np.asarray(team.topology.indices(steps), dtype=int),
            "y": y,
            "x": np.stack(xs, axis=1) if same_n else None,
            "agent_states": None if same_n else tuple(xs),
            "u": np.stack(us, axis=1) if same_m else None,
            "du": np.stack(dus, axis=1) if same_m else None,
            "agent_inputs": None if same_m else tuple(us),
            "status": status,
            "solve_time": solve_time,
            "iterations": iterations,
            "fallback": fallback,
            "extras": extras,
        }

    def _ran(self, i: int, completed: int) -> np.ndarray:
        """Return the steps agent ``i`` ran: from each start to the next start or its end (its last recorded step)."""
        ran = np.zeros(self.steps, dtype=bool)
        starts = sorted(int(s["k"]) for s in self.starts[i]) or ([0] if self.rows[i] else [])
        rows = sorted(self.rows[i])
        for j, k0 in enumerate(starts):
            nxt = starts[j + 1] if j + 1 < len(starts) else completed
            seen = [k for k in rows if k0 <= k < nxt]
            ran[k0 : (max(seen) + 1 if seen else k0)] = True
        return ran

    def gaps(self) -> dict[str, list[int]]:
        """Return ``{agent name: steps it ran whose records are missing}``."""
        out = {}
        for i, c in enumerate(self.completed()):
            missing = [k for k in np.flatnonzero(self._ran(i, c)) if k not in self.rows[i]]
            if missing:
                out[member_name(i)] = [int(k) for k in missing]
        return out

    def runtime(self) -> dict[str, Any]:
        """Return what the agents said about themselves (``meta["runtime"]``): pids, times, stops, rejoins."""
        N, steps = self.team.N, self.steps
        completed = self.completed()
        first = [self.starts[i][0] if self.starts[i] else None for i in range(N)]
        last_end = [self.ends[i][-1] if self.ends[i] else None for i in range(N)]
        ready = [float(s["t_ready"]) if s else None for s in first]
        opened = [float(s["t_open"]) if s else None for s in first]
        done = [r for r in ready if r is not None]
        ended = self.ended()
        return {
            "pids": [int(s["pid"]) if s else None for s in first],
            "t_ready": ready,
            "loop_seconds": [
                float(e["t_end"] - self.starts[i][-1]["t0"]) if e and self.starts[i] else None
                for i, e in enumerate(last_end)
            ],
            "handshake_after_last_open": float(max(done) - max(o for o in opened if o is not None)) if done else None,
            "stopped": {member_name(i): c for i, c in enumerate(completed) if c < steps},
            "rejoined": {
                member_name(i): [int(s["k"]) for s in self.starts[i] if s.get("resumed")]
                for i in range(N)
                if any(s.get("resumed") for s in self.starts[i])
            },
            "refused": {member_name(i): e.get("refused", {}) for i, e in enumerate(last_end) if e},
            "messages_received": [e.get("received") if e else None for e in last_end],
            # Why each agent stopped early ("signal", "launcher_gone"), and how long after the request it stopped.
            "stop_reasons": {member_name(i): e.get("stop_reason") for i, e in enumerate(last_end)
                             if e and e.get("stop_reason")},
            "stop_latency": {member_name(i): e.get("stop_latency") for i, e in enumerate(last_end)
                             if e and e.get("stop_latency") is not None},
            # Agents whose end record (after their last start) the record lacks: it cannot say why they stopped.
            "ends_missing": [member_name(i) for i in range(N) if i not in ended],
        }  # fmt: skip

    def truncate(self) -> int | None:
        """End the run at the last step any agent completed, if every agent stopped before ``steps``.

        A fleet stopped early (Ctrl-C on a long run, or every agent lost) is saved with the steps it
        ran, not with ``steps`` rows of which most were never reached.  Returns the planned number of
        steps when it truncated (``None`` otherwise).
        """
        reached = max(self.completed(), default=0)
        if reached >= self.steps:
            return None
        planned, self.steps = self.steps, max(1, reached)
        return planned

    def result(self, meta: dict[str, Any]) -> SimulationResult:
        """Return the result of the team's kind (``meta`` as :func:`~dmpc.scheduler.run_meta` gives it)."""
        leader = None
        if self.team.leader is not None:
            leader = np.array([self.team.leader(k * self.team.dt) for k in range(self.steps + 1)])
        return team_result(self.team, self.arrays(), meta, leader)


def _step_ranges(flags: np.ndarray) -> list[list[int]]:
    return _ranges([int(k) for k in np.flatnonzero(flags)])


def write_mcap(builder: RecordBuilder, path: str | Path, info: Mapping[str, Any] | None = None) -> Path:
    """Write the records a result is assembled from as an MCAP file (JSON messages) and return its path.

    Each topic of the fleet (``fleet/<id>/state``, ``fleet/<id>/record``) is an MCAP channel with JSON
    messages; log time is the recorder's receive time (for steps merged from an agent's own file, a time
    interpolated over that agent's run).  The step records are exactly those of ``builder``, so the file
    and the result (:meth:`RecordBuilder.result`) agree.  Metadata records: ``gaps`` (per member that has
    any, the steps it ran whose records are missing, as a JSON list: the result's
    ``meta["recorder"]["unrecorded"]``, status ``"unrecorded"``), ``lost`` (per member that has any, the
    steps it did not run, dead or not started, as JSON ``[[first, stop], ...]``), and ``run`` (``info``: the
    run's identity, the recorder's down times, the steps merged from the agents' files).  Written aside
    and renamed into place.  Foxglove opens the file as it is.
    """
    from mcap.writer import Writer

    target = Path(path)
    tmp = target.with_name(target.name + ".tmp")
    arrays = builder.arrays()
    status = np.asarray(arrays["status"])
    entries: list[tuple[float, str, str, bytes]] = []
    for i in range(builder.team.N):
        topic = f"fleet/{member_name(i)}/record"
        for rec in [*builder.starts[i], *builder.rows[i].values(), *builder.ends[i]]:
            entries.append((builder.times.get(id(rec), math.nan), topic, "record", json.dumps(rec).encode()))
    for agent, msgs in builder.states.items():
        topic = f"fleet/{member_name(agent)}/state"
        for step, msg in msgs.items():
            t = builder.state_times.get(agent, {}).get(step, math.nan)
            entries.append((t, topic, "state", msg.to_bytes()))
    known = [t for t, *_ in entries if math.isfinite(t)]
    fallback = min(known) if known else time.time()
    with open(tmp, "wb") as fh:
        writer = Writer(fh)
        writer.start(profile="", library="dmpc")
        schemas = {
            "state": writer.register_schema(name="dmpc.StateMessage", encoding="jsonschema",
                                            data=json.dumps({"type": "object", "title": "dmpc state"}).encode()),
            "record": writer.register_schema(name="dmpc.StepRecord", encoding="jsonschema",
                                             data=json.dumps({"type": "object", "title": "dmpc step"}).encode()),
        }  # fmt: skip
        channels: dict[str, int] = {}
        for t, topic, kind, data in sorted(entries, key=lambda e: (e[0] if math.isfinite(e[0]) else fallback, e[1])):
            if topic not in channels:
                channels[topic] = writer.register_channel(topic=topic, message_encoding="json",
                                                          schema_id=schemas[kind])  # fmt: skip
            ns = int((t if math.isfinite(t) else fallback) * 1e9)
            writer.add_message(channel_id=channels[topic], log_time=ns, publish_time=ns, data=data)
        names = [member_name(i) for i in range(builder.team.N)]
        writer.add_metadata("gaps", {n: json.dumps(steps) for n, steps in builder.gaps().items()})
        writer.add_metadata("lost", {n: json.dumps(_step_ranges(status[:, i] == "lost")) for i, n in enumerate(names)
                                     if np.any(status[:, i] == "lost")})  # fmt: skip
        writer.add_metadata("run", {k: v if isinstance(v, str) else json.dumps(v) for k, v in (info or {}).items()})
        writer.finish()
    os.replace(tmp, target)
    return target


def agent_file_records(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]], dict[str, Any]]:
    """Return an agent's own record file as the records it published: ``(start, steps, end)``.

    Parameters
    ----------
    path : path
        The ``.npz`` an agent writes at the end of its run (:func:`~dmpc.runtime.node.run_agent`, ``record=``).

    Returns
    -------
    start : dict
        The start record (``kind="start"``, ``k`` its first step, ``x``, ``y``, ``pid``, handshake times).
    steps : list of dict
        One step record per step it ran (``kind="step"``, ``k``, ``x``, ``y``, ``u``, ``du``, ``status``,
        ``solve_time``, ``iterations``, ``fallback``, ``extras``, ``alive``), exactly what it published.
    end : dict
        The end record (``completed``, ``t_end``, ``received``, ``refused`` per reason; ``stop_reason`` and
        ``stop_latency`` when it stopped on a request).
    """
    with np.load(Path(path), allow_pickle=False) as z:
        data = {name: z[name] for name in z.files}
    first, done = int(data["first_step"]), int(data["completed"])
    ran = len(data["status"])
    extras = {name[len("extras.") :]: v for name, v in data.items() if name.startswith("extras.")}
    alive = extras.pop("alive", None)
    start = {"kind": "start", "k": first, "x": data["x"][0, 0].tolist(), "y": data["y"][0, 0].tolist(),
             "resumed": first > 0, "pid": int(data["pid"]), "t_open": float(data["t_open"]),
             "t_ready": float(data["t_ready"]), "t0": float(data["t0"])}  # fmt: skip
    rows = []
    for j in range(ran):
        rows.append({
            "kind": "step", "k": first + j, "g": int(data["graph_index"][j]), "x": data["x"][j + 1, 0].tolist(),
            "y": data["y"][j + 1, 0].tolist(), "u": data["u"][j, 0].tolist(), "du": data["du"][j, 0].tolist(),
            "status": str(data["status"][j, 0]), "solve_time": float(data["solve_time"][j, 0]),
            "iterations": int(data["iterations"][j, 0]), "fallback": bool(data["fallback"][j, 0]),
            "extras": {name: v[j, 0].tolist() for name, v in extras.items()},
            "alive": True if alive is None else bool(alive[j + 1, 0]),
        })  # fmt: skip
    refused = np.nansum(extras["refused"][:, 0], axis=0) if "refused" in extras and ran else np.zeros(len(REFUSALS))
    end = {"kind": "end", "completed": done, "t_end": float(data["t_end"]),
           "received": int(data["messages_received"]),
           "refused": {r: int(c) for r, c in zip(REFUSALS, refused) if c}}  # fmt: skip
    if str(data.get("stop_reason", "")):  # stopped on a request (files of earlier versions do not say)
        end.update(stopped=True, stop_reason=str(data["stop_reason"]))
        latency = float(data.get("stop_latency", math.nan))
        end["stop_latency"] = latency if math.isfinite(latency) else None
    return start, rows, end


#: What reading an agent's record file may raise when it is not a complete one.
_UNREADABLE = (OSError, ValueError, KeyError, IndexError, zipfile.BadZipFile)


def _ranges(steps: list[int]) -> list[list[int]]:
    """Return sorted steps as half-open ranges ``[[first, stop], ...]``."""
    out: list[list[int]] = []
    for k in sorted(steps):
        if out and out[-1][1] == k:
            out[-1][1] = k + 1
        else:
            out.append([k, k + 1])
    return out


def merge_agent_files(
    result: SimulationResult,
    team: Team,
    journal: str | Path,
    files: Mapping[int, str | Path],
    *,
    mcap: str | Path | None = None,
) -> tuple[SimulationResult, dict[str, int]]:
    """Fill what the recorder did not hear from the agents' own record files.

    The recorder's result is rebuilt from its journal (what it heard, exactly as it assembled it), and
    every step of an agent that the journal lacks (every step, when the recorder never heard the agent
    after the start handshake; or a gap) is added from that agent's own end-of-run file
    (:func:`agent_file_records`): the records the agent published, so the merged result is the one the
    recorder would have saved had it heard everything.

    Parameters
    ----------
    result : SimulationResult
        The recorder's result (``dmpc.load(<out>/record)``); its metadata is kept.
    team : Team
        The fleet's team.
    journal : path
        The recorder's ``journal.jsonl``.
    files : mapping of int to path
        ``{agent: its .npz}``; missing files (an agent killed before the end) are skipped.
    mcap : path, optional
        Rewrite this MCAP file from the merged records when anything was merged (so it agrees with the result).

    Returns
    -------
    result : SimulationResult
        ``result`` itself when nothing was missing, else the merged result, with
        ``meta["runtime"]["merged_from_agent_files"]`` (``{agent name: steps taken from its file}``),
        ``meta["runtime"]["merged_steps"]`` (``{agent name: [[first, stop], ...]}``), and
        ``meta["recorder"]["unrecorded"]``, ``meta["runtime"]["stopped"]`` as they are after the merge.
    merged : dict of str to int
        ``{agent name: steps taken from its file}`` (empty when nothing was missing).
    """
    files = {i: Path(path) for i, path in files.items() if Path(path).exists()}
    if not any(_missing(result, i, path) for i, path in files.items()):
        return result, {}  # the recorder heard every step the files hold (or no file is readable): nothing to do
    meta = json.loads(json.dumps(result.meta, default=_jsonable))
    runtime = meta.setdefault("runtime", {})
    builder = RecordBuilder(team, int(runtime.get("planned_steps", len(result.status))))
    log = Journal(journal)
    log.replay(builder)
    merged: dict[str, list[int]] = {}
    for i, path in sorted(files.items()):
        try:
            start, rows, end = agent_file_records(path)
        except _UNREADABLE:
            continue  # not a complete record file: what it would have given stays missing (and is reported)
        span = max(end["t_end"] - start["t_ready"], 0.0)
        added = []
        for j, row in enumerate(rows):
            if row["k"] in builder.rows[i] or builder.add(i, json.dumps(row), end["t_end"]) is not None:
                continue
            added.append(row["k"])
            builder.times[id(builder.rows[i][row["k"]])] = start["t_ready"] + span * (j + 1) / max(len(rows), 1)
        if not added:
            continue
        merged[member_name(i)] = added
        if not builder.starts[i]:
            builder.add(i, json.dumps(start), start["t_ready"])
        if not builder.ended() >= {i}:
            builder.add(i, json.dumps(end), end["t_end"])
    if not merged:
        return result, {}
    planned = builder.truncate()
    runtime.pop("planned_steps", None)
    if planned is not None:
        runtime["planned_steps"] = planned
    meta["steps"] = builder.steps
    runtime.update(builder.runtime())
    runtime["merged_from_agent_files"] = {name: len(ks) for name, ks in merged.items()}
    runtime["merged_steps"] = {name: _ranges(ks) for name, ks in merged.items()}
    meta.setdefault("recorder", {})["unrecorded"] = builder.gaps()
    if mcap is not None:
        write_mcap(builder, mcap, _mcap_info(meta))
    return builder.result(meta), {name: len(ks) for name, ks in merged.items()}


def _missing(result: SimulationResult, agent: int, path: Path) -> bool:
    """Whether ``result`` lacks a step that agent ``agent``'s own file holds (a step it ran, lost or unrecorded)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            first, done = int(z["first_step"]), int(z["completed"])
    except _UNREADABLE:
        return False
    status = np.asarray(result.status)
    if done > status.shape[0]:
        return True
    return bool(np.isin(status[first:done, agent], ("lost", "unrecorded")).any())


def _jsonable(value: Any) -> Any:
    """``json.dumps`` default for the metadata of a loaded result (numpy arrays and scalars)."""
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON-able")


class Journal:
    """The recorder's journal, ``journal.jsonl``: one JSON object per line, appended as messages arrive.

    The first line names the run (``{"run": ..., "t": ...}``); then ``{"t", "from", "record"}`` (a record's
    JSON text as received) and ``{"t", "sent", "state"}`` entries.  :meth:`replay` skips a line that is not
    JSON (cut by a kill: counted in :attr:`torn`) or not an entry (:attr:`bad`), and :meth:`open`
    closes a torn last line with a newline first, so the next entry is not glued to it.

    Parameters
    ----------
    path : path
        The file.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        #: The run named by the journal's first line (``None`` without one).
        self.run: str | None = None
        #: Lines that were not JSON (a line cut by a kill), and lines that were not entries.
        self.torn = 0
        self.bad = 0
        self._fh: Any = None

    def replay(self, builder: RecordBuilder) -> float | None:
        """Feed the journal into ``builder``; return the time of its last entry (``None`` if there is none)."""
        if not self.path.exists():
            return None
        last = None
        with open(self.path, encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if not line.strip():
                    continue
                try:
                    entry = json.loads(line)
                except ValueError:
                    self.torn += 1
                    continue
                if not isinstance(entry, dict) or not _time(entry.get("t")):
                    self.bad += 1
                    continue
                try:
                    if "record" in entry:
                        if builder.add(int(entry["from"]), str(entry["record"]), float(entry["t"])) is not None:
                            self.bad += 1
                            continue
                    elif "state" in entry:
                        builder.add_state(StateMessage.from_dict(entry["state"]), float(entry["t"]))
                    elif "run" in entry:
                        self.run = self.run or check_run_id(entry["run"], f"{self.path}: run")
                        continue
                    else:
                        self.bad += 1
                        continue
                except (KeyError, TypeError, ValueError):
                    self.bad += 1
                    continue
                last = float(entry["t"])
        return last

    def open(self) -> None:
        """Open for appending; a last line cut short (no newline) is closed first."""
        torn_tail = False
        if self.path.exists() and self.path.stat().st_size:
            with open(self.path, "rb") as fh:
                fh.seek(-1, os.SEEK_END)
                torn_tail = fh.read(1) != b"\n"
        self._fh = open(self.path, "a", encoding="utf-8")
        if torn_tail:
            self._fh.write("\n")

    def write(self, entry: Mapping[str, Any]) -> None:
        """Append one entry and flush it to the file."""
        self._fh.write(json.dumps(entry, separators=(",", ":")) + "\n")
        self._fh.flush()

    def close(self) -> None:
        """Close the file."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def _security_meta(cfg: MemberConfig) -> dict[str, Any]:
    if cfg.security:
        return {"secured": True, "insecure": False, "auth": cfg.security.get("auth", "ed25519")}
    return {"secured": False, "insecure": True,
            "warning": "insecure = true: no TLS, no access control, no message authenticator; anyone who could "
                       "reach its endpoints could read and steer this run"}  # fmt: skip


def _meta(team: Team, cfg: MemberConfig, builder: RecordBuilder, transport_desc: dict[str, Any],
          gaps: list[list[float]], refused: Mapping[str, int], **recorder_info: Any) -> dict[str, Any]:  # fmt: skip
    options = dict(cfg.meta)
    leader = options.pop("leader", None)
    if leader is None and cfg.team.get("leader") is not None:
        leader = repr(leader_from_spec(cfg.team["leader"]))
    runtime = {"middleware": f"zenoh {zenoh_version()}", "mode": cfg.mode, "period": cfg.period,
               "timeout": cfg.timeout, "max_age": team.max_age, "leader": cfg.team.get("leader"),
               "run": transport_desc.get("run"), "security": _security_meta(cfg),
               **builder.runtime(), **options.pop("runtime", {})}  # fmt: skip
    recorder = {"gaps": gaps, "unrecorded": builder.gaps(), "refused": dict(refused), "restarts": len(gaps),
                **recorder_info}  # fmt: skip
    collision = options.pop("collision_graph", cfg.team.get("collision_graph"))
    return run_meta(
        team, label=options.pop("label", ""), steps=builder.steps, solver=cfg.team.get("solver"),
        solver_settings=dict(cfg.team.get("solver_settings") or {}), exchange=cfg.team.get("exchange"),
        strategy={"type": "PerAgent"}, leader=None if leader is None else (leader if isinstance(leader, str)
                                                                           else np.asarray(leader)),
        channel=None, transport=transport_desc, seed=options.pop("seed", None), tol=options.pop("tol", None),
        disturbance=None, estimate_disturbance=bool(cfg.team.get("estimate_disturbance")),
        collision_graph=collision if collision is None or isinstance(collision, str) else np.asarray(collision),
        runtime=runtime, recorder=recorder, **options,
    )  # fmt: skip


def _mcap_info(meta: Mapping[str, Any]) -> dict[str, Any]:
    runtime, recorder = meta.get("runtime", {}), meta.get("recorder", {})
    return {"run": str(runtime.get("run")), "fleet": str(meta.get("label", "")),
            "recorder_down": recorder.get("gaps", []), "merged_steps": runtime.get("merged_steps", {}),
            "saved_by": str(recorder.get("saved_by", "recorder"))}  # fmt: skip


def result_from_journal(config: MemberConfig | Mapping[str, Any], why: str) -> tuple[SimulationResult, RecordBuilder]:
    """Assemble the result from the recorder's journal alone, when the recorder saved none (it died).

    What the launcher calls before it fills the rest from the agents' own files (:func:`merge_agent_files`).

    Parameters
    ----------
    config : MemberConfig or mapping
        The recorder's configuration (its ``out`` holds the journal).
    why : str
        Why the recorder saved nothing (``meta["recorder"]["stopped_by"]``).

    Returns
    -------
    result : SimulationResult
        With ``meta["recorder"]["saved_by"] = "launcher"`` and the recorder's down time from the
        journal's last entry to now in ``meta["recorder"]["gaps"]``.
    builder : RecordBuilder
        The records it was assembled from (what :func:`write_mcap` writes).
    """
    from ..transports.zenoh import describe_transport

    cfg = config if isinstance(config, MemberConfig) else MemberConfig.from_dict(config)
    team = build_member_team(cfg.team)
    builder = RecordBuilder(team, cfg.steps)
    log = Journal(Path(cfg.out) / "journal.jsonl")  # type: ignore[arg-type]
    last = log.replay(builder)
    planned = builder.truncate()
    desc = describe_transport(cfg.mode, cfg.timeout, team.max_age, cfg.host, cfg.base_port,
                              None if cfg.endpoints is None else {m: e for m, e in _member_endpoints(cfg).items()},
                              cfg.security.get("auth", "ed25519") if cfg.security else "off")  # fmt: skip
    desc["run"] = cfg.run or log.run
    gaps = [[last, time.time()]] if last is not None else []
    meta = _meta(team, cfg, builder, desc, gaps, {}, saved_by="launcher", stopped_by=why,
                 journal={"torn_lines": log.torn, "bad_entries": log.bad})  # fmt: skip
    meta["recorder"]["restarts"] = 0  # the gap is its death: from its last journal entry to the end
    if planned is not None:
        meta["runtime"]["planned_steps"] = planned
    return builder.result(meta), builder


def _member_endpoints(cfg: MemberConfig) -> dict[int, str]:
    from ..transports.zenoh import member_from_name

    return {m: str(e) for name, e in (cfg.endpoints or {}).items() if (m := member_from_name(str(name))) is not None}


def _unended(builder: RecordBuilder) -> list[int]:
    """Return the members that started (or sent a row) and whose end record has not come."""
    done = builder.ended()
    return [i for i in range(builder.team.N) if (builder.starts[i] or builder.rows[i]) and i not in done]


def _linger(bound: float, seconds: float, unended: list[int]) -> dict[str, Any]:
    """Return ``meta["recorder"]["linger"]``: the bound, the seconds waited, the members given up on."""
    return {"bound": bound, "seconds": seconds, "gave_up_on": [member_name(i) for i in unended]}


def linger_record(
    stopped: bool, lingered: dict[str, Any] | None, builder: RecordBuilder, bound: float
) -> dict[str, Any] | None:
    """Return what ``meta["recorder"]["linger"]`` says, or ``None`` for a recorder that was not stopped.

    Parameters
    ----------
    stopped : bool
        Whether a stop request came (a signal, or the launcher gone).
    lingered : dict or None
        What the listening loop wrote when it ended on the stop request (``bound``, ``seconds`` waited,
        ``gave_up_on``), or ``None`` when it ended for another reason (every member ended, or fell silent).
    builder : RecordBuilder
        The records received so far.
    bound : float
        The longest the recorder listens after a stop request, s.

    Returns
    -------
    dict or None
        ``lingered`` when the loop wrote it; for a stop that came as the loop ended for another reason,
        nothing waited for (``seconds`` 0.0) and the members whose end record never came.  Whenever the
        recorder was stopped the record says what it waited for.
    """
    if lingered is not None or not stopped:
        return lingered
    return _linger(bound, 0.0, _unended(builder))


def run_recorder(config: MemberConfig | Mapping[str, Any]) -> Path:
    """Run the recorder until the fleet has finished (or ``SIGTERM``/``SIGINT``) and save the result.

    Parameters
    ----------
    config : MemberConfig or mapping
        ``role="recorder"``, ``member=RECORDER``; ``out`` is the output directory.

    Returns
    -------
    Path
        The saved result (``<out>/record``; read it with :func:`dmpc.load`).

    Raises
    ------
    ParameterError
        If ``<out>`` already holds a finished run and ``overwrite`` is false, another recorder holds
        ``<out>``, or its journal belongs to another run than ``config.run``.
    """
    cfg = config if isinstance(config, MemberConfig) else MemberConfig.from_dict(config)
    if cfg.role != "recorder" or cfg.member != RECORDER:
        raise ParameterError(
            f"run_recorder needs role='recorder' and member={RECORDER}, got {cfg.role!r}, {cfg.member}"
        )
    team = build_member_team(cfg.team)
    out = Path(cfg.out)  # type: ignore[arg-type]
    record_dir, journal_path, progress = out / "record", out / "journal.jsonl", out / "progress.json"
    lock = lock_directory(out, ".recorder.lock", "another recorder")
    if cfg.overwrite:
        for path in (record_dir, journal_path, out / "run.mcap"):
            if path.is_dir():
                shutil.rmtree(path)
            elif path.exists():
                path.unlink()
    elif record_dir.exists():
        raise ParameterError(f"{out} already holds a finished run; pass overwrite (--overwrite) or another --out")
    builder = RecordBuilder(team, cfg.steps)
    log = Journal(journal_path)
    gaps: list[list[float]] = []
    last = log.replay(builder)
    if log.run is not None and cfg.run is not None and log.run != cfg.run:
        raise ParameterError(f"{journal_path} belongs to run {log.run!r}, not to {cfg.run!r}: use another --out")
    run = cfg.run or log.run
    if last is not None:
        gaps.append([last, time.time()])  # down from its last entry until now
    stop = _Stop(cfg.parent)
    lock_state = threading.Lock()
    log.open()
    transport_box: list[Any] = []
    header = [log.run is not None]

    def write(entry: dict[str, Any]) -> None:
        if not header[0] and transport_box and transport_box[0].run:
            log.write({"run": transport_box[0].run, "t": time.time(), "fleet": cfg.meta.get("label")})
            header[0] = True
        log.write(entry)

    drop = _drop_rules(os.environ.get(DROP_ENV))

    def on_record(sender: int, body: bytes, recv_time: float) -> None:
        text = body.decode("utf-8", errors="replace")
        if drop and sender in drop:
            try:
                doc = json.loads(text)
                k = doc.get("k") if doc.get("kind") == "step" else None
            except (ValueError, AttributeError):
                k = None
            if _dropped(drop, sender, k if isinstance(k, int) else None):
                return
        with lock_state:
            why = builder.add(sender, text, recv_time)
            if why is None:
                write({"t": recv_time, "from": sender, "record": text})
                if transport_box:
                    transport_box[0].step = builder.newest
        if why is not None and transport_box:
            transport_box[0].count_refused(why)

    def on_state(rec: Received) -> None:
        if drop and _dropped(drop, rec.message.agent, rec.message.step - 1):  # x(k + 1) is step k's outcome
            return
        with lock_state:
            builder.add_state(rec.message, rec.recv_time)
            if rec.message.agent != LEADER:
                builder.last_heard[rec.message.agent] = rec.recv_time
            write({"t": rec.recv_time, "sent": rec.send_time, "state": rec.message.to_dict()})

    transport = make_transport(cfg, team, [], on_record=on_record, on_state=on_state, subscribe_all=True, run=run)
    transport_box.append(transport)
    stop.on_stop.append(transport.interrupt)
    transport.step = builder.newest
    others = [m for m in transport.others]
    ready_at: float | None = None
    t_started = time.time()
    linger = cfg.finish_timeout + 1.0
    t_last_progress = 0.0
    stopped_by = None
    lingered: dict[str, Any] | None = None
    try:
        while True:
            hellos = transport.hellos()
            if ready_at is None and all(m in hellos for m in others):
                ready_at = time.time()
            with lock_state:
                have, ended, heard = builder.have(), builder.ended(), dict(builder.last_heard)
                started = sorted(member_name(i) for i in range(team.N) if builder.starts[i])
            heard_here = {i: t for i, t in heard.items() if t >= t_started}
            transport.say(heard=[member_name(m) for m in sorted(hellos) if m in others], ready=ready_at, have=have)
            now = time.time()
            if now - t_last_progress > 0.2:
                t_last_progress = now
                tmp = progress.with_name(progress.name + ".tmp")
                tmp.write_text(json.dumps({"steps": cfg.steps, "t": now, "completed": have, "started": started,
                                           "ended": sorted(member_name(i) for i in ended), "run": transport.run,
                                           "pid": os.getpid(), "stopping": stop.reason}))  # fmt: skip
                os.replace(tmp, progress)
            if stop:
                # Stopped (a signal, or the launcher gone: the members stop too, each noticing it on its own, a
                # step later, say): it keeps listening for the end record of every member that started, at most
                # `linger` after the stop request (a second request cuts that short), so that no end record sent
                # in that time is lost, and the result says which never came.
                with lock_state:  # as of now (an end record may have come since `ended`): what the result will say
                    unended = _unended(builder)
                waited = now - (stop.t_stop if stop.t_stop is not None else now)
                if not unended or waited >= linger or stop.count > 1:
                    lingered = _linger(linger, waited, unended)
                    break
                time.sleep(_PERIOD)
                continue
            silent = {i for i in range(team.N) if now - heard.get(i, 0.0) > linger}
            if len(ended) == team.N or (ended and all(i in ended or i in silent for i in range(team.N))):
                stopped_by = "fleet_done" if len(ended) == team.N else "agents_silent"
                break
            if heard_here and now - max(heard_here.values()) > 3 * linger:
                stopped_by = "agents_silent"
                break  # heard agents since it started, and then none for a while: the fleet is gone
            if not heard_here and now - t_started > cfg.start_timeout + 3 * linger:
                stopped_by = "nothing_heard"
                break  # no agent for longer than any of them waits to start (restarted after the fleet ended?)
            stop.flag.wait(_PERIOD)
        with lock_state:
            have = builder.have()
        for _ in range(3):  # the last word, for the agents' stop handshake
            transport.say(heard=[], ready=ready_at, have=have, done=True)
            time.sleep(_PERIOD)
    finally:
        desc = transport.describe()
        refused = {r: transport.refused[r] for r in REFUSALS if transport.refused[r]}
        transport.close()
        log.close()
    with lock_state:
        lingered = linger_record(bool(stop), lingered, builder, linger)
        planned = builder.truncate()
        meta = _meta(team, cfg, builder, desc, gaps, refused, saved_by="recorder", stopped_by=stop.reason or stopped_by,
                     journal={"torn_lines": log.torn, "bad_entries": log.bad},
                     **({} if lingered is None else {"linger": lingered}))  # fmt: skip
        if planned is not None:
            meta["runtime"]["planned_steps"] = planned
        result = builder.result(meta)
    saved = result.save(record_dir, overwrite=cfg.overwrite)
    if cfg.mcap:
        write_mcap(builder, out / "run.mcap", _mcap_info(meta))
    del lock
    return saved
