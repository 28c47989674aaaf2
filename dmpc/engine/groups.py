"""Agents sharing one controller: their QP vectors, solves, fallbacks and plans as array operations.

A group is the rows of the team whose agents use one :class:`~dmpc.controllers.mpc.CondensedMPC` (or
identical ones: controllers with equal descriptions build equal matrices).  Per step it builds the
vectors of all its acting rows with :meth:`~dmpc.controllers.mpc.CondensedMPC.batch_vectors` (one matrix
product for constant references, one for trajectories), solves them and applies the per-agent fallback
rule with ``where``:

- ``"explicit"``: a controller without constraints, ``z = -P^-1 q`` by the Cholesky factor the per-agent
  ``explicit`` backend uses;
- ``"kernel"``: :class:`solvers.BatchedQP` (the compiled dual active-set kernel) over the group's rows,
  each row keeping its own warm working set (a row that does not act re-solves its last problem, so its
  working set stays its own);
- ``"rows"``: one solver workspace per row (the agents' own, e.g. DAQP), called with the row's vectors:
  the per-agent solve itself.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import scipy.linalg

from ..controllers.contract import NONFINITE_STATUS
from ..controllers.mpc import CondensedMPC
from ..controllers.mpc.workspace import usable_qp_vectors

__all__ = ["SOLVED", "Group"]

SOLVED = "solved"


class Group:
    """The rows of one controller and how their decisions are computed.

    Parameters
    ----------
    mpc : CondensedMPC
        The group's controller.
    rows : numpy.ndarray of int
        The team rows (over all runs) that use it.
    mode : {"explicit", "kernel", "rows"}
        How the QPs are solved.
    settings : mapping, optional
        :class:`solvers.BatchedQP` settings (``"kernel"``).
    workspaces : sequence, optional
        One :class:`~dmpc.controllers.mpc.MPCWorkspace` per row (``"rows"``).
    """

    def __init__(self, mpc: CondensedMPC, rows: np.ndarray, mode: str, settings: Mapping[str, Any] | None = None,
                 workspaces: Sequence[Any] | None = None):  # fmt: skip
        self.mpc = mpc
        self.rows = np.asarray(rows, dtype=np.intp)
        self.size = self.rows.size
        #: The rows as a slice when they are contiguous (one run, or one group): views instead of copies.
        contiguous = self.size and np.array_equal(self.rows, np.arange(self.rows[0], self.rows[0] + self.size))
        self.span = slice(int(self.rows[0]), int(self.rows[0]) + self.size) if contiguous else None
        self.mode = mode
        self.Hp, self.Hu, self.m, self.n, self.nz, self.nc, self.nw = (mpc.Hp, mpc.Hu, mpc.m, mpc.n, mpc.nz, mpc.nc,
                                                                       mpc.n_w)  # fmt: skip
        self.incremental = mpc.form == "incremental"
        self.lift = None if mpc.output_is_state else np.ascontiguousarray(mpc.output_to_state.T)  # (p, n)
        model = mpc.model
        self.A, self.B = model.A, model.B
        self.C = None if mpc.output_is_state else model.C
        self.B_pinv = mpc._B_pinv
        self.Px, self.Pu, self.Pd = mpc.Px, mpc.Pu, mpc.Pd
        self._qp: Any = None
        self._factor: Any = None
        self.workspaces = list(workspaces) if workspaces is not None else None
        if mode == "explicit":
            self._factor = scipy.linalg.cho_factor(np.asarray(mpc.P, dtype=float))
        elif mode == "kernel":
            from solvers import BatchedQP

            self._qp = BatchedQP(mpc.P, mpc.C, **dict(settings or {}))
            # Every row is solved at every step (its warm working set is its own row of the solver's).
            self._q = np.zeros((self.size, self.nz))
            self._lo = np.full((self.size, self.nc), -np.inf)
            self._hi = np.full((self.size, self.nc), np.inf)
        elif mode != "rows":
            raise ValueError(f"unknown mode {mode!r}")

    # ------------------------------------------------------------------ description
    def describe(self) -> dict[str, Any]:
        """JSON-able description: the rows' count and how they are solved."""
        out: dict[str, Any] = {"agents": int(self.size), "solver": self.mode}
        if self._qp is not None:
            out["solver"] = f"solvers.BatchedQP ({self._qp.backend})"
        elif self.mode == "rows" and self.workspaces:
            out["solver"] = f"{self.workspaces[0].solver} per agent"
        return out

    # ------------------------------------------------------------------ per-step maps
    def output(self, X: np.ndarray) -> np.ndarray:
        """``y = C x`` for stacked states (..., n)."""
        return X if self.C is None else X @ self.C.T

    def lifted(self, ref: np.ndarray) -> np.ndarray:
        """Lift output references (..., p) to the state references the cost tracks (..., n)."""
        return ref if self.lift is None else ref @ self.lift

    def vectors(self, X: np.ndarray, U: np.ndarray, ref: np.ndarray, D: np.ndarray | None) -> tuple[np.ndarray, ...]:
        """``(q, l, u)`` of rows with states ``X`` (k, n), inputs ``U``, references (k, n) or (k, Hp, n)."""
        return self.mpc.batch_vectors(X, U, ref, D)

    def predicted_outputs(self, X: np.ndarray, U: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States (k, Hp, n) and outputs (k, Hp, p) predicted by plans ``W`` (k, Hu, m) from ``(X, U)``.

        The states are ``LinearPlan.states``: ``Px x + Pu u_prev + Pd w``.
        """
        S = (X @ self.Px.T + U @ self.Pu.T + W.reshape(W.shape[0], -1) @ self.Pd.T).reshape(X.shape[0], self.Hp, self.n)
        return S, self.output(S)

    def first_input(self, U: np.ndarray, W: np.ndarray) -> np.ndarray:
        """``u(k) = u(k-1) + dU[0]`` (incremental) or ``U[0]`` (positional), (k, m)."""
        return U + W[:, 0] if self.incremental else W[:, 0].copy()

    def hold(self, U: np.ndarray) -> np.ndarray:
        """Return the plans of agents without one: zero increments, or the previous input held (k, Hu, m)."""
        if self.incremental:
            return np.zeros((U.shape[0], self.Hu, self.m))
        return np.repeat(U[:, None, :], self.Hu, axis=1)

    def shifted(self, W: np.ndarray) -> np.ndarray:
        """Plans one step later: ``[dU[1:], 0]`` (incremental) or ``[U[1:], U[-1]]`` (positional)."""
        out = np.empty_like(W)
        out[:, :-1] = W[:, 1:]
        out[:, -1] = 0.0 if self.incremental else W[:, -1]
        return out

    # ------------------------------------------------------------------ the solve
    def solve(self, local: slice | np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, str | np.ndarray, np.ndarray, float | np.ndarray]:  # fmt: skip
        """Solve the QPs of the group's rows ``local`` (positions in :attr:`rows`: a slice or indices).

        Returns
        -------
        z : numpy.ndarray, shape (k, nz)
        found : numpy.ndarray of bool, shape (k,)
        status : str or numpy.ndarray of str, shape (k,)
            One status for every row (all solved), or each row's.
        iterations : numpy.ndarray of int, shape (k,)
        solve_time : float or numpy.ndarray
            Seconds per row: the call's wall time shared among its rows, or each row's own solver time
            (``"rows"``, what the per-agent record holds).
        """
        k = q.shape[0]
        start = time.perf_counter()
        if self.mode == "rows":
            return self._solve_rows(local, q, lo, hi)
        ok = usable_qp_vectors(q, lo, hi)  # vectors that overflowed are not solved: the loop's non-finite policy
        bad = not ok.all()
        if self.mode == "explicit":
            rhs = (np.where(ok[:, None], q, 0.0) if bad else q).T
            z = -scipy.linalg.cho_solve(self._factor, rhs).T if k else np.zeros((0, self.nz))
            elapsed = (time.perf_counter() - start) / max(k, 1)
            if not bad:
                return z, np.ones(k, dtype=bool), SOLVED, np.zeros(k, dtype=np.int64), elapsed
            return z, ok, np.where(ok, SOLVED, NONFINITE_STATUS), np.zeros(k, dtype=np.int64), elapsed
        whole = isinstance(local, slice) and k == self.size
        if whole and not bad:
            self._q, self._lo, self._hi = q, lo, hi  # every row's newest vectors (kept for the rows that rest)
        else:
            good = np.arange(self.size)[local] if not bad else np.arange(self.size)[local][ok]
            src = slice(None) if not bad else ok
            self._q, self._lo, self._hi = self._q.copy(), self._lo.copy(), self._hi.copy()
            self._q[good], self._lo[good], self._hi[good] = q[src], lo[src], hi[src]
        sol = self._qp.solve(self._q, self._lo, self._hi)
        z, found = sol.z[local], sol.found[local]
        iters = np.asarray(sol.iterations, dtype=np.int64).reshape(-1)[local]
        elapsed = (time.perf_counter() - start) / max(k, 1)
        if not bad and found.all():
            return z, found, SOLVED, iters, elapsed
        status = sol.status[local]
        if bad:
            found = found & ok
            status = np.where(ok, status, NONFINITE_STATUS)
        return z, found, status, iters, elapsed

    def _solve_rows(self, local: slice | np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """Solve each row with its own agent's workspace (what the per-agent record holds)."""
        k = q.shape[0]
        z = np.empty((k, self.nz))
        found = np.empty(k, dtype=bool)
        status = []
        iters = np.empty(k, dtype=np.int64)
        times = np.empty(k)
        for a, i in enumerate(np.arange(self.size)[local].tolist()):
            _, info = self.workspaces[i].solve_vectors(q[a], lo[a], hi[a])  # type: ignore[index]
            z[a] = info.z
            found[a] = info.success
            status.append(info.status)
            iters[a] = info.iterations
            times[a] = info.solve_time
        return z, found, np.array(status), iters, times
