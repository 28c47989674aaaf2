"""Per-run bridges between the chained unicycle protocols and the continuous engine.

The continuous engine :func:`dmpc.fixedtime.simulation.simulate` takes a
:class:`~dmpc.fixedtime.simulation.FixedTimeSystem`; these adapters supply the protocol-specific
implicit pieces:

* observer: implicit Euler of the *coupled* set-valued observer (sign and quadratic terms, all
  followers at once, an exact active-set solve,
  :func:`~dmpc.fixedtime.chained_observer.implicit_correction`); the tracker knows its reference exactly;
* controller: the sign multiplier is chosen so that the semi-implicit Euler step lands on the
  sliding surface when it can (Filippov equivalent control, Acary-Brogliato), the power terms are
  explicit (the protocols' ``law`` with ``h > 0`` and a disturbance);
* sampled data: the agents of :mod:`dmpc.fixedtime.agents`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from .chained_observer import implicit_correction
from .chained_system import _ChainedAdapter

if TYPE_CHECKING:
    from .chained_consensus import UnicycleProtocol
    from .chained_tracking import UnicycleTracking

__all__: list[str] = []


class _TrackingAdapter(_ChainedAdapter):
    name = "unicycle-tracking"

    def __init__(self, proto: UnicycleTracking, N: int, leader_input: Callable):
        super().__init__(proto, N, leader_input)
        self.observer_time = 0.0

    def observer_rhs(self, t: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        u0 = np.asarray(self.leader_input(t), dtype=float)
        return np.column_stack([xhat[:, 1], np.full(self.N, u0[0]), xhat[:, 3] * xhat[:, 1], np.full(self.N, u0[1])])

    def observer_predict(self, t: float, h: float, xhat: np.ndarray) -> np.ndarray:
        self.xh_now = xhat
        return xhat

    def observer_correct(self, t: float, h: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return np.broadcast_to(x0, (self.N, 4)).copy()  # the reference is known exactly

    def default_xhat0(self, x0: np.ndarray, leader_x0: np.ndarray) -> np.ndarray:
        return np.broadcast_to(leader_x0, (self.N, 4)).copy()

    def communication(self) -> tuple[np.ndarray, np.ndarray]:
        """Independent robots: no follower links, every robot hears the reference."""
        return np.zeros((self.N, self.N)), np.ones(self.N)

    def sampled_controller(self, T: float, scheme: str, xhat0: np.ndarray | None = None) -> Any:
        from .agents import UnicycleTrackingAgent

        return UnicycleTrackingAgent(self.p, T, scheme, leader_input=self.leader_input)

    def control(self, t: float, x: np.ndarray, xhat: np.ndarray, rows: Any = None) -> np.ndarray:
        return self._law(t, 0.0, x, xhat, xhat, None)

    def control_implicit(
        self, t: float, h: float, x: np.ndarray, xhat_next: np.ndarray, d: np.ndarray, rows: Any = None
    ) -> np.ndarray:
        xd = self.xh_now if self.xh_now is not None else xhat_next
        return self._law(t, h, x, xd, xhat_next, d)

    def _law(
        self, t: float, h: float, x: np.ndarray, xd: np.ndarray, xd_next: np.ndarray, d: np.ndarray | None
    ) -> np.ndarray:
        u, sing = self.p.law(t, h, x, xd, xd_next, d, np.asarray(self.leader_input(t), dtype=float))
        self.singular_hits += int(np.any(sing))
        return u


class _ConsensusAdapter(_ChainedAdapter):
    name = "unicycle-consensus"

    def __init__(self, proto: UnicycleProtocol, leader_input: Callable):
        super().__init__(proto, proto.net.N, leader_input)
        self.net = proto.net
        self.observer_time = proto.observer_time
        self.exchange_rounds = proto.exchange_rounds
        self._hinv = np.linalg.inv(proto.net.H)

    def observer_rhs(self, t: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return self.p.observer_rate(xhat, self.p.net.disagreement(xhat, x0))

    def observer_predict(self, t: float, h: float, xhat: np.ndarray) -> np.ndarray:
        self.xh_now = xhat
        return self.p.observer_predict(t, h, xhat)

    def observer_correct(self, t: float, h: float, xhat: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return implicit_correction(self.p.net.H, self._hinv, xhat, x0, h, self.p.rho, self.p.sigma)

    def sampled_controller(self, T: float, scheme: str, xhat0: np.ndarray | None = None) -> Any:
        from .agents import UnicycleConsensusAgent

        return UnicycleConsensusAgent(self.p, T, scheme, xhat0=xhat0)

    def control(self, t: float, x: np.ndarray, xhat: np.ndarray, rows: Any = None) -> np.ndarray:
        return self._law(t, 0.0, x, xhat, xhat, None)

    def control_implicit(
        self, t: float, h: float, x: np.ndarray, xhat_next: np.ndarray, d: np.ndarray, rows: Any = None
    ) -> np.ndarray:
        xh = self.xh_now if self.xh_now is not None else xhat_next
        return self._law(t, h, x, xh, xhat_next, d)

    def _law(
        self, t: float, h: float, x: np.ndarray, xh: np.ndarray, xh_next: np.ndarray, d: np.ndarray | None
    ) -> np.ndarray:
        # x_hat_2 derivative for the literal feed-forward of (2.85)
        xh2dot = np.zeros(self.N) if h == 0 else (xh_next[:, 1] - xh[:, 1]) / h
        u, sing = self.p.law(t, h, x, xh, xh_next, d, xh2dot)
        self.singular_hits += int(np.any(sing))
        return u
