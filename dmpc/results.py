"""The record of a closed-loop DMPC run and the measures computed from it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from . import io, metrics
from .errors import ParameterError

_ARRAYS = ("x", "u", "du", "graph_index", "solve_time", "status", "iterations", "fallback")


@dataclass
class SimulationResult:
    """Closed-loop trajectories and solver statistics of one run.

    Attributes
    ----------
    x : numpy.ndarray, shape (steps+1, N, n)
        States ``x_i(k)``.
    u : numpy.ndarray, shape (steps, N, m)
        Applied inputs.
    du : numpy.ndarray, shape (steps, N, m)
        Input increments ``u(k) - u(k-1)``.
    graph_index : numpy.ndarray of int, shape (steps,)
        Index of the active graph at each step.
    solve_time : numpy.ndarray, shape (steps, N)
        Seconds inside the solver per agent and step.
    status : numpy.ndarray of str, shape (steps, N)
        Solver status per agent and step.
    iterations : numpy.ndarray of int, shape (steps, N)
    fallback : numpy.ndarray of bool, shape (steps, N)
        Whether the fallback input was applied.
    T : float
        Sampling period in seconds.
    leader : numpy.ndarray, shape (steps+1, n), optional
        Leader states for leader-follower runs.
    meta : dict
        Every parameter of the run (controller, topology, x0, solver, seed...).
    """

    x: np.ndarray
    u: np.ndarray
    du: np.ndarray
    graph_index: np.ndarray
    solve_time: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    fallback: np.ndarray
    T: float
    leader: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    #: ``kind`` written to ``meta.json``; subclasses with their own loader override it.
    _KIND: ClassVar[str] = "SimulationResult"
    #: Names of the extra per-run arrays a subclass adds; saved beside the common ones.
    _EXTRA_ARRAYS: ClassVar[tuple[str, ...]] = ()

    # ------------------------------------------------------------------ shape helpers
    @property
    def steps(self) -> int:
        """Number of steps simulated."""
        return self.u.shape[0]

    @property
    def t(self) -> np.ndarray:
        """Sample times ``k T`` (steps+1,)."""
        return np.arange(self.steps + 1) * self.T

    def _select(self, components: object) -> np.ndarray:
        if components is None:
            return self.x
        idx = np.atleast_1d(np.asarray(components, dtype=int))
        if idx.size == 0 or idx.min() < 0 or idx.max() >= self.x.shape[2]:
            raise ParameterError(f"components must index the {self.x.shape[2]} state components, got {components!r}")
        return self.x[:, :, idx]

    # ------------------------------------------------------------------ consensus measures
    def spread(self, components: object = None) -> np.ndarray:
        """``max_ij ||x_i - x_j||`` per step (steps+1,), over the chosen state ``components``."""
        return metrics.spread(self._select(components))

    def disagreement(self, components: object = None) -> np.ndarray:
        """``max_i ||x_i - mean||`` per step (steps+1,)."""
        return metrics.disagreement(self._select(components))

    def tracking_error(self, components: object = None) -> np.ndarray:
        """``max_i ||x_i - x_0||`` per step for leader-follower runs."""
        if self.leader is None:
            raise ParameterError("tracking_error needs a leader-follower run (leader=...)")
        idx = slice(None) if components is None else np.atleast_1d(components)
        return metrics.tracking_error(self._select(components), self.leader[:, idx])

    def consensus_time(self, tol: float, components: object = None, measure: str = "spread") -> float:
        """Return the first time after which the measure stays ``<= tol`` (``inf`` if never).

        Parameters
        ----------
        tol : float
            Absolute tolerance, in the units of the state.
        components : int or sequence of int, optional
            State components considered (e.g. ``[0]`` for positions of a 1-D
            double integrator); all by default.
        measure : {"spread", "disagreement", "tracking"}
            Which measure must settle; ``"tracking"`` uses the leader.
        """
        if tol <= 0 or not np.isfinite(tol):
            raise ParameterError(f"tol must be positive and finite, got {tol}")
        signals = {"spread": self.spread, "disagreement": self.disagreement, "tracking": self.tracking_error}
        if measure not in signals:
            raise ParameterError(f"measure must be one of {sorted(signals)}, got {measure!r}")
        k = metrics.settling_index(signals[measure](components), tol)
        return float("inf") if k is None else k * self.T

    # ------------------------------------------------------------------ effort and constraints
    def input_energy(self, per_agent: bool = False) -> float | np.ndarray:
        """Return ``T sum_k ||u_i(k)||^2``, summed over agents unless ``per_agent``."""
        e = self.T * np.sum(self.u**2, axis=(0, 2))
        return e if per_agent else float(e.sum())

    def peak_input(self) -> float:
        """Return ``max |u|`` over agents, steps and components."""
        return float(np.max(np.abs(self.u))) if self.u.size else 0.0

    def constraint_violations(self) -> dict[str, float]:
        """Return the largest violation of the controller's u, du and x boxes (0 when satisfied).

        The bounds are read from ``meta["controller"]``; state bounds are
        checked on the realised states ``x(1..steps)``.
        """
        ctrl = self.meta.get("controller", {})
        ctrl = ctrl[0] if isinstance(ctrl, list) else ctrl
        out: dict[str, float] = {}
        for key, arr in (("u_bounds", self.u), ("du_bounds", self.du), ("x_bounds", self.x[1:])):
            box = ctrl.get(key)
            if box is None:
                out[key.split("_")[0]] = 0.0
                continue
            lo, hi = (np.asarray(b, dtype=float) for b in box)
            viol = np.maximum(np.maximum(lo - arr, arr - hi), 0.0)
            out[key.split("_")[0]] = float(viol.max()) if viol.size else 0.0
        return out

    def solver_failures(self) -> int:
        """Return the number of (step, agent) solves whose plan was replaced by the fallback."""
        return int(np.sum(self.fallback))

    def summary(self, tol: float | None = None, components: object = None) -> dict[str, Any]:
        """Return one table row: consensus time, energy, peak input, solver statistics.

        ``tol`` defaults to ``meta["tol"]`` or 1% of the initial spread.
        """
        if tol is None:
            tol = self.meta.get("tol") or 0.01 * max(float(self.spread(components)[0]), 1e-12)
        measure = "tracking" if self.leader is not None else "spread"
        return {
            "label": self.meta.get("label", ""),
            "tol": float(tol),
            "consensus_time_s": self.consensus_time(tol, components, measure),
            "input_energy": self.input_energy(),
            "peak_abs_u": self.peak_input(),
            "median_solve_us": float(np.median(self.solve_time) * 1e6) if self.solve_time.size else 0.0,
            "fallbacks": self.solver_failures(),
            "max_violation": max(self.constraint_violations().values(), default=0.0),
        }

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | Path, fmt: str = "csv") -> Path:
        """Write arrays (CSV, or Parquet with ``fmt="parquet"``) and ``meta.json`` to directory ``path``."""
        arrays = {name: getattr(self, name) for name in (*_ARRAYS, *self._EXTRA_ARRAYS)}
        if self.leader is not None:
            arrays["leader"] = self.leader
        meta = {**self.meta, "T": self.T}
        return io.save_arrays(path, arrays, kind=self._KIND, meta=meta, seed=self.meta.get("seed"), fmt=fmt)

    def plot(self, **kwargs: Any) -> Any:
        """Draw the thesis-style figure (states and inputs per agent over time); see :func:`dmpc.plotting.plot_run`."""
        from .plotting import plot_run

        return plot_run(self, **kwargs)


def load(path: str | Path) -> SimulationResult:
    """Read a result written by :meth:`SimulationResult.save`.

    Raises
    ------
    ParameterError
        If the directory holds another kind of result.
    """
    arrays, doc = io.load_arrays(path)
    if doc.get("kind") != "SimulationResult":
        raise ParameterError(f"{path} holds a {doc.get('kind')!r}, not a SimulationResult")
    meta = dict(doc["meta"])
    T = float(meta.pop("T"))
    leader = arrays.pop("leader", None)
    return SimulationResult(**{k: arrays[k] for k in _ARRAYS}, T=T, leader=leader, meta=meta)
