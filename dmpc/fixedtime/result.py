"""Result of a leader-follower fixed-time run: the ``"fixed-time"`` kind of :class:`~dmpc.results.SimulationResult`.

A :class:`FixedTimeResult` is the one result type (SPEC section 4) with the
fixed-time measures and figures added.  Both engines return it: the
continuous-time ODE engine (:func:`dmpc.fixedtime.simulate` with
``sample_period=None``) and the sampled-data agents run through the one team
loop (:func:`dmpc.simulate` with the controllers of
:mod:`dmpc.fixedtime.agents`).  :func:`dmpc.load` reads it back.

==================  ===============  ==============================================
field               shape            meaning
==================  ===============  ==============================================
``t``               (K,)             sample times, seconds
``x``, ``y``        (K, N, n)        follower states (the followers agree on the
                                     leader's whole state: ``y = x``, ``p = n``)
``leader``          (K, n)           leader state (also ``x_leader``)
``u``               (K-1, N, m)      follower inputs, ``u[k]`` held on ``[t_k, t_{k+1})``
``extras``          dict             ``"estimate"`` (K, N, n): the followers'
                                     estimates of the leader state (also
                                     ``x_hat``); protocol-specific arrays (unicycles:
                                     ``pose``, ``leader_pose``, ``v_cmd``, ``v``,
                                     ``omega``, ...)
``meta``            dict             every parameter of the run, ``mode``
                                     (``"continuous"`` / ``"sampled"``), ``scheme``,
                                     the protocol's bounds
==================  ===============  ==============================================

The per-step solver arrays of the common type are filled trivially by the
continuous engine (``status`` ``"ode"``, zero solve times and iterations); a
sampled run records the agents' status (``"ok"``, or ``"diverged"`` when an
update was not finite and the fallback, a zero input, was applied).

Settling is judged in the max-norm over the state components: the tracking
error of follower ``i`` at ``t[k]`` is ``max_c |x[k, i, c] - x_leader[k, c]|``,
and the settling rule is the one of :mod:`dmpc.metrics` (a NaN or infinite
sample is never within tolerance).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import metrics
from ..errors import ParameterError
from ..results import SimulationResult, register_result

__all__ = ["FixedTimeResult"]

#: Default settling tolerance (state units) when neither ``tol`` nor ``meta["tol"]`` is given.
DEFAULT_TOL = 1e-3


def _assemble_estimate(extras: dict[str, np.ndarray], K: int) -> None:
    """Turn the loop's per-step ``estimate`` (K-1 rows) and ``estimate_next`` into one (K, N, n) ``estimate``."""
    est, nxt = extras.get("estimate"), extras.get("estimate_next")
    if est is None or nxt is None or est.shape[0] != K - 1 or nxt.shape[0] != K - 1:
        return
    extras["estimate"] = np.concatenate([est, nxt[-1:]], axis=0)
    del extras["estimate_next"]


@register_result("fixed-time")
class FixedTimeResult(SimulationResult):
    """Trajectories of one fixed-time leader-follower run (see the module docstring).

    Built like any :class:`~dmpc.results.SimulationResult`; the loop's per-step
    ``extras["estimate"]`` (estimate used at each step) and
    ``extras["estimate_next"]`` (after the update) are assembled into one
    ``extras["estimate"]`` of shape (K, N, n).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.kind = "fixed-time"
        _assemble_estimate(self.extras, self.t.shape[0])

    @classmethod
    def from_ode(
        cls, t: np.ndarray, x: np.ndarray, leader: np.ndarray, estimate: np.ndarray, u: np.ndarray,
        meta: dict[str, Any],
    ) -> FixedTimeResult:  # fmt: skip
        """Build a result of the continuous engine: the per-step solver arrays are filled trivially.

        Parameters
        ----------
        t : numpy.ndarray, shape (K,)
            Record times, seconds (uniform spacing: ``T = t[1] - t[0]``).
        x, estimate : numpy.ndarray, shape (K, N, n)
            Follower states and estimates.
        leader : numpy.ndarray, shape (K, n)
            Leader state.
        u : numpy.ndarray, shape (K - 1, N, m)
            Inputs applied from each record time on.
        meta : dict
            Parameters of the run.
        """
        steps, N = u.shape[0], u.shape[1]
        du = np.diff(np.concatenate([np.zeros((1, *u.shape[1:])), u]), axis=0)
        T = float(t[1] - t[0]) if t.size > 1 else 0.0
        return cls(t=t, y=x, u=u, du=du, status=np.full((steps, N), "ode"), solve_time=np.zeros((steps, N)),
                   iterations=np.zeros((steps, N), dtype=int), fallback=np.zeros((steps, N), dtype=bool),
                   graph_index=np.zeros(steps, dtype=int), T=T, x=x, leader=leader, meta=meta,
                   extras={"estimate": estimate}, kind="fixed-time")  # fmt: skip

    # ------------------------------------------------------------------ views
    @property
    def x_leader(self) -> np.ndarray:
        """Leader state (K, n) (SPEC section 9 name of :attr:`leader`)."""
        if self.leader is None:
            raise ParameterError("this fixed-time result has no leader trajectory")
        return self.leader

    @property
    def x_hat(self) -> np.ndarray:
        """The followers' estimates of the leader state (K, N, n), ``extras["estimate"]``."""
        if "estimate" not in self.extras:
            raise ParameterError("this fixed-time result holds no estimates (extras['estimate'])")
        return self.extras["estimate"]

    @property
    def extra(self) -> dict[str, np.ndarray]:
        """Protocol-specific arrays: the same dictionary as :attr:`extras`."""
        return self.extras

    # ------------------------------------------------------------------ measures
    def _tol(self, tol: float | None) -> float:
        return float(tol if tol is not None else (self.meta.get("tol") or DEFAULT_TOL))

    def tracking_error(self, components: object = None) -> np.ndarray:
        """Return ``max_c |x_i - r_i|`` per sample and follower, shape (K, N) (over ``components``, default all).

        The reference ``r_i`` is the leader's state, plus ``extras["reference_offset"]`` (N, n) when the
        followers keep a formation (offsets that add to the state, as the bounded protocol's world-frame ones).
        """
        idx = slice(None) if components is None else np.atleast_1d(np.asarray(components, dtype=int))
        ref = self.x_leader[:, None, :]
        if "reference_offset" in self.extras:
            ref = ref + np.asarray(self.extras["reference_offset"], dtype=float)[None]
        return np.abs(self.x[:, :, idx] - ref[..., idx]).max(axis=2)

    def estimation_error(self) -> np.ndarray:
        """Return ``max_c |xhat_i - x_0|`` per sample and follower, shape (K, N)."""
        return np.abs(self.x_hat - self.x_leader[:, None, :]).max(axis=2)

    def settling_time(self, tol: float | None = None, measure: str | None = None, components: object = None) -> float:
        """Time after which every follower stays within ``tol`` of the leader (``inf`` if never).

        Parameters
        ----------
        tol : float, optional
            Tolerance on ``max_i max_c |x_i - x_0|`` (state units); default
            ``meta["tol"]``, else 1e-3.
        measure : {"tracking", "spread", "disagreement"}, optional
            ``"tracking"`` (default) is the max-norm tracking error above; the others
            are the consensus measures of :class:`~dmpc.results.SimulationResult`.
        components : int or sequence of int, optional
            State components measured (default all).

        Returns
        -------
        float
            Seconds, by the rule of :func:`dmpc.metrics.settling_time`.
        """
        if measure not in (None, "tracking"):
            return super().settling_time(self._tol(tol), measure, components)
        return metrics.settling_time(self.t, self.tracking_error(components), self._tol(tol))

    def observer_settling_time(self, tol: float | None = None) -> float:
        """Time after which every estimate stays within ``tol`` of the leader state (``inf`` if never).

        Parameters
        ----------
        tol : float, optional
            Tolerance on ``max_i max_c |xhat_i - x_0|``; default ``meta["tol"]``, else 1e-3.

        Returns
        -------
        float
            Seconds.
        """
        return metrics.settling_time(self.t, self.estimation_error(), self._tol(tol))

    def default_tol(self) -> float:
        """Return the run's tolerance: ``meta["tol"]``, else 1e-3."""
        return self._tol(None)

    def steady_state_band(self, t_from: float | None = None) -> float:
        """Largest tracking error after ``t_from`` (default: the settling bound, else the last 20 %).

        This is the chattering amplitude ``max |x_i - x_0|`` in steady state, at the
        recorded samples.

        Parameters
        ----------
        t_from : float, optional
            Start of the steady-state window, seconds.

        Returns
        -------
        float
            ``max_{t >= t_from} max_i max_c |x_i - x_0|`` (NaN propagates).
        """
        if t_from is None:
            t_from = float(self.meta.get("settling_bound", 0.8 * self.t[-1]))
        mask = self.t >= min(t_from, float(self.t[-1]))
        return float(self.tracking_error()[mask].max())

    def summary(self, tol: float | None = None, components: object = None) -> dict[str, Any]:
        """One table row: settling times, bounds, peak input, final errors.

        Parameters
        ----------
        tol : float, optional
            Settling tolerance; default ``meta["tol"]`` or 1e-3.
        components : ignored
            Present for the common signature (the fixed-time measures use every component).

        Returns
        -------
        dict
            Keys ``protocol``, ``mode``, ``scheme``, ``tol``, ``settling_time``,
            ``settling_bound``, ``remark1_bound``, ``observer_settling_time``,
            ``observer_time``, ``peak_abs_u``, ``final_error``, ``steady_band``, ``runtime_s``.
        """
        tol = self._tol(tol)
        return {
            "protocol": self.meta.get("protocol", ""),
            "mode": self.meta.get("mode", ""),
            "scheme": self.meta.get("scheme", ""),
            "tol": tol,
            "settling_time": self.settling_time(tol),
            "settling_bound": self.meta.get("settling_bound", float("nan")),
            "remark1_bound": self.meta.get("remark1_bound", float("nan")),
            "observer_settling_time": self.observer_settling_time(tol),
            "observer_time": self.meta.get("observer_time", float("nan")),
            "peak_abs_u": float(np.nanmax(np.abs(self.u))) if self.u is not None and self.u.size else 0.0,
            "final_error": float(self.tracking_error()[-1].max()),
            "steady_band": self.steady_state_band(),
            "runtime_s": self.meta.get("runtime_s", float("nan")),
        }

    # ------------------------------------------------------------------ figure
    def plot(self, title: str | None = None, **kwargs: Any) -> Any:
        """Thesis-style figure: estimation and tracking errors per state component, inputs as held steps.

        Follows :mod:`dmpc.figures`: labels ``quantity (unit)``, time ``t (s)``,
        one colour per follower, the observer time ``T_o`` and the settling
        bound ``T`` marked on every panel and named in the legend.

        Parameters
        ----------
        title : str, optional
            Figure title (default: ``meta["label"]`` or the protocol name).
        **kwargs
            ``figsize`` (default: 10 wide, 2.2 per row).

        Returns
        -------
        matplotlib.figure.Figure
            ``n`` rows of (estimation error, tracking error) panels, then one row per input.
        """
        from matplotlib.figure import Figure

        from ..figures import TIME_LABEL, axis_label, draw_steps, legend, mark_time, result_names, result_units

        n, m = self.x.shape[2], self.u.shape[2]
        names, units = result_names(self, "x"), result_units(self, "x")
        unames, uunits = result_names(self, "u"), result_units(self, "u")
        rows = n + m
        fig = Figure(figsize=kwargs.get("figsize", (10, 2.2 * rows + 0.8)), constrained_layout=True)
        grid = fig.add_gridspec(rows, 2)
        first = fig.add_subplot(grid[0, 0])
        axes_e = [first] + [fig.add_subplot(grid[c, 0], sharex=first) for c in range(1, n)]
        axes_t = [fig.add_subplot(grid[c, 1], sharex=first) for c in range(n)]
        axes_u = [fig.add_subplot(grid[n + c, :], sharex=first) for c in range(m)]
        marks = []
        for key, color, text in (("observer_time", "tab:gray", "observer time $T_o$"),
                                 ("settling_bound", "tab:red", "settling bound $T$")):  # fmt: skip
            value = self.meta.get(key)
            if value is not None and np.isfinite(float(value)):
                marks.append((float(value), color, f"{text} = {float(value):.2f} s"))
        offset = np.zeros((self.N, n))
        if "reference_offset" in self.extras:
            offset = np.asarray(self.extras["reference_offset"], dtype=float)
        for i in range(self.N):
            style = {"lw": 1, "color": f"C{i % 10}", "label": f"follower {i + 1}"}
            for c in range(n):
                axes_e[c].plot(self.t, self.x_hat[:, i, c] - self.x_leader[:, c], **style)
                axes_t[c].plot(self.t, self.x[:, i, c] - self.x_leader[:, c] - offset[i, c], **style)
            for c in range(m):
                draw_steps(axes_u[c], self.t, self.u[:, i, c], **style)
        for c in range(n):
            axes_e[c].set_ylabel(axis_label(f"$\\hat x_i - x_0$, {names[c]}", units[c]))
            axes_t[c].set_ylabel(axis_label(f"$x_i - x_0$, {names[c]}", units[c]))
        for c in range(m):
            axes_u[c].set_ylabel(axis_label(f"input {unames[c]}", uunits[c]))
        axes_e[0].set_title("estimation error", fontsize="medium")
        axes_t[0].set_title("tracking error", fontsize="medium")
        for ax in (*axes_e, *axes_t, *axes_u):
            for value, color, text in marks:
                mark_time(ax, value, text, color=color)
            ax.grid(True, alpha=0.3)
        for ax in (*axes_u[-1:], axes_e[-1] if not m else axes_u[-1], axes_t[-1] if not m else axes_u[-1]):
            ax.set_xlabel(TIME_LABEL)
        legend(axes_t[0], fontsize="x-small", ncol=2 if self.N > 3 else 1)
        fig.suptitle(title or self.meta.get("label") or self.meta.get("protocol", "fixed-time simulation"))
        return fig
