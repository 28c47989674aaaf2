"""Decentralised runtime: each agent its own process, states over Eclipse Zenoh (SPEC section 8).

- :mod:`~dmpc.runtime.zenoh_transport`: a peer-mode Zenoh session per fleet
  member on explicit loopback endpoints, topics ``fleet/<id>/state``, newest
  message per neighbour with its receive time;
- :mod:`~dmpc.runtime.node`: one agent's (or the leader's) loop, synchronous
  or asynchronous, recording message ages;
- :mod:`~dmpc.runtime.launch`: :func:`run_fleet` starts one OS process per
  agent and merges their records; ``python -m dmpc.runtime`` on the command line.

Needs the ``runtime`` extra (``pip install 'dmpc[runtime]'``).
"""

from __future__ import annotations

from .launch import RuntimeResult, main, run_fleet
from .node import LeaderConfig, NodeConfig, build_controller, controller_spec, run_agent, run_leader
from .zenoh_transport import Received, TransportTimeout, ZenohTransport, free_port_block, state_topic

__all__ = [
    "LeaderConfig",
    "NodeConfig",
    "Received",
    "RuntimeResult",
    "TransportTimeout",
    "ZenohTransport",
    "build_controller",
    "controller_spec",
    "free_port_block",
    "main",
    "run_agent",
    "run_fleet",
    "run_leader",
    "state_topic",
]
