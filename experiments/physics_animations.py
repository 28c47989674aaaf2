"""Top-view animations of the physics scenarios: kinematic run and MuJoCo run side by side (GIF, no display).

Each frame draws every robot as its chassis rectangle (the Minilab's 0.409 m x
0.364 m, behind the axle by ``com_offset``) at its true pose, with its trail,
its heading (a tick to the front edge) and its target; in the MuJoCo panel a
robot touching another one (MuJoCo's contact list) is drawn red.  Frames are rendered with matplotlib (Agg)
without antialiasing, reduced to a small palette and written with Pillow;
the files stay at a few hundred kB (``--every``, ``--dpi``, ``colors``).

Usage::

    python experiments/physics_animations.py --out docs/physics            # runs the scenarios
    python experiments/physics_animations.py --results results/physics     # from saved results (physics_report.py)
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from dmpc.plants.minilab import MinilabParams

#: The animations written: file stem -> (scenario, the two labels shown side by side, samples per frame).
ANIMATIONS = {
    "swap_avoidance": ("physics-swap", ("avoidance-kinematic", "avoidance-mujoco"), 2),
    "swap_no_avoidance": ("physics-swap", ("no-avoidance-kinematic", "no-avoidance-mujoco"), 2),
    "leader_follower_nmpc": ("physics-leader-follower", ("nmpc-kinematic", "nmpc-mujoco"), 4),
    "leader_follower_fixed_time": ("physics-leader-follower", ("fixed-time-kinematic", "fixed-time-mujoco"), 4),
}
#: Robot colours (no red: a robot in contact is drawn red).
COLORS = ("C0", "C1", "C2", "C4", "C5", "C9", "C6", "C8")


def _color(i: int) -> str:
    return COLORS[i % len(COLORS)]


def footprint(pose: np.ndarray, params: MinilabParams) -> np.ndarray:
    """Corners (4, 2) of the chassis rectangle of a robot at ``pose`` (x, y, theta), m."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    hl, hw = params.length / 2, params.width / 2
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]]) - [params.com_offset, 0.0]
    return pose[:2] + local @ np.array([[c, s], [-s, c]])


def _limits(results: Sequence[Any]) -> tuple[tuple[float, float], tuple[float, float]]:
    pts = np.concatenate([np.concatenate([r.extras["robot_pose"][:, :, :2].reshape(-1, 2),
                                          r.extras["target"].reshape(-1, 2)]) for r in results])  # fmt: skip
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0) - 0.45, pts.max(axis=0) + 0.45
    centre, half = (lo + hi) / 2, float(np.max(hi - lo)) / 2
    return (centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half)


def animate(results: Mapping[str, Any], path: str | Path, *, every: int = 4, fps: int = 6, dpi: int = 70,
            title: str = "", colors: int = 16) -> Path:  # fmt: skip
    """Write a GIF of the runs in ``results`` side by side (one panel per run, same time axis).

    Parameters
    ----------
    results : mapping of str to SimulationResult
        Runs of one physics scenario (``extras["robot_pose"]``, ``extras["target"]``).
    path : str or Path
        The GIF file.
    every : int
        Draw every ``every``-th sample (10 Hz samples: 4 gives 2.5 frames per simulated second).
    fps : int
        Frames per second of the GIF.
    dpi : int
        Resolution (the figure is 3.4 in per panel).
    title : str
        Figure title.
    colors : int
        Palette size of the frames (a small palette keeps the file small).

    Returns
    -------
    Path
    """
    params = MinilabParams()
    runs = list(results.values())
    fig = Figure(figsize=(3.4 * len(runs), 3.7), constrained_layout=True)
    axes = np.atleast_1d(fig.subplots(1, len(runs)))
    xlim, ylim = _limits(runs)
    artists = []
    for ax, (label, r) in zip(axes, results.items(), strict=True):
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)", fontsize=8)
        ax.set_ylabel("y (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_title(label, fontsize=9)
        tgt = r.extras["target"]
        for i in range(r.N):
            ax.plot(tgt[:, i, 0], tgt[:, i, 1], ":", color="0.6", lw=0.8, antialiased=False)
        bodies = [ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, fc=_color(i), ec="k", lw=0.5, antialiased=False))
                  for i in range(r.N)]  # fmt: skip
        trails = [ax.plot([], [], color=_color(i), lw=1.0, antialiased=False)[0] for i in range(r.N)]
        noses = [ax.plot([], [], color="k", lw=1.0, antialiased=False)[0] for _ in range(r.N)]
        clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=8)
        artists.append((r, bodies, trails, noses, clock))
    if title:
        fig.suptitle(title, fontsize=9)
    frames = range(0, runs[0].t.size, max(1, int(every)))

    def draw(k: int) -> list[Any]:
        out: list[Any] = []
        for r, bodies, trails, noses, clock in artists:
            pose = r.extras["robot_pose"]
            touching = np.zeros(r.N, dtype=bool)
            if "robot_contacts" in r.extras and k > 0:
                touching = r.extras["robot_contacts"][k - 1].sum(axis=1) > 0
            for i, (body, trail) in enumerate(zip(bodies, trails, strict=True)):
                body.set_xy(footprint(pose[k, i], params))
                body.set_facecolor("red" if touching[i] else _color(i))
                trail.set_data(pose[: k + 1, i, 0], pose[: k + 1, i, 1])
                x, y, th = pose[k, i]  # the heading: a tick from the axle midpoint to the front edge
                reach = params.length / 2 - params.com_offset
                noses[i].set_data([x, x + reach * np.cos(th)], [y, y + reach * np.sin(th)])
            clock.set_text(f"t = {r.t[k]:.1f} s")
            out += [*bodies, *trails, *noses, clock]
        return out

    from PIL import Image

    canvas = FigureCanvasAgg(fig)
    fig.set_dpi(dpi)
    images = []
    for k in frames:
        draw(k)
        canvas.draw()
        rgb = Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3])
        images.append(rgb.quantize(colors=colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0, optimize=True)
    return path


def _load(results_dir: Path, scenario: str, labels: Sequence[str]) -> dict[str, Any]:
    import dmpc

    return {label: dmpc.load(results_dir / scenario / label) for label in labels}


def main(argv: Sequence[str] | None = None) -> int:
    from dmpc.experiment_cli import experiment_parser

    parser = experiment_parser(__doc__, out="results/physics/animations", out_help="directory of the GIFs", dpi=70,
                               dpi_help="resolution of the GIF frames")  # fmt: skip
    parser.add_argument(
        "--results", default=None, help="read saved results (DIR/<scenario>/<label>) instead of running"
    )
    parser.add_argument("--only", nargs="*", choices=sorted(ANIMATIONS), help="animations to write (default all)")
    parser.add_argument("--every", type=int, default=None, help="draw every n-th sample (default: per animation)")
    args = parser.parse_args(argv)
    from dmpc import scenarios

    cache: dict[str, dict[str, Any]] = {}
    for stem in args.only or sorted(ANIMATIONS):
        scenario, labels, every = ANIMATIONS[stem]
        if args.results is not None:
            runs = _load(Path(args.results), scenario, labels)
        else:
            if scenario not in cache:
                cache[scenario] = scenarios.run(scenario)
            runs = {label: cache[scenario][label] for label in labels}
        path = animate(runs, Path(args.out) / f"{stem}.gif", every=args.every or every, dpi=args.dpi,
                       title=f"{scenario}: kinematic plant (left) and MuJoCo (right)")  # fmt: skip
        print(f"{path}: {path.stat().st_size / 1024:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
