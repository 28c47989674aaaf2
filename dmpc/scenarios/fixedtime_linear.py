"""Fixed-time leader-follower scenarios for single and double integrators (thesis 2.3.2, 2.4.2, 5.2, 5.3).

Every scenario returns ``{label: FixedTimeResult}`` with a continuous-time run
(implicit scheme, recorded every 10 ms) and a 10 Hz sampled-data run (the
Minilab's rate, implicit discretisation: every follower an agent of
:mod:`dmpc.fixedtime.agents` in :func:`dmpc.simulate`, exchanging its
provisional estimate with its neighbours ``rounds`` times per sample, default
the protocol's 3 Jacobi sweeps; recorded at the samples).  The mode
``"one-exchange"`` adds the same sampled run with ``rounds=1`` (label
``...-10Hz-one-exchange``): one exchange per sample, as the thesis's robots did,
where the implicit observer only averages near consensus; the chapter 5
scenarios include it by default.  Every scenario declares its parameters
(``dmpc show NAME`` lists their types, defaults and meanings): gains
(``alpha``, ``beta``, ``a``, ``eps`` or ``alpha1``... ``beta2``), bounds
(``u0_max``, ``d_max``), ``x0``, ``leader_x0``, ``t_final``, ``sample_period``,
``scheme``, ``dt``, ``rounds`` (``None``: the protocol's default); ``modes``
selects among ``("continuous", "sampled", "one-exchange")``.  Unknown names and
values of the wrong type raise ``ParameterError``.

Positions are read in metres and time in seconds like the toolkit's models
(``meta["units"]``; the examples of thesis chapter 2 give no units).

Parameter sources: SPEC section 6 and the thesis text.  Where the thesis leaves
a value out, the choice is stated in the result's ``meta["assumptions"]``:

* 2.3.2 gives no leader input, disturbance or initial states; the 2.4.2 signals
  (``u0 = 0.1 sin t``, ``d_i = 0.2 sin t``) and the chapter-5 initial positions
  ``x(0) = (3, 2, 1, -1, -2, -3)`` are used, leader at ``x0(0) = 0``.
* 2.4.2 gives no follower initial state: positions as above, zero velocities.
* Chapter 5 (Figs. 5.5-5.7, 5.11-5.12): the hardware topology of Fig. 5.2 (leader ->
  follower 1 -> follower 2, SPEC section 6) with the follower link taken
  undirected as Assumption 1 requires, followers at ``(3, 2)``; ``topology="ros6"``
  uses the six-robot ROS set-up of Fig. 5.1 instead (stand-in edges of SPEC section
  6, leader pinned to followers 1 and 5 as the text says), ``x(0) = (3, 2, 1, -1,
  -2, -3)``.  ``T_o`` fixes ``eps``: ``eps = pi / T_o`` (SI), ``2 pi / T_o`` (DI).
  No disturbance is modelled (``d_max = 0``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..fixedtime import DoubleIntegratorProtocol, FixedTimeResult, LeaderFollowerNetwork, SingleIntegratorProtocol
from ..graphs import minilab_chain, thesis_fig22_followers, undirected
from .registry import Param, register

__all__ = ["figures_di", "figures_si", "run_ch5_di", "run_ch5_si", "run_di_242", "run_si_232"]

X0_SIX = (3.0, 2.0, 1.0, -1.0, -2.0, -3.0)
MODES = ("continuous", "sampled", "one-exchange")


def _common(modes: tuple[str, ...] = ("continuous", "sampled")) -> list[Param]:
    """Return the parameters of every fixed-time linear scenario (time grid, discretisation, modes)."""
    return [
        Param("t_final", "float", None, "duration, s (default: the settling bound rounded up + 3 s)", optional=True),
        Param("sample_period", "float", 0.1, "sampling period of the sampled runs, s (10 Hz: the Minilab's rate)"),
        Param("scheme", "choice", "implicit", "discretisation of the protocol", choices=("implicit", "explicit")),
        Param("dt", "float", None, "integration step of the continuous run, s (default: the protocol's)",
              optional=True),
        Param("rounds", "int", None, "estimate exchanges per sample of the sampled run (default: the protocol's 3)",
              optional=True),
        Param("modes", "choices", list(modes), "which runs: continuous, sampled (rounds), one-exchange (rounds=1)",
              choices=MODES),
    ]  # fmt: skip


def _sine(amplitude: float, omega: float, m: int = 1) -> Callable[[float], np.ndarray]:
    return lambda t: np.full(m, amplitude * math.sin(omega * t))


def _const(value: float, m: int = 1) -> Callable[[float], np.ndarray]:
    return lambda t: np.full(m, value)


def _uniform_disturbance(amplitude: float) -> Callable[[float, np.ndarray], np.ndarray]:
    return lambda t, x: np.full((x.shape[0], 1), amplitude * math.sin(t))


def _network(topology: str) -> tuple[LeaderFollowerNetwork, tuple[float, ...]]:
    if topology == "fig22":
        return LeaderFollowerNetwork(*thesis_fig22_followers()), X0_SIX
    if topology == "minilab":
        a, b = minilab_chain()
        return LeaderFollowerNetwork(np.maximum(a, a.T), b), X0_SIX[:2]
    if topology == "ros6":
        adjacency = undirected(6, [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0), (1, 4)])
        return LeaderFollowerNetwork(adjacency, [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]), X0_SIX
    raise ParameterError(f"topology must be 'minilab', 'ros6' or 'fig22', got {topology!r}")


#: Units of the followers' states and inputs (SI, like :func:`dmpc.models.single_integrator`).
_UNITS = {
    "SingleIntegratorProtocol": {"x": ["m"], "y": ["m"], "u": ["m/s"]},
    "DoubleIntegratorProtocol": {"x": ["m", "m/s"], "y": ["m", "m/s"], "u": ["m/s^2"]},
}


def _runs(
    scenario: str,
    label: str,
    protocol: SingleIntegratorProtocol | DoubleIntegratorProtocol,
    p: Mapping[str, Any],
    x0: np.ndarray,
    leader_input: Callable[[float], np.ndarray],
    disturbance: Callable[[float, np.ndarray], np.ndarray] | None,
    extra_meta: Mapping[str, Any],
) -> dict[str, FixedTimeResult]:
    t_final = float(p["t_final"] if p["t_final"] is not None else math.ceil(protocol.settling_bound + 3.0))
    out = {}
    for mode in p["modes"]:
        key = label + ("-continuous" if mode == "continuous" else f"-{1 / float(p['sample_period']):g}Hz")
        key = (key + ("-one-exchange" if mode == "one-exchange" else "")).lstrip("-")
        meta = {"scenario": scenario, "label": f"{scenario} {key}", **extra_meta,
                "units": _UNITS[protocol.__class__.__name__]}  # fmt: skip
        rounds = {"continuous": None, "sampled": p["rounds"], "one-exchange": 1}[mode]
        out[key] = protocol.simulate(
            x0,
            np.asarray(p["leader_x0"], dtype=float),
            t_final,
            leader_input=leader_input,
            disturbance=disturbance,
            dt=p["dt"],
            sample_period=None if mode == "continuous" else float(p["sample_period"]),
            scheme=p["scheme"],
            rounds=rounds,
            meta={**meta, "tol": 1e-3 if mode == "continuous" else 5e-2},
        )
    return out


# ------------------------------------------------------------------ figures
def _figure(results: Mapping[str, FixedTimeResult], which: str, title: str, component: int | None = None) -> Any:
    """One thesis-style panel of the continuous run (else the first): errors or inputs of every follower."""
    from matplotlib.figure import Figure

    from ..figures import TIME_LABEL, axis_label, draw_steps, legend, mark_time, result_names, result_units

    fig = Figure(figsize=(7, 4), constrained_layout=True)
    ax = fig.subplots()
    key = next((k for k in results if k.endswith("continuous")), next(iter(results)))
    res = results[key]
    comps = list(range(res.x.shape[2])) if component is None else [component]
    names, units = result_names(res, "x"), result_units(res, "x")
    for i in range(res.x.shape[1]):
        for c in comps:
            suffix = "" if len(comps) == 1 or which == "input" else f" ({names[c]})"
            style = {"lw": 1, "ls": "-" if c == comps[0] else "--", "color": f"C{i % 10}",
                     "label": f"follower {i + 1}{suffix}"}  # fmt: skip
            if which == "input":  # held from each sample on
                draw_steps(ax, res.t, res.u[:, i, 0], **style)
                break
            src = res.x_hat if which == "estimation" else res.x
            ax.plot(res.t, src[:, i, c] - res.x_leader[:, c], **style)
    for k, color, text in (("observer_time", "tab:gray", "observer time $T_o$"),
                           ("settling_bound", "tab:red", "settling bound $T$")):  # fmt: skip
        if res.meta.get(k) is not None:
            mark_time(ax, float(res.meta[k]), f"{text} = {float(res.meta[k]):.2f} s", color=color)
    if which == "input":
        peak = float(np.nanpercentile(np.abs(res.u), 99))
        top = float(np.nanmax(np.abs(res.u)))
        if np.isfinite(peak) and peak > 0 and top > 1.1 * peak:  # the first samples' peaks would flatten the rest
            ax.set_ylim(-1.1 * peak, 1.1 * peak)
            unit = result_units(res, "u")[0] or ""
            ax.text(0.99, 0.98, f"cut: peaks up to |u| = {top:.3g} {unit} (at most 1% of the samples)",
                    transform=ax.transAxes, ha="right", va="top", fontsize="x-small", color="tab:red")  # fmt: skip
    ax.set_xlabel(TIME_LABEL)
    if which == "input":
        ax.set_ylabel(axis_label("input $u_i$", result_units(res, "u")[0]))
    else:
        word = "estimation error $\\hat x_i - x_0$" if which == "estimation" else "tracking error $x_i - x_0$"
        unit = units[comps[0]] if len({units[c] for c in comps}) == 1 else " / ".join(str(units[c]) for c in comps)
        ax.set_ylabel(axis_label(word, unit))
    ax.set_title(f"{title}, {key} run")
    ax.grid(True, alpha=0.3)
    legend(ax, fontsize=6, ncol=3)
    return fig


def figures_si(results: Mapping[str, FixedTimeResult]) -> dict[str, Any]:
    """Thesis-style Figs. 2.3 (estimation errors), 2.4 (tracking errors), 2.5 (inputs) plus each run's overview.

    Parameters
    ----------
    results : mapping of str to FixedTimeResult
        Output of a single-integrator scenario.

    Returns
    -------
    dict of str to Figure
    """
    out = {
        "fig2_3_estimation": _figure(results, "estimation", "Estimation errors (cf. thesis Fig. 2.3)"),
        "fig2_4_tracking": _figure(results, "tracking", "Tracking errors (cf. thesis Fig. 2.4)"),
        "fig2_5_inputs": _figure(results, "input", "Control inputs (cf. thesis Fig. 2.5)"),
    }
    out.update({f"overview_{k}": r.plot() for k, r in results.items()})
    return out


def figures_di(results: Mapping[str, FixedTimeResult]) -> dict[str, Any]:
    """Thesis-style Figs. 2.6 (estimation errors), 2.7 (tracking errors), 2.8 (inputs) plus overviews.

    Parameters
    ----------
    results : mapping of str to FixedTimeResult
        Output of a double-integrator scenario.

    Returns
    -------
    dict of str to Figure
    """
    out = {
        "fig2_6_estimation": _figure(results, "estimation", "Estimation errors (cf. thesis Fig. 2.6)"),
        "fig2_7_tracking_position": _figure(results, "tracking", "Position tracking errors (cf. Fig. 2.7)", 0),
        "fig2_7_tracking_velocity": _figure(results, "tracking", "Velocity tracking errors (cf. Fig. 2.7)", 1),
        "fig2_8_inputs": _figure(results, "input", "Control inputs (cf. thesis Fig. 2.8)"),
    }
    out.update({f"overview_{k}": r.plot() for k, r in results.items()})
    return out


# ---------------------------------------------------------------- scenarios
@register(
    "thesis-2.3.2",
    "Fixed-time observer-based consensus, single integrators, N=6 (alpha=beta=0.5, T_o=1 s, T=7.28 s)",
    params=[
        Param("alpha", "float", 0.5, "controller gain alpha of (2.17)"),
        Param("beta", "float", 0.5, "controller gain beta of (2.17)"),
        Param("a", "array", 0.3, "sign gain a_i of (2.17): scalar or one per follower (6,), m/s"),
        Param("eps", "float", math.pi, "observer gain eps: T_o = pi / eps (pi: T_o = 1 s), 1/s"),
        Param("u0_max", "float", 0.1, "bound on the leader input |u_0|, m/s"),
        Param("d_max", "float", 0.2, "bound on the disturbances |d_i|, m/s"),
        Param(
            "form",
            "choice",
            "corrected",
            "where a_i enters the controller (module dmpc.fixedtime.single)",
            choices=("corrected", "thesis"),
        ),
        Param("x0", "array", list(X0_SIX), "follower initial positions (6,), m"),
        Param("leader_x0", "array", [0.0], "leader initial position (1,), m"),
        *_common(),
    ],
    figures=figures_si,
    reference="thesis section 2.3.2, Figs. 2.3-2.5",
)
def run_si_232(**p: Any) -> dict[str, FixedTimeResult]:
    """Thesis 2.3.2: observer (2.7), controller (2.17), bound (2.18) = 7.28 s.

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show thesis-2.3.2``): ``alpha``, ``beta``, ``a``,
        ``eps`` (default ``pi``: ``T_o = 1 s``), ``u0_max``, ``d_max``, ``form``, ``x0``,
        ``leader_x0`` and the common keys of the module docstring.

    Returns
    -------
    dict of str to FixedTimeResult
        ``{"continuous": ..., "10Hz": ...}``.
    """
    net = LeaderFollowerNetwork(*thesis_fig22_followers())
    proto = SingleIntegratorProtocol(
        net, p["alpha"], p["beta"], p["a"], p["eps"], p["u0_max"], p["d_max"], form=p["form"]
    )
    meta = {
        "reference": "thesis 2.3.2",
        "thesis_reported": {"observer_time": 1.0, "settling_bound": 7.28},
        "assumptions": "u0 = 0.1 sin t, d_i = 0.2 sin t, x(0) = (3, 2, 1, -1, -2, -3), x0(0) = 0 (not in 2.3.2)",
    }
    return _runs(
        "thesis-2.3.2", "", proto, p, np.asarray(p["x0"], float), _sine(0.1, 1.0), _uniform_disturbance(0.2), meta
    )


@register(
    "thesis-2.4.2",
    "Fixed-time observer-based consensus, double integrators, N=6 (eps=4.18, T_o=1.5 s, T about 4 s)",
    params=[
        Param("alpha1", "float", 20.0, "controller gain alpha_1 of (2.35)"),
        Param("beta1", "float", 20.0, "controller gain beta_1 of (2.35)"),
        Param("alpha2", "float", 10.0, "controller gain alpha_2 of (2.36)"),
        Param("beta2", "float", 10.0, "controller gain beta_2 of (2.36)"),
        Param("a", "array", 0.3, "sign gain a_i: scalar or one per follower (6,), m/s^2"),
        Param("eps", "float", 4.18, "observer gain eps (4.18: T_o = 1.5 s), 1/s"),
        Param("u0_max", "float", 0.1, "bound on the leader input |u_0|, m/s^2"),
        Param("d_max", "float", 0.2, "bound on the disturbances |d_i|, m/s^2"),
        Param("x0", "array", [[x, 0.0] for x in X0_SIX], "follower initial states (6, 2): position m, velocity m/s"),
        Param("leader_x0", "array", [3.0, 2.0], "leader initial state (2,): position m, velocity m/s"),
        *_common(),
    ],
    figures=figures_di,
    reference="thesis section 2.4.2, Figs. 2.6-2.8",
)
def run_di_242(**p: Any) -> dict[str, FixedTimeResult]:
    """Thesis 2.4.2: observer (2.23), controller (2.35)-(2.36), bound (2.37) = 4.03 s.

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show thesis-2.4.2``): ``alpha1``, ``beta1``,
        ``alpha2``, ``beta2``, ``a``, ``eps``, ``u0_max``, ``d_max``, ``x0`` (6, 2),
        ``leader_x0`` and the common keys of the module docstring.

    Returns
    -------
    dict of str to FixedTimeResult
        ``{"continuous": ..., "10Hz": ...}``.
    """
    net = LeaderFollowerNetwork(*thesis_fig22_followers())
    proto = DoubleIntegratorProtocol(
        net, p["alpha1"], p["beta1"], p["alpha2"], p["beta2"], p["a"], p["eps"], p["u0_max"], p["d_max"]
    )
    meta = {
        "reference": "thesis 2.4.2",
        "thesis_reported": {"observer_time": 1.5, "settling_bound": 4.0},
        "assumptions": "follower positions (3, 2, 1, -1, -2, -3), zero velocities (not in 2.4.2)",
    }
    return _runs(
        "thesis-2.4.2", "", proto, p, np.asarray(p["x0"], float), _sine(0.1, 1.0), _uniform_disturbance(0.2), meta
    )


_CH5_SI = {
    # Fig. 5.5: alpha = beta = 1, a_i = 1, u0 = 0.2, T_o = 5 s, thesis T = 15 s
    "step": {"alpha": 1.0, "beta": 1.0, "a": 1.0, "eps": math.pi / 5.0, "u0": ("const", 0.2), "reported": (5.0, 15.0)},
    # Figs. 5.6-5.7: alpha = beta = 1.5, a_i = 1, eps = 0.52, u0 = 0.2 sin(2 pi t), thesis T = 10.71 s (T_o = 6 s)
    "sine": {"alpha": 1.5, "beta": 1.5, "a": 1.0, "eps": 0.52, "u0": ("sine", 0.2), "reported": (6.0, 10.71)},
}
_CH5_DI = {
    # Fig. 5.11: all gains 10, a = 1, leader velocity 0.2 (u0 = 0), T_o = 1 s, thesis T = 6.55 s
    "step": {"g": 10.0, "a": 1.0, "eps": 2 * math.pi, "u0": ("const", 0.0), "v0": 0.2, "reported": (1.0, 6.55)},
    # Fig. 5.12: all gains 2, a = 1, u0 = 0.2 sin(2 pi t), T_o = 5 s, thesis T = 15 s
    "sine": {"g": 2.0, "a": 1.0, "eps": 2 * math.pi / 5, "u0": ("sine", 0.2), "v0": 0.0, "reported": (5.0, 15.0)},
}


#: Chapter 5 runs show the one-exchange digital law (the thesis's hardware exchanged once per sample) by default.
_CH5_MODES = ("continuous", "sampled", "one-exchange")
#: Topology and initial states of the chapter 5 scenarios.
_CH5_COMMON = (
    Param("topology", "choice", "minilab", "graph: minilab (Fig. 5.2 chain), ros6 (Fig. 5.1), fig22 (Fig. 2.2)",
          choices=("minilab", "ros6", "fig22")),
    Param("x0", "array", None, "follower initial states (default: (3, 2) m for minilab, else (3, 2, 1, -1, -2, -3) m)",
          optional=True),
)  # fmt: skip


def _leader_signal(spec: tuple[str, float]) -> Callable[[float], np.ndarray]:
    kind, amp = spec
    return _const(amp) if kind == "const" else _sine(amp, 2 * math.pi)


@register(
    "thesis-ch5-si",
    "Chapter 5 single-integrator consensus parameter sets (step and sinusoidal leader), hardware topology",
    params=[
        Param(
            "cases",
            "choices",
            ["step", "sine"],
            "leader inputs: step (Fig. 5.5), sine (Figs. 5.6-5.7)",
            choices=("step", "sine"),
        ),
        *_CH5_COMMON,
        Param("leader_x0", "array", [0.0], "leader initial position (1,), m"),
        *_common(_CH5_MODES),
    ],
    figures=figures_si,
    reference="thesis section 5.2.2, Figs. 5.5-5.7",
)
def run_ch5_si(**p: Any) -> dict[str, FixedTimeResult]:
    """Chapter 5.2.2 parameter sets on the Minilab topology (or ``topology="ros6"``).

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show thesis-ch5-si``): ``cases`` (subset of
        ``("step", "sine")``), ``topology``, ``x0`` and the common keys (``modes`` default
        ``("continuous", "sampled", "one-exchange")``).

    Returns
    -------
    dict of str to FixedTimeResult
        ``{"step-continuous", "step-10Hz", "step-10Hz-one-exchange", "sine-continuous", "sine-10Hz",
        "sine-10Hz-one-exchange"}`` (``...-10Hz``: the default exchange rounds; ``...-one-exchange``: ``rounds=1``).
    """
    net, x_default = _network(p["topology"])
    x0 = np.asarray(x_default if p["x0"] is None else p["x0"], dtype=float)
    out: dict[str, FixedTimeResult] = {}
    for case in p["cases"]:
        c = _CH5_SI[case]
        proto = SingleIntegratorProtocol(net, c["alpha"], c["beta"], c["a"], c["eps"], u0_max=c["u0"][1], d_max=0.0)
        meta = {
            "reference": f"thesis 5.2.2 ({case} leader input)",
            "thesis_reported": {"observer_time": c["reported"][0], "settling_bound": c["reported"][1]},
            "topology": p["topology"],
            "assumptions": "no disturbance modelled; follower link of Fig. 5.2 taken undirected",
        }
        out.update(_runs("thesis-ch5-si", case, proto, p, x0, _leader_signal(c["u0"]), None, meta))
    return out


@register(
    "thesis-ch5-di",
    "Chapter 5 double-integrator consensus parameter sets (step and sinusoidal leader), hardware topology",
    params=[
        Param(
            "cases",
            "choices",
            ["step", "sine"],
            "leader inputs: step (Fig. 5.11), sine (Fig. 5.12)",
            choices=("step", "sine"),
        ),
        *_CH5_COMMON,
        *_common(_CH5_MODES),
    ],
    figures=figures_di,
    reference="thesis section 5.3.2, Figs. 5.11-5.12",
)
def run_ch5_di(**p: Any) -> dict[str, FixedTimeResult]:
    """Chapter 5.3.2 parameter sets on the Minilab topology (or ``topology="ros6"``).

    The leader starts at position 0 with the case's velocity (0.2 m/s for the
    step case, 0 for the sine).

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show thesis-ch5-di``): ``cases`` (subset of
        ``("step", "sine")``), ``topology``, ``x0`` and the common keys (``modes`` default
        ``("continuous", "sampled", "one-exchange")``).

    Returns
    -------
    dict of str to FixedTimeResult
        ``{"step-continuous", "step-10Hz", "step-10Hz-one-exchange", "sine-continuous", "sine-10Hz",
        "sine-10Hz-one-exchange"}`` (``...-10Hz``: the default exchange rounds; ``...-one-exchange``: ``rounds=1``).
    """
    net, x_default = _network(p["topology"])
    x0 = np.column_stack([x_default, np.zeros(len(x_default))]) if p["x0"] is None else np.asarray(p["x0"], dtype=float)
    out: dict[str, FixedTimeResult] = {}
    for case in p["cases"]:
        c = _CH5_DI[case]
        g = c["g"]
        proto = DoubleIntegratorProtocol(net, g, g, g, g, c["a"], c["eps"], u0_max=c["u0"][1], d_max=0.0)
        meta = {
            "reference": f"thesis 5.3.2 ({case} leader input)",
            "thesis_reported": {"observer_time": c["reported"][0], "settling_bound": c["reported"][1]},
            "topology": p["topology"],
            "assumptions": "no disturbance modelled; follower link of Fig. 5.2 taken undirected",
        }
        q = {**p, "leader_x0": (0.0, c["v0"])}
        out.update(_runs("thesis-ch5-di", case, proto, q, x0, _leader_signal(c["u0"]), None, meta))
    return out
