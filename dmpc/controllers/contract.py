"""The contract between one agent's controller and the team loop.

Every controller kind (:class:`~dmpc.controllers.mpc.CondensedMPC` in both
forms, :class:`~dmpc.controllers.nmpc.UnicycleNMPC`, the sampled-data
fixed-time agents of :mod:`dmpc.fixedtime.agents`) implements
:class:`Controller`; the loop (:func:`dmpc.simulate`, and each process of
:mod:`dmpc.runtime`) only ever calls the methods below.  A controller is a
shared, immutable *problem description*; everything that changes from step to
step (the state, the previous input, the last plan, the solver workspace, an
estimator's memory) is the agent's :class:`AgentData`, so one controller can
serve many agents.  A controller reads only that data and its :class:`Inbox`:
it never sees the loop, so it runs without it (a test, a runtime process, the
array engine feeding it rows of its arrays).  The loop's
:class:`~dmpc.agent.Agent` is this data plus the loop's own methods.

One step of agent ``i`` at ``k`` (SPEC section 4), ``agent`` its :class:`AgentData`::

    ref  = controller.reference(agent, inbox)           # from the messages of step k only
    plan, info = controller.decide(agent, ref)          # solve; plan is None when the solve failed
    decision = settle(controller, agent, ref, plan, info)   # the plan, or controller.fallback(agent)
    u    = decision.plan.first_input                    # applied by the plant over [kT, (k+1)T)
    ...  plant advances every agent ...
    controller.observe(agent, u, x_next)                # estimators (optional)
    agent.plan = decision.plan.shifted(x_next, u)       # what is broadcast and the next fallback

The shapes below use ``n`` (state), ``m`` (input), ``p`` (shared output: the
quantity the team agrees on) and ``Hp`` (prediction horizon of the plans).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from ..validation import FLOAT64

if TYPE_CHECKING:  # pragma: no cover
    from ..messages import StateMessage
    from ..plants.base import AgentPlant

__all__ = ["NONFINITE_STATUS", "AgentData", "Controller", "Decision", "Inbox", "Plan", "StepInfo", "settle"]

#: The status of a decision whose own inputs were not finite or overflowed (a reference, a QP vector):
#: the loop applies its non-finite policy (``on_nonfinite``) to the agent instead of a silent fallback.
NONFINITE_STATUS = "non-finite input"


@runtime_checkable
class Plan(Protocol):
    """What a controller decided for one agent at one step (in the spirit of qpmpc's ``Plan``).

    Attributes
    ----------
    first_input : numpy.ndarray, shape (m,)
        The input applied now, ``u(k)``.
    inputs : numpy.ndarray, shape (Hp, m)
        Planned inputs ``u(k..k+Hp-1)`` (held after the control horizon).
    states : numpy.ndarray, shape (Hp, n)
        Predicted states ``x(k+1..k+Hp)``, computed on first access.
    """

    @property
    def first_input(self) -> np.ndarray:
        """The input applied now (m,)."""
        ...

    @property
    def inputs(self) -> np.ndarray:
        """The planned inputs (Hp, m)."""
        ...

    @property
    def states(self) -> np.ndarray:
        """The predicted states (Hp, n)."""
        ...

    def shifted(self, x: np.ndarray, u_prev: np.ndarray) -> Plan:
        """Return this plan one step later, anchored at the new state ``x`` (n,) after applying ``u_prev`` (m,).

        The shifted plan is what the agent broadcasts as its prediction and
        what it applies if its next solve fails.
        """
        ...


@dataclass(slots=True)
class StepInfo:
    """What one decision returned besides the plan (one row of the per-step solver record).

    Attributes
    ----------
    status : str
        Solver status (``"solved"``, ``"max_iter"``, ``"Solve_Succeeded"``...); :data:`NONFINITE_STATUS`
        when the problem's own data overflowed (the loop then applies its non-finite policy).
    success : bool
        Whether the plan is usable; ``False`` makes the agent apply its fallback.
    solve_time : float
        Wall seconds of the solver call (``0.0`` for closed-form laws).
    iterations : int
        Solver iterations (``0`` for closed-form laws).
    extras : dict of str to float or numpy.ndarray
        Per-step values the controller records (its :attr:`Controller.record_fields`).
    detail : object, optional
        The raw solver information (e.g. :class:`~dmpc.controllers.mpc.SolveInfo`), not recorded.
    """

    status: str
    success: bool
    solve_time: float = 0.0
    iterations: int = 0
    extras: dict[str, Any] = field(default_factory=dict)
    detail: Any = None


@dataclass(frozen=True, slots=True)
class Inbox:
    """Everything agent ``i`` knows about the rest of the team at step ``k``.

    Attributes
    ----------
    step : int
        The step ``k``.
    time : float
        ``k T`` in seconds.
    neighbors : mapping of int to (float, StateMessage)
        For each in-neighbour ``j`` heard at ``k``: its weight (``a_ij``, or 1
        for the thesis's unweighted reference (3.14)) and its newest message.
    leader : StateMessage or None
        The leader's message when the agent is pinned and heard it.
    obstacles : mapping of int to StateMessage
        Robots this agent avoids (only filled for controllers with collision avoidance).
    """

    step: int
    time: float
    neighbors: Mapping[int, tuple[float, StateMessage]]
    leader: StateMessage | None = None
    obstacles: Mapping[int, StateMessage] = field(default_factory=dict)


@dataclass(slots=True, eq=False)
class AgentData:
    """What a controller sees of one agent: its own data, nothing of the loop.

    Attributes
    ----------
    id : int
        Index of the agent in the team (0..N-1).
    x : numpy.ndarray, shape (n,)
        Current state.
    u_prev : numpy.ndarray, shape (m,)
        Input applied at the previous step, ``u(k-1)``.
    plan : Plan or None
        The last plan, shifted to the current step (``None`` before the first decision).
    workspace : object
        The controller's per-agent workspace (:meth:`Controller.workspace`).
    pinning : float
        Leader pinning weight ``b_i`` (0 if the agent does not hear the leader).
    offsets : numpy.ndarray, shape (N, p), or None
        Formation offsets of every agent on the shared output (row ``id`` is this agent's).
    exchange : {"state", "plan"}
        What the agent broadcasts and how its reference uses the neighbours' messages.
    """

    id: int
    x: np.ndarray
    u_prev: np.ndarray
    plan: Plan | None = None
    workspace: Any = None
    pinning: float = 0.0
    offsets: np.ndarray | None = None
    exchange: str = "state"


@dataclass(slots=True)
class Decision:
    """One agent's decision at one step, before the plant moves.

    Attributes
    ----------
    reference : object
        What the controller built from the inbox.
    plan : Plan
        The plan applied: the solved one, or the fallback.
    info : StepInfo
        The solver's outcome.
    fallback : bool
        Whether ``plan`` is the fallback because the solve failed.
    """

    reference: Any
    plan: Plan
    info: StepInfo
    fallback: bool


def settle(controller: Controller, agent: AgentData, reference: Any, plan: Plan | None, info: StepInfo) -> Decision:
    """Return the decision for a solver outcome: ``plan`` when usable, else ``controller.fallback(agent)``.

    A plan is usable when the solver reported success, a plan was returned and its first input
    (m,) is finite.
    """
    usable = info.success and plan is not None and _finite(plan.first_input)
    if not usable:
        plan = controller.fallback(agent)
    return Decision(reference, plan, info, not usable)  # type: ignore[arg-type]


def _finite(u: np.ndarray) -> bool:
    """Whether every entry of ``u`` (m,) is finite (``numpy.isfinite`` on each, as Python floats)."""
    if type(u) is np.ndarray and u.ndim == 1 and u.dtype is FLOAT64:  # a plan's first input: no conversion
        return all(map(math.isfinite, u.tolist()))
    return all(map(math.isfinite, np.asarray(u, dtype=float).reshape(-1).tolist()))


@runtime_checkable
class Controller(Protocol):
    """What one agent's controller provides to the loop.

    Attributes
    ----------
    kind : str
        Name of the controller family (``"linear-mpc"``, ``"unicycle-nmpc"``,
        ``"fixed-time"``); results of teams of one kind are of that kind.
    n, m, p : int
        State, input and shared-output sizes.
    T : float
        Sampling period, seconds.
    Hp : int
        Length of the plans it broadcasts and of the leader preview it uses
        (0 for laws without prediction).
    exchange : str
        What it broadcasts by default: ``"state"`` or ``"plan"`` (predictions too).
    record_fields : mapping of str to tuple of int
        Per-step values it records besides the common ones, with their shapes
        (e.g. ``{"slack": ()}``); they become ``result.extras``.
    """

    kind: str
    n: int
    m: int
    p: int
    T: float
    Hp: int
    exchange: str
    record_fields: Mapping[str, tuple[int, ...]]

    def output(self, x: np.ndarray) -> np.ndarray:
        """Return the shared output ``y = C x`` (p,) of a state ``x`` (n,)."""
        ...

    def workspace(self, **options: Any) -> Any:
        """Return a new per-agent workspace (solver state, warm start, estimator memory).

        ``options`` are the loop options the controller honours (``solver``,
        ``solver_settings``, ``estimate_disturbance``...); an option it cannot
        honour raises :class:`~dmpc.errors.ParameterError` naming it.
        """
        ...

    def reference(self, agent: AgentData, inbox: Inbox) -> Any:
        """Build this step's reference from the agent's own data (:class:`AgentData`) and its inbox (nothing else)."""
        ...

    def decide(self, agent: AgentData, reference: Any) -> tuple[Plan | None, StepInfo]:
        """Solve the agent's problem for ``reference`` with the agent's workspace."""
        ...

    def fallback(self, agent: AgentData) -> Plan:
        """Return the plan applied when the solve failed: the previous plan shifted, or a safe hold."""
        ...

    def observe(self, agent: AgentData, u: np.ndarray, x_next: np.ndarray) -> None:
        """Update estimators from the transition ``(agent.x, u) -> x_next`` (may do nothing)."""
        ...

    def message_extras(self, agent: AgentData) -> dict[str, np.ndarray]:
        """Controller-specific values broadcast with the state (e.g. an observer's estimate)."""
        ...

    def plant(self) -> AgentPlant:
        """Return the default plant of one agent (its prediction model, or the exact kinematics)."""
        ...

    def describe(self) -> dict[str, Any]:
        """Return a JSON-able spec; :func:`dmpc.controllers.build` rebuilds an equal controller from it."""
        ...
