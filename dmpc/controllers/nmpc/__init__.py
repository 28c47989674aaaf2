"""Nonlinear MPC of unicycle robots with CasADi/IPOPT (SPEC section 7).

CasADi is an optional dependency (``pip install 'dmpc[nmpc]'``): importing this
package only needs numpy; CasADi is imported when a controller is built.

- :mod:`~dmpc.plants.kinematics`: kinematics, RK4 and exact discretisation, Minilab limits;
- :mod:`~dmpc.controllers.nmpc.controller`: :class:`UnicycleNMPC`, the per-agent NLP and its Controller contract;
- :mod:`~dmpc.controllers.nmpc.team`: what an agent does in a team (reference, restarts, plan, fallback);
- :mod:`~dmpc.controllers.nmpc.result`: :class:`UnicycleResult`, the result kind of NMPC teams.

Teams run in the one loop, :func:`dmpc.simulate`.
"""

from __future__ import annotations

from ...plants.kinematics import (
    OMEGA_MAX,
    T_MINILAB,
    V_HARDWARE_MAX,
    V_SAFE,
    exact_step,
    rk4_step,
    rollout,
    unicycle_rhs,
)
from .controller import NMPCInfo, NMPCSettings, NMPCSolution, UnicycleNMPC
from .result import UnicycleResult, plot_paths
from .team import NMPCPlan, NMPCReference, NMPCWorkspace

__all__ = [
    "OMEGA_MAX",
    "T_MINILAB",
    "V_HARDWARE_MAX",
    "V_SAFE",
    "NMPCInfo",
    "NMPCPlan",
    "NMPCReference",
    "NMPCSettings",
    "NMPCSolution",
    "NMPCWorkspace",
    "UnicycleNMPC",
    "UnicycleResult",
    "exact_step",
    "plot_paths",
    "rk4_step",
    "rollout",
    "unicycle_rhs",
]
