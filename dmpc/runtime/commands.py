"""The ``dmpc fleet`` and ``dmpc agent`` commands (wired into :mod:`dmpc.cli`).

::

    dmpc fleet up FILE [--mode lockstep|free] [--steps K] [--out DIR]   # every agent and a recorder, here
    dmpc agent FILE --id K [--checkpoint PATH] [--resume]               # one agent: what a robot runs
    dmpc agent FILE --id leader                                         # the leader's publisher
    dmpc fleet record FILE --out DIR                                    # the recorder alone
    dmpc fleet keys FILE [--out DIR]                                    # the fleet's credentials

Every command on a fleet file whose credentials exist uses them (TLS with
mutual authentication, access control, signed messages), on loopback too.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

__all__ = ["agent_command", "fleet_command"]


def _quiet_zenoh() -> None:
    import zenoh

    from ..transports.zenoh import ZENOH_LOG

    zenoh.init_log_from_env_or(ZENOH_LOG)


def agent_command(args: argparse.Namespace) -> int:
    """``dmpc agent FILE --id K``: run one member of the fleet file in this process."""
    from .fleetfile import load_fleet
    from .node import run_member

    _quiet_zenoh()
    fleet = load_fleet(args.file, mode=args.mode, steps=args.steps)
    member = int(args.member) if str(args.member).isdigit() else str(args.member)
    if member == "recorder":
        print("dmpc agent: use `dmpc fleet record FILE --out DIR` for the recorder", file=sys.stderr)
        return 2
    cfg = fleet.member_config(member, checkpoint=args.checkpoint, resume=args.resume, record=args.record)
    run_member(cfg)
    return 0


def fleet_command(args: argparse.Namespace) -> int:
    """``dmpc fleet up | record | keys``."""
    from .fleetfile import load_fleet

    if args.fleet_command == "keys":
        from .security import create_keys

        fleet = load_fleet(args.file)
        target = args.out if args.out is not None else fleet.keys
        manifest = create_keys(target, fleet.hosts(), fleet=fleet.name, overwrite=args.overwrite)
        print(f"credentials of fleet {fleet.name!r} for {', '.join(fleet.hosts())} -> {manifest.parent}")
        if args.out is not None and Path(args.out).resolve() != fleet.keys.resolve():
            print(f"note: the fleet file reads its credentials from {fleet.keys}; set [security] keys to use these")
        return 0
    _quiet_zenoh()
    if args.fleet_command == "record":
        from .recorder import run_recorder

        fleet = load_fleet(args.file, mode=args.mode, steps=args.steps)
        saved = run_recorder(fleet.member_config("recorder", out=args.out, overwrite=args.overwrite))
        print(f"recorded fleet {fleet.name!r} -> {saved}")
        return 0
    from .launch import fleet_up

    def interrupt(*_: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)  # `kill` stops the fleet as Ctrl-C does: no member is left running
    try:
        res = fleet_up(args.file, mode=args.mode, steps=args.steps, out=args.out, overwrite=args.overwrite,
                       progress=args.progress)  # fmt: skip
    except KeyboardInterrupt:
        print("dmpc fleet up: interrupted; the members stopped and the recorder saved what it had", file=sys.stderr)
        return 130
    completed = res.extras["completed"].tolist()
    print(f"fleet {res.meta.get('label')!r}: {type(res).__name__}, completed {completed}")
    runtime = res.meta.get("runtime", {})
    if runtime.get("stopped"):
        print("stopped early:", json.dumps(runtime["stopped"]))
    if runtime.get("merged_from_agent_files"):
        print("steps the recorder missed, merged from the agents' own record files:",
              json.dumps(runtime["merged_from_agent_files"]))  # fmt: skip
    if "age_steps" not in res.extras:
        print("dmpc fleet up: the recorder holds no step record of any agent; see the logs", file=sys.stderr)
        return 1
    print("message ages (steps: count):", res.age_histogram())
    refused = res.meta.get("recorder", {}).get("refused") or {}
    if any(runtime.get("refused", {}).values()) or refused:
        print("refused messages:", json.dumps({"agents": runtime.get("refused"), "recorder": refused}))
    return 0
