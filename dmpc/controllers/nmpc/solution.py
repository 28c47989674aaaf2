"""What one NMPC solve returns: the primal-dual point and the checked outcome.

Their own module, so that the single-agent controller (:mod:`.controller`) and the team RTI step
(:mod:`.team_rti`) both build them without importing each other.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["NMPCInfo", "NMPCSolution"]


@dataclass(frozen=True)
class NMPCSolution:
    """Primal-dual point of the NLP, in stage-major layout (used as a warm start).

    Attributes
    ----------
    X : numpy.ndarray, shape (Hp+1, 3)
        Predicted poses ``X_0..X_N``.
    U : numpy.ndarray, shape (Hp, 2)
        Inputs ``U_0..U_{Hp-1}``.
    slack : numpy.ndarray, shape (Hp, M)
        Collision slacks (M = 0 without avoidance).
    lam_x : numpy.ndarray or None
        Multipliers of the variable bounds (solver layout).
    lam_g : numpy.ndarray or None
        Multipliers of the constraints (solver layout).
    """

    X: np.ndarray
    U: np.ndarray
    slack: np.ndarray
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None


@dataclass(frozen=True)
class NMPCInfo:
    """Outcome of one :meth:`~dmpc.controllers.nmpc.UnicycleNMPC.solve`.

    Every field is checked, not copied from the solver: the plan is the solver's inputs clipped to the
    bounds; ``predicted``, ``max_slack`` and ``cost`` are those of the plan's RK4 rollout from the
    measured pose; ``success`` holds only when the solver's own residuals prove the plan (see
    ``status``).

    Attributes
    ----------
    status : str
        IPOPT mode: IPOPT's return status (``"exception: ..."`` if the call raised), or
        ``"ipopt_inconsistent_plan"`` / ``"ipopt_bounds_violated"`` when IPOPT accepted a point whose
        states are more than ``dmpc.defect_tol`` from the rollout of its inputs, or whose inputs break a
        bound by more than ``controller.BOUND_TOL``.  RTI mode: ``"rti_solved"`` (the step norm and the
        dynamics defect of the last QP within ``dmpc.step_tol`` / ``dmpc.defect_tol``), ``"rti_fallback_ipopt"``
        / ``"rti_fallback_ipopt_failed"`` (the iteration did not get there within ``dmpc.max_iter`` QPs,
        or a QP failed, and IPOPT solved / did not solve the NLP from the best iterate), or with
        ``dmpc.fallback = "none"`` the iteration's reason (``"rti_max_iter"``,
        ``"rti_line_search_failed"``, ``"rti_qp_<status>"``, ``"rti_nonfinite"``).
    success : bool
        Whether the plan may be applied: an accepted status, a finite point, the checks above.
    solve_time : float
        Wall-clock seconds of the solver call(s) (RTI and its IPOPT fallback together).
    iterations : int
        IPOPT iterations, or RTI QPs (plus IPOPT's iterations after a fallback).
    cost : float
        True cost of the plan: the NLP cost of its rollout, slacks eliminated (NaN unless ``success``).
    predicted : numpy.ndarray, shape (Hp+1, 3)
        Predicted poses ``X_0..X_N``: the RK4 rollout of the plan from the measured pose.
    max_slack : float
        Largest avoidance slack of the rollout (m^2); 0 when the avoidance constraints hold.
    warm : bool
        Whether the solve was warm-started.
    solution : NMPCSolution
        The primal-dual point, for the next warm start.
    details : dict
        ``defect`` (states to rollout, m and rad) in both modes; IPOPT mode: ``ipopt_status``,
        ``bound_violation``.  RTI mode: ``qp_time`` (DAQP's own timer, s), ``qp_wall`` (wall time of
        the DAQP calls, s), ``lin_time`` (linearisation calls, s), ``qp_iterations``, ``step_norm``
        (inf-norm of the last input step), ``first_step_norm``, ``rti_status``, ``rti_steps``,
        ``compiled`` and ``fallback`` (``None`` or ``"ipopt"``, then ``ipopt_status``,
        ``ipopt_iterations``, ``ipopt_time``).
    """

    status: str
    success: bool
    solve_time: float
    iterations: int
    cost: float
    predicted: np.ndarray
    max_slack: float
    warm: bool
    solution: NMPCSolution
    details: Mapping[str, Any] = field(default_factory=dict)
