"""A ROS 2 run's messages assembled into the result ``dmpc.load`` gives: the one path of the recorder and of bags.

:class:`RunAssembler` takes the messages of one run as they come, live (the
recorder, :mod:`dmpc.ros2.recorder`) or from a bag (:mod:`dmpc.ros2.bagresult`):

- ``dmpc_msgs/StepRecord`` of the agents: their step records, assembled by the
  Zenoh runtime's :class:`~dmpc.runtime.recorder.RecordBuilder` (the same rows:
  states, inputs, solver record, message ages, plus the robot's odometry age,
  refusals, watchdog and command latency);
- ``dmpc_msgs/AgentState``: the agents' states (where no record says them) and
  the leader's measured state per step, which becomes the result's ``leader``;
- messages of another run (another ``run_id``) are refused and counted.

:meth:`RunAssembler.result` returns the result of the team's kind
(:func:`~dmpc.scheduler.team_result`: a
:class:`~dmpc.controllers.nmpc.result.UnicycleResult` for unicycles), with the
formation offsets, so ``result.tracking_error()`` measures the formation
against the leader's measured trajectory.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from typing import Any

import numpy as np

from ..messages import LEADER
from ..results import SimulationResult
from ..runtime.recorder import RecordBuilder
from ..scheduler import Team, team_result
from .msgs.clock import NS_PER_S, time_to_ns
from .msgs.convert import from_agent_state, step_row
from .msgs.dmpc_msgs import AgentState, StepRecord

__all__ = ["PLANT_EXTRAS", "RunAssembler"]

#: StepRecord fields of the robot that go into the result's ``extras`` (per step and agent).
PLANT_EXTRAS = ("odom_refused", "watchdog", "odom_age")


class RunAssembler:
    """Assembles one ROS 2 run's ``AgentState`` and ``StepRecord`` messages (see the module docstring).

    Parameters
    ----------
    team : Team
        The fleet's team.
    steps : int
        Steps of the run.
    run_id : str, optional
        The run; ``None``: adopt the leader's (or the first heard).
    """

    def __init__(self, team: Team, steps: int, run_id: str | None = None):
        self.team = team
        self.builder = RecordBuilder(team, steps)
        self.run_id = run_id
        self.refused: Counter[str] = Counter()
        #: The leader's measured state per step, and its stamp (s).
        self.leader: dict[int, np.ndarray] = {}
        self.leader_stamps: dict[int, float] = {}
        self.heard_at: dict[int, float] = {}
        self.records = 0
        self.states = 0

    def _run(self, run_id: str, sender: int) -> bool:
        if self.run_id is None and (sender == LEADER or self.team.leader is None):
            self.run_id = run_id
        if run_id != self.run_id:
            self.refused["other_run"] += 1
            return False
        return True

    def add_state(self, msg: AgentState, recv: float) -> bool:
        """Take one ``AgentState``; return whether it was used."""
        if not self._run(str(msg.run_id), int(msg.agent)):
            return False
        try:
            message = from_agent_state(msg)
        except (ValueError, TypeError):
            self.refused["undecodable"] += 1
            return False
        self.states += 1
        if message.agent == LEADER:
            self.leader[message.step] = message.state_array
            self.leader_stamps[message.step] = time_to_ns(msg.header.stamp) / NS_PER_S
        elif 0 <= message.agent < self.team.N:
            self.builder.add_state(message)
            self.heard_at[message.agent] = recv
        else:
            self.refused["unknown_sender"] += 1
            return False
        return True

    def add_record(self, msg: StepRecord, recv: float) -> bool:
        """Take one ``StepRecord``; return whether it was used (a refusal is counted by reason)."""
        if not self._run(str(msg.run_id), int(msg.agent)):
            return False
        try:
            row = step_row(msg)
        except (ValueError, TypeError):
            self.refused["undecodable"] += 1
            return False
        for name in PLANT_EXTRAS:
            row["extras"][name] = float(row.pop(name))
        why = self.builder.add(int(msg.agent), json.dumps(row), recv)
        if why is not None:
            self.refused[why] += 1
            return False
        self.records += 1
        self.heard_at[int(msg.agent)] = recv
        return True

    def grid_origin(self, period: float) -> float | None:
        """Return the run's grid origin ``t0`` (wall s) from the leader's stamps (``None`` without them)."""
        if not self.leader_stamps:
            return None
        k = min(self.leader_stamps)
        return period * math.floor((self.leader_stamps[k] - k * period) / period + 1e-6)

    def completed(self) -> list[int]:
        """Per agent, the step it has reached (its last recorded step + 1)."""
        return self.builder.completed()

    def leader_trajectory(self) -> np.ndarray | None:
        """Return the leader's measured states (steps + 1, n): NaN where its message of a step was not heard."""
        if self.team.leader is None:
            return None
        steps = self.builder.steps
        n = len(np.asarray(self.team.leader(0.0)))
        out = np.full((steps + 1, n), np.nan)
        for k, x in self.leader.items():
            if 0 <= k <= steps and x.shape == (n,):
                out[k] = x
        return out

    def result(self, meta: dict[str, Any]) -> SimulationResult:
        """Return the result of the team's kind, with the leader's measured trajectory and the offsets."""
        leader = self.leader_trajectory()
        meta = dict(meta)
        rec = dict(meta.get("recorder") or {})
        rec["refused"] = {**rec.get("refused", {}), **dict(self.refused)}
        if leader is not None:
            rec["leader_steps_missing"] = [int(k) for k in np.flatnonzero(np.isnan(leader).any(axis=1))]
        meta["recorder"] = rec
        return team_result(self.team, self.builder.arrays(), meta, leader)
