"""``unicycle-swap``: six Minilab unicycles swap places across a circle (collision-avoidance stress test).

Six robots start evenly spaced on a circle of radius 2 m, facing its centre,
and each must reach the diametrically opposite point: every straight path
crosses the centre at the same time.  Each robot is pinned to a static
virtual leader at the origin (given in the output space, positions only, so
no heading is imposed) with its goal as formation offset, and hears no
teammate for its objective; for avoidance every robot hears every other
(``collision_graph="all"``).  Variants, all through :func:`dmpc.simulate`:

- ``avoidance``: NMPC with the soft avoidance constraints, ideal links;
- ``avoidance-lossy``: the same over a lossy, delayed channel (the
  predictions a robot avoids are then older than one step);
- ``no-avoidance``: the NMPC without the constraints (the robots collide);
- ``avoidance-no-rule`` (not run by default): avoidance without the
  right-hand rule: the symmetric swap stops in a deadlock, every robot's
  straight path blocked by the ring of the others around the centre.

The avoiding variants use the NMPC's right-hand traffic rule
(``keep_right``: while a robot is close ahead, the reference is shifted to the
right of the heading), which breaks the symmetry of the encounter.

A collision is a distance between two robot centres below ``d_safe``.
CasADi is imported only when the scenario runs (``pip install 'dmpc[nmpc]'``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .registry import Param, register

__all__ = ["figures_swap", "run_swap", "swap_start"]

VARIANTS = ("avoidance", "avoidance-lossy", "no-avoidance", "avoidance-no-rule")
DEFAULT_VARIANTS = VARIANTS[:3]


#: Parameters of every swap scenario (``unicycle-swap``, ``physics-swap``): the team and its NMPC.
SWAP_PARAMS = (
    Param("steps", "int", 150, "number of sampling steps"),
    Param("T", "float", 0.1, "sampling period, s"),
    Param("Hp", "int", 15, "prediction horizon, steps"),
    Param("d_safe", "float", 0.6, "minimum distance between robot centres, m (Minilab diagonal 0.55 m)"),
    Param("radius", "float", 2.0, "radius of the start circle, m"),
    Param("v_max", "float", 0.5, "speed bound, m/s"),
    Param("omega_max", "float", 2.0, "turn-rate bound, rad/s"),
    Param("dv_max", "float", 0.1, "speed change per step, m/s"),
    Param("domega_max", "float", 0.5, "turn-rate change per step, rad/s"),
    Param("keep_right", "float", 2.0, "right-hand rule: lateral shift of the reference, m (0: off)"),
    Param("keep_right_range", "float", 1.5, "distance of a robot ahead that triggers the rule, m"),
)


def swap_controller(p: Mapping[str, Any], N: int, avoid: bool, keep_right: bool = True) -> Any:
    """Return the swap's :class:`~dmpc.UnicycleNMPC` from the declared parameters ``p`` (:data:`SWAP_PARAMS`).

    Parameters
    ----------
    p : mapping
        The scenario's parameters.
    N : int
        Robots of the team (each avoids the ``N - 1`` others).
    avoid : bool
        Collision avoidance at ``d_safe`` on; off, the robots ignore each other.
    keep_right : bool
        Apply the right-hand rule (only with ``avoid``).
    """
    from ..controllers.nmpc import UnicycleNMPC

    return UnicycleNMPC(
        T=p["T"], Hp=p["Hp"], v_bounds=p["v_max"], omega_bounds=p["omega_max"], dv_bounds=p["dv_max"],
        domega_bounds=p["domega_max"], collision_radius=float(p["d_safe"]) if avoid else None,
        max_neighbors=N - 1, keep_right=float(p["keep_right"]) if avoid and keep_right else 0.0,
        keep_right_range=float(p["keep_right_range"]),
    )  # fmt: skip


def close_pairs(positions: np.ndarray, d_safe: float) -> list[tuple[int, int]]:
    """Return the pairs ``(i, j)``, ``i < j``, closer than ``d_safe`` at some sample.

    Parameters
    ----------
    positions : numpy.ndarray, shape (K, N, 2)
        Positions of the robots, m.
    d_safe : float
        Safety distance, m.
    """
    N = positions.shape[1]
    d = np.linalg.norm(positions[:, :, None, :] - positions[:, None, :, :], axis=3)
    return [(i, j) for i in range(N) for j in range(i + 1, N) if d[:, i, j].min() < d_safe]


def swap_start(N: int = 6, radius: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Return the start poses (N, 3) on the circle, facing the centre, and the goals (N, 2), the opposite points."""
    angles = 2 * np.pi * np.arange(N) / N
    start = np.column_stack([radius * np.cos(angles), radius * np.sin(angles), angles + np.pi])
    return start, -start[:, :2]


def figures_swap(results: Mapping[str, Any]) -> dict[str, Any]:
    """Paths in the plane (start circles, end triangles, safety circles at the closest approach) and distances."""
    from matplotlib.figure import Figure

    from ..figures import TIME_LABEL, legend, mark_level, plane

    figs: dict[str, Any] = {}
    fig = Figure(figsize=(5.2 * len(results), 5.4), constrained_layout=True)
    axes = np.atleast_1d(fig.subplots(1, len(results)))
    for ax, (label, r) in zip(axes, results.items(), strict=True):
        # safety discs (radius d_safe / 2 around each centre) at the closest approach: they touch at d_safe
        plane(ax, [r.y[:, i] for i in range(r.N)], [f"robot {i + 1}" for i in range(r.N)],
              headings=[r.x[:, i, 2] for i in range(r.N)], safety=float(r.meta["d_safe"]))  # fmt: skip
        k = int(np.argmin(r.min_distance()))
        ax.set_title(f"{label}: min distance {r.min_distance()[k]:.2f} m at t = {r.t[k]:.1f} s", fontsize="medium")
    figs["unicycle_swap_paths"] = fig
    fig = Figure(figsize=(8, 3.8), constrained_layout=True)
    ax = fig.subplots()
    d_safe = None
    for label, r in results.items():
        ax.plot(r.t, r.min_distance(), lw=1.3, label=f"{label}: min over pairs")
        d_safe = d_safe or float(r.meta["d_safe"])
    mark_level(ax, d_safe, f"safety distance d_safe = {d_safe:g} m", color="tab:red", ls="--")
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel("smallest distance between robots (m)")
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    legend(ax, fontsize=8)
    figs["unicycle_swap_distances"] = fig
    return figs


@register(
    "unicycle-swap",
    "NMPC swap of 6 Minilab unicycles across a 2 m circle: avoidance, avoidance over a lossy channel, no avoidance",
    params=[
        *SWAP_PARAMS,
        Param("loss", "float", 0.2, "loss probability of the lossy variant"),
        Param("delay", "int", 1, "delay of the lossy variant, steps"),
        Param("seed", "int", 0, "seed of the channel"),
        Param(
            "collision_avoidance",
            "bool",
            None,
            "only the avoiding (true) or the non-avoiding (false) variants",
            optional=True,
        ),
        Param("variants", "choices", list(DEFAULT_VARIANTS), "which runs", choices=VARIANTS),
        Param("progress", "bool", None, "progress bar (default: on a terminal)", optional=True),
    ],
    figures=figures_swap,
    reference="SPEC section 7 (the thesis reports collisions on hardware and names avoidance as future work)",
)
def run_swap(**p: Any) -> dict[str, Any]:
    """Run the swap (see the module docstring).

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show unicycle-swap`` lists their types,
        defaults and meanings); ``collision_avoidance=True`` keeps the avoiding
        variants, ``False`` only ``no-avoidance``.

    Returns
    -------
    dict of str to UnicycleResult
        One result per variant: ``x`` (steps+1, 6, 3) poses, ``u`` (steps, 6, 2)
        inputs ``(v, omega)``; ``meta["d_safe"]``, ``meta["collisions"]`` (pairs
        closer than ``d_safe`` at some sample) and ``meta["final_goal_error_m"]``.
    """
    from ..options import TeamOptions
    from ..scheduler import simulate
    from ..transports import Channel

    variants = list(p["variants"])
    if p["collision_avoidance"] is not None:
        variants = [v for v in variants if (v != "no-avoidance") == p["collision_avoidance"]]
    x0, goals = swap_start(6, float(p["radius"]))
    N = x0.shape[0]
    out: dict[str, Any] = {}
    for variant in variants:
        avoid = variant != "no-avoidance"
        ctrl = swap_controller(p, N, avoid, keep_right=variant != "avoidance-no-rule")
        channel = Channel(loss=float(p["loss"]), delay=int(p["delay"]), seed=int(p["seed"])) \
            if variant == "avoidance-lossy" else None  # fmt: skip
        res = simulate(
            ctrl, np.zeros((N, N)), x0, int(p["steps"]),
            TeamOptions(leader=np.zeros(2), pinning=np.ones(N), offsets=goals, tol=0.05),
            channel=channel, progress=p["progress"], seed=int(p["seed"]), label=f"unicycle swap, {variant}",
        )  # fmt: skip
        close = close_pairs(res.y, float(p["d_safe"]))
        res.meta.update(
            scenario="unicycle-swap", variant=variant, d_safe=float(p["d_safe"]), radius=float(p["radius"]),
            collisions=close, final_goal_error_m=float(np.max(np.linalg.norm(res.y[-1] - goals, axis=1))),
        )  # fmt: skip
        out[variant] = res
    return out
