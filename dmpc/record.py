"""The loop's per-step record (:class:`StepLog`) and the result it becomes (:func:`team_result`, :func:`run_meta`).

The array engine's record (:mod:`dmpc.engine.record`) produces the same arrays, so both engines end in
the same :class:`~dmpc.results.SimulationResult`; the runtime's recorder assembles its result with the
same two functions.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .agent import Agent, StepRecord
from .controllers.contract import Controller
from .plants.base import stack_vectors
from .renamed import renamed
from .results import SimulationResult, result_class
from .team import Team, initial_states

__all__ = ["StepLog", "run_meta", "team_result"]


class StepLog:
    """Per-step arrays of the local agents, assembled into a :class:`~dmpc.results.SimulationResult`.

    A step an agent spent out of the team (excluded by the non-finite policy,
    in a dropout gap) is recorded as NaN states and inputs, status
    ``"excluded"`` or ``"dropped out"``, and ``alive = False``.

    Each step is stored as one column over the local agents (one (L, n) array
    of states when their sizes agree, one list of statuses, one (L, ...) array
    per controller field and per transport statistic), so a long run of many
    agents holds a few objects per step rather than several per agent-step.
    """

    def __init__(self, team: Team, local: Sequence[int]):
        self.team = team
        self.local = list(local)
        agents = [team.agents[i] for i in self.local]
        gaps = team.dropout
        self._n = [a.controller.n for a in agents]
        self._m = [a.controller.m for a in agents]
        self._p = [a.controller.p for a in agents]
        # the size the local agents share (their columns are (L, size) arrays), None when sizes differ
        self._size_n, self._size_m, self._size_p = (_shared(sizes) for sizes in (self._n, self._m, self._p))
        self.graph_index: list[int] = []
        self.fields: dict[str, tuple[int, ...]] = {}
        for a in agents:
            self.fields.update({k: tuple(v) for k, v in a.controller.record_fields.items()})
        #: Agents excluded by the non-finite policy (their gaps are recorded as "excluded").
        self.excluded_ids: set[int] = set()
        # One entry per sample (x, y, alive: steps + 1) or per step (the rest).
        self._alive: list[list[bool]] = []
        self._x: list[Any] = []
        self._y: list[np.ndarray] = []
        self._u: list[Any] = []
        self._du: list[Any] = []
        self._table: dict[str, list[list[Any]]] = {"status": [], "solve_time": [], "iterations": [], "fallback": []}
        self._extras: list[dict[str, np.ndarray]] = []
        self._stats: list[dict[str, np.ndarray]] = []
        self._refused: list[dict[int, int]] = []  # per step: messages refused, by agent id (most steps: none)
        self._agents = agents
        self._sample(agents, [not (a.id in gaps and gaps[a.id][0] == 0) for a in agents])

    def _column(self, values: list[np.ndarray], size: int | None) -> Any:
        """Return one step's vectors of the local agents: an (L, size) array when they share ``size``, else the list."""
        if size is None or not values:
            return values
        stacked = stack_vectors(values, size)  # float vectors of that size: their bytes joined, one copy (read-only)
        if stacked is not None:
            return stacked
        try:  # one copy of the vectors (those of np.array, in fewer steps)
            return np.concatenate(values).reshape(len(values), size)
        except ValueError:  # not all vectors (scalars, mixed dimensions): numpy's general conversion
            return np.array(values).reshape(len(values), size)

    def _sample(self, agents: Sequence[Agent], alive: Sequence[bool]) -> None:
        """Record the agents' states and outputs (NaN for those out of the team) and who is in the team."""
        self._alive.append([bool(ok) for ok in alive])
        same_n = self._size_n is not None  # one (L, n) array copies the states; a list of them needs its own copies
        self._x.append(self._column([(a.x if same_n else a.x.copy()) if ok else np.full(a.x.shape, np.nan)
                                     for a, ok in zip(agents, alive)], self._size_n))  # fmt: skip
        ys = [a.y if ok else np.full(a.controller.p, np.nan) for a, ok in zip(agents, alive)]
        self._y.append(self._column(ys, self._size_p))

    def add(
        self, k: int, g: int, records: Sequence[StepRecord | None], stats: Sequence[Mapping[str, Any]],
        alive: Sequence[bool], refused: Mapping[int, int] | None = None,
    ) -> None:  # fmt: skip
        """Record step ``k`` (``None`` for an agent out of the team) and who is in the team at ``k + 1``.

        ``stats`` holds the transport's statistics of each local agent (empty dicts without them);
        ``refused`` the messages each agent refused at ``k``, by agent id (absent: none).
        """
        self.graph_index.append(g)
        agents = self._agents
        rows: Sequence[StepRecord] = records  # type: ignore[assignment]
        if any(rec is None for rec in records):
            rows = []
            for agent, rec in zip(agents, records):
                if rec is None:
                    status = "excluded" if agent.id in self.excluded_ids else "dropped out"
                    nan = np.full(agent.controller.m, np.nan)
                    rec = StepRecord(nan, nan, status, float("nan"), 0, False, {})
                rows.append(rec)
        self._u.append(self._column([r.u for r in rows], self._size_m))
        self._du.append(self._column([r.du for r in rows], self._size_m))
        table = self._table
        table["status"].append([r.status for r in rows])
        table["solve_time"].append([r.solve_time for r in rows])
        table["iterations"].append([r.iterations for r in rows])
        table["fallback"].append([r.fallback for r in rows])
        if self.fields:
            self._extras.append(_fill(self.fields, [r.extras for r in rows]))
        if any(stats):
            shapes = {name: _shape(v) for st in stats for name, v in st.items()}
            self._stats.append(_fill(shapes, stats))
        else:
            self._stats.append({})
        self._refused.append(dict(refused) if refused else {})
        self._sample(agents, alive)

    def _refused_counts(self, steps: int, L: int) -> np.ndarray:
        """Return the messages each local agent refused at each step, (steps, L) floats (0 where none)."""
        column = {agent_id: j for j, agent_id in enumerate(self.local)}
        counts = np.zeros((steps, L))
        for k, per in enumerate(self._refused):
            for agent_id, count in per.items():
                counts[k, column[agent_id]] = count
        return counts

    @property
    def steps(self) -> int:
        """Steps recorded."""
        return len(self.graph_index)

    def arrays(self) -> dict[str, Any]:
        """Return the record as arrays over the local agents (first axis: steps or samples)."""
        steps, L = self.steps, len(self.local)
        out: dict[str, Any] = {"graph_index": np.array(self.graph_index, dtype=int)}
        out["y"] = np.stack(self._y) if L else np.zeros((steps + 1, 0, 0))
        homogeneous_n, homogeneous_m = len(set(self._n)) <= 1, len(set(self._m)) <= 1
        out["x"] = _stacked(self._x, steps + 1, L, self._n) if homogeneous_n else None
        out["agent_states"] = None if homogeneous_n else _per_agent_arrays(self._x, self._n)
        out["u"] = _stacked(self._u, steps, L, self._m) if homogeneous_m else None
        out["du"] = _stacked(self._du, steps, L, self._m) if homogeneous_m else None
        out["agent_inputs"] = None if homogeneous_m else _per_agent_arrays(self._u, self._m)
        for attr, dtype in (("status", str), ("solve_time", float), ("iterations", int), ("fallback", bool)):
            out[attr] = np.array(self._table[attr], dtype=dtype).reshape(steps, L)
        extras: dict[str, np.ndarray] = {}
        for name, shape in self.fields.items():
            extras[name] = _steps_of(name, self._extras, steps, L, shape)
        names = {name for per in self._stats for name in per}
        if any(self._refused):  # recorded only when some message was refused
            names.add("refused_messages")
        for name in sorted(names):
            if name == "refused_messages":  # (steps, L): the count of each step, 0 where nothing was refused
                extras[name] = self._refused_counts(steps, L)
                continue
            shape = next(per[name].shape[1:] for per in self._stats if name in per)
            extras[name] = _steps_of(name, self._stats, steps, L, shape)
        alive = np.array(self._alive, dtype=bool).reshape(steps + 1, L)
        if not alive.all():
            extras["alive"] = alive
        out["extras"] = extras
        return out


def _shape(value: Any) -> tuple[int, ...]:
    """``numpy.shape(value)``, without the call for a Python number (a transport's count)."""
    return () if type(value) is int or type(value) is float else np.shape(value)


def _fill(shapes: Mapping[str, tuple[int, ...]], per_agent: Sequence[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """Gather one step's per-agent dicts into ``name -> (L, *shape)`` arrays, NaN where an agent has no value."""
    out = {}
    for name, shape in shapes.items():
        if not shape:  # scalars (a transport's count): one array of the agents' values
            out[name] = np.array([values.get(name, np.nan) for values in per_agent], dtype=float)
            continue
        arr = np.full((len(per_agent), *shape), np.nan)
        for j, values in enumerate(per_agent):
            if name in values:
                arr[j] = values[name]
        out[name] = arr
    return out


def _steps_of(name: str, per_step: Sequence[Mapping[str, np.ndarray]], steps: int, L: int,
              shape: tuple[int, ...]) -> np.ndarray:  # fmt: skip
    """Stack ``per_step[k][name]`` (L, *shape) over the steps into (steps, L, *shape), NaN where a step lacks it."""
    arr = np.full((steps, L, *shape), np.nan)
    for k, per in enumerate(per_step):
        if name in per:
            arr[k] = per[name]
    return arr


def _stacked(columns: Sequence[Any], samples: int, L: int, sizes: Sequence[int]) -> np.ndarray:
    """Stack per-sample (L, size) columns of agents of one size into (samples, L, size)."""
    return np.stack(columns) if columns and L else np.zeros((samples, L, sizes[0] if sizes else 0))


def _shared(sizes: Sequence[int]) -> int | None:
    """Return the size every entry of ``sizes`` has, or ``None`` when they differ (or there are none)."""
    return sizes[0] if sizes and len(set(sizes)) == 1 else None


def _per_agent_arrays(columns: Sequence[Any], sizes: Sequence[int]) -> tuple[np.ndarray, ...]:
    """Split per-sample lists over agents of several sizes into one (samples, size_j) array per agent."""
    return tuple(np.array([col[j] for col in columns]).reshape(len(columns), s) for j, s in enumerate(sizes))


def _kind(ctrls: Sequence[Controller]) -> str:
    kinds = {c.kind for c in ctrls}
    return kinds.pop() if len(kinds) == 1 else "mixed"


def _describe(ctrls: Sequence[Controller]) -> Any:
    if len({id(c) for c in ctrls}) == 1:
        return ctrls[0].describe()
    return [c.describe() for c in ctrls]


def team_result(team: Team, arrays: Mapping[str, Any], meta: dict[str, Any], leader_traj: np.ndarray | None,
                ) -> SimulationResult:  # fmt: skip
    """Build the result of the team's kind from recorded arrays (the simulator's and the runtime's)."""
    ctrls = [a.controller for a in team.agents]
    steps = arrays["graph_index"].shape[0]
    t = np.arange(steps + 1) * team.dt
    extras = dict(arrays["extras"])
    if team.agents[0].offsets is not None:
        extras["offsets"] = np.array(team.agents[0].offsets)
    if leader_traj is not None and leader_traj.shape[1] != ctrls[0].p:
        extras["leader_output"] = np.array([ctrls[0].output(v) for v in leader_traj])
    kind = _kind(ctrls)
    return result_class(kind)(kind=kind, t=t, y=arrays["y"], u=arrays["u"], du=arrays["du"], status=arrays["status"],
               solve_time=arrays["solve_time"], iterations=arrays["iterations"], fallback=arrays["fallback"],
               graph_index=arrays["graph_index"], T=team.dt, x=arrays["x"], leader=leader_traj, meta=meta,
               extras=extras, agent_states=arrays["agent_states"], agent_inputs=arrays["agent_inputs"])  # fmt: skip


def run_meta(team: Team, **options: Any) -> dict[str, Any]:
    """Return the metadata every team run records: the controllers, topology, initial states and options."""
    ctrls = [a.controller for a in team.agents]
    x0 = initial_states(team)  # the agents' states now (a run passes x0= from before its first step)
    first = ctrls[0]
    names = {"y": list(getattr(first, "output_names", ()))}
    units = {"y": list(getattr(first, "output_units", ()))}
    if len({c.n for c in ctrls}) == 1:
        names["x"] = list(getattr(first, "state_names", ()))
        units["x"] = list(getattr(first, "state_units", ()))
    if len({c.m for c in ctrls}) == 1:
        names["u"] = list(getattr(first, "input_names", ()))
        units["u"] = list(getattr(first, "input_units", ()))
    return {
        "controller": _describe(ctrls),
        "kind": _kind(ctrls),
        "names": names,
        "units": units,
        "topology": team.topology.describe(),
        "N": team.N,
        "T": team.dt,
        "periods": [a.period for a in team.agents],
        "pinning": team.pinning if team.leader is not None else None,
        "leader_preview": team.leader_preview,
        "weighted": team.weighted,
        "max_age": team.max_age,
        "plant": team.plant.describe() if team.plant is not None else None,
        "x0": x0,
        **options,
    }


#: ``Recorder`` is the former name of :class:`StepLog` ("recorder" names the fleet member that writes a result).
__getattr__ = renamed(__name__, {"Recorder": ("dmpc.record.StepLog", StepLog)})
