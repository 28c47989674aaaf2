"""What a :class:`~dmpc.controllers.nmpc.UnicycleNMPC` agent does in a team (SPEC sections 4 and 7).

Each step ``k``, using only the messages broadcast at ``k`` (its neighbours'
positions and predicted poses, and the leader's preview when pinned), agent
``i`` builds its reference

    r_i(l) = ( sum_j a_ij (p_j(l) - delta_j) + b_i p_0(l) ) / ( sum_j a_ij + b_i ) + delta_i,   l = k+1..k+Hp

on positions (with the formation offsets ``delta``, world frame) and, for the
headings, the circular mean of its unicycle neighbours' (and the leader's)
headings, unwrapped next to its own; it solves its NLP with the avoidance
constraints against the predicted positions of the robots it avoids,
re-solves from other initial guesses when the solution still uses avoidance
slack (``restarts``), and applies the first input.  On a solver failure it
applies its shifted previous plan.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from operator import is_
from typing import TYPE_CHECKING, Any

import numpy as np

from ...errors import DMPCWarning
from ...plants.kinematics import rollout, rollouts
from ..contract import AgentData, Inbox, StepInfo

if TYPE_CHECKING:  # pragma: no cover
    from ...messages import StateMessage
    from .controller import NMPCInfo, NMPCSolution, UnicycleNMPC

__all__ = [
    "NMPCPlan",
    "NMPCReference",
    "NMPCWorkspace",
    "PlanBatch",
    "decide",
    "fallback",
    "reference",
    "stacked_states",
]

_new = object.__new__

#: Message kinds whose ``state`` is a pose ``(x, y, theta)`` (their headings enter the reference).
POSE_KINDS = frozenset({"unicycle-nmpc"})


@dataclass(frozen=True, slots=True)
class NMPCReference:
    """What an NMPC agent takes from its inbox: poses to track and robots to avoid.

    Attributes
    ----------
    poses : numpy.ndarray, shape (Hp, 3)
        Reference poses ``r_i(k+1..k+Hp)``.
    obstacles : numpy.ndarray, shape (M', Hp, 2), optional
        Predicted positions of the robots to avoid (``None``: none heard, or no avoidance).
    """

    poses: np.ndarray
    obstacles: np.ndarray | None = None


#: Share of an agent's decisions solved by the IPOPT fallback beyond which the RTI mode warns (once per agent).
FALLBACK_WARNING_SHARE = 0.5
#: Decisions an agent must have made before that share is judged.
FALLBACK_WARNING_AFTER = 20


class NMPCWorkspace:
    """One NMPC agent's memory: the last primal-dual solution (the next warm start) and its RTI fallback count."""

    __slots__ = ("decisions", "rti_fallbacks", "solution", "warned")

    def __init__(self) -> None:
        self.solution: NMPCSolution | None = None
        self.decisions = 0
        self.rti_fallbacks = 0
        self.warned = False

    def count(self, info: Any, agent_id: object) -> None:
        """Count a decision; warn once when most of this agent's RTI decisions needed the IPOPT fallback."""
        self.decisions += 1
        details = getattr(info, "details", None) or {}
        if details.get("fallback") == "ipopt":
            self.rti_fallbacks += 1
        share = self.rti_fallbacks / self.decisions
        if not self.warned and self.decisions >= FALLBACK_WARNING_AFTER and share > FALLBACK_WARNING_SHARE:
            self.warned = True
            warnings.warn(f"agent {agent_id}: {self.rti_fallbacks} of its {self.decisions} RTI decisions did not "
                          "converge and were solved by the IPOPT fallback (statuses 'rti_fallback_ipopt*'); the "
                          "RTI mode is not saving time here: the problem changes too much between samples",
                          DMPCWarning, stacklevel=3)  # fmt: skip


class PlanBatch:
    """Plans of one step of a team whose predicted states are rolled out together, on first use.

    The team RTI step (:class:`~dmpc.controllers.nmpc.team_rti.TeamRTI`) makes its agents' plans members of one
    batch (:meth:`plan`); the first plan whose :attr:`NMPCPlan.states` is read rolls out every member still
    without states in one call of :func:`~dmpc.plants.kinematics.rollouts` (the arithmetic of the per-plan
    rollout, on arrays over the members).  A member's shifted plan joins the batch's successor, so the
    plans broadcast one step later are rolled out together too (their inputs, the shifted ones, formed
    there in one array operation: from the team's array of inputs itself when the batch was told it
    (:attr:`source`) and the shifted plans' parents are its rows, in order).
    """

    __slots__ = ("_next", "plans", "rolled", "source")

    def __init__(self) -> None:
        self.plans: list[NMPCPlan] = []
        self._next: PlanBatch | None = None
        #: ``(rows, array)``: the members' inputs are the rows ``rows`` (the views ``list(array)`` made) of one
        #: array (K, Hp, 2); ``None`` when not known.
        self.source: tuple[list[np.ndarray], np.ndarray] | None = None
        #: ``(members, X)``: when one fill rolled out every member, the members in order and their states
        #: (K, Hp, 3), each member's :attr:`NMPCPlan.states` its row; ``None`` otherwise.
        self.rolled: tuple[list[NMPCPlan], np.ndarray] | None = None

    def plan(self, ctrl: UnicycleNMPC, x: np.ndarray, inputs: np.ndarray, first: np.ndarray) -> NMPCPlan:
        """Return the member ``NMPCPlan(ctrl, x, inputs, self)`` whose first input is ``first`` (read-only).

        ``first`` holds the values of ``inputs[0]`` (the team step computes the first inputs once, for all).
        """
        plan = _new(NMPCPlan)
        plan.ctrl, plan.x, plan._inputs, plan._parent, plan._first, plan._states, plan._batch = \
            ctrl, x, inputs, None, first, None, self  # fmt: skip
        self.plans.append(plan)
        return plan

    def successor(self) -> PlanBatch:
        """Return the batch of the members' shifted plans."""
        if self._next is None:
            self._next = PlanBatch()
        return self._next

    def fill(self) -> None:
        """Roll out every member without states, in one call; the batch then lets go of them."""
        members = self.plans
        pending = [p for p in members if p._states is None]
        self.plans = []
        if not pending:
            return
        lazy = [p for p in pending if p._inputs is None]  # shifted plans whose inputs were not read yet
        U = None
        if lazy:  # their parents' inputs, shifted in one operation
            parents = [p._parent for p in lazy]
            inputs = [q._inputs if q._inputs is not None else q.inputs for q in parents]  # type: ignore[union-attr]
            U = _shift_rows_of(parents[0]._batch, inputs)  # type: ignore[union-attr]
            for p, inputs in zip(lazy, U):
                p._inputs, p._parent = inputs, None
        if len(lazy) < len(pending):
            U = np.array([p._inputs for p in pending], dtype=float)
        ctrl = pending[0].ctrl
        X = rollouts(np.array([p.x for p in pending], dtype=float), U, ctrl.T, ctrl.settings.substeps)
        for p, Xi in zip(pending, X):
            p._states = Xi
        if len(pending) == len(members):
            self.rolled = (pending, X)


def stacked_states(plans: Sequence[Any]) -> np.ndarray | None:
    """Return the states (K, Hp, 3) of ``plans`` as one array when that array is at hand, else ``None``.

    At hand: ``plans`` are, in order, every member of one :class:`PlanBatch` rolled out by one fill (the
    array is that rollout, each plan's :attr:`~NMPCPlan.states` its row: the same numbers as stacking them).
    """
    first = plans[0] if plans else None
    batch = first._batch if type(first) is NMPCPlan else None
    rolled = None if batch is None else batch.rolled
    if rolled is None or len(rolled[0]) != len(plans) or not all(map(is_, plans, rolled[0])):
        return None
    return rolled[1]


def _shift_rows_of(batch: PlanBatch | None, inputs: list[np.ndarray]) -> np.ndarray:
    """Return the inputs ``inputs`` (each (Hp, 2)) stacked and shifted one step: ``[U[1:], U[-1]]`` of each.

    When they are the rows of ``batch``'s :attr:`~PlanBatch.source` array, in order (the same objects), that
    array is shifted itself (the same numbers as stacking its rows: copies of the same values).
    """
    source = None if batch is None else batch.source
    if source is not None and len(source[0]) == len(inputs) and all(map(is_, inputs, source[0])):
        U = source[1]
    else:
        U = np.array(inputs, dtype=float)
    return np.concatenate((U[:, 1:], U[:, -1:]), axis=1)


class NMPCPlan:
    """Inputs ``U`` (Hp, 2) of one NMPC decision from pose ``x``.

    ``states`` is the RK4 rollout of ``U`` from ``x`` (the controller's
    prediction model), computed on first use (for all the members of its
    :class:`PlanBatch` at once when it has one); ``shifted`` drops the first
    input and repeats the last (formed on first use too); ``first_input`` is
    computed once (read-only).
    """

    __slots__ = ("_batch", "_first", "_inputs", "_parent", "_states", "ctrl", "x")

    def __init__(self, ctrl: UnicycleNMPC, x: np.ndarray, inputs: np.ndarray | None, batch: PlanBatch | None = None):
        self.ctrl = ctrl
        self.x = x
        self._inputs: np.ndarray | None = inputs  # None for a shifted plan until read: its parent's, shifted
        self._parent: NMPCPlan | None = None
        self._first: np.ndarray | None = None
        self._states: np.ndarray | None = None
        self._batch = batch
        if batch is not None:
            batch.plans.append(self)

    @property
    def inputs(self) -> np.ndarray:
        """Planned inputs ``u(k..k+Hp-1)`` (Hp, 2)."""
        return self._inputs if self._inputs is not None else self._form_inputs()

    def _form_inputs(self) -> np.ndarray:
        """Form a shifted plan's inputs from its parent's (once; the link to the parent is dropped)."""
        self._inputs, self._parent = _shift_inputs(self._parent.inputs), None  # type: ignore[union-attr]
        return self._inputs

    @property
    def first_input(self) -> np.ndarray:
        """``(v, omega)`` applied now (2,), computed once (read-only)."""
        if self._first is None:
            first = self.inputs[0].copy()
            first.setflags(write=False)
            self._first = first
        return self._first

    @property
    def states(self) -> np.ndarray:
        """Predicted poses ``x(k+1..k+Hp)`` (Hp, 3)."""
        if self._states is None:
            if self._batch is not None:
                self._batch.fill()
            if self._states is None:
                self._states = rollout(self.x, self.inputs, self.ctrl.T, self.ctrl.settings.substeps)
        return self._states

    def shifted(self, x: np.ndarray, u_prev: np.ndarray) -> NMPCPlan:
        """Return the plan one step later from pose ``x``: ``[U[1:], U[-1]]`` (in its batch's successor)."""
        if self._inputs is None:  # shifted twice before a read: this plan's inputs now (the chain stays one link)
            self._form_inputs()
        # NMPCPlan(self.ctrl, x, None, successor) with its parent set, the slots set at once
        plan = _new(NMPCPlan)
        batch = self._batch
        if batch is not None:
            batch = batch.successor()
            batch.plans.append(plan)
        plan.ctrl, plan.x, plan._inputs, plan._parent, plan._first, plan._states, plan._batch = \
            self.ctrl, x, None, self, None, None, batch  # fmt: skip
        return plan


def _shift_inputs(U: np.ndarray) -> np.ndarray:
    """Return the inputs ``U`` (Hp, 2) one step later: ``[U[1:], U[-1]]``."""
    return np.concatenate((U[1:], U[-1:]))


def _poses(message: StateMessage, Hp: int) -> np.ndarray:
    """Return the sender's predicted poses (Hp, 3), truncated or held to ``Hp``, or its pose held over the horizon."""
    plan = message.plan_array
    if plan is not None and plan.ndim == 2 and plan.shape[1] == 3 and plan.shape[0] > 0:
        if plan.shape[0] == Hp:
            return plan
        return plan[np.minimum(np.arange(Hp), plan.shape[0] - 1)]  # another horizon: truncate or hold the last
    return np.tile(message.state_array, (Hp, 1))


def _positions(message: StateMessage, Hp: int) -> np.ndarray:
    """Return the sender's predicted positions (Hp, 2) (its outputs), or its position held."""
    if message.kind in POSE_KINDS or message.output is None:
        return _poses(message, Hp)[:, :2]
    plan = message.output_plan_array
    if plan is not None and plan.shape[0] > 0:
        return plan[np.minimum(np.arange(Hp), plan.shape[0] - 1)]
    return np.tile(message.output_array, (Hp, 1))


def reference(ctrl: UnicycleNMPC, agent: AgentData, inbox: Inbox) -> NMPCReference:
    """Return the reference poses ``r_i(k+1..k+Hp)`` and the obstacles (see the module docstring).

    Without neighbours and leader the reference is the agent's own predicted
    path (it holds its course).
    """
    obstacles = None
    if ctrl.M and inbox.obstacles:
        obstacles = np.stack([_positions(m, ctrl.Hp) for m in inbox.obstacles.values()])
    poses = _poses_reference(ctrl, agent, inbox)
    if ctrl.settings.keep_right > 0 and obstacles is not None:
        poses = _keep_right(ctrl, agent.x, poses, obstacles[:, 0, :])
    return NMPCReference(poses, obstacles)


def _keep_right(ctrl: UnicycleNMPC, x: np.ndarray, poses: np.ndarray, others: np.ndarray) -> np.ndarray:
    """Shift the reference positions ``keep_right`` m to the right of the heading while a robot is close ahead."""
    heading = np.array([np.cos(x[2]), np.sin(x[2])])
    rel = others - x[:2]
    close_ahead = (rel @ heading > 0) & (np.linalg.norm(rel, axis=1) < ctrl.settings.keep_right_range)
    if not np.any(close_ahead):
        return poses
    out = poses.copy()
    out[:, :2] += ctrl.settings.keep_right * np.array([heading[1], -heading[0]])
    return out


def _poses_reference(ctrl: UnicycleNMPC, agent: AgentData, inbox: Inbox) -> np.ndarray:
    Hp = ctrl.Hp
    own = agent.plan.states if agent.plan is not None else np.tile(agent.x, (Hp, 1))
    offsets = agent.offsets
    pos = np.zeros((Hp, 2))
    cs = np.zeros((Hp, 2))
    total = 0.0
    headings = False
    for j, (a_ij, msg) in inbox.neighbors.items():
        pos += a_ij * (_positions(msg, Hp) - (0.0 if offsets is None else offsets[j]))
        if msg.kind in POSE_KINDS:
            th = _poses(msg, Hp)[:, 2]
            cs += a_ij * np.column_stack([np.cos(th), np.sin(th)])
            headings = True
        total += a_ij
    leader = inbox.leader
    if leader is not None and agent.pinning > 0:
        traj = _poses(leader, Hp) if leader.state_array.size == 3 else None
        pos += agent.pinning * (traj[:, :2] if traj is not None else _positions(leader, Hp))
        if traj is not None:
            cs += agent.pinning * np.column_stack([np.cos(traj[:, 2]), np.sin(traj[:, 2])])
            headings = True
        total += agent.pinning
    if total == 0.0:
        return own
    pos = pos / total + (0.0 if offsets is None else offsets[agent.id])
    if not headings:  # no unicycle among the sources: keep the agent's own predicted headings
        return np.column_stack([pos, own[:, 2]])
    heading = np.unwrap(np.arctan2(cs[:, 1], cs[:, 0]))
    # Unwrap along the horizon, then put the first heading within pi of the agent's own.
    heading = heading - 2 * np.pi * np.round((heading[0] - agent.x[2]) / (2 * np.pi))
    return np.column_stack([pos, heading])


def input_reference(ctrl: UnicycleNMPC, x: np.ndarray, ref: np.ndarray) -> np.ndarray | None:
    """Feedforward ``(v, omega)`` (Hp, 2) implied by the reference path, clipped to the bounds."""
    s = ctrl.settings
    if not s.feedforward:
        return None
    Hp = ref.shape[0]
    d = np.empty((Hp, 3))  # differences along the reference over T; the first repeats the second
    if Hp > 1:
        np.subtract(ref[1:], ref[:-1], out=d[1:])
        d[0] = d[1]
    else:
        d[:] = 0.0
    d /= ctrl.T
    th = ref[:, 2]
    out = np.empty((Hp, 2))
    np.multiply(d[:, 0], np.cos(th), out=out[:, 0])
    out[:, 0] += d[:, 1] * np.sin(th)
    out[:, 1] = d[:, 2]
    return np.clip(out, s.u_lower, s.u_upper, out=out)


def decide(ctrl: UnicycleNMPC, agent: AgentData, reference: NMPCReference) -> tuple[NMPCPlan | None, StepInfo]:
    """Solve the agent's NLP (with restarts), keeping its warm start in its workspace."""
    s = ctrl.settings
    ws: NMPCWorkspace = agent.workspace
    ref, neighbors = reference.poses, reference.obstacles
    warm = ctrl.shift(ws.solution, agent.x) if (s.warm_start and ws.solution is not None) else None
    own = agent.plan.states[:, :2] if (s.consistency > 0 and agent.plan is not None) else None
    kw = dict(u_prev=agent.u_prev, u_ref=input_reference(ctrl, agent.x, ref), neighbors=neighbors, own_plan=own,
              consistency=s.consistency)  # fmt: skip
    U, info = ctrl.solve(agent.x, ref, warm_start=warm, **kw)
    if s.restarts and neighbors is not None and info.max_slack > s.slack_tol:
        U, info = _restart(ctrl, agent, ref, U, info, kw)
    # A failed solve keeps the previous (shifted) point as the next warm start.
    ws.solution = info.solution if info.success else warm
    ws.count(info, agent.id)
    extras = {"reference": ref[0].copy(), "slack": info.max_slack}
    step = StepInfo(info.status, info.success, info.solve_time, info.iterations, extras, info)
    return (NMPCPlan(ctrl, agent.x, U) if info.success else None), step


def _restart(
    ctrl: UnicycleNMPC, agent: AgentData, ref: np.ndarray, U: np.ndarray, info: NMPCInfo, kw: dict[str, Any]
) -> tuple[np.ndarray, NMPCInfo]:
    """Re-solve from a straight and two swerving guesses; keep the cheapest successful solution.

    A warm start that passes a neighbour on one side cannot cross over to the
    other side without violating the avoidance constraint, so IPOPT can stop
    in a local minimum with positive slack; other initial guesses often find a
    collision-free one.  Solve times and iterations add up.
    """
    s = ctrl.settings
    v = float(np.clip(max(agent.u_prev[0], 0.5 * s.v_bounds[1]), *s.v_bounds))
    total_time, total_iter = info.solve_time, info.iterations
    best = (U, info)
    for w in (0.0, 0.5 * s.omega_bounds[1], 0.5 * s.omega_bounds[0]):
        guess = ctrl.guess_from_inputs(agent.x, np.tile([v, w], (ctrl.Hp, 1)))
        U2, i2 = ctrl.solve(agent.x, ref, warm_start=guess, **kw)
        total_time += i2.solve_time
        total_iter += i2.iterations
        b_info = best[1]
        better_slack = i2.max_slack < b_info.max_slack - 1e-9
        if i2.success and (not b_info.success or better_slack or (i2.max_slack <= s.slack_tol
                                                                  and i2.cost < b_info.cost)):  # fmt: skip
            best = (U2, i2)
    U, info = best
    return U, replace(info, solve_time=total_time, iterations=total_iter)


def fallback(ctrl: UnicycleNMPC, agent: AgentData) -> NMPCPlan:
    """Return the previous plan shifted by one step, or a stop within the rate bounds when there is none."""
    if agent.plan is not None:
        return agent.plan
    s = ctrl.settings
    u = agent.u_prev + np.clip(-agent.u_prev, s.du_lower, s.du_upper)
    return NMPCPlan(ctrl, agent.x, np.tile(np.clip(u, s.u_lower, s.u_upper), (ctrl.Hp, 1)))
