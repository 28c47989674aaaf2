"""Gallery: the figure of every registered scenario, for the documentation site.

Runs every scenario of :func:`dmpc.scenarios.names` (the long ones with the
reduced parameters of :data:`REDUCED`, shown on the page as the ``dmpc run``
command that reproduces the figure), keeps one figure per scenario (the first
of the scenario's figures, or the one named in :data:`FIGURE`), writes it as a
small PNG (``--dpi``, 80 by default, palette-quantised) into ``--out``
(default ``docs/gallery/``) and writes the Markdown page ``--page`` (default
``docs/gallery.md``).

A scenario that fails (an exception, an unavailable optional dependency, the
``--timeout``) is skipped with one ``SKIP`` line in the output and listed on the
page with the reason; the others are unaffected.  ``--only NAME ...`` reruns
some scenarios and keeps the other entries of the previous run (recorded in
``gallery.json`` next to the PNGs).

Usage::

    python experiments/gallery.py                      # every scenario, a few minutes on 2 cores
    python experiments/gallery.py --only thesis-ch3-si unicycle-swap
    python experiments/gallery.py --list               # the scenarios and the parameters used
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import signal
import sys
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
from tqdm.auto import tqdm

from dmpc import scenarios
from dmpc.experiment_cli import experiment_parser

ROOT = Path(__file__).resolve().parents[1]

#: Reduced parameters of the long scenarios (only keys a scenario accepts are passed; see ``dmpc show NAME``).
#: ``progress=False`` and ``workers=1`` are added where declared: one bar (this script's), no process pools.
REDUCED: dict[str, dict[str, Any]] = {
    "fault-matrix": {
        "loss": [0.0, 0.3],
        "delay": [0, 3],
        "dropout": ["none", "leave:3"],
        "duration_si": 20.0,
        "duration_di": 30.0,
    },
    "leader-follower-di": {"steps": 400},
    "nmpc-unicycle-formation": {"steps": 150},
    "nmpc-vs-fixedtime-unicycle": {"t_final": 15.0, "variants": ["nmpc", "fixed-time"]},
    "physics-leader-follower": {"t_final": 10.0},
    "physics-swap": {"steps": 120, "variants": ["avoidance"]},
    "physics-track": {"t_final": 12.0},
    "thesis-2.6.2": {"variants": ["corrected", "sampled-10Hz"]},
    "thesis-ch5-di": {"modes": ["continuous", "sampled"]},
    "unicycle-swap": {"steps": 120, "variants": ["avoidance", "no-avoidance"]},
}

#: The figure shown for a scenario with several (default: its first figure; a name no longer drawn falls back to it).
FIGURE: dict[str, str] = {
    "thesis-2.3.2": "fig2_4_tracking",
    "thesis-2.4.2": "fig2_7_tracking_position",
    "thesis-2.6.2": "fig2_18",
    "thesis-ch3-compare": "fig3_3_vs_3_4",
    "thesis-ch5-si": "fig2_4_tracking",
    "thesis-ch5-di": "fig2_7_tracking_position",
}


class Timeout(Exception):
    """A scenario ran longer than ``--timeout``."""


@contextlib.contextmanager
def time_limit(seconds: float | None) -> Iterator[None]:
    """Raise :class:`Timeout` in this (main) thread after ``seconds`` (no limit: ``None``, or no SIGALRM)."""
    if not seconds or not hasattr(signal, "SIGALRM"):
        yield
        return

    def _raise(signum: int, frame: Any) -> None:
        raise Timeout(f"longer than --timeout {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, _raise)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def overrides_for(name: str) -> tuple[dict[str, Any], list[str]]:
    """Return the overrides passed to scenario ``name`` and the reduced keys it does not declare (dropped)."""
    sc = scenarios.get(name)
    wanted = dict(REDUCED.get(name, {}))
    declared = {p.name for p in sc.params}
    dropped = sorted(set(wanted) - declared)
    chosen = {k: v for k, v in wanted.items() if k in declared}
    for key, value in (("progress", False), ("workers", 1)):
        if key in declared:
            chosen.setdefault(key, value)
    return chosen, dropped


def command(name: str, overrides: Mapping[str, Any]) -> str:
    """Return the ``dmpc run`` command that reproduces the gallery's run (``progress`` and ``workers`` left out)."""
    parts = ["dmpc", "run", name]
    for key, value in overrides.items():
        if key in ("progress", "workers"):
            continue
        text = repr(value).replace(" ", "") if isinstance(value, (list, tuple)) else repr(value).strip("'")
        parts += ["--set", f'"{key}={text}"' if any(c in text for c in "[]()'") else f"{key}={text}"]
    return " ".join(parts)


def save_png(fig: Any, path: Path, dpi: int) -> int:
    """Save ``fig`` as a palette PNG (a few tens of KB) and return its size in bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")  # titles wider than the axes stay whole
    try:
        from PIL import Image

        buf.seek(0)
        image = Image.open(buf).convert("RGB").quantize(colors=128, method=Image.Quantize.MEDIANCUT)
        image.save(path, format="PNG", optimize=True)
    except ImportError:  # pragma: no cover - Pillow comes with matplotlib
        path.write_bytes(buf.getvalue())
    return path.stat().st_size


def figures_of(name: str, results: Mapping[str, Any]) -> dict[str, Any]:
    """Draw the scenario's figures as ``dmpc run`` does."""
    sc = scenarios.get(name)
    if sc.figures is not None:
        return dict(sc.figures(results))
    return {label: r.plot() for label, r in results.items() if hasattr(r, "plot")}


def run_one(name: str, out: Path, dpi: int, timeout: float | None, log: Any) -> dict[str, Any]:
    """Run scenario ``name``, write its PNG into ``out`` and return its gallery entry (``status`` ok or skipped)."""
    sc = scenarios.get(name)
    entry: dict[str, Any] = {"name": name, "description": sc.description, "reference": sc.reference}
    overrides, dropped = overrides_for(name)
    for key in dropped:
        log(f"[gallery] {name}: no parameter {key!r} any more, left at its default")
    t0 = time.perf_counter()
    try:
        with time_limit(timeout), warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            results = sc.run(**overrides)
            figs = figures_of(name, results)
            if not figs:
                raise RuntimeError("the scenario draws no figure")
            key = FIGURE.get(name) if FIGURE.get(name) in figs else next(iter(figs))
            path = out / f"{name}.png"
            size = save_png(figs[key], path, dpi)
    except Exception as exc:  # any failure skips this scenario only
        plt.close("all")
        reason = f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
        log(f"[gallery] SKIP {name}: {reason}")
        (out / f"{name}.png").unlink(missing_ok=True)
        return {**entry, "status": "skipped", "reason": reason, "seconds": round(time.perf_counter() - t0, 1)}
    plt.close("all")
    seconds = round(time.perf_counter() - t0, 1)
    log(f"[gallery] {name}: {seconds} s, {size / 1024:.0f} KB ({key})")
    return {**entry, "status": "ok", "figure": key, "file": path.name, "bytes": size, "seconds": seconds,
            "command": command(name, overrides), "reduced": bool(REDUCED.get(name)) and bool(overrides)}  # fmt: skip


def markdown(entries: Sequence[Mapping[str, Any]], images: str) -> str:
    """Return the gallery page: one section per scenario that ran, then the skipped ones with their reasons."""
    ok = [e for e in entries if e["status"] == "ok"]
    skipped = [e for e in entries if e["status"] != "ok"]
    L = ["# Gallery of scenarios\n",
         "One figure per registered scenario (`dmpc list`), drawn by the same code as `dmpc run NAME`. "
         "Long scenarios ran here with reduced parameters, shown in the command under each figure; "
         "`dmpc show NAME` lists every parameter of a scenario with its default, and `dmpc run NAME` "
         "without `--set` reproduces the full figure (data, metadata, every figure and a summary table "
         "under `results/NAME/`).\n",
         "The page and the images are regenerated by one script:\n",
         "```bash\npython experiments/gallery.py        # every scenario; --only NAME ... for some\n```\n"]  # fmt: skip
    total = sum(e["bytes"] for e in ok)
    L.append(f"{len(ok)} scenarios, {total / 1024:.0f} KB of images.\n")
    for e in ok:
        L.append(f"## {e['name']}\n")
        L.append(f"{e['description']}.\n" if not e["description"].endswith(".") else f"{e['description']}\n")
        if e.get("reference"):
            L.append(f"*Reproduces:* {e['reference']}.\n")
        L.append(f"![{e['name']}]({images}/{e['file']})\n")
        how = "    # with the gallery's reduced parameters" if e.get("reduced") else ""
        L.append(f"```bash\n{e['command']}{how}\n```\n")
    if skipped:
        L.append("## Not drawn in the last run\n")
        L.append("These scenarios failed when the gallery was regenerated (`experiments/gallery.py` skips a "
                 "failing scenario and goes on); `dmpc run NAME` shows the full error.\n")  # fmt: skip
        L += [f"- `{e['name']}`: {e['reason']}" for e in skipped]
        L.append("")
    return "\n".join(L)


def parser() -> argparse.ArgumentParser:
    """Return the command line's parser."""
    ap = experiment_parser(__doc__, out=ROOT / "docs" / "gallery", out_help="image directory", dpi=80,
                           dpi_help="PNG resolution")  # fmt: skip
    ap.add_argument("--page", type=Path, default=ROOT / "docs" / "gallery.md", help="Markdown page (docs/gallery.md)")
    ap.add_argument("--only", nargs="+", default=None, metavar="NAME", help="rerun these scenarios only")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per scenario before it is skipped (900)")
    ap.add_argument("--list", action="store_true", help="print the scenarios and their gallery parameters")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (0 even when scenarios were skipped: they are listed)."""
    args = parser().parse_args(argv)
    names = scenarios.names()
    if args.list:
        for name in names:
            print(command(name, overrides_for(name)[0]))
        return 0
    unknown = sorted(set(args.only or ()) - set(names))
    if unknown:
        print(f"unknown scenarios {unknown}; known: {', '.join(names)}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    manifest = args.out / "gallery.json"
    previous = {}
    if args.only and manifest.exists():
        previous = {e["name"]: e for e in json.loads(manifest.read_text())["scenarios"]}
    todo = args.only or names
    t0 = time.perf_counter()
    stdout = sys.stdout  # the scenarios' own prints are silenced, these lines are not

    def log(msg: str) -> None:
        tqdm.write(msg, file=stdout)

    bar = tqdm(todo, desc="gallery", unit="scenario", disable=None)
    for name in bar:
        bar.set_postfix_str(name)
        previous[name] = run_one(name, args.out, args.dpi, args.timeout, log)
    entries = [previous[n] for n in names if n in previous]
    for stale in set(p.stem for p in args.out.glob("*.png")) - {e["name"] for e in entries if e["status"] == "ok"}:
        (args.out / f"{stale}.png").unlink()  # a scenario that is no longer registered
    manifest.write_text(json.dumps({"dpi": args.dpi, "scenarios": entries}, indent=1) + "\n")
    images = Path(os.path.relpath(args.out, args.page.parent)).as_posix()
    args.page.write_text(markdown(entries, images))
    n_skipped = sum(e["status"] != "ok" for e in entries)
    print(f"gallery: {len(entries) - n_skipped} figures, {n_skipped} skipped -> {args.page} "
          f"({time.perf_counter() - t0:.0f} s)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
