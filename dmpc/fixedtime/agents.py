"""The thesis's fixed-time protocols as sampled-data agents (chapter 5: 10 Hz digital laws).

Each follower ``i`` is an agent (its :class:`~dmpc.controllers.contract.AgentData`) whose controller is
one of

- :class:`LinearFixedTimeAgent` -- single integrator (observer (2.7), controller
  (2.17), thesis Algorithm 2) or double integrator (observer (2.23), controller
  (2.35)-(2.36), Algorithm 4);
- :class:`UnicycleConsensusAgent` -- chained-form unicycle consensus (observer
  (2.66), controllers (2.83)-(2.86), Algorithm 6);
- :class:`UnicycleTrackingAgent` -- chained-form unicycle tracking of a known
  reference (controller (2.54)-(2.56), Algorithm 5);
- :class:`BoundedTrackingAgent`, :class:`BoundedConsensusAgent` -- the bounded
  path-frame laws of :mod:`dmpc.fixedtime.bounded` (state ``(x, y, theta, v,
  omega)``, input the command ``(v, omega)``, within the robot's limits).

The agent keeps its own estimate ``xhat_i`` of the leader state in its
workspace and broadcasts it with its state (message extra ``"estimate"``).  At
each sample ``t_k = k T`` it uses **only its inbox**: the neighbours'
estimates of step ``k`` with their weights ``a_ij`` (run the loop with
``weighted=True``; with 0/1 graphs both agree) and, when pinned and heard, the
leader's state ``x_0(t_k)`` with its pinning ``b_i``.  Its local disagreement
is ``y_i = sum_j a_ij (xhat_j - xhat_i) + b_i (x_0 - xhat_i)``, and with
``hd_i = sum_j a_ij + b_i``:

* ``scheme="explicit"`` (the thesis's forward-Euler digital law): the input is
  the law at ``(x_i, xhat_i)``, then ``xhat_i+ = xhat_i + T f(xhat_i, y_i)``;
* ``scheme="implicit"``: the correction is implicit in the own estimate and
  explicit in the neighbours' (one Jacobi sweep of the coupled implicit step,
  :func:`~dmpc.fixedtime.signals.implicit_observer_step`), followed by the
  observer's drift over ``T``, and the held input solves the implicit
  discretisation of the nominal error dynamics over ``T`` (the protocols'
  ``control_implicit`` / ``law``).

With the plain loop an agent hears its neighbours once per sample (one sweep:
near consensus the estimates only average, by ``D^-1 A`` per sample).  Run with
the :class:`~dmpc.strategies.ExchangeRounds` strategy, the agents exchange
their provisional corrections ``rounds`` times within the sample
(:meth:`FixedTimeAgent.exchange_value`): round ``r`` uses the neighbours'
round ``r - 1`` corrections and the agent's own uncorrected estimate, i.e.
``r`` Jacobi sweeps (what :func:`dmpc.fixedtime.simulate` does, default 3 for
the linear protocols).  The explicit law reads only the values of ``t_k``;
rounds change nothing there.

The law code is the protocols' own (evaluated on the agent's single row with
its own gains).  The followers' plant is a
:class:`~dmpc.plants.ode.SubstepPlant` (what :func:`dmpc.fixedtime.simulate`
builds with the disturbance); without it each agent's default plant integrates
its own dynamics with ``T / 10`` substeps and no disturbance.

Example
-------
>>> import numpy as np, dmpc
>>> from dmpc import fixedtime as ft
>>> from dmpc.fixedtime.agents import LinearFixedTimeAgent
>>> from dmpc.graphs import thesis_fig22_followers
>>> net = ft.LeaderFollowerNetwork(*thesis_fig22_followers())
>>> p = ft.SingleIntegratorProtocol(net, 0.5, 0.5, 0.3, np.pi, u0_max=0.1, d_max=0.2)
>>> from dmpc.strategies import ExchangeRounds
>>> r = dmpc.simulate(LinearFixedTimeAgent(p, 0.1), net.A, np.arange(6.0)[:, None], 80,
...                   leader=np.array([0.5]), pinning=net.b, weighted=True, leader_preview=False,
...                   strategy=ExchangeRounds(3))
>>> bool(r.settling_time(0.05) <= p.settling_bound), r.x_hat.shape, r.meta["strategy"]
(True, (81, 6, 1), {'type': 'ExchangeRounds', 'rounds': 3})
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..controllers.contract import AgentData, Inbox, StepInfo
from ..controllers.registry import register_builder
from ..errors import DimensionError, ParameterError
from ..plants.ode import substeps_of
from ..validation import numbers, positive_float
from .explicit_limit import check_explicit_observer
from .signals import implicit_observer_step

__all__ = [
    "BoundedConsensusAgent",
    "BoundedTrackingAgent",
    "FixedTimeAgent",
    "FixedTimeWorkspace",
    "FollowerPlant",
    "HeldInput",
    "LinearFixedTimeAgent",
    "LocalView",
    "UnicycleConsensusAgent",
    "UnicycleTrackingAgent",
    "build_fixed_time",
    "protocol_from_spec",
]

SCHEMES = ("implicit", "explicit")


# ----------------------------------------------------------------------------- plan, workspace, reference
class HeldInput:
    """The plan of a fixed-time agent: one input held over the sample (no prediction, ``Hp = 0``).

    Parameters
    ----------
    u : numpy.ndarray, shape (m,)
        Input held over ``[t_k, t_{k+1})``.
    n : int
        State size (for the empty ``states``).
    """

    __slots__ = ("_n", "_u")

    def __init__(self, u: np.ndarray, n: int):
        self._u = np.asarray(u, dtype=float)
        self._n = int(n)

    @property
    def first_input(self) -> np.ndarray:
        """The held input (m,)."""
        return self._u

    @property
    def inputs(self) -> np.ndarray:
        """No planned inputs beyond the sample: shape (0, m)."""
        return np.zeros((0, self._u.size))

    @property
    def states(self) -> np.ndarray:
        """No predicted states: shape (0, n)."""
        return np.zeros((0, self._n))

    def shifted(self, x: np.ndarray, u_prev: np.ndarray) -> HeldInput:
        """Return the same held input (a law without prediction has nothing to shift)."""
        return self

    def __repr__(self) -> str:
        return f"HeldInput({self._u.tolist()})"


@dataclass
class FixedTimeWorkspace:
    """One agent's memory: its estimate of the leader and the update waiting for the plant to move.

    Attributes
    ----------
    estimate : numpy.ndarray, shape (n,), or None
        ``xhat_i(k)``, broadcast at step ``k`` (``None`` until first used: then the
        controller's ``xhat0`` row, or the agent's own initial state).
    pending : numpy.ndarray, shape (n,), or None
        ``xhat_i(k+1)``, computed by the decision and committed by ``observe``.
    corrected, pending_corrected : numpy.ndarray, shape (n,), or None
        The corrected estimate of the last sample (rate of ``hat x_2`` in the printed (2.85)).
    mode, pending_mode : int or None
        Mode of the bounded laws' last decision (:data:`dmpc.fixedtime.pathframe.MODES`), and the
        one of this decision, committed by ``observe``.
    """

    estimate: np.ndarray | None = None
    pending: np.ndarray | None = None
    corrected: np.ndarray | None = None
    pending_corrected: np.ndarray | None = None
    mode: int | None = None
    pending_mode: int | None = None


@dataclass(frozen=True)
class LocalView:
    """What agent ``i`` knows at ``t_k``: its own estimate and state, its neighbours' estimates, the leader.

    Attributes
    ----------
    step : int
        ``k``.
    time : float
        ``t_k``, seconds.
    estimate : numpy.ndarray, shape (n,)
        Own estimate ``xhat_i(k)``.
    weights : numpy.ndarray, shape (d,)
        ``a_ij`` of the ``d`` neighbours heard.
    neighbor_estimates : numpy.ndarray, shape (d, n)
        Their broadcast estimates ``xhat_j(k)``.
    leader : numpy.ndarray, shape (n,), or None
        ``x_0(t_k)`` when pinned and heard.
    pinning : float
        ``b_i`` (counts only when ``leader`` is not ``None``).
    """

    step: int
    time: float
    estimate: np.ndarray
    weights: np.ndarray
    neighbor_estimates: np.ndarray
    leader: np.ndarray | None
    pinning: float
    sources: tuple[int, ...] = field(default=())

    @property
    def degree(self) -> float:
        """``hd_i = sum_j a_ij + b_i`` over what was heard (the diagonal of ``L + B``)."""
        return float(self.weights.sum()) + (self.pinning if self.leader is not None else 0.0)

    @property
    def disagreement(self) -> np.ndarray:
        """``y_i = sum_j a_ij (xhat_j - xhat_i) + b_i (x_0 - xhat_i)``, shape (n,)."""
        y = (self.weights[:, None] * (self.neighbor_estimates - self.estimate[None, :])).sum(axis=0)
        if self.leader is not None:
            y = y + self.pinning * (self.leader - self.estimate)
        return y


class FollowerPlant:
    """One follower's own dynamics (``protocol.plant_step``) over a step, substeps of at most ``dt``, no disturbance.

    Parameters
    ----------
    protocol : object
        With ``plant_step(t, h, x (rows, n), u (rows, m), d (rows, m))``, ``n``, ``m``.
    dt : float
        Largest substep, seconds.
    """

    def __init__(self, protocol: Any, dt: float):
        self.protocol = protocol
        self.n, self.m = int(protocol.n), int(protocol.m)
        self.dt = positive_float("dt", dt)

    def step(self, t: float, dt: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return the state(s) after ``dt`` seconds; ``x`` (n,) or (K, n), ``u`` (m,) or (K, m)."""
        X, U = np.atleast_2d(np.asarray(x, dtype=float)), np.atleast_2d(np.asarray(u, dtype=float))
        n_sub = substeps_of(dt, self.dt)
        h = dt / n_sub
        with np.errstate(all="ignore"):
            for j in range(n_sub):
                X = self.protocol.plant_step(t + j * h, h, X, U, np.zeros_like(U))
        return X[0] if np.ndim(x) == 1 else X

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"type": "FollowerPlant", "protocol": self.protocol.describe().get("protocol"), "substep": self.dt}


# ----------------------------------------------------------------------------- the common agent
class FixedTimeAgent:
    """Base of the sampled-data fixed-time agents (the :class:`~dmpc.controllers.contract.Controller` contract).

    Parameters
    ----------
    protocol : object
        The fixed-time protocol (gains, laws); shared by every agent of the team.
    T : float
        Sample period, seconds (thesis: 0.1 s, the Minilab's 10 Hz).
    scheme : {"implicit", "explicit"}
        Digital law (see the module docstring).
    xhat0 : array_like, shape (N, n), optional
        Initial estimates, row ``i`` for agent ``i`` (the team's initial
        condition, known to all like a formation); default: each agent's own
        initial state.

    Attributes
    ----------
    kind : str
        ``"fixed-time"``: teams of these agents return a :class:`~dmpc.fixedtime.FixedTimeResult`.
    n, m, p : int
        State, input and shared-output sizes (``p = n``: the team agrees on the leader's state).
    record_fields : dict
        ``"estimate"`` (n,): ``xhat_i(k)`` used at step ``k``; ``"estimate_next"`` (n,): ``xhat_i(k+1)``.

    Raises
    ------
    ParameterError
        Unknown ``scheme``, non-positive ``T``, a protocol without the local laws;
        ``scheme="explicit"`` with a ``T`` at which the protocol's explicit observer step expands every
        nonzero estimation error (:func:`~dmpc.fixedtime.explicit_limit.check_explicit_observer`).
    DimensionError
        ``xhat0`` of the wrong shape.
    """

    kind = "fixed-time"
    Hp = 0
    exchange = "state"
    #: The shared output is the state itself (messages carry no separate output).
    output_is_state = True
    _needs: tuple[str, ...] = ("plant_step", "describe")

    def __init__(self, protocol: Any, T: float, scheme: str = "implicit", *, xhat0: object = None):
        missing = [name for name in self._needs if not callable(getattr(protocol, name, None))]
        if missing:
            raise ParameterError(f"protocol {type(protocol).__name__} lacks the local law(s) {missing}")
        if not isinstance(scheme, str) or scheme not in SCHEMES:
            raise ParameterError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
        self.protocol = protocol
        self.T = positive_float("T", T)
        self.scheme = scheme
        self.n = int(protocol.n)
        self.m = int(protocol.m)
        self.p = self.n
        self.xhat0 = self._initial_estimates(xhat0)
        self.record_fields: Mapping[str, tuple[int, ...]] = {"estimate": (self.n,), "estimate_next": (self.n,)}
        gains = getattr(protocol, "observer_gains", None)
        net = getattr(protocol, "net", None)
        if scheme == "explicit" and callable(gains) and net is not None:  # a tracker has no observer
            check_explicit_observer(net.H, *gains(), self.T, name="T")

    def _initial_estimates(self, xhat0: object) -> np.ndarray | None:
        if xhat0 is None:
            return None
        arr = numbers("xhat0", xhat0, f"(N, {self.n})").copy()
        if self.n == 1 and arr.ndim == 1:
            arr = arr[:, None]
        if arr.ndim != 2 or arr.shape[1] != self.n:
            raise DimensionError(f"xhat0 must have shape (N, {self.n}), got shape {np.shape(xhat0)}")
        arr.setflags(write=False)
        return arr

    # ------------------------------------------------------------------ contract
    def output(self, x: np.ndarray) -> np.ndarray:
        """Return the shared output, the whole state: ``y = x``."""
        return np.asarray(x, dtype=float)

    def workspace(self, **options: Any) -> FixedTimeWorkspace:
        """Return a fresh estimator memory; these laws take no loop options (no solver, no disturbance estimate)."""
        bad = sorted(k for k, v in options.items() if v not in (None, False, {}))
        if bad:
            raise ParameterError(f"{type(self).__name__} does not take the loop option(s) {bad}")
        return FixedTimeWorkspace()

    def _estimate(self, agent: AgentData) -> np.ndarray:
        ws: FixedTimeWorkspace = agent.workspace
        if ws.estimate is None:
            if self.xhat0 is not None:
                if agent.id >= self.xhat0.shape[0]:
                    raise DimensionError(f"xhat0 has {self.xhat0.shape[0]} rows, no estimate for agent {agent.id}")
                ws.estimate = self.xhat0[agent.id].copy()
            else:
                ws.estimate = np.array(agent.x, dtype=float)
        return ws.estimate

    def reference(self, agent: AgentData, inbox: Inbox) -> LocalView:
        """Return the agent's local view at ``t_k`` from its own estimate and its inbox only.

        Neighbours whose message carries no ``"estimate"`` are not used.
        """
        used = [(j, w, msg.extra("estimate")) for j, (w, msg) in sorted(inbox.neighbors.items())]
        used = [(j, w, e) for j, w, e in used if e is not None and e.shape == (self.n,)]
        weights = np.array([w for _, w, _ in used], dtype=float)
        estimates = np.array([e for _, _, e in used], dtype=float).reshape(len(used), self.n)
        leader = None if inbox.leader is None else inbox.leader.state_array
        return LocalView(inbox.step, inbox.time, self._estimate(agent).copy(), weights, estimates, leader,
                         float(agent.pinning), tuple(j for j, _, _ in used))  # fmt: skip

    def decide(self, agent: AgentData, reference: LocalView) -> tuple[HeldInput | None, StepInfo]:
        """Update the estimate and compute the held input (the update is committed by :meth:`observe`)."""
        start = time.perf_counter()
        with np.errstate(all="ignore"):
            xhat_next, corrected, u, extras = self._update(agent, reference)
        u = np.asarray(u, dtype=float).reshape(self.m)
        ws: FixedTimeWorkspace = agent.workspace
        ws.pending, ws.pending_corrected = xhat_next, corrected
        ok = bool(np.all(np.isfinite(u)))
        info = StepInfo("ok" if ok else "diverged", ok, time.perf_counter() - start, 0,
                        {"estimate": reference.estimate, "estimate_next": xhat_next, **extras})  # fmt: skip
        return HeldInput(u, self.n), info

    def exchange_value(self, agent: AgentData, reference: LocalView) -> dict[str, np.ndarray]:
        """Return the provisional estimate broadcast in a further exchange round of this sample.

        Used by :class:`~dmpc.strategies.ExchangeRounds`: implicit scheme, the
        corrected estimate of this round (the own estimate implicit, the
        neighbours' values of ``reference`` explicit), so ``r`` rounds are ``r``
        Jacobi sweeps of the coupled implicit observer step; explicit scheme,
        the uncorrected estimate (forward Euler reads only the values of
        ``t_k``: further rounds change nothing).

        Parameters
        ----------
        agent : AgentData
            The agent (its workspace holds ``xhat_i(k)``, unchanged by the rounds).
        reference : LocalView
            Its local view of this round.

        Returns
        -------
        dict
            ``{"estimate": (n,) array}``.
        """
        if self.scheme == "explicit":
            return {"estimate": reference.estimate}
        with np.errstate(all="ignore"):
            return {"estimate": self._corrected(reference)}

    def fallback(self, agent: AgentData) -> HeldInput:
        """Return a zero input (stop): applied when the law's value is not finite."""
        return HeldInput(np.zeros(self.m), self.n)

    def observe(self, agent: AgentData, u: np.ndarray, x_next: np.ndarray) -> None:
        """Commit the estimate update of this sample: ``xhat_i(k+1)`` becomes the broadcast estimate."""
        ws: FixedTimeWorkspace = agent.workspace
        if ws.pending is not None:
            ws.estimate, ws.pending = ws.pending, None
            ws.corrected, ws.pending_corrected = ws.pending_corrected, None
        if ws.pending_mode is not None:
            ws.mode, ws.pending_mode = ws.pending_mode, None

    def message_extras(self, agent: AgentData) -> dict[str, np.ndarray]:
        """Return the estimate of the leader state, broadcast with the state (key ``"estimate"``)."""
        return {"estimate": self._estimate(agent)}

    def plant(self) -> FollowerPlant:
        """Return the follower's own dynamics with ``T / 10`` substeps, no disturbance."""
        return FollowerPlant(self.protocol, self.T / 10)

    def describe(self) -> dict[str, Any]:
        """Return a JSON-able spec (:func:`dmpc.controllers.build` rebuilds an equal controller from it)."""
        return {"type": type(self).__name__, "protocol": self.protocol.describe(), "T": self.T,
                "scheme": self.scheme, "xhat0": None if self.xhat0 is None else self.xhat0.tolist()}  # fmt: skip

    def __repr__(self) -> str:
        name = self.protocol.describe().get("protocol", type(self.protocol).__name__)
        return f"{type(self).__name__}({name!r}, T={self.T:g}, scheme={self.scheme!r})"

    # ------------------------------------------------------------------ the law
    def _corrected(self, view: LocalView) -> np.ndarray:
        """Return the implicit correction at ``t_k``, (n,): own estimate implicit, the view's neighbours explicit."""
        hd = view.degree
        if hd <= 0:
            return view.estimate
        rho, sigma = self.protocol.observer_gains()
        return implicit_observer_step(view.estimate[None], view.disagreement[None], hd, self.T, rho, sigma)[0]

    def _observer(self, view: LocalView) -> tuple[np.ndarray, np.ndarray]:
        """``(corrected, next)`` estimates: the correction at ``t_k`` and ``xhat_i(k+1)``."""
        proto, T, xhat = self.protocol, self.T, view.estimate
        if self.scheme == "explicit":
            return xhat, xhat + T * proto.observer_rate(xhat[None], view.disagreement[None])[0]
        corrected = self._corrected(view)
        return corrected, proto.observer_predict(view.time, T, corrected[None])[0]

    def _update(self, agent: AgentData, view: LocalView) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, dict]:
        """Return ``(xhat_next, corrected, u, extras)``."""
        raise NotImplementedError  # pragma: no cover


class LinearFixedTimeAgent(FixedTimeAgent):
    """A single- or double-integrator follower (thesis Algorithms 2 and 4).

    The protocol is a :class:`~dmpc.fixedtime.SingleIntegratorProtocol` or a
    :class:`~dmpc.fixedtime.DoubleIntegratorProtocol`.  Agent ``i`` uses its own
    gains (row ``i`` of the protocol's ``a``).  See :class:`FixedTimeAgent` for
    the parameters.
    """

    _needs = ("plant_step", "describe", "observer_rate", "observer_gains", "observer_predict", "control",
              "control_implicit")  # fmt: skip

    def _update(self, agent: AgentData, view: LocalView) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, dict]:
        proto, i = self.protocol, agent.id
        if i >= proto.N:
            raise DimensionError(f"agent {i} has no gains in a protocol of N = {proto.N} followers")
        _, xhat_next = self._observer(view)
        x = np.asarray(agent.x, dtype=float)[None]
        if self.scheme == "explicit":
            u = proto.control(view.time, x, view.estimate[None], rows=[i])
        else:
            u = proto.control_implicit(view.time, self.T, x, xhat_next[None], np.zeros((1, self.m)), rows=[i])
        return xhat_next, None, u[0], {}


class UnicycleConsensusAgent(FixedTimeAgent):
    """A chained-form unicycle follower of a :class:`~dmpc.fixedtime.UnicycleProtocol` (Algorithm 6).

    Records ``"singular"`` (1 where ``|hat x_2| < x2_min`` switched ``Sigma_2`` to
    its degraded law).  With ``literal=True`` the feed-forward rate of
    ``hat x_2`` is the difference of the agent's corrected estimates of two
    consecutive samples.  See :class:`FixedTimeAgent` for the parameters.
    """

    _needs = ("plant_step", "describe", "observer_rate", "observer_gains", "observer_predict", "law")

    def __init__(self, protocol: Any, T: float, scheme: str = "implicit", *, xhat0: object = None):
        super().__init__(protocol, T, scheme, xhat0=xhat0)
        self.record_fields = {**self.record_fields, "singular": ()}

    def _update(self, agent: AgentData, view: LocalView) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, dict]:
        corrected, xhat_next = self._observer(view)
        x = np.asarray(agent.x, dtype=float)[None]
        if self.scheme == "explicit":
            u, sing = self.protocol.law(view.time, 0.0, x, view.estimate[None], view.estimate[None], None,
                                        np.zeros(1))  # fmt: skip
        else:
            prev = agent.workspace.corrected
            rate = np.zeros(1) if prev is None else np.array([(corrected[1] - prev[1]) / self.T])
            u, sing = self.protocol.law(view.time, self.T, x, corrected[None], xhat_next[None], None, rate)
        return xhat_next, corrected, u[0], {"singular": float(sing[0])}


class UnicycleTrackingAgent(FixedTimeAgent):
    """A chained-form unicycle tracking a known reference, :class:`~dmpc.fixedtime.UnicycleTracking` (Algorithm 5).

    The reference state ``x_d(t_k)`` is the leader's message (the agent must be
    pinned); its input ``u_d(t)`` (the feed-forward of (2.54)) is known to the
    agent.  The "estimate" is the last reference received.

    Parameters
    ----------
    protocol : UnicycleTracking
        Gains and laws.
    T : float
        Sample period, seconds.
    scheme : {"implicit", "explicit"}
        ``"explicit"``: the law at the sample; ``"implicit"``: the held input of
        the implicit discretisation over ``T`` (:func:`~dmpc.fixedtime.sliding_mode.implicit_smc`).
    leader_input : callable, optional
        ``u_d(t) -> (2,)``; default zero.
    xhat0 : ignored
        Present for the common signature.
    """

    _needs = ("plant_step", "describe", "law")

    def __init__(
        self, protocol: Any, T: float, scheme: str = "implicit", *, leader_input: Callable[[float], Any] | None = None,
        xhat0: object = None,
    ):  # fmt: skip
        super().__init__(protocol, T, scheme)
        if leader_input is not None and not callable(leader_input):
            raise ParameterError(f"leader_input must be a callable t -> (2,), got {leader_input!r}")
        self.leader_input = leader_input
        self.record_fields = {**self.record_fields, "singular": ()}

    def _update(self, agent: AgentData, view: LocalView) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, dict]:
        xd = view.leader if view.leader is not None else view.estimate
        ud = np.zeros(2) if self.leader_input is None else np.asarray(self.leader_input(view.time), dtype=float)
        x = np.asarray(agent.x, dtype=float)[None]
        h = 0.0 if self.scheme == "explicit" else self.T
        u, sing = self.protocol.law(view.time, h, x, xd[None], xd[None], None, ud.reshape(2))
        # the "estimate" of a tracker is the reference it read at t_k (held until the next one arrives)
        return xd.copy(), None, u[0], {"estimate": xd.copy(), "singular": float(sing[0])}

    def exchange_value(self, agent: AgentData, reference: LocalView) -> dict[str, np.ndarray]:
        """Return the reference read at ``t_k`` (a tracker has no observer and no neighbours: rounds change nothing).

        Parameters
        ----------
        agent : AgentData
            The agent.
        reference : LocalView
            Its local view of this round.

        Returns
        -------
        dict
            ``{"estimate": (4,) array}``.
        """
        return {"estimate": reference.leader if reference.leader is not None else reference.estimate}

    def describe(self) -> dict[str, Any]:
        """Return the common spec plus ``leader_input`` (its ``repr``: a function is not JSON; give it to ``build``)."""
        return {**super().describe(), "leader_input": None if self.leader_input is None else repr(self.leader_input)}


class _BoundedAgent(FixedTimeAgent):
    """Common part of the bounded agents: the decision of the protocol's ``decide``."""

    def __init__(self, protocol: Any, T: float, scheme: str = "implicit", *, xhat0: object = None):
        super().__init__(protocol, T, scheme, xhat0=xhat0)
        self.record_fields = {**self.record_fields, "mode": (), "capped": ()}

    def _decide(self, agent: AgentData, view: LocalView, ref: np.ndarray) -> tuple[np.ndarray, dict]:
        ws: FixedTimeWorkspace = agent.workspace
        x = np.asarray(agent.x, dtype=float)[None]
        modes = None if ws.mode is None else np.array([ws.mode])
        u, new, info = self.protocol.decide(view.time, self.T, x, ref, modes, self.scheme)
        ws.pending_mode = int(new[0])
        return u[0], {"mode": float(new[0]), "capped": float(info["capped"][0])}


class BoundedTrackingAgent(_BoundedAgent):
    """A robot tracking the reference of the leader's messages with the bounded path-frame law.

    The protocol is a :class:`~dmpc.fixedtime.bounded_tracking.BoundedUnicycleTracking`; the
    agent must be pinned (the leader's state ``(x_d, y_d, theta_d, v_d, omega_d)`` is
    its reference).  Records ``"mode"`` (0 track, 1 align, 2 escape, -1 not started)
    and ``"capped"`` (1 where the speed was lowered for the turn-rate limit).
    See :class:`FixedTimeAgent` for the parameters.
    """

    _needs = ("plant_step", "describe", "decide")

    def _update(self, agent: AgentData, view: LocalView) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, dict]:
        xd = view.leader if view.leader is not None else view.estimate
        u, extras = self._decide(agent, view, xd[None])
        return xd.copy(), None, u, {"estimate": xd.copy(), **extras}

    def exchange_value(self, agent: AgentData, reference: LocalView) -> dict[str, np.ndarray]:
        """Return the reference read at ``t_k`` (a tracker exchanges nothing: rounds change nothing)."""
        return {"estimate": reference.leader if reference.leader is not None else reference.estimate}


class BoundedConsensusAgent(_BoundedAgent):
    """A follower of a :class:`~dmpc.fixedtime.bounded_consensus.BoundedUnicycleProtocol`.

    Its observer is the implicit one of :class:`FixedTimeAgent` on the leader's
    ``(x, y, theta, v, omega)``; it tracks its corrected estimate shifted by its
    formation offset (held still until ``T_o``).  Records ``"mode"`` and ``"capped"``
    as :class:`BoundedTrackingAgent`.
    """

    _needs = ("plant_step", "describe", "observer_rate", "observer_gains", "observer_predict", "decide",
              "references")  # fmt: skip

    def _update(self, agent: AgentData, view: LocalView) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, dict]:
        if agent.id >= self.protocol.N:
            raise DimensionError(f"agent {agent.id} has no offset in a protocol of N = {self.protocol.N} followers")
        corrected, xhat_next = self._observer(view)
        u, extras = self._decide(agent, view, self.protocol.references(corrected[None], rows=[agent.id]))
        return xhat_next, corrected, u, extras


# ----------------------------------------------------------------------------- rebuilding from a spec
def protocol_from_spec(spec: Mapping[str, Any]) -> Any:
    """Rebuild a fixed-time protocol from its ``describe()`` dict.

    Parameters
    ----------
    spec : mapping
        ``protocol.describe()``: ``{"protocol": "single-integrator" | "double-integrator" |
        "unicycle-consensus" | "unicycle-tracking", ...}``.

    Returns
    -------
    SingleIntegratorProtocol, DoubleIntegratorProtocol, UnicycleProtocol or UnicycleTracking

    Raises
    ------
    ParameterError
        Unknown protocol name or a missing parameter.
    """
    from .. import fixedtime as ft

    if not isinstance(spec, Mapping) or "protocol" not in spec:
        raise ParameterError(f"a fixed-time protocol spec is a mapping with a 'protocol' key, got {spec!r}")
    kind = spec["protocol"]
    known = [
        "single-integrator",
        "double-integrator",
        "unicycle-consensus",
        "unicycle-tracking",
        "bounded-unicycle-tracking",
        "bounded-unicycle-consensus",
    ]
    if kind not in known:
        raise ParameterError(f"unknown fixed-time protocol {kind!r}; known: {known}")
    try:
        if kind.startswith("bounded-"):
            from .pathframe import PathFrameLaw

            law = PathFrameLaw.from_dict(spec["law"])
            if kind == "bounded-unicycle-tracking":
                return ft.BoundedUnicycleTracking(law, saturate=spec["saturate"])
            net = ft.LeaderFollowerNetwork(spec["network"]["adjacency"], spec["network"]["pinning"])
            gains = {"eps": spec["eps_design"]} if spec["eps_design"] is not None else \
                {"rho": spec["rho"], "sigma": spec["sigma"]}  # fmt: skip
            return ft.BoundedUnicycleProtocol(net, law, u0_max=spec["u0_max"], offsets=spec["offsets"],
                                              saturate=spec["saturate"], strict=spec["strict"], **gains)  # fmt: skip
        if kind == "unicycle-tracking":
            return ft.UnicycleTracking(spec["alpha1"], spec["beta1"], spec["alpha2"], spec["beta2"], spec["d_max"],
                                       literal=spec["literal"], v_max=spec["v_max"], x2_min=spec["x2_min"],
                                       hold_margin=spec["hold_margin"], u2_before=spec["u2_before"])  # fmt: skip
        net = ft.LeaderFollowerNetwork(spec["network"]["adjacency"], spec["network"]["pinning"])
        if kind == "single-integrator":
            return ft.SingleIntegratorProtocol(net, spec["alpha"], spec["beta"], spec["a"], spec["eps"],
                                               spec["u0_max"], spec["d_max"], dim=spec["dim"], form=spec["form"],
                                               check=spec["check"])  # fmt: skip
        if kind == "double-integrator":
            return ft.DoubleIntegratorProtocol(net, spec["alpha1"], spec["beta1"], spec["alpha2"], spec["beta2"],
                                               spec["a"], spec["eps"], spec["u0_max"], spec["d_max"],
                                               dim=spec["dim"], check=spec["check"])  # fmt: skip
        if kind == "unicycle-consensus":
            gains = {"eps": spec["eps_design"]} if spec["eps_design"] is not None else \
                {"rho": spec["rho"], "sigma": spec["sigma"]}  # fmt: skip
            return ft.UnicycleProtocol(net, spec["alpha1"], spec["beta1"], spec["alpha2"], spec["beta2"], spec["a"],
                                       spec["b"], u0_max=spec["u0_max"], d_max=spec["d_max"], literal=spec["literal"],
                                       v_max=spec["v_max"], x2_min=spec["x2_min"], final_law=spec["final_law"],
                                       strict=spec["strict"], **gains)  # fmt: skip
    except KeyError as exc:
        raise ParameterError(f"fixed-time protocol spec {kind!r} lacks the parameter {exc.args[0]!r}") from None
    raise AssertionError("unreachable")  # pragma: no cover


_AGENT_KEYS = {"type", "protocol", "T", "scheme", "xhat0", "leader_input"}


@register_builder("BoundedTrackingAgent")
@register_builder("BoundedConsensusAgent")
@register_builder("LinearFixedTimeAgent")
@register_builder("UnicycleConsensusAgent")
@register_builder("UnicycleTrackingAgent")
def build_fixed_time(spec: Mapping[str, Any]) -> FixedTimeAgent:
    """Rebuild a fixed-time agent's controller from its spec (the output of its ``describe()``).

    A tracker's reference input ``u_d(t)`` is a function: give it as
    ``spec["leader_input"]`` (a callable); its ``repr`` string from ``describe()``
    is refused.

    Raises
    ------
    ParameterError
        Unknown keys, an unknown type or protocol, a non-callable ``leader_input``.
    """
    unknown = sorted(set(spec) - _AGENT_KEYS)
    if unknown:
        raise ParameterError(f"{spec.get('type')} spec has unknown keys {unknown}; known: {sorted(_AGENT_KEYS)}")
    protocol = protocol_from_spec(spec["protocol"])
    kind, T, scheme = spec["type"], float(spec["T"]), spec.get("scheme", "implicit")
    if kind in ("BoundedTrackingAgent", "BoundedConsensusAgent"):
        cls_b = BoundedTrackingAgent if kind == "BoundedTrackingAgent" else BoundedConsensusAgent
        return cls_b(protocol, T, scheme, xhat0=spec.get("xhat0"))
    if kind == "UnicycleTrackingAgent":
        ud = spec.get("leader_input")
        if ud is not None and not callable(ud):
            raise ParameterError("leader_input of a UnicycleTrackingAgent spec must be the callable u_d(t) "
                                 f"(describe() stores only its repr), got {ud!r}")  # fmt: skip
        return UnicycleTrackingAgent(protocol, T, scheme, leader_input=ud)
    cls = {"LinearFixedTimeAgent": LinearFixedTimeAgent, "UnicycleConsensusAgent": UnicycleConsensusAgent}[kind]
    return cls(protocol, T, scheme, xhat0=spec.get("xhat0"))
