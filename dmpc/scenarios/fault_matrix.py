"""``fault-matrix``: the chapter 3 teams over lossy, delayed links and with dropouts, against the consensus condition.

The chapter 3 setups (single integrator: ``x0 = (50, -35, 60, -200)``, Hp 6,
Hu 2; double integrator: positions ``(10, 0, -2, 6)`` at rest, Hp 9, Hu 2;
T = 0.1 s, G1 -> G2 -> G3 switched every step) are run over every cell of a
grid of link loss x link delay x dropout x seed, through
:func:`dmpc.simulate` with a :class:`dmpc.Channel` (``stats=True``) and
``max_age``.  Per run:

- **consensus**: the spread ``max_ij |p_i - p_j|`` of the positions of the
  agents still in the team stays at or below ``tol = tol_frac x`` its initial
  value over (at least) the last ``hold_frac`` of the run;
  ``settling_time_s`` is the first time after which it stays there, and
  ``final_spread`` its last value;
- **the condition** under which consensus is expected: a directed spanning
  tree in the union of the *received* graphs over bounded windows.  The
  received graph of step ``k`` has the edge ``j -> i`` when agent ``i`` used
  at ``k`` a message of ``j`` that arrived over the link since ``i``'s
  previous collection (``extras["fresh"] == 1``, with an age within
  ``max_age``): information that actually flowed, not a held copy.  For each
  start ``k`` the smallest ``w`` such that the union over ``[k, k + w)`` of
  the graphs restricted to the agents in the team throughout has a spanning
  tree is computed; the condition **held** when ``w <= window`` for every
  start from the last change of the team's membership (a leave or a rejoin)
  to ``steps - window``.  ``window_bound_steps`` is the largest such ``w``
  (the empirical joint-connectivity bound ``B``).

A run where the condition and the outcome disagree is flagged with a note
that says which way and why (see :func:`explain`).  With losses and delays
the grid needs several seeds per cell; a cell without randomness (no loss,
no bursts, no noise) is run once, for the first seed, since every seed gives
the same run.

``dmpc run fault-matrix`` runs a reduced grid by default (loss 0 and 0.3,
delay 0 and 3 steps, no dropout / agent 3 leaves / agent 3 leaves and
rejoins, one seed); ``experiments/fault_matrix.py`` runs the full grid and
writes ``docs/fault_matrix/``.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .. import graphs, io, models
from ..errors import ParameterError
from .registry import Param, register
from .thesis_ch3 import DI_X0, SI_X0

__all__ = [
    "SUMMARY_DEFINITIONS",
    "FaultCell",
    "FaultMatrix",
    "aggregate",
    "batches",
    "build_cells",
    "check_condition",
    "explain",
    "figures_fault_matrix",
    "heatmap",
    "joint_windows",
    "markdown",
    "read_csv",
    "received_graphs",
    "rooted",
    "run_cell",
    "run_cells",
    "run_fault_matrix",
    "run_grid",
    "write_csv",
]

MODELS = ("si", "di")
MODEL_NAMES = {"si": "single integrator", "di": "double integrator (positions)"}
#: Per model: initial states, Hp, Hu, default duration (s).
SETUPS: dict[str, dict[str, Any]] = {
    "si": {"x0": SI_X0, "Hp": 6, "Hu": 2, "duration": 30.0},
    "di": {"x0": DI_X0, "Hp": 9, "Hu": 2, "duration": 60.0},
}
FULL = {"loss": (0.0, 0.1, 0.3, 0.5), "delay": (0, 1, 3, 5),
        "dropout": ("none", "leave:3", "rejoin:3", "leave:1", "rejoin:1")}  # fmt: skip
REDUCED = {"loss": (0.0, 0.3), "delay": (0, 3), "dropout": ("none", "leave:3", "rejoin:3")}
AGENTS = 4
DROPOUT_CHOICES = ("none", *(f"{kind}:{i}" for kind in ("leave", "rejoin") for i in range(AGENTS)))
#: Columns of a run's row, in the order of ``runs.csv``.
COLUMNS = (
    "model", "loss", "delay", "dropout", "seed", "burst_length", "noise", "process_noise", "max_age", "steps", "T",
    "tol", "consensus", "settling_time_s", "final_spread", "condition", "agree", "window", "window_bound_steps",
    "checked_from_step", "windows_held_share", "fresh_rate", "mean_age_steps", "fallbacks", "note", "wall_s",
)  # fmt: skip
#: One-line definition of every column of :meth:`FaultMatrix.summary` (``meta["summary_definitions"]``).
SUMMARY_DEFINITIONS: dict[str, str] = {
    "label": "the model: si (single integrator) or di (double integrator, positions)",
    "tol": "consensus tolerance on the position spread: tol_frac x the initial position spread",
    "settling_time_s": "median over the runs that reached consensus of the first time after which the spread "
    "max_ij |p_i - p_j| of the agents in the team stays <= tol, s; inf if no run did",
    "runs": "number of runs (cells x seeds; a cell without randomness runs once)",
    "cells": "number of grid cells (loss x delay x dropout)",
    "consensus_runs": "runs whose spread stayed <= tol over at least the last hold_frac of the run",
    "condition_runs": "runs in which the spanning-tree condition on the received graphs held (within window steps)",
    "disagreements": "runs in which the condition and the outcome (consensus or not) disagree",
}
#: Columns of a cell's row (aggregated over its seeds), in the order of ``cells.csv``.
CELL_COLUMNS = (
    "model", "loss", "delay", "dropout", "runs", "consensus_runs", "condition_runs", "disagreements",
    "median_settling_s", "max_settling_s", "max_final_spread", "max_window_bound_steps", "fresh_rate",
    "mean_age_steps", "tol",
)  # fmt: skip


# ----------------------------------------------------------------------------- one run
def parse_dropout(spec: str) -> tuple[str, int | None]:
    """Split ``"none"``, ``"leave:A"`` or ``"rejoin:A"`` into ``(kind, agent)``.

    Raises
    ------
    ParameterError
        For any other text (the message lists the valid ones).
    """
    if spec == "none":
        return "none", None
    kind, _, agent = str(spec).partition(":")
    if kind in ("leave", "rejoin") and agent.isdigit() and int(agent) < AGENTS:
        return kind, int(agent)
    raise ParameterError(f"dropout must be one of {', '.join(DROPOUT_CHOICES)}, got {spec!r}")


def dropout_label(spec: str) -> str:
    """Say a dropout spec in words (``"leave:3"`` -> ``"agent 3 leaves"``)."""
    kind, agent = parse_dropout(spec)
    return {"none": "no dropout", "leave": f"agent {agent} leaves", "rejoin": f"agent {agent} leaves and rejoins"}[kind]


@dataclass(frozen=True)
class FaultCell:
    """One run of the matrix: everything a worker needs to rebuild it (no controller, no solver).

    Attributes
    ----------
    model : {"si", "di"}
    loss : float
        Mean link loss probability in ``[0, 1)``.
    delay : int
        Link delay, steps.
    dropout : str
        ``"none"``, ``"leave:A"`` (agent ``A`` leaves at ``leave_s``) or
        ``"rejoin:A"`` (and rejoins at ``rejoin_frac`` of the run).
    seed : int
        Seed of the channel and of the process noise.
    duration : float
        Simulated seconds.
    Hp, Hu : int
        Horizons.
    T : float
        Sampling period, s.
    max_age : int or None
        Messages older than this many steps are not used.
    window : int
        Window bound of the condition, steps.
    leave_s : float
        Time the dropped agent leaves, s.
    rejoin_frac : float
        Rejoin time as a fraction of ``duration``.
    tol_frac : float
        Tolerance as a fraction of the initial position spread.
    hold_frac : float
        Share of the run the spread must stay within ``tol`` at the end.
    burst_length : float
        Mean burst length in steps of a Gilbert channel with the same mean
        loss (``0``: independent losses).
    noise : float
        Measurement noise on received states, state units (standard deviation).
    process_noise : float
        Process noise on every state component per step (standard deviation).
    """

    model: str
    loss: float
    delay: int
    dropout: str
    seed: int
    duration: float
    Hp: int
    Hu: int
    T: float = 0.1
    max_age: int | None = 20
    window: int = 50
    leave_s: float = 1.0
    rejoin_frac: float = 0.4
    tol_frac: float = 0.01
    hold_frac: float = 0.1
    burst_length: float = 0.0
    noise: float = 0.0
    process_noise: float = 0.0

    @property
    def steps(self) -> int:
        """Number of steps covering ``duration``."""
        return round(self.duration / self.T)

    @property
    def random(self) -> bool:
        """Whether the seed matters (loss or noise)."""
        return self.loss > 0 or self.noise > 0 or self.process_noise > 0

    def channel(self) -> Any:
        """Return the :class:`dmpc.Channel` of the run (statistics on)."""
        from ..transports import Channel

        if self.burst_length > 0 and self.loss > 0:
            # A Gilbert channel (every message of a burst lost, none outside) with mean loss `loss`.
            exit_ = 1.0 / self.burst_length
            enter = self.loss * exit_ / (1.0 - self.loss)
            if enter > 1.0:
                raise ParameterError(f"burst_length = {self.burst_length:g} is too short for a mean loss of "
                                     f"{self.loss:g} (needs burst_length >= loss / (1 - loss))")  # fmt: skip
            return Channel(0.0, self.delay, self.seed, burst_enter=enter, burst_exit=exit_, burst_loss=1.0,
                           noise=self.noise, stats=True)  # fmt: skip
        return Channel(self.loss, self.delay, self.seed, noise=self.noise, stats=True)

    def dropout_map(self) -> dict[int, Any]:
        """Return the ``dropout=`` of :func:`dmpc.simulate`."""
        kind, agent = parse_dropout(self.dropout)
        if kind == "none" or agent is None:
            return {}
        leave = round(self.leave_s / self.T)
        if kind == "leave":
            return {agent: leave}
        return {agent: (leave, max(leave + 1, round(self.rejoin_frac * self.steps)))}


def build_cells(
    model_names: Sequence[str] = MODELS,
    losses: Sequence[float] = REDUCED["loss"],
    delays: Sequence[int] = REDUCED["delay"],
    dropouts: Sequence[str] = REDUCED["dropout"],
    seeds: Sequence[int] = (0,),
    durations: Mapping[str, float] | None = None,
    **options: Any,
) -> list[FaultCell]:
    """Return the runs of the grid (a cell without randomness only for the first seed).

    Parameters
    ----------
    model_names : sequence of {"si", "di"}
    losses : sequence of float
        Loss probabilities in ``[0, 1)``.
    delays : sequence of int
        Delays, steps (>= 0).
    dropouts : sequence of str
        Dropout specs (:data:`DROPOUT_CHOICES`).
    seeds : sequence of int
        Seeds (>= 0), at least one.
    durations : mapping, optional
        Simulated seconds per model (default :data:`SETUPS`).
    **options
        Further :class:`FaultCell` fields (``max_age``, ``window``, ``burst_length``, ...).

    Returns
    -------
    list of FaultCell
    """
    seeds = [int(s) for s in seeds]
    if not seeds or any(s < 0 for s in seeds):
        raise ParameterError(f"seeds must be a non-empty list of integers >= 0, got {seeds!r}")
    for spec in dropouts:
        parse_dropout(spec)
    cells = []
    for name in model_names:
        if name not in SETUPS:
            raise ParameterError(f"model must be one of {MODELS}, got {name!r}")
        setup = SETUPS[name]
        duration = float((durations or {}).get(name, setup["duration"]))
        for loss in losses:
            if not 0.0 <= float(loss) < 1.0:
                raise ParameterError(f"loss must be in [0, 1), got {loss!r}")
            for delay in delays:
                if int(delay) < 0:
                    raise ParameterError(f"delay must be >= 0 steps, got {delay!r}")
                for spec in dropouts:
                    base = FaultCell(name, float(loss), int(delay), spec, seeds[0], duration, setup["Hp"], setup["Hu"],
                                     **options)  # fmt: skip
                    cells.extend(replace(base, seed=s) for s in (seeds if base.random else seeds[:1]))
    return cells


def received_graphs(result: Any, max_age: int | None = None) -> np.ndarray:
    """Return the received graphs (steps, N, N): ``[k, i, j]`` when ``i`` used at ``k`` a message of ``j`` that arrived.

    Parameters
    ----------
    result : SimulationResult
        A run over a ``Channel(stats=True)`` (``extras["fresh"]`` and ``extras["age_steps"]``).
    max_age : int, optional
        The run's ``max_age``: older messages were not used.

    Returns
    -------
    numpy.ndarray of bool, shape (steps, N, N)
    """
    if "fresh" not in result.extras or "age_steps" not in result.extras:
        raise ParameterError("received_graphs needs a run over dmpc.Channel(stats=True) (extras 'fresh', 'age_steps')")
    fresh, age = result.extras["fresh"], result.extras["age_steps"]
    with np.errstate(invalid="ignore"):
        edges = (fresh == 1.0) & np.isfinite(age)
        if max_age is not None:
            edges &= age <= max_age
    return edges


def rooted(union: np.ndarray, members: np.ndarray) -> np.ndarray:
    """Whether each graph, restricted to its members, has a directed spanning tree.

    Parameters
    ----------
    union : numpy.ndarray of bool, shape (K, N, N)
        ``[k, i, j]``: ``i`` receives from ``j`` (information flows ``j -> i``).
    members : numpy.ndarray of bool, shape (K, N)
        Agents of each graph (the others are ignored).

    Returns
    -------
    numpy.ndarray of bool, shape (K,)
        Some member reaches every member (trivially true for at most one member).
    """
    N = members.shape[1]
    m = members[:, :, None] & members[:, None, :]
    reach = (union & m) | np.eye(N, dtype=bool)[None]
    for _ in range(max(1, math.ceil(math.log2(max(N, 2))))):
        r = reach.astype(float)
        reach = reach | (r @ r > 0)
    covered = reach | ~members[:, :, None]  # [k, i, r]: root r reaches i, or i is not a member
    return (members & covered.all(axis=1)).any(axis=1) | (members.sum(axis=1) <= 1)


def joint_windows(edges: np.ndarray, team: np.ndarray, window: int) -> np.ndarray:
    """For each start step ``k``, the smallest ``w <= window`` whose union over ``[k, k + w)`` is rooted.

    Parameters
    ----------
    edges : numpy.ndarray of bool, shape (steps, N, N)
        Received graphs (:func:`received_graphs`).
    team : numpy.ndarray of bool, shape (steps, N)
        Agents in the team at each step; a window's members are the agents in it throughout.
    window : int
        Largest window, steps (>= 1).

    Returns
    -------
    numpy.ndarray, shape (steps,)
        ``w(k)`` in steps; ``inf`` when no window up to ``window`` (or the end of the run) is rooted.
    """
    steps, N = team.shape
    counts = np.concatenate([np.zeros((1, N, N)), np.cumsum(edges, axis=0)])
    gone = np.concatenate([np.zeros((1, N)), np.cumsum(~team, axis=0)])
    out = np.full(steps, np.inf)
    for w in range(1, min(window, steps) + 1):
        ks = np.arange(steps - w + 1)
        todo = ks[~np.isfinite(out[ks])]
        if todo.size == 0:
            continue
        union = (counts[todo + w] - counts[todo]) > 0
        members = (gone[todo + w] - gone[todo]) == 0
        out[todo[rooted(union, members)]] = w
    return out


def check_condition(result: Any, window: int, max_age: int | None = None) -> dict[str, Any]:
    """Check the joint spanning-tree condition on a run's received graphs (see the module docstring).

    Parameters
    ----------
    result : SimulationResult
        A run over a ``Channel(stats=True)``.
    window : int
        Window bound, steps.
    max_age : int, optional
        The run's ``max_age``.

    Returns
    -------
    dict
        ``condition`` (bool, or ``None`` when fewer than ``window`` steps
        follow the last membership change), ``window_bound_steps`` (largest
        ``w(k)`` over the checked starts), ``checked_from_step``,
        ``windows_held_share`` (share of every start of the run with
        ``w(k) <= window``), ``fresh_rate`` (share of the collections from
        an in-neighbour that brought a message newer than the one used
        before: with the switching graphs a link is asked every few steps, so
        this is above ``1 - loss``), ``mean_age_steps`` (of the messages used).
    """
    edges = received_graphs(result, max_age)
    alive = result.alive
    steps = edges.shape[0]
    team = alive[:-1]
    w = joint_windows(edges, team, window)
    changes = np.flatnonzero((alive[1:] != alive[:-1]).any(axis=1)) + 1
    start = int(changes[-1]) if changes.size else 0
    last = steps - window
    checked = w[start : last + 1] if last >= start else np.zeros(0)
    fresh, age = result.extras["fresh"], result.extras["age_steps"]
    asked = ~np.isnan(fresh)
    with np.errstate(invalid="ignore"):
        used = np.isfinite(age) & ((age <= max_age) if max_age is not None else True)
    return {
        "condition": bool(np.all(checked <= window)) if checked.size else None,
        "window_bound_steps": float(checked.max()) if checked.size else float("nan"),
        "checked_from_step": start,
        "windows_held_share": float(np.mean(w[: max(last, 0) + 1] <= window)) if last >= 0 else float("nan"),
        "fresh_rate": float(np.sum(fresh == 1.0) / max(np.sum(asked), 1)),
        "mean_age_steps": float(np.mean(age[used])) if np.any(used) else float("nan"),
    }


def explain(row: Mapping[str, Any], spread: np.ndarray | None = None) -> str:
    """Return why a run's condition and outcome disagree (``""`` when they agree).

    Parameters
    ----------
    row : mapping
        A run's row (``condition``, ``consensus``, ``final_spread``, ``tol``, ...).
    spread : numpy.ndarray, shape (K,), optional
        The run's position spread, to tell a slow run from one that does not converge.
    """
    if row["condition"] is None:
        return f"not checked: fewer than {row['window']} steps follow the last change of the team"
    if bool(row["condition"]) == bool(row["consensus"]):
        return ""
    if row["condition"]:
        trend = ""
        if spread is not None and spread.size > 10:
            tail = spread[-max(2, spread.size // 10) :]
            trend = "still shrinking" if tail[-1] < 0.9 * tail[0] else "not shrinking"
        text = f"condition held (B = {row['window_bound_steps']:g} steps) but the final spread "
        text += f"{row['final_spread']:.3g} > tol {row['tol']:.3g}"
        return text + (f", {trend} at the end" if trend else "")
    bound = row["window_bound_steps"]
    why = f"the received graphs needed {bound:g} steps" if math.isfinite(bound) else "no window was rooted"
    return (
        f"consensus although the condition failed ({why}; window {row['window']}): the team agreed through "
        "information the check does not count (held or stale messages)"
    )


def run_cell(cell: FaultCell) -> dict[str, Any]:
    """Simulate one run of the matrix and return its row (runs in a worker; builds its own controller).

    Parameters
    ----------
    cell : FaultCell

    Returns
    -------
    dict
        The :data:`COLUMNS` of the run.
    """
    return run_cells([cell])[0]


def run_cells(cells: Sequence[FaultCell]) -> list[dict[str, Any]]:
    """Simulate runs of the matrix and return their rows in order (runs in a worker; builds its controllers).

    The runs of one setup (model, horizons, period, steps, ``max_age``) share their controller and
    topology: they run as one batch (:func:`dmpc.studies.simulate_batch`, each with its own channel,
    dropout, process noise and seed; the numbers of separate :func:`dmpc.simulate` calls).  A run's
    ``wall_s`` is its batch's wall time divided by the runs of the batch.

    Parameters
    ----------
    cells : sequence of FaultCell

    Returns
    -------
    list of dict
        The :data:`COLUMNS` of each run, in the order of ``cells``.
    """
    from ..controllers.mpc import CondensedMPC
    from ..options import TeamOptions
    from ..plants import NoisyPlant
    from ..studies import simulate_batch

    rows: dict[int, dict[str, Any]] = {}
    for idx in _setups(cells).values():
        start = time.perf_counter()
        first = cells[idx[0]]
        si = first.model == "si"
        model = models.single_integrator(first.T) if si else models.double_integrator(first.T, output="state")
        mpc = CondensedMPC(model, Hp=first.Hp, Hu=first.Hu)
        x0 = np.asarray(SETUPS[first.model]["x0"], dtype=float)
        tols = [cells[i].tol_frac * float(np.ptp(x0[:, 0])) for i in idx]
        runs = []
        for i, tol in zip(idx, tols):
            cell = cells[i]
            plant = NoisyPlant(mpc.plant(), cell.process_noise, cell.seed) if cell.process_noise > 0 else None
            label = f"{cell.model} loss={cell.loss:g} delay={cell.delay} {cell.dropout} seed={cell.seed}"
            runs.append({"channel": cell.channel(), "dropout": cell.dropout_map(), "plant": plant, "seed": cell.seed,
                         "tol": tol, "label": label})  # fmt: skip
        results = simulate_batch(mpc, graphs.periodic(graphs.thesis_ch3_switching()), [x0] * len(idx), first.steps,
                                 runs=runs, options=TeamOptions(max_age=first.max_age), progress=False)  # fmt: skip
        wall = (time.perf_counter() - start) / len(idx)
        for i, res, tol in zip(idx, results, tols):
            rows[i] = _row(cells[i], res, tol, wall)
    return [rows[i] for i in range(len(cells))]


def _setups(cells: Sequence[FaultCell]) -> dict[tuple[Any, ...], list[int]]:
    """Group the cells' indices by setup (the runs that share a controller and topology)."""
    out: dict[tuple[Any, ...], list[int]] = {}
    for i, c in enumerate(cells):
        out.setdefault((c.model, c.Hp, c.Hu, c.T, c.steps, c.max_age), []).append(i)
    return out


def batches(cells: Sequence[FaultCell], parts: int) -> list[tuple[FaultCell, ...]]:
    """Split the cells into tasks for :func:`run_cells`: per setup, ``parts`` contiguous batches."""
    out = []
    for idx in _setups(cells).values():
        for chunk in np.array_split(np.array(idx), max(1, min(parts, len(idx)))):
            out.append(tuple(cells[int(i)] for i in chunk))
    return out


def run_grid(cells: Sequence[FaultCell], **run_options: Any) -> list[dict[str, Any]]:
    """Run every cell, batched per setup over the workers of :func:`dmpc.studies.run`; rows in grid order.

    Parameters
    ----------
    cells : sequence of FaultCell
    **run_options
        :func:`dmpc.studies.run`'s ``workers``, ``dask``, ``retries``, ``progress``, ``report``.
    """
    from .. import studies

    workers = run_options.get("workers")
    parts = workers if workers is not None else (1 if run_options.get("dask") else studies.default_workers())
    tasks = batches(cells, parts)
    done = studies.run(run_cells, tasks, desc="fault matrix", **run_options)
    by_cell = {id(c): row for task, rows in zip(tasks, done) for c, row in zip(task, rows)}
    return [by_cell[id(c)] for c in cells]


def _row(cell: FaultCell, res: Any, tol: float, wall: float) -> dict[str, Any]:
    """Measure one run: consensus, settling time, the condition on the received graphs, the note."""
    spread = res.spread([0])
    settle = res.settling_time(tol, "spread", [0])
    consensus = bool(math.isfinite(settle) and res.t[-1] - settle >= cell.hold_frac * cell.duration - 1e-9)
    row: dict[str, Any] = {
        "model": cell.model, "loss": cell.loss, "delay": cell.delay, "dropout": cell.dropout, "seed": cell.seed,
        "burst_length": cell.burst_length, "noise": cell.noise, "process_noise": cell.process_noise,
        "max_age": cell.max_age, "steps": cell.steps, "T": cell.T, "tol": tol, "consensus": consensus,
        "settling_time_s": settle, "final_spread": float(spread[-1]), "window": cell.window,
        "fallbacks": res.solver_failures(),
    }  # fmt: skip
    row.update(check_condition(res, cell.window, cell.max_age))
    row["agree"] = None if row["condition"] is None else bool(row["condition"]) == consensus
    row["note"] = explain(row, spread)
    row["wall_s"] = wall
    return {k: row[k] for k in COLUMNS}


# ----------------------------------------------------------------------------- tables
def _key(row: Mapping[str, Any]) -> tuple[Any, ...]:
    return row["model"], float(row["loss"]), int(row["delay"]), row["dropout"]


def aggregate(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Aggregate the runs of each cell (model, loss, delay, dropout) over its seeds.

    Returns
    -------
    list of dict
        One row per cell with the :data:`CELL_COLUMNS`; settling times over
        the runs that reached consensus (``nan`` when none did).
    """
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault(_key(r), []).append(r)
    out = []
    for (model, loss, delay, dropout), runs in groups.items():
        settled = [float(r["settling_time_s"]) for r in runs if r["consensus"]]
        bounds = [float(r["window_bound_steps"]) for r in runs if r["condition"] is not None]
        out.append({
            "model": model, "loss": loss, "delay": delay, "dropout": dropout, "runs": len(runs),
            "consensus_runs": sum(bool(r["consensus"]) for r in runs),
            "condition_runs": sum(bool(r["condition"]) for r in runs),
            "disagreements": sum(r["agree"] is False for r in runs),
            "median_settling_s": float(np.median(settled)) if settled else float("nan"),
            "max_settling_s": max(settled) if settled else float("nan"),
            "max_final_spread": max(float(r["final_spread"]) for r in runs),
            "max_window_bound_steps": max(bounds) if bounds else float("nan"),
            "fresh_rate": float(np.mean([float(r["fresh_rate"]) for r in runs])),
            "mean_age_steps": float(np.nanmean([float(r["mean_age_steps"]) for r in runs])),
            "tol": float(runs[0]["tol"]),
        })  # fmt: skip
    return out


def write_csv(rows: Sequence[Mapping[str, Any]], path: str | Path, columns: Sequence[str] = COLUMNS) -> Path:
    """Write ``rows`` with the header ``columns`` (``inf`` / ``nan`` as text); return the path."""
    path = Path(path)
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in columns})
    return path


_BOOLS = ("consensus", "condition", "agree")
_INTS = ("delay", "seed", "steps", "window", "checked_from_step", "fallbacks", "runs", "consensus_runs",
         "condition_runs", "disagreements")  # fmt: skip
_TEXT = ("model", "dropout", "note")


def read_csv(path: str | Path) -> list[dict[str, Any]]:
    """Read back a table written by :func:`write_csv` (``runs.csv`` or ``cells.csv``) with its types.

    ``consensus``, ``condition`` and ``agree`` become ``True`` / ``False``
    (``None`` where empty: not checked), counts and steps ``int``, ``max_age``
    ``int`` or ``None``, the other numbers ``float`` (``inf`` / ``nan`` kept).

    Raises
    ------
    ParameterError
        A column of :data:`COLUMNS` / :data:`CELL_COLUMNS` is missing, or a
        value does not parse.
    """
    path = Path(path)
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        header = list(reader.fieldnames or [])
        raw = list(reader)
    expected = COLUMNS if "seed" in header else CELL_COLUMNS
    missing = [c for c in expected if c not in header]
    if missing:
        raise ParameterError(f"{path}: not a fault-matrix table, missing the columns {missing}")
    rows = []
    for line, r in enumerate(raw, start=2):
        row: dict[str, Any] = {}
        for k in expected:
            v = r[k]
            try:
                if k in _TEXT:
                    row[k] = v
                elif k in _BOOLS:
                    row[k] = {"True": True, "False": False, "": None}[v]
                elif k == "max_age":
                    row[k] = None if v == "" else int(v)
                elif k in _INTS:
                    row[k] = int(v)
                else:
                    row[k] = float(v)
            except (KeyError, ValueError):
                raise ParameterError(f"{path}, line {line}: column {k!r} has the value {v!r}") from None
        rows.append(row)
    return rows


def _settle_text(cell: Mapping[str, Any]) -> str:
    n, ok = cell["runs"], cell["consensus_runs"]
    text = "no" if ok == 0 else f"{cell['median_settling_s']:.1f}"
    if 0 < ok < n or n > 1:
        text += f" ({ok}/{n})"
    if cell["disagreements"]:
        text += " **!**"
    return text


def markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """Return the Markdown report of the runs: per model and dropout, settling time over loss x delay; the check.

    Each entry is the median settling time (s) of the runs that reached
    consensus, with ``(reached/runs)``; ``no`` when none did; ``**!**`` marks
    a cell where the condition and the outcome disagree in some run.
    """
    cells = aggregate(rows)
    lines: list[str] = []
    for model in dict.fromkeys(c["model"] for c in cells):
        mc = [c for c in cells if c["model"] == model]
        losses = sorted({c["loss"] for c in mc})
        delays = sorted({c["delay"] for c in mc})
        lines.append(f"### {MODEL_NAMES[model]}: median settling time (s), tol = {mc[0]['tol']:.3g}\n")
        for spec in dict.fromkeys(c["dropout"] for c in mc):
            by = {(c["loss"], c["delay"]): c for c in mc if c["dropout"] == spec}
            lines.append(f"*{dropout_label(spec)}* (rows: loss; columns: delay in steps)\n")
            lines.append("| loss \\ delay | " + " | ".join(str(d) for d in delays) + " |")
            lines.append("|---|" + "---:|" * len(delays))
            for loss in losses:
                lines.append(f"| {loss:g} | " + " | ".join(_settle_text(by[(loss, d)]) if (loss, d) in by else ""
                                                           for d in delays) + " |")  # fmt: skip
            lines.append("")
        specs = list(dict.fromkeys(c["dropout"] for c in mc))
        by = {(c["dropout"], c["loss"], c["delay"]): c for c in mc}
        lines.append(f"*{MODEL_NAMES[model]}: final spread (largest over the seeds; tol = {mc[0]['tol']:.3g})*\n")
        lines.append("| dropout | loss \\ delay | " + " | ".join(str(d) for d in delays) + " |")
        lines.append("|---|---|" + "---:|" * len(delays))
        for spec in specs:
            for loss in losses:
                lines.append(f"| {dropout_label(spec)} | {loss:g} | " + " | ".join(
                    f"{by[(spec, loss, d)]['max_final_spread']:.2g}" if (spec, loss, d) in by else "" for d in delays
                ) + " |")  # fmt: skip
        lines.append("")
    lines.append("### Condition (joint spanning tree of the received graphs) vs outcome\n")
    lines.append("| model | dropout | runs | condition held, consensus | held, no consensus | not held, consensus "
                 "| not held, no consensus | not checked |")  # fmt: skip
    lines.append("|---|---|---:|---:|---:|---:|---:|---:|")
    for model in dict.fromkeys(r["model"] for r in rows):
        for spec in dict.fromkeys(r["dropout"] for r in rows if r["model"] == model):
            rs = [r for r in rows if r["model"] == model and r["dropout"] == spec]
            count = [sum(1 for r in rs if r["condition"] is c and bool(r["consensus"]) is o)
                     for c, o in ((True, True), (True, False), (False, True), (False, False))]  # fmt: skip
            missing = sum(1 for r in rs if r["condition"] is None)
            lines.append(f"| {model} | {dropout_label(spec)} | {len(rs)} | " + " | ".join(map(str, count))
                         + f" | {missing} |")  # fmt: skip
    flagged = [r for r in rows if r["agree"] is not True]
    lines.append("")
    if flagged:
        lines.append(f"Runs where the condition and the outcome disagree ({len(flagged)}):\n")
        for r in flagged:
            lines.append(f"- {r['model']}, loss {r['loss']:g}, delay {r['delay']}, {dropout_label(r['dropout'])}, "
                         f"seed {r['seed']}: {r['note']}")  # fmt: skip
    else:
        lines.append("The condition and the outcome agree in every run.")
    return "\n".join(lines) + "\n"


def heatmap(rows: Sequence[Mapping[str, Any]], model: str) -> Any:
    """Draw one model's matrix: a panel per dropout, loss (rows) x delay (columns), median settling time.

    Cells where no run reached consensus are grey and marked ``no``; cells
    where the condition and the outcome disagree in some run are framed red.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    cells = [c for c in aggregate(rows) if c["model"] == model]
    specs = list(dict.fromkeys(c["dropout"] for c in cells))
    losses = sorted({c["loss"] for c in cells})
    delays = sorted({c["delay"] for c in cells})
    values = [c["median_settling_s"] for c in cells if math.isfinite(c["median_settling_s"])]
    vmin, vmax = (min(values), max(values)) if values else (0.0, 1.0)
    fig = Figure(figsize=(0.6 + 2.6 * len(specs), 1.3 + 0.5 * len(losses)), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(specs), sharey=True))
    im = None
    for ax, spec in zip(axes, specs):
        by = {(c["loss"], c["delay"]): c for c in cells if c["dropout"] == spec}
        grid = np.full((len(losses), len(delays)), np.nan)
        for (loss, delay), c in by.items():
            grid[losses.index(loss), delays.index(delay)] = c["median_settling_s"]
        ax.set_facecolor("0.8")
        im = ax.imshow(np.ma.masked_invalid(grid), origin="lower", aspect="auto", cmap="viridis", vmin=vmin,
                       vmax=vmax if vmax > vmin else vmin + 1.0)  # fmt: skip
        for (loss, delay), c in by.items():
            a, b = losses.index(loss), delays.index(delay)
            text = "no" if not c["consensus_runs"] else f"{c['median_settling_s']:.1f}"
            if c["consensus_runs"] < c["runs"]:
                text += f"\n{c['consensus_runs']}/{c['runs']}"
            dark = math.isfinite(grid[a, b]) and grid[a, b] < vmin + 0.6 * (vmax - vmin)
            ax.text(b, a, text, ha="center", va="center", fontsize=7, color="white" if dark else "black")
            if c["disagreements"]:
                ax.add_patch(Rectangle((b - 0.5, a - 0.5), 1, 1, fill=False, ec="red", lw=2))
        ax.set_xticks(range(len(delays)), [str(d) for d in delays])
        ax.set_yticks(range(len(losses)), [f"{v:g}" for v in losses])
        ax.set_xlabel("link delay (steps of 0.1 s)")
        ax.set_title(dropout_label(spec), fontsize=9)
    axes[0].set_ylabel("link loss probability")
    if im is not None:
        fig.colorbar(im, ax=list(axes), label="median settling time (s)")
    fig.suptitle(f"{MODEL_NAMES[model]}: settling time of the spread (grey 'no': no consensus; "
                 "red frame: condition and outcome disagree)", fontsize=9)  # fmt: skip
    return fig


def figures_fault_matrix(results: Mapping[str, FaultMatrix]) -> dict[str, Any]:
    """One heatmap per model: ``{"fault_matrix_si": Figure, "fault_matrix_di": Figure}``."""
    return {f"fault_matrix_{label}": r.plot() for label, r in results.items()}


# ----------------------------------------------------------------------------- the result
@dataclass(repr=False, eq=False)
class FaultMatrix:
    """The runs of one model's fault matrix, with their tables and figure.

    Attributes
    ----------
    model : str
        ``"si"`` or ``"di"``.
    rows : list of dict
        One row per run (:data:`COLUMNS`).
    meta : dict
        Parameters of the grid, versions, how the runs were executed.
    """

    model: str
    rows: list[dict[str, Any]]
    meta: dict[str, Any]

    @property
    def cells(self) -> list[dict[str, Any]]:
        """One row per cell, aggregated over the seeds (:func:`aggregate`)."""
        return aggregate(self.rows)

    def summary(self) -> dict[str, Any]:
        """One row of the CLI table: runs, cells, consensus, condition, disagreements, median settling time."""
        settled = [float(r["settling_time_s"]) for r in self.rows if r["consensus"]]
        return {
            "label": self.model, "tol": float(self.rows[0]["tol"]) if self.rows else float("nan"),
            "settling_time_s": float(np.median(settled)) if settled else float("inf"),
            "runs": len(self.rows), "cells": len(self.cells),
            "consensus_runs": sum(bool(r["consensus"]) for r in self.rows),
            "condition_runs": sum(bool(r["condition"]) for r in self.rows),
            "disagreements": sum(r["agree"] is False for r in self.rows),
        }  # fmt: skip

    def plot(self) -> Any:
        """Draw the heatmap of the matrix (:func:`heatmap`)."""
        return heatmap(self.rows, self.model)

    def save(self, path: str | Path, fmt: str = "csv", overwrite: bool = False) -> Path:
        """Write ``runs.csv``, ``cells.csv``, ``table.md`` and ``meta.json`` (parameters, versions, seeds) to ``path``.

        Parameters
        ----------
        path : str or Path
            Output directory.
        fmt : {"csv"}
            Table format (the matrix is a small table: CSV only).
        overwrite : bool
            Replace files of an earlier save (refused by default).

        Returns
        -------
        Path
            The directory written.
        """
        if fmt != "csv":
            raise ParameterError(f"a fault matrix is saved as CSV (fmt='csv'), got fmt={fmt!r}")
        out = Path(path)
        if out.exists() and any(out.iterdir()) and not overwrite:
            raise ParameterError(f"{out} already holds files; pass overwrite=True to replace them")
        out.mkdir(parents=True, exist_ok=True)
        write_csv(self.rows, out / "runs.csv")
        write_csv(self.cells, out / "cells.csv", CELL_COLUMNS)
        (out / "table.md").write_text(markdown(self.rows))
        doc = {"model": self.model, "columns": list(COLUMNS), "cell_columns": list(CELL_COLUMNS), **self.meta}
        (out / "meta.json").write_text(json.dumps(io.to_jsonable(doc), indent=2))
        return out


def grid_meta(cells: Sequence[FaultCell], report: Mapping[str, Any]) -> dict[str, Any]:
    """Return the metadata of a matrix: grid, fixed parameters, rules, how it ran, versions."""
    first = asdict(cells[0]) if cells else {}
    return {
        "scenario": "fault-matrix",
        "grid": {
            "loss": sorted({c.loss for c in cells}),
            "delay": sorted({c.delay for c in cells}),
            "dropout": list(dict.fromkeys(c.dropout for c in cells)),
            "seeds": sorted({c.seed for c in cells}),
        },
        "fixed": {k: v for k, v in first.items() if k not in ("loss", "delay", "dropout", "seed")},
        "setups": {m: {k: v for k, v in s.items()} for m, s in SETUPS.items()},
        "topology": "thesis_ch3_switching G1 -> G2 -> G3, every step (SPEC 5 stand-ins)",
        "weights": {"Q": "identity", "R": "identity"},
        "consensus_rule": "position spread of the agents in the team <= tol over at least the last hold_frac of "
        "the run; tol = tol_frac x initial position spread",
        "condition_rule": "every window start from the last membership change to steps - window has a union of "
        "received graphs (fresh messages within max_age) with a directed spanning tree over the agents in the "
        "team throughout, within window steps",
        "deterministic_cells": "cells without loss or noise are run for the first seed only",
        "runner": dict(report),
        "versions": io.versions(),
    }


@register(
    "fault-matrix",
    "Chapter 3 SI and DI teams over lossy, delayed links with dropouts: consensus vs the spanning-tree condition",
    params=[
        Param("models", "choices", list(MODELS), "setups to run", choices=MODELS),
        Param("loss", "array", list(REDUCED["loss"]), "link loss probabilities in [0, 1)"),
        Param("delay", "ints", list(REDUCED["delay"]), "link delays, steps"),
        Param(
            "dropout", "choices", list(REDUCED["dropout"]), "dropouts: none, leave:A, rejoin:A", choices=DROPOUT_CHOICES
        ),
        Param("seeds", "ints", [0], "seeds of the random cells"),
        Param("duration_si", "float", SETUPS["si"]["duration"], "simulated time of the single integrator, s"),
        Param("duration_di", "float", SETUPS["di"]["duration"], "simulated time of the double integrator, s"),
        Param("max_age", "int", 20, "messages older than this many steps are not used", optional=True),
        Param("window", "int", 50, "window bound of the spanning-tree condition, steps"),
        Param("leave_s", "float", 1.0, "time the dropped agent leaves, s"),
        Param("rejoin_frac", "float", 0.4, "rejoin time as a fraction of the run"),
        Param("tol_frac", "float", 0.01, "consensus tolerance as a fraction of the initial position spread"),
        Param("hold_frac", "float", 0.1, "share of the run the spread must stay within tol at the end"),
        Param(
            "burst_length",
            "float",
            0.0,
            "mean burst length of a Gilbert channel of the same mean loss, steps (0: independent losses)",
        ),
        Param("noise", "float", 0.0, "measurement noise on received states (standard deviation)"),
        Param("process_noise", "float", 0.0, "process noise per state component and step (standard deviation)"),
        Param("workers", "int", None, "worker processes (default: the CPU count; 1: this process)", optional=True),
        Param("dask", "str", None, "run on Dask: 'local' or a scheduler address tcp://HOST:PORT", optional=True),
        Param("progress", "bool", None, "progress bar (default: on a terminal)", optional=True),
    ],
    figures=figures_fault_matrix,
    reference="thesis chapter 3 setups (section 3.4) under networked faults; consensus condition of "
    "jointly rooted switching graphs",
)
def run_fault_matrix(**p: Any) -> dict[str, FaultMatrix]:
    """Run the fault matrix (see the module docstring) and return one :class:`FaultMatrix` per model.

    Parameters
    ----------
    **p
        The 19 declared parameters (``dmpc show fault-matrix``): ``models``,
        ``loss``, ``delay``, ``dropout``, ``seeds`` (the grid; default the
        reduced one: loss 0 and 0.3, delay 0 and 3 steps, no dropout / agent 3
        leaves / agent 3 leaves and rejoins, seed 0); ``duration_si`` (30 s),
        ``duration_di`` (60 s), ``max_age`` (20 steps), ``window`` (50 steps),
        ``leave_s`` (1 s), ``rejoin_frac`` (0.4), ``tol_frac`` (0.01),
        ``hold_frac`` (0.1), ``burst_length`` (0), ``noise`` (0),
        ``process_noise`` (0); ``workers``, ``dask`` (where the runs go, see
        :func:`dmpc.studies.run`) and ``progress``.

    Returns
    -------
    dict of str to FaultMatrix
        ``{"si": ..., "di": ...}``: each with ``rows`` (one per run), ``cells``,
        ``summary()``, ``plot()`` and ``save(path)``.
    """
    cells = build_cells(
        p["models"], [float(v) for v in np.atleast_1d(p["loss"])], list(np.atleast_1d(p["delay"]).astype(int)),
        p["dropout"], list(np.atleast_1d(p["seeds"]).astype(int)),
        {"si": p["duration_si"], "di": p["duration_di"]}, max_age=p["max_age"], window=p["window"],
        leave_s=p["leave_s"], rejoin_frac=p["rejoin_frac"], tol_frac=p["tol_frac"], hold_frac=p["hold_frac"],
        burst_length=p["burst_length"], noise=p["noise"], process_noise=p["process_noise"],
    )  # fmt: skip
    report: dict[str, Any] = {}
    rows = run_grid(cells, workers=p["workers"], dask=p["dask"], progress=p["progress"], report=report)
    meta = {**grid_meta(cells, report), "summary_definitions": dict(SUMMARY_DEFINITIONS)}
    return {m: FaultMatrix(m, [r for r in rows if r["model"] == m], meta) for m in p["models"]}
