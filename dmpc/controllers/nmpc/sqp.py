"""When an RTI solve may say "solved", and how it gets there: the globalised Gauss-Newton iteration.

One driver (:func:`iterate`) serves the per-agent RTI (:class:`~dmpc.controllers.nmpc.rti.RTISolver`,
one member) and the team RTI (:class:`~dmpc.controllers.nmpc.team_rti.TeamRTI`, many members in one
call): the same acceptance rules, so both give the same answers.

Each iteration solves the Gauss-Newton QP of every member still iterating, linearised at its point
``(X, U)``, and evaluates the new inputs ``U+ = U + dU`` on a **rollout**: their RK4 rollout from the
measured pose through the controller's model and the **true cost** of that rollout (the NLP cost with
the avoidance slacks eliminated, :func:`~dmpc.controllers.nmpc.objective.true_cost_function`).
Two residuals decide:

- the **step norm** ``max |dU|`` (inputs, m/s and rad/s): below ``step_tol`` the point is a fixed
  point of the iteration to that accuracy (a KKT point of the NLP is one, exactly);
- the **dynamics defect** ``max |X_lin - rollout(U+)|`` (m and rad): the gap between the states the QP
  predicted (linearised dynamics) and the rollout of the inputs it returned; below ``defect_tol`` the
  linearisation the step relied on holds at the new point.

A member is **solved** (``"rti_solved"``) when both hold after an iteration; its plan is ``U+``, its
states the rollout, its cost the true cost of that rollout.  A warm start that meets them after one
QP is solved in one iteration (the real-time iteration).  Otherwise the iteration is globalised:

- the first QP of a multiple-shooting warm start is linearised at the warm start's own states (not
  a rollout); its step is kept only if it lowers the true cost, and every later QP is linearised at
  the rollout of the current inputs (so a QP's model of the cost is exact at ``dU = 0``);
- from a rollout, the step is scaled by ``alpha = 1, 1/2, 1/4, ...`` until the true cost falls by at
  least ``armijo * alpha`` times the decrease the QP predicted (Armijo backtracking on the true cost,
  changes below ``1e-12 (1 + |cost|)`` counting as rounding; the bounds are linear, so every
  ``U + alpha dU`` between two admissible plans is admissible);
- a start that breaks the input or rate bounds (a cold start whose zero inputs are out of reach of
  ``u(k-1)``) takes the first step in full: the QP restores the bounds.

A member stops unsolved after ``max_iter`` QPs (``"rti_max_iter"``), when the line search cannot
lower the cost (``"rti_line_search_failed"``), when a QP fails (``"rti_qp_<status>"``) or when its
data are not finite (``"rti_nonfinite"``); what happens then (IPOPT, or the team's safe fallback) is
the caller's decision.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["Linearised", "Outcome", "Tolerances", "iterate"]

#: Default step-norm tolerance, inf-norm of the input step (m/s, rad/s).
STEP_TOL = 1e-3
#: Default dynamics-defect tolerance, inf-norm of the pose gap (m, rad).
DEFECT_TOL = 1e-4
#: Default budget of QPs per solve.
MAX_ITER = 30
#: What an unsolved RTI solve turns to by default.
FALLBACK = "ipopt"
#: Relative cost change below which the line search sees rounding (accepted as no change).
ROUNDING = 1e-12
#: Fallbacks: ``"ipopt"`` (the NLP solved by IPOPT from the best RTI iterate) or ``"none"`` (a failed solve).
FALLBACKS = ("ipopt", "none")


@dataclass(frozen=True)
class Tolerances:
    """Acceptance rule of the iteration (see the module docstring).

    Attributes
    ----------
    step_tol : float
        Largest inf-norm of the last input step of a solved member (m/s, rad/s).
    defect_tol : float
        Largest inf-norm of the gap between the QP's predicted states and the rollout (m, rad).
    max_iter : int
        QPs per member per solve.
    armijo : float
        Fraction of the predicted decrease the true cost must achieve (Armijo constant).
    min_alpha : float
        Smallest step fraction of the line search.
    """

    step_tol: float = STEP_TOL
    defect_tol: float = DEFECT_TOL
    max_iter: int = MAX_ITER
    armijo: float = 1e-4
    min_alpha: float = 2.0**-12


@dataclass(frozen=True)
class Linearised:
    """The QP steps of k members.

    Attributes
    ----------
    ok : numpy.ndarray of bool, shape (k,)
        Whether the QP was solved (with finite data and result).
    status : list of str
        ``"rti_qp_<status>"`` or ``"rti_nonfinite"`` where not ``ok``.
    X : numpy.ndarray, shape (k, Hp+1, 3)
        States the QP predicts (linearised dynamics), ``X_0`` the measured pose.
    U : numpy.ndarray, shape (k, Hp, 2)
        Inputs after the full step.
    norm : numpy.ndarray, shape (k,)
        Inf-norm of the input step.
    model : numpy.ndarray, shape (k,)
        The QP's objective at its solution, in units of the NLP cost (the cost model the step minimised).
    qp_iterations : numpy.ndarray of int, shape (k,)
    """

    ok: np.ndarray
    status: list[str]
    X: np.ndarray
    U: np.ndarray
    norm: np.ndarray
    model: np.ndarray
    qp_iterations: np.ndarray


class Problem(Protocol):
    """What :func:`iterate` needs of the members' problems (indices ``idx`` into the batch)."""

    def step(self, idx: np.ndarray, X: np.ndarray, U: np.ndarray, S: np.ndarray) -> Linearised:
        """Solve the QPs of members ``idx`` linearised at ``X`` (k, Hp+1, 3), ``U`` (k, Hp, 2), slacks ``S``."""
        ...

    def evaluate(self, idx: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the rollouts (k, Hp+1, 3), true costs (k,) and eliminated slacks (k, Hp, M) of inputs ``U``."""
        ...

    def feasible(self, idx: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Return whether inputs ``U`` (k, Hp, 2) meet the input and rate bounds of members ``idx`` (k,)."""
        ...


@dataclass
class Outcome:
    """Result of :func:`iterate` for n members.

    Attributes
    ----------
    X : numpy.ndarray, shape (n, Hp+1, 3)
        Rollout of ``U`` where solved (the last accepted point otherwise).
    U : numpy.ndarray, shape (n, Hp, 2)
    S : numpy.ndarray, shape (n, Hp, M)
        Eliminated slacks of ``U``.
    cost : numpy.ndarray, shape (n,)
        True cost of ``U`` where solved, NaN otherwise.
    status : list of str
    success : numpy.ndarray of bool, shape (n,)
    steps : numpy.ndarray of int, shape (n,)
        QPs solved.
    qp_iterations : numpy.ndarray of int, shape (n,)
    first_norm, norm, defect : numpy.ndarray, shape (n,)
        Step norm of the first and of the last QP, defect of the last (NaN where no QP was solved).
    """

    X: np.ndarray
    U: np.ndarray
    S: np.ndarray
    cost: np.ndarray
    status: list[str]
    success: np.ndarray
    steps: np.ndarray
    qp_iterations: np.ndarray
    first_norm: np.ndarray
    norm: np.ndarray
    defect: np.ndarray


def iterate(
    problem: Problem, X: np.ndarray, U: np.ndarray, S: np.ndarray, at_rollout: bool, tol: Tolerances
) -> Outcome:
    """Iterate the members' Gauss-Newton steps until solved or stopped (see the module docstring).

    Parameters
    ----------
    problem : Problem
        The members' QPs and their evaluation.
    X, U, S : numpy.ndarray, shapes (n, Hp+1, 3), (n, Hp, 2), (n, Hp, M)
        Starting points (the warm starts).
    at_rollout : bool
        Whether ``X`` is the rollout of ``U`` (single shooting linearises at the rollout from the start).
    tol : Tolerances

    Returns
    -------
    Outcome
    """
    n = U.shape[0]
    X, U, S = X.copy(), U.copy(), S.copy()
    cost = np.full(n, np.nan)
    known = np.zeros(n, dtype=bool)
    at = np.full(n, bool(at_rollout))
    status = ["rti_max_iter"] * n
    success = np.zeros(n, dtype=bool)
    steps = np.zeros(n, dtype=np.int64)
    qp_its = np.zeros(n, dtype=np.int64)
    first, norm, defect = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    active = np.arange(n)
    while active.size:
        lin = problem.step(active, X[active], U[active], S[active])
        steps[active] += 1
        qp_its[active] += lin.qp_iterations
        for j in np.flatnonzero(~lin.ok).tolist():
            status[active[j]] = lin.status[j]
        if lin.ok.all():  # every QP solved (the usual sweep): no selection to copy
            idx, Xl, Un, nrm, model = active, lin.X, lin.U, lin.norm, lin.model
        else:
            idx = active[lin.ok]
            if not idx.size:
                break
            Xl, Un, nrm, model = lin.X[lin.ok], lin.U[lin.ok], lin.norm[lin.ok], lin.model[lin.ok]
        new = steps[idx] == 1
        first[idx[new]] = nrm[new]
        Xn, pn, Sn = problem.evaluate(idx, Un)
        d = np.max(np.abs(Xl[:, 1:] - Xn[:, 1:]), axis=(1, 2))
        norm[idx], defect[idx] = nrm, d
        conv = (nrm <= tol.step_tol) & (d <= tol.defect_tol) & np.isfinite(pn)
        take = conv.copy()  # members whose full step is accepted
        stalled = np.zeros(idx.size, dtype=bool)
        rest = np.flatnonzero(~conv)
        if rest.size:
            # The true cost of the current point, once per member (NaN: it breaks the bounds, or is not finite).
            need = rest[~known[idx[rest]]]
            kept = np.zeros(0, dtype=np.int64)  # members whose current rollout was just evaluated (Xc, Sc rows)
            if need.size:
                kept = idx[need]
                Xc, pc, Sc = problem.evaluate(kept, U[kept])
                feas = problem.feasible(kept, U[kept])
                cost[kept] = np.where(feas & np.isfinite(pc), pc, np.nan)
                known[kept] = True
            ii = idx[rest]
            phi = cost[ii]
            restore = ~np.isfinite(phi)  # an inadmissible start: the full step restores the bounds
            take[rest[restore]] = np.isfinite(pn[rest[restore]])
            stalled[rest[restore]] = ~np.isfinite(pn[rest[restore]])
            off = ~restore & ~at[ii]  # linearised off the rollout: keep the step only if it lowers the cost
            if off.any():
                better = pn[rest[off]] < phi[off]
                take[rest[off][better]] = True
                for m in ii[off][~better]:  # refused: the next QP is linearised at the rollout of U
                    row = np.flatnonzero(kept == m)
                    X[m], S[m] = (Xc[row[0]], Sc[row[0]]) if row.size else problem_rollout(problem, m, U)
            ls = ~restore & at[ii]
            if ls.any():
                r = rest[ls]
                _, ok, Xa, Ua, Sa, pa = _backtrack(problem, idx[r], U[idx[r]], Un[r], Xn[r], Sn[r], pn[r],
                                                   cost[idx[r]], model[r], tol)  # fmt: skip
                stalled[r] = ~ok
                g = r[ok]
                X[idx[g]], U[idx[g]], S[idx[g]], cost[idx[g]] = Xa[ok], Ua[ok], Sa[ok], pa[ok]
                at[idx[g]] = True
        if take.any():
            t = np.flatnonzero(take)
            m = idx[t]
            X[m], U[m], S[m], cost[m] = Xn[t], Un[t], Sn[t], pn[t]
            known[m] = True
            at[m] = True
        at[idx[~conv & ~stalled]] = True
        for m in idx[conv].tolist():
            status[m] = "rti_solved"
        for m in idx[stalled].tolist():
            status[m] = "rti_line_search_failed"
        success[idx[conv]] = True
        go = ~conv & ~stalled & (steps[idx] < tol.max_iter)
        active = idx[go]
    cost[~success] = np.nan
    return Outcome(X, U, S, cost, status, success, steps, qp_its, first, norm, defect)


def problem_rollout(problem: Problem, m: int, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the rollout and slacks of member ``m``'s inputs ``U[m]``."""
    Xc, _, Sc = problem.evaluate(np.array([m]), U[m : m + 1])
    return Xc[0], Sc[0]


def _backtrack(
    problem: Problem, idx: np.ndarray, U0: np.ndarray, Un: np.ndarray, Xn: np.ndarray, Sn: np.ndarray,
    pn: np.ndarray, phi: np.ndarray, model: np.ndarray, tol: Tolerances,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Armijo backtracking of k members along ``Un - U0``; returns ``(alpha, ok, X, U, S, cost)`` (k, ...)."""
    pred = phi - model  # the decrease the QP's model predicts for the full step (>= 0 from a rollout)
    noise = ROUNDING * (1.0 + np.abs(phi))  # a cost change this small is rounding, not a change
    alpha = np.ones(idx.size)
    Xa, Ua, Sa, pa = Xn.copy(), Un.copy(), Sn.copy(), pn.copy()
    ok = np.isfinite(pred) & (pred > -noise)
    bad = ok & ~(pa <= phi - tol.armijo * alpha * pred + noise)  # NaN compares False: a non-finite trial is refused
    while bad.any():
        alpha[bad] *= 0.5
        dead = bad & (alpha < tol.min_alpha)
        ok &= ~dead
        bad &= ~dead
        b = np.flatnonzero(bad)
        if not b.size:
            break
        Ut = U0[b] + alpha[b, None, None] * (Un[b] - U0[b])
        Xt, pt, St = problem.evaluate(idx[b], Ut)
        Xa[b], Ua[b], Sa[b], pa[b] = Xt, Ut, St, pt
        bad[b] = ~(pt <= phi[b] - tol.armijo * alpha[b] * pred[b] + noise[b])
    return alpha, ok, Xa, Ua, Sa, pa
