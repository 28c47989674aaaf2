r"""Observer-based bounded fixed-time leader-follower consensus of unicycles (world-frame formation).

:class:`BoundedUnicycleProtocol`: followers estimate a leader with the distributed fixed-time observer
of (2.66), written for the leader's pose and speeds (gains (2.68) of
:mod:`dmpc.fixedtime.chained_observer`, three cascaded stages: ``T_o = 3 pi / eps``), and each tracks
the estimate shifted by its world-frame formation offset with
:class:`~dmpc.fixedtime.pathframe.PathFrameLaw`; they hold still until ``T_o`` (as (2.83)-(2.85) do).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import DimensionError, ParameterError
from ..plants.kinematics import exact_step
from .bounded_adapters import _ConsensusAdapter
from .bounded_base import _BoundedBase
from .bounded_system import _fixed_steps, _leader_state, _validate_states
from .chained_observer import certified_eps, observer_gains
from .chained_system import _check_pair, _gain_issue
from .network import LeaderFollowerNetwork
from .pathframe import PathFrameLaw
from .result import FixedTimeResult
from .simulation import simulate as _engine_simulate

__all__ = ["BoundedUnicycleProtocol"]


class BoundedUnicycleProtocol(_BoundedBase):
    r"""Observer-based bounded fixed-time leader-follower consensus of unicycles (world-frame formation).

    Observer: (2.66) for the leader state ``(x, y, theta, v, omega)`` with drifts
    ``(hat v cos hat theta, hat v sin hat theta, hat omega, 0, 0)`` and gains (2.68):
    ``sigma_k = eps sqrt(N) / (2 lambda_min)^(3/2)``, ``rho_k = eps sqrt(lambda_max / (2 lambda_min))``
    plus the leader's acceleration bounds on the speed components.  The speeds converge
    first, then the heading, then the position (the cascade of Theorem 6, one more
    stage): ``T_o = 3 pi / eps``.  Until ``T_o`` the followers hold still; then follower
    ``i`` tracks ``(hat x + delta_i, hat y + delta_i, hat theta, hat v, hat omega)`` (its
    formation offset ``delta_i``, world frame: a translated unicycle path has the same
    speeds) with :class:`~dmpc.fixedtime.pathframe.PathFrameLaw`.

    Parameters
    ----------
    net : LeaderFollowerNetwork
        Undirected connected follower graph and pinning (Assumption 6).
    law : PathFrameLaw, optional
        Tracking law (default ``PathFrameLaw()``); or its parameters as keywords.
    eps : float, optional
        Observer parameter (gains (2.68)); or give ``rho`` and ``sigma``.
    u0_max : (float, float)
        Bounds of the leader's accelerations ``(|a|, |alpha|)`` (m/s^2, rad/s^2).
    offsets : array_like, shape (N, 2), optional
        World-frame formation offsets (m), default zero.
    rho, sigma : float or (5,) array_like, optional
        Explicit observer gains (the certified ``eps`` is computed from them).
    saturate : bool, optional
        The plant clips the commands to the law's limits.
    strict : bool, optional
        Raise instead of warning when the observer gains do not certify the requested ``eps``.
    **law_params
        Parameters of :class:`~dmpc.fixedtime.pathframe.PathFrameLaw`.

    Attributes
    ----------
    rho, sigma : numpy.ndarray, shape (5,)
    eps : float
        Certified: each stage satisfies ``V' <= -eps V^(1/2) - eps V^(3/2)``.
    observer_time : float
        ``T_o = 3 pi / eps``.
    exchange_rounds : int
        Exchange rounds per sample of the sampled observer (30, as :class:`~dmpc.fixedtime.UnicycleProtocol`).
    """

    name = "bounded-unicycle-consensus"
    exchange_rounds = 30

    def __init__(
        self,
        net: LeaderFollowerNetwork,
        law: PathFrameLaw | None = None,
        *,
        eps: float | None = None,
        u0_max: object = (0.0, 0.0),
        offsets: object = None,
        rho: object | None = None,
        sigma: object | None = None,
        saturate: bool = True,
        strict: bool = False,
        **law_params: Any,
    ) -> None:
        if not isinstance(net, LeaderFollowerNetwork):
            raise TypeError(f"net must be a LeaderFollowerNetwork, got {type(net).__name__}")
        self.net = net
        self._init_law(law, bool(saturate), law_params)
        self.u0_max = _check_pair("u0_max", u0_max)
        self.strict = bool(strict)
        N = net.N
        off = np.zeros((N, 2)) if offsets is None else np.asarray(offsets, dtype=float)
        if off.shape != (N, 2):
            raise DimensionError(f"offsets must have shape ({N}, 2), got shape {off.shape}")
        if not np.all(np.isfinite(off)):
            raise ParameterError("offsets must be finite")
        self.offsets = off
        lmax = net.lambda_max
        lead = np.array([0.0, 0.0, 0.0, self.u0_max[0], self.u0_max[1]])
        self.eps_design, self.rho, self.sigma = observer_gains(net, lead, eps, rho, sigma)
        self.eps, net_rho = certified_eps(net, lead, self.rho, self.sigma)
        if self.eps <= 0:
            k = int(np.argmin(net_rho))
            raise ParameterError(f"observer: rho[{k}] = {self.rho[k]:.4g} must exceed the leader's acceleration bound "
                                 f"{lead[k]:.4g}")  # fmt: skip
        if self.eps_design is not None and self.eps < self.eps_design * (1 - 1e-12):
            _gain_issue(f"observer gains (2.68) certify only eps = {self.eps:.4g} < eps = {self.eps_design:.4g} "
                        f"(lambda_max(L+B) = {lmax:.4g} < 1)", self.strict)  # fmt: skip
        self.observer_time = 3.0 * math.pi / self.eps

    @property
    def N(self) -> int:
        """Number of followers."""
        return self.net.N

    # ------------------------------------------------------------------ observer (local laws)
    def observer_rate(self, xhat: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Right-hand side of the observer from the local disagreement ``y`` (rows, 5)."""
        drift = np.column_stack([xhat[:, 3] * np.cos(xhat[:, 2]), xhat[:, 3] * np.sin(xhat[:, 2]), xhat[:, 4],
                                 np.zeros(xhat.shape[0]), np.zeros(xhat.shape[0])])  # fmt: skip
        return drift + self.rho * np.sign(y) + self.sigma * np.sign(y) * y * y

    def observer_gains(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-component ``(rho, sigma)``, each (5,)."""
        return self.rho.copy(), self.sigma.copy()

    def observer_predict(self, t: float, h: float, xhat: np.ndarray) -> np.ndarray:
        """Drift over ``h``: the estimated leader moves on its exact arc with its estimated speeds (rows, 5)."""
        out = np.array(xhat, dtype=float, copy=True)
        with np.errstate(over="ignore", invalid="ignore"):
            out[:, :3] = exact_step(xhat[:, :3], xhat[:, 3:5], h)
        return out

    def references(self, xh: np.ndarray, rows: Any = None) -> np.ndarray:
        """Each follower's reference: its estimate shifted by its offset (rows, 5)."""
        ref = np.array(xh, dtype=float, copy=True)
        off = self.offsets if rows is None else self.offsets[rows]
        ref[:, :2] += off
        return ref

    def reference_offset(self) -> np.ndarray:
        """Offsets ``(delta_i, 0, 0, 0)`` (N, 5) of each follower's reference from the leader state."""
        return np.column_stack([self.offsets, np.zeros((self.N, 3))])

    def _in_domain(self, t: float, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Rows the law can command at ``t``: finite, and from ``T_o`` on an estimated leader speed ``> 0``.

        Before ``T_o`` the followers hold still and the estimate is not read (the default estimate, the
        follower's own state, has ``v = 0``).  From ``T_o`` on the path frame needs a moving reference: an
        estimate outside the domain (not finite, or ``hat v <= 0`` although the leader moves,
        ``leader_x0[3] > 0``) is an observer that diverged (the explicit step beyond its stability region,
        :mod:`dmpc.fixedtime.explicit_limit`) or has not converged: no command is computed for it.
        """
        ok = super()._in_domain(t, x, ref)
        if t < self.observer_time - 1e-12:
            return ok
        with np.errstate(invalid="ignore"):
            return ok & (ref[:, 3] > 0)

    def describe(self) -> dict[str, Any]:
        """Parameters for the result metadata."""
        return {"protocol": self.name, **self.describe_law(), "network": self.net.to_dict(), "eps": self.eps,
                "eps_design": self.eps_design, "rho": self.rho.tolist(), "sigma": self.sigma.tolist(),
                "u0_max": self.u0_max.tolist(), "offsets": self.offsets.tolist(),
                "saturate": self.plant_limits is not None, "strict": self.strict,
                "lambda_min": self.net.lambda_min, "lambda_max": self.net.lambda_max}  # fmt: skip

    def sampled_agent(self, T: float, scheme: str, leader_input: Callable | None = None, xhat0: Any = None) -> Any:
        """Return the sampled-data agent (:class:`~dmpc.fixedtime.agents.BoundedConsensusAgent`)."""
        from .agents import BoundedConsensusAgent

        return BoundedConsensusAgent(self, T, scheme, xhat0=xhat0)

    def simulate(
        self,
        x0: object,
        leader_x0: object,
        t_final: float,
        leader_input: Callable[[float], Any] | None = None,
        disturbance: Callable[[float, np.ndarray], Any] | None = None,
        xhat0: object | None = None,
        dt: float | None = None,
        sample_period: float | None = None,
        scheme: str = "implicit",
        rounds: int | None = None,
        **kwargs: Any,
    ) -> FixedTimeResult:
        """Simulate the followers, the leader and the observers.

        As :meth:`~dmpc.fixedtime.bounded_tracking.BoundedUnicycleTracking.simulate`, and:

        ``x0`` is (N, 3) or (N, 5); ``xhat0`` (N, 5) the initial estimates (default each
        follower's own state); ``rounds`` the exchange rounds per sample (default 30).
        ``meta["settling_bound"]`` adds ``T_o``; the followers' references at ``T_o`` are
        taken from the leader's state then.

        ``scheme="explicit"`` with a ``sample_period`` at or above
        ``T_max = 1 / (lambda_min(L+B) sqrt(rho_k sigma_k))`` is refused before the first step
        (:mod:`dmpc.fixedtime.explicit_limit`: forward Euler of the observer then expands every nonzero
        error; ``eps = 10`` on the Fig. 2.2 stand-in gives ``T_max = 0.082 s``).  Below it an estimate that
        diverges is recorded: no command on it (:meth:`_in_domain`), status ``"diverged"``, zero input,
        ``meta["diverged"]``.
        """
        x = _validate_states("x0", x0, self.net.N)
        lx = _leader_state(leader_x0)
        ui = leader_input if leader_input is not None else (lambda t: np.zeros(2))
        _fixed_steps(kwargs, sample_period)
        adapter = _ConsensusAdapter(self, ui, 1e-3 if dt is None else float(dt))
        res = _engine_simulate(adapter, x, lx, t_final, ui, disturbance, xhat0, dt, sample_period, scheme,
                               rounds=rounds, **kwargs)  # fmt: skip
        res.meta["capped_steps"] = adapter.capped
        res.extras["reference_offset"] = self.reference_offset()
        k_o = int(np.searchsorted(res.t, self.observer_time - 1e-12))
        k_o = min(k_o, res.t.size - 1)
        refs = self.references(np.broadcast_to(res.x_leader[k_o], (self.N, 5)))
        return self._finish(res, refs, x, sample_period)

    def bound_for(self, x0: np.ndarray, ref0: np.ndarray, v_ref: tuple[float, float], h: float = 0.0) -> np.ndarray:
        """Bound from the followers' states (still at ``x0`` until ``T_o``) and their references at ``T_o``."""
        return self.law.settling_bound(x0[:, :3], ref0, v_ref, h) + self.observer_time
