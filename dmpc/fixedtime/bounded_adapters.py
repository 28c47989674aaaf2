"""Per-run bridges between the bounded unicycle protocols and the continuous engine.

The continuous engine :func:`dmpc.fixedtime.simulation.simulate` takes a
:class:`~dmpc.fixedtime.simulation.FixedTimeSystem`; these adapters hold the modes of the path-frame
law across steps (a step is accepted when the engine moves past it), hold the input over the sliver
steps that only reach a record time, and supply the observer: none for the tracker (its reference is
known exactly), the coupled implicit step
(:func:`~dmpc.fixedtime.chained_observer.implicit_correction`) for the consensus.  With a sample
period the engine runs the agents of :mod:`dmpc.fixedtime.agents` instead.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from .bounded_system import twist_leader_rhs
from .chained_observer import implicit_correction
from .simulation import FixedTimeSystem

if TYPE_CHECKING:
    from .bounded_base import _BoundedBase
    from .bounded_consensus import BoundedUnicycleProtocol

__all__: list[str] = []


class _Adapter(FixedTimeSystem):
    """Per-run bridge between a bounded protocol and the fixed-time engine (modes held across steps)."""

    n = 5
    m = 2

    def __init__(self, proto: _BoundedBase, N: int, leader_input: Callable, dt: float):
        self.p = proto
        self.N = N
        self.leader_input = leader_input
        self.observer_time = proto.observer_time
        self.exchange_rounds = getattr(proto, "exchange_rounds", 1)
        self.name = proto.name
        self.dt = dt
        self.modes: np.ndarray | None = None
        self._pending: tuple[float, np.ndarray] | None = None
        self.xh_now: np.ndarray | None = None
        self._last_u: np.ndarray | None = None
        self.capped = 0

    def describe(self) -> dict[str, Any]:
        return self.p.describe()

    def leader_rhs(self, t: float, x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        return twist_leader_rhs(x0, u0)

    def plant_rhs(self, t: float, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        lim = self.p.plant_limits
        cmd = (
            u
            if lim is None
            else np.column_stack([np.clip(u[:, 0], -lim[0], lim[0]), np.clip(u[:, 1], -lim[1], lim[1])])
        )
        v, w = cmd[:, 0] + d[:, 0], cmd[:, 1] + d[:, 1]
        zero = np.zeros(x.shape[0])
        return np.column_stack([v * np.cos(x[:, 2]), v * np.sin(x[:, 2]), w, zero, zero])

    def plant_step(self, t: float, h: float, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self.p.plant_step(t, h, x, u, d)

    def sampled_controller(self, T: float, scheme: str, xhat0: np.ndarray | None = None) -> Any:
        return self.p.sampled_agent(T, scheme, self.leader_input, xhat0)

    def _references(self, xh: np.ndarray) -> np.ndarray:
        return self.p.references(xh)

    def _decide(self, t: float, h: float, x: np.ndarray, xh: np.ndarray, scheme: str) -> np.ndarray:
        if self._pending is not None and t > self._pending[0] + 1e-15:
            self.modes = self._pending[1]  # the previous step was accepted
        if h < 0.5 * self.dt and self._last_u is not None:
            # a sliver step that only reaches a record time: hold the input (the law over a vanishing step
            # would resolve round-off errors as if they were real: the sliding curve is not Lipschitz at 0)
            return self._last_u
        u, new, info = self.p.decide(t, h, x, self._references(xh), self.modes, scheme)
        self._pending = (t, new)
        self._last_u = u
        self.capped += int(np.any(info["capped"]))
        return u

    def control(self, t: float, x: np.ndarray, xhat: np.ndarray, rows: Any = None) -> np.ndarray:
        return self._decide(t, self.dt, x, xhat, "explicit")

    def control_implicit(self, t: float, h: float, x: np.ndarray, xhat_next: np.ndarray, d: np.ndarray,
                         rows: Any = None) -> np.ndarray:  # fmt: skip
        xh = self.xh_now if self.xh_now is not None else xhat_next
        return self._decide(t, h, x, xh, "implicit")


class _TrackingAdapter(_Adapter):
    def observer_rhs(self, t: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        u0 = np.asarray(self.leader_input(t), dtype=float)
        return np.array([twist_leader_rhs(row, u0) for row in xhat])

    def observer_predict(self, t: float, h: float, xhat: np.ndarray) -> np.ndarray:
        self.xh_now = xhat
        return xhat

    def observer_correct(self, t: float, h: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return np.broadcast_to(x0, (self.N, 5)).copy()  # the reference is known exactly

    def default_xhat0(self, x0: np.ndarray, leader_x0: np.ndarray) -> np.ndarray:
        return np.broadcast_to(leader_x0, (self.N, 5)).copy()

    def communication(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros((self.N, self.N)), np.ones(self.N)


class _ConsensusAdapter(_Adapter):
    def __init__(self, proto: BoundedUnicycleProtocol, leader_input: Callable, dt: float):
        super().__init__(proto, proto.net.N, leader_input, dt)
        self.net = proto.net
        self._hinv = np.linalg.inv(proto.net.H)

    def observer_rhs(self, t: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return self.p.observer_rate(xhat, self.net.disagreement(xhat, x0))

    def observer_predict(self, t: float, h: float, xhat: np.ndarray) -> np.ndarray:
        self.xh_now = xhat
        return self.p.observer_predict(t, h, xhat)

    def observer_correct(self, t: float, h: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return implicit_correction(self.net.H, self._hinv, xhat, x0, h, self.p.rho, self.p.sigma)
