"""Result of a leader-follower fixed-time simulation: arrays, metrics, save/load, plots.

A :class:`FixedTimeResult` holds the sampled trajectories of a run:

==============  ===============  ==============================================
attribute       shape            meaning
==============  ===============  ==============================================
``t``           (K,)             time stamps, seconds
``x``           (K, N, n)        follower states
``x_leader``    (K, n)           leader state
``x_hat``       (K, N, n)        followers' estimates of the leader state
``u``           (K, N, m)        follower inputs applied from ``t[k]`` on
``extra``       dict             protocol-specific arrays, first axis K
``meta``        dict             every parameter of the run (JSON-serialisable)
==============  ===============  ==============================================

Settling is judged in the max-norm over the state components: the tracking
error of follower ``i`` at ``t[k]`` is ``max_c |x[k, i, c] - x_leader[k, c]|``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..io import load_arrays, save_arrays

__all__ = ["FixedTimeResult", "load", "settling_time_of"]

_KIND = "FixedTimeResult"


def settling_time_of(t: np.ndarray, err: np.ndarray, tol: float) -> float:
    """First time after which ``err`` stays at or below ``tol`` until the end.

    Parameters
    ----------
    t : numpy.ndarray, shape (K,)
        Time stamps, increasing.
    err : numpy.ndarray, shape (K,) or (K, ...)
        Non-negative errors; extra axes are reduced with ``max``.
    tol : float
        Tolerance, same unit as ``err``.

    Returns
    -------
    float
        ``t[k]`` for the smallest ``k`` with ``err[k:] <= tol``; ``inf`` if the
        last sample exceeds ``tol`` (not settled within the horizon) or is not
        finite.
    """
    e = np.asarray(err, dtype=float)
    if e.ndim > 1:
        e = e.reshape(e.shape[0], -1).max(axis=1)
    bad = ~(e <= tol)  # NaN counts as not settled
    if bad[-1]:
        return float("inf")
    idx = np.flatnonzero(bad)
    return float(t[0]) if idx.size == 0 else float(t[idx[-1] + 1])


@dataclass
class FixedTimeResult:
    """Trajectories of one fixed-time leader-follower simulation (see module docstring).

    Parameters
    ----------
    t : numpy.ndarray, shape (K,)
    x : numpy.ndarray, shape (K, N, n)
    x_leader : numpy.ndarray, shape (K, n)
    x_hat : numpy.ndarray, shape (K, N, n)
    u : numpy.ndarray, shape (K, N, m)
    meta : dict
        Parameters of the run; the keys ``settling_bound``, ``observer_time``
        and ``remark1_bound`` (if present) are reported by :meth:`summary`.
    extra : dict of str to numpy.ndarray, optional
        Additional per-sample arrays (first axis ``K``).
    """

    t: np.ndarray
    x: np.ndarray
    x_leader: np.ndarray
    x_hat: np.ndarray
    u: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    # ------------------------------------------------------------------ metrics
    def tracking_error(self) -> np.ndarray:
        """Return ``max_c |x_i - x_0|`` per sample and follower, shape (K, N)."""
        return np.abs(self.x - self.x_leader[:, None, :]).max(axis=2)

    def estimation_error(self) -> np.ndarray:
        """Return ``max_c |xhat_i - x_0|`` per sample and follower, shape (K, N)."""
        return np.abs(self.x_hat - self.x_leader[:, None, :]).max(axis=2)

    def settling_time(self, tol: float = 1e-3) -> float:
        """Time after which every follower stays within ``tol`` of the leader.

        Parameters
        ----------
        tol : float, optional
            Tolerance on ``max_i max_c |x_i - x_0|`` (state units), default 1e-3.

        Returns
        -------
        float
            Seconds; ``inf`` if the error exceeds ``tol`` at the final sample.
        """
        return settling_time_of(self.t, self.tracking_error(), tol)

    def observer_settling_time(self, tol: float = 1e-3) -> float:
        """Time after which every estimate stays within ``tol`` of the leader state.

        Parameters
        ----------
        tol : float, optional
            Tolerance on ``max_i max_c |xhat_i - x_0|``, default 1e-3.

        Returns
        -------
        float
            Seconds; ``inf`` if not settled at the final sample.
        """
        return settling_time_of(self.t, self.estimation_error(), tol)

    def steady_state_band(self, t_from: float | None = None) -> float:
        """Largest tracking error after ``t_from`` (default: the settling bound, else the last 20 %).

        This is the chattering amplitude ``max |x_i - x_0|`` in steady state.

        Parameters
        ----------
        t_from : float, optional
            Start of the steady-state window, seconds.

        Returns
        -------
        float
            ``max_{t >= t_from} max_i max_c |x_i - x_0|``.
        """
        if t_from is None:
            t_from = float(self.meta.get("settling_bound", 0.8 * self.t[-1]))
        mask = self.t >= min(t_from, float(self.t[-1]))
        return float(self.tracking_error()[mask].max())

    def summary(self, tol: float | None = None) -> dict[str, Any]:
        """One table row: settling times, bounds, peak input, final errors.

        Parameters
        ----------
        tol : float, optional
            Settling tolerance; default ``meta["tol"]`` or 1e-3.

        Returns
        -------
        dict
            Keys ``settling_time``, ``observer_settling_time``, ``settling_bound``,
            ``observer_time``, ``remark1_bound``, ``peak_abs_u``, ``final_error``,
            ``steady_band``, ``tol``, ``mode``, ``scheme``, ``runtime_s``.
        """
        tol = float(self.meta.get("tol", 1e-3) if tol is None else tol)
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
            "peak_abs_u": float(np.abs(self.u).max()) if self.u.size else 0.0,
            "final_error": float(self.tracking_error()[-1].max()),
            "steady_band": self.steady_state_band(),
            "runtime_s": self.meta.get("runtime_s", float("nan")),
        }

    # --------------------------------------------------------------- save/load
    def save(self, path: str | Path, fmt: str = "csv") -> Path:
        """Write arrays and metadata to directory ``path`` (see :mod:`dmpc.io`).

        Parameters
        ----------
        path : str or Path
            Output directory, created if missing.
        fmt : {"csv", "parquet"}, optional
            Table format.

        Returns
        -------
        Path
            The directory written; :func:`load` reads it back.
        """
        arrays = {"t": self.t, "x": self.x, "x_leader": self.x_leader, "x_hat": self.x_hat, "u": self.u}
        arrays.update({f"extra__{k}": v for k, v in self.extra.items()})
        return save_arrays(path, arrays, kind=_KIND, meta=self.meta, seed=self.meta.get("seed"), fmt=fmt)

    # ------------------------------------------------------------------- plots
    def plot(self, title: str | None = None) -> Any:
        """Thesis-style figure: estimation errors, tracking errors, inputs.

        Parameters
        ----------
        title : str, optional
            Figure title (default: ``meta["label"]`` or the protocol name).

        Returns
        -------
        matplotlib.figure.Figure
            Three stacked axes; vertical lines mark ``T_o`` and the bound ``T``.
        """
        from matplotlib.figure import Figure

        fig = Figure(figsize=(8, 8), constrained_layout=True)
        axes = fig.subplots(3, 1, sharex=True)
        n = self.x.shape[2]
        names = self.meta.get("state_names") or [f"x{c + 1}" for c in range(n)]
        for i in range(self.x.shape[1]):
            for c in range(n):
                style = "-" if c == 0 else "--"
                lab_e = f"{names[c]}, follower {i + 1}" if self.x.shape[1] <= 6 else None
                axes[0].plot(self.t, self.x_hat[:, i, c] - self.x_leader[:, c], style, lw=1, label=lab_e)
                axes[1].plot(self.t, self.x[:, i, c] - self.x_leader[:, c], style, lw=1, label=lab_e)
            for c in range(self.u.shape[2]):
                axes[2].plot(self.t, self.u[:, i, c], lw=1, label=f"u, follower {i + 1}")
        axes[0].set_ylabel("estimation error $\\hat x_i - x_0$")
        axes[1].set_ylabel("tracking error $x_i - x_0$")
        axes[2].set_ylabel("input $u_i$")
        axes[2].set_xlabel("time [s]")
        for ax in axes:
            for key, color in (("observer_time", "tab:gray"), ("settling_bound", "tab:red")):
                if key in self.meta and np.isfinite(float(self.meta[key])):
                    ax.axvline(float(self.meta[key]), color=color, ls=":", lw=1)
            ax.grid(True, alpha=0.3)
        axes[0].legend(fontsize=6, ncol=3)
        fig.suptitle(title or self.meta.get("label") or self.meta.get("protocol", "fixed-time simulation"))
        return fig


def load(path: str | Path) -> FixedTimeResult:
    """Read a result written by :meth:`FixedTimeResult.save`.

    Parameters
    ----------
    path : str or Path
        Directory written by ``save``.

    Returns
    -------
    FixedTimeResult
        Arrays with their shapes and the metadata.

    Raises
    ------
    ValueError
        If the directory holds another kind of result.
    """
    arrays, doc = load_arrays(path)
    if doc.get("kind") != _KIND:
        raise ParameterError(f"path {str(path)!r} holds a {doc.get('kind')!r}, not a {_KIND}")
    extra = {k[len("extra__") :]: v for k, v in arrays.items() if k.startswith("extra__")}
    return FixedTimeResult(
        t=arrays["t"],
        x=arrays["x"],
        x_leader=arrays["x_leader"],
        x_hat=arrays["x_hat"],
        u=arrays["u"],
        meta=dict(doc.get("meta", {})),
        extra=extra,
    )
