"""The default ``osqp`` backend on the thesis scenarios: first move against exact DAQP, in closed loop.

Each scenario (single and double integrator from the thesis's initial
conditions, Hp = 3, 6, 9, Hu = 2, ``|u| <= 20``, ``|du| <= 5``, the switching
graphs G1 -> G2 -> G3) runs through :func:`dmpc.simulate` with
``solver="osqp"`` and its defaults, as a user's run would; a hook solves every
agent's QP of every step again with raw ``daqp.solve`` at
``primal_tol = 1e-12`` and compares the first move.  The requirement is 1e-4.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import models
from ..agent import Agent, Decision
from ..controllers.mpc import CondensedMPC
from ..scheduler import simulate
from .sets import DI_X0, SI_X0, thesis_topology

__all__ = ["REQUIREMENT", "first_move_errors_thesis"]

#: Largest acceptable first-move error.
REQUIREMENT = 1e-4


class _FirstMoveCheck:
    """Hook: the largest ``|z[:m] - z_DAQP[:m]|`` over every decision, and the fallbacks."""

    def __init__(self) -> None:
        self.error = 0.0
        self.qps = 0
        self.fallbacks = 0

    def __call__(self, step: int, agent: Agent, decision: Decision) -> None:
        import daqp

        mpc: CondensedMPC = agent.controller
        detail = decision.info.detail
        q, lo, hi = detail.vectors
        exact = np.asarray(daqp.solve(mpc.P, q, mpc.C, hi, lo, primal_tol=1e-12)[0])
        self.qps += 1
        if decision.fallback:
            self.fallbacks += 1
            self.error = float("inf")
        else:
            self.error = max(self.error, float(np.max(np.abs(detail.z[: mpc.m] - exact[: mpc.m]))))


def first_move_errors_thesis(steps: int = 150, horizons: tuple[int, ...] = (3, 6, 9)) -> list[dict[str, Any]]:
    """Run the thesis scenarios with the default ``osqp`` backend and check every first move against DAQP.

    Parameters
    ----------
    steps : int
        Closed-loop steps per run.
    horizons : tuple of int
        Prediction horizons (``Hu = 2``).

    Returns
    -------
    list of dict
        Per scenario and Hp: ``qps`` (agent decisions checked),
        ``max_first_move_error`` (``inf`` if a solve failed), ``fallbacks``.
    """
    out = []
    cases = (("single integrator", models.single_integrator(0.1, 1), SI_X0),
             ("double integrator", models.double_integrator(0.1, 1, output="state"), DI_X0))  # fmt: skip
    for label, model, x0 in cases:
        for Hp in horizons:
            mpc = CondensedMPC(model, Hp, 2, u_bounds=(-20.0, 20.0), du_bounds=(-5.0, 5.0))
            check = _FirstMoveCheck()
            simulate(mpc, thesis_topology(), x0, steps, {"solver": "osqp"}, hooks=[check], progress=False)
            out.append({"scenario": label, "Hp": Hp, "Hu": 2, "qps": check.qps,
                        "max_first_move_error": check.error, "fallbacks": check.fallbacks})  # fmt: skip
    return out
