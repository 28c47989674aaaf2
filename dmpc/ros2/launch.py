"""``dmpc ros2 up``: every agent, the leader and the recorder of a ROS 2 fleet on this machine (and ``--sim`` robots).

:func:`ros2_up` starts, each in its own process (the runtime's
:class:`~dmpc.runtime.launch.Supervisor`: own session, own log, always reaped):

- with ``sim=True``, one simulated robot per member at its ``x0``
  (``dmpc ros2 robot NS --fleet FILE``: the Gazebo-ROS role);
- the recorder (``dmpc ros2 record FILE --out DIR``), the leader and every agent
  (``dmpc ros2 agent FILE --id K``), all with the run's identity.

Each member says when it is ready (its robot answered, its topics are
discovered); then the launcher writes the start file (the grid origin ``t0`` a
moment ahead, on a multiple of ``T``) and every member starts on it.  At the
end, or on ``SIGINT``/``SIGTERM``, the agents and the leader stop first (their
robots' last commands are zero Twists), then the recorder (it saves the bag and
the result), then the simulated robots: every process has exited within
:data:`STOP_WITHIN` seconds.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import time
import uuid
from pathlib import Path
from typing import Any

from ..errors import DMPCError, ParameterError
from ..results import SimulationResult, load
from ..runtime.launch import Supervisor, _Progress
from .member import START_MARGIN, fleet_period, write_json

__all__ = ["STOP_WITHIN", "UNSECURED", "LaunchError", "ros2_up"]

#: Seconds within which every process of ``dmpc ros2 up`` has exited after ``SIGINT``/``SIGTERM``.
STOP_WITHIN = 15.0
#: What ``dmpc ros2 up`` says at start.
UNSECURED = ("DDS traffic is unsecured (no DDS Security / SROS2): any participant on ROS domain {domain} of this "
             "network can read the fleet's topics and command its robots")  # fmt: skip


class LaunchError(DMPCError, RuntimeError):
    """A member of ``dmpc ros2 up`` failed (the message holds the end of its log)."""


def _pose(values: Any) -> str:
    return ",".join(repr(float(v)) for v in values)


def ros2_up(path: str | Path, *, steps: int | None = None, out: str | Path | None = None, sim: bool = False,
            physics: str = "kinematic", overwrite: bool = False, progress: bool | None = None,
            python: str = sys.executable, ready_timeout: float | None = None,
            say: Any = print) -> SimulationResult:  # fmt: skip
    """Run a ROS 2 fleet file on this machine and return the recorded result (``dmpc.load(out / "record")``).

    Parameters
    ----------
    path : path
        The fleet file (with a ``[ros2]`` table).
    steps : int, optional
        Overrides the file's steps.
    out : path, optional
        The bag directory (default ``results/ros2/<name>``).
    sim : bool
        Also start one simulated robot per member.
    physics : {"kinematic", "mujoco"}
        The simulated robots' physics.
    overwrite : bool
        Replace a run already in ``out``.
    progress : bool, optional
        Show the steps reached (default: yes; redrawn on a terminal, else a line every 2 s).
    python : str
        Interpreter of the members.
    ready_timeout : float, optional
        Seconds for every member to be ready (default: the start timeout + 60 s of start-up).
    say : callable
        Where the start-up notice goes.

    Raises
    ------
    ParameterError
        No ``[ros2]`` table, or ``out`` holds a run and ``overwrite`` is false.
    LaunchError
        A member failed (its log's end is in the message: e.g. a robot that never appeared).
    KeyboardInterrupt
        On ``SIGINT``/``SIGTERM``, after every process stopped and the recorder saved.
    """
    from ..runtime.fleetfile import load_fleet
    from .discovery import domain_from_env

    fleet = load_fleet(path, steps=steps)
    settings = fleet.ros2
    if settings is None:
        raise ParameterError(f"{path} has no [ros2] table: `dmpc ros2 up` runs ROS 2 fleets (see docs/ros2.md)")
    period = fleet_period(fleet.team, settings, fleet.rate)
    outdir = Path(out) if out is not None else Path("results") / "ros2" / fleet.name
    if outdir.exists() and not overwrite:
        raise ParameterError(f"{outdir} exists; pass overwrite=True (--overwrite) or another --out")
    domain = settings.domain if settings.domain is not None else domain_from_env()
    say("dmpc ros2 up: " + UNSECURED.format(domain=domain))
    # The bag appears at `outdir` when the recorder closes it: until then the logs and the members' ready and
    # start files live in a sibling work folder, and the logs move into the bag folder at the end.
    work = outdir.parent / f".{outdir.name}.run"
    shutil.rmtree(work, ignore_errors=True)
    logs, state = work / "logs", work / "state"
    logs.mkdir(parents=True)
    state.mkdir()
    run_id = f"{fleet.name}-{uuid.uuid4().hex[:12]}"
    start = state / "start.json"
    base = [python, "-m", "dmpc.cli", "ros2"]
    file = str(Path(path))
    common = ["--run-id", run_id, "--steps", str(fleet.steps)]
    sup = Supervisor(logs)
    robots = [f"robot-{m.namespace}" for m in settings.members()] if sim else []
    members = [f"agent-{i}" for i in range(fleet.team.N)] + (["leader"] if settings.leader is not None else [])
    show = _Progress(state / "progress.json", fleet.name, fleet.steps, progress)
    interrupted = False
    t_launch = time.time()
    try:
        for m, name in zip(settings.members(), robots):
            sup.spawn(name, [*base, "robot", m.namespace, "--fleet", file, f"--x0={_pose(m.x0)}", "--physics", physics])
        sup.spawn("recorder", [*base, "record", file, "--out", str(outdir), *common, "--ready",
                               str(state / "recorder.ready"), *(["--overwrite"] if overwrite else [])])  # fmt: skip
        for name in members:
            who = "leader" if name == "leader" else name.split("-")[1]
            sup.spawn(name, [*base, "agent", file, "--id", who, *common, "--start", str(start), "--ready",
                             str(state / f"{name}.ready")])  # fmt: skip
        _await_ready(
            sup,
            state,
            ["recorder", *members],
            robots,
            ready_timeout if ready_timeout is not None else settings.start_timeout + 60.0,
        )
        t0 = math.ceil((time.time() + START_MARGIN) / period) * period
        write_json(start, {"t0": t0, "run_id": run_id})
        sup.wait(members, time.monotonic() + fleet.steps * period + settings.start_timeout + 30.0, show.tick)
        if not sup.wait(["recorder"], time.monotonic() + settings.watchdog + 20.0, show.tick):
            sup.terminate(["recorder"], 10.0)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        # In this order on every way out: the agents and the leader (zero Twists, then exit), the recorder
        # (it saves the bag and the result), the simulated robots; whatever still runs is killed.
        sup.terminate(members, 5.0)
        sup.terminate(["recorder"], 5.0)
        sup.terminate(robots, 2.0)
        sup.close()
        show.close()
    codes = sup.codes()
    summary = {"exit_codes": codes, "wall_seconds": time.time() - t_launch, "interrupted": interrupted,
               "run_id": run_id}  # fmt: skip
    (logs / "launch.json").write_text(json.dumps(summary, indent=2))
    if outdir.is_dir():
        shutil.rmtree(outdir / "logs", ignore_errors=True)
        shutil.move(str(logs), str(outdir / "logs"))
        shutil.rmtree(work, ignore_errors=True)
        sup.workdir = outdir / "logs"
    if interrupted:
        raise KeyboardInterrupt
    failed = [f"{n} exited with code {codes[n]}; end of its log:\n{sup.log(n)}" for n in ["recorder", *members]
              if codes.get(n) not in (0, None)]  # fmt: skip
    if failed:
        raise LaunchError(failed[0])
    if not (outdir / "record").exists():
        raise LaunchError(f"the recorder saved no result; end of its log:\n{sup.log('recorder')}")
    return load(outdir / "record")


def _await_ready(sup: Supervisor, state: Path, names: list[str], robots: list[str], timeout: float) -> None:
    """Wait until every member of ``names`` wrote its ready file; a member or robot that exits first is an error."""
    deadline = time.monotonic() + timeout
    while True:
        missing = [n for n in names if not (state / f"{n}.ready").exists()]
        if not missing:
            return
        dead = [n for n in [*names, *robots] if sup.procs[n].poll() is not None]
        if dead:
            n = dead[0]
            raise LaunchError(f"{n} exited (code {sup.procs[n].returncode}) before the start; end of its log:\n"
                               f"{sup.log(n)}")  # fmt: skip
        if time.monotonic() > deadline:
            raise LaunchError(f"members {missing} were not ready within {timeout:g} s; end of {missing[0]}'s log:\n"
                               f"{sup.log(missing[0])}")  # fmt: skip
        time.sleep(0.05)
