"""One fleet member, whatever its role: the agent, the leader or the recorder (what a member process runs)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .node import MemberConfig, load_config, run_agent, run_leader
from .recorder import run_recorder

__all__ = ["run_member"]


def run_member(config: MemberConfig | Mapping[str, Any] | str | Path) -> None:
    """Run one member (agent, leader or recorder) from its config or the path of its config file."""
    if isinstance(config, str | Path):
        config = load_config(config)
    cfg = config if isinstance(config, MemberConfig) else MemberConfig.from_dict(config)
    if cfg.role == "leader":
        run_leader(cfg)
    elif cfg.role == "recorder":
        run_recorder(cfg)
    else:
        run_agent(cfg)
