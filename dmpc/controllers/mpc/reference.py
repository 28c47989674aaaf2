"""Consensus references built from received messages (thesis (3.14) and its variants)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from ...controllers.contract import AgentData, Controller, Inbox
    from ...messages import StateMessage

__all__ = ["consensus_reference", "output_reference"]


def consensus_reference(
    own: np.ndarray,
    neighbors: np.ndarray,
    weights: np.ndarray | None = None,
    leader: np.ndarray | None = None,
    pinning: float = 0.0,
) -> np.ndarray:
    """Return the reference of one agent.

    ``r_i = (x_i + sum_j a_ij x_j + b_i x_0) / (1 + sum_j a_ij + b_i)``.
    With unit weights and no leader this is the thesis's (3.14),
    ``r_i = (x_i + sum_{j in N_i} x_j) / (|N_i| + 1)``.

    Parameters
    ----------
    own : numpy.ndarray, shape (d,) or (Hp, d)
        The agent's own value, or its predicted values over the horizon.
    neighbors : numpy.ndarray, shape (k, d) or (k, Hp, d)
        Values (or predicted trajectories) received from its ``k`` in-neighbours.
    weights : numpy.ndarray, shape (k,), optional
        ``a_ij``; ones by default.
    leader : numpy.ndarray, shape (d,) or (Hp, d), optional
        The leader's value, or its known future values over the horizon.
    pinning : float
        ``b_i >= 0``; ignored without ``leader``.

    Returns
    -------
    numpy.ndarray, shape (d,) or (Hp, d)
        Constant reference, or one per prediction step when ``own``,
        ``neighbors`` or ``leader`` are trajectories.
    """
    own = np.asarray(own, dtype=float)
    neighbors = np.asarray(neighbors, dtype=float)
    k = neighbors.size // max(own.size, 1)
    w = np.ones(k) if weights is None else np.asarray(weights, dtype=float)
    total = own + (w @ neighbors.reshape(k, own.size)).reshape(own.shape)
    mass = 1.0 + float(w.sum())
    if leader is None or pinning <= 0.0:
        return total / mass
    return (total + pinning * np.asarray(leader, dtype=float)) / (mass + pinning)


def _output_trajectory(message: StateMessage, Hp: int) -> np.ndarray:
    """Return the sender's predicted outputs (Hp, p), or its output held over the horizon."""
    plan = message.output_plan_array
    if plan is not None and plan.shape[0] == Hp:
        return plan
    return _held(message.output_array, Hp)


def _state_reference(own: np.ndarray, inbox: Inbox) -> np.ndarray | None:
    """(3.14) on the outputs received at ``k``, no leader, no offsets: ``(y_i + sum_j a_ij y_j) / (1 + sum_j a_ij)``.

    The arithmetic of :func:`consensus_reference`, operation for operation (the same numbers), on the
    messages' outputs read in one array (k, p); ``None`` (the general path) without neighbours or
    when an output is not of the agent's size ``p``.
    """
    received = inbox.neighbors
    k = len(received)
    if not k or own.ndim != 1:
        return None
    pairs = received.values()
    others = [m.state if m.output is None else m.output for _, m in pairs]
    try:
        neighbors = np.array(others, dtype=float)
    except ValueError:  # outputs of different sizes: the general path words it
        return None
    if neighbors.shape != (k, own.shape[0]):
        return None
    weights = [w for w, _ in pairs]
    if weights.count(1.0) == k:  # unit weights (the thesis's (3.14)): ones, and a mass of exactly 1 + k
        w, mass = _unit_weights(k)
    else:
        w = np.array(weights, dtype=float)
        # numpy sums fewer than 8 entries one after the other (pairwise beyond): the same float as float(w.sum())
        mass = 1.0 + (sum(weights, 0.0) if k < 8 else float(w.sum()))
    return (own + w.dot(neighbors)) / mass  # ndarray.dot: numpy.dot itself, fewer steps to call


#: ``k -> (ones(k), 1 + k)``: the weights and mass of unit weights, made once per neighbour count.
_UNIT_WEIGHTS: dict[int, tuple[np.ndarray, float]] = {}


def _unit_weights(k: int) -> tuple[np.ndarray, float]:
    """Return ``(numpy.ones(k), 1.0 + k)`` (read-only, cached): ``1 + sum`` of ``k`` ones is exact."""
    cached = _UNIT_WEIGHTS.get(k)
    if cached is None:
        ones = np.ones(k)
        ones.flags.writeable = False
        cached = _UNIT_WEIGHTS[k] = (ones, 1.0 + k)
    return cached


def _held(value: np.ndarray, Hp: int) -> np.ndarray:
    """Return ``value`` (p,) held over the horizon, (Hp, p): ``numpy.tile(value, (Hp, 1))``, in one call."""
    return value[None, :].repeat(Hp, axis=0)


def _own_output(ctrl: Controller, agent: AgentData) -> np.ndarray:
    """Return the agent's shared output (p,) of its current state (not to be written).

    The one an agent of ``ctrl`` keeps (its ``y``, computed once per state by its controller's ``output``), or
    ``ctrl.output(agent.x)`` for data that keep none (or that another controller's output kept).
    """
    if getattr(agent, "controller", None) is ctrl:
        y = getattr(agent, "y", None)
        if y is not None:
            return y
    return ctrl.output(agent.x)


def output_reference(ctrl: Controller, agent: AgentData, inbox: Inbox) -> np.ndarray:
    """Return the agent's reference on the shared output, from its own output and its inbox.

    With ``agent.exchange == "state"`` it is the weighted average (3.14) of the
    outputs received at ``k``, held over the horizon (a trajectory when the
    leader sends a preview); with ``"plan"`` the average of the predicted
    outputs, per prediction step.  With formation offsets the average is taken
    over ``y_j - delta_j`` and ``delta_i`` is added back.

    Parameters
    ----------
    ctrl : Controller
        The agent's controller (its ``output`` map and horizon ``Hp``).
    agent : AgentData
        The agent's own data.
    inbox : Inbox
        The messages of this step.

    Returns
    -------
    numpy.ndarray, shape (p,) or (Hp, p)
    """
    Hp = ctrl.Hp
    leader = inbox.leader
    if agent.exchange == "state" and agent.offsets is None and (leader is None or agent.pinning <= 0.0):
        fast = _state_reference(_own_output(ctrl, agent), inbox)
        if fast is not None:
            return fast
    entries = list(inbox.neighbors.items())
    weights = np.array([w for _, (w, _) in entries])
    target = None
    if leader is not None and agent.pinning > 0.0:
        plan = leader.output_plan_array
        target = plan if plan is not None and plan.shape[0] == Hp else leader.output_array
    offsets = agent.offsets
    if agent.exchange == "plan":
        # Reference per prediction step, from predicted trajectories (own output held when there is no plan yet).
        own = ctrl.output(agent.plan.states) if agent.plan is not None else _held(_own_output(ctrl, agent), Hp)
        values = [_output_trajectory(m, Hp) for _, (_, m) in entries]
        others = np.stack(values) if values else np.zeros((0, Hp, own.shape[-1]))
    else:
        own = _own_output(ctrl, agent)
        outputs = [m.state if m.output is None else m.output for _, (_, m) in entries]  # the numbers of output_array
        others = np.array(outputs, dtype=float) if entries else np.zeros((0, own.shape[-1]))
        if target is not None and target.ndim == 2:
            own, others = _held(own, Hp), others[:, None, :].repeat(Hp, axis=1)
    if offsets is not None:
        ids = [j for j, _ in entries]
        own = own - offsets[agent.id]
        others = others - (offsets[ids][:, None, :] if others.ndim == 3 else offsets[ids])
    ref = consensus_reference(own, others, weights, target, agent.pinning)
    return ref if offsets is None else ref + offsets[agent.id]
