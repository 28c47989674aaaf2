"""Fleet files: one TOML file describes a fleet of robots, what every ``dmpc agent`` and the recorder run.

Schema (every key is checked once, here, for its type and range; unknown keys are refused with their name)::

    name = "thesis-ch3-si"        # the fleet's name (labels, certificates, output and key folders): letters,
                                  # digits, '.', '_', '-' (no path)
    description = "..."           # optional
    steps = 200                   # steps of a run (``--steps`` overrides), 1..10**9
    mode = "lockstep"             # "lockstep" (wait for each step's messages) or "free" (free-running at `rate`)
    rate = 10.0                   # Hz, [1/900, 1000]: the step rate when free-running (lockstep runs as fast
                                  # as messages allow)
    timeout = 2.0                 # lockstep: seconds (0, 3600] to wait for a step's messages, then use the newest
    max_age = 3                   # messages older than this many steps are not used (and not waited for)
    start_timeout = 30.0          # seconds (0, 86400] for the start handshake (and for a restarted agent to rejoin)
    finish_timeout = 2.0          # seconds [0, 3600] an agent waits for the others (and the recorder) at the end
    insecure = false              # true: run without credentials (warned at start, stored in the record)
    # team options (dmpc.TeamOptions, by the same name, check and default): exchange, weighted, leader_preview,
    # solver, solver_settings, collision_graph ("all", "communication" or a matrix), estimate_disturbance, max_age

    [topology]                    # who hears whom: a[i][j] > 0 iff agent i receives from agent j
    kind = "periodic"             # "fixed", "periodic", "schedule" or "random" (dmpc.graphs)
    graphs = [[[0, 0], [1, 0]], [[0, 1], [0, 0]]]   # N x N adjacency matrices (one matrix for "fixed"), or:
    library = "thesis_ch3_switching"                 # a function of dmpc.graphs (called with N if it takes it)
    dwell = 1                     # periodic, random: steps each graph is held
    indices = [0, 1, 1]           # schedule: graph index per step; after = "hold" | "cycle"
    seed = 0                      # random

    [controllers.NAME]            # one table per controller: the spec dmpc.controllers.build takes
    type = "CondensedMPC"         # or "UnicycleNMPC", with that class's parameters (Hp, Hu, model.dim <= 1000)
    Hp = 6
    Hu = 2
    model = { kind = "single_integrator", T = 0.1 }

    [[agents]]                    # one table per agent, agent i is the i-th
    controller = "NAME"
    x0 = [50.0]                   # initial state (n finite numbers)
    u0 = [0.0]                    # optional: input before the first step (m)
    offset = [0.5, 0.0]           # optional: formation offset on the shared output (p)
    pinning = 1.0                 # optional (with a leader): weight >= 0 of the leader in its reference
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
    keys = "NAME.keys"            # credentials directory, relative to this file (`dmpc fleet up` creates it when
                                  # there is none; `dmpc fleet keys FILE` does on its own)
    auth = "ed25519"              # message authenticator: "ed25519" (per agent) or "hmac" (fleet key)
    step_window = 100             # refuse messages more than this many steps from the receiver's own
    insecure = false              # the same as the top-level key (give it in one place)
    enabled = "auto"              # older spelling: "auto" or true (secured), false (= insecure = true)

    [ros2]                        # optional: the fleet drives ROS 2 robots (`dmpc ros2 ...`); its keys, and the
    domain = 0                    # members' `namespace`, `remap`, `twist_stamped`, `odom_origin` (and the leader's
                                  # `x0`), are documented in dmpc.ros2.fleet; a ROS 2 fleet needs no `endpoint`

Defaults: the leader listens on agent 0's host at the agents' highest port + 1,
the recorder at + 2.  A fleet is secured unless the file says ``insecure = true``:
its members need their credentials (:mod:`~dmpc.runtime.security`).

Each table has its own table of known keys (:data:`SCHEMA`: a :class:`Key`, with a typed check, per key),
so a new key is one entry.  A key that is an option of :class:`~dmpc.options.TeamOptions` or
:class:`~dmpc.runtime.options.FleetOptions` takes its check and default from the dataclass field.
:func:`load_fleet` then validates the whole team with :func:`~dmpc.scheduler.build_team` before
anything starts, so a fleet file that ``dmpc agent`` accepts is a team that :func:`dmpc.simulate` runs too
(:meth:`Fleet.simulate`).  Every error is a :class:`~dmpc.errors.ParameterError`
that names the file and the key.
"""

from __future__ import annotations

import inspect
import ipaddress
import math
import re
import sys
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import graphs
from ..controllers import build
from ..errors import DMPCError, ParameterError
from ..messages import LEADER
from ..options import TeamOptions, check_of, default_of
from ..results import SimulationResult
from ..ros2.fleet import LEADER_KEYS, MEMBER_KEYS, Ros2Settings, parse_ros2
from ..scheduler import Team, build_team
from ..transports.zenoh import RECORDER, describe_member, member_from_name, split_endpoint
from .node import MemberConfig, UnicycleLeader, check_spec, team_spec
from .options import FleetOptions
from .security import MANIFEST

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "FLEET_MODES",
    "MAX_DIM",
    "MAX_HORIZON",
    "MAX_RATE",
    "MIN_RATE",
    "SCHEMA",
    "Fleet",
    "Key",
    "load_fleet",
    "member_label",
]

#: Timing modes of a fleet file: ``mode`` of the transport they select.
FLEET_MODES = {"lockstep": "sync", "free": "async"}
#: Highest free-running rate a fleet file may ask for (Hz): a step takes 1 to 5 ms on loopback.
MAX_RATE = 1000.0
#: Lowest free-running rate (Hz): a step every quarter of an hour at most.
MIN_RATE = 1.0 / 900.0
#: Longest horizon (``Hp``, ``Hu``) a fleet file's controller may have, and the largest model dimension.
MAX_HORIZON = 1000
MAX_DIM = 1000
_MAX_FILE = 16 * 1024 * 1024
_MAX_STEPS = 10**9
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
_HOSTNAME = re.compile(
    r"(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*"
)
_REQUIRED = object()


# ---------------------------------------------------------------------- typed checks
Check = Callable[[str, Any], Any]


@dataclass(frozen=True)
class Key:
    """One key of a fleet-file table: its typed check and its default.

    Attributes
    ----------
    check : callable
        ``check(where, value) -> value``: returns the value (normalised) or raises a
        :class:`~dmpc.errors.ParameterError` that names ``where`` (the file and the key).
    default : object
        The value when the key is absent (``_REQUIRED``: the key must be given).
    """

    check: Check
    default: Any = None

    @property
    def required(self) -> bool:
        """Whether the key must be given."""
        return self.default is _REQUIRED


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return f"an array of length {len(value)}"
    return f"{type(value).__name__} {value!r}"[:80]


def _fail(where: str, wanted: str, value: Any) -> ParameterError:
    return ParameterError(f"{where} must be {wanted}, got {_kind(value)}")


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def integer(lo: int, hi: int) -> Check:
    """Return a check: an integer in ``lo..hi``."""

    def check(where: str, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise _fail(where, f"an integer in {lo}..{hi}", value)
        return int(value)

    return check


def real(lo: float, hi: float, *, lo_open: bool = False) -> Check:
    """Return a check: a finite number in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""
    interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"

    def check(where: str, value: Any) -> float:
        if not _number(value) or not math.isfinite(value) or value > hi or value < lo or (lo_open and value == lo):
            raise _fail(where, f"a finite number in {interval}", value)
        return float(value)

    return check


def boolean(where: str, value: Any) -> bool:
    """Check ``true`` or ``false``."""
    if not isinstance(value, bool):
        raise _fail(where, "true or false", value)
    return value


def string(where: str, value: Any) -> str:
    """Check a non-empty string without control characters."""
    if not isinstance(value, str) or not value or any(ord(c) < 32 for c in value):
        raise _fail(where, "a non-empty string (no control characters)", value)
    return value


def text(where: str, value: Any) -> str:
    """Check any string (free text)."""
    if not isinstance(value, str):
        raise _fail(where, "a string", value)
    return value


def safe_name(where: str, value: Any) -> str:
    """Check a name that is safe as a file name: letters, digits, ``.``, ``_``, ``-``; no path, at most 64."""
    if not isinstance(value, str) or not _NAME.fullmatch(value) or ".." in value:
        raise _fail(where, "1 to 64 letters, digits, '.', '_' or '-', starting with a letter or digit, without '..' "
                    "(it names folders)", value)  # fmt: skip
    return value


def choice(*options: Any) -> Check:
    """Return a check: one of ``options``."""

    def check(where: str, value: Any) -> Any:
        if not any(type(value) is type(o) and value == o for o in options):
            shown = ", ".join(str(o).lower() if isinstance(o, bool) else repr(o) for o in options)
            raise _fail(where, f"one of {shown}", value)
        return value

    return check


def vector(length: int | None = None, *, lo: float = -math.inf, hi: float = math.inf, max_len: int = 10_000) -> Check:
    """Return a check: an array of finite numbers (``length`` of them, else 1 to ``max_len``) in ``[lo, hi]``."""

    def check(where: str, value: Any) -> list[float]:
        size = f"{length} " if length is not None else ""
        if not isinstance(value, list) or not (len(value) == length if length is not None else 0 < len(value) <=
                                                max_len):  # fmt: skip
            raise _fail(where, f"an array of {size}finite numbers", value)
        for v in value:
            if not _number(v) or not math.isfinite(v) or not lo <= v <= hi:
                raise ParameterError(f"{where} must hold finite numbers{'' if lo == -math.inf else f' >= {lo:g}'}, "
                                     f"got {_kind(v)} in {_kind(value)}")  # fmt: skip
        return [float(v) for v in value]

    return check


def endpoint(where: str, value: Any) -> str:
    """``"host:port"``: an IP address or a host name, a port in 1..65535."""
    if not isinstance(value, str):
        raise _fail(where, "'host:port' (a string)", value)
    try:
        host, _ = split_endpoint(value)
    except ParameterError:
        raise _fail(where, "'host:port' with a port in 1..65535", value) from None
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if not _HOSTNAME.fullmatch(host):
            raise _fail(where, "'host:port' with an IP address or a host name", value) from None
    return value


def table(where: str, value: Any) -> dict[str, Any]:
    """Check a TOML table."""
    if not isinstance(value, dict):
        raise _fail(where, "a table", value)
    return value


def matrix(N: int) -> Check:
    """Return a check: an ``N`` x ``N`` array of finite numbers >= 0."""

    def check(where: str, value: Any) -> list[list[float]]:
        if (
            not isinstance(value, list)
            or len(value) != N
            or not all(isinstance(r, list) and len(r) == N for r in value)
        ):
            raise _fail(where, f"an {N} x {N} matrix (an array of {N} arrays of {N} numbers)", value)
        return [vector(N, lo=0.0)(f"{where}[{i}]", r) for i, r in enumerate(value)]

    return check


# ---------------------------------------------------------------------- schema
def _horizons(where: str, value: Any) -> dict[str, Any]:
    spec = table(where, value)
    if "type" not in spec:
        raise ParameterError(f"{where}.type (the controller class, e.g. 'CondensedMPC') is required")
    string(f"{where}.type", spec["type"])
    for key in ("Hp", "Hu"):
        if key in spec:
            integer(1, MAX_HORIZON)(f"{where}.{key}", spec[key])
    model = spec.get("model")
    if isinstance(model, dict) and "dim" in model:
        integer(1, MAX_DIM)(f"{where}.model.dim", model["dim"])
    return spec


def _option(cls: type, name: str) -> Key:
    """Return the key of a fleet file that is option ``name`` of ``cls``: its check and its default."""
    return Key(check_of(cls, name), default_of(cls, name))


#: The team options (:class:`~dmpc.options.TeamOptions`) a fleet file may set at its top level.
FILE_TEAM_OPTIONS = ("exchange", "weighted", "leader_preview", "solver", "solver_settings", "collision_graph",
                     "estimate_disturbance", "max_age")  # fmt: skip


#: Known keys of each table of a fleet file (``""`` is the top level), each with its check and default.
#: ``[controllers.NAME]`` tables are checked by :func:`dmpc.controllers.build` (horizons here).
SCHEMA: dict[str, dict[str, Key]] = {
    "": {
        "name": Key(safe_name),
        "description": Key(text, ""),
        "steps": Key(integer(1, _MAX_STEPS), 100),
        "mode": Key(choice(*FLEET_MODES), "lockstep"),
        "rate": Key(real(MIN_RATE, MAX_RATE)),
        **{key: _option(FleetOptions, key) for key in ("timeout", "start_timeout", "finish_timeout")},
        "insecure": Key(check_of(FleetOptions, "insecure")),  # None: not said (see _insecure)
        # The team options: those of dmpc.TeamOptions, by the same name, default and check.
        # collision_graph: "all", "communication" or a matrix, whose shape is checked with N.
        **{key: _option(TeamOptions, key) for key in FILE_TEAM_OPTIONS},
        "topology": Key(table, _REQUIRED),
        "controllers": Key(table, _REQUIRED),
        "agents": Key(lambda where, v: v, _REQUIRED),  # an array of tables: checked per agent
        "leader": Key(table),
        "recorder": Key(table, {}),
        "security": Key(table, {}),
        "ros2": Key(table),  # checked by dmpc.ros2.fleet.parse_ros2, with the members' ROS 2 keys
    },
    "agents": {
        "controller": Key(string, _REQUIRED),
        "x0": Key(vector(), _REQUIRED),
        "u0": Key(vector()),
        "offset": Key(vector()),
        "pinning": Key(real(0.0, 1e12), 0.0),
        "endpoint": Key(endpoint),  # required unless the fleet has a [ros2] table
        "id": Key(integer(0, 10**6)),
        **{key: Key(lambda where, v: v) for key in MEMBER_KEYS},  # ROS 2 keys: checked by parse_ros2
    },
    "topology": {
        "kind": Key(choice("fixed", "periodic", "schedule", "random"), "fixed"),
        "graphs": Key(lambda where, v: v),  # matrices: checked with N
        "library": Key(string),
        "dwell": Key(integer(1, 10**6), 1),
        "indices": Key(lambda where, v: v),  # graph indices: checked with the number of graphs
        "after": Key(choice("hold", "cycle"), "hold"),
        "seed": Key(integer(0, 2**63 - 1), 0),
    },
    "leader": {
        "kind": Key(choice("constant", "function", "unicycle"), "constant"),
        "value": Key(vector()),
        "ref": Key(string),
        "v": Key(real(-100.0, 100.0)),
        "omega": Key(real(-100.0, 100.0), 0.0),
        "pose": Key(vector(3), [0.0, 0.0, 0.0]),
        "endpoint": Key(endpoint),
        **{key: Key(lambda where, v: v) for key in LEADER_KEYS},  # ROS 2 keys: checked by parse_ros2
    },
    "recorder": {
        "endpoint": Key(endpoint),
        "mcap": Key(boolean, False),
        "required": Key(boolean, True),
    },
    "security": {
        "enabled": Key(choice("auto", True, False), "auto"),
        "keys": Key(string),
        "auth": _option(FleetOptions, "auth"),
        "step_window": Key(check_of(FleetOptions, "step_window"), 100),  # run_fleet's default: the member's, 100
        "insecure": Key(check_of(FleetOptions, "insecure")),
    },
}


def _read(where: str, doc: Any, section: str) -> dict[str, Any]:
    """Check a table against ``SCHEMA[section]``: unknown keys refused, each value checked, defaults filled."""
    schema = SCHEMA[section]
    label = where.removesuffix(": ")
    if not isinstance(doc, dict):
        raise _fail(label, "a table", doc)
    unknown = sorted(set(doc) - set(schema))
    if unknown:
        raise ParameterError(f"{label} has unknown keys {unknown}; known: {sorted(schema)}")
    out: dict[str, Any] = {}
    for key, spec in schema.items():
        name = f"{where}.{key}" if where and not where.endswith(": ") else f"{where}{key}"
        if key in doc:
            out[key] = spec.check(name, doc[key])
        elif spec.required:
            raise ParameterError(f"{name} is required")
        else:
            out[key] = spec.default
    return out


# ---------------------------------------------------------------------- the fleet
@dataclass
class Fleet:
    """A fleet file, validated: the team, the endpoints, the timing and the security of every member.

    Attributes
    ----------
    path : Path or None
        The file it was read from.
    name : str
        The fleet's name (a safe file name).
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
        Whether the fleet runs with its credentials (TLS, access control, authenticators): always,
        unless the file says ``insecure = true``.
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
    #: The ``[ros2]`` table and the members' ROS 2 keys (:mod:`dmpc.ros2.fleet`); ``None`` without one.
    ros2: Ros2Settings | None = None

    @property
    def insecure(self) -> bool:
        """The file asks to run without credentials (``insecure = true``)."""
        return not self.secured

    @property
    def has_keys(self) -> bool:
        """Whether the credentials directory holds a manifest."""
        return (self.keys / MANIFEST).exists()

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
        run: str | None = None,
        parent: int | None = None,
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
        run : str, optional
            The run's identity (``None``: from the checkpoint or journal, else agent 0's).
        parent : int, optional
            The launcher's process id: the member stops when that process is gone.

        Raises
        ------
        ParameterError
            If ``member`` is not a member of this fleet.
        """
        if not self.endpoints:
            raise ParameterError(
                f"fleet {self.name!r} names no Zenoh endpoints ([[agents]] endpoint = 'host:port'): "
                "run it on ROS 2 (`dmpc ros2 agent`, `dmpc ros2 up`) or give every agent one"
            )
        m = member if isinstance(member, int) and not isinstance(member, bool) else member_from_name(str(member))
        if m is None or m not in self.members():
            lead = ", leader" if self.team.leader is not None else ""
            raise ParameterError(
                f"--id must be an agent index in 0..{self.team.N - 1}{lead} or recorder, got {member!r}"
            )
        role = "leader" if m == LEADER else "recorder" if m == RECORDER else "agent"
        security = {"keys": str(self.keys), "auth": self.auth, "fleet": self.name} if self.secured else None
        meta = {"label": self.name, "fleet": str(self.path) if self.path else None, **self.meta_options()}
        return MemberConfig(
            role=role, member=m, team=self.spec, steps=self.steps, endpoints=dict(self.endpoints),
            mode=FLEET_MODES[self.mode], period=self.period, timeout=self.timeout, start_timeout=self.start_timeout,
            finish_timeout=self.finish_timeout, recorder=self.recorder_required or m == RECORDER, security=security,
            step_window=self.step_window, checkpoint=None if checkpoint is None else str(checkpoint), resume=resume,
            out=None if out is None else str(out), record=None if record is None else str(record), mcap=self.mcap,
            overwrite=overwrite, meta=meta, run=run, parent=parent,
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
                        TeamOptions(**self.options), progress=False, label=self.name, engine=engine)  # fmt: skip


# ---------------------------------------------------------------------- sections
def _topology(where: str, doc: Any, N: int) -> Any:
    t = _read(where, doc, "topology")
    kind = t["kind"]
    if (t["library"] is None) == (t["graphs"] is None):
        raise ParameterError(f"{where} needs graphs = [...] (adjacency matrices) or library = '<dmpc.graphs name>', "
                             "one of the two")  # fmt: skip
    if t["library"] is not None:
        name = t["library"]
        fn = getattr(graphs, name, None) if not name.startswith("_") else None
        if fn is None or not callable(fn) or inspect.isclass(fn):
            raise ParameterError(f"{where}.library must name a function of dmpc.graphs, got {name!r}")
        try:
            params = inspect.signature(fn).parameters
            needs_n = bool(params) and next(iter(params.values())).default is inspect.Parameter.empty
            made = fn(N) if needs_n else fn()
            mats = list(made) if isinstance(made, list | tuple) else [made]
            mats = [_dense(m) for m in mats]
        except Exception as exc:
            raise ParameterError(f"{where}.library = {name!r} does not give adjacency matrices for N = {N}: "
                                 f"{exc}") from exc  # fmt: skip
        mats = [matrix(N)(f"{where}.library = {name!r} (graph {g})", m) for g, m in enumerate(mats)]
    else:
        value = t["graphs"]
        if not isinstance(value, list) or not value:
            raise _fail(f"{where}.graphs", f"an {N} x {N} matrix or a non-empty array of them", value)
        one = all(isinstance(r, list) and all(not isinstance(v, list) for v in r) for r in value)
        if one:
            mats = [matrix(N)(f"{where}.graphs", value)]
        else:
            if len(value) > 100_000:
                raise _fail(f"{where}.graphs", "at most 100000 matrices", value)
            mats = [matrix(N)(f"{where}.graphs[{g}]", m) for g, m in enumerate(value)]
    if kind == "fixed" and len(mats) != 1:
        raise ParameterError(f"{where}: kind = 'fixed' needs one graph, got {len(mats)}")
    indices = t["indices"]
    if kind == "schedule":
        if indices is None:
            raise ParameterError(f"{where}.indices (a graph index per step) is required with kind = 'schedule'")
        if not isinstance(indices, list) or not indices or len(indices) > _MAX_STEPS:
            raise _fail(f"{where}.indices", "a non-empty array of graph indices", indices)
        indices = [integer(0, len(mats) - 1)(f"{where}.indices[{k}]", v) for k, v in enumerate(indices)]
    elif indices is not None:
        raise ParameterError(f"{where}.indices is only for kind = 'schedule' (kind is {kind!r})")
    desc: dict[str, Any] = {"kind": kind, "graphs": mats, "dwell": t["dwell"], "indices": indices,
                            "after": t["after"], "seed": t["seed"]}  # fmt: skip
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # graphs without a spanning tree: dmpc.simulate warns too
            return graphs.from_description(desc)
    except DMPCError as exc:
        raise ParameterError(f"{where}: {exc}") from exc


def _dense(m: Any) -> Any:
    import numpy as np

    return np.asarray(m.toarray() if hasattr(m, "toarray") else m, dtype=float).tolist()


def _leader(where: str, doc: Any) -> tuple[Any, dict[str, Any]]:
    t = _read(where, doc, "leader")
    kind = t["kind"]
    allowed = {"constant": {"value"}, "function": {"ref"}, "unicycle": {"v", "omega", "pose"}}[kind]
    other = sorted(k for k in ("value", "ref", "v", "omega", "pose") if k in doc and k not in allowed)
    if other:
        raise ParameterError(f"{where}: kind = {kind!r} takes {sorted(allowed)}, not {other}")
    if kind == "constant":
        if t["value"] is None:
            raise ParameterError(f"{where}.value is required with kind = 'constant'")
        return t["value"], t
    if kind == "function":
        ref = t["ref"]
        if ref is None or not re.fullmatch(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*", ref):
            raise ParameterError(f"{where}.ref must be 'package.module:function', got {ref!r}")
        from .node import leader_from_spec

        try:
            fn = leader_from_spec({"kind": "function", "ref": ref})
        except Exception as exc:
            raise ParameterError(f"{where}.ref = {ref!r} cannot be imported: {type(exc).__name__}: {exc}") from exc
        if not callable(fn):
            raise ParameterError(f"{where}.ref = {ref!r} is not a function")
        return fn, t
    if t["v"] is None:
        raise ParameterError(f"{where}.v (the leader's speed, m/s) is required with kind = 'unicycle'")
    return UnicycleLeader(t["v"], t["omega"], tuple(t["pose"])), t  # type: ignore[arg-type]


def _controllers(where: str, doc: Any) -> dict[str, Any]:
    tables = table(f"{where}controllers", doc)
    if not tables:
        raise ParameterError(f"{where}controllers needs a [controllers.NAME] table per controller")
    built: dict[str, Any] = {}
    for cname, spec in tables.items():
        w = f"{where}controllers.{cname}"
        spec = _horizons(w, spec)
        try:
            built[cname] = build(dict(spec))
        except Exception as exc:
            raise ParameterError(f"{w} is not a controller spec: {type(exc).__name__}: {exc}") from exc
    return built


def _collision(where: str, value: Any, N: int) -> Any:
    if isinstance(value, str) and value in ("all", "communication"):
        return value
    if isinstance(value, list):
        return matrix(N)(where, value)
    raise _fail(where, f"'all', 'communication' or an {N} x {N} matrix", value)


def _read_text(file: Path) -> str:
    try:
        with open(file, "rb") as fh:
            data = fh.read(_MAX_FILE + 1)
    except OSError as exc:
        raise ParameterError(f"fleet file {file} cannot be read: {exc.strerror or exc}") from exc
    if len(data) > _MAX_FILE:
        raise ParameterError(f"fleet file {file} is larger than {_MAX_FILE // 2**20} MiB: not a fleet file")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ParameterError(f"fleet file {file} is not UTF-8 text (TOML files are UTF-8; UTF-16 or binary?): "
                             f"{exc.reason} at byte {exc.start}") from exc  # fmt: skip


def _overridden(where: str, fleet_endpoints: dict[str, str], names: list[str], port_base: int | None,
                endpoints: Mapping[str, str] | None) -> dict[str, str]:  # fmt: skip
    """Apply ``--port-base`` (member of rank r listens on port_base + r, same host) and ``--endpoint NAME=...``."""
    out = dict(fleet_endpoints)
    if port_base is not None:
        base = integer(1, 65535 - len(names) + 1)("--port-base", port_base)
        for rank, name in enumerate(names):
            host = split_endpoint(out[name])[0]
            out[name] = f"[{host}]:{base + rank}" if ":" in host else f"{host}:{base + rank}"
    for name, address in (endpoints or {}).items():
        if name not in out:
            raise ParameterError(f"--endpoint {name}=...: {name!r} is no member of this fleet (members: {names})")
        out[name] = endpoint(f"--endpoint {name}", address)
    return out


def load_fleet(
    path: str | Path,
    *,
    mode: str | None = None,
    steps: int | None = None,
    port_base: int | None = None,
    endpoints: Mapping[str, str] | None = None,
) -> Fleet:
    """Read and validate a fleet file (schema in the module docstring).

    Parameters
    ----------
    path : path
        The TOML file (UTF-8).
    mode : {"lockstep", "free"}, optional
        Overrides the file's timing mode.
    steps : int, optional
        Overrides the file's number of steps.
    port_base : int, optional
        Moves every member's port (same host): agent ``i`` listens on ``port_base + i``, the leader on the
        next port, the recorder on the one after (``--port-base``).
    endpoints : mapping of str to str, optional
        ``{member name: "host:port"}`` that replace the file's (``--endpoint NAME=HOST:PORT``), after ``port_base``.

    Returns
    -------
    Fleet
        The validated fleet.

    Raises
    ------
    ParameterError
        A key that is unknown, missing or of the wrong type or range (named in the message, with the
        file), a file that is not UTF-8 TOML, or a team that :func:`~dmpc.scheduler.build_team` refuses.
    """
    file = Path(path)
    w = f"{file.name}: "
    try:
        doc = tomllib.loads(_read_text(file))
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"fleet file {file} is not valid TOML: {exc}") from exc
    top = _read(w, doc, "")
    name = top["name"] if top["name"] is not None else safe_name(f"{w}name (the file's stem, by default)", file.stem)
    agents = top["agents"]
    if not isinstance(agents, list) or not agents or not all(isinstance(a, dict) for a in agents):
        raise ParameterError(f"{w}agents must be one [[agents]] table per agent (at least one), got {_kind(agents)}")
    if len(agents) > 10_000:
        raise ParameterError(f"{w}agents: at most 10000 agents per fleet file, got {len(agents)}")
    N = len(agents)
    built = _controllers(w, top["controllers"])
    ctrls, x0, u0, offsets, pinning, fleet_endpoints = [], [], [], [], [], {}
    for i, doc_i in enumerate(agents):
        wa = f"{w}agents[{i}]"
        a = _read(wa, doc_i, "agents")
        if a["id"] is not None and a["id"] != i:
            raise ParameterError(f"{wa}.id must be {i} (agents are numbered in file order), got {a['id']!r}")
        if a["controller"] not in built:
            raise ParameterError(f"{wa}.controller must be one of {sorted(built)}, got {a['controller']!r}")
        c = built[a["controller"]]
        ctrls.append(c)
        x0.append(vector(int(c.n))(f"{wa}.x0", a["x0"]))
        u0.append(None if a["u0"] is None else vector(int(c.m))(f"{wa}.u0", a["u0"]))
        offsets.append(None if a["offset"] is None else vector(int(c.p))(f"{wa}.offset", a["offset"]))
        pinning.append(a["pinning"])
        if a["endpoint"] is not None:
            fleet_endpoints[str(i)] = a["endpoint"]
        elif top["ros2"] is None:  # a ROS 2 fleet's members meet on ROS 2 topics: Zenoh endpoints are optional
            raise ParameterError(f"{wa}.endpoint ('host:port' it listens on) is required")
    if fleet_endpoints and len(fleet_endpoints) != N:
        raise ParameterError(f"{w}agents: give every agent an endpoint or none (agents {sorted(fleet_endpoints)} "
                             "have one)")  # fmt: skip
    leader, lead = (None, None) if top["leader"] is None else _leader(f"{w}leader", top["leader"])
    rec = _read(f"{w}recorder", top["recorder"], "recorder")
    sec = _read(f"{w}security", top["security"], "security")
    if fleet_endpoints:
        host0 = split_endpoint(fleet_endpoints["0"])[0]
        top_port = max(split_endpoint(e)[1] for e in fleet_endpoints.values())
        host = f"[{host0}]" if ":" in host0 else host0
        if leader is not None:
            fleet_endpoints["leader"] = lead["endpoint"] if lead["endpoint"] else f"{host}:{min(top_port + 1, 65535)}"
        fleet_endpoints["recorder"] = rec["endpoint"] or f"{host}:{min(top_port + 2, 65535)}"
        names = [*map(str, range(N)), *(["leader"] if leader is not None else []), "recorder"]
        fleet_endpoints = _overridden(w, fleet_endpoints, names, port_base, endpoints)
    elif port_base is not None or endpoints:
        raise ParameterError(f"{w}names no Zenoh endpoints: --port-base and --endpoint do not apply (a ROS 2 fleet)")
    taken: dict[str, str] = {}
    for member, address in fleet_endpoints.items():
        if address in taken:
            raise ParameterError(f"{w}{member_label(member)} and {member_label(taken[address])} share the endpoint "
                                 f"{address}")  # fmt: skip
        taken[address] = member
    topology = _topology(f"{w}topology", top["topology"], N)

    fmode = top["mode"] if mode is None else choice(*FLEET_MODES)("--mode", mode)
    rate = top["rate"]
    if fmode == "free" and rate is None:
        raise ParameterError(f"{w}rate (steps per second) is required with mode = 'free'")
    nsteps = top["steps"] if steps is None else integer(1, _MAX_STEPS)("--steps", steps)
    options: dict[str, Any] = {k: top[k] for k in FILE_TEAM_OPTIONS if k != "collision_graph" and top[k] is not None}
    if top["collision_graph"] is not None:
        options["collision_graph"] = _collision(f"{w}collision_graph", top["collision_graph"], N)
    if any(o is not None for o in offsets):
        missing = [i for i, o in enumerate(offsets) if o is None]
        if missing:
            raise ParameterError(f"{w}agents[{missing[0]}].offset is missing: give an offset to every agent or none")
        options["offsets"] = offsets
    if leader is not None:
        options["leader"] = leader
        options["pinning"] = pinning
    elif any(pinning):
        first = next(i for i, b in enumerate(pinning) if b)
        raise ParameterError(f"{w}agents[{first}].pinning is set but there is no [leader]")
    if any(u is not None for u in u0):
        options["u0"] = [u if u is not None else [0.0] * int(c.m) for u, c in zip(u0, ctrls)]
    try:
        team = build_team(ctrls, topology, x0, TeamOptions(**options))
    except (DMPCError, TypeError, ValueError) as exc:
        lead_key = {"constant": "leader.value", "function": "leader.ref"}.get(lead["kind"] if lead else "", "leader")
        raise ParameterError(f"{w}{_culprit(ctrls, topology, x0, options, lead_key)}: {exc}") from exc
    spec_opts = {k: options.get(k) for k in ("solver", "solver_settings", "exchange", "collision_graph")}
    try:
        spec = check_spec(team, team_spec(team, leader=leader, estimate_disturbance=bool(options.get(
            "estimate_disturbance", False)), **spec_opts))  # fmt: skip
    except (DMPCError, TypeError, ValueError) as exc:
        raise ParameterError(f"{w}the team cannot be sent to the member processes: {exc}") from exc

    insecure = _insecure(w, top["insecure"], sec)
    keys = file.parent / (sec["keys"] if sec["keys"] is not None else f"{name}.keys")
    ros2 = None
    if top["ros2"] is not None:
        pose = tuple(float(c) for c in leader.pose) if isinstance(leader, UnicycleLeader) else None
        ros2 = parse_ros2(file.name, top["ros2"], agents, top["leader"], pose)  # type: ignore[arg-type]
    return Fleet(
        path=file, name=name, team=team, spec=spec, steps=nsteps, mode=fmode, rate=rate, timeout=top["timeout"],
        start_timeout=top["start_timeout"], finish_timeout=top["finish_timeout"], endpoints=fleet_endpoints,
        recorder_required=rec["required"], mcap=rec["mcap"], keys=keys, auth=sec["auth"], secured=not insecure,
        step_window=sec["step_window"], options=options, controllers=ctrls, topology=topology, x0=x0, ros2=ros2,
    )  # fmt: skip


#: The file's keys behind each option of :func:`~dmpc.scheduler.build_team` (to name the one it refuses).
_OPTION_KEYS = {"u0": "agents[i].u0", "offsets": "agents[i].offset", "pinning": "agents[i].pinning"}


def _culprit(ctrls: list[Any], topology: Any, x0: list[list[float]], options: Mapping[str, Any],
             leader_key: str = "leader") -> str:  # fmt: skip
    """Return the key behind the option :func:`~dmpc.scheduler.build_team` refused.

    That is the first option whose removal makes the team valid (``"the team is refused"`` when no single
    option is to blame: the agents and the topology themselves).
    """
    groups = [("leader", "pinning") if k == "leader" else (k,) for k in options if k != "pinning"]
    for group in groups:
        rest = {k: v for k, v in options.items() if k not in group}
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                build_team(ctrls, topology, x0, TeamOptions(**rest))
        except (DMPCError, TypeError, ValueError):
            continue
        return f"{leader_key} (or agents[i].pinning)" if group[0] == "leader" else _OPTION_KEYS.get(group[0], group[0])
    return "the team is refused"


def _insecure(w: str, top: bool | None, sec: Mapping[str, Any]) -> bool:
    """Return whether the file asks to run without credentials.

    That is ``insecure = true`` (top level or [security]), or the older ``[security] enabled = false``;
    contradictions are refused.
    """
    said = {f"{w}insecure": top, f"{w}security.insecure": sec["insecure"]}
    if sec["enabled"] is not None and sec["enabled"] != "auto":
        said[f"{w}security.enabled"] = not sec["enabled"]
    given = {k: v for k, v in said.items() if v is not None}
    if len(set(given.values())) > 1:
        raise ParameterError(f"{w}contradictory security settings: " +
                             ", ".join(f"{k.removeprefix(w)} means insecure = {str(v).lower()}"
                                       for k, v in given.items()))  # fmt: skip
    return bool(next(iter(given.values()), False))


def member_label(member: int | str) -> str:
    """Return ``"agent 3"``, ``"leader"`` or ``"recorder"`` (for messages and logs)."""
    return describe_member(member_from_name(member) if isinstance(member, str) else member)
