"""Launch a fleet: one OS process per agent (and the leader) and a recorder, collected into one result.

:func:`run_fleet` takes what :func:`dmpc.simulate` takes (any controllers,
topology, initial states and the options a decentralised team can honour),
validates it all with :func:`~dmpc.scheduler.build_team` before any process
starts, writes one JSON config per member, starts each as ``dmpc fleet
member CONFIG`` (a separate interpreter that rebuilds the team
and steps its own agent with the same :class:`~dmpc.scheduler.Scheduler`),
and waits for all of them within a deadline.  The recorder
(:mod:`~dmpc.runtime.recorder`) hears every agent's step records and saves
the result of the team's kind (a
:class:`~dmpc.controllers.nmpc.result.UnicycleResult` for unicycle NMPC
agents, a :class:`~dmpc.results.SimulationResult` for linear ones), with the
communication statistics in ``extras``.  A member that dies does not stop the
others.  Whatever is still running at the end is killed.

:func:`fleet_up` does the same from a fleet file (:mod:`~dmpc.runtime.fleetfile`):
``dmpc fleet up FILE`` starts ``dmpc agent FILE --id K`` for every agent and
``dmpc fleet record FILE`` (:mod:`~dmpc.runtime.commands`, which also holds ``dmpc fleet demo``:
:func:`run_fleet` on a built-in team from the command line).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..controllers import Controller
from ..errors import ParameterError
from ..messages import LEADER
from ..options import TEAM_OPTIONS, TeamOptions, merge_legacy
from ..results import SimulationResult, load
from ..scheduler import Team, build_team, warn_fallbacks
from ..strategies import PerAgent
from ..transports.zenoh import RECORDER, check_run_id, free_port_block, new_run_id
from ..validation import positive_float, positive_int
from .node import MemberConfig, check_spec, team_spec
from .options import FLEET_OPTIONS, FleetOptions
from .supervisor import AGENT_GRACE, RECORDER_GRACE, FleetError, StopRequest, Supervisor, last_error

__all__ = ["COMMUNICATION", "FleetError", "Supervisor", "check_spec", "fleet_up", "member_label", "run_fleet"]

#: Communication arrays of a runtime result, in ``extras`` (besides the controllers' own fields).
COMMUNICATION = ("age_steps", "age_seconds", "transit", "leader_age", "step_time", "lag", "wait_time", "timed_out",
                 "refused", "completed")  # fmt: skip

_FAULT_KEYS = ("crash_at", "stall_at", "stall_seconds")


# ---------------------------------------------------------------------- validation
def _refuse(
    channel: object, disturbance: object, plant: object, strategy: object, hooks: Sequence[Any], solver: object
) -> None:
    """Refuse the options of :func:`dmpc.simulate` that a decentralised runtime cannot honour."""
    why = []
    if channel is not None:
        why.append("channel= (the links are real Zenoh links: losses and delays come from the network and faults=)")
    if disturbance is not None:
        why.append("disturbance= (it is a function of every agent's state; each process knows only its own)")
    if plant is not None:
        why.append("plant= (a team plant moves every agent at once; each process moves its own agent with its "
                   "controller's plant)")  # fmt: skip
    per_agent = strategy is None or (isinstance(strategy, str) and strategy == "per-agent") or \
        isinstance(strategy, PerAgent)  # fmt: skip
    if solver == "batched" or not per_agent:
        why.append("strategy= / solver='batched' (the deprecated spelling of strategy='batched'): every process "
                   "decides for its own agent alone, as PerAgent does")  # fmt: skip
    if hooks:
        why.append("hooks= (the decisions happen in the member processes, not in this one)")
    if why:
        raise ParameterError("run_fleet cannot honour " + "; ".join(why))


def _faults(faults: Mapping[int, Mapping[str, Any]] | None, N: int) -> dict[int, dict[str, Any]]:
    out: dict[int, dict[str, Any]] = {}
    if faults is not None and not isinstance(faults, Mapping):
        raise ParameterError(f"faults must be a mapping {{agent: {{'crash_at': k, ...}}}}, got {faults!r}")
    for agent, fault in (faults or {}).items():
        i = positive_int("faults agent", agent, minimum=0, maximum=N - 1)
        unknown = sorted(set(fault) - set(_FAULT_KEYS))
        if unknown:
            raise ParameterError(f"faults[{i}] has unknown keys {unknown}; use {', '.join(_FAULT_KEYS)}")
        cfg: dict[str, Any] = {}
        for key in ("crash_at", "stall_at"):
            if key in fault:
                cfg[key] = positive_int(f"faults[{i}][{key!r}]", fault[key], minimum=0)
        if "stall_seconds" in fault:
            cfg["stall_seconds"] = positive_float(f"faults[{i}]['stall_seconds']", fault["stall_seconds"], strict=False)
        out[i] = cfg
    return out


# ---------------------------------------------------------------------- processes
def _member_cmd(python: str, config: MemberConfig, workdir: Path, name: str) -> list[str]:
    path = workdir / f"{name}.json"
    path.write_text(json.dumps(config.to_dict(), allow_nan=True))
    return [python, "-m", "dmpc.cli", "fleet", "member", str(path)]


def _finish_recorder(sup: Supervisor, grace: float, stop: StopRequest | None = None) -> None:
    """Let the recorder save on its own (it stops once every agent finished or went silent), else stop it."""
    if not sup.wait(["recorder"], time.monotonic() + grace, stop=stop):
        sup.terminate(["recorder"], RECORDER_GRACE, stop)


#: Seconds a member's early exit is held before it counts as a start failure (the recorder's progress file,
#: written every 0.2 s, may not show yet that the fleet had started).
START_GRACE = 3.0


def _start_watch(sup: Supervisor, progress: Path, members: Sequence[str], label: Callable[[str], str], name: str,
                 injected: set[str] = frozenset()) -> Callable[[], None]:  # type: ignore[assignment]  # fmt: skip
    """Return a tick that raises :class:`FleetError` when a member fails before the fleet has started.

    The fleet has started once the recorder holds the start record of any agent: an agent publishes it
    after the start handshake, which completes for every member at once.  Before that, a member that exits
    with an error, is killed, or exits quietly means the others would wait out their start handshake: the
    launch ends, naming it, once the exit is :data:`START_GRACE` seconds old and the fleet has still not
    started.  Members in ``injected`` (``faults=`` crashes) are not watched.
    """
    state: dict[str, Any] = {"started": False, "exits": {}}

    def tick() -> None:
        if state["started"]:
            return
        try:
            started = json.loads(progress.read_text()).get("started", [])
        except (OSError, ValueError, AttributeError):
            started = []
        if started:
            state["started"] = True
            return
        codes = sup.codes()
        now = time.monotonic()
        for member in [*members, "recorder"]:
            code = codes.get(member)
            if code is None or member in injected:
                continue
            if now - state["exits"].setdefault(member, now) < START_GRACE:
                continue
            who = label(member)
            if code > 0:
                why = f"{who}: {last_error(sup.log(member))}"
            elif code < 0:
                why = f"{who} was killed by signal {-code}"
            else:
                why = f"{who} exited before the fleet started"
            raise FleetError(f"fleet {name!r} did not start: {why} (logs in {sup.workdir})")

    return tick


def _collect(out: Path, rec_cfg: MemberConfig, team: Team, files: Mapping[int, Path], t_launch: float, *,
             recorder_code: int | None, merge: bool, save: bool, mcap: bool) -> SimulationResult:  # fmt: skip
    """Return the run's result: the recorder's, filled from the agents' own files.

    When the recorder saved none (it died), the result is assembled from its journal and those files,
    and saved to ``out / "record"``.
    """
    from .recorder import merge_agent_files, result_from_journal, write_mcap

    record, journal = out / "record", out / "journal.jsonl"
    fresh = {i: p for i, p in files.items() if p.exists() and p.stat().st_mtime >= t_launch - 1.0}
    mcap_path = out / "run.mcap" if mcap else None
    if record.exists():
        res = load(record)
        if not merge:
            return res
        merged_res, merged = merge_agent_files(res, team, journal, fresh, mcap=mcap_path)
        if merged and save:
            merged_res.save(record, overwrite=True)
        return merged_res
    why = f"recorder killed by signal {-recorder_code}" if (recorder_code or 0) < 0 else \
        f"recorder exited with code {recorder_code} without saving"  # fmt: skip
    res, builder = result_from_journal(rec_cfg, why)
    if mcap_path is not None:
        from .recorder import _mcap_info

        write_mcap(builder, mcap_path, _mcap_info(res.meta))
    res, _ = merge_agent_files(res, team, journal, fresh, mcap=mcap_path)
    res.save(record, overwrite=True)
    warnings.warn(f"the recorder saved no result ({why}): the result in {record} was assembled from its journal and "
                  "the agents' own record files; meta['recorder'] and the 'unrecorded' steps say what is missing",
                  RuntimeWarning, stacklevel=3)  # fmt: skip
    return res


# ---------------------------------------------------------------------- launcher
def run_fleet(
    controllers: Controller | Sequence[Controller],
    topology: object,
    x0: object,
    steps: int,
    options: TeamOptions | Mapping[str, Any] | None = None,
    fleet: FleetOptions | Mapping[str, Any] | None = None,
    *,
    label: str = "",
    seed: int | None = None,
    **legacy: Any,
) -> SimulationResult:
    """Run a team as one OS process per agent exchanging messages over Zenoh.

    Every process runs the step of :func:`dmpc.simulate` for its own agent,
    so in ``"sync"`` mode without faults the result equals
    ``dmpc.simulate(controllers, topology, x0, steps, **same_options)``.
    A recorder process (:mod:`~dmpc.runtime.recorder`) hears every agent's
    step records and writes the result; an agent that dies (killed, or
    ``faults=``) does not stop the others, and the result says where it stopped.

    Parameters
    ----------
    controllers : Controller or sequence of N Controllers
        As :func:`dmpc.simulate` (any kinds, mixed too); each must be rebuilt
        exactly by :func:`dmpc.controllers.build` from its ``describe()``.
    topology : Topology, (N, N) array or sequence of (N, N) arrays
        As :func:`dmpc.simulate`; each process follows the same schedule.
    x0 : array_like, shape (N, n), or sequence of N vectors
        Initial states.
    steps : int
        Steps to run (>= 1).
    options : TeamOptions or mapping, optional
        As :func:`dmpc.simulate` (``solver_settings`` must be JSON-able; the leader a constant, an
        importable module-level function ``t -> value`` that each process imports, or a
        :class:`~dmpc.runtime.node.UnicycleLeader`, whose messages a leader process publishes).  The
        options a decentralised runtime cannot honour are refused: ``disturbance``, ``plant``,
        ``solver="batched"`` (the deprecated spelling of ``strategy="batched"``).
    fleet : FleetOptions or mapping, optional
        Timing (``mode``, ``period``, ``timeout``), ``faults``, ports, handshake deadlines,
        credentials and processes (:class:`~dmpc.runtime.options.FleetOptions`).
    label, seed
        As :func:`dmpc.simulate`.
    **legacy
        The fields of :class:`~dmpc.options.TeamOptions` and :class:`~dmpc.runtime.options.FleetOptions`
        as keywords (deprecated: a :class:`DeprecationWarning` names ``options=`` or ``fleet=``); the
        in-process options of :func:`dmpc.simulate` (``channel``, ``strategy``, ``hooks``) are refused.

    Returns
    -------
    SimulationResult
        Of the class of the team's kind (as :func:`dmpc.simulate`), with
        ``extras["age_steps"]``, ``extras["age_seconds"]``,
        ``extras["transit"]`` (steps, N, N): ``k - step``, wall seconds since
        publication, and transit time of the message of ``j`` that ``i``
        collected at ``k`` (``nan`` where ``j`` was not a source, ``inf``
        where nothing had arrived); ``extras["leader_age"]``,
        ``extras["step_time"]``, ``extras["lag"]`` (seconds each step started after its slot
        ``t0 + k * period``; ``nan`` without a period), ``extras["wait_time"]``,
        ``extras["timed_out"]`` (steps, N); ``extras["refused"]`` (steps, N,
        len(REFUSALS)) messages refused per reason; ``extras["completed"]``
        (N,) the step each agent stopped at (``steps`` when it ran them all);
        ``meta["runtime"]`` and ``meta["recorder"]``.

    Raises
    ------
    ParameterError, DimensionError, GraphError
        Invalid team or options (before any process starts).
    FleetError
        If a member failed with an error (not killed; its error is quoted), or before the fleet started.
    """
    # What only dmpc.simulate honours is refused first, whether given as an (old) keyword or in options=.
    _refuse(legacy.get("channel"), legacy.get("disturbance"), legacy.get("plant"), legacy.get("strategy"),
            legacy.get("hooks", ()), legacy.get("solver"))  # fmt: skip
    for name in ("channel", "strategy", "hooks"):
        legacy.pop(name, None)
    team_legacy = {k: legacy.pop(k) for k in list(legacy) if k in TEAM_OPTIONS}
    opts = merge_legacy("run_fleet", TeamOptions, options, team_legacy, accepted=_RUN_FLEET_ARGS + FLEET_OPTIONS)
    fopts = merge_legacy("run_fleet", FleetOptions, fleet, legacy, accepted=_RUN_FLEET_ARGS + TEAM_OPTIONS,
                         argument="fleet")  # fmt: skip
    _refuse(None, opts.disturbance, opts.plant, None, (), opts.solver)
    steps = positive_int("steps", steps)
    mode, period, timeout = fopts.mode, fopts.period, fopts.timeout
    if mode == "async" and period is None:
        raise ParameterError(f"mode='async' needs a positive period (seconds per step), got {period!r}")
    start_timeout, finish_timeout, run_timeout = fopts.start_timeout, fopts.finish_timeout, fopts.run_timeout
    step_window, host, auth, keys, insecure = fopts.step_window, fopts.host, fopts.auth, fopts.keys, fopts.insecure
    team = build_team(controllers, topology, x0, opts)
    N = team.N
    leader = opts.leader
    spec = check_spec(team, team_spec(team, leader=leader, solver=opts.solver, solver_settings=opts.solver_settings,
                                      exchange=opts.exchange, collision_graph=opts.collision_graph,
                                      estimate_disturbance=opts.estimate_disturbance))  # fmt: skip
    fault_cfg = _faults(fopts.faults, N)
    security = None
    if keys is not None and insecure:
        raise ParameterError("keys= and insecure=True contradict each other: give one")
    from .security import Credentials, create_keys

    if keys is not None:
        Credentials(keys, "recorder")  # the directory holds a fleet's credentials
        security = {"keys": str(Path(keys).resolve()), "auth": auth}
    elif insecure:
        warnings.warn("run_fleet with FleetOptions(insecure=True): the members run without TLS, access control or "
                      "message authentication; anyone who can reach their ports can read and steer them",
                      RuntimeWarning, stacklevel=2)  # fmt: skip
    base_port = free_port_block(N + 2, host) if fopts.base_port is None else fopts.base_port
    if run_timeout is None:
        # Worst case: every synchronous step times out; 30 s cover interpreter start-up and imports.
        run_timeout = start_timeout + finish_timeout + steps * ((period or 0.0) + (timeout if mode == "sync" else 0.0))
        run_timeout += 30.0

    own_dir = fopts.workdir is None
    tmp = tempfile.TemporaryDirectory(prefix="dmpc-fleet-") if own_dir else None
    wd = Path(tmp.name if tmp else fopts.workdir)  # type: ignore[arg-type]
    python = fopts.python
    wd.mkdir(parents=True, exist_ok=True)
    run = new_run_id(label or "run")
    try:
        if keys is None and not insecure:  # secured by default: credentials of this run only, in its workdir
            ephemeral = wd / f".keys-{run}"
            members = {str(i): host for i in range(N)} | {"leader": host, "recorder": host}
            create_keys(ephemeral, members, fleet=run, days=1)
            security = {"keys": str(ephemeral.resolve()), "auth": auth, "fleet": run}
        common = {
            "team": spec, "steps": steps, "base_port": base_port, "mode": mode, "period": period, "timeout": timeout,
            "start_timeout": start_timeout, "finish_timeout": finish_timeout, "host": host, "recorder": True,
            "security": security, "step_window": step_window, "run": run, "parent": os.getpid(),
        }  # fmt: skip
        lead_meta = None if leader is None else (repr(leader) if callable(leader) else np.asarray(leader).tolist())
        collision_graph = opts.collision_graph
        meta = {"label": label, "seed": seed, "tol": opts.tol, "leader": lead_meta,
                "collision_graph": collision_graph if collision_graph is None or isinstance(collision_graph, str)
                else np.asarray(collision_graph).tolist()}  # fmt: skip
        sup = Supervisor(wd)
        names = [f"agent_{i}" for i in range(N)] + (["leader"] if team.leader is not None else [])
        files = {i: wd / f"agent_{i}.npz" for i in range(N)}  # each agent's own record, for what the recorder misses
        for path in files.values():
            path.unlink(missing_ok=True)  # an earlier run's, in a reused workdir
        injected = {f"agent_{i}" for i, f in fault_cfg.items() if "crash_at" in f}
        t_launch = time.time()
        rec_cfg = MemberConfig(role="recorder", member=RECORDER, out=str(wd / "recorder"), meta=meta, **common)
        try:
            sup.spawn("recorder", _member_cmd(python, rec_cfg, wd, "recorder"))
            for i in range(N):
                cfg = MemberConfig(role="agent", member=i, record=str(files[i]), **common, **fault_cfg.get(i, {}))
                sup.spawn(f"agent_{i}", _member_cmd(python, cfg, wd, f"agent_{i}"))
            if team.leader is not None:
                sup.spawn("leader", _member_cmd(python, MemberConfig(role="leader", member=LEADER, **common), wd,
                                                "leader"))  # fmt: skip
            deadline = time.monotonic() + run_timeout
            watch = _start_watch(sup, wd / "recorder" / "progress.json", names,
                                 lambda n: n.replace("agent_", "agent "), label or "run", injected)  # fmt: skip
            try:
                on_time = sup.wait(names, deadline, watch)  # else the run timed out: the ones left are stopped
            except FleetError:
                sup.stop(names)
                raise
            sup.terminate(names, AGENT_GRACE)
            _finish_recorder(sup, finish_timeout + 15.0)
        finally:
            sup.close()
        wall = time.time() - t_launch
        failed = sup.failed(names, injected)
        if failed:
            raise FleetError(
                f"{failed[0].replace('agent_', 'agent ')} failed: {last_error(sup.log(failed[0]))} "
                f"(exit code {sup.procs[failed[0]].returncode}); end of its log:\n{sup.log(failed[0])}"
            )
        res = _collect(wd / "recorder", rec_cfg, team, files, t_launch, recorder_code=sup.procs["recorder"].returncode,
                       merge=True, save=not own_dir, mcap=False)  # fmt: skip
    finally:
        if tmp is not None:
            tmp.cleanup()
    runtime = res.meta.setdefault("runtime", {})
    ready = runtime.get("t_ready") or [None] * N
    runtime.update({
        "host": host, "base_port": base_port, "faults": {str(i): f for i, f in fault_cfg.items()},
        "exit_codes": [sup.procs[f"agent_{i}"].returncode for i in range(N)],
        "leader_exit_code": sup.procs["leader"].returncode if "leader" in sup.procs else None,
        "recorder_exit_code": sup.procs["recorder"].returncode, "wall_seconds": wall, "processes": len(names),
        "handshake_seconds": [None if r is None else float(r - t_launch) for r in ready],
    })  # fmt: skip
    _check_recorded(res, [on_time and runtime["exit_codes"][i] == 0 for i in range(N)])
    warn_fallbacks(res, opts.fallback_warning)
    return res


#: The parameters of :func:`run_fleet` besides its options (for the did-you-mean of a misspelled keyword).
_RUN_FLEET_ARGS = ("options", "fleet", "label", "seed")


def _check_recorded(res: SimulationResult, finished: Sequence[bool]) -> None:
    """Warn when an agent ran to its end (exit code 0) but the result still lacks some of its steps.

    The launcher has already merged the agents' own record files (:func:`_merge`) for whatever the recorder
    did not hear, so this happens only when an agent's file is missing too (not written, or unreadable).
    ``meta["runtime"]["unrecorded_agents"]`` lists the agents whose result stops short of the end.
    """
    completed = res.extras["completed"]
    steps = len(res.status)
    short = [i for i, done in enumerate(finished) if done and int(completed[i]) < steps]
    holes = [i for i, done in enumerate(finished) if done and i not in short and bool(np.any(
             np.asarray(res.status)[:, i] == "unrecorded"))]  # fmt: skip
    if short:
        res.meta.setdefault("runtime", {})["unrecorded_agents"] = short
        held = {i: int(completed[i]) for i in short}
        warnings.warn(f"agents {short} ran to the end, but the result holds only {held} of their {steps} steps: "
                      "neither the recorder nor their own record files have the rest", RuntimeWarning,
                      stacklevel=3)  # fmt: skip
    if holes:
        warnings.warn(f"agents {holes} ran to the end, but steps of theirs are unrecorded (status 'unrecorded'): "
                      "neither the recorder nor their own record files have them", RuntimeWarning,
                      stacklevel=3)  # fmt: skip


def fleet_up(
    path: str | Path,
    *,
    mode: str | None = None,
    steps: int | None = None,
    out: str | Path | None = None,
    overwrite: bool = False,
    progress: bool | None = None,
    python: str = sys.executable,
    run_timeout: float | None = None,
    port_base: int | str | None = None,
    endpoints: Mapping[str, str] | None = None,
    run: str | None = None,
) -> SimulationResult:
    """Start every member of a fleet file on this machine, and a recorder; return the recorded result.

    Each agent (and the leader) runs as ``dmpc agent FILE --id K`` (what a
    robot runs), the recorder as ``dmpc fleet record FILE --out DIR``.  Before
    anything starts, ``out`` is locked (one launch at a time), every endpoint is
    checked to be free, and a secured fleet's credentials are checked, or created
    when there are none at all.  It stops at the end of the run, on Ctrl-C or
    ``SIGTERM`` (the agents stop between two steps, the recorder saves what it
    has), when a member fails before the fleet started (naming it), and leaves no
    process behind.  A recorder that died is replaced by its journal and the
    agents' own files.

    Parameters
    ----------
    path : path
        The fleet file (:mod:`~dmpc.runtime.fleetfile`).
    mode : {"lockstep", "free"}, optional
        Overrides the file's timing mode.
    steps : int, optional
        Overrides the file's number of steps.
    out : path, optional
        The recorder's output directory (``results/fleets/<name>`` by default):
        ``record`` (the result), ``journal.jsonl``, ``run.mcap`` (with
        ``[recorder] mcap = true``), the members' logs and state files.
    overwrite : bool
        Replace an earlier run in ``out``.
    progress : bool, optional
        Show each agent's step on standard error (default: yes; on a terminal one line redrawn, else a line
        every 2 s when it changes).
    python : str
        Interpreter of the members.
    run_timeout : float, optional
        Deadline for the whole run (default: a bound from the file's timeouts).
    port_base : int or "auto", optional
        Move every member's port (``--port-base``): agent ``i`` on ``port_base + i``, then the leader and
        the recorder; ``"auto"`` picks a block that is free on every member's host.
    endpoints : mapping of str to str, optional
        Move single members (``--endpoint NAME=HOST:PORT``), after ``port_base``.
    run : str, optional
        The run's identity (default: a fresh one, :func:`~dmpc.transports.zenoh.new_run_id`).

    Returns
    -------
    SimulationResult
        ``dmpc.load(<out>/record)``.

    Raises
    ------
    ParameterError
        An invalid fleet file, ``out`` already holds a run and ``overwrite`` is false, or another launch holds ``out``.
    EndpointInUseError
        An endpoint is taken (another run of the fleet?), one line per endpoint, before anything starts.
    CredentialError
        The credentials are partial or unusable, one line per fault, before anything starts.
    FleetError
        A member failed before the fleet started, or with an error (its error is quoted).
    KeyboardInterrupt
        On Ctrl-C or ``SIGTERM``, after the members have stopped and the recorder has saved.
    """
    from .fleetfile import load_fleet
    from .preflight import check_endpoints, prepare_credentials, warn_insecure
    from .recorder import lock_directory

    fleet = load_fleet(path, mode=mode, steps=steps, endpoints=endpoints,
                       port_base=None if port_base == "auto" else port_base)  # fmt: skip
    if port_base == "auto":
        names = list(fleet.endpoints)
        base = free_port_block(len(names), hosts=sorted({h for h in fleet.hosts().values()}))
        fleet = load_fleet(path, mode=mode, steps=steps, port_base=base, endpoints=endpoints)
    run = check_run_id(run, "--run") if run is not None else new_run_id(fleet.name)
    outdir = Path(out) if out is not None else Path("results") / "fleets" / fleet.name
    lock = lock_directory(outdir, ".launch.lock", "another `dmpc fleet up`")
    if (outdir / "record").exists() and not overwrite:
        raise ParameterError(f"{outdir} already holds a run; pass overwrite=True (--overwrite) or another --out")
    check_endpoints(fleet)
    if prepare_credentials(fleet, create=True):
        print(f"dmpc fleet up: created the credentials of fleet {fleet.name!r} in {fleet.keys}", file=sys.stderr)
    warn_insecure(fleet)
    logs = outdir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    (outdir / "state").mkdir(exist_ok=True)
    files = {i: outdir / "state" / f"agent-{i}.npz" for i in range(fleet.team.N)}  # each agent's own record
    for own in files.values():
        own.unlink(missing_ok=True)  # an earlier run's (with overwrite)
    if run_timeout is None:
        per_step = (fleet.period or 0.0) + (fleet.timeout if fleet.mode == "lockstep" else 0.0)
        run_timeout = fleet.start_timeout + fleet.finish_timeout + fleet.steps * per_step + 60.0
    base_cmd = [python, "-m", "dmpc.cli"]
    over = ["--mode", fleet.mode, "--steps", str(fleet.steps), "--run", run]
    for name, address in fleet.endpoints.items():
        over += ["--endpoint", f"{name}={address}"]
    file = str(Path(path))
    sup = Supervisor(logs)
    names = [member_label(i) for i in range(fleet.team.N)] + (["leader"] if fleet.team.leader is not None else [])
    show = _Progress(outdir / "progress.json", fleet.name, fleet.steps, progress)
    on_time, timeline = False, None
    t_launch = time.time()
    rec_cfg = fleet.member_config("recorder", out=outdir, overwrite=overwrite, run=run)
    start_failure = None
    with StopRequest() as stop:
        try:
            sup.spawn("recorder", [*base_cmd, "fleet", "record", file, "--out", str(outdir), *over,
                                   *(["--overwrite"] if overwrite else [])])  # fmt: skip
            for i in range(fleet.team.N):
                sup.spawn(member_label(i), [*base_cmd, "agent", file, "--id", str(i), *over, "--checkpoint",
                                            str(outdir / "state" / f"agent-{i}.json"),
                                            "--record", str(files[i])])  # fmt: skip
            if fleet.team.leader is not None:
                sup.spawn("leader", [*base_cmd, "agent", file, "--id", "leader", *over])
            watch = _start_watch(sup, outdir / "progress.json", names, lambda n: n.replace("agent-", "agent "),
                                 fleet.name)  # fmt: skip

            def tick() -> None:
                show.tick()
                watch()

            try:
                on_time = sup.wait(names, time.monotonic() + run_timeout, tick, stop)
            except FleetError as exc:
                start_failure = exc
            if stop or start_failure is not None:
                timeline = sup.stop(names, stop)
            else:
                sup.terminate(names, AGENT_GRACE, stop)  # the run timed out: the ones left are stopped
                _finish_recorder(sup, fleet.finish_timeout + 15.0, stop)
                if stop:
                    timeline = sup.stop(names, stop)
        finally:
            sup.close()
            show.close()
    interrupted = bool(stop)
    codes = sup.codes()
    recorder_code = codes.get("recorder")
    res = None
    if start_failure is None and not (interrupted and (outdir / "record").exists()):  # else nothing to assemble
        res = _collect(outdir, rec_cfg, fleet.team, files, t_launch, recorder_code=recorder_code,
                       merge=not interrupted, save=True, mcap=fleet.mcap)  # fmt: skip
    if timeline is not None and stop.t_signal is not None:
        timeline["signal_to_end_seconds"] = time.time() - stop.t_signal
    (outdir / "launch.json").write_text(json.dumps({
        "run": run, "exit_codes": codes, "wall_seconds": time.time() - t_launch, "interrupted": interrupted,
        "stop": timeline, "recorder_saved": recorder_code == 0, "start_failure": None if start_failure is None else
        str(start_failure)}, indent=2))  # fmt: skip
    del lock
    if start_failure is not None:
        raise start_failure
    if interrupted:
        raise KeyboardInterrupt
    failed = sup.failed(names)
    if failed:
        raise FleetError(f"{failed[0].replace('agent-', 'agent ')} failed with exit code {codes[failed[0]]}: "
                         f"{last_error(sup.log(failed[0]))} (its log: {logs / (failed[0] + '.log')})")  # fmt: skip
    assert res is not None
    _check_recorded(res, [on_time and codes.get(member_label(i)) == 0 for i in range(fleet.team.N)])
    return res


def member_label(member: int) -> str:
    """Return the process name of agent ``member`` in a launch: ``"agent-3"``."""
    return f"agent-{int(member)}"


class _Progress:
    """The launcher's progress display, from the recorder's ``progress.json``."""

    def __init__(self, path: Path, name: str, steps: int, enabled: bool | None):
        self.path, self.name, self.steps = path, name, steps
        self.tty = sys.stderr.isatty()
        self.enabled = True if enabled is None else bool(enabled)  # on a pipe too: a line every 2 s
        self.last = 0.0
        self.line = ""

    def tick(self, force: bool = False) -> None:
        now = time.monotonic()
        if not self.enabled or (not force and now - self.last < (0.25 if self.tty else 2.0)):
            return
        try:
            doc = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return  # not written yet: try again at the next tick
        self.last = now
        done = doc.get("completed", {})
        ended = set(doc.get("ended", []))
        parts = " ".join(f"{k}:{v}{'*' if k in ended else ''}" for k, v in sorted(done.items(), key=lambda kv: kv[0]))
        k = min(done.values(), default=0)
        line = f"{self.name}: step {k}/{self.steps}  [{parts}]"
        if line != self.line:
            self.line = line
            sys.stderr.write(("\r" + line.ljust(80)) if self.tty else line + "\n")
            sys.stderr.flush()

    def close(self) -> None:
        self.tick(force=True)  # where the run ended (or was interrupted)
        if self.enabled and self.tty and self.line:
            sys.stderr.write("\n")
