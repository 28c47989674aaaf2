"""The ROS 2 transport against a foreign publisher: run identity, refusals, ages; what it sends, read by a foreign reader."""

import math
import time

import numpy as np
import pytest
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from foreign import qos

from dmpc.messages import LEADER, StateMessage
from dmpc.ros2.dds import DdsWire
from dmpc.ros2.transport import REFUSALS, Ros2Transport

TOPICS = {0: "/minilab1/dmpc/state", 1: "/minilab2/dmpc/state", LEADER: "/minilab3/dmpc/state"}


def _state(types, run_id, agent, step, seq, state, stamp_ns):
    t = types
    msg = t["dmpc_msgs/msg/AgentState"]()
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp_ns // 10**9, stamp_ns % 10**9
    msg.header.frame_id = "world"
    msg.run_id, msg.agent, msg.step, msg.seq, msg.kind = run_id, agent, step, seq, "unicycle-nmpc"
    msg.state = [float(v) for v in state]
    return msg


def _wait(cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline
        time.sleep(0.005)


def test_a_member_takes_only_its_runs_messages_and_counts_what_it_refused(domain, participant, types):
    AgentState = types["dmpc_msgs/msg/AgentState"]
    writer = DataWriter(participant, Topic(participant, "rt/minilab2/dmpc/state", AgentState), qos=qos(True))
    wire = DdsWire(domain, name="agent-0")
    try:
        tr = Ros2Transport(wire, 0, TOPICS, [1], N=2, run_id="run-A", shapes={1: (3, 2)})
        _wait(lambda: wire.matched(TOPICS[1]) > 0)
        now = time.time_ns()
        sends = [
            ("other_run", _state(types, "run-B", 1, 3, 1, [1, 2, 3], now)),
            ("sender_mismatch", _state(types, "run-A", 0, 3, 2, [1, 2, 3], now)),
            ("wrong_length", _state(types, "run-A", 1, 3, 3, [1, 2], now)),
            ("nonfinite", _state(types, "run-A", 1, 3, 4, [1, math.nan, 3], now)),
            (None, _state(types, "run-A", 1, 4, 5, [0.5, -0.5, 0.25], now)),
            ("replayed", _state(types, "run-A", 1, 5, 5, [9, 9, 9], now)),
            ("replayed", _state(types, "run-A", 1, 6, 2, [9, 9, 9], now)),
        ]
        for _, msg in sends:
            writer.write(msg)
        _wait(lambda: sum(tr.refused.values()) + tr.received >= len(sends))
        expected = {r: sum(1 for why, _ in sends if why == r) for r in REFUSALS if any(w == r for w, _ in sends)}
        assert dict(tr.refused) == expected
        got = tr.collect(0, [1], step=6)
        assert got[1].state == (0.5, -0.5, 0.25) and got[1].step == 4
        st = tr.stats(0)
        assert st["age_steps"][1] == 2 and 0 <= st["age_seconds"][1] < 60
        assert dict(zip(REFUSALS, st["refused"])) == {r: float(expected.get(r, 0)) for r in REFUSALS}
        assert math.isnan(st["age_steps"][0])
    finally:
        wire.close()


def test_a_follower_adopts_the_leaders_run_and_then_refuses_others(domain, participant, types):
    AgentState = types["dmpc_msgs/msg/AgentState"]
    writer = DataWriter(participant, Topic(participant, "rt/minilab3/dmpc/state", AgentState), qos=qos(True))
    wire = DdsWire(domain, name="agent-0")
    try:
        tr = Ros2Transport(wire, 0, TOPICS, [LEADER], N=2, run_id=None)
        _wait(lambda: wire.matched(TOPICS[LEADER]) > 0)
        writer.write(_state(types, "leader-run", LEADER, 0, 1, [0, 0, 0], time.time_ns()))
        _wait(lambda: tr.run_id is not None)
        writer.write(_state(types, "intruder", LEADER, 1, 2, [5, 5, 5], time.time_ns()))
        writer.write(_state(types, "leader-run", LEADER, 1, 3, [0.1, 0, 0], time.time_ns()))
        _wait(lambda: tr.received >= 2 and tr.refused["other_run"] >= 1)
        assert tr.run_id == "leader-run"
        assert tr.collect(0, [LEADER], 1)[LEADER].state == (0.1, 0.0, 0.0)
    finally:
        wire.close()


def test_what_a_member_sends_is_read_by_a_foreign_reader_with_the_sample_stamp(domain, participant, types):
    AgentState = types["dmpc_msgs/msg/AgentState"]
    reader = DataReader(participant, Topic(participant, "rt/minilab1/dmpc/state", AgentState), qos=qos(True))
    wire = DdsWire(domain, name="agent-0")
    stamps = {3: (1_700_000_000_123_456_789, True), 4: (1_700_000_000_223_456_789, False)}
    try:
        tr = Ros2Transport(wire, 0, TOPICS, [], N=2, run_id="run-A", sample_info=stamps.get)
        _wait(lambda: wire.matched(TOPICS[0]) > 0)
        plan = np.arange(6.0).reshape(2, 3)
        tr.publish(StateMessage.from_arrays(0, 3, [1.0, 2.0, 3.0], plan, 0.3, output=[1.0, 2.0],
                                            output_plan=plan[:, :2], kind="unicycle-nmpc"))  # fmt: skip
        tr.publish(StateMessage.from_arrays(0, 4, [9.0, 9.0, 9.0], None, 0.4))  # a stale state: withheld
        got = []
        _wait(lambda: got.extend(reader.take(10)) or got)
        time.sleep(0.2)
        got.extend(reader.take(10))
        assert len(got) == 1 and tr.withheld == 1
        msg = got[0]
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_700_000_000, 123_456_789)
        assert (msg.run_id, msg.agent, msg.step, msg.seq, msg.horizon) == ("run-A", 0, 3, 1, 2)
        assert list(msg.state) == [1.0, 2.0, 3.0] and list(msg.plan) == plan.reshape(-1).tolist()
        assert list(msg.output_plan) == plan[:, :2].reshape(-1).tolist() and msg.header.frame_id == "world"
    finally:
        wire.close()


def test_publishing_without_a_run_identity_is_refused(domain):
    wire = DdsWire(domain, name="agent-0")
    try:
        tr = Ros2Transport(wire, 0, TOPICS, [], N=2, run_id=None)
        with pytest.raises(ValueError, match="identity"):
            tr.publish(StateMessage.from_arrays(0, 0, [0.0, 0.0, 0.0]))
    finally:
        wire.close()


def test_an_older_message_is_given_with_its_plan_advanced_to_the_step_and_its_own_age(domain, participant, types):
    AgentState = types["dmpc_msgs/msg/AgentState"]
    writer = DataWriter(participant, Topic(participant, "rt/minilab3/dmpc/state", AgentState), qos=qos(True))
    wire = DdsWire(domain, name="agent-0")
    try:
        tr = Ros2Transport(wire, 0, TOPICS, [LEADER], N=2, run_id="run-A")
        _wait(lambda: wire.matched(TOPICS[LEADER]) > 0)
        msg = _state(types, "run-A", LEADER, 4, 1, [0.0, 0.0, 0.0], time.time_ns())
        rows = [[0.1 * r, 1.0 + r, 2.0 + r] for r in range(5)]  # x(5..9) predicted at step 4
        msg.horizon, msg.plan = 5, [v for row in rows for v in row]
        writer.write(msg)
        _wait(lambda: tr.received == 1)
        now = tr.collect(0, [LEADER], 4)[LEADER]
        assert [list(r) for r in now.plan] == rows  # current: as sent
        later = tr.collect(0, [LEADER], 6)[LEADER]
        assert [list(r) for r in later.plan] == rows[2:] + [rows[-1]] * 2  # x(7..9), then the last held
        assert later.step == 4 and later.state == (0.0, 0.0, 0.0)
        assert tr.stats(0)["leader_age"] == 2
    finally:
        wire.close()
