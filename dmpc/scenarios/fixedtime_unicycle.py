"""Scenarios for the chained-form unicycle comparators (thesis 2.5.2, 2.6.2, 5.4.1).

* ``thesis-2.5.2`` -- single-robot fixed-time tracking, Figs. 2.12-2.14;
* ``thesis-2.6.2`` -- observer-based leader-follower consensus of six unicycles,
  Figs. 2.17-2.19 (graph: the SPEC section 6 stand-in for Fig. 2.2);
* ``thesis-ch5-unicycle`` -- Minilab tracking of a line-plus-circle path at
  10 Hz with ``|v| <= 0.8 m/s`` (section 5.4.1, Figs. 5.13-5.15).

Every scenario declares its parameters (``dmpc show NAME``): ``t_final``,
``dt`` and ``variants`` (a subset of its labels) in all of them, the others
listed in each ``run`` function.  The
results are :class:`~dmpc.fixedtime.result.FixedTimeResult` objects whose ``x``
are chained states ``(theta, omega, q2, q3)``; poses and robot commands are in
``extras`` (``pose``, ``leader_pose``, ``omega`` with K rows; ``v``, ``v_cmd`` with
K-1 rows, one per held input).  Sampled variants are recorded at the samples.
Units (``meta["units"]``): ``theta`` rad, ``omega`` rad/s, ``q2``, ``q3`` m; inputs
``u1`` (angular acceleration) rad/s^2, ``u2`` m/s.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import GainConditionWarning
from ..fixedtime.chained import chained_to_pose, pose_to_chained, unicycle_rhs
from ..fixedtime.network import LeaderFollowerNetwork
from ..fixedtime.result import FixedTimeResult
from ..fixedtime.unicycle import STATE_NAMES, UnicycleProtocol, UnicycleTracking
from ..metrics import settling_time
from .references import LINE_CIRCLE_PARAMS
from .registry import Param, register

__all__ = [
    "CH5_DEFAULT",
    "CH5_VARIANTS",
    "circle_reference_chained",
    "reference_line_circle",
    "run_252",
    "run_262",
    "run_ch5",
]


def _component_settling(res: FixedTimeResult, tol: float) -> dict[str, float]:
    err = np.abs(res.x - res.x_leader[:, None, :])
    return {STATE_NAMES[c]: settling_time(res.t, err[:, :, c], tol) for c in range(4)}


#: Units of the chained state (theta, omega, q2, q3) and inputs (u1, u2).
UNITS = {"x": ["rad", "rad/s", "m", "m"], "y": ["rad", "rad/s", "m", "m"], "u": ["rad/s^2", "m/s"]}


def _common(t_final: float, variants: list[str], known: tuple[str, ...], what: str) -> list[Param]:
    """Return the parameters every unicycle fixed-time scenario takes."""
    return [
        Param("t_final", "float", t_final, "duration, s"),
        Param("dt", "float", 1e-3, "integration step of the continuous variants, s"),
        Param("sample_period", "float", 0.1, "sampling period of the sampled variants, s"),
        Param("variants", "choices", variants, what, choices=known),
    ]


def _annotate(res: FixedTimeResult, label: str, thesis: dict[str, Any], tol: float) -> FixedTimeResult:
    res.meta.update(label=label, thesis_reported=thesis, tol=tol, units=UNITS, state_names=list(STATE_NAMES))
    res.meta["settling_time_measured"] = res.settling_time(tol)
    res.meta["component_settling_time"] = _component_settling(res, tol)
    return res


# ----------------------------------------------------------------------------- figures
#: Readable names and units of the chained state components.
_LABELS = [("heading $x_1 = \\theta$", "rad"), ("turn rate $x_2 = \\omega$", "rad/s"), ("chained $x_3 = q_2$", "m"),
           ("chained $x_4 = q_3$", "m")]  # fmt: skip


def _marks(ax: Any, meta: Mapping[str, Any], keys: tuple[str, ...]) -> None:
    """Mark the switching time, the observer time and the settling bound that ``meta`` holds (in the legend)."""
    from ..figures import mark_time

    text = {"switching_time": ("switching time $T_s$", "tab:gray"),
            "observer_time": ("observer time $T_o$", "tab:gray"),
            "settling_bound": ("settling bound $T$", "tab:red")}  # fmt: skip
    for key in keys:
        if meta.get(key) is not None and np.isfinite(float(meta[key])):
            name, color = text[key]
            mark_time(ax, float(meta[key]), f"{name} = {float(meta[key]):.2f} s", color=color)


def _fig_states(res: Mapping[str, FixedTimeResult], comps: tuple[int, int], title: str) -> Any:
    from matplotlib.figure import Figure

    from ..figures import TIME_LABEL, axis_label, legend

    fig = Figure(figsize=(8, 6), constrained_layout=True)
    axes = fig.subplots(2, 1, sharex=True)
    for k, (label, r) in enumerate(res.items()):
        for ax, c in zip(axes, comps, strict=True):
            for i in range(r.x.shape[1]):
                ax.plot(r.t, r.x[:, i, c], lw=1, color=f"C{k % 10}", label=label)
    first = next(iter(res.values()))
    for ax, c in zip(axes, comps, strict=True):
        ax.plot(first.t, first.x_leader[:, c], "k--", lw=1.5, label="desired $x_d$")
        ax.set_ylabel(axis_label(*_LABELS[c]))
        _marks(ax, first.meta, ("switching_time", "settling_bound"))
        ax.grid(True, alpha=0.3)
        legend(ax, fontsize=7)
    axes[-1].set_xlabel(TIME_LABEL)
    fig.suptitle(title)
    return fig


def _fig_errors(res: Mapping[str, FixedTimeResult], title: str, estimation: bool = False) -> Any:
    from matplotlib.figure import Figure

    from ..figures import TIME_LABEL, axis_label, legend

    fig = Figure(figsize=(9, 7), constrained_layout=True)
    axes = fig.subplots(2, 2, sharex=True).ravel()
    for k, (label, r) in enumerate(res.items()):
        src = r.x_hat if estimation else r.x
        err = src - r.x_leader[:, None, :]
        for c, ax in enumerate(axes):
            for i in range(err.shape[1]):
                ax.plot(r.t, err[:, i, c], lw=1, color=f"C{k % 10}", label=label)
    first = next(iter(res.values()))
    for c, ax in enumerate(axes):
        name, unit = _LABELS[c]
        ax.set_ylabel(axis_label(("estimation error in " if estimation else "error in ") + name, unit))
        _marks(ax, first.meta, ("observer_time",) if estimation else ("switching_time", "settling_bound"))
        ax.grid(True, alpha=0.3)
    legend(axes[0], fontsize=7)
    for ax in axes[2:]:
        ax.set_xlabel(TIME_LABEL)
    fig.suptitle(title)
    return fig


def _fig_inputs(res: Mapping[str, FixedTimeResult], title: str) -> Any:
    from matplotlib.figure import Figure

    from ..figures import TIME_LABEL, axis_label, draw_steps, legend

    fig = Figure(figsize=(9, 7), constrained_layout=True)
    axes = fig.subplots(2, 2, sharex=True).ravel()
    for k, (label, r) in enumerate(res.items()):
        style = {"lw": 1, "color": f"C{k % 10}", "label": label}
        for i in range(r.u.shape[1]):  # inputs and commanded speeds are held from each sample on
            draw_steps(axes[0], r.t, r.u[:, i, 0], **style)
            draw_steps(axes[1], r.t, r.u[:, i, 1], **style)
            draw_steps(axes[2], r.t, r.extras["v"][:, i], **style)
            axes[3].plot(r.t, r.extras["omega"][:, i], **style)
    names = (("input $u_1$ (angular acceleration)", "rad/s^2"), ("input $u_2$", "m/s"), ("applied speed $v$", "m/s"),
             ("turn rate $\\omega$", "rad/s"))  # fmt: skip
    first = next(iter(res.values()))
    for ax, (name, unit) in zip(axes, names, strict=True):
        ax.set_ylabel(axis_label(name, unit))
        ax.grid(True, alpha=0.3)
    v_max = first.meta.get("v_max")
    if v_max:
        for sign in (1, -1):
            axes[2].axhline(sign * float(v_max), color="k", ls=":", lw=0.9, label=f"speed bound |v| <= {v_max:g} m/s")
    legend(axes[0], fontsize=7)
    legend(axes[2], fontsize=7)
    axes[2].set_xlabel(TIME_LABEL)
    axes[3].set_xlabel(TIME_LABEL)
    fig.suptitle(title)
    return fig


def _fig_paths(res: Mapping[str, FixedTimeResult], title: str) -> Any:
    """x-y paths of every run with the reference; limits on the reference and the starts, cut paths noted."""
    from matplotlib.figure import Figure

    from ..figures import plane

    fig = Figure(figsize=(7, 6), constrained_layout=True)
    ax = fig.subplots()
    paths, labels, headings, colors = [], [], [], []
    for k, (label, r) in enumerate(res.items()):
        pose = r.extras["pose"]
        for i in range(pose.shape[1]):
            paths.append(pose[:, i, :2])
            headings.append(pose[:, i, 2])
            labels.append(label if pose.shape[1] == 1 else f"{label}: robot {i + 1}")
            colors.append(f"C{k % 10}" if pose.shape[1] == 1 or len(res) > 1 else f"C{i % 10}")
    lp = next(iter(res.values())).extras["leader_pose"]
    # keep the reference area readable: transients of the chained law can leave it by far (then noted)
    starts = np.array([p[0] for p in paths])
    plane(ax, paths, labels, leader=lp[:, :2], headings=headings, focus=np.concatenate([lp[:, :2], starts]),
          colors=colors)  # fmt: skip
    fig.suptitle(title)
    return fig


def figures_252(results: Mapping[str, FixedTimeResult]) -> dict[str, Any]:
    """Figs. 2.12 (x1, x2), 2.13 (x3, x4), 2.14 (errors), plus the x-y path and the inputs.

    Parameters
    ----------
    results : mapping of str to FixedTimeResult
        Output of :func:`run_252`.

    Returns
    -------
    dict of str to Figure
    """
    return {
        "fig2_12": _fig_states(results, (0, 1), "Thesis Fig. 2.12: x1, x2 and the desired x1d, x2d"),
        "fig2_13": _fig_states(results, (2, 3), "Thesis Fig. 2.13: x3, x4 and the desired x3d, x4d"),
        "fig2_14": _fig_errors(results, "Thesis Fig. 2.14: tracking errors e = x - x_d"),
        "inputs": _fig_inputs(results, "Tracking inputs (2.54)"),
        "xy": _fig_paths(results, "Unicycle path (inverse of (2.47))"),
    }


def figures_262(results: Mapping[str, FixedTimeResult]) -> dict[str, Any]:
    """Figs. 2.17 (estimation errors), 2.18 (tracking errors), 2.19 (inputs), plus x-y paths.

    Parameters
    ----------
    results : mapping of str to FixedTimeResult
        Output of :func:`run_262`.

    Returns
    -------
    dict of str to Figure
    """
    return {
        "fig2_17": _fig_errors(results, "Thesis Fig. 2.17: estimation errors (2.67)", estimation=True),
        "fig2_18": _fig_errors(results, "Thesis Fig. 2.18: tracking errors x_i - x_0"),
        "fig2_19": _fig_inputs(results, "Thesis Fig. 2.19: control inputs"),
        "xy": _fig_paths(results, "Follower and leader paths"),
    }


def figures_ch5(results: Mapping[str, FixedTimeResult]) -> dict[str, Any]:
    """Figs. 5.13 (x-y path), 5.14 (x), 5.15 (theta), the position errors, the commands and the Theorem 5 check.

    Parameters
    ----------
    results : mapping of str to FixedTimeResult
        Output of :func:`run_ch5`.

    Returns
    -------
    dict of str to Figure
        ``fig5_13``, ``fig5_14``, ``fig5_15``, ``inputs`` (runs on the 5.4.1 path), ``errors``
        (every run, against its own reference) and ``theorem5`` (the Assumption 5 run, when present).
    """
    from matplotlib.figure import Figure

    from ..figures import TIME_LABEL, axis_label, draw_steps, legend, mark_level, mark_time

    path = {k: r for k, r in results.items() if not k.endswith("assumption5")}
    a5 = {k: r for k, r in results.items() if k.endswith("assumption5")}
    figs: dict[str, Any] = {}
    if path:
        figs["fig5_13"] = _fig_paths(path, "Thesis Fig. 5.13: line-plus-circle tracking")
        for key, comp, name, unit in (("fig5_14", 0, "position $x$", "m"), ("fig5_15", 2, "heading $\\theta$", "rad")):
            fig = Figure(figsize=(8, 4), constrained_layout=True)
            ax = fig.subplots()
            for label, r in path.items():
                ax.plot(r.t, r.extras["pose"][:, 0, comp], lw=1, label=label)
            r0 = next(iter(path.values()))
            ax.plot(r0.t, r0.extras["leader_pose"][:, comp], "k--", label="desired")
            ax.set_xlabel(TIME_LABEL)
            ax.set_ylabel(axis_label(name, unit))
            ax.grid(True, alpha=0.3)
            legend(ax, fontsize=7)
            fig.suptitle(f"Thesis Fig. {key[3]}.{key[5:]}: {name.split()[0]} of the robot")
            figs[key] = fig
        fig = Figure(figsize=(9, 6), constrained_layout=True)
        a_v, a_w = fig.subplots(2, 1, sharex=True)
        first = next(iter(path.values()))
        big = False
        for k, (label, r) in enumerate(path.items()):
            st = r.extras.get("state")
            if st is not None:  # bounded law: the commands themselves
                vv, ww = r.extras["v_cmd"][:, 0], r.extras["omega_cmd"][:, 0]
            else:
                vv, ww = r.extras["v_cmd"][:, 0], r.extras["omega"][:-1, 0]
            big |= bool(np.nanmax(np.abs(vv)) > 10 * float(first.meta.get("v_max") or 1.0))
            draw_steps(a_v, r.t, vv, lw=1, color=f"C{k}", label=label)
            draw_steps(a_w, r.t, ww, lw=1, color=f"C{k}", label=label)
        v_max = 0.8 if first.meta.get("law", "").startswith("thesis") else first.meta.get("law_v_max", 0.8)
        for sgn in (1, -1):
            mark_level(a_v, sgn * v_max, f"limit |v| = {v_max:g} m/s" if sgn > 0 else "_", color="tab:red")
            mark_level(a_w, sgn * 2.0, "limit |omega| = 2 rad/s" if sgn > 0 else "_", color="tab:red")
        if big:
            a_v.set_yscale("symlog", linthresh=1.0)
            a_w.set_yscale("symlog", linthresh=1.0)
        a_v.set_ylabel(axis_label("commanded speed $v$", "m/s"))
        a_w.set_ylabel(axis_label("turn rate $\\omega$", "rad/s"))
        a_w.set_xlabel(TIME_LABEL)
        for ax in (a_v, a_w):
            ax.grid(True, alpha=0.3)
            legend(ax, fontsize=7)
        fig.suptitle("Commands at 10 Hz within |v| <= 0.8 m/s, |omega| <= 2 rad/s")
        figs["inputs"] = fig
    fig = Figure(figsize=(9, 4.5), constrained_layout=True)
    ax = fig.subplots()
    tol = None
    for k, (label, r) in enumerate(results.items()):
        ax.plot(r.t, np.maximum(r.extras["position_error"], 1e-16), lw=1.2, color=f"C{k}", label=label)
        tol = r.meta.get("tol", tol)
        bound = r.meta.get("settling_bound")
        if bound is not None and np.isfinite(float(bound)):
            mark_time(ax, float(bound), f"{label}: settling bound {float(bound):.2f} s", color=f"C{k}")
    mark_level(ax, tol, f"tolerance {tol:g} m" if tol else "_", color="0.3")
    ax.set_yscale("log")
    ax.set_ylim(1e-12, 10.0)
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel(axis_label("position error", "m"))
    ax.grid(True, alpha=0.3, which="both")
    legend(ax, fontsize=7)
    fig.suptitle("Position error of every run (against its own reference)")
    figs["errors"] = fig
    if a5:
        figs["theorem5"] = _fig_errors(a5, "Continuous runs on the circle (omega_d != 0: Assumption 5 holds)")
    return figs


# ----------------------------------------------------------------------------- 2.5.2
@register(
    "thesis-2.5.2",
    "Fixed-time tracking of one chained-form unicycle, T = 2 T_s (Theorem 5)",
    params=[
        *_common(
            8.0,
            ["corrected", "literal", "sampled-10Hz"],
            ("corrected", "literal", "sampled-10Hz"),
            "which runs: corrected law, literal (2.54), sampled at 1/sample_period",
        ),
        Param("x0", "array", [10.0, 1.0, 3.0, 1.0], "initial chained state (theta rad, omega rad/s, q2 m, q3 m)"),
        Param("xd0", "array", [0.0, 2.0, 0.0, 0.0], "initial chained state of the desired trajectory"),
        Param("tol", "float", 1e-3, "settling tolerance on max_c |x_c - x_d,c| (units of each component)"),
    ],
    figures=figures_252,
    reference="thesis section 2.5.2, Figs. 2.12-2.14",
)
def run_252(**p: Any) -> dict[str, FixedTimeResult]:
    """Thesis 2.5.2: ``d = (sin 20t, 10 cos 10t)``, ``u_d = (2 + sin t, 1)``, ``T_s = 2.5 s``.

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show thesis-2.5.2``): ``t_final`` (8 s),
        ``dt`` (1e-3 s), ``x0`` ((10, 1, 3, 1)), ``xd0``
        ((0, 2, 0, 0)), ``sample_period`` (0.1 s, sampled variant), ``tol``
        (1e-3) and ``variants`` (subset of ``corrected``, ``literal``,
        ``sampled-10Hz``; default all).

    Returns
    -------
    dict of str to FixedTimeResult
        One result per variant (``x`` of shape (K, 1, 4)).
    """

    def ud(t: float) -> np.ndarray:
        return np.array([2.0 + np.sin(t), 1.0])

    def dist(t: float, x: np.ndarray) -> np.ndarray:
        return np.tile([np.sin(20 * t), 10 * np.cos(10 * t)], (x.shape[0], 1))

    thesis = {"T_s": 2.5, "T (text)": 4.5, "T (Fig. 2.13 caption)": 5.0}
    out: dict[str, FixedTimeResult] = {}
    for v in p["variants"]:
        tr = UnicycleTracking(20.0, 20.0, 10.0, 10.0, d_max=(1.0, 10.0), literal=(v == "literal"))
        kw: dict[str, Any] = {"dt": p["dt"]}
        if v == "sampled-10Hz":
            kw = {"sample_period": p["sample_period"], "dt": p["sample_period"] / 20}
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", GainConditionWarning)
            res = tr.simulate(p["x0"], p["xd0"], p["t_final"], leader_input=ud, disturbance=dist, **kw)
        res.meta["warnings"] = [str(w.message) for w in caught]
        out[v] = _annotate(res, f"2.5.2 {v}", thesis, float(p["tol"]))
    return out


# ----------------------------------------------------------------------------- 2.6.2
def _fig22_network() -> LeaderFollowerNetwork:
    try:
        from ..graphs.library import thesis_fig22_followers

        adjacency, pinning = thesis_fig22_followers()
    except ImportError:  # pragma: no cover - graphs package is part of the toolkit
        adjacency = np.zeros((6, 6))
        for i, j in ((0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0), (1, 4)):
            adjacency[i, j] = adjacency[j, i] = 1.0
        pinning = np.array([0.0, 1.0, 0.0, 0.0, 1.0, 0.0])
    return LeaderFollowerNetwork(adjacency, pinning)


_262_DEFAULT = ("corrected", "literal", "sampled-10Hz", "sampled-10Hz-sliding")


@register(
    "thesis-2.6.2",
    "Observer-based fixed-time consensus of 6 chained-form unicycles (Theorems 6-7)",
    params=[
        *_common(
            14.0,
            list(_262_DEFAULT),
            (*_262_DEFAULT, "sampled-10Hz-one-exchange"),
            "which runs: corrected, literal, sampled (sign or sliding final law), one exchange per sample",
        ),
        Param("seed", "int", 2, "seed of the followers' random initial states"),
        Param(
            "x0", "array", None, "follower initial chained states (6, 4) (default: uniform in [-5, 5]^4)", optional=True
        ),
        Param("tol", "float", 1e-3, "settling tolerance on max_i max_c |x_i,c - x_0,c|"),
        Param("rounds", "int", None, "exchange rounds per sample of the sampled variants (default: 30)", optional=True),
    ],
    figures=figures_262,
    reference="thesis section 2.6.2, Figs. 2.17-2.19",
)
def run_262(**p: Any) -> dict[str, FixedTimeResult]:
    """Thesis 2.6.2 parameter set on the SPEC section 6 stand-in graph.

    ``rho = (10, 10.1, 10, 10.5)``, ``sigma = 24``, ``alpha1 = beta1 = 5.12``,
    ``alpha2 = beta2 = 2.56``, ``a = 0.3``, ``b = 0.8``, ``u0 = (0.1 sin t,
    -0.5 cos 0.5t)``, ``d_i = (0.2 sin x_{1,i}, 0.3 e^-t)``, ``x0(0) = (3, 2, 2, 0.5)``.
    The followers' initial states are not in the text: uniform in ``[-5, 5]^4``
    with ``seed``; the estimates start at the followers' own states.

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show thesis-2.6.2``): ``t_final`` (14 s),
        ``dt`` (1e-3 s), ``seed`` (2), ``x0`` (followers,
        (6, 4); default random), ``sample_period`` (0.1 s), ``tol`` (1e-3),
        ``rounds`` (exchange rounds per sample of the sampled variants; ``None``:
        :attr:`~dmpc.fixedtime.UnicycleProtocol.exchange_rounds` = 30),
        ``variants`` (subset of ``corrected``, ``literal``, ``sampled-10Hz``,
        ``sampled-10Hz-sliding``, ``sampled-10Hz-one-exchange``; default all
        but the last, which is ``sampled-10Hz`` with ``rounds=1``).

    Returns
    -------
    dict of str to FixedTimeResult
        One result per variant (``x`` of shape (K, 6, 4)).
    """
    net = _fig22_network()
    x0 = np.random.default_rng(int(p["seed"])).uniform(-5, 5, (6, 4)) if p["x0"] is None else np.asarray(p["x0"])

    def u0(t: float) -> np.ndarray:
        return np.array([0.1 * np.sin(t), -0.5 * np.cos(0.5 * t)])

    def dist(t: float, x: np.ndarray) -> np.ndarray:
        return np.column_stack([0.2 * np.sin(x[:, 0]), np.full(x.shape[0], 0.3 * np.exp(-t))])

    thesis = {"T_o": 1.0, "T_s": 4.5, "T": 9.0}
    out: dict[str, FixedTimeResult] = {}
    for v in p["variants"]:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", GainConditionWarning)
            proto = UnicycleProtocol(
                net,
                5.12,
                5.12,
                2.56,
                2.56,
                a=0.3,
                b=0.8,
                u0_max=(0.1, 0.5),
                d_max=(0.2, 0.3),
                rho=(10.0, 10.1, 10.0, 10.5),
                sigma=24.0,
                literal=(v == "literal"),
                final_law="sliding" if v.endswith("sliding") else "sign",
            )
            kw: dict[str, Any] = {"dt": p["dt"]}
            if v.startswith("sampled"):
                rounds = 1 if v.endswith("one-exchange") else p["rounds"]
                kw = {"sample_period": p["sample_period"], "dt": p["sample_period"] / 20, "rounds": rounds}
            res = proto.simulate(x0, [3.0, 2.0, 2.0, 0.5], p["t_final"], leader_input=u0, disturbance=dist, **kw)
        res.meta["warnings"] = [str(w.message) for w in caught]
        res.meta["seed"] = int(p["seed"])
        out[v] = _annotate(res, f"2.6.2 {v}", thesis, float(p["tol"]))
    return out


# ----------------------------------------------------------------------------- chapter 5.4.1
def reference_line_circle(
    t_final: float,
    v: float = 0.3,
    radius: float = 1.0,
    t_line: float = 6.0,
    t_ramp: float = 1.0,
    start: tuple[float, float, float] = (0.0, 0.0, 0.0),
    dt: float = 1e-3,
) -> tuple[np.ndarray, Any]:
    """Line-plus-circle desired trajectory in chained form (thesis Fig. 5.13).

    The reference drives straight at ``v`` for ``t_line`` seconds, then its
    angular velocity rises smoothly (cosine ramp over ``t_ramp``) to
    ``v / radius`` and it circles.  On the line ``omega_d = 0``, which violates
    Assumption 5 (``x_{2,d} != 0``).

    Parameters
    ----------
    t_final : float
        Horizon, seconds.
    v : float, optional
        Linear speed, m/s.
    radius : float, optional
        Circle radius, m.
    t_line, t_ramp : float, optional
        Duration of the line and of the turn-in ramp, seconds.
    start : (3,) tuple, optional
        Initial pose ``(x, y, theta)``.
    dt : float, optional
        Grid step of the precomputed input, seconds.

    Returns
    -------
    xd0 : numpy.ndarray, shape (4,)
        Initial chained state of the reference.
    u_d : callable
        ``u_d(t) -> (2,)``: ``(d omega_d/dt, v - q2_d omega_d)``.
    """
    w_c = v / radius

    def omega(t: np.ndarray) -> np.ndarray:
        s = np.clip((t - t_line) / t_ramp, 0.0, 1.0)
        return w_c * 0.5 * (1 - np.cos(np.pi * s))

    def omega_dot(t: np.ndarray) -> np.ndarray:
        s = (t - t_line) / t_ramp
        inside = (s > 0) & (s < 1)
        return np.where(inside, w_c * 0.5 * np.pi / t_ramp * np.sin(np.pi * np.clip(s, 0, 1)), 0.0)

    n = int(np.ceil(t_final / dt)) + 2
    tg = np.arange(n) * dt
    pose = np.empty((n, 3))
    pose[0] = start
    for k in range(n - 1):
        t = tg[k]

        def f(p: np.ndarray, tt: float) -> np.ndarray:
            return unicycle_rhs(p, np.asarray(v), np.asarray(omega(np.asarray(tt))))

        k1 = f(pose[k], t)
        k2 = f(pose[k] + dt / 2 * k1, t + dt / 2)
        k3 = f(pose[k] + dt / 2 * k2, t + dt / 2)
        k4 = f(pose[k] + dt * k3, t + dt)
        pose[k + 1] = pose[k] + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    z = pose_to_chained(pose, omega(tg))
    u2_grid = v - z[:, 2] * z[:, 1]

    def u_d(t: float) -> np.ndarray:
        return np.array([float(omega_dot(np.asarray(t))), float(np.interp(t, tg, u2_grid))])

    return z[0].copy(), u_d


def circle_reference_chained(v: float = 0.3, radius: float = 1.0) -> tuple[np.ndarray, Any, Any]:
    """Return a reference that satisfies Assumption 5: the circle of the 5.4.1 path, driven from the origin at once.

    ``omega_d = v / radius != 0`` at every time (no line), in chained form.

    Returns
    -------
    xd0 : numpy.ndarray, shape (4,)
        Chained state at ``t = 0``.
    u_d : callable
        ``t -> (0, v - q2_d(t) omega_d)``.
    x_d : callable
        ``t -> (4,)`` chained state (closed form).
    """
    w = v / radius

    def x_d(t: float) -> np.ndarray:
        return pose_to_chained(np.array([radius * np.sin(w * t), radius * (1 - np.cos(w * t)), w * t]), w)

    def u_d(t: float) -> np.ndarray:
        return np.array([0.0, v - x_d(t)[2] * w])

    return x_d(0.0), u_d, x_d


#: Default runs of ``thesis-ch5-unicycle``, all under the limits: the bounded law at 10 Hz with and without the
#: plant's cap and in continuous time on the 5.4.1 path, and in continuous time on the circle of the path driven
#: from the origin at once (a reference that satisfies Assumption 5).
CH5_DEFAULT = ("10Hz-saturated", "10Hz", "continuous", "continuous-assumption5")
#: Also available: the bounded law's explicit scheme; the thesis's tracker (2.54) (unbounded) on the
#: Assumption 5 reference (Theorem 5's check) and on the line-plus-circle path.
CH5_VARIANTS = (*CH5_DEFAULT, "10Hz-saturated-explicit", "thesis-continuous-assumption5", "thesis-10Hz-saturated",
                "thesis-10Hz", "thesis-continuous")  # fmt: skip


def _ch5_measures(res: FixedTimeResult, tol: float, v_cmd: np.ndarray, omega: np.ndarray) -> dict[str, float]:
    """Position error, settling and the input measures of one 5.4.1 run (``v_cmd``, ``omega`` (K-1,) commands)."""
    pose = res.extras["pose"][:, 0, :]
    lpose, _ = chained_to_pose(res.x_leader)
    pos_err = np.hypot(pose[:, 0] - lpose[:, 0], pose[:, 1] - lpose[:, 1])
    res.extras["position_error"] = pos_err
    T = float(res.t[1] - res.t[0]) if res.t.size > 1 else 0.0
    return {
        "settling_time_s": res.settling_time(tol),
        "position_settling_time_s": settling_time(res.t, pos_err, tol),
        "final_error_m": float(pos_err[-1]),
        "peak_abs_v": float(np.nanmax(np.abs(v_cmd))),
        "peak_abs_omega": float(np.nanmax(np.abs(omega))),
        "input_energy": float(np.nansum(v_cmd**2 + omega**2) * T),
    }


@register(
    "thesis-ch5-unicycle",
    "Minilab fixed-time tracking of a line-plus-circle path at 10 Hz within |v| <= 0.8 m/s, |omega| <= 2 rad/s",
    params=[
        *_common(
            20.0,
            list(CH5_DEFAULT),
            CH5_VARIANTS,
            "which runs: bounded law at 10 Hz with / without the plant's cap, continuous, explicit; the thesis's "
            "tracker (2.54) on a reference satisfying Assumption 5 (continuous) and on the 5.4.1 path",
        ),
        Param("v_max", "float", 0.8, "speed bound |v|, m/s (the bounded law's limit; the cap of the saturated runs)"),
        Param("omega_max", "float", 2.0, "turn-rate bound |omega|, rad/s"),
        *LINE_CIRCLE_PARAMS,
        Param("tol", "float", 1e-2, "settling tolerance (chained error and position error, m)"),
    ],
    figures=figures_ch5,
    reference="thesis section 5.4.1, Figs. 5.13-5.15",
)
def run_ch5(**p: Any) -> dict[str, FixedTimeResult]:
    """Thesis 5.4.1: one Minilab from ``(-2, -2, 0)`` on the line-plus-circle path, 10 Hz, under the limits.

    * ``10Hz-saturated``, ``10Hz``, ``continuous``, ``10Hz-saturated-explicit`` -- the bounded
      path-frame law (:class:`~dmpc.fixedtime.BoundedUnicycleTracking`, default gains): at 10 Hz with
      the plant clipping ``|v| <= v_max``, ``|omega| <= omega_max`` (it never has to) and without,
      in continuous time (step ``dt``), and its explicit scheme;
    * ``continuous-assumption5`` -- the bounded law in continuous time on the circle of the path driven
      from the origin at once (``omega_d = v_ref / radius != 0``, Assumption 5 holds);
    * ``thesis-continuous-assumption5`` -- the thesis's tracker (2.54)-(2.56) (``alpha1 = beta1 = 20``,
      ``alpha2 = beta2 = 10``, ``a = b = 1``, no limits) in continuous time on that circle
      (:func:`circle_reference_chained`), to be compared with Theorem 5's ``T = 5.06 s``;
    * ``thesis-10Hz-saturated``, ``thesis-10Hz``, ``thesis-continuous`` -- that tracker on the 5.4.1
      path (the line violates Assumption 5), at 10 Hz capped at ``v_max`` and not, and continuous.

    Every result is in chained coordinates (``x``, ``x_leader``; the bounded runs' poses and speeds in
    ``extras["state"]``); ``meta["summary_extra"]`` holds ``settling_time_s`` (chained error, ``tol``),
    ``position_settling_time_s``, ``final_error_m`` (position), ``peak_abs_v``, ``peak_abs_omega`` (the
    commanded speeds) and ``input_energy``.

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show thesis-ch5-unicycle``).

    Returns
    -------
    dict of str to FixedTimeResult
        One result per variant (``x`` of shape (K, 1, 4)).
    """
    from ..fixedtime.bounded import BoundedUnicycleTracking, as_chained
    from .references import line_circle_accelerations

    tol = float(p["tol"])
    pose0 = np.asarray(p["pose0"], dtype=float)
    x0 = pose_to_chained(pose0, 0.0)
    thesis = {"T (text)": 2.6, "x and theta tracked before": 0.8}
    out: dict[str, FixedTimeResult] = {}
    for v in p["variants"]:
        sampled = "10Hz" in v
        kw: dict[str, Any] = {"sample_period": p["sample_period"], "dt": p["sample_period"] / 20} if sampled else \
            {"dt": p["dt"]}  # fmt: skip
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", GainConditionWarning)
            if not v.startswith("thesis"):
                tr_b = BoundedUnicycleTracking(saturate="saturated" in v, v_max=float(p["v_max"]),
                                               omega_max=float(p["omega_max"]))  # fmt: skip
                if v.endswith("assumption5"):  # the circle from the origin at once: omega_d = v / radius throughout
                    lx0 = np.array([0.0, 0.0, 0.0, p["v_ref"], p["v_ref"] / p["radius"]])
                    acc = None
                else:
                    lx0, acc = line_circle_accelerations(p["v_ref"], p["radius"], p["t_line"])
                raw = tr_b.simulate(np.concatenate([pose0, [0.0, 0.0]]), lx0, p["t_final"], leader_input=acc,
                                    scheme="explicit" if v.endswith("explicit") else "implicit", **kw)  # fmt: skip
                res = as_chained(raw)
                measures = _ch5_measures(res, tol, raw.u[:, 0, 0], raw.u[:, 0, 1])
                res.meta["law"] = "bounded path-frame tracker (dmpc.fixedtime.BoundedUnicycleTracking)"
            else:
                tr = UnicycleTracking(20.0, 20.0, 10.0, 10.0, d_max=(1.0, 1.0),
                                      v_max=p["v_max"] if "saturated" in v else None)  # fmt: skip
                if v.endswith("assumption5"):
                    xd0, ud, _ = circle_reference_chained(p["v_ref"], p["radius"])
                else:
                    xd0, ud = reference_line_circle(float(p["t_final"]), p["v_ref"], p["radius"], p["t_line"])
                res = tr.simulate(x0, xd0, p["t_final"], leader_input=ud, **kw)
                measures = _ch5_measures(res, tol, res.extras["v_cmd"][:, 0], res.extras["omega"][:-1, 0])
                res.meta["law"] = "thesis tracker (2.54)-(2.56) (dmpc.fixedtime.UnicycleTracking)"
        res.meta["warnings"] = [str(w.message) for w in caught]
        res.meta["position_settling_time"] = measures["position_settling_time_s"]
        res.meta["peak_abs_v"] = measures["peak_abs_v"]
        res.meta["summary_extra"] = measures
        res.meta["reference"] = {k: p[k] for k in ("v_ref", "radius", "t_line")}
        if v.endswith("assumption5"):
            res.meta["reference"] = {"v_ref": p["v_ref"], "radius": p["radius"], "t_line": 0.0,
                                     "shape": "circle from the origin (Assumption 5 holds)"}  # fmt: skip
        out[v] = _annotate(res, f"5.4.1 {v}", thesis, tol)
    return out
