"""One fleet member's process: an agent's DMPC loop, or the leader, over Zenoh.

An agent process builds its own controller, solver workspace and topology
from a JSON-able :class:`NodeConfig`, joins the fleet (start handshake), then
runs ``steps`` steps.  At step ``k`` it has already published ``x(k)``;
it takes the graph active at ``k`` (every member knows the deterministic
schedule), gathers its in-neighbours' states, decides with
:meth:`dmpc.Agent.decide`, and publishes ``x(k+1)``.

- ``mode="sync"``: wait until the states of step ``k`` of all current
  in-neighbours (and of the leader, if pinned) have arrived, or until
  ``timeout``; on time-out use the newest state of step ``<= k`` each has
  sent and mark the step.  Without losses this is the Jacobi update of
  :func:`dmpc.simulate`, message for message.
- ``mode="async"``: step ``k`` starts at wall time ``t0 + k * period``
  (``t0`` agreed in the start handshake); the agent uses whatever is newest,
  never waits.

In both modes the age in steps ``k - step(message)`` and in seconds of every
state used is recorded; states older than ``max_age`` steps are dropped
(the agent then averages over fewer neighbours, and holds its state when it
has none), and a synchronous agent stops waiting for a neighbour silent for
more than ``max_age`` steps (until it is heard again), so a silent neighbour
degrades the team instead of stopping it.
At the end the agent writes its record (``.npz``) to ``config.record``.
"""

from __future__ import annotations

import importlib
import json
import math
import os
import signal
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import graphs, models
from ..agent import Agent
from ..errors import ParameterError
from ..messages import LEADER, StateMessage
from ..mpc.condensed import CondensedMPC
from .zenoh_transport import HOST, Received, ZenohTransport

__all__ = [
    "MODES",
    "LeaderConfig",
    "NodeConfig",
    "build_controller",
    "controller_spec",
    "leader_function",
    "run_agent",
    "run_leader",
]

#: Synchrony modes.
MODES = ("sync", "async")

_CTRL_KEYS = ("Q", "R", "u_bounds", "du_bounds", "x_bounds", "form")
_CTRL_KW = ("Qf", "S", "soft_state", "soft_penalty", "solver_settings")


# ---------------------------------------------------------------------- specs
def controller_spec(mpc: CondensedMPC) -> dict[str, Any]:
    """Return a JSON-able spec from which :func:`build_controller` rebuilds ``mpc`` exactly.

    The matrices are stored as nested lists of floats (exact round trip);
    infinite bounds are written as ``Infinity`` by :mod:`json`.
    """
    spec = {k: v for k, v in mpc.describe().items() if k not in ("nz", "nc")}
    spec["solver_settings"] = mpc.solver_settings
    return spec


def build_controller(spec: Mapping[str, Any]) -> CondensedMPC:
    """Build a :class:`~dmpc.mpc.CondensedMPC` from a spec.

    Parameters
    ----------
    spec : mapping
        ``Hp``, ``Hu``, ``model`` and optionally ``Q``, ``R``, ``u_bounds``,
        ``du_bounds``, ``x_bounds``, ``form``, ``Qf``, ``S``, ``soft_state``,
        ``soft_penalty``, ``solver_settings``.  ``model`` is either
        ``{"A": ..., "B": ..., "T": ...}`` or ``{"kind": "single_integrator"
        | "double_integrator", "T": ..., "dim": ...}``.  The output of
        :func:`controller_spec` is a valid spec.

    Returns
    -------
    CondensedMPC
    """
    model_spec = dict(spec["model"])
    if "kind" in model_spec:
        kind = model_spec.pop("kind")
        if kind not in ("single_integrator", "double_integrator"):
            raise ParameterError(f"model kind must be 'single_integrator' or 'double_integrator', got {kind!r}")
        model = getattr(models, kind)(**model_spec)
    else:
        model = models.LinearModel(np.asarray(model_spec["A"], float), np.asarray(model_spec["B"], float),
                                   float(model_spec["T"]))  # fmt: skip
    kwargs = {k: _bounds(spec[k]) if k.endswith("bounds") else spec[k] for k in _CTRL_KEYS if spec.get(k) is not None}
    kwargs.update({k: spec[k] for k in _CTRL_KW if spec.get(k) is not None})
    return CondensedMPC(model, int(spec["Hp"]), int(spec["Hu"]), **kwargs)


def _bounds(box: Any) -> Any:
    if isinstance(box, list | tuple) and len(box) == 2:
        return tuple(np.asarray(side, dtype=float) for side in box)
    return box


def leader_function(spec: Mapping[str, Any]) -> Callable[[float], np.ndarray]:
    """Return ``t -> x_0(t)`` from a leader spec.

    ``{"kind": "constant", "state": [...]}`` or ``{"kind": "function",
    "ref": "package.module:function"}`` (an importable module-level function
    of time).
    """
    kind = spec.get("kind")
    if kind == "constant":
        state = np.asarray(spec["state"], dtype=float)
        return lambda t: state
    if kind == "function":
        module, _, name = str(spec["ref"]).partition(":")
        fn = getattr(importlib.import_module(module), name)
        return lambda t: np.atleast_1d(np.asarray(fn(t), dtype=float))
    raise ParameterError(f"leader spec kind must be 'constant' or 'function', got {kind!r}")


# ---------------------------------------------------------------------- configs
@dataclass(frozen=True)
class NodeConfig:
    """Everything one agent process needs; JSON-able (see :meth:`to_dict`).

    Attributes
    ----------
    agent : int
        Agent index ``i`` in ``0..n_agents-1``.
    n_agents : int
        Fleet size ``N``.
    controller : dict
        Controller spec (:func:`build_controller`).
    topology : dict
        Topology description (:meth:`dmpc.graphs.Topology.describe`).
    x0 : list of float
        Initial state, length ``n``.
    steps : int
        Steps to run.
    base_port : int
        Port of agent 0 (agent ``i`` listens on ``base_port + i``).
    record : str
        Path of the ``.npz`` record written at the end.
    u0 : list of float, optional
        Input before the first step (zero by default).
    solver, solver_settings
        Solver backend and its settings.
    pinning : float
        Leader pinning weight ``b_i``.
    leader : bool
        Whether the fleet has a leader process.
    weighted : bool
        Use ``a_ij`` as reference weights (as :func:`dmpc.simulate`).
    exchange : {"state", "plan"}
        Broadcast states only, or states and predicted trajectories.
    mode : {"sync", "async"}
        Synchrony mode (module docstring).
    period : float, optional
        Wall seconds per step; required in ``"async"``, optional pacing in ``"sync"``.
    timeout : float
        ``"sync"``: seconds to wait for a step's messages before using the newest.
    max_age : int, optional
        States older than this many steps are not used, and a neighbour silent
        for longer is not waited for in ``"sync"`` mode.
    start_timeout, finish_timeout : float
        Bounds on the start and stop handshakes, seconds.
    host : str
        Endpoint address (loopback by default).
    crash_at : int, optional
        Fault injection: the process kills itself (``SIGKILL``) at the start of this step.
    stall_at : int, optional
        Fault injection: the process sleeps ``stall_seconds`` at the start of this step.
    stall_seconds : float
        Length of the stall.
    """

    agent: int
    n_agents: int
    controller: dict[str, Any]
    topology: dict[str, Any]
    x0: list[float]
    steps: int
    base_port: int
    record: str
    u0: list[float] | None = None
    solver: str = "osqp"
    solver_settings: dict[str, Any] | None = None
    pinning: float = 0.0
    leader: bool = False
    weighted: bool = False
    exchange: str = "state"
    mode: str = "sync"
    period: float | None = None
    timeout: float = 2.0
    max_age: int | None = None
    start_timeout: float = 30.0
    finish_timeout: float = 2.0
    host: str = HOST
    crash_at: int | None = None
    stall_at: int | None = None
    stall_seconds: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ParameterError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.mode == "async" and not (self.period and self.period > 0):
            raise ParameterError(f"mode='async' needs a positive period (seconds per step), got {self.period!r}")
        if not 0 <= self.agent < self.n_agents:
            raise ParameterError(f"agent must be in 0..{self.n_agents - 1}, got {self.agent}")

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-able dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> NodeConfig:
        """Inverse of :meth:`to_dict`."""
        return cls(**dict(data))


@dataclass(frozen=True)
class LeaderConfig:
    """Everything the leader process needs; JSON-able.

    The leader publishes ``StateMessage(LEADER, k, x_0(kT), preview)`` on
    ``fleet/leader/state``, with ``preview = x_0((k+1..k+Hp) T)`` when
    ``preview``.  In ``"sync"`` mode it publishes step ``k`` once every
    follower in ``followers`` has published its state of step ``k`` (or
    after ``timeout``); in ``"async"`` mode on the fleet's clock.
    """

    n_agents: int
    steps: int
    T: float
    Hp: int
    trajectory: dict[str, Any]
    base_port: int
    followers: list[int] = field(default_factory=list)
    preview: bool = True
    mode: str = "sync"
    period: float | None = None
    timeout: float = 2.0
    start_timeout: float = 30.0
    finish_timeout: float = 2.0
    host: str = HOST

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-able dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> LeaderConfig:
        """Inverse of :meth:`to_dict`."""
        return cls(**dict(data))


# ---------------------------------------------------------------------- agent process
def _start_time(ready: float, period: float) -> float:
    """Return the common wall-clock origin of the step grid: after the handshake, on a multiple of ``period``."""
    return math.ceil((ready + 0.1) / period) * period


def _sleep_until(t: float) -> None:
    delay = t - time.time()
    if delay > 0:
        time.sleep(delay)


def _pick(transport: ZenohTransport, source: int, k: int, sync: bool) -> Received | None:
    """Return the state to use from ``source`` at step ``k``: exact step, else newest (``<= k`` when synchronous)."""
    if sync:
        return transport.at_step(source, k) or transport.newest_upto(source, k)
    return transport.newest(source)


def _alive(transport: ZenohTransport, source: int, k: int, max_age: int | None) -> bool:
    """Whether a synchronous agent still waits for ``source``: not once it has been silent over ``max_age`` steps."""
    if max_age is None:
        return True
    newest = transport.newest(source)
    return newest is None or k - newest.message.step <= max_age


def run_agent(config: NodeConfig | Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Run one agent's loop in this process and write its record.

    Parameters
    ----------
    config : NodeConfig or mapping
        The agent's configuration.

    Returns
    -------
    dict of str to numpy.ndarray
        The record also written to ``config.record``: ``x`` (steps+1, n),
        ``u``, ``du`` (steps, m), ``solve_time``, ``iterations``, ``status``,
        ``fallback``, ``graph_index`` (steps,), ``age_steps``,
        ``age_seconds``, ``transit`` (steps, N) for the state of each agent
        used at each step (``nan`` where ``j`` was not an in-neighbour,
        ``inf`` where nothing usable had arrived), ``leader_age`` (steps,),
        ``step_time`` and ``wait_time`` (steps,) wall seconds,
        ``timed_out`` (steps,), ``completed``, the handshake times and the ``pid``.
    """
    cfg = config if isinstance(config, NodeConfig) else NodeConfig.from_dict(config)
    i, N, steps = cfg.agent, cfg.n_agents, cfg.steps
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # spanning-tree warnings were already given to the launcher
        topo = graphs.from_description(cfg.topology)
    mpc = build_controller(cfg.controller)
    agent = Agent(i, mpc, cfg.x0, cfg.u0, solver=cfg.solver, solver_settings=cfg.solver_settings,
                  pinning=cfg.pinning, exchange=cfg.exchange)  # fmt: skip
    pinned = cfg.leader and cfg.pinning > 0.0
    sources = [int(j) for j in graphs.in_neighbors(topo.union(), i)] + ([LEADER] if pinned else [])
    members = list(range(N)) + ([LEADER] if cfg.leader else [])
    sync, T, n, m = cfg.mode == "sync", mpc.model.T, mpc.n, mpc.m
    with_plan = cfg.exchange == "plan"

    rec: dict[str, np.ndarray] = {
        "x": np.full((steps + 1, n), np.nan), "u": np.full((steps, m), np.nan), "du": np.full((steps, m), np.nan),
        "solve_time": np.full(steps, np.nan), "iterations": np.zeros(steps, dtype=int),
        "status": np.full(steps, "", dtype="<U32"), "fallback": np.zeros(steps, dtype=bool),
        "graph_index": np.zeros(steps, dtype=int), "age_steps": np.full((steps, N), np.nan),
        "age_seconds": np.full((steps, N), np.nan), "transit": np.full((steps, N), np.nan),
        "leader_age": np.full(steps, np.nan), "step_time": np.full(steps, np.nan),
        "wait_time": np.full(steps, np.nan), "timed_out": np.zeros(steps, dtype=bool),
    }  # fmt: skip
    rec["x"][0] = agent.x
    t_open = time.time()
    # Synchronous agents may need any past step of a neighbour that runs ahead: keep them all.
    history = steps + 2 if sync else 64
    transport = ZenohTransport(i, sources, members, cfg.base_port, N, host=cfg.host, history=history, block=sync)
    completed = 0
    try:
        ready = transport.barrier(cfg.start_timeout)
        t_ready = time.time()
        # x(0) goes out at once: with a period, it has until t0 (>= 0.1 s later) to arrive.
        transport.publish(agent.message(0, 0.0))
        t0 = _start_time(ready, cfg.period) if cfg.period else t_ready
        for k in range(steps):
            if cfg.period:
                _sleep_until(t0 + k * cfg.period)
            if cfg.crash_at is not None and k == cfg.crash_at:
                os.kill(os.getpid(), signal.SIGKILL)
            if cfg.stall_at is not None and k == cfg.stall_at:
                time.sleep(cfg.stall_seconds)
            start = time.perf_counter()
            adj = topo.adjacency(k)
            rec["graph_index"][k] = topo.index(k)
            nbrs = [int(j) for j in graphs.in_neighbors(adj, i)]
            waited = 0.0
            if sync:
                w0 = time.perf_counter()
                awaited = [j for j in nbrs + ([LEADER] if pinned else []) if _alive(transport, j, k, cfg.max_age)]
                rec["timed_out"][k] = not transport.wait_for(awaited, k, cfg.timeout)
                waited = time.perf_counter() - w0
            now = time.time()
            inbox: dict[int, tuple[float, StateMessage]] = {}
            for j in nbrs:
                got = _pick(transport, j, k, sync)
                if got is None:
                    rec["age_steps"][k, j] = rec["age_seconds"][k, j] = np.inf
                    continue
                age = k - got.message.step
                rec["age_steps"][k, j], rec["age_seconds"][k, j] = age, now - got.send_time
                rec["transit"][k, j] = got.transit
                if cfg.max_age is None or age <= cfg.max_age:
                    inbox[j] = (float(adj[i, j]) if cfg.weighted else 1.0, got.message)
            leader_msg = None
            if pinned:
                got = _pick(transport, LEADER, k, sync)
                if got is not None:
                    rec["leader_age"][k] = k - got.message.step
                    if cfg.max_age is None or k - got.message.step <= cfg.max_age:
                        leader_msg = got.message
                else:
                    rec["leader_age"][k] = np.inf
            step = agent.decide(inbox, leader_msg)
            transport.publish(agent.message(k + 1, (k + 1) * T, with_plan))
            end = time.perf_counter()
            rec["u"][k], rec["du"][k], rec["status"][k] = step.u, step.du, step.status
            rec["solve_time"][k], rec["iterations"][k] = step.solve_time, step.iterations
            rec["fallback"][k] = step.fallback
            rec["x"][k + 1] = agent.x
            rec["step_time"][k], rec["wait_time"][k] = end - start, waited
            completed = k + 1
        t_end = time.time()
        unfinished = transport.finish(cfg.finish_timeout)
    finally:
        transport.close()
    rec.update({
        "completed": np.array(completed), "t_open": np.array(t_open), "t_ready": np.array(t_ready),
        "t0": np.array(t0), "t_end": np.array(t_end), "unfinished_peers": np.array(unfinished, dtype=int),
        "messages_received": np.array(transport.received_count), "pid": np.array(os.getpid()),
    })  # fmt: skip
    Path(cfg.record).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(cfg.record).with_suffix(".tmp.npz")
    np.savez(tmp, **rec)
    os.replace(tmp, cfg.record)
    return rec


# ---------------------------------------------------------------------- leader process
def run_leader(config: LeaderConfig | Mapping[str, Any]) -> None:
    """Run the leader: publish the reference states ``x_0(kT)`` (and previews) on ``fleet/leader/state``."""
    cfg = config if isinstance(config, LeaderConfig) else LeaderConfig.from_dict(config)
    fn = leader_function(cfg.trajectory)
    members = [*range(cfg.n_agents), LEADER]
    sync = cfg.mode == "sync"
    transport = ZenohTransport(LEADER, cfg.followers, members, cfg.base_port, cfg.n_agents, host=cfg.host, block=sync)

    def message(k: int) -> StateMessage:
        t = k * cfg.T
        future = np.array([fn((k + h) * cfg.T) for h in range(1, cfg.Hp + 1)]) if cfg.preview else None
        return StateMessage.from_arrays(LEADER, k, fn(t), future, t)

    try:
        ready = transport.barrier(cfg.start_timeout)
        transport.publish(message(0))
        t0 = _start_time(ready, cfg.period) if cfg.period else time.time()
        for k in range(cfg.steps - 1):
            if sync:
                transport.wait_for(cfg.followers, k + 1, cfg.timeout)
            elif cfg.period:
                _sleep_until(t0 + k * cfg.period)
            transport.publish(message(k + 1))
        transport.finish(cfg.finish_timeout)
    finally:
        transport.close()


def load_config(path: str | Path) -> NodeConfig | LeaderConfig:
    """Read a config file written by the launcher (``{"role": "agent" | "leader", "config": {...}}``)."""
    doc = json.loads(Path(path).read_text())
    return (LeaderConfig if doc["role"] == "leader" else NodeConfig).from_dict(doc["config"])
