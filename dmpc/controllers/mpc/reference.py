"""Consensus references built from received messages (thesis (3.14) and its variants).

Every reference is ``r_i = (x_i + a_i1 x_1 + ... + b_i x_0) / (1 + a_i1 + ... + b_i)`` with each product
rounded and the sums taken left to right: the agent's own value, its in-neighbours in the inbox's order
(the graph's order), the leader last.  No BLAS product is involved (a BLAS sums in blocks whose order
depends on the processor), so the numbers are the same on every machine, and the per-agent shortcut on
Python floats gives the general path's numbers bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import reduce
from operator import add, itemgetter, mul
from typing import TYPE_CHECKING, Any

import numpy as np

from ...errors import DimensionError

if TYPE_CHECKING:  # pragma: no cover
    from ...controllers.contract import AgentData, Controller, Inbox
    from ...messages import StateMessage

__all__ = [
    "StateLift",
    "array_reference",
    "consensus_reference",
    "constant_reference",
    "general_reference",
    "output_reference",
    "preview_reference",
]


#: A neighbour's weight in its ``(weight, message)`` pair of an inbox.
_WEIGHT = itemgetter(0)


def consensus_reference(
    own: np.ndarray,
    neighbors: np.ndarray,
    weights: np.ndarray | None = None,
    leader: np.ndarray | None = None,
    pinning: float = 0.0,
) -> np.ndarray:
    """Return the reference of one agent.

    ``r_i = (x_i + sum_j a_ij x_j + b_i x_0) / (1 + sum_j a_ij + b_i)``, the products rounded and both
    sums taken left to right (own value, neighbours in order, leader last).  With unit weights and no
    leader this is the thesis's (3.14), ``r_i = (x_i + sum_{j in N_i} x_j) / (|N_i| + 1)``.

    Parameters
    ----------
    own : numpy.ndarray, shape (d,) or (Hp, d)
        The agent's own value, or its predicted values over the horizon.
    neighbors : numpy.ndarray, shape (k, d) or (k, Hp, d)
        Values (or predicted trajectories) received from its ``k`` in-neighbours, of ``own``'s shape.
    weights : numpy.ndarray, shape (k,), optional
        ``a_ij``; ones by default.
    leader : numpy.ndarray, shape (d,) or (Hp, d), optional
        The leader's value, or its known future values over the horizon (a constant ``own`` and
        constant neighbours are then held over them).
    pinning : float
        ``b_i >= 0``; ignored without ``leader``.

    Returns
    -------
    numpy.ndarray, shape (d,) or (Hp, d)
        Constant reference, or one per prediction step when ``own``, ``neighbors`` or ``leader`` are
        trajectories.
    """
    own = np.asarray(own, dtype=float)
    neighbors = np.asarray(neighbors, dtype=float)
    k = neighbors.size // max(own.size, 1)
    neighbors = neighbors.reshape(k, *own.shape)
    w = [1.0] * k if weights is None else np.asarray(weights, dtype=float).reshape(-1).tolist()
    if len(w) != k:
        raise DimensionError(f"weights must hold one weight per neighbour, shape ({k},), got {len(w)} weights")
    total = own
    for wj, yj in zip(w, neighbors):
        total = total + (yj if wj == 1.0 else wj * yj)  # wj * yj: exact for wj = 1
    mass = reduce(add, w, 1.0)
    if leader is not None and pinning > 0.0:
        total = total + (leader if pinning == 1.0 else pinning * np.asarray(leader, dtype=float))
        mass = mass + pinning
    return np.asarray(total / mass, dtype=float)


def _output_trajectory(message: StateMessage, Hp: int) -> np.ndarray:
    """Return the sender's predicted outputs (Hp, p), or its output held over the horizon."""
    plan = message.output_plan_array
    if plan is not None and plan.shape[0] == Hp:
        return plan
    return _held(message.output_array, Hp)


def _state_reference(own: np.ndarray, inbox: Inbox, leader: StateMessage | None = None,
                     pinning: float = 0.0) -> list[float] | None:  # fmt: skip
    """(3.14) on the outputs received at ``k`` and the leader's constant output, no offsets, as Python floats.

    On the messages' output tuples: the arithmetic of :func:`consensus_reference` (the same rounded
    products, the same sums left to right), without arrays.  ``None`` (the general path) for an own
    output that is not one vector, or when an output is not of the agent's size ``p``.
    """
    sums = _weighted_sums(own, inbox, leader, pinning)
    if sums is None:
        return None
    total, mass = sums
    return [t / mass for t in total]


def _weighted_sums(own: np.ndarray, inbox: Inbox, leader: StateMessage | None = None, pinning: float = 0.0,
                   divided: bool = False) -> tuple[list[float], float] | None:  # fmt: skip
    """Return the numerator (p floats) and the mass of :func:`_state_reference`, before the quotient.

    ``own + a_i1 y_1 + ... (+ b_i y_0)`` summed left to right, and ``1 + a_i1 + ... (+ b_i)`` the same way;
    ``None`` where :func:`_state_reference` leaves the case to the general path.  ``divided=True`` gives the
    quotients ``total / mass`` in place of the numerator (each sum divided as it is made: the same floats).
    """
    if own.ndim != 1:
        return None
    received = inbox.neighbors.values()
    others = [m.state if m.output is None else m.output for _, m in received]  # the numbers of output_array
    weights = list(map(_WEIGHT, received))
    if leader is not None:
        others.append(leader.state if leader.output is None else leader.output)
        weights.append(pinning)
    if not set(map(len, others)) <= {len(own)}:
        return None  # outputs of another size: the general path words it
    if weights.count(1.0) == len(weights):  # unit weights (the thesis's (3.14)): no products, a mass of 1 + k
        mass = 1.0 + len(weights)
        if divided:
            return [reduce(add, col) / mass for col in zip(own.tolist(), *others)], mass
        return [reduce(add, col) for col in zip(own.tolist(), *others)], mass
    weights.insert(0, 1.0)  # the own value's weight: its product is exact
    mass = reduce(add, weights)
    total = [reduce(add, map(mul, col, weights)) for col in zip(own.tolist(), *others)]
    return ([t / mass for t in total] if divided else total), mass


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


def _heard_leader(inbox: Inbox, pinning: float) -> StateMessage | None:
    """Return the leader's message when the agent is pinned (``pinning > 0``) and heard it, else ``None``."""
    return inbox.leader if inbox.leader is not None and pinning > 0.0 else None


def _previews(leader: StateMessage, Hp: int) -> bool:
    """Whether the leader's message holds a preview of the horizon's length (a reference per prediction step)."""
    return leader.output_plan_length == Hp


def _leader_target(inbox: Inbox, pinning: float, Hp: int) -> np.ndarray | None:
    """Return the leader's output (p,), or its preview (Hp, p) when it sends one of the horizon's length."""
    leader = _heard_leader(inbox, pinning)
    if leader is None:
        return None
    return leader.output_plan_array if _previews(leader, Hp) else leader.output_array


def constant_reference(ctrl: Controller, agent: AgentData, inbox: Inbox) -> list[float] | None:
    """Return the agent's constant output reference (p,) as Python floats, or ``None`` where the general path runs.

    The shortcut of :func:`output_reference` for the common case (states exchanged, no formation offsets,
    and a leader, if heard, without a preview of the horizon's length): the same numbers.
    """
    sums = constant_sums(ctrl, agent, inbox)
    if sums is None:
        return None
    total, mass = sums
    return [t / mass for t in total]


def constant_sums(ctrl: Controller, agent: AgentData, inbox: Inbox,
                  divided: bool = False) -> tuple[list[float], float] | None:  # fmt: skip
    """Return the numerator (p floats) and the mass of :func:`constant_reference`'s quotient, or ``None``.

    ``None`` where :func:`constant_reference` leaves the case to the general path; ``divided=True`` gives the
    quotients in place of the numerator (:func:`_weighted_sums`).
    """
    if agent.exchange != "state" or agent.offsets is not None:
        return None
    leader = _heard_leader(inbox, agent.pinning)
    if leader is not None and _previews(leader, ctrl.Hp):
        return None  # a reference per prediction step
    return _weighted_sums(_own_output(ctrl, agent), inbox, leader, agent.pinning, divided)


def preview_reference(ctrl: Controller, agent: AgentData, inbox: Inbox) -> np.ndarray | None:
    """Return the agent's reference (Hp, p) against the leader's preview, or ``None`` where the general path runs.

    The shortcut of :func:`output_reference` for a pinned agent that hears a preview of the horizon's length
    (states exchanged, no formation offsets): the own value and the neighbours' are constant over the horizon,
    so their weighted sum is taken once on Python floats (:func:`_weighted_sums`) and each prediction step
    adds the leader's term to it and divides, elementwise: the float operations of the general path on
    the held values, hence its bits.
    """
    if agent.exchange != "state" or agent.offsets is not None:
        return None
    leader = _heard_leader(inbox, agent.pinning)
    if leader is None or not _previews(leader, ctrl.Hp):
        return None
    own = _own_output(ctrl, agent)
    sums = _weighted_sums(own, inbox)
    if sums is None:
        return None
    total, mass = sums
    preview = leader.output_plan_array
    if preview.ndim != 2 or preview.shape[1] != len(total):
        return None  # a preview of another size: the general path words it
    b = agent.pinning
    return (np.array(total) + (preview if b == 1.0 else b * preview)) / (mass + b)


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
    fast = constant_reference(ctrl, agent, inbox)
    return np.array(fast, dtype=float) if fast is not None else array_reference(ctrl, agent, inbox)


def array_reference(ctrl: Controller, agent: AgentData, inbox: Inbox) -> np.ndarray:
    """Return :func:`output_reference` as an array where :func:`constant_reference` does not apply.

    The preview shortcut (:func:`preview_reference`) when it applies, else the general path.
    """
    preview = preview_reference(ctrl, agent, inbox)
    return preview if preview is not None else general_reference(ctrl, agent, inbox)


def general_reference(ctrl: Controller, agent: AgentData, inbox: Inbox) -> np.ndarray:
    """Return :func:`output_reference` by the general path (every case; arrays throughout)."""
    Hp = ctrl.Hp
    entries = list(inbox.neighbors.items())
    weights = np.array([w for _, (w, _) in entries])
    target = _leader_target(inbox, agent.pinning, Hp)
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


class StateLift:
    """The state reference of an output reference: ``x_ref = L r`` for the steady-state map ``L`` (n, p).

    Each entry is the sum, left to right, of the rounded products over the row's nonzero entries (a zero
    row gives 0.0): no BLAS product (see the module's note).  A row whose one nonzero entry is 1 takes the
    reference's entry itself, which is what a selection of the output's components (the positions of a
    double integrator, say) reduces to.

    Parameters
    ----------
    L : numpy.ndarray, shape (n, p)
    """

    def __init__(self, L: np.ndarray):
        L = np.asarray(L, dtype=float)
        self.n, self.p = L.shape
        self._rows = tuple(tuple((int(j), float(L[i, j])) for j in np.flatnonzero(L[i])) for i in range(self.n))
        single = all(len(r) <= 1 and all(c == 1.0 for _, c in r) for r in self._rows)
        #: Per row, the output entry it selects (-1 for a zero row), when ``L`` is a selection; else ``None``.
        self._select = tuple(r[0][0] if r else -1 for r in self._rows) if single else None
        self._pick = _picker(self._select, self.p)

    def values(self, r: Sequence[float]) -> list[float]:
        """Return ``L r`` (n,) as Python floats for one output reference ``r`` (p,)."""
        if self._select is not None:
            return [r[j] if j >= 0 else 0.0 for j in self._select]
        return [reduce(add, [c * r[j] for j, c in row]) if row else 0.0 for row in self._rows]

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Restore a lift (one pickled before it kept its getter makes it again)."""
        self.__dict__.update(state)
        if "_pick" not in state:
            self._pick = _picker(self._select, self.p)

    def quotient(self, total: Sequence[float], mass: float) -> list[float] | tuple[float, ...]:
        """Return :meth:`values` of ``r = total / mass`` (each entry divided): ``L r`` (n,) as Python floats."""
        return self.of_list([t / mass for t in total])

    def of_list(self, r: list[float]) -> list[float] | tuple[float, ...]:
        """Return :meth:`values` of ``r`` (p floats), a list of the caller's own: ``L r`` (n,) as Python floats.

        A selection takes the entries it selects with one :func:`operator.itemgetter`, its zero rows reading
        the 0.0 appended to ``r`` (which is why the list must be the caller's): one list built where
        :meth:`values` builds two.
        """
        pick = self._pick
        if pick is None or len(r) != self.p:
            return self.values(r)
        r.append(0.0)
        return pick(r)

    def __call__(self, ref: np.ndarray) -> np.ndarray:
        """Return the state reference (n,) or (Hp, n) of an output reference ``ref`` (p,) or (Hp, p)."""
        ref = np.asarray(ref, dtype=float)
        if ref.ndim == 1:
            return np.array(self.values(ref.tolist()), dtype=float)
        out = np.zeros((ref.shape[0], self.n))
        for i, row in enumerate(self._rows):  # column by column: the same products and sums as values()
            for t, (j, c) in enumerate(row):
                term = ref[:, j] if c == 1.0 else c * ref[:, j]
                out[:, i] = term if t == 0 else out[:, i] + term
        return out


def _picker(select: tuple[int, ...] | None, p: int) -> Any:
    """Return a getter of ``[r[j] for j in select]`` from ``r + [0.0]`` (``-1``, a zero row, reads the 0.0).

    It gives a tuple (an :func:`operator.itemgetter` of two or more items), or ``None`` without a selection
    or for fewer than two rows.
    """
    if select is None or len(select) < 2:
        return None
    return itemgetter(*(j if j >= 0 else p for j in select))
