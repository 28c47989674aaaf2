"""One fleet member's process: one agent stepped by the team loop, or the leader, over Zenoh.

An agent process rebuilds the whole team from a JSON-able team spec
(:func:`team_spec`, :func:`build_member_team`: every controller from its
``describe()`` with :func:`dmpc.controllers.build`, the topology from its
description, then :func:`dmpc.scheduler.build_team`), but steps only its own
agent: ``Scheduler(team, ZenohTransport(...), local=[i], publish_leader=False,
plant=<the agent's own plant>)``.  After the start handshake it calls
``scheduler.step(k)`` for ``k = 0..steps-1``, the very step of
:func:`dmpc.simulate`; the synchrony mode lives in the transport's
:meth:`~dmpc.transports.zenoh.ZenohTransport.collect`:

- ``mode="sync"``: wait until the step-``k`` messages of the agent's sources
  (in-neighbours of the active graph, robots it avoids, the leader if
  pinned) have arrived, or until ``timeout``; then use each source's step-``k``
  message, else its newest of step ``<= k``.  Without losses this is the
  Jacobi update of :func:`dmpc.simulate`, message for message.
- ``mode="async"``: step ``k`` starts at wall time ``t0 + k * period``
  (``t0`` agreed in the start handshake); the agent uses whatever is newest,
  never waits.

The transport's per-step statistics (message ages in steps and seconds,
transit times, the wait) go into the scheduler's record; the member adds its
wall time per step and writes the record (``.npz``) atomically at the end.

The leader process is a small publisher, not an agent: it rebuilds the same
team and publishes ``team.leader_message(k)`` on ``fleet/leader/state``, at
the followers' pace (``"sync"``) or on the fleet's clock (``"async"``).

After every step an agent also publishes its step record on
``fleet/<i>/record`` (what the recorder, :mod:`dmpc.runtime.recorder`,
assembles into the result) and, with ``checkpoint=``, writes its state to a
file, from which a restarted agent (``resume=True``) rejoins the running fleet.
The checkpoint is checked before anything is published (:func:`load_checkpoint`):
a torn file, a state of the wrong size or a non-finite one is a
:class:`CheckpointError` naming the file.
``SIGTERM`` and ``SIGINT`` stop a member between two steps: it says goodbye
and closes its session; so does the launcher's death (``parent=``).
"""

from __future__ import annotations

import importlib
import json
import math
import os
import signal
import threading
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import graphs
from ..controllers import Controller, build
from ..errors import ParameterError
from ..messages import LEADER
from ..options import TeamOptions
from ..plants.base import AgentPlants
from ..scheduler import Scheduler, Team, build_team
from ..transports.zenoh import (
    HOST,
    MODES,
    RECORDER,
    TransportInterrupted,
    ZenohTransport,
    check_run_id,
    member_from_name,
    member_name,
    member_port,
)

__all__ = [
    "END_DELAY_ENV",
    "ROLES",
    "CheckpointError",
    "MemberConfig",
    "UnicycleLeader",
    "build_member_team",
    "check_spec",
    "leader_from_spec",
    "leader_spec",
    "load_checkpoint",
    "load_config",
    "make_transport",
    "member_sources",
    "run_agent",
    "run_leader",
    "shapes",
    "team_spec",
]

#: Roles of a fleet member.
ROLES = ("agent", "leader", "recorder")
#: Version of the checkpoint format an agent writes.
CHECKPOINT_VERSION = 1


class CheckpointError(ParameterError):
    """An agent's checkpoint cannot be resumed from (the message names the file and what is wrong)."""


@dataclass(frozen=True)
class UnicycleLeader:
    """A leader driving a unicycle at constant speeds: ``t -> (x(t), y(t), theta(t))``, exactly.

    Attributes
    ----------
    v : float
        Forward speed (m/s).
    omega : float
        Turn rate (rad/s); 0 drives straight.
    pose : tuple of float
        Pose ``(x, y, theta)`` at ``t = 0``.
    """

    v: float
    omega: float
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __call__(self, t: float) -> np.ndarray:
        """Return the pose at time ``t`` (the exact arc of constant ``v`` and ``omega``)."""
        x0, y0, th0 = (float(c) for c in self.pose)
        th = th0 + self.omega * t
        if abs(self.omega) < 1e-12:
            return np.array([x0 + self.v * t * math.cos(th0), y0 + self.v * t * math.sin(th0), th0])
        r = self.v / self.omega
        return np.array([x0 + r * (math.sin(th) - math.sin(th0)), y0 - r * (math.cos(th) - math.cos(th0)), th])


# ---------------------------------------------------------------------- team specs
def leader_spec(leader: object) -> dict[str, Any] | None:
    """Return a JSON-able spec of a leader that every process can rebuild (:func:`leader_from_spec`).

    Parameters
    ----------
    leader : array_like or callable or None
        A constant value, or an importable module-level function ``t -> value``.

    Returns
    -------
    dict or None
        ``{"kind": "constant", "value": [...]}``, ``{"kind": "function", "ref": "package.module:function"}``
        or ``{"kind": "unicycle", "v": ..., "omega": ..., "pose": [...]}`` (a :class:`UnicycleLeader`).

    Raises
    ------
    ParameterError
        ``leader`` is a callable that another interpreter cannot import (a
        lambda, a nested function, a function of ``__main__``).
    """
    if leader is None:
        return None
    if isinstance(leader, UnicycleLeader):
        return {"kind": "unicycle", "v": float(leader.v), "omega": float(leader.omega),
                "pose": [float(c) for c in leader.pose]}  # fmt: skip
    if callable(leader):
        module, name = getattr(leader, "__module__", None), getattr(leader, "__qualname__", "")
        found = None
        if module and module != "__main__" and "<" not in name and "." not in name:
            try:
                found = getattr(importlib.import_module(module), name, None)
            except ImportError:
                found = None
        if found is not leader:
            raise ParameterError(
                "leader must be a constant or an importable module-level function (each process imports it), "
                f"got {leader!r}"
            )
        return {"kind": "function", "ref": f"{module}:{name}"}
    return {"kind": "constant", "value": np.asarray(leader, dtype=float).tolist()}


def leader_from_spec(spec: Mapping[str, Any] | None) -> np.ndarray | Callable[[float], Any] | None:
    """Inverse of :func:`leader_spec`: the constant value (array), the imported function or the unicycle."""
    if spec is None:
        return None
    kind = spec.get("kind")
    if kind == "constant":
        return np.asarray(spec["value"], dtype=float)
    if kind == "function":
        module, _, name = str(spec["ref"]).partition(":")
        return getattr(importlib.import_module(module), name)
    if kind == "unicycle":
        return UnicycleLeader(float(spec["v"]), float(spec["omega"]), tuple(float(c) for c in spec["pose"]))  # type: ignore[arg-type]
    raise ParameterError(f"leader spec kind must be 'constant', 'function' or 'unicycle', got {kind!r}")


def team_spec(
    team: Team,
    *,
    leader: object = None,
    solver: str | None = None,
    solver_settings: Mapping[str, Any] | None = None,
    exchange: str | None = None,
    collision_graph: object = None,
    estimate_disturbance: bool = False,
) -> dict[str, Any]:
    """Return the JSON-able spec from which every member process rebuilds ``team``.

    Parameters
    ----------
    team : Team
        The team validated by :func:`~dmpc.scheduler.build_team` (its
        controllers, topology, initial states and inputs, pinning, offsets,
        leader preview, weights and ``max_age`` are read from it).
    leader : array_like or callable, optional
        The ``leader=`` option the team was built with (see :func:`leader_spec`).
    solver, solver_settings, exchange, collision_graph, estimate_disturbance
        The options the team was built with, as given to :func:`dmpc.simulate`.

    Returns
    -------
    dict
        ``controllers`` (the distinct controllers' ``describe()``),
        ``controller_of`` (N,) (which one each agent uses: agents sharing a
        controller object share it in every process too), ``topology``,
        ``x0``, ``u0`` (per agent), and the options.
    """
    distinct: dict[int, int] = {}
    ctrls: list[Controller] = []
    for a in team.agents:
        if id(a.controller) not in distinct:
            distinct[id(a.controller)] = len(ctrls)
            ctrls.append(a.controller)
    offsets = team.agents[0].offsets
    if collision_graph is not None and not isinstance(collision_graph, str):
        collision_graph = np.asarray(collision_graph, dtype=float).tolist()
    return {
        "controllers": [c.describe() for c in ctrls],
        "controller_of": [distinct[id(a.controller)] for a in team.agents],
        "topology": team.topology.describe(),
        "x0": [a.x.tolist() for a in team.agents],
        "u0": [a.u_prev.tolist() for a in team.agents],
        "solver": solver,
        "solver_settings": None if solver_settings is None else dict(solver_settings),
        "leader": leader_spec(leader) if team.leader is not None else None,
        "pinning": team.pinning.tolist() if team.leader is not None else None,
        "leader_preview": team.leader_preview,
        "weighted": team.weighted,
        "offsets": None if offsets is None else np.asarray(offsets).tolist(),
        "exchange": exchange,
        "collision_graph": collision_graph,
        "estimate_disturbance": bool(estimate_disturbance),
        "max_age": team.max_age,
    }


def build_member_team(spec: Mapping[str, Any]) -> Team:
    """Rebuild a team from :func:`team_spec` (what each member process does first).

    Raises
    ------
    ParameterError
        A controller spec that :func:`dmpc.controllers.build` does not know, or invalid options.
    """
    ctrls = [build(c) for c in spec["controllers"]]
    of = [int(j) for j in spec["controller_of"]]
    controllers: Controller | list[Controller] = ctrls[0] if len(ctrls) == 1 else [ctrls[j] for j in of]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # spanning-tree warnings were already given to the launcher
        topology = graphs.from_description(spec["topology"])
        options = TeamOptions(
            u0=spec["u0"], solver=spec["solver"], solver_settings=spec["solver_settings"],
            leader=leader_from_spec(spec["leader"]), pinning=spec["pinning"], leader_preview=spec["leader_preview"],
            weighted=spec["weighted"], offsets=spec["offsets"], exchange=spec["exchange"],
            collision_graph=spec["collision_graph"], estimate_disturbance=spec["estimate_disturbance"],
            max_age=spec["max_age"],
        )  # fmt: skip
        return build_team(controllers, topology, spec["x0"], options)


def check_spec(team: Team, spec: Mapping[str, Any]) -> dict[str, Any]:
    """Return ``spec`` through JSON, after checking that every process rebuilds the same controllers from it.

    Raises
    ------
    ParameterError
        If the spec is not JSON-able, or a controller does not come back exactly from its ``describe()``.
    """
    try:
        doc = json.loads(json.dumps(spec, allow_nan=True))
    except TypeError as exc:
        raise ParameterError(f"the team is not JSON-able for the member processes ({exc}): check solver_settings= "
                             "and the controllers' describe()") from None  # fmt: skip
    rebuilt = build_member_team(doc)
    for i, (a, b) in enumerate(zip(team.agents, rebuilt.agents)):
        if json.dumps(a.controller.describe(), sort_keys=True) != json.dumps(b.controller.describe(), sort_keys=True):
            raise ParameterError(
                f"controllers[{i}] ({type(a.controller).__name__}) is not rebuilt exactly from its describe() by "
                "dmpc.controllers.build, so a member process cannot run it"
            )
    return doc


def member_sources(team: Team, agent: int) -> list[int]:
    """Return every member agent ``agent`` may collect from, i.e. the state topics its process subscribes to.

    The in-neighbours in the union of the topology's graphs, the robots it
    avoids (controllers with collision avoidance), and the leader if pinned.
    """
    i = int(agent)
    a = team.agents[i]
    row = team.topology.sparse_union()[[i], :]  # one row of the sparse union: O(degree), not O(N^2)
    src = {int(j) for j, w in zip(row.indices, row.data, strict=True) if w > 0}
    if getattr(a.controller, "avoids_collisions", False) and team.collision is not None:
        src |= {int(j) for j in np.flatnonzero(team.collision[i] > 0)}
    src.discard(i)
    out = sorted(src)
    if team.leader is not None and a.pinning > 0.0:
        out.append(LEADER)
    return out


# ---------------------------------------------------------------------- config
@dataclass(frozen=True)
class MemberConfig:
    """Everything one member process needs; JSON-able (see :meth:`to_dict`).

    Attributes
    ----------
    role : {"agent", "leader", "recorder"}
        An agent of the team, the leader's publisher, or the recorder.
    member : int
        Agent index ``i`` in ``0..N-1`` (:data:`~dmpc.messages.LEADER` for the
        leader, :data:`~dmpc.transports.zenoh.RECORDER` for the recorder).
    team : dict
        The team spec (:func:`team_spec`), the same for every member.
    steps : int
        Steps to run.
    base_port : int, optional
        Port of agent 0 on ``host`` when ``endpoints`` is not given (agent ``i``
        listens on ``base_port + i``, the leader on ``base_port + N``, the
        recorder on ``base_port + N + 1``).
    record : str, optional
        Path of an ``.npz`` file where an agent also writes its own record at the end.
    mode : {"sync", "async"}
        Synchrony mode (lockstep or free-running; module docstring).
    period : float, optional
        Wall seconds per step; required in ``"async"``, optional pacing in ``"sync"``.
    timeout : float
        ``"sync"``: seconds to wait for a step's messages before using the newest.
    start_timeout, finish_timeout : float
        Bounds on the start and stop handshakes (and on a rejoin), seconds.
    host : str
        Endpoint address with ``base_port`` (loopback by default).
    crash_at : int, optional
        Fault injection: the process kills itself (``SIGKILL``) at the start of this step.
    stall_at : int, optional
        Fault injection: the process sleeps ``stall_seconds`` at the start of this step.
    stall_seconds : float
        Length of the stall.
    endpoints : dict of str to str, optional
        ``{member name: "host:port"}`` of every member (``"0"``, ..., ``"leader"``, ``"recorder"``).
    recorder : bool
        A recorder takes part in the handshakes (the agents wait for it to start, and
        keep their session open at the end until it holds their records).
    security : dict, optional
        ``{"keys": directory, "auth": "ed25519" | "hmac"}``: TLS with mutual
        authentication, access control and message authentication with the
        fleet's credentials (:mod:`dmpc.runtime.security`); unsecured when ``None``.
    step_window : int, optional
        Refuse messages more than this many steps from the member's own step.
    checkpoint : str, optional
        An agent writes its state there after every step (JSON, atomically).
    resume : bool
        An agent resumes from ``checkpoint`` and rejoins a running fleet instead of the start handshake.
    out : str, optional
        The recorder's output directory.
    mcap : bool
        The recorder also writes ``run.mcap`` (Foxglove).
    overwrite : bool
        The recorder replaces an earlier run in ``out``.
    meta : dict
        The recorder: metadata stored in the result (the run's options).
    run : str, optional
        The run's identity (:func:`~dmpc.transports.zenoh.new_run_id`), in every envelope; ``None``: from
        the checkpoint (an agent that resumes) or the journal (a recorder restarted on its output), else
        agent 0's (which draws one).
    parent : int, optional
        The launcher's process id: the member stops (as on ``SIGTERM``) once that process is gone.
    """

    role: str
    member: int
    team: dict[str, Any]
    steps: int
    base_port: int | None = None
    record: str | None = None
    mode: str = "sync"
    period: float | None = None
    timeout: float = 2.0
    start_timeout: float = 30.0
    finish_timeout: float = 2.0
    host: str = HOST
    crash_at: int | None = None
    stall_at: int | None = None
    stall_seconds: float = 0.0
    endpoints: dict[str, str] | None = None
    recorder: bool = False
    security: dict[str, Any] | None = None
    step_window: int | None = None
    checkpoint: str | None = None
    resume: bool = False
    out: str | None = None
    mcap: bool = False
    overwrite: bool = False
    meta: dict[str, Any] = field(default_factory=dict)
    run: str | None = None
    parent: int | None = None

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ParameterError(f"role must be one of {ROLES}, got {self.role!r}")
        if self.mode not in MODES:
            raise ParameterError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.mode == "async" and not (self.period and self.period > 0):
            raise ParameterError(f"mode='async' needs a positive period (seconds per step), got {self.period!r}")
        N = len(self.team["x0"])
        if self.role == "agent" and not 0 <= self.member < N:
            raise ParameterError(f"member must be an agent index in 0..{N - 1}, got {self.member}")
        if self.role == "recorder" and not self.out:
            raise ParameterError("the recorder needs out= (its output directory)")
        if self.endpoints is None and self.base_port is None:
            raise ParameterError("a member needs endpoints= or base_port=")
        if self.resume and not self.checkpoint:
            raise ParameterError("resume=True needs checkpoint= (the state file to resume from)")
        if self.run is not None:
            check_run_id(self.run, "run")

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-able dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> MemberConfig:
        """Inverse of :meth:`to_dict`."""
        return cls(**dict(data))


def load_config(path: str | Path) -> MemberConfig:
    """Read a config file written by the launcher."""
    return MemberConfig.from_dict(json.loads(Path(path).read_text()))


# ---------------------------------------------------------------------- transports
def _members(cfg: MemberConfig, team: Team) -> list[int]:
    """Every member of the handshakes: the agents, the leader if any, the recorder if one takes part."""
    return list(range(team.N)) + ([LEADER] if team.leader is not None else []) + ([RECORDER] if cfg.recorder else [])


def _endpoints(cfg: MemberConfig, team: Team) -> dict[int, str]:
    everyone = [*range(team.N), LEADER, RECORDER]
    if cfg.endpoints is not None:
        out = {}
        for name, address in cfg.endpoints.items():
            m = member_from_name(str(name))
            if m is None:
                raise ParameterError(f"endpoints has an entry for {name!r}, which is no member's name")
            out[m] = str(address)
        return out
    assert cfg.base_port is not None
    return {m: f"{cfg.host}:{member_port(m, cfg.base_port, team.N)}" for m in everyone}


def shapes(team: Team) -> dict[int, tuple[int, int]]:
    """Return ``{member: (n, p)}``: the state and output sizes of every agent's messages and the leader's."""
    out = {a.id: (a.controller.n, a.controller.p) for a in team.agents}
    lead = team.leader_message(0)
    if lead is not None:
        out[LEADER] = (len(lead.state), len(lead.output) if lead.output is not None else len(lead.state))
    return out


def make_transport(cfg: MemberConfig, team: Team, sources: list[int], **options: Any) -> ZenohTransport:
    """Open the Zenoh transport of member ``cfg.member`` of ``team``, secured as ``cfg.security`` says.

    Parameters
    ----------
    cfg : MemberConfig
        The member's configuration (endpoints, mode, timeouts, security, step window).
    team : Team
        The team (handshake members, message sizes, ``max_age``).
    sources : list of int
        The members whose states it subscribes to.
    **options
        More :class:`~dmpc.transports.zenoh.ZenohTransport` options (``on_record``, ``subscribe_all``, ...).
    """
    sync = cfg.mode == "sync"
    kwargs: dict[str, Any] = {}
    endpoints = _endpoints(cfg, team)
    if cfg.security:
        kwargs = credentials_options(cfg, endpoints)
    return ZenohTransport(
        cfg.member, sources, _members(cfg, team), N=team.N, endpoints=endpoints,
        history=cfg.steps + 2 if sync else 64, block=sync, mode=cfg.mode, timeout=cfg.timeout, max_age=team.max_age,
        shapes=shapes(team), step_window=cfg.step_window, max_step=cfg.steps, run=options.pop("run", cfg.run),
        **kwargs, **options,
    )  # fmt: skip


def credentials_options(cfg: MemberConfig, endpoints: Mapping[int, str]) -> dict[str, Any]:
    """Check member ``cfg.member``'s credentials and return its transport's TLS, access control and authenticator.

    Raises
    ------
    CredentialError
        One line per fault of its files (:func:`~dmpc.runtime.security.check_member`), before any session opens.
    """
    from ..transports.zenoh import split_endpoint
    from .security import Credentials

    assert cfg.security is not None
    auth = cfg.security.get("auth", "ed25519")
    creds = Credentials(cfg.security["keys"], member_name(cfg.member))
    creds.check(fleet=cfg.security.get("fleet"), host=split_endpoint(endpoints[cfg.member])[0], auth=auth)
    return {"tls": creds.tls_config(), "access_control": creds.access_control(),
            "authenticator": creds.authenticator(auth)}  # fmt: skip


# ---------------------------------------------------------------------- agent process
class _Stop:
    """Set by ``SIGTERM`` or ``SIGINT``: the member stops between two steps and says goodbye.

    ``on_stop`` callables run in the handler too (a transport's :meth:`~ZenohTransport.interrupt`:
    a lockstep agent waiting for a neighbour that has already stopped stops waiting).
    """

    def __init__(self, parent: int | None = None) -> None:
        self.flag = threading.Event()
        self.on_stop: list[Callable[[], None]] = []
        #: Why the member stops: ``"signal"`` or ``"launcher_gone"`` (``None`` while it runs on).
        self.reason: str | None = None
        #: Wall time of the stop request.
        self.t_stop: float | None = None
        #: Stop requests so far (a second one, a second Ctrl-C, cuts a recorder's wait for the last records short).
        self.count = 0
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, self._handle)
        if parent is not None:
            threading.Thread(target=self._watch, args=(int(parent),), name="dmpc-parent-watch", daemon=True).start()

    def _watch(self, parent: int) -> None:
        """Stop once the launcher is gone (killed, say): its children would otherwise run on unsupervised."""
        while not self.flag.wait(0.2):
            if os.getppid() != parent:
                self._handle(reason="launcher_gone")
                return

    def _handle(self, *_: object, reason: str = "signal") -> None:
        self.count += 1
        if self.reason is None:
            self.reason, self.t_stop = reason, time.time()
        self.flag.set()
        for callback in self.on_stop:
            callback()

    def __bool__(self) -> bool:
        return self.flag.is_set()


#: Seconds a member that was asked to stop waits at most for the others' goodbyes.
STOP_GRACE = 1.0

#: Fault injection for tests: ``DMPC_END_DELAY="3:1.5,2:600"`` makes agent 3 publish its end record 1.5 s late
#: and agent 2 600 s late (as if the record were held up on its way, or the agent died before sending it).
END_DELAY_ENV = "DMPC_END_DELAY"


def _end_delay(text: str | None, agent: int) -> float:
    """Parse :data:`END_DELAY_ENV` and return agent ``agent``'s delay in seconds (0 when it has none)."""
    delays: dict[int, float] = {}
    for item in (text or "").replace(" ", "").split(","):
        if not item:
            continue
        who, sep, seconds = item.partition(":")
        try:
            if not sep:
                raise ValueError
            delays[int(who)] = value = float(seconds)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError
        except ValueError:
            raise ParameterError(f"{END_DELAY_ENV} must be a comma-separated list of AGENT:SECONDS (seconds finite "
                                 f"and >= 0), got {text!r}") from None  # fmt: skip
    return delays.get(int(agent), 0.0)


#: Seconds from the end of the start handshake to the first step of a paced fleet: every member leaves the
#: handshake within a few hello periods of the last ``ready``, and a loaded machine may hold one back for a
#: few tenths of a second more (it then starts behind and catches up).
START_MARGIN = 0.3


def _start_time(ready: float, period: float) -> float:
    """Return the common wall-clock origin of the step grid: after the handshake, on a multiple of ``period``."""
    return math.ceil((ready + START_MARGIN) / period) * period


def _sleep_until(t: float, stop: _Stop | None = None) -> None:
    delay = t - time.time()
    if delay > 0:
        if stop is None:
            time.sleep(delay)
        else:
            stop.flag.wait(delay)


def _flatten(arrays: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Return the arrays of :meth:`~dmpc.record.StepLog.arrays` as flat ``.npz`` entries (``extras.<name>``)."""
    out = {k: np.asarray(v) for k, v in arrays.items() if k != "extras" and v is not None}
    out.update({f"extras.{k}": np.asarray(v) for k, v in arrays["extras"].items()})
    return out


def _write(path: str | Path, record: Mapping[str, np.ndarray]) -> None:
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_suffix(".tmp.npz")
    np.savez(tmp, **record)
    os.replace(tmp, target)


def _tolist(value: Any) -> Any:
    return np.asarray(value).tolist()


def _last_row(sched: Scheduler, k: int, step_time: float, lag: float) -> dict[str, Any]:
    """Return the step record of step ``k`` of the scheduler's one local agent (JSON-able), just recorded."""
    rec = sched.record
    arrays = {"x": rec._x[-1], "y": rec._y[-1], "u": rec._u[-1], "du": rec._du[-1]}
    row: dict[str, Any] = {"kind": "step", "k": int(k), "g": int(rec.graph_index[-1])}
    row.update({name: _tolist(np.asarray(v)[0]) if not isinstance(v, list) else _tolist(v[0])
                for name, v in arrays.items()})  # fmt: skip
    for attr, column in rec._table.items():
        value = column[-1][0]
        row[attr] = value.item() if isinstance(value, np.generic) else value
    extras = {}
    for per in (rec._extras[-1] if rec.fields else {}, rec._stats[-1]):
        extras.update({name: _tolist(np.asarray(v)[0]) for name, v in per.items()})
    extras["step_time"] = float(step_time)
    extras["lag"] = float(lag)
    row["extras"] = extras
    row["alive"] = bool(rec._alive[-1][0])
    return row


def _checkpoint(path: str, k: int, agent: Any, t0: float, period: float | None, run: str | None) -> None:
    target = Path(path)
    tmp = target.with_name(target.name + ".tmp")
    tmp.write_text(json.dumps({"version": CHECKPOINT_VERSION, "agent": int(agent.id), "run": run, "step": int(k),
                               "x": agent.x.tolist(), "u_prev": agent.u_prev.tolist(), "t0": t0, "period": period,
                               "time": time.time()}))  # fmt: skip
    os.replace(tmp, target)


def load_checkpoint(path: str | Path, team: Team, agent: int, steps: int) -> dict[str, Any]:
    """Read and check agent ``agent``'s checkpoint (what ``--resume`` starts from), before anything is published.

    Parameters
    ----------
    path : path
        The checkpoint (JSON, written after every step).
    team : Team
        The fleet's team (the agent's state and input sizes).
    agent : int
        The agent resuming.
    steps : int
        The run's number of steps (the checkpoint's step must be in ``0..steps``).

    Returns
    -------
    dict
        ``step`` (int), ``x`` (n,) and ``u_prev`` (m,) finite arrays, ``t0`` and ``period`` (float or
        ``None``), ``run`` (str or ``None``).

    Raises
    ------
    CheckpointError
        The file is missing, unreadable, torn (not JSON), of another agent, or holds a step outside
        ``0..steps``, a state or input of the wrong size, or a non-finite one; the message names the file.
    """
    file = Path(path)
    where = f"checkpoint {file}"
    try:
        doc = json.loads(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CheckpointError(f"{where} does not exist: nothing to resume from (start without --resume)") from None
    except OSError as exc:
        raise CheckpointError(f"{where} cannot be read: {exc.strerror or exc}") from exc
    except (UnicodeDecodeError, ValueError) as exc:
        raise CheckpointError(f"{where} is torn or corrupted (not JSON: {exc})") from exc
    if not isinstance(doc, dict):
        raise CheckpointError(f"{where} is not a checkpoint (a JSON object), got {type(doc).__name__}")
    ctrl = team.agents[agent].controller
    if "agent" in doc and doc["agent"] != agent:
        raise CheckpointError(f"{where} is agent {doc['agent']!r}'s, not agent {agent}'s")
    if doc.get("version", CHECKPOINT_VERSION) != CHECKPOINT_VERSION:
        raise CheckpointError(f"{where} has version {doc.get('version')!r}; this dmpc reads {CHECKPOINT_VERSION}")
    step = doc.get("step")
    if isinstance(step, bool) or not isinstance(step, int) or not 0 <= step <= steps:
        raise CheckpointError(f"{where}: step must be an integer in 0..{steps}, got {step!r}")
    out: dict[str, Any] = {"step": step}
    for key, size in (("x", int(ctrl.n)), ("u_prev", int(ctrl.m))):
        value = doc.get(key)
        ok = isinstance(value, list) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        if not ok or len(value) != size:
            raise CheckpointError(f"{where}: {key} must be {size} numbers (agent {agent}'s size), got {value!r}"[:300])
        arr = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise CheckpointError(f"{where}: {key} is not finite ({value}); it is never published")
        out[key] = arr
    for key in ("t0", "period"):
        value = doc.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float) or
                                  not math.isfinite(value) or (key == "period" and value <= 0)):  # fmt: skip
            raise CheckpointError(f"{where}: {key} must be a finite number or null, got {value!r}")
        out[key] = None if value is None else float(value)
    run = doc.get("run")
    if run is not None:
        try:
            check_run_id(run, f"{where}: run")
        except ParameterError as exc:
            raise CheckpointError(str(exc)) from None
    out["run"] = run
    return out


def _join(cfg: MemberConfig, transport: ZenohTransport, sources: list[int], saved: Mapping[str, Any]) -> int:
    """Return the step at which a restarted agent rejoins the running fleet.

    It first waits (at most ``start_timeout``) to hear the recorder, if one
    takes part.  Free-running (``"async"``): the step of the fleet's clock now (its origin
    and period are in the checkpoint).  Lockstep: the newest step its sources
    publish (waiting for one of them at most ``start_timeout``), never before
    the checkpoint's step.
    """
    k = int(saved["step"])
    if cfg.recorder:  # its hello proves the link is up and it knows our subscriptions, so it hears our start
        deadline = time.monotonic() + cfg.start_timeout
        while RECORDER not in transport.hellos() and time.monotonic() < deadline and not transport.interrupted:
            time.sleep(0.01)
    if cfg.mode == "async" and saved.get("t0") is not None and cfg.period:
        return max(k, math.ceil((time.time() - float(saved["t0"])) / cfg.period))
    transport.step = None  # the fleet has moved on: no step window until we know where it is
    heard = transport.wait_any(sources, cfg.start_timeout) if sources else {}
    steps = [r.message.step for r in heard.values() if 0 <= r.message.step <= cfg.steps]
    return max([k, *steps])


def run_agent(config: MemberConfig | Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Run one agent's steps of the team loop in this process.

    After each ``Scheduler.step(k)`` the agent publishes its step record for
    the recorder (``fleet/<i>/record``) and, with ``checkpoint=``, saves its
    state; ``SIGTERM``/``SIGINT`` stop it between two steps.

    Parameters
    ----------
    config : MemberConfig or mapping
        The member's configuration (``role="agent"``).

    Returns
    -------
    dict of str to numpy.ndarray
        Empty when it was stopped before the fleet started.  Else its own record (also written to
        ``config.record`` when given): the
        scheduler's record of this one agent (``x`` (K+1, 1, n), ``y``, ``u``,
        ``du``, ``status``, ``solve_time``, ``iterations``, ``fallback``,
        ``graph_index``, and ``extras.<name>`` for the controller's fields and
        the transport's statistics: ``extras.age_steps``, ``extras.age_seconds``,
        ``extras.transit`` (K, 1, N), ``extras.leader_age``,
        ``extras.wait_time``, ``extras.timed_out``, ``extras.refused``), plus
        ``extras.step_time`` (K, 1) wall seconds per step, ``extras.lag`` (K, 1) seconds
        each step started after its slot ``t0 + k * period`` (``nan`` without a period), ``first_step``,
        ``completed`` (the step it stopped at), the handshake times, the ``pid``, and ``stop_reason`` (``""``,
        ``"signal"`` or ``"launcher_gone"``) and ``stop_latency`` (seconds, ``nan`` when it ran to the end): what
        its end record says.
    """
    cfg = config if isinstance(config, MemberConfig) else MemberConfig.from_dict(config)
    if cfg.role != "agent":
        raise ParameterError(f"run_agent needs role='agent', got {cfg.role!r}")
    team = build_member_team(cfg.team)
    i, steps = cfg.member, cfg.steps
    agent = team.agents[i]
    saved = load_checkpoint(cfg.checkpoint, team, i, steps) if cfg.resume and cfg.checkpoint else None
    run = cfg.run
    if saved is not None:
        if run is not None and saved["run"] is not None and saved["run"] != run:
            raise CheckpointError(f"checkpoint {cfg.checkpoint} belongs to run {saved['run']!r}, not to {run!r}")
        run = run or saved["run"]
        agent.x = saved["x"]
        agent.u_prev = saved["u_prev"]
    end_delay = _end_delay(os.environ.get(END_DELAY_ENV), i)
    stop = _Stop(cfg.parent)
    t_open = time.time()
    sources = member_sources(team, i)
    transport = make_transport(cfg, team, sources, run=run)
    stop.on_stop.append(transport.interrupt)
    own_plant = AgentPlants([team.plant.plants[i]])  # type: ignore[union-attr]
    sched = Scheduler(team, transport, local=[i], publish_leader=False, plant=own_plant)
    step_time: list[float] = []
    lags: list[float] = []
    first = k_end = 0
    t0 = t_ready = time.time()
    try:
        if saved is None:
            try:
                ready = transport.barrier(cfg.start_timeout)
            except TransportInterrupted:
                return {}  # stopped before the fleet started: no step ran, nothing to record
            t_ready = time.time()
            # x(0) goes out at once: with a period, it has until t0 (>= START_MARGIN later) to arrive.
            sched.start()
            t0 = _start_time(ready, cfg.period) if cfg.period else t_ready
        else:
            first = _join(cfg, transport, sources, saved)
            if stop:
                return {}
            transport.step = first
            t_ready = time.time()
            t0 = float(saved["t0"]) if saved.get("t0") is not None else t_ready - first * (cfg.period or 0.0)
            transport.publish(agent.message(first, first * team.dt))
        y0 = np.asarray(agent.y, dtype=float)
        transport.publish_record(json.dumps({"kind": "start", "k": first, "x": agent.x.tolist(), "y": y0.tolist(),
                                             "resumed": saved is not None, "pid": os.getpid(), "t_open": t_open,
                                             "t_ready": t_ready, "t0": t0}).encode())  # fmt: skip
        k_end = first
        for k in range(first, steps):
            if cfg.period:
                _sleep_until(t0 + k * cfg.period, stop)
            if stop:
                break
            if cfg.crash_at is not None and k == cfg.crash_at:
                os.kill(os.getpid(), signal.SIGKILL)
            if cfg.stall_at is not None and k == cfg.stall_at:
                time.sleep(cfg.stall_seconds)
            # How late the step starts after its slot t0 + k * period (an agent behind runs back to back).
            lag = time.time() - (t0 + k * cfg.period) if cfg.period else math.nan
            start = time.perf_counter()
            try:
                sched.step(k)
            except TransportInterrupted:  # stopping while waiting for the step's messages: step k did not run
                break
            elapsed = time.perf_counter() - start
            step_time.append(elapsed)
            lags.append(lag)
            transport.publish_record(json.dumps(_last_row(sched, k, elapsed, lag)).encode())
            k_end = k + 1
            if cfg.checkpoint:
                _checkpoint(cfg.checkpoint, k + 1, agent, t0, cfg.period, transport.run)
        t_end = time.time()
        stop_reason, stop_latency = stop.reason, None if stop.t_stop is None else t_end - stop.t_stop
        if end_delay:
            time.sleep(end_delay)  # the fault injected: the end record leaves late
        transport.publish_record(json.dumps({
            "kind": "end", "completed": k_end, "t_end": t_end, "stopped": stop_reason is not None,
            "stop_reason": stop_reason, "stop_latency": stop_latency, "received": transport.received_count,
            "refused": dict(transport.refused)}).encode())  # fmt: skip
        # Stopping on a signal, the others stop too: a short goodbye, not the whole finish_timeout.
        unfinished = transport.finish(min(cfg.finish_timeout, STOP_GRACE) if stop else cfg.finish_timeout,
                                      completed=k_end)  # fmt: skip
    finally:
        transport.close()
    arrays = sched.record.arrays()
    arrays["extras"]["step_time"] = np.array(step_time).reshape(-1, 1)
    arrays["extras"]["lag"] = np.array(lags).reshape(-1, 1)
    record = _flatten(arrays)
    record.update({
        "first_step": np.array(first), "completed": np.array(k_end), "t_open": np.array(t_open),
        "t_ready": np.array(t_ready), "t0": np.array(t0), "t_end": np.array(t_end),
        "unfinished_peers": np.array(unfinished, dtype=int), "messages_received": np.array(transport.received_count),
        "pid": np.array(os.getpid()), "stop_reason": np.array(stop_reason or ""),
        "stop_latency": np.array(math.nan if stop_latency is None else stop_latency),
    })  # fmt: skip
    if cfg.record:
        _write(cfg.record, record)
    return record


# ---------------------------------------------------------------------- leader process
def run_leader(config: MemberConfig | Mapping[str, Any]) -> None:
    """Run the leader: publish ``team.leader_message(k)`` for ``k = 0..steps-1`` on ``fleet/leader/state``.

    In ``"sync"`` mode step ``k + 1`` goes out once every pinned follower
    still alive has published its state of step ``k + 1`` (or after
    ``timeout``); in ``"async"`` mode on the fleet's clock.
    """
    cfg = config if isinstance(config, MemberConfig) else MemberConfig.from_dict(config)
    if cfg.role != "leader":
        raise ParameterError(f"run_leader needs role='leader', got {cfg.role!r}")
    stop = _Stop(cfg.parent)
    team = build_member_team(cfg.team)
    if team.leader is None:
        raise ParameterError("the team spec has no leader")
    followers = [int(j) for j in np.flatnonzero(team.pinning > 0)]
    sync = cfg.mode == "sync"
    transport = make_transport(cfg, team, followers)
    stop.on_stop.append(transport.interrupt)
    try:
        try:
            ready = transport.barrier(cfg.start_timeout)
        except TransportInterrupted:
            return  # stopped before the fleet started
        transport.publish(team.leader_message(0))  # type: ignore[arg-type]
        t0 = _start_time(ready, cfg.period) if cfg.period else time.time()
        for k in range(cfg.steps - 1):
            if stop:
                break
            transport.step = k + 1
            if sync:
                transport.wait_for([j for j in followers if transport.alive(j, k + 1)], k + 1, cfg.timeout)
            elif cfg.period:
                _sleep_until(t0 + k * cfg.period, stop)
            transport.publish(team.leader_message(k + 1))  # type: ignore[arg-type]
        transport.finish(min(cfg.finish_timeout, STOP_GRACE) if stop else cfg.finish_timeout)
    finally:
        transport.close()
