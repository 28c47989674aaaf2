"""The ``dmpc fleet`` and ``dmpc agent`` commands (wired into :mod:`dmpc.cli`).

::

    dmpc fleet up FILE [--mode lockstep|free] [--steps K] [--out DIR]   # every agent and a recorder, here
    dmpc agent FILE --id K [--checkpoint PATH] [--resume]               # one agent: what a robot runs
    dmpc agent FILE --id leader                                         # the leader's publisher
    dmpc fleet record FILE --out DIR                                    # the recorder alone
    dmpc fleet keys FILE [--out DIR]                                    # the fleet's credentials
    dmpc fleet demo [--nmpc] [--steps K] [--mode sync|async] [--compare] # run_fleet on a built-in team
    dmpc fleet member CONFIG.json                                       # one member of a run_fleet launch

Every command also takes ``--port-base PORT`` (every member's port moves: agent
``i`` on ``PORT + i``, then the leader and the recorder; ``auto`` with ``fleet
up``: a free block), ``--endpoint NAME=HOST:PORT`` (one member moves; repeat it)
and ``--run ID`` (the run's identity: ``fleet up`` draws a fresh one and gives it
to every member; a member started alone takes it from its checkpoint or journal,
else from agent 0).

A fleet is secured unless its file says ``insecure = true`` (then every command
warns at start).  ``dmpc fleet up`` creates the credentials when there are none;
``dmpc agent`` and ``dmpc fleet record`` never do: they check the member's own
files first and name each fault in one line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ParameterError

__all__ = [
    "agent_command",
    "ages_line",
    "demo_command",
    "endpoint_overrides",
    "fleet_command",
    "is_program",
    "member_command",
]


def _quiet_zenoh() -> None:
    import zenoh

    from ..transports.zenoh import ZENOH_LOG

    zenoh.init_log_from_env_or(ZENOH_LOG)


def endpoint_overrides(items: Sequence[str] | None) -> dict[str, str]:
    """Parse ``--endpoint NAME=HOST:PORT`` items into ``{name: "host:port"}``.

    Raises
    ------
    ParameterError
        An item that is not ``NAME=HOST:PORT``, or a member given twice.
    """
    out: dict[str, str] = {}
    for item in items or ():
        name, sep, address = str(item).partition("=")
        if not sep or not name or not address:
            raise ParameterError(f"--endpoint must be NAME=HOST:PORT (NAME: an agent index, leader or recorder), "
                                 f"got {item!r}")  # fmt: skip
        if name in out:
            raise ParameterError(f"--endpoint {name}=... is given twice")
        out[name] = address
    return out


def _port_base(value: str | None, *, auto: bool) -> int | str | None:
    if value is None:
        return None
    if value == "auto" and auto:
        return "auto"
    if not value.isdigit():
        raise ParameterError(f"--port-base must be a port number{' or auto' if auto else ''}, got {value!r}")
    return int(value)


def _fleet(args: argparse.Namespace, *, auto: bool = False) -> Any:
    from .fleetfile import load_fleet

    base = _port_base(getattr(args, "port_base", None), auto=auto)
    return load_fleet(args.file, mode=getattr(args, "mode", None), steps=getattr(args, "steps", None),
                      port_base=None if base == "auto" else base,
                      endpoints=endpoint_overrides(getattr(args, "endpoint", None)))  # fmt: skip


def _parent() -> int | None:
    from .supervisor import PARENT_ENV

    value = os.environ.get(PARENT_ENV, "")
    return int(value) if value.isdigit() else None


def _run(args: argparse.Namespace) -> str | None:
    from ..transports.zenoh import check_run_id

    return None if getattr(args, "run", None) is None else check_run_id(args.run, "--run")


def agent_command(args: argparse.Namespace) -> int:
    """``dmpc agent FILE --id K``: run one member of the fleet file in this process."""
    from ..transports.zenoh import member_name
    from .member import run_member
    from .preflight import check_endpoints, prepare_credentials, warn_insecure

    fleet = _fleet(args)
    member = int(args.member) if str(args.member).isdigit() else str(args.member)
    if member == "recorder":
        print("dmpc agent: use `dmpc fleet record FILE --out DIR` for the recorder", file=sys.stderr)
        return 2
    cfg = fleet.member_config(member, checkpoint=args.checkpoint, resume=args.resume, record=args.record,
                              run=_run(args), parent=_parent())  # fmt: skip
    name = member_name(cfg.member)
    warn_insecure(fleet)
    prepare_credentials(fleet, [name], create=False)  # a robot without keys does not mint its own
    check_endpoints(fleet, [name])
    _quiet_zenoh()
    run_member(cfg)
    return 0


def fleet_command(args: argparse.Namespace) -> int:
    """``dmpc fleet up | record | keys | demo | member``."""
    if args.fleet_command == "demo":
        return demo_command(args)
    if args.fleet_command == "member":
        return member_command(args.config)
    if args.fleet_command == "keys":
        from .security import create_keys

        fleet = _fleet(args)
        target = args.out if args.out is not None else fleet.keys
        manifest = create_keys(target, fleet.hosts(), fleet=fleet.name, overwrite=args.overwrite)
        print(f"credentials of fleet {fleet.name!r} for {', '.join(fleet.hosts())} -> {manifest.parent}")
        if args.out is not None and Path(args.out).resolve() != fleet.keys.resolve():
            print(f"note: the fleet file reads its credentials from {fleet.keys}; set [security] keys to use these")
        if fleet.insecure:
            print("note: the fleet file says insecure = true, so its members do not use them")
        return 0
    if args.fleet_command == "record":
        from .preflight import check_endpoints, prepare_credentials, warn_insecure
        from .recorder import run_recorder

        fleet = _fleet(args)
        warn_insecure(fleet)
        prepare_credentials(fleet, ["recorder"], create=False)
        check_endpoints(fleet, ["recorder"])
        _quiet_zenoh()
        cfg = fleet.member_config("recorder", out=args.out, overwrite=args.overwrite, run=_run(args), parent=_parent())
        saved = run_recorder(cfg)
        print(f"recorded fleet {fleet.name!r} -> {saved}")
        return 0
    from .launch import fleet_up

    _quiet_zenoh()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            res = fleet_up(args.file, mode=args.mode, steps=args.steps, out=args.out, overwrite=args.overwrite,
                           progress=args.progress, port_base=_port_base(args.port_base, auto=True),
                           endpoints=endpoint_overrides(args.endpoint), run=_run(args))  # fmt: skip
    except KeyboardInterrupt:
        print("dmpc fleet up: interrupted; the members stopped and the recorder saved what it had", file=sys.stderr)
        return 130
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    _report(res)
    return 0 if "age_steps" in res.extras else 1


def member_command(config: str | Path) -> int:
    """``dmpc fleet member CONFIG``: run the member a :func:`~dmpc.runtime.run_fleet` launch configured."""
    from .member import run_member

    _quiet_zenoh()
    run_member(config)
    return 0


def _parse_faults(crash: Sequence[str], stall: Sequence[str]) -> dict[int, dict[str, Any]]:
    """``--crash AGENT:STEP`` and ``--stall AGENT:STEP:SECONDS`` as ``run_fleet(faults=...)``."""
    faults: dict[int, dict[str, Any]] = {}
    for item in crash:
        agent, sep, step = item.partition(":")
        if not sep or not agent.isdigit() or not step.isdigit():
            raise ParameterError(f"--crash must be AGENT:STEP (two integers), got {item!r}")
        faults.setdefault(int(agent), {})["crash_at"] = int(step)
    for item in stall:
        parts = item.split(":")
        try:
            agent, step, seconds = int(parts[0]), int(parts[1]), float(parts[2])
            if len(parts) != 3:
                raise ValueError(item)
        except (ValueError, IndexError):
            raise ParameterError(f"--stall must be AGENT:STEP:SECONDS, got {item!r}") from None
        faults.setdefault(agent, {}).update(stall_at=step, stall_seconds=seconds)
    return faults


def _demo_team(args: argparse.Namespace) -> tuple[Any, Any, np.ndarray]:
    """Return the demo team: single integrators (thesis ch. 3 for 4 agents, else a ring) or unicycles on a ring."""
    from .. import graphs, models
    from ..controllers import CondensedMPC, UnicycleNMPC
    from ..validation import positive_int

    if args.nmpc:
        N = positive_int("--agents", args.agents, minimum=2)
        angles = 2 * np.pi * np.arange(N) / N
        x0 = np.column_stack([np.cos(angles), np.sin(angles), angles + np.pi / 2])  # on the unit circle, heading round
        return UnicycleNMPC(T=args.T, Hp=args.Hp, collision_radius=0.3), graphs.ring(N), x0
    try:
        x0 = np.array([[float(v)] for v in args.x0.split(",")])
    except ValueError:
        raise ParameterError(f"--x0 must be comma-separated numbers, got {args.x0!r}") from None
    mpc = CondensedMPC(models.single_integrator(T=args.T), Hp=args.Hp, Hu=args.Hu)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        topo = graphs.periodic(graphs.thesis_ch3_switching()) if len(x0) == 4 else graphs.ring(len(x0))
    return mpc, topo, x0


def demo_command(args: argparse.Namespace) -> int:
    """``dmpc fleet demo``: :func:`~dmpc.runtime.run_fleet` on a built-in team, with latencies and ages."""
    from ..options import TeamOptions
    from ..scheduler import simulate
    from .launch import run_fleet
    from .options import FleetOptions

    ctrl, topo, x0 = _demo_team(args)
    faults = _parse_faults(args.crash, args.stall)
    _quiet_zenoh()
    fleet = FleetOptions(mode=args.mode, period=args.period, timeout=args.timeout, faults=faults)
    res = run_fleet(ctrl, topo, x0, args.steps, TeamOptions(max_age=args.max_age, solver=args.solver), fleet)
    runtime = res.meta["runtime"]
    print(f"{type(res).__name__} ({res.kind}): processes: {runtime['processes']}  "
          f"wall: {runtime['wall_seconds']:.2f} s  completed: {res.extras['completed'].tolist()}")  # fmt: skip
    rows = [("all", res.latency_summary())] + [(str(i), res.latency_summary(i)) for i in range(len(x0))]
    keys = list(rows[0][1])
    print("agent " + " ".join(f"{k:>17}" for k in keys))
    for who, stats in rows:
        print(f"{who:>5} " + " ".join(f"{stats[k]:17.3f}" for k in keys))
    print(ages_line(res))
    print("final outputs:", np.round(res.y[-1], 6).tolist())
    if args.compare:
        ref = simulate(ctrl, topo, x0, args.steps, TeamOptions(solver=args.solver))
        print(f"max |x_runtime - x_simulate| = {float(np.nanmax(np.abs(res.x - ref.x))):.3e}")
    if args.out:
        print("saved to", res.save(args.out))
    return 0


def _report(res: Any) -> None:
    """Print what ``dmpc fleet up`` recorded: completion, stops, merges, ages, refusals, security."""
    completed = res.extras["completed"].tolist()
    runtime: Mapping[str, Any] = res.meta.get("runtime", {})
    recorder: Mapping[str, Any] = res.meta.get("recorder", {})
    print(f"fleet {res.meta.get('label')!r} (run {runtime.get('run')}): {type(res).__name__}, completed {completed}")
    security = runtime.get("security") or {}
    if security.get("insecure"):
        print("warning: this run was INSECURE (insecure = true)", file=sys.stderr)
    if runtime.get("stopped"):
        print("stopped early:", json.dumps(runtime["stopped"]))
    if runtime.get("merged_from_agent_files"):
        print("steps the recorder missed, merged from the agents' own record files:",
              json.dumps(runtime["merged_from_agent_files"]))  # fmt: skip
    if recorder.get("unrecorded"):
        print("steps nobody recorded:", json.dumps({k: len(v) for k, v in recorder["unrecorded"].items()}),
              file=sys.stderr)  # fmt: skip
    if "age_steps" not in res.extras:
        print("dmpc fleet up: the recorder holds no step record of any agent; see the logs", file=sys.stderr)
        return
    print(ages_line(res))
    refused = recorder.get("refused") or {}
    if any(runtime.get("refused", {}).values()) or refused:
        print("refused messages:", json.dumps({"agents": runtime.get("refused"), "recorder": refused}))


def ages_line(res: Any) -> str:
    """One line on the ages of the neighbour states the agents used (``SimulationResult.age_histogram``)."""
    hist = res.age_histogram()
    total = sum(hist.values())
    return (f"neighbour states used, by age in steps (0: sent at the same step; none: nothing had arrived): "
            f"{hist}, {total} in all (one per agent, in-neighbour and step)")  # fmt: skip


def is_program() -> bool:
    """Whether this process is the ``dmpc`` command itself (not a library call of :func:`dmpc.cli.main`)."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    if spec is not None and spec.name in ("dmpc.cli", "dmpc.runtime.__main__"):
        return True
    return Path(sys.argv[0]).name == "dmpc" if sys.argv and sys.argv[0] else False


def fast_exit(code: int) -> None:
    """End the program now, with ``code``, skipping the interpreter's teardown.

    Every file of a member or a launch is written (atomically) and closed, and the Zenoh session is closed,
    before this is called.  What is skipped is the teardown of numpy, SciPy, CasADi and the Zenoh runtime,
    which costs a few tenths of a CPU second per process: on a loaded 2-core machine, seconds of wall time
    between the last file written and the process gone, for each member of a fleet and its launcher.
    """
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(int(code))
