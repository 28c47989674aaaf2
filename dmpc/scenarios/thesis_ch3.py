"""Thesis chapter 3 simulations (section 3.4) and a leader-follower variant.

Setup of SPEC section 5: four agents, sampling period ``T = 0.1`` s, the
stand-in graphs G1 (chain), G2 (star rooted at agent 2) and G3 (reverse
chain) switched G1 -> G2 -> G3 -> G1 every step, ``Q = R = I`` (the thesis
gives no weights), unconstrained unless bounds are overridden.

Tolerance convention: a run reaches consensus at the first time after which
the spread ``max_ij ||x_i - x_j||`` stays at or below ``tol``; by default
``tol = tol_frac * spread(0)`` with ``tol_frac = 0.01`` (1% of the initial
spread), measured on the positions only for the double integrator.  Every
result records ``tol``, ``tol_frac``, the rule in words, the measured
components and the weights in its ``meta``.

Every scenario declares its parameters (``dmpc show NAME`` lists them with
types, defaults and meanings): ``steps``, ``Hp`` (int or list), ``Hu``, ``Q``,
``R``, ``T``, ``x0``, ``dwell``, ``solver``, ``tol``, ``tol_frac``,
``u_bounds``, ``du_bounds``, ``progress``; the leader-follower scenario also
``pinning``, ``amplitude`` and ``omega``.  ``Hu`` is capped at each ``Hp`` (the
controller actually used is in ``meta["controller"]``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from .. import graphs, models
from ..controllers.mpc import CondensedMPC
from ..errors import ParameterError
from ..options import TeamOptions
from ..plotting import plot_comparison, plot_run
from ..results import SimulationResult
from ..scheduler import simulate
from .registry import Param, register

__all__ = ["run_compare", "run_di", "run_leader_follower", "run_si"]

SI_X0 = [[50.0], [-35.0], [60.0], [-200.0]]
DI_X0 = [[10.0, 0.0], [0.0, 0.0], [-2.0, 0.0], [6.0, 0.0]]


def _common(steps: int, Hp: int | list[int], Hu: int, x0: list[list[float]]) -> list[Param]:
    """Return the parameters every chapter 3 scenario takes, with this scenario's defaults."""
    return [
        Param("steps", "int", steps, "number of sampling steps"),
        Param("Hp", "ints", Hp, "prediction horizon(s), one run per value"),
        Param("Hu", "int", Hu, "control horizon (capped at each Hp)"),
        Param("Q", "array", None, "state weight: scalar, diagonal (n,) or (n, n); identity when none", optional=True),
        Param("R", "array", None, "weight on du (Delta-u) or u (positional); identity when none", optional=True),
        Param("T", "float", 0.1, "sampling period, s"),
        Param("x0", "array", x0, "initial states (N, n)"),
        Param("dwell", "int", 1, "steps each graph of G1 -> G2 -> G3 stays active"),
        Param("solver", "str", "osqp", "QP backend (solvers.available())"),
        Param("tol", "float", None, "absolute settling tolerance (default: tol_frac of the initial measure)",
              optional=True),
        Param("tol_frac", "float", 0.01, "settling tolerance as a fraction of the initial spread"),
        Param("u_bounds", "array", None, "input box (lower, upper)", optional=True),
        Param("du_bounds", "array", None, "input increment box (lower, upper)", optional=True),
        Param("progress", "bool", None, "progress bar (default: on a terminal)", optional=True),
    ]  # fmt: skip


def _horizons(p: Mapping[str, Any]) -> list[int]:
    hp = p["Hp"]
    values = [int(h) for h in (hp if isinstance(hp, list) else [hp])]
    if any(h < 1 for h in values):
        raise ParameterError(f"Hp must be >= 1, got {hp!r}")
    return values


def _bounds(value: Any) -> Any:
    return None if value is None else tuple(value)


def _weights_meta(value: Any) -> Any:
    return "identity" if value is None else np.asarray(value, dtype=float).tolist()


def _run_one(
    scenario: str,
    label: str,
    model: models.LinearModel,
    p: Mapping[str, Any],
    Hp: int,
    form: str,
    components: list[int] | None,
    thesis: str,
    *,
    leader: Any = None,
    pinning: Any = None,
) -> SimulationResult:
    """Build the controller, compute the tolerance, simulate and annotate the metadata."""
    mpc = CondensedMPC(
        model, Hp=Hp, Hu=min(p["Hu"], Hp), Q=p["Q"], R=p["R"], u_bounds=_bounds(p["u_bounds"]),
        du_bounds=_bounds(p["du_bounds"]), form=form,
    )  # fmt: skip
    x0 = np.asarray(p["x0"], dtype=float)
    if x0.ndim == 1:
        x0 = x0.reshape(-1, model.n)
    topo = graphs.periodic(graphs.thesis_ch3_switching(), dwell=int(p["dwell"]))
    comps = slice(None) if components is None else components
    if leader is None:
        initial = float(np.max(np.linalg.norm(x0[:, None, comps] - x0[None, :, comps], axis=-1)))
        rule = "{frac:g} x initial spread max_ij ||x_i(0) - x_j(0)||"
    else:
        lead0 = np.asarray(leader(0.0) if callable(leader) else leader, dtype=float)
        initial = float(np.max(np.linalg.norm(x0[:, comps] - lead0[comps], axis=-1)))
        rule = "{frac:g} x initial tracking error max_i ||x_i(0) - x_0(0)||"
    tol = float(p["tol"]) if p["tol"] is not None else float(p["tol_frac"]) * max(initial, 1e-12)
    res = simulate(
        mpc, topo, x0, p["steps"], TeamOptions(solver=p["solver"], leader=leader, pinning=pinning, tol=tol),
        progress=p["progress"], label=label,
    )  # fmt: skip
    on = "all state components" if components is None else "state component(s) " + ", ".join(map(str, components))
    rule = "given" if p["tol"] is not None else rule.format(frac=float(p["tol_frac"]))
    res.meta.update(
        {
            "scenario": scenario,
            "Q": _weights_meta(p["Q"]),
            "R": _weights_meta(p["R"]),
            "tol_frac": None if p["tol"] is not None else float(p["tol_frac"]),
            "tolerance_rule": f"{rule}, on {on}",
            "consensus_components": components,
            "thesis_consensus_time": thesis,
            "summary_extra": {"thesis": thesis} if thesis else {},
        }
    )
    return res


# ---------------------------------------------------------------------------- single integrator, Fig. 3.2
_SI_THESIS = {3: "about 10 s", 9: "about 6 s"}


def figures_si(results: Mapping[str, SimulationResult]) -> dict[str, Any]:
    """Thesis Fig. 3.2: state and input for each ``Hp`` side by side.

    Parameters
    ----------
    results : mapping of str to SimulationResult
        The output of :func:`run_si`.

    Returns
    -------
    dict of str to Figure
        ``{"fig3_2": ...}``.
    """
    return {"fig3_2": plot_comparison(results, title="Single integrator, Hu = 2 (thesis Fig. 3.2)")}


@register(
    "thesis-ch3-si",
    "Single-integrator DMPC consensus, Hu=2, Hp sweep 3/6/9 on switching G1-G3",
    params=_common(200, [3, 6, 9], 2, SI_X0),
    figures=figures_si,
    reference="thesis section 3.4.1, Fig. 3.2",
)
def run_si(**p: Any) -> dict[str, SimulationResult]:
    """Single integrator (3.22), ``x0 = (50, -35, 60, -200)``, ``Hu = 2``, ``Hp`` in (3, 6, 9).

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show thesis-ch3-si``); defaults ``steps=200``,
        ``Hp=[3, 6, 9]``, ``Hu=2``.

    Returns
    -------
    dict of str to SimulationResult
        ``{"Hp=3": ..., "Hp=6": ..., "Hp=9": ...}``; each ``x`` is (steps+1, 4, 1).
    """
    model = models.single_integrator(T=float(p["T"]))
    return {
        f"Hp={hp}": _run_one("thesis-ch3-si", f"Hp={hp}", model, p, hp, "incremental", None, _SI_THESIS.get(hp, ""))
        for hp in _horizons(p)
    }


# ---------------------------------------------------------------------------- Delta-u vs positional, Figs. 3.3-3.4
def figures_compare(results: Mapping[str, SimulationResult]) -> dict[str, Any]:
    """Thesis Figs. 3.3 (Delta-u) and 3.4 (positional), separately and side by side.

    Parameters
    ----------
    results : mapping of str to SimulationResult
        The output of :func:`run_compare`.

    Returns
    -------
    dict of str to Figure
        ``fig3_3``, ``fig3_4`` (one run each, when present) and ``fig3_3_vs_3_4`` (with a
        row of the inputs over the first 3 s, where the switching can be read step by step).
    """
    out: dict[str, Any] = {}
    for key, fig, number in (("delta-u", "fig3_3", "3.3"), ("positional", "fig3_4", "3.4")):
        if key in results:
            out[fig] = plot_run(results[key], title=f"{key} DMPC (thesis Fig. {number})")
    # The positional scheme's inputs switch with the graph every step: the zoomed row shows them step by step.
    out["fig3_3_vs_3_4"] = plot_comparison(
        results, title="Delta-u vs positional DMPC (thesis Figs. 3.3-3.4)", zoom=3.0, sharey=False
    )
    return out


@register(
    "thesis-ch3-compare",
    "Delta-u DMPC vs the positional scheme, single integrator, Hp=10, Hu=6",
    params=_common(400, 10, 6, SI_X0),
    figures=figures_compare,
    reference="thesis section 3.4.1 (comparison), Figs. 3.3-3.4",
)
def run_compare(**p: Any) -> dict[str, SimulationResult]:
    """Incremental (Delta-u) against positional DMPC on the single integrator.

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show thesis-ch3-compare``); defaults
        ``steps=400``, ``Hp=10``, ``Hu=6``.  ``Hp`` must be a single value here.

    Returns
    -------
    dict of str to SimulationResult
        ``{"delta-u": ..., "positional": ...}``.
    """
    horizons = _horizons(p)
    if len(horizons) != 1:
        raise ParameterError(f"thesis-ch3-compare takes one Hp, got {p['Hp']}")
    model = models.single_integrator(T=float(p["T"]))
    hp = horizons[0]
    return {
        "delta-u": _run_one("thesis-ch3-compare", "delta-u", model, p, hp, "incremental", None, "< 10 s"),
        "positional": _run_one("thesis-ch3-compare", "positional", model, p, hp, "positional", None, "> 30 s"),
    }


# ---------------------------------------------------------------------------- double integrator, Figs. 3.5-3.6
_DI_THESIS = {3: "40 s (velocity 40 s)", 6: "25 s (velocity 25 s)", 9: "15 s (velocity 20 s)"}


def figures_di(results: Mapping[str, SimulationResult]) -> dict[str, Any]:
    """Thesis Fig. 3.5 (positions and velocities per ``Hp``) and Fig. 3.6 (inputs).

    Parameters
    ----------
    results : mapping of str to SimulationResult
        The output of :func:`run_di`.

    Returns
    -------
    dict of str to Figure
        ``{"fig3_5": ..., "fig3_6": ...}``.
    """
    return {
        "fig3_5": plot_comparison(results, show_input=False, title="Double integrator, Hu = 2 (thesis Fig. 3.5)"),
        "fig3_6": plot_comparison(results, show_states=False, title="Double integrator inputs (thesis Fig. 3.6)"),
    }


@register(
    "thesis-ch3-di",
    "Double-integrator DMPC consensus, Hu=2, Hp sweep 3/6/9 (position tolerance)",
    params=_common(600, [3, 6, 9], 2, DI_X0),
    figures=figures_di,
    reference="thesis section 3.4.2, Figs. 3.5-3.6",
)
def run_di(**p: Any) -> dict[str, SimulationResult]:
    """Double integrator (3.26), positions (10, 0, -2, 6), velocities 0, ``Hu = 2``.

    Consensus is measured on the positions (component 0).

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show thesis-ch3-di``); defaults ``steps=600``,
        ``Hp=[3, 6, 9]``, ``Hu=2``.

    Returns
    -------
    dict of str to SimulationResult
        ``{"Hp=3": ..., ...}``; each ``x`` is (steps+1, 4, 2) = (position, velocity).
    """
    # The thesis's reference (3.14) averages the whole state (positions and velocities).
    model = models.double_integrator(T=float(p["T"]), output="state")
    return {
        f"Hp={hp}": _run_one("thesis-ch3-di", f"Hp={hp}", model, p, hp, "incremental", [0], _DI_THESIS.get(hp, ""))
        for hp in _horizons(p)
    }


# ---------------------------------------------------------------------------- leader-follower (thesis future work)
def _sine_leader(amplitude: float, omega: float, offset: float = 2.0) -> Callable[[float], np.ndarray]:
    """Return ``t -> (offset + a sin(w t), a w cos(w t))``, an exact double-integrator trajectory."""

    def leader(t: float) -> np.ndarray:
        return np.array([offset + amplitude * np.sin(omega * t), amplitude * omega * np.cos(omega * t)])

    return leader


def figures_leader(results: Mapping[str, SimulationResult]) -> dict[str, Any]:
    """Positions, velocities and inputs of the leader-follower runs, side by side.

    Parameters
    ----------
    results : mapping of str to SimulationResult
        The output of :func:`run_leader_follower`.

    Returns
    -------
    dict of str to Figure
        ``{"leader_follower": ...}``.
    """
    return {"leader_follower": plot_comparison(results, title="Leader-follower DMPC, double integrator")}


@register(
    "leader-follower-di",
    "Leader-follower DMPC, double integrator: static and sinusoidal external leader, pinning b_i",
    params=[
        *(q for q in _common(600, 9, 2, DI_X0) if q.name != "tol_frac"),
        Param("tol_frac", "float", 0.05, "settling tolerance as a fraction of the initial tracking error"),
        Param("pinning", "array", [1.0, 0.0, 0.0, 0.0], "leader pinning b_i (N,)"),
        Param("amplitude", "float", 2.0, "amplitude of the sinusoidal leader, m"),
        Param("omega", "float", 0.1, "angular frequency of the sinusoidal leader, rad/s"),
    ],
    figures=figures_leader,
    reference="thesis chapter 3 perspective (leader-follower DMPC left as future work)",
)
def run_leader_follower(**p: Any) -> dict[str, SimulationResult]:
    """Followers of the chapter 3 double-integrator setup tracking an external leader.

    The leader's state enters the reference of pinned followers with weight
    ``b_i``; with a trajectory leader, pinned followers receive its next
    ``Hp`` states.  Runs: a static leader at (3, 0) pinned to agent 1 only
    (``"static"``), the sinusoid ``2 + a sin(w t)`` pinned to agent 1 only
    (``"sine"``) and to every agent (``"sine-all-pinned"``).  Consensus is
    measured on the position tracking error ``max_i |p_i - p_0|`` with
    ``tol = 5%`` of its initial value.

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show leader-follower-di``); defaults
        ``steps=600``, ``Hp=9``, ``Hu=2``, ``tol_frac=0.05``, ``pinning=(1, 0, 0, 0)``,
        ``amplitude=2``, ``omega=0.1``.

    Returns
    -------
    dict of str to SimulationResult
        ``{"static": ..., "sine": ..., "sine-all-pinned": ...}``; ``leader`` is (steps+1, 2).
    """
    horizons = _horizons(p)
    if len(horizons) != 1:
        raise ParameterError(f"leader-follower-di takes one Hp, got {p['Hp']}")
    model = models.double_integrator(T=float(p["T"]), output="state")
    hp = horizons[0]
    b = np.asarray(p["pinning"], dtype=float)
    sine = _sine_leader(float(p["amplitude"]), float(p["omega"]))
    cases = {
        "static": (np.array([3.0, 0.0]), b),
        "sine": (sine, b),
        "sine-all-pinned": (sine, np.ones_like(b)),
    }
    out = {}
    for label, (leader, pins) in cases.items():
        res = _run_one("leader-follower-di", label, model, p, hp, "incremental", [0], "", leader=leader, pinning=pins)
        err = res.tracking_error([0])
        tail = max(1, round(10.0 / res.T))
        res.meta["leader_description"] = (
            "static (3, 0)" if label == "static" else f"2 + {p['amplitude']} sin({p['omega']} t)"
        )
        res.meta["final_tracking_error"] = float(err[-tail:].max())
        res.meta["summary_extra"] = {"final_tracking_error": res.meta["final_tracking_error"]}
        res.meta["summary_definitions"] = {
            "final_tracking_error": "largest position tracking error max_i |p_i - p_0| over the last 10 s, m"
        }
        out[label] = res
    return out
