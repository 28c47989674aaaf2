"""Fleet files: one TOML file describes a fleet of robots, what every ``dmpc agent`` and the recorder run.

Schema (every key is checked; unknown keys are refused with their name)::

    name = "thesis-ch3-si"        # the fleet's name (labels, certificates)
    description = "..."           # optional
    steps = 200                   # steps of a run (``--steps`` overrides)
    mode = "lockstep"             # "lockstep" (wait for each step's messages) or "free" (free-running at `rate`)
    rate = 10.0                   # Hz: the step rate when free-running (lockstep runs as fast as messages allow)
    timeout = 2.0                 # lockstep: seconds to wait for a step's messages, then use the newest
    max_age = 3                   # messages older than this many steps are not used (and not waited for)
    start_timeout = 30.0          # seconds for the start handshake (and for a restarted agent to rejoin)
    finish_timeout = 2.0          # seconds an agent waits for the others (and the recorder) at the end
    # team options of dmpc.simulate: exchange, weighted, leader_preview, solver, solver_settings,
    # collision_graph ("all", "communication" or a matrix), estimate_disturbance

    [topology]                    # who hears whom: a[i][j] > 0 iff agent i receives from agent j
    kind = "periodic"             # "fixed", "periodic", "schedule" or "random" (dmpc.graphs)
    graphs = [[[0, 0], [1, 0]], [[0, 1], [0, 0]]]   # adjacency matrices, or instead:
    library = "thesis_ch3_switching"                 # a function of dmpc.graphs (called with N if it takes it)
    dwell = 1                     # periodic, random: steps each graph is held
    indices = [0, 1, 1]           # schedule: graph index per step; after = "hold" | "cycle"
    seed = 0                      # random

    [controllers.NAME]            # one table per controller: the spec dmpc.controllers.build takes
    type = "CondensedMPC"         # or "UnicycleNMPC", with that class's parameters
    Hp = 6
    Hu = 2
    model = { kind = "single_integrator", T = 0.1 }

    [[agents]]                    # one table per agent, agent i is the i-th
    controller = "NAME"
    x0 = [50.0]                   # initial state
    u0 = [0.0]                    # optional: input before the first step
    offset = [0.5, 0.0]           # optional: formation offset on the shared output
    pinning = 1.0                 # optional (with a leader): weight of the leader in its reference
    endpoint = "127.0.0.2:7447"   # host:port it listens on (the robot's address)

    [leader]                      # optional
    kind = "unicycle"             # "constant" (value = [...]), "function" (ref = "module:function") or
    v = 0.2                       # "unicycle": a leader driving at v (m/s), omega (rad/s) from pose
    omega = 0.8
    pose = [0.0, 0.0, 0.0]
    endpoint = "127.0.0.1:7450"

    [recorder]                    # optional: where `dmpc fleet record` listens; mcap = true also writes run.mcap
    endpoint = "127.0.0.1:7451"
    mcap = true
    required = true               # agents wait for the recorder in the start handshake

    [security]
    enabled = "auto"              # "auto": on once credentials exist, and required outside loopback; true; false
    keys = "NAME.keys"            # credentials directory, relative to this file (`dmpc fleet keys FILE` creates it)
    auth = "ed25519"              # message authenticator: "ed25519" (per agent) or "hmac" (fleet key)
    step_window = 100             # refuse messages more than this many steps from the receiver's own

Defaults: the leader listens on agent 0's host at the agents' highest port + 1,
the recorder at + 2.  :func:`load_fleet` validates the whole team with
:func:`~dmpc.scheduler.build_team` before anything starts, so a fleet file that
``dmpc agent`` accepts is a team that :func:`dmpc.simulate` runs too
(:meth:`Fleet.simulate`).
"""

from __future__ import annotations

import inspect
import sys
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import graphs
from ..controllers import build
from ..errors import DMPCError, ParameterError
from ..messages import LEADER
from ..results import SimulationResult
from ..scheduler import Team, build_team
from ..transports.zenoh import RECORDER, is_loopback, member_from_name, member_name, split_endpoint
from .node import MemberConfig, UnicycleLeader, team_spec
from .security import AUTH, MANIFEST

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["FLEET_MODES", "Fleet", "load_fleet"]

#: Timing modes of a fleet file: ``mode`` of the transport they select.
FLEET_MODES = {"lockstep": "sync", "free": "async"}

_TOP = {"name", "description", "steps", "mode", "rate", "timeout", "max_age", "start_timeout", "finish_timeout",
        "exchange", "weighted", "leader_preview", "solver", "solver_settings", "collision_graph",
        "estimate_disturbance", "topology", "controllers", "agents", "leader", "recorder", "security"}  # fmt: skip
_AGENT = {"controller", "x0", "u0", "offset", "pinning", "endpoint", "id"}
_LEADER = {"kind", "value", "ref", "v", "omega", "pose", "endpoint"}
_RECORDER = {"endpoint", "mcap", "required"}
_SECURITY = {"enabled", "keys", "auth", "step_window"}
_TOPOLOGY = {"kind", "graphs", "library", "dwell", "indices", "after", "seed"}


def _unknown(where: str, table: Mapping[str, Any], known: set[str]) -> None:
    extra = sorted(set(table) - known)
    if extra:
        raise ParameterError(f"{where} has unknown keys {extra}; known: {sorted(known)}")


@dataclass
class Fleet:
    """A fleet file, validated: the team, the endpoints, the timing and the security of every member.

    Attributes
    ----------
    path : Path or None
        The file it was read from.
    name : str
        The fleet's name.
    team : Team
        The validated team (:func:`~dmpc.scheduler.build_team`).
    spec : dict
        The JSON team spec every member rebuilds the team from (:func:`~dmpc.runtime.node.team_spec`).
    steps : int
        Steps of a run.
    mode : {"lockstep", "free"}
        Timing mode.
    rate : float or None
        Steps per second (required when free-running).
    timeout, start_timeout, finish_timeout : float
        Seconds (see the module docstring).
    endpoints : dict of str to str
        ``{member name: "host:port"}`` for every agent, the leader (if any) and the recorder.
    recorder_required : bool
        Agents wait for the recorder in the start handshake.
    mcap : bool
        The recorder also writes an MCAP file.
    keys : Path
        The credentials directory.
    auth : str
        Message authenticator (``"ed25519"`` or ``"hmac"``).
    secured : bool
        Whether the fleet runs with its credentials (TLS, access control, authenticators).
    step_window : int
        Refusal window around a receiver's own step.
    options : dict
        The team options as given to :func:`dmpc.simulate` (for :meth:`simulate`).
    """

    path: Path | None
    name: str
    team: Team
    spec: dict[str, Any]
    steps: int
    mode: str
    rate: float | None
    timeout: float
    start_timeout: float
    finish_timeout: float
    endpoints: dict[str, str]
    recorder_required: bool
    mcap: bool
    keys: Path
    auth: str
    secured: bool
    step_window: int
    options: dict[str, Any] = field(default_factory=dict)
    controllers: list[Any] = field(default_factory=list)
    topology: Any = None
    x0: list[list[float]] = field(default_factory=list)

    @property
    def period(self) -> float | None:
        """Seconds per step when free-running (``1 / rate``); ``None`` in lockstep (as fast as the messages allow)."""
        return None if self.rate is None or self.mode != "free" else 1.0 / self.rate

    def members(self) -> list[int]:
        """Every member id: the agents, the leader (if any), the recorder."""
        return [*range(self.team.N), *([LEADER] if self.team.leader is not None else []), RECORDER]

    def hosts(self) -> dict[str, str]:
        """Return ``{member name: host}`` (what :func:`~dmpc.runtime.security.create_keys` takes)."""
        return {name: split_endpoint(address)[0] for name, address in self.endpoints.items()}

    def member_config(
        self,
        member: int | str,
        *,
        checkpoint: str | Path | None = None,
        resume: bool = False,
        out: str | Path | None = None,
        record: str | Path | None = None,
        overwrite: bool = False,
    ) -> MemberConfig:
        """Return the configuration of one member (what ``dmpc agent FILE --id K`` runs).

        Parameters
        ----------
        member : int or str
            Agent index, ``"leader"`` or ``"recorder"``.
        checkpoint : path, optional
            An agent's state file (written every step; ``resume`` reads it).
        resume : bool
            Rejoin a running fleet from ``checkpoint``.
        out : path, optional
            The recorder's output directory.
        record : path, optional
            An agent's own ``.npz`` record.
        overwrite : bool
            The recorder replaces an earlier run in ``out``.

        Raises
        ------
        ParameterError
            If ``member`` is not a member of this fleet.
        """
        m = member if isinstance(member, int) else member_from_name(str(member))
        if m is None or m not in self.members():
            lead = ", leader" if self.team.leader is not None else ""
            raise ParameterError(
                f"--id must be an agent index in 0..{self.team.N - 1}{lead} or recorder, got {member!r}"
            )
        role = "leader" if m == LEADER else "recorder" if m == RECORDER else "agent"
        security = {"keys": str(self.keys), "auth": self.auth} if self.secured else None
        meta = {"label": self.name, "fleet": str(self.path) if self.path else None, **self.meta_options()}
        return MemberConfig(
            role=role, member=m, team=self.spec, steps=self.steps, endpoints=dict(self.endpoints),
            mode=FLEET_MODES[self.mode], period=self.period, timeout=self.timeout, start_timeout=self.start_timeout,
            finish_timeout=self.finish_timeout, recorder=self.recorder_required or m == RECORDER, security=security,
            step_window=self.step_window, checkpoint=None if checkpoint is None else str(checkpoint), resume=resume,
            out=None if out is None else str(out), record=None if record is None else str(record), mcap=self.mcap,
            overwrite=overwrite, meta=meta,
        )  # fmt: skip

    def meta_options(self) -> dict[str, Any]:
        """Return the JSON-able options the recorder stores in the result's metadata."""
        lead = self.spec.get("leader")
        return {"leader": lead.get("value") if lead and lead["kind"] == "constant" else (repr(lead) if lead else None)}

    def simulate(self, steps: int | None = None, engine: str | None = "agents") -> SimulationResult:
        """Run the same team with :func:`dmpc.simulate` in this process (``steps`` defaults to the file's).

        ``engine="agents"`` (default): the per-agent loop each process of the fleet runs, so the
        fleet's record equals this run bit for bit; ``None`` lets :func:`dmpc.simulate` choose.
        """
        from ..scheduler import simulate

        return simulate(self.controllers, self.topology, self.x0, self.steps if steps is None else steps,
                        **self.options, progress=False, label=self.name, engine=engine)  # fmt: skip


def _number(where: str, value: Any, *, integer: bool = False, positive: bool = True) -> Any:
    ok = isinstance(value, int) if integer else isinstance(value, int | float)
    if not ok or isinstance(value, bool) or (positive and value <= 0):
        kind = "an integer" if integer else "a number"
        raise ParameterError(f"{where} must be {kind}{' > 0' if positive else ''}, got {value!r}")
    return value


def _topology(where: str, table: Mapping[str, Any], N: int) -> Any:
    _unknown(where, table, _TOPOLOGY)
    kind = table.get("kind", "fixed")
    if "library" in table:
        fn = getattr(graphs, str(table["library"]), None)
        if fn is None or not callable(fn):
            raise ParameterError(f"{where}.library must name a function of dmpc.graphs, got {table['library']!r}")
        params = inspect.signature(fn).parameters
        mats = fn(N) if params and next(iter(params.values())).default is inspect.Parameter.empty else fn()
        mats = list(mats) if isinstance(mats, list | tuple) else [mats]
    elif "graphs" in table:
        mats = table["graphs"]
        if mats and not isinstance(mats[0][0], list):
            mats = [mats]  # one matrix
    else:
        raise ParameterError(f"{where} needs graphs = [...] (adjacency matrices) or library = '<dmpc.graphs name>'")
    desc: dict[str, Any] = {"kind": kind, "graphs": [_dense(m) for m in mats], "dwell": table.get("dwell", 1),
                            "indices": table.get("indices"), "after": table.get("after", "hold"),
                            "seed": table.get("seed", 0)}  # fmt: skip
    if kind == "schedule" and desc["indices"] is None:
        raise ParameterError(f"{where}: kind = 'schedule' needs indices = [...]")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # graphs without a spanning tree: dmpc.simulate warns too
        return graphs.from_description(desc)


def _dense(m: Any) -> list[list[float]]:
    import numpy as np

    return np.asarray(m.toarray() if hasattr(m, "toarray") else m, dtype=float).tolist()


def _leader(where: str, table: Mapping[str, Any]) -> Any:
    _unknown(where, table, _LEADER)
    kind = table.get("kind", "constant")
    if kind == "constant":
        if "value" not in table:
            raise ParameterError(f"{where}: kind = 'constant' needs value = [...]")
        return table["value"]
    if kind == "function":
        from .node import leader_from_spec

        return leader_from_spec({"kind": "function", "ref": table.get("ref", "")})
    if kind == "unicycle":
        pose = tuple(float(c) for c in table.get("pose", (0.0, 0.0, 0.0)))
        if len(pose) != 3:
            raise ParameterError(f"{where}.pose must be (x, y, theta), got {table.get('pose')!r}")
        v = _number(f"{where}.v", table.get("v"), positive=False)
        omega = _number(f"{where}.omega", table.get("omega", 0.0), positive=False)
        return UnicycleLeader(float(v), float(omega), pose)  # type: ignore[arg-type]
    raise ParameterError(f"{where}.kind must be 'constant', 'function' or 'unicycle', got {kind!r}")


def load_fleet(path: str | Path, *, mode: str | None = None, steps: int | None = None) -> Fleet:
    """Read and validate a fleet file (schema in the module docstring).

    Parameters
    ----------
    path : path
        The TOML file.
    mode : {"lockstep", "free"}, optional
        Overrides the file's timing mode.
    steps : int, optional
        Overrides the file's number of steps.

    Returns
    -------
    Fleet
        The validated fleet.

    Raises
    ------
    ParameterError
        A key that is unknown, missing or invalid (named in the message), a team
        that :func:`~dmpc.scheduler.build_team` refuses, or a fleet that must be
        secured and has no credentials.
    """
    file = Path(path)
    where = file.name
    try:
        doc = tomllib.loads(file.read_text())
    except OSError as exc:
        raise ParameterError(f"fleet file {file} cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"fleet file {file} is not valid TOML: {exc}") from None
    _unknown(where, doc, _TOP)
    name = str(doc.get("name", file.stem))
    agents = doc.get("agents")
    if not isinstance(agents, list) or not agents:
        raise ParameterError(f"{where} needs at least one [[agents]] table")
    N = len(agents)
    ctrl_tables = doc.get("controllers")
    if not isinstance(ctrl_tables, dict) or not ctrl_tables:
        raise ParameterError(f"{where} needs a [controllers.NAME] table per controller")
    built: dict[str, Any] = {}
    for cname, spec in ctrl_tables.items():
        try:
            built[cname] = build(dict(spec))
        except (DMPCError, KeyError, TypeError, ValueError) as exc:
            raise ParameterError(f"{where}: controllers.{cname} is not a controller spec: {exc}") from None
    ctrls, x0, u0, offsets, pinning, endpoints = [], [], [], [], [], {}
    for i, a in enumerate(agents):
        w = f"{where}: agents[{i}]"
        _unknown(w, a, _AGENT)
        if "id" in a and a["id"] != i:
            raise ParameterError(f"{w}.id must be {i} (agents are numbered in file order), got {a['id']!r}")
        if a.get("controller") not in built:
            raise ParameterError(f"{w}.controller must be one of {sorted(built)}, got {a.get('controller')!r}")
        ctrls.append(built[a["controller"]])
        if "x0" not in a:
            raise ParameterError(f"{w}.x0 (the initial state) is required")
        x0.append([float(v) for v in a["x0"]])
        u0.append(a.get("u0"))
        offsets.append(a.get("offset"))
        pinning.append(float(a.get("pinning", 0.0)))
        if "endpoint" not in a:
            raise ParameterError(f"{w}.endpoint ('host:port' it listens on) is required")
        split_endpoint(a["endpoint"])
        endpoints[str(i)] = str(a["endpoint"])
    host0 = split_endpoint(endpoints["0"])[0]
    top_port = max(split_endpoint(e)[1] for e in endpoints.values())
    lead_table = doc.get("leader")
    leader = _leader(f"{where}: leader", lead_table) if lead_table else None
    if leader is not None:
        endpoints["leader"] = str(lead_table.get("endpoint", f"{host0}:{top_port + 1}"))
    rec = doc.get("recorder", {})
    _unknown(f"{where}: recorder", rec, _RECORDER)
    endpoints["recorder"] = str(rec.get("endpoint", f"{host0}:{top_port + 2}"))
    for e in endpoints.values():
        split_endpoint(e)
    if len(set(endpoints.values())) != len(endpoints):
        raise ParameterError(f"{where}: two members share an endpoint: {endpoints}")
    if "topology" not in doc:
        raise ParameterError(f"{where} needs a [topology] table")
    topology = _topology(f"{where}: topology", doc["topology"], N)

    fmode = mode or doc.get("mode", "lockstep")
    if fmode not in FLEET_MODES:
        raise ParameterError(f"mode must be one of {sorted(FLEET_MODES)}, got {fmode!r}")
    rate = doc.get("rate")
    if rate is not None:
        rate = float(_number(f"{where}: rate", rate))
    if fmode == "free" and rate is None:
        raise ParameterError(f"{where}: mode = 'free' needs rate = <steps per second>")
    nsteps = int(_number("steps", steps if steps is not None else doc.get("steps", 100), integer=True))
    team_keys = ("exchange", "weighted", "leader_preview", "solver", "solver_settings", "collision_graph",
                 "estimate_disturbance", "max_age")  # fmt: skip
    options: dict[str, Any] = {k: doc[k] for k in team_keys if k in doc}
    if any(o is not None for o in offsets):
        if not all(o is not None for o in offsets):
            raise ParameterError(f"{where}: give an offset to every agent or to none")
        options["offsets"] = offsets
    if leader is not None:
        options["leader"] = leader
        options["pinning"] = pinning
    elif any(pinning):
        raise ParameterError(f"{where}: agents have a pinning but there is no [leader]")
    if any(u is not None for u in u0):
        options["u0"] = [u if u is not None else [0.0] * c.m for u, c in zip(u0, ctrls)]
    try:
        team = build_team(ctrls, topology, x0, **options)
    except TypeError as exc:
        raise ParameterError(f"{where}: {exc}") from None
    spec_opts = {k: options.get(k) for k in ("solver", "solver_settings", "exchange", "collision_graph")}
    from .launch import check_spec

    spec = check_spec(team, team_spec(team, leader=leader, estimate_disturbance=bool(options.get(
        "estimate_disturbance", False)), **spec_opts))  # fmt: skip

    sec = doc.get("security", {})
    _unknown(f"{where}: security", sec, _SECURITY)
    keys = file.parent / str(sec.get("keys", f"{file.stem}.keys"))
    auth = str(sec.get("auth", "ed25519"))
    if auth not in AUTH:
        raise ParameterError(f"{where}: security.auth must be one of {AUTH}, got {auth!r}")
    enabled = sec.get("enabled", "auto")
    if enabled not in ("auto", True, False):
        raise ParameterError(f"{where}: security.enabled must be 'auto', true or false, got {enabled!r}")
    have_keys = (keys / MANIFEST).exists()
    outside = [n for n, e in endpoints.items() if not is_loopback(split_endpoint(e)[0])]
    if enabled is True and not have_keys:
        raise ParameterError(f"{where}: security is on but {keys} holds no credentials; run `dmpc fleet keys {file}`")
    if enabled == "auto" and outside and not have_keys:
        raise ParameterError(f"{where}: members {outside} listen outside loopback, so the fleet must be secured and "
                             f"{keys} holds no credentials; run `dmpc fleet keys {file}` first")  # fmt: skip
    if enabled is False and outside:
        warnings.warn(f"{where}: security is off although members {outside} listen outside loopback: anyone on "
                      "the network can read and steer this fleet", stacklevel=2)  # fmt: skip
    secured = have_keys and enabled is not False
    window = int(_number(f"{where}: security.step_window", sec.get("step_window", 100), integer=True))
    return Fleet(
        path=file, name=name, team=team, spec=spec, steps=nsteps, mode=fmode, rate=rate,
        timeout=float(_number("timeout", doc.get("timeout", 2.0))),
        start_timeout=float(_number("start_timeout", doc.get("start_timeout", 30.0))),
        finish_timeout=float(_number("finish_timeout", doc.get("finish_timeout", 2.0), positive=False)),
        endpoints=endpoints, recorder_required=bool(rec.get("required", True)), mcap=bool(rec.get("mcap", False)),
        keys=keys, auth=auth, secured=secured, step_window=window, options=options, controllers=ctrls,
        topology=topology, x0=x0,
    )  # fmt: skip


def member_label(member: int) -> str:
    """Return ``"agent 3"``, ``"leader"`` or ``"recorder"`` (for messages and logs)."""
    name = member_name(member)
    return f"agent {name}" if name.isdigit() else name
