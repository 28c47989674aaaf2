"""The array engine's record: preallocated arrays over steps and rows, cut per run into the loop's record.

:meth:`ArrayRecord.arrays` returns, for one run, the dict :meth:`dmpc.record.StepLog.arrays` returns
(the input of :func:`dmpc.scheduler.team_result`): the same keys, shapes, NaN conventions, statuses and
extras (the channel's statistics, ``refused_messages`` when a message was refused, ``alive`` when an agent
was out of the team).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["DROPPED", "EXCLUDED", "ArrayRecord"]

EXCLUDED, DROPPED = "excluded", "dropped out"


class ArrayRecord:
    """Every recorded quantity of ``steps`` steps of ``L = R N`` rows, written in place step by step.

    Parameters
    ----------
    steps : int
    R, N : int
        Runs and agents per run.
    n, m, p : int
        State, input and output sizes.
    stats : bool
        Keep the channel's per-receiver statistics (``age_steps``, ``fresh`` (steps, L, N), ``leader_age``).
    """

    def __init__(self, steps: int, R: int, N: int, n: int, m: int, p: int, stats: bool):
        L = R * N
        self.steps, self.R, self.N, self.L = steps, R, N, L
        self.x = np.full((steps + 1, L, n), np.nan)
        self.y = np.full((steps + 1, L, p), np.nan)
        self.alive = np.zeros((steps + 1, L), dtype=bool)
        self.u = np.full((steps, L, m), np.nan)
        self.du = np.full((steps, L, m), np.nan)
        self.codes = np.zeros((steps, L), dtype=np.int16)
        self.names: list[str] = [DROPPED, EXCLUDED]
        self._code = {name: c for c, name in enumerate(self.names)}
        self.solve_time = np.full((steps, L), np.nan)
        self.iterations = np.zeros((steps, L), dtype=np.int64)
        self.fallback = np.zeros((steps, L), dtype=bool)
        self.refused: np.ndarray | None = None  # (steps, L) counts, made at the first refused message
        self.graph_index = np.zeros(steps, dtype=np.int64)
        self.done = 0
        self.stats = stats
        if stats:
            self.age = np.full((steps, L, N), np.nan)
            self.fresh = np.full((steps, L, N), np.nan)
            self.leader_age = np.full((steps, L), np.nan)
            self.stats_seen = np.zeros(R, dtype=bool)
            self.leader_seen = np.zeros(R, dtype=bool)

    def code(self, status: str) -> int:
        """Return the code of a status string (new strings get the next code)."""
        c = self._code.get(status)
        if c is None:
            c = self._code[status] = len(self.names)
            self.names.append(status)
        return c

    def refuse(self, k: int, counts: np.ndarray) -> None:
        """Record the messages each row refused at step ``k`` (not finite)."""
        if self.refused is None:
            self.refused = np.zeros((self.steps, self.L))
        self.refused[k] = counts

    def sample(self, k: int, X: np.ndarray, Y: np.ndarray, alive: np.ndarray) -> None:
        """Record the states and outputs of sample ``k`` (NaN for rows out of the team)."""
        self.alive[k] = alive
        self.x[k] = X
        self.y[k] = Y
        out = ~alive
        if out.any():
            self.x[k, out] = np.nan
            self.y[k, out] = np.nan

    def arrays(self, r: int) -> dict[str, Any]:
        """Return run ``r``'s record as :meth:`dmpc.record.StepLog.arrays` gives it."""
        K, N = self.done, self.N
        rows = slice(r * N, (r + 1) * N)
        if self.R == 1:  # the record is the run's: hand over the arrays themselves
            return self._arrays(rows, K, lambda a: a)
        return self._arrays(rows, K, np.copy)

    def _arrays(self, rows: slice, K: int, take: Any) -> dict[str, Any]:
        r = rows.start // self.N
        codes = self.codes[:K, rows]
        used = np.flatnonzero(np.bincount(codes.reshape(-1), minlength=len(self.names)))
        width = max([len(self.names[c]) for c in used.tolist()], default=1)  # as wide as the statuses that occur
        status = np.array(self.names, dtype=f"<U{width}")[codes]
        out: dict[str, Any] = {
            "graph_index": take(self.graph_index[:K]), "y": take(self.y[: K + 1, rows]),
            "x": take(self.x[: K + 1, rows]), "agent_states": None, "u": take(self.u[:K, rows]),
            "du": take(self.du[:K, rows]), "agent_inputs": None, "status": status,
            "solve_time": take(self.solve_time[:K, rows]), "iterations": take(self.iterations[:K, rows]),
            "fallback": take(self.fallback[:K, rows]),
        }  # fmt: skip
        extras: dict[str, np.ndarray] = {}
        stats: dict[str, np.ndarray] = {}
        if self.stats and self.stats_seen[r]:
            stats["age_steps"] = take(self.age[:K, rows])
            stats["fresh"] = take(self.fresh[:K, rows])
            if self.leader_seen[r]:
                stats["leader_age"] = take(self.leader_age[:K, rows])
        if self.refused is not None and np.nansum(self.refused[:K, rows]):
            stats["refused_messages"] = take(self.refused[:K, rows])
        for name in sorted(stats):
            extras[name] = stats[name]
        alive = self.alive[: K + 1, rows]
        if not alive.all():
            extras["alive"] = take(alive)
        out["extras"] = extras
        return out
