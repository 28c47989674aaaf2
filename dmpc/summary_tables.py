"""Summary tables of many runs: one table per kind of result, a fixed set of columns and their definitions.

:func:`format_summary` is what ``dmpc run`` prints after a scenario: the runs grouped by kind
(:func:`summary_kind`: consensus, leader tracking, NMPC formation, fixed-time, ...), each group a
:class:`SummaryTable` whose columns and one-line definitions are :data:`SUMMARY_KINDS`; the values are
each result's :meth:`~dmpc.results.SimulationResult.summary`.  (Re-exported by :mod:`dmpc.results`;
this module needs nothing of it: a result says which table it belongs to, ``result.summary_kind()``.)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class _Summarised(Protocol):
    """What a row of a summary table needs of a result (a :class:`~dmpc.results.SimulationResult` has it)."""

    def summary(self) -> Mapping[str, Any]: ...

    def summary_kind(self) -> str: ...


__all__ = ["SUMMARY_KINDS", "SummaryTable", "format_summary", "summary_kind", "summary_tables"]


_COMMON_DEFS = {
    "label": "the run",
    "input_energy": "T sum_k sum_i ||u_i(k)||^2 over the steps each agent was in the team (input units^2 s)",
    "peak_abs_u": "largest |u| over agents, steps and input components (input units)",
    "median_solve_us": "median wall time of one controller solve, microseconds",
    "fallbacks": "number of (step, agent) decisions that applied the shifted fallback plan",
    "max_violation": "largest violation of the controllers' u, du and x boxes (0: every bound held)",
    "excluded_agents": "agents no longer in the team at the end (excluded, dropped out or crashed)",
    "fallback_share": "share of the decisions that fell back (shown above 10%)",
    "note": "what the numbers above need to be read with",
    "thesis": "the value the thesis reports for this run (its figure, read by eye)",
}
_NMPC_DEFS = {
    "label": "the run",
    "min_distance": "smallest distance between two robot centres over the run, m",
    "d_min": "minimum distance the controllers keep (avoidance constraint), m; empty without avoidance",
    "peak_abs_v": "largest |v| over robots and steps, m/s",
    "peak_abs_omega": "largest |omega| over robots and steps, rad/s",
    "input_energy": "T sum_k sum_i (v_i(k)^2 + omega_i(k)^2) (mixed units: m^2/s and rad^2/s)",
    "median_solve_ms": "median wall time of one NLP solve, ms",
    "max_solve_ms": "longest NLP solve, ms",
    "median_iterations": "median solver iterations per solve",
    "fallbacks": "number of (step, robot) decisions that applied the shifted fallback plan",
}
_FIXED_DEFS = {
    "label": "the run",
    "protocol": "fixed-time protocol (thesis chapter 2)",
    "mode": "continuous: the ODE engine; sampled: digital agents in the team loop",
    "scheme": "discretisation of the protocol",
    "peak_abs_u": "largest |u| over followers, samples and input components (input units)",
    "final_error": "max_i max_c |x_i,c - x_0,c| at the last sample (state units)",
    "steady_band": "largest max_i max_c |x_i,c - x_0,c| after the settling bound: the chattering band",
    "settling_bound": "guaranteed settling time T of the theorem, s",
    "remark1_bound": "tighter settling bound (thesis Remark 1 / exact comparison time), s",
    "observer_time": "guaranteed observer settling time T_o, s",
    "observer_settling_time": "first time after which max_i max_c |xhat_i,c - x_0,c| stays <= tol, s",
    "runtime_s": "wall time of the simulation, s",
}

#: Result kinds of the summary tables: title, columns in order and their one-line definitions.
SUMMARY_KINDS: dict[str, tuple[str, dict[str, str]]] = {
    "linear consensus": (
        "leaderless consensus",
        {
            "label": "the run",
            "tol": "settling tolerance on the spread, in the units of the measured outputs",
            "settling_time_s": "consensus time, s: first time after which the spread max_ij ||y_i - y_j|| "
            "(outputs minus formation offsets, or meta['consensus_components'] of x) stays <= tol; inf if never",
            **{k: v for k, v in _COMMON_DEFS.items() if k != "label"},
        },
    ),
    "leader tracking": (
        "leader-follower tracking",
        {
            "label": "the run",
            "tol": "settling tolerance on the tracking error, in the units of the measured outputs",
            "settling_time_s": "tracking time, s: first time after which the tracking error max_i ||y_i - delta_i "
            "- y_0|| (or on meta['consensus_components'] of x) stays <= tol; inf if never",
            **{k: v for k, v in _COMMON_DEFS.items() if k != "label"},
        },
    ),
    "formation NMPC": (
        "formation of NMPC unicycles behind a leader",
        {
            "label": "the run",
            "tol": "tolerance on the formation error, m",
            "settling_time_s": "formation time, s: first time after which the formation error max_i ||p_i - "
            "delta_i - p_0|| (position p_i, offset delta_i, leader p_0) stays <= tol; inf if never",
            "final_tracking_error_m": "formation error max_i ||p_i - delta_i - p_0|| at the last sample, m",
            **{k: v for k, v in _NMPC_DEFS.items() if k != "label"},
        },
    ),
    "NMPC team": (
        "team of NMPC unicycles (no leader)",
        {k: v for k, v in _NMPC_DEFS.items()},
    ),
    "single-robot tracking": (
        "one robot tracking a reference (NMPC)",
        {
            "label": "the run",
            "tol": "tolerance on the position error, m",
            "settling_time_s": "tracking time, s: first time after which the position error ||p - p_ref|| "
            "stays <= tol; inf if never",
            "final_tracking_error_m": "position error ||p - p_ref|| at the last sample, m",
            **{k: v for k, v in _NMPC_DEFS.items() if k not in ("label", "min_distance", "d_min")},
        },
    ),
    "fixed-time": (
        "fixed-time leader-follower consensus",
        {
            "label": "the run",
            **{k: _FIXED_DEFS[k] for k in ("protocol", "mode", "scheme")},
            "tol": "settling tolerance on max_i max_c |x_i,c - x_0,c| (state units)",
            "settling_time": "first time after which every follower stays within tol of the leader, "
            "max_i max_c |x_i,c - x_0,c| <= tol, s; inf if never",
            **{k: v for k, v in _FIXED_DEFS.items() if k not in ("label", "protocol", "mode", "scheme")},
        },
    ),
    "fixed-time tracking": (
        "fixed-time tracking of a desired trajectory by one robot",
        {
            "label": "the run",
            **{k: _FIXED_DEFS[k] for k in ("protocol", "mode", "scheme")},
            "tol": "settling tolerance on max_c |x_c - x_d,c| (units of each chained component)",
            "settling_time": "first time after which the chained tracking error max_c |x_c - x_d,c| stays <= tol, "
            "s; inf if never",
            "settling_bound": "guaranteed settling time T of the theorem, s",
            "peak_abs_u": _FIXED_DEFS["peak_abs_u"],
            "final_error": "max_c |x_c - x_d,c| at the last sample",
            "steady_band": "largest max_c |x_c - x_d,c| after the settling bound: the chattering band",
            "runtime_s": _FIXED_DEFS["runtime_s"],
        },
    ),
}


def summary_kind(result: Any) -> str:
    """Return the summary-table kind of a result (a key of :data:`SUMMARY_KINDS`).

    Parameters
    ----------
    result : SimulationResult

    Returns
    -------
    str
        ``"fixed-time"`` / ``"fixed-time tracking"`` (one robot, no observer) for the
        fixed-time kind; ``"formation NMPC"``, ``"single-robot tracking"`` or
        ``"NMPC team"`` for NMPC unicycles; ``"leader tracking"`` or
        ``"linear consensus"`` for the other teams; ``"other"`` for a result that
        is not a :class:`SimulationResult` (a study's table).
    """
    table = getattr(result, "summary_kind", None)
    return str(table()) if isinstance(result, _Summarised) and callable(table) else "other"


def _applies(value: Any) -> bool:
    """Return whether a cell says something: not None, empty or NaN (``inf`` does: never settled)."""
    if value is None or (isinstance(value, str) and not value):
        return False
    if isinstance(value, (float, np.floating)) and np.isnan(value):
        return False
    return True


def _cell(value: Any) -> str:
    if isinstance(value, (float, np.floating)):
        return "inf" if np.isinf(value) else "nan" if np.isnan(value) else f"{float(value):.4g}"
    return "" if value is None else str(value)


@dataclass
class SummaryTable:
    """One summary table: the results of one kind, with only the columns that apply and their definitions.

    Attributes
    ----------
    kind : str
        Key of :data:`SUMMARY_KINDS`.
    title : str
        What the table measures.
    columns : list of str
        Columns in order (only those with a value in some row).
    definitions : dict of str to str
        One-line definition of every column.
    rows : list of dict
        One row per result (``summary()`` plus ``meta["summary_extra"]``).
    notes : list of str
        Lines printed under the table (the tolerance rule of the runs).
    """

    kind: str
    title: str
    columns: list[str]
    definitions: dict[str, str]
    rows: list[dict[str, Any]]
    notes: list[str] = field(default_factory=list)

    def format(self) -> str:
        """Return the table as text: title, one definition per column, then the aligned rows."""
        lines = [f"{self.title} ({len(self.rows)} run{'s' if len(self.rows) != 1 else ''}):"]
        width = max(len(c) for c in self.columns)
        lines += [f"  {c:<{width}}  {self.definitions[c]}" for c in self.columns]
        cells = [[_cell(r.get(c)) for c in self.columns] for r in self.rows]
        numeric = [all(isinstance(r.get(c), (int, float, np.number)) for r in self.rows) for c in self.columns]
        widths = [max(len(c), *(len(row[k]) for row in cells)) for k, c in enumerate(self.columns)]

        def line(values: list[str]) -> str:
            parts = [v.rjust(w) if num else v.ljust(w) for v, w, num in zip(values, widths, numeric, strict=True)]
            return "  ".join(parts).rstrip()

        lines += ["", line(list(self.columns)), line(["-" * w for w in widths])]
        lines += [line(row) for row in cells]
        return "\n".join(lines + self.notes)


def _row(label: str, result: Any) -> dict[str, Any]:
    meta = getattr(result, "meta", {}) or {}
    components = meta.get("consensus_components")
    try:
        row = dict(result.summary(components=components)) if components is not None else dict(result.summary())
    except TypeError:  # a summary() without the components keyword
        row = dict(result.summary())
    extra = meta.get("summary_extra") or {}
    if isinstance(extra, Mapping):
        row.update(extra)
    row["label"] = row.get("label") or label
    return row


def summary_tables(results: Mapping[str, Any]) -> list[SummaryTable]:
    """Group results by :func:`summary_kind` and build one table per kind.

    A column is kept when the kind defines it (or the results define it in
    ``meta["summary_definitions"]``) and some row has a value for it (not
    ``None``, empty or NaN).  Columns a scenario adds through
    ``meta["summary_extra"]`` need a definition in ``meta["summary_definitions"]``
    or in the kind; undefined ones are left out of the text table (they stay
    in the rows).

    Parameters
    ----------
    results : mapping of str to SimulationResult
        Label -> result, as a scenario returns them.

    Returns
    -------
    list of SummaryTable
        In the order the kinds first appear.
    """
    groups: dict[str, list[tuple[str, Any]]] = {}
    for label, res in results.items():
        groups.setdefault(summary_kind(res), []).append((label, res))
    tables = []
    for kind, members in groups.items():
        title, defs = SUMMARY_KINDS.get(kind, ("results", {}))
        defs = dict(defs)
        for _, res in members:
            extra_defs = (getattr(res, "meta", {}) or {}).get("summary_definitions") or {}
            defs.update({str(k): str(v) for k, v in extra_defs.items()})
        rows = [_row(label, res) for label, res in members]
        if kind not in SUMMARY_KINDS:  # a study's own table: its columns, defined by its documentation
            for key in (k for r in rows for k in r):
                defs.setdefault(key, "see the scenario's documentation (`dmpc show NAME`)")
        order = list(defs)
        columns = [c for c in order if any(_applies(r.get(c)) for r in rows)]
        rules = {r["label"]: (res.meta or {}).get("tolerance_rule") for r, (_, res) in zip(rows, members, strict=True)}
        rules = {k: v for k, v in rules.items() if v}
        if rules and len(set(rules.values())) == 1:
            notes = [f"tol = {next(iter(rules.values()))}"]
        else:
            notes = [f"tol of {k}: {v}" for k, v in rules.items()]
        tables.append(SummaryTable(kind, title, columns, {c: defs[c] for c in columns}, rows, notes))
    return tables


def format_summary(results: Mapping[str, Any]) -> str:
    """Return every summary table of ``results`` as text (what ``dmpc run`` prints).

    Parameters
    ----------
    results : mapping of str to SimulationResult

    Returns
    -------
    str
        The tables of :func:`summary_tables`, separated by blank lines; a run's
        tolerance rule (``meta["tolerance_rule"]``) is stated under its table.
    """
    return "\n\n".join(table.format() for table in summary_tables(results))
