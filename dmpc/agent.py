"""One agent: its state, controller, solver workspace and last plan.

An agent sees the rest of the team only through the messages it receives;
the same class runs in the in-process simulator and over a network.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .messages import StateMessage
from .mpc.condensed import CondensedMPC, SolveInfo
from .mpc.reference import consensus_reference
from .validation import as_array


@dataclass(frozen=True)
class StepRecord:
    """What one agent did at one step.

    Attributes
    ----------
    u, du : numpy.ndarray, shape (m,)
        Applied input and its increment ``u(k) - u(k-1)``.
    status : str
        Solver status of this step's QP.
    solve_time : float
        Seconds inside the solver.
    iterations : int
        Solver iterations.
    fallback : bool
        Whether the shifted previous plan (or a held input) was applied
        because the solver failed.
    """

    u: np.ndarray
    du: np.ndarray
    status: str
    solve_time: float
    iterations: int
    fallback: bool


class Agent:
    """A DMPC agent.

    Parameters
    ----------
    agent_id : int
        Index of the agent in the team (0..N-1).
    controller : CondensedMPC
        The agent's controller (may be shared between agents: the solver
        workspace is the agent's own).
    x0 : array_like, shape (n,)
        Initial state.
    u0 : array_like, shape (m,), optional
        Input applied before the first step (``u(-1)``), zero by default.
    solver : str
        Backend name for this agent's workspace.
    solver_settings : dict, optional
        Backend settings.
    pinning : float
        Leader pinning weight ``b_i`` (0 if the agent does not hear the leader).
    exchange : {"state", "plan"}
        Reference from received states (thesis (3.14), held over the
        horizon) or from received predicted trajectories, per prediction step.
    """

    def __init__(
        self,
        agent_id: int,
        controller: CondensedMPC,
        x0: object,
        u0: object = None,
        solver: str = "osqp",
        solver_settings: dict | None = None,
        pinning: float = 0.0,
        exchange: str = "state",
        estimate_disturbance: bool = False,
    ):
        self.id = int(agent_id)
        self.controller = controller
        self.x = as_array(f"x0[{agent_id}]", x0, (controller.n,)).copy()
        self.u_prev = np.zeros(controller.m) if u0 is None else as_array(f"u0[{agent_id}]", u0, (controller.m,)).copy()
        self.pinning = float(pinning)
        self.exchange = exchange
        self.estimate_disturbance = bool(estimate_disturbance)
        self.d_hat = np.zeros(controller.m)
        self._B_pinv = np.linalg.pinv(controller.model.B)
        self.plan: np.ndarray | None = None
        self.workspace = controller.workspace(solver, **(solver_settings or {})) if solver != "batched" else None
        self.step_count = 0

    def message(self, step: int, time: float = 0.0, with_plan: bool = False) -> StateMessage:
        """Return the broadcast of the current state (optionally with the predicted states)."""
        plan = self.predicted_states() if with_plan and self.plan is not None else None
        return StateMessage.from_arrays(self.id, step, self.x, plan, time)

    def predicted_states(self) -> np.ndarray:
        """Return ``x(k+1..k+Hp)`` (Hp, n) predicted from the current state and the remaining (shifted) plan."""
        if self.plan is None:
            raise RuntimeError("no plan yet: the agent has not decided any step")
        return self.controller.predict(self.x, self.u_prev, self.controller.shifted_plan(self.plan))

    def reference(
        self, inbox: Mapping[int, tuple[float, StateMessage]], leader: StateMessage | None = None
    ) -> np.ndarray:
        """Build the reference from received messages.

        Parameters
        ----------
        inbox : mapping of int to (float, StateMessage)
            For each in-neighbour ``j``: the weight ``a_ij`` and its newest message.
        leader : StateMessage, optional
            The leader's message; its ``plan`` (future leader states) is used
            when present and the agent is pinned.
        """
        mpc = self.controller
        msgs = [m for _, m in inbox.values()]
        weights = np.array([w for w, _ in inbox.values()])
        target = None
        if leader is not None and self.pinning > 0.0:
            plan = leader.plan_array
            target = plan if plan is not None and plan.shape[0] == mpc.Hp else leader.state_array
        if self.exchange == "plan":
            # Reference per prediction step, from predicted trajectories (current state tiled when none yet).
            own = self.predicted_states() if self.plan is not None else np.tile(self.x, (mpc.Hp, 1))
            states = np.stack([_trajectory(m, mpc.Hp) for m in msgs]) if msgs else np.zeros((0, mpc.Hp, mpc.n))
        else:
            own = self.x
            states = np.vstack([m.state_array for m in msgs]) if msgs else np.zeros((0, mpc.n))
            if target is not None and target.ndim == 2:
                own, states = np.tile(own, (mpc.Hp, 1)), np.repeat(states[:, None, :], mpc.Hp, axis=1)
        return consensus_reference(own, states, weights, target, self.pinning)

    def problem(self, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return this step's QP vectors ``(q, l, u)`` for reference ``ref``."""
        mpc = self.controller
        d_hat = self.d_hat if self.estimate_disturbance else None
        return mpc.step_vectors(self.x, self.u_prev, np.asarray(ref, dtype=float), d_hat)

    def decide(
        self,
        inbox: Mapping[int, tuple[float, StateMessage]],
        leader: StateMessage | None = None,
        disturbance: np.ndarray | None = None,
    ) -> StepRecord:
        """Solve this step's QP with the agent's own workspace, apply the input, advance the state."""
        if self.workspace is None:
            raise RuntimeError("agent was built with solver='batched'; the scheduler solves its QPs")
        q, lo, hi = self.problem(self.reference(inbox, leader))
        plan, info = self.workspace.solve_vectors(q, lo, hi)
        return self.commit(plan, info, disturbance)

    def commit(self, plan: np.ndarray, info: SolveInfo, disturbance: np.ndarray | None = None) -> StepRecord:
        """Apply a solved plan, or the safe fallback when the solve failed, and advance the state.

        The fallback is the previous plan shifted by one step (incremental:
        its next increment; positional: its next input), or the held input
        when there is no previous plan.  ``disturbance`` (m,) is an unknown
        matched input added by the plant, ``x+ = A x + B (u + d)``.
        """
        mpc = self.controller
        fallback = not info.found or not np.all(np.isfinite(plan))
        if fallback:
            plan = mpc.shifted_plan(self.plan) if self.plan is not None else self._hold_plan()
        u = mpc.first_input(self.u_prev, plan)
        du = u - self.u_prev
        self.plan = plan
        x_next = mpc.model.step(self.x, u if disturbance is None else u + disturbance)
        if self.estimate_disturbance:
            self.d_hat = self._B_pinv @ (x_next - mpc.model.step(self.x, u))
        self.x = x_next
        self.u_prev = u
        self.step_count += 1
        return StepRecord(u, du, info.status, info.solve_time, info.iterations, fallback)

    def _hold_plan(self) -> np.ndarray:
        mpc = self.controller
        if mpc.form == "incremental":
            return np.zeros((mpc.Hu, mpc.m))
        return np.tile(self.u_prev, (mpc.Hu, 1))


def _trajectory(message: StateMessage, Hp: int) -> np.ndarray:
    """Return the sender's predicted states (Hp, n), or its state held over the horizon."""
    plan = message.plan_array
    if plan is not None and plan.shape[0] == Hp:
        return plan
    return np.tile(message.state_array, (Hp, 1))
