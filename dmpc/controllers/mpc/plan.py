"""The plan of one linear MPC decision: first input, predicted states, and the shifted plan."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .condensed import CondensedMPC

__all__ = ["LinearPlan"]


class LinearPlan:
    """A decision ``w`` (``dU`` or ``U``, (Hu, m)) of a :class:`CondensedMPC` from ``(x, u_prev)``.

    Parameters
    ----------
    mpc : CondensedMPC
        The controller that produced it.
    x : numpy.ndarray, shape (n,)
        State the plan starts from, ``x(k)``.
    u_prev : numpy.ndarray, shape (m,)
        Input applied before, ``u(k-1)``.
    decision : numpy.ndarray, shape (Hu, m)
        ``dU`` (incremental form) or ``U`` (positional form).
    """

    __slots__ = ("_decision", "_first", "_states", "_unshifted", "mpc", "u_prev", "x")

    def __init__(self, mpc: CondensedMPC, x: np.ndarray, u_prev: np.ndarray, decision: np.ndarray):
        self.mpc = mpc
        self.x = x
        self.u_prev = u_prev
        self._decision: np.ndarray | None = decision
        self._unshifted: np.ndarray | None = None  # the decision this plan shifts, until it is read
        self._states: np.ndarray | None = None
        self._first: np.ndarray | None = None

    @property
    def decision(self) -> np.ndarray:
        """``dU`` or ``U`` (Hu, m); a shifted plan's is formed when first read (most are never read)."""
        decision = self._decision
        if decision is None:
            decision = self._decision = self.mpc.shifted_plan(self._unshifted)  # type: ignore[arg-type]
            self._unshifted = None
        return decision

    @property
    def first_input(self) -> np.ndarray:
        """``u(k) = u(k-1) + dU[0]`` (incremental) or ``U[0]`` (positional), shape (m,), computed once (read-only)."""
        first = self._first
        if first is None:
            first = self._first = self.mpc.first_input(self.u_prev, self.decision)
            first.setflags(write=False)
        return first

    @property
    def inputs(self) -> np.ndarray:
        """Planned inputs ``u(k..k+Hp-1)`` (Hp, m), held after the control horizon."""
        mpc = self.mpc
        U = self.decision.copy() if mpc.form == "positional" else self.u_prev + np.cumsum(self.decision, axis=0)
        return np.vstack([U, np.repeat(U[-1:], mpc.Hp - mpc.Hu, axis=0)])

    @property
    def states(self) -> np.ndarray:
        """Predicted states ``x(k+1..k+Hp)`` (Hp, n), ``Px x + Pu u_prev + Pd w``."""
        if self._states is None:
            mpc = self.mpc
            X = mpc.Px @ self.x + mpc.Pu @ self.u_prev + mpc.Pd @ self.decision.reshape(-1)
            self._states = X.reshape(mpc.Hp, mpc.n)
        return self._states

    def shifted(self, x: np.ndarray, u_prev: np.ndarray) -> LinearPlan:
        """Return the plan one step later from ``(x, u_prev)``: ``[dU[1:], 0]`` or ``[U[1:], U[-1]]``.

        The shifted decision is formed when it is first read (:attr:`decision`): a plan that is replaced by the
        next step's solution, as most are, never forms it.  The decision it shifts is not written by anyone (a
        solver's answer, or a decision formed here).
        """
        plan = LinearPlan(self.mpc, x, u_prev, None)  # type: ignore[arg-type]
        plan._unshifted = self.decision
        return plan

    def __repr__(self) -> str:
        return f"LinearPlan(form={self.mpc.form!r}, first_input={self.first_input.tolist()})"
