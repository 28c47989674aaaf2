"""The ROS 2 recorder waits for the last sample's states (they travel on other topics than the step records)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dmpc.messages import LEADER, StateMessage
from dmpc.ros2 import msgs
from dmpc.ros2.assemble import RunAssembler
from dmpc.ros2.recorder import _final_states_in
from dmpc.runtime.fleetfile import load_fleet

FLEET = Path(__file__).resolve().parents[2] / "experiments" / "fleets" / "minilab-ros2.toml"


def _state(agent: int, k: int) -> object:
    message = StateMessage.from_arrays(agent, k, np.array([0.1 * k, 0.0, 0.0]), time=0.1 * k)
    return msgs.to_agent_state(message, run_id="run-a", seq=k + 1, stamp_ns=int(1e8) * k, frame_id="world")


def test_the_last_sample_is_complete_only_with_every_agent_s_state_and_the_leader_s():
    team = load_fleet(FLEET).team
    steps = 3
    assembler = RunAssembler(team, steps, "run-a")
    for k in range(steps):  # every sample but the last one
        for who in (LEADER, *range(team.N)):
            assert assembler.add_state(_state(who, k), 0.0)
    assert not _final_states_in(assembler, steps)
    for i in range(team.N):
        assembler.add_state(_state(i, steps), 0.0)
    assert not _final_states_in(assembler, steps)  # the leader's last state is still missing
    assembler.add_state(_state(LEADER, steps), 0.0)
    assert _final_states_in(assembler, steps)
