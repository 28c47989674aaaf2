"""Nonlinear MPC of unicycle robots with CasADi/IPOPT (SPEC section 7).

CasADi is an optional dependency (``pip install 'dmpc[nmpc]'``): importing this
package only needs numpy; CasADi is imported when a controller is built.

- :mod:`~dmpc.nmpc.unicycle`: kinematics, RK4 and exact discretisation, Minilab limits;
- :mod:`~dmpc.nmpc.controller`: :class:`UnicycleNMPC`, the per-agent NLP;
- :mod:`~dmpc.nmpc.fleet`: :func:`simulate_unicycles`, the synchronous loop of a team.
"""

from __future__ import annotations

from .controller import NMPCInfo, NMPCSettings, NMPCSolution, UnicycleNMPC
from .fleet import UnicycleAgent, UnicycleFleetResult, load_fleet_result, simulate_unicycles
from .unicycle import OMEGA_MAX, T_MINILAB, V_HARDWARE_MAX, V_SAFE, exact_step, rk4_step, rollout, unicycle_rhs

__all__ = [
    "OMEGA_MAX",
    "T_MINILAB",
    "V_HARDWARE_MAX",
    "V_SAFE",
    "NMPCInfo",
    "NMPCSettings",
    "NMPCSolution",
    "UnicycleAgent",
    "UnicycleFleetResult",
    "UnicycleNMPC",
    "exact_step",
    "load_fleet_result",
    "rk4_step",
    "rollout",
    "simulate_unicycles",
    "unicycle_rhs",
]
