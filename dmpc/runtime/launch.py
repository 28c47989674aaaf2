"""Launch a fleet: one OS process per agent (and the leader), collected into one result.

:func:`run_fleet` writes one JSON config per member, starts each as
``python -m dmpc.runtime member CONFIG`` (a separate interpreter that builds
its own controller, solver and Zenoh session), waits for all of them within a
deadline, kills whatever is left in any case, and merges the per-agent
records into a :class:`RuntimeResult`: the fields of :func:`dmpc.simulate`'s
:class:`~dmpc.SimulationResult` plus message ages, latencies and step times.

Command line::

    python -m dmpc.runtime fleet --steps 30 --mode sync --compare
    python -m dmpc.runtime fleet --mode async --period 0.02 --steps 100 --crash 3:40
    python -m dmpc.runtime member CONFIG.json      # one member, e.g. on its own robot
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import graphs, models
from ..errors import ParameterError
from ..messages import LEADER
from ..mpc.condensed import CondensedMPC
from ..results import SimulationResult
from ..validation import as_array, positive_int
from .node import MODES, LeaderConfig, NodeConfig, build_controller, leader_function, load_config
from .node import controller_spec as spec_of
from .zenoh_transport import HOST, free_port_block

__all__ = ["RuntimeResult", "main", "run_fleet"]

_EXTRA = ("age_steps", "age_seconds", "transit", "leader_age", "step_time", "wait_time", "timed_out")


@dataclass
class RuntimeResult(SimulationResult):
    """A :class:`~dmpc.SimulationResult` from the multi-process runtime, with communication statistics.

    Attributes
    ----------
    age_steps : numpy.ndarray, shape (steps, N, N)
        ``age_steps[k, i, j] = k - step`` of agent ``j``'s state that agent
        ``i`` used at step ``k``; ``nan`` where ``j`` was not an in-neighbour
        of ``i`` at ``k`` (or ``i`` had stopped), ``inf`` where nothing had arrived.
    age_seconds : numpy.ndarray, shape (steps, N, N)
        Wall seconds from the publication of that state to its use.
    transit : numpy.ndarray, shape (steps, N, N)
        Wall seconds from publication to arrival of that state.
    leader_age : numpy.ndarray, shape (steps, N)
        Age in steps of the leader state used (``nan`` if not pinned).
    step_time : numpy.ndarray, shape (steps, N)
        Wall seconds per step per agent: waiting, reference, solve and publish.
    wait_time : numpy.ndarray, shape (steps, N)
        Part of ``step_time`` spent waiting for messages (synchronous mode).
    timed_out : numpy.ndarray of bool, shape (steps, N)
        Synchronous steps where some message had not arrived within the timeout.
    completed : numpy.ndarray of int, shape (N,)
        Steps each agent completed (``steps`` unless its process died; the
        rows of a dead agent after its last step are ``nan``, its status ``"lost"``).
    """

    age_steps: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    age_seconds: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    transit: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    leader_age: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    step_time: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    wait_time: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    timed_out: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    completed: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    _EXTRA_ARRAYS = (*_EXTRA, "completed")

    def age_histogram(self) -> dict[int | str, int]:
        """Count the states used by age in steps (``"none"``: nothing had arrived)."""
        ages = self.age_steps[~np.isnan(self.age_steps)]
        values, counts = np.unique(ages[np.isfinite(ages)], return_counts=True)
        out: dict[int | str, int] = {int(a): int(c) for a, c in zip(values, counts)}
        if np.isinf(ages).any():
            out["none"] = int(np.isinf(ages).sum())
        return out

    def latency_summary(self, agent: int | None = None) -> dict[str, float]:
        """Return the median and 95th percentile (ms) of step, wait, solve and transit times.

        Parameters
        ----------
        agent : int, optional
            Only this agent's steps (and the states it received); all agents by default.
        """
        sel = slice(None) if agent is None else agent
        out = {}
        for name, arr in (("step", self.step_time[:, sel]), ("wait", self.wait_time[:, sel]),
                          ("solve", self.solve_time[:, sel]), ("transit", self.transit[:, sel])):  # fmt: skip
            vals = arr[np.isfinite(arr)]
            out[f"{name}_median_ms"] = float(np.median(vals) * 1e3) if vals.size else float("nan")
            out[f"{name}_p95_ms"] = float(np.percentile(vals, 95) * 1e3) if vals.size else float("nan")
        return out


# ---------------------------------------------------------------------- helpers
def _leader_spec(leader: object, n: int) -> dict[str, Any]:
    if callable(leader):
        module, name = getattr(leader, "__module__", None), getattr(leader, "__qualname__", "")
        if not module or "<" in name or "." in name or module == "__main__":
            raise ParameterError(
                "a leader function must be an importable module-level function (each process imports it), "
                f"got {leader!r}"
            )
        first = np.asarray(leader(0.0), dtype=float)
        if first.shape != (n,) or not np.all(np.isfinite(first)):
            raise ParameterError(f"leader(t) must return a finite array of shape ({n},), got shape {first.shape}")
        return {"kind": "function", "ref": f"{module}:{name}"}
    return {"kind": "constant", "state": as_array("leader", leader, (n,)).tolist()}


def _faults(faults: Mapping[int, Mapping[str, Any]] | None, N: int) -> dict[int, dict[str, Any]]:
    out: dict[int, dict[str, Any]] = {}
    for agent, fault in (faults or {}).items():
        i = positive_int("faults agent", agent, minimum=0, maximum=N - 1)
        unknown = set(fault) - {"crash_at", "stall_at", "stall_seconds"}
        if unknown:
            raise ParameterError(
                f"faults[{i}] has unknown keys {sorted(unknown)}; use crash_at, stall_at, stall_seconds"
            )
        out[i] = dict(fault)
    return out


def _spawn(role: str, config: Mapping[str, Any], workdir: Path, name: str, python: str) -> subprocess.Popen:
    path = workdir / f"{name}.json"
    path.write_text(json.dumps({"role": role, "config": config}))
    log = open(workdir / f"{name}.log", "wb")
    # The members import this very package, installed or not.
    root = str(Path(__file__).resolve().parents[2])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}
    try:
        return subprocess.Popen([python, "-m", "dmpc.runtime", "member", str(path)], stdout=log,
                                stderr=subprocess.STDOUT, env=env)  # fmt: skip
    finally:
        log.close()


# ---------------------------------------------------------------------- launcher
def run_fleet(
    controller_spec: CondensedMPC | Mapping[str, Any],
    topology: object,
    x0: object,
    steps: int,
    *,
    u0: object = None,
    solver: str = "osqp",
    solver_settings: dict[str, Any] | None = None,
    leader: np.ndarray | Callable[[float], np.ndarray] | None = None,
    pinning: object = None,
    leader_preview: bool = True,
    weighted: bool = False,
    exchange: str = "state",
    mode: str = "sync",
    period: float | None = None,
    timeout: float = 2.0,
    max_age: int | None = None,
    faults: Mapping[int, Mapping[str, Any]] | None = None,
    base_port: int | None = None,
    host: str = HOST,
    start_timeout: float = 30.0,
    finish_timeout: float = 2.0,
    run_timeout: float | None = None,
    workdir: str | Path | None = None,
    python: str = sys.executable,
    label: str = "",
    tol: float | None = None,
) -> RuntimeResult:
    """Run the DMPC team as one OS process per agent exchanging states over Zenoh.

    Parameters
    ----------
    controller_spec : CondensedMPC or mapping
        The controller every agent builds for itself (a spec as accepted by
        :func:`~dmpc.runtime.node.build_controller`, or a controller, which
        is converted with :func:`~dmpc.runtime.node.controller_spec`).
    topology : Topology, (N, N) array or sequence of arrays
        As :func:`dmpc.simulate`; each process follows the same schedule.
    x0 : array_like, shape (N, n)
        Initial states.
    steps : int
        Steps to run.
    u0, solver, solver_settings, weighted, exchange, label, tol
        As :func:`dmpc.simulate`.
    leader : array_like (n,) or callable, optional
        Start a leader process publishing this constant state or trajectory
        ``t -> x_0(t)`` (an importable module-level function).
    pinning : array_like (N,), optional
        ``b_i``, required with ``leader``.
    leader_preview : bool
        Send the leader's next ``Hp`` states with its state.
    mode : {"sync", "async"}
        Wait for each step's messages (``"sync"``) or run on a wall-clock
        period with the newest messages (``"async"``).
    period : float, optional
        Seconds per step (required for ``"async"``; paces ``"sync"`` when given).
    timeout : float
        Synchronous wait per step before using the newest states.
    max_age : int, optional
        States older than this many steps are ignored, and in ``"sync"``
        mode a neighbour silent for longer is no longer waited for.
    faults : mapping, optional
        Fault injection per agent: ``{3: {"crash_at": 20}}`` (process killed
        with ``SIGKILL`` at step 20) or ``{1: {"stall_at": 10, "stall_seconds": 0.2}}``.
    base_port : int, optional
        Port of agent 0; ``N + 1`` consecutive free loopback ports are probed when omitted.
    host : str
        Endpoint address (loopback by default).
    start_timeout, finish_timeout : float
        Bounds on the start and stop handshakes of every member.
    run_timeout : float, optional
        Deadline for the whole fleet, after which every process still
        running is killed (default: a bound from the other timeouts).
    workdir : path, optional
        Directory for configs, logs and records (a temporary one by default).
    python : str
        Interpreter for the member processes.

    Returns
    -------
    RuntimeResult

    Raises
    ------
    RuntimeError
        If a member without an injected fault failed (its log is quoted).
    """
    if mode not in MODES:
        raise ParameterError(f"mode must be one of {MODES}, got {mode!r}")
    if mode == "async" and not (period and period > 0):
        raise ParameterError(f"mode='async' needs a positive period, got {period!r}")
    if exchange not in ("state", "plan"):
        raise ParameterError(f"exchange must be 'state' or 'plan', got {exchange!r}")
    topo = graphs.as_topology(topology)
    N = topo.n_agents
    spec = spec_of(controller_spec) if isinstance(controller_spec, CondensedMPC) else dict(controller_spec)
    mpc = build_controller(spec)
    n, m, T = mpc.n, mpc.m, mpc.model.T
    steps = positive_int("steps", steps)
    x0 = as_array("x0", x0, (N, n))
    u0 = np.zeros((N, m)) if u0 is None else as_array("u0", u0, (N, m))
    b = np.zeros(N) if pinning is None else graphs.validate_pinning(pinning, N)
    if (leader is None) != (pinning is None):
        raise ParameterError("leader= and pinning= go together")
    if leader is not None and not np.any(b > 0):
        raise ParameterError("pinning must pin at least one follower to the leader (some b_i > 0)")
    lead_spec = None if leader is None else _leader_spec(leader, n)
    fault_cfg = _faults(faults, N)
    base_port = free_port_block(N + 1, host) if base_port is None else int(base_port)
    if run_timeout is None:
        # Worst case: every synchronous step times out; 30 s covers interpreter start-up and imports.
        run_timeout = start_timeout + finish_timeout + steps * ((period or 0.0) + (timeout if mode == "sync" else 0.0))
        run_timeout += 30.0

    own_dir = workdir is None
    tmp = tempfile.TemporaryDirectory(prefix="dmpc-fleet-") if own_dir else None
    wd = Path(tmp.name if tmp else workdir)  # type: ignore[arg-type]
    wd.mkdir(parents=True, exist_ok=True)
    common = {
        "n_agents": N, "steps": steps, "base_port": base_port, "mode": mode, "period": period, "timeout": timeout,
        "start_timeout": start_timeout, "finish_timeout": finish_timeout, "host": host,
    }  # fmt: skip
    procs: dict[int, subprocess.Popen] = {}
    t_launch = time.time()
    try:
        for i in range(N):
            cfg = NodeConfig(
                agent=i, controller=spec, topology=topo.describe(), x0=x0[i].tolist(),
                record=str(wd / f"agent_{i}.npz"), u0=u0[i].tolist(), solver=solver, solver_settings=solver_settings,
                pinning=float(b[i]), leader=leader is not None, weighted=weighted, exchange=exchange,
                max_age=max_age, **common, **fault_cfg.get(i, {}),
            )  # fmt: skip
            procs[i] = _spawn("agent", cfg.to_dict(), wd, f"agent_{i}", python)
        if lead_spec is not None:
            lcfg = LeaderConfig(T=T, Hp=mpc.Hp, trajectory=lead_spec, followers=[int(j) for j in np.flatnonzero(b > 0)],
                                preview=leader_preview, **common)  # fmt: skip
            procs[LEADER] = _spawn("leader", lcfg.to_dict(), wd, "leader", python)
        _wait_all(procs, run_timeout, fault_cfg)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
        for proc in procs.values():
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:  # pragma: no cover - a process that ignores SIGKILL
                pass
    wall = time.time() - t_launch
    codes = {("leader" if k == LEADER else k): p.returncode for k, p in procs.items()}
    try:
        for k, proc in procs.items():
            name = "leader" if k == LEADER else f"agent_{k}"
            injected = k in fault_cfg and "crash_at" in fault_cfg[k]
            if proc.returncode != 0 and not injected:
                log = (wd / f"{name}.log").read_text(errors="replace")[-3000:]
                raise RuntimeError(f"{name} exited with code {proc.returncode}; end of its log:\n{log}")
        records = [_load_record(wd / f"agent_{i}.npz") for i in range(N)]
    finally:
        if tmp is not None:
            tmp.cleanup()

    leader_traj = None
    if lead_spec is not None:
        fn = leader_function(lead_spec)
        leader_traj = np.array([fn(k * T) for k in range(steps + 1)])
    meta = {
        "label": label, "controller": mpc.describe(), "topology": topo.describe(), "x0": x0, "u0": u0,
        "steps": steps, "T": T, "solver": solver, "solver_settings": solver_settings or {}, "weighted": weighted,
        "exchange": exchange, "leader_preview": leader_preview, "pinning": b if leader is not None else None,
        "leader": None if lead_spec is None else lead_spec, "channel": None, "seed": None, "tol": tol,
        "disturbance": None, "estimate_disturbance": False,
        "runtime": {
            "middleware": f"zenoh {_zenoh_version()}", "mode": mode, "period": period, "timeout": timeout,
            "max_age": max_age, "host": host, "base_port": base_port, "faults": fault_cfg, "exit_codes": codes,
            "wall_seconds": wall, "processes": len(procs),
            "handshake_seconds": [float(r["t_ready"] - t_launch) if r else None for r in records],
            "pids": [int(r["pid"]) if r else None for r in records],
            "loop_seconds": [float(r["t_end"] - r["t0"]) if r else None for r in records],
            "handshake_after_last_open": _handshake_latency(records),
        },
    }  # fmt: skip
    return _merge(records, steps, N, n, m, T, leader_traj, meta)


def _wait_all(procs: Mapping[int, subprocess.Popen], run_timeout: float, faults: Mapping[int, Any]) -> None:
    """Wait until every process has exited, one failed unexpectedly, or ``run_timeout`` passed."""
    deadline = time.monotonic() + run_timeout
    while time.monotonic() < deadline:
        codes = {k: p.poll() for k, p in procs.items()}
        if all(c is not None for c in codes.values()):
            return
        if any(c not in (None, 0) and "crash_at" not in faults.get(k, {}) for k, c in codes.items()):
            return  # the others would only wait for it until their own time-outs
        time.sleep(0.02)


def _handshake_latency(records: Sequence[dict[str, np.ndarray] | None]) -> float | None:
    """Return seconds from the last member opening its session to the last one passing the handshake."""
    done = [r for r in records if r is not None]
    if not done:
        return None
    return float(max(r["t_ready"] for r in done) - max(r["t_open"] for r in done))


def _zenoh_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("eclipse-zenoh")
    except PackageNotFoundError:  # pragma: no cover
        return "unknown"


def _load_record(path: Path) -> dict[str, np.ndarray] | None:
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _merge(records: Sequence[dict[str, np.ndarray] | None], steps: int, N: int, n: int, m: int, T: float,
           leader: np.ndarray | None, meta: dict[str, Any]) -> RuntimeResult:  # fmt: skip
    X = np.full((steps + 1, N, n), np.nan)
    U, dU = np.full((steps, N, m), np.nan), np.full((steps, N, m), np.nan)
    per = {name: np.full((steps, N), np.nan) for name in ("solve_time", "leader_age", "step_time", "wait_time")}
    status = np.full((steps, N), "lost", dtype="<U32")
    iters = np.zeros((steps, N), dtype=int)
    fallback = np.zeros((steps, N), dtype=bool)
    timed_out = np.zeros((steps, N), dtype=bool)
    gidx = np.array(graphs.from_description(meta["topology"]).indices(steps)) if steps else np.zeros(0, int)
    ages = {name: np.full((steps, N, N), np.nan) for name in ("age_steps", "age_seconds", "transit")}
    completed = np.zeros(N, dtype=int)
    X[0] = meta["x0"]
    for i, rec in enumerate(records):
        if rec is None:
            continue
        c = int(rec["completed"])
        completed[i] = c
        X[: c + 1, i], U[:c, i], dU[:c, i] = rec["x"][: c + 1], rec["u"][:c], rec["du"][:c]
        for name in per:
            per[name][:c, i] = rec[name][:c]
        for name in ages:
            ages[name][:c, i] = rec[name][:c]
        status[:c, i], iters[:c, i] = rec["status"][:c], rec["iterations"][:c]
        fallback[:c, i], timed_out[:c, i] = rec["fallback"][:c], rec["timed_out"][:c]
    return RuntimeResult(X, U, dU, gidx, per["solve_time"], status, iters, fallback, T, leader, meta,
                         age_steps=ages["age_steps"], age_seconds=ages["age_seconds"], transit=ages["transit"],
                         leader_age=per["leader_age"], step_time=per["step_time"], wait_time=per["wait_time"],
                         timed_out=timed_out, completed=completed)  # fmt: skip


# ---------------------------------------------------------------------- command line
def _member(path: str) -> int:
    import zenoh

    from .node import run_agent, run_leader

    zenoh.init_log_from_env_or("error")
    cfg = load_config(path)
    if isinstance(cfg, LeaderConfig):
        run_leader(cfg)
    else:
        run_agent(cfg)
    return 0


def _parse_faults(crash: Sequence[str], stall: Sequence[str]) -> dict[int, dict[str, Any]]:
    faults: dict[int, dict[str, Any]] = {}
    for item in crash:
        agent, step = item.split(":")
        faults.setdefault(int(agent), {})["crash_at"] = int(step)
    for item in stall:
        agent, step, seconds = item.split(":")
        faults.setdefault(int(agent), {}).update(stall_at=int(step), stall_seconds=float(seconds))
    return faults


def _fleet(args: argparse.Namespace) -> int:
    from ..scheduler import simulate

    x0 = np.array([[float(v)] for v in args.x0.split(",")])
    mpc = CondensedMPC(models.single_integrator(T=args.T), Hp=args.Hp, Hu=args.Hu)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        topo = graphs.periodic(graphs.thesis_ch3_switching()) if len(x0) == 4 else graphs.ring(len(x0))
    res = run_fleet(mpc, topo, x0, args.steps, mode=args.mode, period=args.period, timeout=args.timeout,
                    max_age=args.max_age, faults=_parse_faults(args.crash, args.stall), solver=args.solver)  # fmt: skip
    print(f"processes: {res.meta['runtime']['processes']}  wall: {res.meta['runtime']['wall_seconds']:.2f} s  "
          f"completed: {res.completed.tolist()}")  # fmt: skip
    rows = [("all", res.latency_summary())] + [(str(i), res.latency_summary(i)) for i in range(len(x0))]
    keys = list(rows[0][1])
    print("agent " + " ".join(f"{k:>17}" for k in keys))
    for who, stats in rows:
        print(f"{who:>5} " + " ".join(f"{stats[k]:17.3f}" for k in keys))
    print("message ages (steps: count):", res.age_histogram())
    print("final states:", np.round(res.x[-1, :, 0], 6).tolist())
    if args.compare:
        ref = simulate(mpc, topo, x0, args.steps, solver=args.solver)
        print(f"max |x_runtime - x_simulate| = {float(np.nanmax(np.abs(res.x - ref.x))):.3e}")
    if args.out:
        print("saved to", res.save(args.out))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m dmpc.runtime``."""
    parser = argparse.ArgumentParser(prog="python -m dmpc.runtime", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    mem = sub.add_parser("member", help="run one fleet member from a config file written by the launcher")
    mem.add_argument("config")
    fl = sub.add_parser("fleet", help="run a single-integrator team (thesis ch. 3 setup for 4 agents) as processes")
    fl.add_argument("--x0", default="50,-35,60,-200", help="comma-separated initial positions (default thesis ch. 3)")
    fl.add_argument("--steps", type=int, default=30)
    fl.add_argument("--Hp", type=int, default=6)
    fl.add_argument("--Hu", type=int, default=2)
    fl.add_argument("--T", type=float, default=0.1)
    fl.add_argument("--solver", default="osqp")
    fl.add_argument("--mode", choices=MODES, default="sync")
    fl.add_argument("--period", type=float, default=None, help="seconds per step (required for async)")
    fl.add_argument("--timeout", type=float, default=2.0)
    fl.add_argument("--max-age", type=int, default=None)
    fl.add_argument("--crash", action="append", default=[], metavar="AGENT:STEP")
    fl.add_argument("--stall", action="append", default=[], metavar="AGENT:STEP:SECONDS")
    fl.add_argument("--compare", action="store_true", help="also run dmpc.simulate and print the difference")
    fl.add_argument("--out", default=None, help="save the result to this directory")
    args = parser.parse_args(argv)
    if args.command == "member":
        return _member(args.config)
    return _fleet(args)
