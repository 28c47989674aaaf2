"""Consensus references built from received messages (thesis (3.14) and its variants).

Every reference is ``r_i = S(x_i, a_ij x_j, b_i x_0) / S(1, a_ij, b_i)`` where ``S`` is the correctly
rounded sum (:func:`math.fsum`) of the rounded products: the numbers do not depend on the order in which
the messages arrived, nor on the machine's BLAS (whose blocked sums change with the processor), and the
shortcut on Python floats of the per-agent loop gives the general path's numbers bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from math import fsum
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from ...controllers.contract import AgentData, Controller, Inbox
    from ...messages import StateMessage

__all__ = [
    "StateLift",
    "consensus_reference",
    "constant_reference",
    "exact_sum",
    "general_reference",
    "output_reference",
]


def exact_sum(values: Sequence[float]) -> float:
    """Return the correctly rounded sum of ``values`` (:func:`math.fsum`), or their plain sum when it is not finite.

    ``fsum`` refuses ``inf - inf`` and an intermediate overflow; the plain sum then gives the NaN or the
    infinity that the loop's non-finite policy deals with.
    """
    try:
        return fsum(values)
    except (OverflowError, ValueError):
        return sum(values, 0.0)


def _combine(columns: Sequence[Sequence[float]], weights: Sequence[float] | None, mass: float) -> list[float]:
    """Return ``[S(w_0 c_0, w_1 c_1, ...) / mass for each column c]`` (``S``: :func:`exact_sum`; ``None``: unit)."""
    if weights is None:
        return [exact_sum(col) / mass for col in columns]
    return [exact_sum([a * w for a, w in zip(col, weights)]) / mass for col in columns]


def consensus_reference(
    own: np.ndarray,
    neighbors: np.ndarray,
    weights: np.ndarray | None = None,
    leader: np.ndarray | None = None,
    pinning: float = 0.0,
) -> np.ndarray:
    """Return the reference of one agent.

    ``r_i = (x_i + sum_j a_ij x_j + b_i x_0) / (1 + sum_j a_ij + b_i)``, each sum correctly rounded
    (:func:`exact_sum`) over the rounded products.  With unit weights and no leader this is the thesis's
    (3.14), ``r_i = (x_i + sum_{j in N_i} x_j) / (|N_i| + 1)``.

    Parameters
    ----------
    own : numpy.ndarray, shape (d,) or (Hp, d)
        The agent's own value, or its predicted values over the horizon.
    neighbors : numpy.ndarray, shape (k, d) or (k, Hp, d)
        Values (or predicted trajectories) received from its ``k`` in-neighbours, of ``own``'s shape.
    weights : numpy.ndarray, shape (k,), optional
        ``a_ij``; ones by default.
    leader : numpy.ndarray, shape (d,) or (Hp, d), optional
        The leader's value, or its known future values over the horizon.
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
    wts = [1.0] + ([1.0] * k if weights is None else np.asarray(weights, dtype=float).reshape(-1).tolist())
    parts = [own, neighbors]
    shape = own.shape
    if leader is not None and pinning > 0.0:
        target = np.asarray(leader, dtype=float)
        shape = np.broadcast_shapes(shape, target.shape)
        lead = (1,) * (len(shape) - own.ndim)  # a constant own value against a preview: held over its steps
        parts = [np.broadcast_to(own, shape), np.broadcast_to(neighbors.reshape(k, *lead, *own.shape), (k, *shape)),
                 np.broadcast_to(target, shape)]  # fmt: skip
        wts.append(float(pinning))
    size = int(np.prod(shape))
    stack = np.concatenate([part.reshape(len(part) if part.ndim > len(shape) else 1, size) for part in parts])
    if any(w != 1.0 for w in wts):
        stack = stack * np.array(wts)[:, None]  # the rounded products a_ij x_j (x 1.0 is exact)
    return np.array(_combine(stack.T.tolist(), None, exact_sum(wts)), dtype=float).reshape(shape)


def _output_trajectory(message: StateMessage, Hp: int) -> np.ndarray:
    """Return the sender's predicted outputs (Hp, p), or its output held over the horizon."""
    plan = message.output_plan_array
    if plan is not None and plan.shape[0] == Hp:
        return plan
    return _held(message.output_array, Hp)


def _state_reference(own: np.ndarray, inbox: Inbox, leader: StateMessage | None = None,
                     pinning: float = 0.0) -> list[float] | None:  # fmt: skip
    """(3.14) on the outputs received at ``k`` and the leader's constant output, no offsets, as Python floats.

    ``S(y_i, a_ij y_j, b_i y_0) / S(1, a_ij, b_i)`` on the messages' output tuples: the arithmetic of
    :func:`consensus_reference` (the same rounded products, the same correctly rounded sums), without
    arrays.  ``None`` (the general path) for an own output that is not one vector, or when an output is not
    of the agent's size ``p``.
    """
    if own.ndim != 1:
        return None
    received = inbox.neighbors.values()
    others = [m.state if m.output is None else m.output for _, m in received]  # the numbers of output_array
    weights = [w for w, _ in received]
    if leader is not None:
        others.append(leader.state if leader.output is None else leader.output)
        weights.append(pinning)
    if not all(map(own.shape[0].__eq__, map(len, others))):
        return None  # outputs of another size: the general path words it
    unit = weights.count(1.0) == len(weights)  # unit weights (the thesis's (3.14)): no products, a mass of 1 + k
    wts = None if unit else [1.0, *weights]
    mass = 1.0 + len(weights) if unit else exact_sum(wts)  # type: ignore[arg-type]
    try:  # _combine, inlined: fsum itself where it can
        if wts is None:
            return [fsum(col) / mass for col in zip(own.tolist(), *others)]
        return [fsum([a * w for a, w in zip(col, wts)]) / mass for col in zip(own.tolist(), *others)]
    except (OverflowError, ValueError):  # beyond fsum (inf - inf, an overflow): the plain sums' NaN or inf
        return _combine(list(zip(own.tolist(), *others)), wts, mass)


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


def _leader_target(inbox: Inbox, pinning: float, Hp: int) -> np.ndarray | None:
    """Return the leader's output (p,), or its preview (Hp, p) when it sends one of the horizon's length."""
    leader = inbox.leader
    if leader is None or pinning <= 0.0:
        return None
    plan = leader.output_plan_array
    return plan if plan is not None and plan.shape[0] == Hp else leader.output_array


def constant_reference(ctrl: Controller, agent: AgentData, inbox: Inbox) -> list[float] | None:
    """Return the agent's constant output reference (p,) as Python floats, or ``None`` where the general path runs.

    The shortcut of :func:`output_reference` for the common case (states exchanged, no formation offsets,
    and a leader, if heard, without a preview of the horizon's length): the same numbers.
    """
    if agent.exchange != "state" or agent.offsets is not None:
        return None
    leader = inbox.leader
    pinning = agent.pinning
    if leader is None or pinning <= 0.0:
        leader = None
    else:
        plan = leader.output_plan_array
        if plan is not None and plan.shape[0] == ctrl.Hp:
            return None  # a preview: a reference per prediction step
    return _state_reference(_own_output(ctrl, agent), inbox, leader, pinning)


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
    return np.array(fast, dtype=float) if fast is not None else general_reference(ctrl, agent, inbox)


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

    Each entry is the correctly rounded sum (:func:`exact_sum`) of the products over the row's nonzero
    entries (a zero row gives 0); a row whose one nonzero entry is 1 takes the reference's entry (plus
    ``0.0``: the sum of one term, with no negative zero), which is what a selection of the output's
    components (positions of a double integrator, say) reduces to.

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

    def values(self, r: Sequence[float]) -> list[float]:
        """Return ``L r`` (n,) as Python floats for one output reference ``r`` (p,)."""
        if self._select is not None:
            return [r[j] + 0.0 if j >= 0 else 0.0 for j in self._select]
        return [exact_sum([c * r[j] for j, c in row]) for row in self._rows]

    def __call__(self, ref: np.ndarray) -> np.ndarray:
        """Return the state reference (n,) or (Hp, n) of an output reference ``ref`` (p,) or (Hp, p)."""
        ref = np.asarray(ref, dtype=float)
        if ref.ndim == 1:
            return np.array(self.values(ref.tolist()), dtype=float)
        if self._select is not None:  # a selection: the selected columns (plus 0.0, as values() adds it), else 0
            out = np.zeros((ref.shape[0], self.n))
            rows = [i for i, j in enumerate(self._select) if j >= 0]
            out[:, rows] = ref[:, [self._select[i] for i in rows]] + 0.0
            return out
        return np.array([self.values(row) for row in ref.tolist()], dtype=float).reshape(ref.shape[0], self.n)
