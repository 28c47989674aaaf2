"""Results of unicycle NMPC teams: measures and figures in the plane."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ...results import SimulationResult, register_result

__all__ = ["UnicycleResult", "plot_paths"]


@register_result("unicycle-nmpc")
class UnicycleResult(SimulationResult):
    """A team of NMPC unicycles: ``x`` (K, N, 3) poses, ``u`` (steps, N, 2) inputs ``(v, omega)``, ``y`` positions.

    ``extras`` holds ``reference`` (steps, N, 3), the first reference pose of
    every decision, and ``slack`` (steps, N), the largest avoidance slack
    (m^2) of each solution.  ``status`` holds each decision's status (with the
    RTI method, ``"rti_fallback_ipopt"`` marks the decisions IPOPT solved after
    the iteration did not converge: :meth:`rti_fallbacks` counts them).
    """

    @property
    def collision_radius(self) -> float | None:
        """The controllers' minimum distance ``d_min`` (m), or ``None`` without avoidance."""
        return _collision_radius(self.meta)

    def peak_v(self) -> float:
        """``max |v|``, m/s."""
        return float(np.max(np.abs(self.u[:, :, 0]))) if self.u is not None and self.u.size else 0.0

    def peak_omega(self) -> float:
        """``max |omega|``, rad/s."""
        return float(np.max(np.abs(self.u[:, :, 1]))) if self.u is not None and self.u.size else 0.0

    def summary(self, tol: float | None = None, components: object = None) -> dict[str, Any]:
        """One table row: formation settling time, minimum distance, peaks, energy, solver statistics."""
        tol = float(tol or self.meta.get("tol") or 0.05)
        row: dict[str, Any] = {"label": self.meta.get("label", ""), "tol": tol}
        if self.leader is not None:
            row["settling_time_s"] = self.settling_time(tol)
            row["final_tracking_error_m"] = float(self.tracking_error()[-1])
        d = self.min_distance()
        row.update(
            min_distance=float(np.min(d)) if d.size else float("inf"),
            d_min=self.collision_radius,
            peak_abs_v=self.peak_v(),
            peak_abs_omega=self.peak_omega(),
            input_energy=self.input_energy(),
            median_solve_ms=float(np.median(self.solve_time) * 1e3) if self.solve_time.size else 0.0,
            max_solve_ms=float(np.max(self.solve_time) * 1e3) if self.solve_time.size else 0.0,
            median_iterations=float(np.median(self.iterations)) if self.iterations.size else 0.0,
            fallbacks=self.solver_failures(),
            rti_fallbacks=self.rti_fallbacks(),
        )
        return row

    def rti_fallbacks(self) -> int:
        """Decisions the RTI iteration did not solve itself (IPOPT did, or tried: ``"rti_fallback_ipopt*"``)."""
        status = np.asarray(self.status).astype(str)
        return int(np.sum(np.char.startswith(status, "rti_fallback"))) if status.size else 0

    def safety_distance(self) -> float | None:
        """Return the distance the paths figure draws safety circles for, m, or ``None``.

        The controllers' ``collision_radius`` (``d_min``, avoidance on), else the
        scenario's ``meta["d_safe"]`` or ``meta["d_min"]`` (a safety distance the
        run is measured against, also without avoidance).
        """
        return _safety_distance(self.meta)

    def plot(self, **kwargs: Any) -> Any:
        """Figure with the x-y paths (left) and ``v``, ``omega`` and the minimum distance over time (right).

        Follows :mod:`dmpc.figures`: the paths through :func:`~dmpc.figures.plane`
        (start circles, end triangles along the final heading, the leader dashed,
        safety circles of radius ``d / 2`` at the closest approach when
        :meth:`safety_distance` gives ``d``); the held inputs as steps with their
        bounds (``meta["controller"]["u_bounds"]``) as labelled lines; the minimum
        distance between robots with the safety distance (teams), else the
        position error (one robot behind a leader).

        Parameters
        ----------
        **kwargs
            ``title`` (str: the figure title, default ``meta["label"]``) and
            ``figsize`` ((float, float), default ``(11, 6)``).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from matplotlib.figure import Figure

        from ...figures import TIME_LABEL, axis_label, draw_steps, legend, mark_level

        title = kwargs.get("title", self.meta.get("label", ""))
        fig = Figure(figsize=kwargs.get("figsize", (11, 6)), constrained_layout=True)
        third = self.N > 1 or self.leader is not None
        rows = 3 if third else 2
        grid = fig.add_gridspec(rows, 2, width_ratios=[1.2, 1])
        plot_paths(self, fig.add_subplot(grid[:, 0]))
        axes = [fig.add_subplot(grid[0, 1])]
        axes += [fig.add_subplot(grid[r, 1], sharex=axes[0]) for r in range(1, rows)]
        t = self.t
        lo, hi = _input_bounds(self.meta)
        for c, (a, name, unit) in enumerate(((axes[0], "speed $v$", "m/s"), (axes[1], "turn rate $\\omega$", "rad/s"))):
            for i in range(self.N):
                draw_steps(a, t, self.u[:, i, c], lw=1, color=f"C{i}", label=f"robot {i + 1}")
            symbol = name.split(" ")[-1]
            if np.isfinite(lo[c]) and np.isfinite(hi[c]) and lo[c] == -hi[c]:
                for b in (lo[c], hi[c]):
                    mark_level(a, b, f"bound |{symbol}| <= {hi[c]:g} {unit}", color="k", ls=":")
            else:
                mark_level(a, lo[c], f"lower bound {symbol} >= {lo[c]:g} {unit}", color="k", ls=":")
                mark_level(a, hi[c], f"upper bound {symbol} <= {hi[c]:g} {unit}", color="k", ls="-.")
            a.set_ylabel(axis_label(name, unit))
            a.grid(True, alpha=0.3)
            # the robots' colours are in the legend of the paths; here the bounds, once each
            bounds = {ln.get_label(): ln for ln in reversed(a.get_lines()) if "bound" in ln.get_label()}
            if bounds:
                a.legend(list(bounds.values())[::-1], list(bounds)[::-1], fontsize="x-small", loc="upper right")
        if self.N > 1:
            axes[2].plot(t, self.min_distance(), "k", lw=1, label="min_ij ||p_i - p_j||")
            d = self.safety_distance()
            if d is not None:
                what = "d_min (avoidance)" if self.collision_radius else "safety distance"
                mark_level(axes[2], d, f"{what} = {d:g} m", color="tab:red", ls="--")
            axes[2].set_ylabel(axis_label("min distance", "m"))
        elif third:
            axes[2].plot(t, self.tracking_error(), "k", lw=1, label="||p - p_ref||")
            axes[2].set_ylabel(axis_label("position error", "m"))
        if third:
            axes[2].grid(True, alpha=0.3)
            legend(axes[2])
        for a in axes[:-1]:
            a.tick_params(labelbottom=False)
        axes[-1].set_xlabel(TIME_LABEL)
        if title:
            fig.suptitle(title)
        return fig


def _controller_meta(meta: Mapping[str, Any]) -> Mapping[str, Any]:
    """Return the first controller's description in ``meta["controller"]`` (empty if none)."""
    ctrl = meta.get("controller", {})
    ctrl = ctrl[0] if isinstance(ctrl, list) and ctrl else ctrl
    return ctrl if isinstance(ctrl, Mapping) else {}


def _collision_radius(meta: Mapping[str, Any]) -> float | None:
    """Return the controllers' ``collision_radius`` (m) recorded in ``meta``, or ``None``."""
    return _controller_meta(meta).get("collision_radius")


def _safety_distance(meta: Mapping[str, Any]) -> float | None:
    """Return ``collision_radius``, else ``meta["d_safe"]``, else ``meta["d_min"]`` (first finite positive), m."""
    for value in (_collision_radius(meta), meta.get("d_safe"), meta.get("d_min")):
        number = isinstance(value, (int, float, np.number)) and not isinstance(value, bool)
        if number and np.isfinite(value) and value > 0:
            return float(value)
    return None


def _input_bounds(meta: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper input bounds, (2,) each, of ``meta["controller"]["u_bounds"]`` (NaN where unknown)."""
    box = _controller_meta(meta).get("u_bounds")
    if box is None:
        return np.full(2, np.nan), np.full(2, np.nan)
    lo, hi = (np.asarray(b, dtype=float).reshape(-1)[:2] for b in box)
    return lo, hi


def plot_paths(result: SimulationResult, ax: Any) -> Any:
    """Draw the x-y paths of a unicycle team into ``ax`` through :func:`dmpc.figures.plane`.

    Robot ``i`` in colour ``C{i-1}``: its path, a start circle, an end triangle
    along its final heading; the leader dashed; safety circles of radius
    ``d / 2`` at the closest approach when the result gives a safety distance
    ``d`` (:meth:`UnicycleResult.safety_distance`: the controllers'
    ``collision_radius``, else ``meta["d_safe"]`` / ``meta["d_min"]``).

    Parameters
    ----------
    result : SimulationResult
        Poses ``x`` (K, N, 3) (or positions ``y`` (K, N, 2) without headings).
    ax : matplotlib.axes.Axes

    Returns
    -------
    matplotlib.axes.Axes
        ``ax``.
    """
    from ...figures import plane

    poses = result.x if result.x is not None and result.x.shape[2] >= 3 else None
    paths = [(poses if poses is not None else result.y)[:, i, :2] for i in range(result.N)]
    headings = None if poses is None else [poses[:, i, 2] for i in range(result.N)]
    leader = None if result.leader is None else np.asarray(result.leader, dtype=float)
    if leader is not None and (leader.ndim != 2 or leader.shape[1] < 2):
        leader = None
    safety = _safety_distance(result.meta or {})
    plane(ax, paths, [f"robot {i + 1}" for i in range(result.N)], leader=None if leader is None else leader[:, :2],
          headings=headings, safety=safety, colors=[f"C{i}" for i in range(result.N)])  # fmt: skip
    return ax
