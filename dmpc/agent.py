"""One member of a team: its state, previous input, last plan and workspace.

The controller is a shared problem description (see
:mod:`dmpc.controllers.contract`); everything that changes from step to step
lives here.  An :class:`Agent` is the :class:`~dmpc.controllers.contract.AgentData`
its controller reads, plus what the loop does with it (decide, commit, broadcast).
An agent sees the rest of the team only through the messages in its
:class:`~dmpc.controllers.contract.Inbox`, so the same object runs in the
in-process loop and, one per process, in the networked runtime.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .controllers.contract import AgentData, Controller, Decision, Inbox, Plan, StepInfo, settle
from .errors import DimensionError, ParameterTypeError
from .frozen import maker
from .messages import StateMessage
from .validation import as_array, choice, positive_float, positive_int

__all__ = ["Agent", "Decision", "StepRecord"]


@dataclass(frozen=True, slots=True)
class StepRecord:
    """What one agent did at one step (one row of the per-step record).

    Attributes
    ----------
    u, du : numpy.ndarray, shape (m,)
        Applied input and its increment ``u(k) - u(k-1)``.
    status : str
        Solver status of this step (``"held"`` between the samples of a slower agent).
    solve_time : float
        Wall seconds of the solver call.
    iterations : int
        Solver iterations.
    fallback : bool
        Whether the fallback plan was applied because the solver failed.
    extras : dict
        The controller's per-step values (its ``record_fields``).
    """

    u: np.ndarray
    du: np.ndarray
    status: str
    solve_time: float
    iterations: int
    fallback: bool
    extras: dict[str, Any] = field(default_factory=dict)


_make_record = maker(StepRecord)


class Agent(AgentData):
    """A team member driven by a :class:`~dmpc.controllers.contract.Controller`.

    Its data (``id``, ``x``, ``u_prev``, ``plan``, ``workspace``, ``pinning``, ``offsets``,
    ``exchange``) are the :class:`~dmpc.controllers.contract.AgentData` the controller reads;
    ``controller`` and ``period`` are the loop's.

    Parameters
    ----------
    agent_id : int
        Index of the agent in the team (0..N-1).
    controller : Controller
        The agent's controller (may be shared: the workspace is the agent's own).
    x0 : array_like, shape (n,)
        Initial state.
    u0 : array_like, shape (m,), optional
        Input applied before the first step (``u(-1)``), zero by default.
    pinning : float
        Leader pinning weight ``b_i`` (0 if the agent does not hear the leader).
    offsets : numpy.ndarray, shape (N, p), optional
        Formation offsets of every agent on the shared output (the formation
        specification, known to all); row ``agent_id`` is this agent's.
    exchange : {"state", "plan"}, optional
        What it broadcasts and how its reference uses the neighbours' messages;
        the controller's default when ``None``.
    period : int
        The agent decides every ``period`` ticks of the loop (a slower agent
        holds its input in between).
    **options
        Workspace options for the controller (``solver``, ``solver_settings``, ``estimate_disturbance``).

    Attributes
    ----------
    x : numpy.ndarray, shape (n,)
        Current state.
    u_prev : numpy.ndarray, shape (m,)
        Input applied at the previous step.
    plan : Plan or None
        The last plan, shifted to the current step (``None`` before the first decision).
    workspace : object
        The controller's per-agent workspace.
    """

    __slots__ = ("_y", "_y_of", "controller", "period")

    def __init__(
        self,
        agent_id: int,
        controller: Controller,
        x0: object,
        u0: object = None,
        *,
        pinning: float = 0.0,
        offsets: np.ndarray | None = None,
        exchange: str | None = None,
        period: int = 1,
        **options: Any,
    ):
        self.id = positive_int("agent_id", agent_id, minimum=0)
        if not isinstance(controller, Controller):
            raise ParameterTypeError(f"controller must implement dmpc.Controller, got {type(controller).__name__}")
        self.controller = controller
        self.x = as_array(f"x0[{agent_id}]", x0, (controller.n,)).copy()
        self.u_prev = np.zeros(controller.m) if u0 is None else as_array(f"u0[{agent_id}]", u0, (controller.m,)).copy()
        self.pinning = positive_float("pinning", pinning, strict=False)
        if offsets is not None:
            offsets = as_array("offsets", offsets, (None, controller.p))
            if offsets.shape[0] <= self.id:
                raise DimensionError(f"offsets must have a row for agent {self.id}, got shape {offsets.shape}")
        self.offsets = offsets
        self.exchange = controller.exchange if exchange is None else choice("exchange", exchange, ("state", "plan"))
        self.period = positive_int("period", period)
        self.plan: Plan | None = None
        self.workspace = controller.workspace(**options)
        self._y: np.ndarray | None = None  # the output of the state ``_y_of`` (computed once per state)
        self._y_of: np.ndarray | None = None

    # ------------------------------------------------------------------ views
    @property
    def y(self) -> np.ndarray:
        """The shared output ``C x`` (p,) of the current state (read-only; computed once per state)."""
        if self._y_of is not self.x:
            self.output_of(self.x)
        return self._y  # type: ignore[return-value]

    def output_of(self, x: np.ndarray) -> np.ndarray:
        """Return the shared output (p,) of a state ``x`` (n,), kept for :attr:`y` when ``x`` becomes the state."""
        y = self.controller.output(x)
        if y is not x:
            y = np.asarray(y, dtype=float)
            y.setflags(write=False)
        self._y, self._y_of = y, x
        return y

    def keep_output(self, x: np.ndarray, y: np.ndarray) -> None:
        """Keep ``y`` (p,), the shared output of the state ``x`` (n,) computed elsewhere, for :attr:`y`.

        For the loop, which computes a team's outputs in one call where the controller's output of stacked
        states is, row for row, its output of each (``output_by_rows``): ``y`` is what :meth:`output_of`
        gives for ``x``, read-only.
        """
        self._y, self._y_of = y, x

    @property
    def offset(self) -> np.ndarray | None:
        """Return the agent's formation offset (p,), or ``None`` without a formation."""
        return None if self.offsets is None else self.offsets[self.id]

    def message(self, step: int, time: float = 0.0) -> StateMessage:
        """Return the broadcast of the current state (with the predictions when the agent exchanges plans).

        The predicted outputs are ``controller.output`` of each predicted state, in one call on the stacked
        states when the controller says that gives the same numbers (``output_by_rows``: a selection).
        """
        ctrl = self.controller
        states = self.plan.states if self.exchange == "plan" and self.plan is not None else None
        same = getattr(ctrl, "output_is_state", False)
        output = None if same else self.y
        if same or states is None:
            output_plan = None
        elif getattr(ctrl, "output_by_rows", False) and type(states) is np.ndarray and states.ndim == 2:
            output_plan = ctrl.output(states)
        else:
            output_plan = np.array([ctrl.output(s) for s in states])
        return StateMessage.from_arrays(self.id, step, self.x, states, time, output=output, output_plan=output_plan,
                                        kind=ctrl.kind, extras=ctrl.message_extras(self))  # fmt: skip

    # ------------------------------------------------------------------ one step
    def decide(self, inbox: Inbox) -> Decision:
        """Build the reference from ``inbox``, solve, and choose the plan (the fallback on failure)."""
        ctrl = self.controller
        reference = ctrl.reference(self, inbox)
        plan, info = ctrl.decide(self, reference)
        return settle(ctrl, self, reference, plan, info)

    def settle(self, reference: Any, plan: Plan | None, info: StepInfo) -> Decision:
        """Return the decision for a solver outcome: ``plan`` when usable, else the controller's fallback."""
        return settle(self.controller, self, reference, plan, info)

    def commit(self, decision: Decision, x_next: np.ndarray) -> StepRecord:
        """Apply the decided input's outcome: the plant moved the agent to ``x_next``."""
        plan = decision.plan
        u = np.asarray(plan.first_input, dtype=float)
        self.controller.observe(self, u, x_next)
        du = u - self.u_prev
        self.x = x_next
        self.u_prev = u
        self.plan = plan.shifted(x_next, u)
        info = decision.info
        return _make_record(u, du, info.status, info.solve_time, info.iterations, decision.fallback, info.extras)

    def hold(self, x_next: np.ndarray) -> StepRecord:
        """Between its samples a slower agent keeps its input; the plant moved it to ``x_next``."""
        self.x = x_next
        return StepRecord(self.u_prev, np.zeros_like(self.u_prev), "held", 0.0, 0, False, {})

    def __repr__(self) -> str:
        return f"Agent(id={self.id}, controller={type(self.controller).__name__}, n={self.x.size})"
