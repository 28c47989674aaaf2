"""Decentralised runtime: each agent its own process, messages over Eclipse Zenoh (SPEC section 8).

Every member process runs the team loop of :func:`dmpc.simulate` (the same
:class:`~dmpc.scheduler.Scheduler` step) for its one agent, over a
:class:`~dmpc.transports.zenoh.ZenohTransport`; runtime equals simulate by
construction, for every controller kind.

- :mod:`~dmpc.transports.zenoh`: a peer-mode Zenoh session per fleet member
  on explicit endpoints, topics ``fleet/<id>/state``; every received message
  is checked (authentic, from its key expression's member, of the right size,
  finite, of a plausible step) before use; its ``collect`` waits for the
  messages of the step (``"sync"``) or takes the newest (``"async"``) and
  records their ages;
- :mod:`~dmpc.runtime.node`: one member's process (an agent stepped by the
  scheduler, or the leader's publisher) and the JSON team spec every member
  rebuilds the team from;
- :mod:`~dmpc.runtime.recorder`: the recorder, which hears every topic and
  writes the run in the standard result format (and MCAP);
- :mod:`~dmpc.runtime.fleetfile`: fleet files (TOML), what ``dmpc agent`` and
  ``dmpc fleet`` run (:mod:`~dmpc.runtime.commands`);
- :mod:`~dmpc.runtime.security`: per-fleet certificates, their checks, message
  authenticators and Zenoh access control;
- :mod:`~dmpc.runtime.preflight`: what is checked before a fleet or a member
  starts (free endpoints, usable credentials);
- :mod:`~dmpc.runtime.supervisor`: the launcher's child processes, their start
  and their bounded stop;
- :mod:`~dmpc.runtime.launch`: :func:`run_fleet` and :func:`fleet_up` start
  one OS process per member, and a recorder (``dmpc fleet up`` and ``dmpc fleet
  demo`` on the command line; ``python -m dmpc.runtime`` is a deprecated alias,
  :mod:`~dmpc.runtime.deprecated`).

Errors: :class:`CredentialError` (credentials missing, partial, of another
fleet, expired, not private), :class:`EndpointInUseError` (an endpoint is
taken), :class:`CheckpointError` (a checkpoint that cannot be resumed from),
:class:`FleetError` (a member failed), :class:`TransportTimeout` (a handshake
ran out): each a :class:`~dmpc.errors.DMPCError` that names the member and the
file or endpoint.

Needs the ``runtime`` extra (``pip install 'dmpc[runtime]'``).
"""

from __future__ import annotations

from ..transports.zenoh import (
    RECORDER,
    REFUSALS,
    EndpointInUseError,
    Received,
    TransportError,
    TransportTimeout,
    ZenohTransport,
    free_port_block,
    new_run_id,
    state_topic,
)
from .deprecated import main
from .fleetfile import Fleet, load_fleet
from .launch import COMMUNICATION, fleet_up, run_fleet
from .member import run_member
from .node import (
    CheckpointError,
    MemberConfig,
    UnicycleLeader,
    build_member_team,
    leader_from_spec,
    leader_spec,
    load_checkpoint,
    member_sources,
    run_agent,
    run_leader,
    team_spec,
)
from .options import FleetOptions
from .recorder import RecordBuilder, run_recorder
from .security import CredentialError, check_credentials, create_keys
from .supervisor import FleetError

__all__ = [
    "COMMUNICATION",
    "RECORDER",
    "REFUSALS",
    "CheckpointError",
    "CredentialError",
    "EndpointInUseError",
    "Fleet",
    "FleetError",
    "FleetOptions",
    "MemberConfig",
    "Received",
    "RecordBuilder",
    "TransportError",
    "TransportTimeout",
    "UnicycleLeader",
    "ZenohTransport",
    "build_member_team",
    "check_credentials",
    "create_keys",
    "fleet_up",
    "free_port_block",
    "leader_from_spec",
    "leader_spec",
    "load_checkpoint",
    "load_fleet",
    "main",
    "member_sources",
    "new_run_id",
    "run_agent",
    "run_fleet",
    "run_leader",
    "run_member",
    "run_recorder",
    "state_topic",
    "team_spec",
]
