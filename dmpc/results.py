"""One result type for every team run, one loader for every kind.

Every run of the loop (:func:`dmpc.simulate`, :func:`dmpc.runtime.run_fleet`)
and the fixed-time continuous engine return a :class:`SimulationResult`, or a
subclass registered for its ``kind`` that adds kind-specific measures and
figures (never data: kind-specific arrays live in :attr:`SimulationResult.extras`).
:func:`load` reads back every kind with its class and every array.

The fields, for a run of ``steps`` steps of ``N`` agents (``K = steps + 1`` samples):

=================  =====================  ==========================================
field              shape                  meaning
=================  =====================  ==========================================
``t``              (K,)                   sample times, seconds
``y``              (K, N, p)              shared outputs (what the team agrees on)
``x``              (K, N, n)              states (``None`` when the agents' ``n`` differ:
                                          use :meth:`states`)
``u``, ``du``      (steps, N, m)          inputs and their increments (``None`` when
                                          the ``m`` differ: :meth:`inputs`)
``status``         (steps, N) str         solver status per agent and step
``solve_time``     (steps, N)             wall seconds of each solver call
``iterations``     (steps, N) int         solver iterations
``fallback``       (steps, N) bool        the fallback plan was applied
``graph_index``    (steps,) int           active communication graph
``leader``         (K, d)                 leader trajectory (leader-follower runs)
``extras``         dict of arrays         kind-specific data (observer estimates,
                                          avoidance slack, message ages, ...)
``meta``           dict                   every parameter of the run
=================  =====================  ==========================================
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from . import io, metrics
from .errors import ParameterError, ParameterTypeError

# The summary tables of many runs: their home is dmpc.summary_tables (re-exported here).
from .summary_tables import SUMMARY_KINDS, SummaryTable, format_summary, summary_kind, summary_tables
from .validation import choice, positive_float

__all__ = [
    "SUMMARY_KINDS",
    "SimulationResult",
    "SummaryTable",
    "format_summary",
    "load",
    "register_result",
    "result_class",
    "summary_kind",
    "summary_tables",
]


_RESULTS: dict[str, type[SimulationResult]] = {}
R = TypeVar("R", bound="type[SimulationResult]")

#: Array fields saved for every result (``None`` ones are skipped).
_FIELDS = ("t", "y", "x", "u", "du", "status", "solve_time", "iterations", "fallback", "graph_index", "leader")


def _components(value: object, n: int) -> np.ndarray:
    """Validate state component indices: an int or a non-empty sequence of ints in ``0..n-1``."""
    items = value.tolist() if isinstance(value, np.ndarray) else value
    items = [items] if isinstance(items, (int, np.integer)) else items
    if isinstance(items, (str, bytes)) or not isinstance(items, (list, tuple)) or not items or not all(
            isinstance(i, (int, np.integer)) and not isinstance(i, bool) for i in items):  # fmt: skip
        raise ParameterTypeError(f"components must be an int or a non-empty sequence of ints, got {value!r}")
    idx = np.array([int(i) for i in items], dtype=object)
    if any(i < 0 or i >= n for i in idx):
        raise ParameterError(f"components must index the {n} state components (0..{n - 1}), got {value!r}")
    return idx.astype(int)


def register_result(kind: str) -> Callable[[R], R]:
    """Class decorator: ``kind`` results are built (and loaded) as the decorated class."""

    def decorator(cls: R) -> R:
        _RESULTS[kind] = cls
        return cls

    return decorator


#: Modules that register result kinds, imported by :func:`result_class` on demand.
_KIND_MODULES = {"unicycle-nmpc": "dmpc.controllers.nmpc.result", "fixed-time": "dmpc.fixedtime.result"}


def result_class(kind: str) -> type[SimulationResult]:
    """Return the result class registered for ``kind`` (:class:`SimulationResult` for other kinds)."""
    if kind not in _RESULTS and kind in _KIND_MODULES:
        importlib.import_module(_KIND_MODULES[kind])
    return _RESULTS.get(kind, SimulationResult)


@dataclass(repr=False, eq=False)
class SimulationResult:
    """Closed-loop trajectories and solver record of one team run (see the module docstring)."""

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray | None
    du: np.ndarray | None
    status: np.ndarray
    solve_time: np.ndarray
    iterations: np.ndarray
    fallback: np.ndarray
    graph_index: np.ndarray
    T: float
    x: np.ndarray | None = None
    leader: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    agent_states: tuple[np.ndarray, ...] | None = None
    agent_inputs: tuple[np.ndarray, ...] | None = None
    #: Result kind: the controller family of the team (``"mixed"`` for several kinds), or the engine.
    kind: str = "team"

    # ------------------------------------------------------------------ shapes
    @property
    def steps(self) -> int:
        """Number of steps simulated."""
        return self.t.shape[0] - 1

    @property
    def N(self) -> int:
        """Number of agents."""
        return self.y.shape[1]

    def states(self, i: int) -> np.ndarray:
        """States of agent ``i``, shape (K, n_i) (any team, also heterogeneous ones)."""
        self._check_agent(i)
        return self.x[:, i] if self.x is not None else self.agent_states[i]  # type: ignore[index]

    def inputs(self, i: int) -> np.ndarray:
        """Return inputs of agent ``i``, shape (steps, m_i)."""
        self._check_agent(i)
        return self.u[:, i] if self.u is not None else self.agent_inputs[i]  # type: ignore[index]

    def _check_agent(self, i: int) -> None:
        if not (isinstance(i, (int, np.integer)) and 0 <= i < self.N):
            raise ParameterError(f"agent index must be an int in 0..{self.N - 1}, got {i!r}")

    @property
    def alive(self) -> np.ndarray:
        """Which agents were in the team at each sample (K, N) bool (``extras["alive"]``; all when absent)."""
        a = self.extras.get("alive")
        return np.ones(self.y.shape[:2], dtype=bool) if a is None else np.asarray(a, dtype=bool)

    @property
    def excluded(self) -> list[int]:
        """Agents that were not in the team at the last sample (excluded, dropped out or crashed)."""
        return [int(i) for i in np.flatnonzero(~self.alive[-1])]

    @property
    def offsets(self) -> np.ndarray | None:
        """Formation offsets (N, p) on the shared output, or ``None``."""
        return self.extras.get("offsets")

    @property
    def leader_output(self) -> np.ndarray | None:
        """The leader's shared output (K, p) (its trajectory when it was given in output space)."""
        if self.leader is None:
            return None
        return self.extras.get("leader_output", self.leader)

    def _select(self, components: object) -> np.ndarray:
        """Return the signal the measures use: outputs minus formation offsets, or the chosen state components."""
        if components is None:
            return self.y if self.offsets is None else self.y - self.offsets[None]
        if self.x is None:
            raise ParameterError("components= indexes the states of a homogeneous team; this team's n differ")
        return self.x[:, :, _components(components, self.x.shape[2])]

    # ------------------------------------------------------------------ consensus measures
    def spread(self, components: object = None) -> np.ndarray:
        """``max_ij ||y_i - y_j||`` per sample (K,) (outputs minus offsets), or over state ``components``."""
        return metrics.spread(self._select(components), self.alive)

    def disagreement(self, components: object = None) -> np.ndarray:
        """``max_i ||y_i - mean||`` per sample (K,), over the agents in the team."""
        return metrics.disagreement(self._select(components), self.alive)

    def tracking_error(self, components: object = None) -> np.ndarray:
        """``max_i ||y_i - delta_i - y_0||`` per sample (K,) for leader-follower runs (the formation error)."""
        if self.leader is None:
            raise ParameterError("tracking_error needs a leader-follower run (leader=...)")
        if components is None:
            return metrics.tracking_error(self._select(None), self.leader_output, self.alive)
        idx = _components(components, self.x.shape[2] if self.x is not None else 0)
        if self.leader.shape[1] != (self.x.shape[2] if self.x is not None else -1):
            raise ParameterError("components= needs a leader given in state space; use the outputs (no components)")
        return metrics.tracking_error(self._select(components), self.leader[:, idx], self.alive)

    def settling_time(self, tol: float, measure: str | None = None, components: object = None) -> float:
        """Return the first time after which the measure stays ``<= tol`` (``inf`` if never; see :mod:`dmpc.metrics`).

        Parameters
        ----------
        tol : float
            Absolute tolerance, in the units of the outputs.
        measure : {"spread", "disagreement", "tracking"}, optional
            Default: ``"tracking"`` with a leader, ``"spread"`` otherwise.
        components : int or sequence of int, optional
            State components to measure instead of the outputs (homogeneous teams).
        """
        if measure is None:
            measure = "tracking" if self.leader is not None else "spread"
        signals = {"spread": self.spread, "disagreement": self.disagreement, "tracking": self.tracking_error}
        choice("measure", measure, sorted(signals))
        return metrics.settling_time(self.t, signals[measure](components), tol)

    def consensus_time(self, tol: float, components: object = None, measure: str = "spread") -> float:
        """Return the settling time of the consensus measure (SPEC API): :meth:`settling_time` of the spread."""
        return self.settling_time(tol, measure, components)

    def min_distance(self) -> np.ndarray:
        """Smallest distance between two agents' outputs per sample (K,) (``inf`` for one agent)."""
        return metrics.min_distance(self.y, self.alive)

    # ------------------------------------------------------------------ effort and constraints
    def _input_arrays(self) -> list[np.ndarray]:
        return [self.u] if self.u is not None else list(self.agent_inputs or ())

    def _acting(self) -> np.ndarray:
        """Return (steps, N): the agent was in the team over the step (its input was applied)."""
        a = self.alive
        return a[:-1] & a[1:]

    def input_energy(self, per_agent: bool = False) -> float | np.ndarray:
        """Return ``T sum_k ||u_i(k)||^2`` over the steps each agent was in the team, summed unless ``per_agent``."""
        acting = self._acting()
        if self.u is not None:
            e = self.T * np.sum(np.where(acting[:, :, None], self.u, 0.0) ** 2, axis=(0, 2))
        else:
            e = np.array([self.T * np.sum(np.where(acting[:, i, None], u, 0.0) ** 2)
                          for i, u in enumerate(self._input_arrays())])  # fmt: skip
        return e if per_agent else float(e.sum())

    def peak_input(self) -> float:
        """Return ``max |u|`` over agents, steps and components."""
        acting = self._acting()
        if self.u is not None:
            arrays = [np.where(acting[:, :, None], self.u, 0.0)]
        else:
            arrays = [np.where(acting[:, i, None], u, 0.0) for i, u in enumerate(self._input_arrays())]
        arrays = [a for a in arrays if a.size]
        return float(max(np.max(np.abs(a)) for a in arrays)) if arrays else 0.0

    def constraint_violations(self) -> dict[str, float]:
        """Return the largest violation of the controllers' u, du and x boxes (0 when satisfied).

        The bounds are read from ``meta["controller"]`` (per agent when the
        agents have their own); state bounds are checked on ``x(1..steps)``.
        """
        ctrl = self.meta.get("controller", {})
        specs = ctrl if isinstance(ctrl, list) else [ctrl] * self.N
        out = {"u": 0.0, "du": 0.0, "x": 0.0}
        for i, spec in enumerate(specs):
            if not isinstance(spec, Mapping):
                continue
            series = {"u_bounds": self.inputs(i), "x_bounds": self.states(i)[1:]}
            series["du_bounds"] = self.du[:, i] if self.du is not None else np.diff(series["u_bounds"], axis=0)
            for key, arr in series.items():
                box = spec.get(key)
                if box is None:
                    continue
                lo, hi = (np.asarray(b, dtype=float) for b in box)
                with np.errstate(invalid="ignore"):
                    viol = np.maximum(np.maximum(lo - arr, arr - hi), 0.0)
                viol = viol[np.isfinite(arr)]  # the samples an agent spent out of the team are NaN: not violations
                name = key.split("_")[0]
                out[name] = max(out[name], float(viol.max()) if viol.size else 0.0)
        return out

    def solver_failures(self) -> int:
        """Return the number of (step, agent) solves whose plan was replaced by the fallback."""
        return int(np.sum(self.fallback))

    def summary_kind(self) -> str:
        """Return the summary table this run belongs to (a key of :data:`~dmpc.summary_tables.SUMMARY_KINDS`).

        Returns
        -------
        str
            ``"fixed-time"`` / ``"fixed-time tracking"`` (one robot, no observer) for the fixed-time kind;
            ``"formation NMPC"``, ``"single-robot tracking"`` or ``"NMPC team"`` for NMPC unicycles;
            ``"leader tracking"`` or ``"linear consensus"`` for the other teams.
        """
        lead = getattr(self, "leader", None) is not None
        N = int(self.y.shape[1])
        if self.kind == "fixed-time":
            tracking = N == 1 or str((self.meta or {}).get("protocol", "")).endswith("tracking")
            return "fixed-time tracking" if tracking else "fixed-time"
        if self.kind == "unicycle-nmpc":
            if not lead:
                return "NMPC team"
            return "single-robot tracking" if N == 1 else "formation NMPC"
        return "leader tracking" if lead else "linear consensus"

    def fallback_share(self) -> float:
        """Fallbacks over decisions (steps where an agent in the team decided), in ``[0, 1]``."""
        decided = self._acting() & ~np.isin(self.status, ("held", "excluded", "dropped out", "lost"))
        return float(self.fallback[decided].sum() / decided.sum()) if decided.any() else 0.0

    def default_tol(self) -> float:
        """Return the run's tolerance: ``meta["tol"]``, else 1% of the initial value of its settling measure."""
        if self.meta.get("tol"):
            return float(self.meta["tol"])
        comps = self.meta.get("consensus_components")
        signal = self.tracking_error(comps) if self.leader is not None else self.spread(comps)
        return 0.01 * max(float(signal[0]), 1e-12)

    def summary(self, tol: float | None = None, components: object = None) -> dict[str, Any]:
        """Return one table row: settling time, energy, peak input, solver statistics.

        ``tol`` defaults to :meth:`default_tol`; ``components`` to ``meta["consensus_components"]``.
        """
        if components is None:
            components = self.meta.get("consensus_components")
        tol = self.default_tol() if tol is None else positive_float("tol", tol)
        solve = self.solve_time[np.isfinite(self.solve_time)]
        return {
            "label": self.meta.get("label", ""),
            "tol": tol,
            "settling_time_s": self.settling_time(tol, None, components),
            "input_energy": self.input_energy(),
            "peak_abs_u": self.peak_input(),
            "median_solve_us": float(np.median(solve) * 1e6) if solve.size else 0.0,
            "fallbacks": self.solver_failures(),
            "max_violation": max(self.constraint_violations().values(), default=0.0),
            **self.health(),
        }

    def health(self) -> dict[str, Any]:
        """Summary columns that say when the numbers need care: excluded agents, a large fallback share.

        Empty when every agent stayed in the team and fallbacks stayed under
        ``meta["fallback_warning"]`` (10% by default).
        """
        out: dict[str, Any] = {}
        if self.excluded:
            out["excluded_agents"] = " ".join(str(i) for i in self.excluded)
        share = self.fallback_share()
        if share > float(self.meta.get("fallback_warning") or 0.1):
            out["fallback_share"] = share
            out["note"] = f"{share:.0%} of the decisions fell back: the run mostly applied shifted plans"
        return out

    # ------------------------------------------------------------------ communication statistics
    def age_histogram(self) -> dict[int | str, int]:
        """Count the neighbour states used by age in steps (``"none"``: nothing had arrived; needs message ages)."""
        if "age_steps" not in self.extras:
            raise ParameterError("age_histogram needs message ages (extras['age_steps']), recorded by the runtime")
        ages = self.extras["age_steps"]
        ages = ages[~np.isnan(ages)]
        values, counts = np.unique(ages[np.isfinite(ages)], return_counts=True)
        out: dict[int | str, int] = {int(a): int(c) for a, c in zip(values, counts)}
        if np.isinf(ages).any():
            out["none"] = int(np.isinf(ages).sum())
        return out

    def latency_summary(self, agent: int | None = None) -> dict[str, float]:
        """Median and 95th percentile (ms) of step, wait, solve and transit times (runtime runs).

        Parameters
        ----------
        agent : int, optional
            Only this agent's steps (and the states it received); all agents by default.
        """
        sel = slice(None) if agent is None else agent
        out = {}
        series = [("solve", self.solve_time)] + [(k, self.extras[f"{k}_time"]) for k in ("step", "wait")
                                                  if f"{k}_time" in self.extras]  # fmt: skip
        if "transit" in self.extras:
            series.append(("transit", self.extras["transit"]))
        for name, arr in series:
            vals = arr[:, sel]
            vals = vals[np.isfinite(vals)]
            out[f"{name}_median_ms"] = float(np.median(vals) * 1e3) if vals.size else float("nan")
            out[f"{name}_p95_ms"] = float(np.percentile(vals, 95) * 1e3) if vals.size else float("nan")
        return out

    # ------------------------------------------------------------------ persistence
    def names(self, what: str) -> list[str]:
        """Component names of ``"x"``, ``"y"`` or ``"u"`` (from the controllers, in ``meta["names"]``)."""
        sizes = {"x": self.x.shape[2] if self.x is not None else 0, "y": self.y.shape[2],
                 "u": self.u.shape[2] if self.u is not None else 0}  # fmt: skip
        names = (self.meta.get("names") or {}).get(what)
        if names is not None and len(names) == sizes[what]:
            return [str(n) for n in names]
        return [f"{what}_{i + 1}" for i in range(sizes[what])]

    def arrays(self) -> dict[str, tuple[np.ndarray, io.Labels]]:
        """Every array of the result with its table labels, by file name (what :meth:`save` writes)."""
        K, N = self.t.shape[0], self.N
        samples, starts, agents = ("t", self.t), ("t", self.t[:-1]), ("agent", np.arange(N))

        def lab(array: np.ndarray, columns: list[str] | None = None, name: str = "") -> tuple[np.ndarray, io.Labels]:
            a = np.asarray(array)
            axes: tuple[tuple[str, np.ndarray], ...]
            if a.ndim >= 2 and a.shape[1] == N and a.shape[0] in (K, K - 1):
                axes = (samples if a.shape[0] == K else starts, agents)
            elif a.ndim >= 1 and a.shape[0] in (K, K - 1):
                axes = (samples if a.shape[0] == K else starts,)
            elif a.ndim >= 1 and a.shape[0] == N:
                axes = (agents,)
            else:
                axes = (("row", np.arange(a.shape[0])),) if a.ndim else ()
            ncomp = int(np.prod(a.shape[len(axes) :], dtype=int))
            cols = (
                columns
                if columns is not None and len(columns) == ncomp
                else ([name] if ncomp == 1 else [f"{name}_{i + 1}" for i in range(ncomp)])
            )
            return a, io.Labels(axes, tuple(cols))

        out: dict[str, tuple[np.ndarray, io.Labels]] = {"t": (self.t, io.Labels((("k", np.arange(K)),), ("t",)))}
        out["y"] = lab(self.y, self.names("y"), "y")
        if self.x is not None:
            out["x"] = lab(self.x, self.names("x"), "x")
        if self.u is not None:
            out["u"] = lab(self.u, self.names("u"), "u")
            out["du"] = lab(self.du, [f"d{n}" for n in self.names("u")], "du")
        for name in ("status", "solve_time", "iterations", "fallback", "graph_index"):
            out[name] = lab(getattr(self, name), None, name)
        if self.leader is not None:
            d = self.leader.shape[1]
            names = self.names("y") if d == self.y.shape[2] else self.names("x") if self.x is not None else []
            out["leader"] = lab(self.leader, [f"leader_{n}" for n in names] if len(names) == d else None, "leader")
        for i, a in enumerate(self.agent_states or ()):
            out[f"x.{i}"] = lab(a, None, "x")
        for i, a in enumerate(self.agent_inputs or ()):
            out[f"u.{i}"] = lab(a, None, "u")
        for k, v in self.extras.items():
            out[f"extras.{k}"] = lab(v, None, k)
        return out

    def save(self, path: str | Path, fmt: str = "csv", overwrite: bool = False) -> Path:
        """Write every array as a labelled table (CSV, or Parquet with ``fmt="parquet"``) and ``meta.json``.

        Parameters
        ----------
        path : str or Path
            Result directory (written atomically, see :mod:`dmpc.io`).
        fmt : {"csv", "parquet"}
            Table format.
        overwrite : bool
            Replace an existing result at ``path`` (refused by default).

        Returns
        -------
        Path
            The directory written; :func:`dmpc.load` reads it back.
        """
        return io.save_arrays(path, self.arrays(), kind=self.kind, meta={**self.meta, "T": self.T},
                              seed=self.meta.get("seed"), fmt=fmt, overwrite=overwrite)  # fmt: skip

    def plot(self, **kwargs: Any) -> Any:
        """Draw the thesis-style figure (outputs and inputs per agent over time); see :func:`dmpc.plotting.plot_run`."""
        from .plotting import plot_run

        return plot_run(self, **kwargs)

    def __repr__(self) -> str:
        n = "mixed" if self.x is None else self.x.shape[2]
        lead = ", leader" if self.leader is not None else ""
        label = self.meta.get("label")
        return (f"{type(self).__name__}(kind={self.kind!r}, steps={self.steps}, N={self.N}, n={n}, "
                f"p={self.y.shape[2]}, T={self.T:g}{lead}{f', label={label!r}' if label else ''})")  # fmt: skip


def load(path: str | Path) -> SimulationResult:
    """Read a result written by :meth:`SimulationResult.save`, as the class of its kind.

    Parameters
    ----------
    path : str or Path
        Directory written by ``save``.

    Returns
    -------
    SimulationResult
        Of the subclass registered for the saved ``kind``, with every array and the metadata.

    Raises
    ------
    ResultFileError
        The directory is missing, incomplete or altered (see :func:`dmpc.io.load_arrays`).
    """
    arrays, doc = io.load_arrays(path)
    meta_file = Path(path) / "meta.json"
    kind = doc.get("kind")
    if not isinstance(kind, str):
        raise io.ResultFileError(f"{meta_file} names no result kind")
    required = ("t", "y", "status", "solve_time", "iterations", "fallback", "graph_index")
    missing = [f for f in required if f not in arrays]
    if missing:
        raise io.ResultFileError(f"{path}: the result has no {', '.join(missing)} table(s)")
    cls = result_class(kind)
    T = io.require_positive(doc, "T", meta_file)
    meta = _renamed_keys(dict(doc["meta"]))
    meta.pop("T")
    fields: dict[str, Any] = {name: arrays.pop(name, None) for name in _FIELDS}
    try:
        states = sorted((int(k[2:]), v) for k, v in arrays.items() if k.startswith("x."))
        inputs = sorted((int(k[2:]), v) for k, v in arrays.items() if k.startswith("u."))
    except ValueError:
        raise io.ResultFileError(f"{meta_file}: a per-agent table is not named x.<agent> or u.<agent>") from None
    extras = {k[len("extras.") :]: v for k, v in arrays.items() if k.startswith("extras.")}
    agent_states = tuple(v for _, v in states) or None
    agent_inputs = tuple(v for _, v in inputs) or None
    _check_fit(fields, agent_states, agent_inputs, Path(path))
    return cls(**fields, T=T, meta=meta, extras=extras, kind=kind, agent_states=agent_states,
               agent_inputs=agent_inputs)  # fmt: skip


def _renamed_keys(meta: dict[str, Any]) -> dict[str, Any]:
    """Metadata saved under names since renamed, readable under the new names too (the old ones are kept).

    ``meta["strategy"]["fleet"]`` (the controller's team step of the Batched strategy, before dmpc kept
    "fleet" for the runtime's processes) is also ``meta["strategy"]["team_step"]``.
    """
    strategy = meta.get("strategy")
    if isinstance(strategy, dict) and "fleet" in strategy and "team_step" not in strategy:
        meta["strategy"] = {**strategy, "team_step": strategy["fleet"]}
    return meta


def _check_fit(fields: Mapping[str, Any], states: Sequence[np.ndarray] | None, inputs: Sequence[np.ndarray] | None,
               path: Path) -> None:  # fmt: skip
    """Refuse loaded tables that do not fit together as one run (K samples, N agents): a consistent tampering."""
    t, y = fields["t"], fields["y"]
    problems = []
    if t.ndim != 1 or t.shape[0] < 1 or y.ndim != 3 or y.shape[0] != t.shape[0]:
        problems.append(f"t {t.shape} and y {y.shape} are not (K,) and (K, N, p)")
    else:
        K, N = y.shape[:2]
        want = {"status": (K - 1, N), "solve_time": (K - 1, N), "iterations": (K - 1, N), "fallback": (K - 1, N),
                "graph_index": (K - 1,)}  # fmt: skip
        problems += [f"{k} {fields[k].shape} is not {w}" for k, w in want.items() if fields[k].shape != w]
        for name, lead in (("x", (K, N)), ("u", (K - 1, N)), ("du", (K - 1, N)), ("leader", (K,))):
            arr = fields.get(name)
            if arr is not None and (arr.ndim != len(lead) + 1 or arr.shape[: len(lead)] != lead):
                problems.append(f"{name} {arr.shape} does not start with {lead}")
        for name, per, rows in (("x", states, K), ("u", inputs, K - 1)):
            if per is not None and (len(per) != N or any(a.ndim != 2 or a.shape[0] != rows for a in per)):
                problems.append(f"the per-agent {name} tables are not {N} tables of {rows} rows")
    if problems:
        raise io.ResultFileError(f"{path}: the tables do not fit together as one run: {'; '.join(problems)}")
