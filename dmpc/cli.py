"""The ``dmpc`` command line.

::

    dmpc list                                   # scenarios, descriptions, references
    dmpc show thesis-ch3-di                     # its parameters: type, default, meaning
    dmpc run thesis-ch3-compare                 # data, metadata, PNGs, summary.csv -> results/NAME
    dmpc run thesis-ch3-di --set steps=300 --set "Hp=[3,9]" --out /tmp/di --no-figures
    dmpc bench [--quick] [--out DIR]            # record the QP sets, run solvers.bench -> results/bench
    dmpc fleet up FILE [--mode lockstep|free] [--steps K] [--out DIR]   # a fleet file: every agent + a recorder
    dmpc fleet record FILE --out DIR            # the recorder alone
    dmpc fleet keys FILE                        # the fleet's credentials
    dmpc agent FILE --id K                      # one agent of a fleet file (what a robot runs)
    dmpc fleet demo [--nmpc] [--compare]        # a built-in team, one process per agent (no fleet file)
    dmpc ros2 up FLEET --steps N --out DIR --sim   # a ROS 2 fleet (docs/ros2.md): robot, agent, record, up

Exit codes: 0 success, 1 runtime failure, 2 usage error (unknown scenario,
bad ``--set``, bad option).
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import csv
import inspect
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .errors import DMPCError

__all__ = ["main", "parse_override"]

_SUMMARY_COLUMNS = (
    "label", "tol", "settling_time_s", "input_energy", "peak_abs_u", "median_solve_us", "fallbacks", "max_violation",
)  # fmt: skip


class UsageError(Exception):
    """A command-line usage error (exit code 2)."""


def parse_override(text: str) -> tuple[str, Any]:
    """Parse one ``--set key=value``; the value is a Python literal when it parses as one.

    Parameters
    ----------
    text : str
        ``"steps=100"``, ``"Hp=[3,6]"``, ``"Hp=3,6"`` (a tuple), ``"solver=daqp"``.

    Returns
    -------
    (str, object)
        The key and the parsed value (``int``, ``float``, ``list``, ``None``... or the raw string).

    Raises
    ------
    UsageError
        If ``text`` has no ``=`` or an empty key.
    """
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key.isidentifier():
        raise UsageError(f"--set expects key=value with a Python identifier as key, got {text!r}")
    value = value.strip()
    if value.lower() in ("none", "null"):
        return key, None
    if value.lower() in ("true", "false"):
        return key, value.lower() == "true"
    try:
        return key, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key, value


def _typed_override(scenario: Any, text: str) -> tuple[str, Any]:
    """Parse ``KEY=VALUE`` by the declared type of ``KEY`` (a bad key or value is a usage error)."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key.isidentifier():
        raise UsageError(f"--set expects key=value with a Python identifier as key, got {text!r}")
    if not scenario.params:  # a scenario that checks its own keywords
        return parse_override(text)
    try:
        return key, scenario.param(key).parse(value)
    except DMPCError as exc:
        raise UsageError(f"--set {text}: {exc}") from None


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dmpc",
        description="Distributed MPC of robot teams: run the named scenarios and the solver benchmark.",
        epilog="Every `dmpc run NAME` is `dmpc.scenarios.run(NAME, **overrides)` in Python.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    sub.add_parser("list", help="list the scenarios with descriptions and references")
    show = sub.add_parser("show", help="a scenario's description, reference and every parameter with type and default")
    show.add_argument("name", metavar="NAME", help="scenario name (see `dmpc list`)")
    run = sub.add_parser(
        "run",
        help="run a scenario and write data, metadata, figures and summary.csv",
        description="Run scenario NAME, save every result under DIR/<label>/, figures as PNG under DIR, "
        "DIR/summary.csv, and print the summary table with the consensus tolerance used.",
    )
    run.add_argument("name", metavar="NAME", help="scenario name (see `dmpc list`)")
    run.add_argument("--out", metavar="DIR", type=Path, default=None, help="output directory (default results/NAME)")
    run.add_argument(
        "--set",
        dest="overrides",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="scenario parameter, repeatable; VALUE is parsed by the parameter's type (`dmpc show NAME`), "
        "e.g. steps=300, 'Hp=[3,6]', Q=2.0, solver=daqp",
    )
    run.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                     help="progress bars (default: bars on a terminal, else a line every 10 s)")  # fmt: skip
    run.add_argument("--format", choices=("csv", "parquet"), default="csv", help="table format of saved arrays")
    run.add_argument("--no-figures", action="store_true", help="do not draw PNG figures")
    run.add_argument("--overwrite", action="store_true", help="replace the results of an earlier run in DIR")
    run.add_argument("--dpi", type=int, default=120, help="resolution of the PNG figures (default 120)")
    sub.add_parser(
        "bench",
        help="solver benchmark: record QP sets with the loop, run solvers.bench (`dmpc bench --help`)",
        add_help=False,
    )
    _fleet_parsers(sub)
    from .ros2.commands import add_parsers

    add_parsers(sub)
    return parser


# ---------------------------------------------------------------------------- fleet, agent
def _fleet_endpoints(p: argparse.ArgumentParser, *, auto: bool = False) -> None:
    p.add_argument("--port-base", default=None, metavar="PORT" + ("|auto" if auto else ""),
                   help="move every member's port: agent i on PORT+i, then the leader and the recorder"
                   + ("; auto: a block free on every host" if auto else ""))  # fmt: skip
    p.add_argument("--endpoint", action="append", default=[], metavar="NAME=HOST:PORT",
                   help="move one member (NAME: an agent index, leader or recorder); repeat for more")  # fmt: skip


def _fleet_common(p: argparse.ArgumentParser, *, auto: bool = False) -> None:
    p.add_argument("file", metavar="FILE", type=Path, help="fleet file (TOML; see docs/runtime.md)")
    p.add_argument("--mode", choices=("lockstep", "free"), default=None, help="override the file's timing mode")
    p.add_argument("--steps", type=int, default=None, help="override the file's number of steps")
    _fleet_endpoints(p, auto=auto)
    p.add_argument("--run", default=None, metavar="ID",
                   help="the run's identity (fleet up: a fresh one; a member alone: its checkpoint's or journal's, "
                   "else agent 0's)")  # fmt: skip


def _fleet_parsers(sub: Any) -> None:
    """Add ``fleet`` (``up``, ``record``, ``keys``, ``demo``, ``member``) and ``agent`` (``dmpc.runtime.commands``)."""
    fleet = sub.add_parser("fleet", help="run a fleet file: every agent and a recorder, the recorder, credentials")
    fsub = fleet.add_subparsers(dest="fleet_command", metavar="ACTION")
    fsub.required = True
    up = fsub.add_parser("up", help="start every agent of FILE and a recorder on this machine, until the end")
    _fleet_common(up, auto=True)
    up.add_argument("--out", type=Path, default=None, help="output directory (default results/fleets/NAME)")
    up.add_argument("--overwrite", action="store_true", help="replace an earlier run in --out")
    up.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                    help="each agent's step (default: yes; redrawn on a terminal, else a line every 2 s)")  # fmt: skip
    rec = fsub.add_parser("record", help="run the recorder of FILE alone (restart it on the same --out to resume)")
    _fleet_common(rec)
    rec.add_argument("--out", type=Path, required=True, help="output directory (record, journal, run.mcap)")
    rec.add_argument("--overwrite", action="store_true", help="replace a finished run in --out")
    keys = fsub.add_parser("keys", help="create the fleet's certificates and keys (next to FILE by default)")
    keys.add_argument("file", metavar="FILE", type=Path, help="fleet file")
    _fleet_endpoints(keys)
    keys.add_argument("--out", type=Path, default=None, help="credentials directory (default: [security] keys)")
    keys.add_argument("--overwrite", action="store_true", help="replace existing credentials")
    demo = fsub.add_parser(
        "demo",
        help="run a built-in team as one process per agent (no fleet file): latencies, ages, --compare",
        description="Run a built-in team with dmpc.runtime.run_fleet, one OS process per agent and a recorder, "
        "and print the latencies, the message ages and the final outputs. Default: 4 single integrators on "
        "the switching graphs of thesis chapter 3 (other counts: a ring); --nmpc: unicycles on a ring.",
    )
    _demo_arguments(demo)
    member = fsub.add_parser("member", help="run one member of a run_fleet launch from the config file it wrote")
    member.add_argument("config", metavar="CONFIG", type=Path, help="member config (JSON) written by the launcher")
    agent = sub.add_parser("agent", help="run one agent (or the leader) of a fleet file: what a robot runs")
    _fleet_common(agent)
    agent.add_argument("--id", dest="member", required=True, help="agent index, or 'leader'")
    agent.add_argument("--checkpoint", type=Path, default=None, help="state file, written after every step")
    agent.add_argument("--resume", action="store_true", help="rejoin a running fleet from --checkpoint")
    agent.add_argument("--record", type=Path, default=None, help="also write the agent's own record (.npz)")


def _demo_arguments(p: argparse.ArgumentParser) -> None:
    """Add the options of ``dmpc fleet demo`` (those of the deprecated ``python -m dmpc.runtime fleet``)."""
    p.add_argument("--nmpc", action="store_true", help="unicycle NMPC agents (CasADi) on a ring instead")
    p.add_argument("--agents", type=int, default=3, help="number of unicycles with --nmpc (default 3)")
    p.add_argument("--x0", default="50,-35,60,-200", help="comma-separated initial positions (default thesis ch. 3)")
    p.add_argument("--steps", type=int, default=30, help="number of steps (default 30)")
    p.add_argument("--Hp", type=int, default=6, help="prediction horizon, also of the NMPC (default 6)")
    p.add_argument("--Hu", type=int, default=2, help="control horizon (default 2)")
    p.add_argument("--T", type=float, default=0.1, help="sampling period in s (default 0.1)")
    p.add_argument("--solver", default=None, help="QP backend (the controller's default, OSQP, when omitted)")
    p.add_argument("--mode", choices=("sync", "async"), default="sync", help="lockstep or free-running steps")
    p.add_argument("--period", type=float, default=None, help="seconds per step (required for async)")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds an agent waits for a neighbour (default 2)")
    p.add_argument("--max-age", type=int, default=None, help="oldest neighbour state used, in steps")
    p.add_argument("--crash", action="append", default=[], metavar="AGENT:STEP", help="agent AGENT exits at STEP")
    p.add_argument("--stall", action="append", default=[], metavar="AGENT:STEP:SECONDS",
                   help="agent AGENT sleeps SECONDS at STEP")  # fmt: skip
    p.add_argument("--compare", action="store_true", help="also run dmpc.simulate and print the difference")
    p.add_argument("--out", default=None, help="save the result to this directory")


def _cmd_fleet(args: argparse.Namespace) -> int:
    try:
        from .runtime.commands import agent_command, fast_exit, fleet_command, is_program
    except ImportError as exc:
        print(f"dmpc {args.command}: needs the runtime extra (pip install 'dmpc[runtime]'): {exc}", file=sys.stderr)
        return 1
    try:
        code = fleet_command(args) if args.command == "fleet" else agent_command(args)
    except (DMPCError, ValueError, OSError) as exc:
        if not is_program():
            raise
        print(f"dmpc: error: {exc}", file=sys.stderr)
        code = 1
    except KeyboardInterrupt:
        if not is_program():
            raise
        code = 130
    except Exception:  # a bug: its traceback, and the process still ends (no Zenoh thread keeps it alive)
        if not is_program():
            raise
        import traceback

        traceback.print_exc()
        code = 1
    if is_program():
        fast_exit(code)  # every file is written and closed: skip the interpreter's teardown (seconds under load)
    return code


# ---------------------------------------------------------------------------- list
def _cmd_list() -> int:
    from . import scenarios

    rows = [(s.name, s.description, s.reference) for s in (scenarios.get(n) for n in scenarios.names())]
    if not rows:
        print("no scenarios registered")
        return 0
    width = max(len(r[0]) for r in rows)
    for name, description, reference in rows:
        print(f"{name:<{width}}  {description}")
        if reference:
            print(f"{'':<{width}}  reproduces: {reference}")
    return 0


def _cmd_show(name: str) -> int:
    from . import scenarios

    if name not in scenarios.names():
        raise UsageError(f"unknown scenario {name!r}; known scenarios: {', '.join(scenarios.names())}")
    sc = scenarios.get(name)
    print(f"{sc.name}: {sc.description}")
    if sc.reference:
        print(f"reproduces: {sc.reference}")
    doc = (sc.function.__doc__ or "").strip().split("\n\n")[0]
    if doc:
        print(f"\n{' '.join(doc.split())}")
    if not sc.params:
        print("\nparameters: see the scenario's docstring (not declared)")
        return 0
    print(f"\nparameters (dmpc run {sc.name} --set KEY=VALUE):")
    rows = [(p.name, p.short_type, str(p.default) if isinstance(p.default, (list, tuple)) else _fmt(p.default),
             p.help) for p in sc.params]  # fmt: skip
    wn, wt = max(len(r[0]) for r in rows), min(max(len(r[1]) for r in rows), 20)
    for n, t, d, h in rows:
        default = d if len(d) <= 24 else d[:21] + "..."
        print(f"  {n:<{wn}}  {t:<{wt}}  {default:<24}  {h}")
    return 0


# ---------------------------------------------------------------------------- run
def _safe_name(label: str) -> str:
    name = re.sub(r"[^A-Za-z0-9._=+-]+", "_", str(label)).strip("._")
    return name or "result"


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        if math.isinf(value):
            return "inf"
        return f"{value:.4g}"
    return str(value)


def _accepts(fn: Any, name: str) -> bool:
    """Whether callable ``fn`` takes a keyword argument ``name``."""
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    return name in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def _summary_row(result: Any) -> dict[str, Any]:
    meta = getattr(result, "meta", {}) or {}
    components = meta.get("consensus_components")
    if components is not None and _accepts(result.summary, "components"):
        row = dict(result.summary(components=components))
    else:
        row = dict(result.summary())
    extra = meta.get("summary_extra") or {}
    if isinstance(extra, dict):
        row.update(extra)
    T = getattr(result, "T", None)
    if isinstance(T, (int, float)) and math.isfinite(T) and T > 0:
        row = {k: _on_grid(v, float(T)) if k.endswith("_s") else v for k, v in row.items()}
    return row


def _on_grid(value: Any, T: float) -> Any:
    """Write a time on the sampling grid at the grid's precision: 6.300000000000001 -> 6.3 for T = 0.1.

    A value off the grid (a wall time), an infinite or a non-float one is returned as it is.
    """
    if not isinstance(value, float) or not math.isfinite(value):
        return value
    k = round(value / T)
    if abs(value - k * T) > 1e-9 * max(1.0, abs(value)):
        return value
    decimals = len(repr(T).split(".")[1]) if "." in repr(T) and "e" not in repr(T) else 12
    return round(k * T, min(decimals, 12))


def _cmd_run(args: argparse.Namespace) -> int:
    from . import scenarios
    from .progress import pipe_lines

    if args.name not in scenarios.names():
        raise UsageError(f"unknown scenario {args.name!r}; known scenarios: {', '.join(scenarios.names())}")
    scenario = scenarios.get(args.name)
    overrides = dict(_typed_override(scenario, text) for text in args.overrides)
    # on a terminal: the bars; on a pipe or into a file: a line every few seconds (dmpc.progress)
    on_pipe = args.progress is None and not sys.stderr.isatty()
    if any(p.name == "progress" for p in scenario.params) and (args.progress is not None or on_pipe):
        overrides.setdefault("progress", True if on_pipe else args.progress)
    out = Path(args.out) if args.out is not None else Path("results") / args.name
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        raise UsageError(f"{out} already holds results; pass --overwrite to replace them, or --out DIR")
    try:
        with pipe_lines() if on_pipe and overrides.get("progress") else contextlib.nullcontext():
            results = scenario.run(**overrides)
    except (TypeError, ValueError) as exc:
        if overrides:
            raise UsageError(f"scenario {args.name!r} rejected the overrides {overrides}: {exc}") from exc
        raise
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for label, result in results.items():
        target = out / _safe_name(label)
        result.save(target, fmt=args.format, overwrite=args.overwrite)
        row = _summary_row(result)
        row["label"] = row.get("label") or label
        rows.append(row)
    columns = list(_SUMMARY_COLUMNS) + sorted({k for r in rows for k in r} - set(_SUMMARY_COLUMNS))
    with open(out / "summary.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _fmt(v) if isinstance(v, float) and math.isinf(v) else v for k, v in row.items()})
    figures: list[Path] = []
    if not args.no_figures:
        if scenario.figures:
            figs = scenario.figures(results)
        else:
            figs = {_safe_name(k): r.plot() for k, r in results.items() if hasattr(r, "plot")}
        for fname, fig in figs.items():
            path = out / f"{_safe_name(fname)}.png"
            fig.savefig(path, dpi=args.dpi)
            figures.append(path)
    print(f"scenario {args.name}: {len(results)} result(s) -> {out}")
    from .results import format_summary

    # one table per result kind, only the columns that apply, each with its definition
    print(format_summary(results))
    for line in _never_settled(results, rows):
        print(line)
    if figures:
        print("figures: " + ", ".join(p.name for p in figures))
    return 0


def _never_settled(results: dict[str, Any], rows: list[dict[str, Any]]) -> list[str]:
    """Return a note per result that never settled: what ``inf`` means, and why (``meta["settling_note"]``)."""
    notes = []
    for (label, result), row in zip(results.items(), rows):
        settling = row.get("settling_time_s")
        if not (isinstance(settling, float) and math.isinf(settling)):
            continue
        t = getattr(result, "t", None)
        end = f" ({float(t[-1]):.4g} s)" if t is not None and len(t) else ""
        why = (getattr(result, "meta", {}) or {}).get("settling_note")
        notes.append(f"note: {label} never settled: it did not reach and stay within tol = {_fmt(row.get('tol'))} "
                     f"by the end of the run{end}, so settling_time_s is inf"
                     + (f"; {why}" if why else "; see its figure and summary.csv"))  # fmt: skip
    return notes


# ---------------------------------------------------------------------------- bench
def _cmd_bench(argv: list[str]) -> int:
    """``dmpc bench``: record the test sets with the real loop, run ``solvers.bench`` on them (:mod:`dmpc.bench`).

    The report goes to ``results/bench`` unless ``--out DIR`` says otherwise
    (the committed report: ``--out docs/benchmarks``).  Runs in a child
    process with BLAS pinned to one thread unless it already is.
    """
    import subprocess

    try:
        from .bench.__main__ import main as bench_main
        from .bench.__main__ import pinned_environment
    except ImportError as exc:
        print(f"dmpc bench: the benchmark (dmpc.bench, solvers.bench) is not available ({exc})", file=sys.stderr)
        return 1
    env = pinned_environment()
    if env is not None:
        return subprocess.call([sys.executable, "-m", "dmpc.bench", *argv], env=env)
    try:
        code = bench_main(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        code = exc.code
    return code if isinstance(code, int) else (0 if code is None else 1)


# ---------------------------------------------------------------------------- entry point
def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``dmpc`` command line.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit code: 0 success, 1 runtime failure, 2 usage error.
    """
    args_list = list(sys.argv[1:] if argv is None else argv)
    if args_list and args_list[0] == "bench":
        return _cmd_bench(args_list[1:])
    parser = _parser()
    try:
        args = parser.parse_args(args_list)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return exc.code if isinstance(exc.code, int) else 2
    try:
        if args.command == "list":
            return _cmd_list()
        if args.command == "show":
            return _cmd_show(args.name)
        if args.command in ("fleet", "agent"):
            return _cmd_fleet(args)
        if args.command == "ros2":
            from .ros2.commands import ros2_command

            return ros2_command(args)
        return _cmd_run(args)
    except UsageError as exc:
        print(f"dmpc: error: {exc}", file=sys.stderr)
        return 2
    except (DMPCError, ValueError, OSError) as exc:
        print(f"dmpc: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
