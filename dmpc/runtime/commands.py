"""The ``dmpc fleet`` and ``dmpc agent`` commands (wired into :mod:`dmpc.cli`).

::

    dmpc fleet up FILE [--mode lockstep|free] [--steps K] [--out DIR]   # every agent and a recorder, here
    dmpc agent FILE --id K [--checkpoint PATH] [--resume]               # one agent: what a robot runs
    dmpc agent FILE --id leader                                         # the leader's publisher
    dmpc fleet record FILE --out DIR                                    # the recorder alone
    dmpc fleet keys FILE [--out DIR]                                    # the fleet's credentials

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

from ..errors import ParameterError

__all__ = ["agent_command", "endpoint_overrides", "fleet_command", "is_program"]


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
    """``dmpc fleet up | record | keys``."""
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
    print("message ages (steps: count):", res.age_histogram())
    refused = recorder.get("refused") or {}
    if any(runtime.get("refused", {}).values()) or refused:
        print("refused messages:", json.dumps({"agents": runtime.get("refused"), "recorder": refused}))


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
