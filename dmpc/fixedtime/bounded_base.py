"""What both bounded unicycle protocols share: the decision, the settling bound and the result.

:class:`_BoundedBase` is the base of :class:`~dmpc.fixedtime.bounded_tracking.BoundedUnicycleTracking`
and :class:`~dmpc.fixedtime.bounded_consensus.BoundedUnicycleProtocol`: the state layout and dynamics
(:mod:`dmpc.fixedtime.bounded_system`), the commands of
:class:`~dmpc.fixedtime.pathframe.PathFrameLaw` (held still before ``T_o``), the reference class of a
run, the bound with ``T_o`` added, and the extras, metadata and assumption warnings of a result.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ..errors import GainConditionWarning, ParameterError
from .bounded_system import NOT_STARTED, STATE_NAMES, UNITS, twist_leader_rhs, twist_plant_step
from .pathframe import PathFrameLaw
from .result import FixedTimeResult

__all__: list[str] = []


class _BoundedBase:
    """What both bounded protocols share: state layout, dynamics, the decision, the bound and the result."""

    n = 5
    m = 2
    name = "bounded-unicycle"

    law: PathFrameLaw
    plant_limits: tuple[float, float] | None
    observer_time: float = 0.0

    def _init_law(self, law: PathFrameLaw | None, saturate: bool, law_params: dict[str, Any]) -> None:
        if law is not None and law_params:
            raise ParameterError(f"give either law or its parameters {sorted(law_params)}, not both")
        if law is not None and not isinstance(law, PathFrameLaw):
            raise ParameterError(f"law must be a PathFrameLaw, got {type(law).__name__}")
        self.law = law if law is not None else PathFrameLaw(**law_params)
        self.plant_limits = (self.law.v_max, self.law.omega_max) if saturate else None

    # ------------------------------------------------------------------ local interface (engine and agents)
    def leader_rhs(self, t: float, x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        """Leader / reference dynamics, :func:`~dmpc.fixedtime.bounded_system.twist_leader_rhs`."""
        return twist_leader_rhs(x0, u0)

    def plant_step(self, t: float, h: float, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Robots over ``h`` with ``u``, ``d`` (rows, 2) held, clipped to :attr:`plant_limits`."""
        return twist_plant_step(h, x, u, d, self.plant_limits)

    def decide(self, t: float, h: float, x: np.ndarray, ref: np.ndarray, modes: np.ndarray | None,
               scheme: str = "implicit") -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:  # fmt: skip
        """Commands of the robots of the rows of ``x`` over ``[t, t + h)``.

        Parameters
        ----------
        t, h : float
            Time of the decision and sample period, seconds.
        x : numpy.ndarray, shape (rows, 5)
            Robot states.
        ref : numpy.ndarray, shape (rows, 5)
            Each robot's reference ``(x_d, y_d, theta_d, v_d, omega_d)`` at ``t``.
        modes : numpy.ndarray of int, shape (rows,), or None
            Modes of the previous decision (``-1`` or ``None``: first decision).
        scheme : {"implicit", "explicit"}
            ``"implicit"``: the consistent discretisation; ``"explicit"``: the law at the sample.

        Returns
        -------
        u : numpy.ndarray, shape (rows, 2)
            ``(v, omega)``; NaN on a row outside the law's domain (:meth:`_in_domain`: a state or a
            reference that is not finite, e.g. a diverged estimate): the law is not evaluated, the mode
            is kept, and the sampled agent records ``"diverged"`` and applies its fallback, a zero input.
        modes : numpy.ndarray of int, shape (rows,)
        info : dict of numpy.ndarray
            ``capped``, ``terminal`` (see :meth:`PathFrameLaw.command`).
        """
        rows = x.shape[0]
        bad = ~self._in_domain(t, x, ref)
        if np.any(bad):  # a diverged estimate (or state): no command, the agent records it and falls back
            u, new, info = self.decide(t, h, x[~bad], ref[~bad], None if modes is None else np.asarray(modes)[~bad],
                                       scheme)  # fmt: skip
            u_all = np.full((rows, 2), np.nan)
            u_all[~bad] = u
            new_all = np.full(rows, NOT_STARTED) if modes is None else np.array(modes, dtype=int, copy=True)
            new_all[~bad] = new
            info_all = {k: np.zeros(rows, bool) for k in ("capped", "terminal")}
            for k in info_all:
                info_all[k][~bad] = info[k]
            return u_all, new_all, info_all
        if t < self.observer_time - 1e-12:
            hold = np.full(rows, NOT_STARTED) if modes is None else np.asarray(modes, dtype=int)
            return np.zeros((rows, 2)), hold, {"capped": np.zeros(rows, bool), "terminal": np.zeros(rows, bool)}
        prev = None if modes is None or np.all(np.asarray(modes) == NOT_STARTED) else np.asarray(modes, dtype=int)
        if prev is not None and np.any(prev == NOT_STARTED):
            first = self.law.initial_modes(x[:, :3], ref)
            prev = np.where(prev == NOT_STARTED, first, prev)
        v, w, new, info = self.law.command(
            h,
            x[:, :3],
            ref,
            prev,
            "consistent" if scheme == "implicit" else "explicit",
            v_prev=x[:, 3],
            omega_prev=x[:, 4],
        )
        return np.column_stack([v, w]), new, info

    def _in_domain(self, t: float, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Rows (bool, (rows,)) the law can command at ``t``: finite state and reference."""
        return np.isfinite(ref).all(axis=1) & np.isfinite(x).all(axis=1)

    # ------------------------------------------------------------------ bound
    def reference_class(self, leader: np.ndarray) -> dict[str, Any]:
        """Speed range and curvature of a reference trajectory (K, 5); whether its curvature is constant."""
        v = leader[:, 3]
        kappa = np.where(np.abs(v) > 0, leader[:, 4] / np.where(v == 0, 1.0, v), np.inf)
        k0 = float(kappa[0]) if abs(kappa[0]) >= self.law.kappa_min else 0.0
        constant = bool(np.all(np.abs(kappa - k0) <= 1e-6 * (1.0 + abs(k0))))
        return {"v_ref": (float(np.min(v)), float(np.max(v))), "kappa": k0, "constant_curvature": constant}

    def bound_for(self, x0: np.ndarray, ref0: np.ndarray, v_ref: tuple[float, float], h: float = 0.0) -> np.ndarray:
        """Settling bound (s) of each robot from its state ``x0`` (N, 5) and reference ``ref0`` (N, 5) at ``T_o``."""
        return self.law.settling_bound(x0[:, :3], ref0, v_ref, h) + self.observer_time

    def describe_law(self) -> dict[str, Any]:
        """Law and plant parameters (for ``describe``)."""
        return {"law": self.law.describe(), "plant_limits": None if self.plant_limits is None else
                list(self.plant_limits), "observer_time": self.observer_time}  # fmt: skip

    # ------------------------------------------------------------------ result
    def _finish(self, res: FixedTimeResult, refs0: np.ndarray, x0: np.ndarray, sample_period: float | None
                ) -> FixedTimeResult:  # fmt: skip
        """Extras (poses, speeds, chained views), the reference class, the assumptions and the bound."""
        x, lead = res.x, res.x_leader
        K = res.t.size
        res.extras.update(
            pose=x[..., :3].copy(), leader_pose=lead[:, :3].copy(), v_cmd=res.u[..., 0].copy(),
            v=x[1:, :, 3].copy(), omega=x[..., 4].copy(), omega_cmd=res.u[..., 1].copy(),
        )  # fmt: skip
        cls = self.reference_class(lead)
        msgs = self.law.assumptions(cls["v_ref"], cls["kappa"])
        if not cls["constant_curvature"]:
            msgs.append("the reference's curvature changes along the run: the bound is that of its initial "
                        "curvature and holds while the reference keeps it")  # fmt: skip
        h = 0.0 if sample_period is None else float(sample_period)
        bounds = self.bound_for(x0, refs0, cls["v_ref"], h)
        res.meta.update(
            state_names=list(STATE_NAMES), units=UNITS, x_coordinates="pose and held speeds (x, y, theta, v, omega)",
            reference_class={**cls, "v_ref": list(cls["v_ref"])}, assumption_messages=msgs,
            settling_bound=float(np.max(bounds)), settling_bound_per_agent=bounds.tolist(),
            peak_abs_v=float(np.nanmax(np.abs(res.u[..., 0]))) if K > 1 else 0.0,
            peak_abs_omega=float(np.nanmax(np.abs(res.u[..., 1]))) if K > 1 else 0.0,
        )  # fmt: skip
        for msg in msgs:
            warnings.warn(msg, GainConditionWarning, stacklevel=3)
        return res
