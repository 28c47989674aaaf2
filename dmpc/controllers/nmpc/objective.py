"""The NLP's parameter vector and cost, written once for IPOPT, the RTI iteration and the status checks.

The cost of :mod:`~dmpc.controllers.nmpc.controller` (weights ``Q``, ``Qf``, ``R``, ``S``, the
consistency term and the slack penalty ``rho_1 sum s + rho_2 sum s^2``) is built here from CasADi
symbols, for two uses:

- the NLP solved by IPOPT (states and slacks as decision variables or the RK4 rollout);
- the **true cost** of a plan: its inputs ``U`` rolled out from the measured pose through the
  controller's RK4 model, the avoidance slacks eliminated (``s = max(0, -a_j h_j(p))``, the smallest
  slack the soft constraint admits).  This is what a plan costs when it is applied, whatever point
  the solver stopped at; every reported cost is this number (:func:`true_cost_function`).

Parameter vector ``p`` (the layout of ``UnicycleNMPC._parameters``)::

    [x(k) (3), u(k-1) (2), ref (Hp, 3), u_ref (Hp, 2), neighbours (M, Hp, 2), active (M), own plan (Hp, 2), c (1)]
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ...plants.kinematics import casadi_rk4

if TYPE_CHECKING:  # pragma: no cover
    from .controller import NMPCSettings

__all__ = ["objective", "parameter_offsets", "parameter_symbols", "true_cost_function", "weight_values"]


def parameter_offsets(Hp: int, M: int) -> tuple[int, ...]:
    """Offsets of the blocks of the parameter vector (pose, u_prev, ref, u_ref, neighbours, active, own, c, end)."""
    return tuple(int(v) for v in np.cumsum([0, 3, 2, 3 * Hp, 2 * Hp, 2 * M * Hp, M, 2 * Hp, 1]))


def parameter_symbols(Hp: int, M: int) -> tuple[Any, dict[str, Any]]:
    """Return the CasADi parameter vector ``p`` and its named blocks."""
    import casadi as ca

    blocks = {
        "x0": ca.SX.sym("x0", 3),
        "u_prev": ca.SX.sym("u_prev", 2),
        "ref": ca.SX.sym("ref", 3 * Hp),  # (Hp, 3) C order
        "u_ref": ca.SX.sym("u_ref", 2 * Hp),  # (Hp, 2) C order
        "nb": ca.SX.sym("nb", 2 * M * Hp),  # (M, Hp, 2) C order
        "active": ca.SX.sym("active", M),
        "own": ca.SX.sym("own_plan", 2 * Hp),  # (Hp, 2) C order: positions this agent broadcast
        "cw": ca.SX.sym("consistency", 1),
    }
    return ca.vertcat(*blocks.values()), blocks


def avoidance_residuals(
    settings: NMPCSettings, M: int, X: list[Any], blocks: dict[str, Any], d2: Any = None
) -> list[list[Any]]:
    """Return ``a_j (|p_{k+1} - q_{j,k}|^2 - d2)`` for the stages ``k`` and slots ``j``, ``d2 = (d_min + margin)^2``."""
    if not M:
        return []
    Hp = len(X) - 1
    if d2 is None:
        d2 = (settings.collision_radius + settings.collision_margin) ** 2
    nb, act = blocks["nb"], blocks["active"]
    out = []
    for k in range(Hp):
        row = []
        for j in range(M):
            base = 2 * (j * Hp + k)
            dx = X[k + 1][0] - nb[base]
            dy = X[k + 1][1] - nb[base + 1]
            row.append(act[j] * (dx**2 + dy**2 - d2))
        out.append(row)
    return out


def weight_values(settings: NMPCSettings) -> np.ndarray:
    """Return the vector ``w`` of :func:`true_cost_function`.

    ``Q, Qf, R, S`` (column-major), ``rho_1, rho_2`` and ``(d_min + margin)^2`` (0 without avoidance), (29,).
    """
    s = settings
    d2 = 0.0 if s.collision_radius is None else (s.collision_radius + s.collision_margin) ** 2
    return np.concatenate([s.Q.T.reshape(-1), s.Qf.T.reshape(-1), s.R.T.reshape(-1), s.S.T.reshape(-1),
                           [s.slack_weight, 0.1 * s.slack_weight, d2]])  # fmt: skip


def _weight_symbols(w: Any) -> dict[str, Any]:
    import casadi as ca

    return {"Q": ca.reshape(w[0:9], 3, 3), "Qf": ca.reshape(w[9:18], 3, 3), "R": ca.reshape(w[18:22], 2, 2),
            "S": ca.reshape(w[22:26], 2, 2), "rho1": w[26], "rho2": w[27], "d2": w[28]}  # fmt: skip


def objective(
    settings: NMPCSettings, X: list[Any], U: list[Any], slack: list[list[Any]], blocks: dict[str, Any],
    weights: dict[str, Any] | None = None,
) -> Any:  # fmt: skip
    """Return the NLP cost of the poses ``X_0..X_Hp``, inputs ``U_0..U_{Hp-1}`` and slacks ``slack[k][j]``.

    ``weights`` (symbols of :func:`true_cost_function`) replaces the settings' numeric weights.
    """
    import casadi as ca

    s = settings
    Hp = len(U)
    ref, uref, up, own, cw = blocks["ref"], blocks["u_ref"], blocks["u_prev"], blocks["own"], blocks["cw"]
    if weights is None:
        Q, R, Qf, Sw = (ca.DM(a) for a in (s.Q, s.R, s.Qf, s.S))
        rho1, rho2 = s.slack_weight, 0.1 * s.slack_weight
    else:
        Q, R, Qf, Sw, rho1, rho2 = (weights[k] for k in ("Q", "R", "Qf", "S", "rho1", "rho2"))
    J = 0
    for k in range(1, Hp + 1):
        e = X[k] - ref[3 * (k - 1) : 3 * k]
        J += ca.bilin(Qf if k == Hp else Q, e, e)
    for k in range(Hp):
        du = U[k] - uref[2 * k : 2 * k + 2]
        dd = U[k] - (up if k == 0 else U[k - 1])
        J += ca.bilin(R, du, du) + ca.bilin(Sw, dd, dd)
    for k in range(1, Hp):
        dp = X[k][:2] - own[2 * (k - 1) : 2 * k]
        J += cw * ca.sumsqr(dp)
    flat = [v for row in slack for v in row]
    if flat:
        sv = ca.vertcat(*flat)
        J += rho1 * ca.sum1(sv) + rho2 * ca.sumsqr(sv)
    return J


def true_cost_function(settings: NMPCSettings, M: int) -> Any:
    """Return ``f(U (2, Hp), p, w) -> (X (3, Hp), J, S (M, Hp))``: rollout, true cost and slacks of a plan.

    ``X`` is the RK4 rollout of ``U`` from the pose in ``p`` (the controller's prediction model,
    ``X_1..X_Hp``), ``S`` the eliminated avoidance slacks ``max(0, -a_j h_j)`` and ``J`` the NLP cost of
    ``(X, U, S)`` with the weights ``w`` (:func:`weight_values`; inputs rather than constants, so that one
    compiled function serves every weighting).  Column ``k`` of ``U`` is the input ``U_k`` (a numpy
    (Hp, 2) array in C order has this layout).
    """
    import casadi as ca

    Hp = settings.Hp
    F = casadi_rk4(settings.T, settings.substeps)
    p, blocks = parameter_symbols(Hp, M)
    Um = ca.SX.sym("U", 2, Hp)
    U = [Um[:, k] for k in range(Hp)]
    X = [blocks["x0"]]
    for k in range(Hp):
        X.append(F(X[k], U[k]))
    w = ca.SX.sym("w", 29)
    ws = _weight_symbols(w)
    slack = [[ca.fmax(0, -h) for h in row] for row in avoidance_residuals(settings, M, X, blocks, ws["d2"])]
    J = objective(settings, X, U, slack, blocks, ws)
    S = ca.horzcat(*[ca.vertcat(*row) for row in slack]) if M else ca.SX(0, Hp)
    return ca.Function(f"dmpc_nmpc_true_cost_h{Hp}_m{M}", [Um, p, w], [ca.horzcat(*X[1:]), J, ca.densify(S)])
