"""Scenarios for the CasADi NMPC of unicycles (SPEC section 7).

* ``nmpc-unicycle-formation`` -- four Minilab-type robots (10 Hz, ``|v| <= 0.8 m/s``)
  reach a leader-follower formation behind a virtual leader driving straight at
  0.3 m/s; their paths to their slots cross, so the avoidance constraints are
  exercised.  Variants ``avoidance`` and ``no-avoidance`` (same run without the
  constraints: the robots collide).
* ``nmpc-vs-fixedtime-unicycle`` -- one robot tracks the line-plus-circle
  reference of thesis 5.4.1 from ``(-2, -2, 0)``, with the NMPC and (when
  :mod:`dmpc.fixedtime` is importable) the fixed-time tracker of the thesis at
  10 Hz with the same speed cap; settling time, peak ``|v|``, ``|omega|``,
  input energy and the minimum distance to the reference.  Variant
  ``nmpc-team``: four NMPC robots follow the same reference in formation with
  avoidance (minimum inter-robot distance).

CasADi is imported only when a scenario runs (``pip install 'dmpc[nmpc]'``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..metrics import settling_time
from .references import LINE_CIRCLE_PARAMS, line_circle_pose
from .registry import Param, register

__all__ = ["LINE_CIRCLE_PARAMS", "formation_graph", "line_circle_pose", "run_compare", "run_formation"]


def _nmpc_params(**defaults: Any) -> list[Param]:
    """Return the NMPC settings every unicycle scenario exposes."""
    return [
        Param("T", "float", 0.1, "sampling period, s (Minilab: 10 Hz)"),
        Param("Hp", "int", defaults.get("Hp", 20), "prediction horizon, steps"),
        Param("v_max", "float", 0.8, "speed bound |v|, m/s (Minilab safety cap)"),
        Param("omega_max", "float", 2.0, "turn-rate bound |omega|, rad/s"),
        Param("dv_max", "float", 0.1, "speed change per step, m/s (0.1 = 1 m/s^2)"),
        Param("domega_max", "float", defaults.get("domega_max", 0.4), "turn-rate change per step, rad/s"),
        Param("shooting", "choice", "multiple", "NLP transcription", choices=("multiple", "single")),
        Param("consistency", "float", 5.0, "weight of the deviation from the broadcast path, 1/m^2"),
        Param("tol", "float", 0.05, "settling tolerance on the position error, m"),
        Param("progress", "bool", None, "progress bar (default: on a terminal)", optional=True),
    ]


def _controller(p: Mapping[str, Any], radius: float | None, max_neighbors: int = 3, consistency: float = 0.0) -> Any:
    from ..controllers.nmpc import UnicycleNMPC

    return UnicycleNMPC(
        T=p["T"], Hp=p["Hp"], v_bounds=p["v_max"], omega_bounds=p["omega_max"], dv_bounds=p["dv_max"],
        domega_bounds=p["domega_max"], shooting=p["shooting"], collision_radius=radius, max_neighbors=max_neighbors,
        consistency=consistency,
    )  # fmt: skip


# ----------------------------------------------------------------------------- formation
#: Initial poses (x, y, theta) of the formation scenario: robots 1 and 2 must swap sides,
#: robot 4 must overtake robot 3.
FORMATION_X0 = ((-1.5, -1.2, 0.3), (-1.5, 1.2, -0.3), (-2.2, 0.0, 0.0), (-3.2, 0.05, 0.0))
#: Formation offsets (world frame, m) from the leader.
FORMATION_OFFSETS = ((0.0, 0.8), (0.0, -0.8), (-0.8, 0.0), (0.8, 0.0))


def formation_graph() -> tuple[np.ndarray, np.ndarray]:
    """Return the communication graph ``a[i, j]`` (i hears j) and the pinning of the formation scenario.

    Robots 1 and 2 hear the leader and each other; robots 3 and 4 hear robots 1 and 2.
    """
    a = np.zeros((4, 4))
    a[0, 1] = a[1, 0] = 1.0
    a[2, [0, 1]] = 1.0
    a[3, [0, 1]] = 1.0
    return a, np.array([1.0, 1.0, 0.0, 0.0])


def figures_formation(results: Mapping[str, Any]) -> dict[str, Any]:
    """Paths of every variant, the minimum distance over time, and the inputs of the first variant."""
    from matplotlib.figure import Figure

    from ..figures import TIME_LABEL, legend, mark_level, plane

    figs: dict[str, Any] = {}
    fig = Figure(figsize=(6 * len(results), 4.8), constrained_layout=True)
    axes = np.atleast_1d(fig.subplots(1, len(results)))
    for ax, (label, r) in zip(axes, results.items(), strict=True):
        radius = r.collision_radius if hasattr(r, "collision_radius") else None
        plane(ax, [r.y[:, i] for i in range(r.N)], [f"robot {i + 1}" for i in range(r.N)],
              leader=None if r.leader is None else r.leader[:, :2], headings=[r.x[:, i, 2] for i in range(r.N)],
              safety=float(radius) if radius else None)  # fmt: skip
        ax.set_title(f"{label}: min distance {np.min(r.min_distance()):.2f} m", fontsize="medium")
    figs["nmpc_formation_paths"] = fig
    fig = Figure(figsize=(8, 3.5), constrained_layout=True)
    ax = fig.subplots()
    d_min = None
    for label, r in results.items():
        ax.plot(r.t, r.min_distance(), lw=1.2, label=label)
        d_min = d_min or r.meta.get("d_min")
    mark_level(ax, d_min, f"minimum distance d_min = {d_min:g} m" if d_min else "", color="tab:red", ls="--")
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel("min distance between robots (m)")
    ax.grid(True, alpha=0.3)
    legend(ax)
    figs["nmpc_formation_distance"] = fig
    first = next(iter(results.values()))
    figs["nmpc_formation_inputs"] = first.plot()
    return figs


@register(
    "nmpc-unicycle-formation",
    "NMPC (CasADi/IPOPT): 4 Minilab unicycles reach a leader-follower formation on crossing paths, avoidance on/off",
    params=[
        Param("steps", "int", 250, "number of sampling steps"),
        *_nmpc_params(),
        Param("d_min", "float", 0.5, "minimum distance between robot centres (avoidance variant), m"),
        Param("v_leader", "float", 0.3, "speed of the virtual leader, m/s"),
        Param("x0", "array", FORMATION_X0, "initial poses (4, 3): x, y in m, theta in rad"),
        Param("offsets", "array", FORMATION_OFFSETS, "formation offsets from the leader (4, 2), m"),
        Param(
            "variants", "choices", ["avoidance", "no-avoidance"], "which runs", choices=("avoidance", "no-avoidance")
        ),
    ],
    figures=figures_formation,
    reference="SPEC section 7 (thesis perspective: DMPC of unicycles, collision avoidance)",
)
def run_formation(**p: Any) -> dict[str, Any]:
    """Four robots reach a leader-follower formation behind a leader driving straight.

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show nmpc-unicycle-formation``):
        ``steps`` (250), ``T`` (0.1 s), ``Hp`` (20), ``d_min`` (0.5 m),
        ``v_max`` (0.8 m/s), ``omega_max`` (2.0 rad/s), ``dv_max`` (0.1 m/s per
        step, i.e. 1 m/s^2), ``domega_max`` (0.4 rad/s per step), ``consistency``
        (5 m^-2, weight of the deviation from the broadcast path), ``v_leader`` (0.3 m/s),
        ``shooting`` ("multiple"), ``tol`` (0.05 m, formation settling),
        ``x0`` ((4, 3) poses), ``offsets`` ((4, 2)), ``progress`` (bar, default:
        on a terminal), ``variants`` (subset of
        ``avoidance``, ``no-avoidance``; default both).

    Returns
    -------
    dict of str to UnicycleResult
        One result per variant; ``meta`` records every parameter and ``d_min``.
    """
    from ..options import TeamOptions
    from ..scheduler import simulate

    adj, pin = formation_graph()
    v_leader = float(p["v_leader"])

    def leader(t: float) -> np.ndarray:
        return np.array([v_leader * t, 0.0, 0.0])

    out: dict[str, Any] = {}
    for variant in p["variants"]:
        radius = float(p["d_min"]) if variant == "avoidance" else None
        res = simulate(
            _controller(p, radius, consistency=float(p["consistency"])), adj, np.asarray(p["x0"], dtype=float),
            int(p["steps"]),
            TeamOptions(leader=leader, pinning=pin, offsets=np.asarray(p["offsets"], dtype=float), tol=float(p["tol"])),
            progress=p["progress"], label=f"nmpc formation, {variant}",
        )  # fmt: skip
        res.meta.update(
            scenario="nmpc-unicycle-formation", variant=variant, d_min=float(p["d_min"]), v_leader=v_leader,
            leader_description=f"(v_leader t, 0, 0), v_leader = {v_leader} m/s",
            collided=bool(np.min(res.min_distance()) < float(p["d_min"])),
            settling_time_measured=res.settling_time(float(p["tol"])),
        )  # fmt: skip
        out[variant] = res
    return out


# ----------------------------------------------------------------------------- comparison
def _metrics(t: np.ndarray, err: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float, tol: float) -> dict[str, float]:
    """Return the common comparison measures (inputs held over ``dt``: energy ``sum (v^2 + omega^2) dt``)."""
    return {
        "tol_m": tol,
        "position_settling_time_s": settling_time(t, err, tol),
        "final_position_error_m": float(err[-1]),
        "peak_abs_v": float(np.nanmax(np.abs(v))),
        "peak_abs_omega": float(np.nanmax(np.abs(w))),
        "input_energy": float(np.nansum(v**2 + w**2) * dt),
        "min_distance_to_reference_m": float(np.min(err)),
    }


#: Formation offsets (world frame, m) of the team variant of the comparison.
TEAM_OFFSETS = ((0.0, 1.0), (0.0, -1.0), (-1.0, 0.0), (1.0, 0.0))
#: Initial poses of the team variant: each robot starts in the mirrored slot around (-2, -2).
TEAM_X0 = ((-2.0, -3.0, 0.0), (-2.0, -1.0, 0.0), (-1.0, -2.0, 0.0), (-3.0, -2.0, 0.0))


def _bound(res: Any, c: int) -> float | None:
    """Upper bound of input ``c`` of the run's (first) controller, from ``meta["controller"]``."""
    ctrl = res.meta.get("controller", {})
    ctrl = ctrl[0] if isinstance(ctrl, list) else ctrl
    box = ctrl.get("u_bounds") if isinstance(ctrl, dict) else None
    return None if box is None else float(np.asarray(box[1], dtype=float)[c])


def figures_compare(results: Mapping[str, Any]) -> dict[str, Any]:
    """x-y paths, position error and inputs of the NMPC and the fixed-time tracker."""
    from matplotlib.figure import Figure

    from ..figures import TIME_LABEL, axis_label, draw_steps, legend, mark_level, plane

    figs: dict[str, Any] = {}
    if "nmpc-team" in results:
        figs["nmpc_team_line_circle"] = results["nmpc-team"].plot()
    if "nmpc" not in results:
        return figs
    nm = results["nmpc"]
    ft = {k: r for k, r in results.items() if k.startswith("fixed-time")}
    fig = Figure(figsize=(12, 6), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, width_ratios=[1.1, 1])
    ax = fig.add_subplot(grid[:, 0])
    paths = [nm.x[:, 0, :2]] + [r.extras["pose"][:, 0, :2] for r in ft.values()]
    headings = [nm.x[:, 0, 2]] + [r.extras["pose"][:, 0, 2] for r in ft.values()]
    plane(ax, paths, ["NMPC", *ft], leader=nm.leader[:, :2], headings=headings,
          focus=np.concatenate([nm.leader[:, :2], paths[0][:1]]))  # fmt: skip
    a_err, a_v, a_w = (fig.add_subplot(grid[r, 1]) for r in range(3))
    a_err.plot(nm.t, nm.tracking_error(), label="NMPC")
    draw_steps(a_v, nm.t, nm.u[:, 0, 0], label="NMPC")
    # the NMPC's turn rate is an input held over the step; the fixed-time tracker's is a state (sampled)
    draw_steps(a_w, nm.t, nm.u[:, 0, 1], label="NMPC")
    for label, r in ft.items():
        a_err.plot(r.t, r.extras["position_error"], label=label)
        draw_steps(a_v, r.t, r.extras["v"][:, 0], lw=1, label=label)
        a_w.plot(r.t, r.extras["omega"][:, 0], lw=1, label=label)
    v_max = _bound(nm, 0)
    if v_max is not None:
        for sign in (1, -1):
            mark_level(a_v, sign * v_max, f"speed bound |v| <= {v_max:g} m/s")
    mark_level(a_err, nm.meta.get("tol"), f"tolerance {nm.meta.get('tol', 0):g} m", color="0.4")
    a_err.set_ylabel(axis_label("position error", "m"))
    a_v.set_ylabel(axis_label("speed $v$", "m/s"))
    a_w.set_ylabel(axis_label("turn rate $\\omega$", "rad/s"))
    a_w.set_xlabel(TIME_LABEL)
    for a in (a_err, a_v, a_w):
        a.grid(True, alpha=0.3)
    legend(a_err, fontsize=8)
    legend(a_v, fontsize=7)
    fig.suptitle("line-plus-circle tracking at 10 Hz, |v| <= 0.8 m/s")
    figs["nmpc_vs_fixedtime"] = fig
    return figs


@register(
    "nmpc-vs-fixedtime-unicycle",
    "NMPC vs fixed-time tracker: one Minilab on the line-plus-circle path of thesis 5.4.1 at 10 Hz",
    params=[
        Param("t_final", "float", 20.0, "duration, s"),
        *_nmpc_params(),
        *LINE_CIRCLE_PARAMS,
        Param("d_min", "float", 0.5, "minimum distance between robots of the team variant, m"),
        Param(
            "variants",
            "choices",
            ["nmpc", "fixed-time", "nmpc-team"],
            "which runs",
            choices=("nmpc", "fixed-time", "nmpc-team"),
        ),
    ],
    figures=figures_compare,
    reference="thesis section 5.4.1 (Figs. 5.13-5.15) with the NMPC of SPEC section 7",
)
def run_compare(**p: Any) -> dict[str, Any]:
    """Track the line-plus-circle reference with the NMPC and the fixed-time tracker.

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show nmpc-vs-fixedtime-unicycle``):
        ``t_final`` (20 s), ``T`` (0.1 s), ``Hp`` (20), ``v_max`` (0.8 m/s),
        ``omega_max`` (2.0 rad/s), ``dv_max`` (0.1 m/s per step), ``domega_max``
        (0.4 rad/s per step), ``pose0`` ((-2, -2, 0)), ``v_ref`` (0.3 m/s),
        ``radius`` (1 m), ``t_line`` (6 s), ``shooting`` ("multiple"),
        ``tol`` (0.05 m, position settling), ``d_min`` (0.5 m) and ``consistency``
        (5 m^-2) of the team variant, ``progress``, ``variants`` (subset of
        ``nmpc``, ``fixed-time``, ``nmpc-team``; default all).

    Returns
    -------
    dict
        ``"nmpc"``: UnicycleResult; ``"fixed-time-10Hz-saturated"``: the
        FixedTimeResult of the thesis tracker (absent when :mod:`dmpc.fixedtime`
        cannot be imported); ``"nmpc-team"``: four robots following the same
        reference in the offsets :data:`TEAM_OFFSETS` with avoidance, from the
        poses :data:`TEAM_X0` (every robot starts in another robot's slot).
        Every result's ``meta["comparison"]`` holds the common measures of all
        controllers (``min_inter_robot_distance_m`` for the team).
    """
    from ..options import TeamOptions
    from ..scheduler import simulate

    t_final, T, tol = float(p["t_final"]), float(p["T"]), float(p["tol"])
    steps = round(t_final / T)
    ref = line_circle_pose(t_final, p["v_ref"], p["radius"], p["t_line"])
    out: dict[str, Any] = {}
    table: dict[str, dict[str, float]] = {}
    if "nmpc" in p["variants"]:
        res = simulate(
            _controller(p, None, 1), np.zeros((1, 1)), np.asarray(p["pose0"], dtype=float)[None, :], steps,
            TeamOptions(leader=ref, pinning=[1.0], tol=tol), label="nmpc line-plus-circle", progress=p["progress"],
        )  # fmt: skip
        err = res.tracking_error()
        table["nmpc"] = _metrics(res.t, err, res.u[:, 0, 0], res.u[:, 0, 1], T, tol)
        table["nmpc"]["median_solve_ms"] = float(np.median(res.solve_time) * 1e3)
        res.meta.update(
            scenario="nmpc-vs-fixedtime-unicycle", reference={k: p[k] for k in ("v_ref", "radius", "t_line")}
        )
        out["nmpc"] = res
    if "fixed-time" in p["variants"]:
        try:
            from .fixedtime_unicycle import run_ch5
        except ImportError as exc:  # the comparator is optional
            for r in out.values():
                r.meta["fixedtime_unavailable"] = str(exc)
        else:
            ft = run_ch5(
                t_final=t_final, sample_period=T, v_max=p["v_max"], pose0=list(p["pose0"]), v_ref=p["v_ref"],
                radius=p["radius"], t_line=p["t_line"], tol=tol, variants=["10Hz-saturated"],
            )["10Hz-saturated"]  # fmt: skip
            err = ft.extras["position_error"]
            # Recorded at the 10 Hz samples like the NMPC: v held from each sample on, omega (a state) at the
            # samples, so the energy uses the same rectangle rule as the NMPC's.
            v, w = ft.extras["v"][:, 0], ft.extras["omega"][:-1, 0]
            table["fixed-time-10Hz-saturated"] = _metrics(ft.t, err, v, w, ft.T, tol)
            ref_poses = np.array([ref(t) for t in ft.t])
            ft.meta["reference_mismatch_m"] = float(
                np.max(np.linalg.norm(ref_poses[:, :2] - ft.extras["leader_pose"][:, :2], axis=1))
            )
            out["fixed-time-10Hz-saturated"] = ft
    if "nmpc-team" in p["variants"]:
        adj, pin = formation_graph()
        res = simulate(
            _controller(p, float(p["d_min"]), consistency=float(p["consistency"])), adj, np.asarray(TEAM_X0), steps,
            TeamOptions(leader=ref, pinning=pin, offsets=np.asarray(TEAM_OFFSETS), tol=tol),
            label="nmpc team line-plus-circle", progress=p["progress"],
        )  # fmt: skip
        row = _metrics(res.t, res.tracking_error(), res.u[:, :, 0], res.u[:, :, 1], T, tol)
        row["min_inter_robot_distance_m"] = float(np.min(res.min_distance()))
        row["median_solve_ms"] = float(np.median(res.solve_time) * 1e3)
        table["nmpc-team"] = row
        res.meta.update(scenario="nmpc-vs-fixedtime-unicycle", d_min=float(p["d_min"]))
        out["nmpc-team"] = res
    for r in out.values():
        r.meta["comparison"] = table
    return out
