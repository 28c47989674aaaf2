"""`dmpc ros2 robot` seen from outside, as a real base is: a foreign peer sends Twists and reads its Odometry."""

import math
import threading
import time

import numpy as np
import pytest
from conftest import CH5
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from foreign import qos

from dmpc.ros2.body import Body
from dmpc.ros2.dds import DdsWire
from dmpc.ros2.plant import RobotPlant
from dmpc.ros2.robot import SimRobot, run_robots
from dmpc.runtime.fleetfile import load_fleet


class Peer:
    """A foreign teleoperator: writes ``rt/<ns>/cmd_vel``, reads ``rt/<ns>/odom`` (rosbags-built types)."""

    def __init__(self, participant, types, ns):
        self.types = types
        self.cmd = DataWriter(participant, Topic(participant, f"rt/{ns}/cmd_vel", types["geometry_msgs/msg/Twist"]),
                              qos=qos(True))  # fmt: skip
        self.odom = DataReader(participant, Topic(participant, f"rt/{ns}/odom", types["nav_msgs/msg/Odometry"]),
                               qos=qos(False))  # fmt: skip
        self.samples = []

    def send(self, v, w):
        msg = self.types["geometry_msgs/msg/Twist"]()
        msg.linear.x, msg.angular.z = v, w
        self.cmd.write(msg)

    def read(self):
        for s in self.odom.take(256):
            q = s.pose.pose.orientation
            yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
            self.samples.append((s.header.stamp.sec + s.header.stamp.nanosec * 1e-9, s.pose.pose.position.x,
                                 s.pose.pose.position.y, yaw, s.header.frame_id, s.child_frame_id))  # fmt: skip
        return self.samples

    def drive(self, v, w, seconds):
        """Stream a command at 20 Hz for ``seconds``; return the odometry read meanwhile."""
        t_end = time.time() + seconds
        while time.time() < t_end:
            self.send(v, w)
            self.read()
            time.sleep(0.05)
        return self.read()


@pytest.fixture
def robot(domain, request):
    physics = getattr(request, "param", "kinematic")
    wire = DdsWire(domain, name="sim")
    stop = threading.Event()
    sim = SimRobot(wire, "minilab1", (1.0, 2.0, 0.0), physics=physics, rate=50.0)
    thread = threading.Thread(target=run_robots, args=([sim], stop), daemon=True)
    thread.start()
    yield sim
    stop.set()
    thread.join(timeout=5)
    wire.close()


def _speed(samples, t_from, t_to):
    seg = [s for s in samples if t_from <= s[0] <= t_to]
    assert len(seg) >= 5, len(seg)
    (t0, x0, y0, *_), (t1, x1, y1, *_) = seg[0], seg[-1]
    return math.hypot(x1 - x0, y1 - y0) / (t1 - t0)


def test_the_simulated_base_obeys_its_limits_and_stops_when_commands_stop(robot, participant, types):
    peer = Peer(participant, types, "minilab1")
    t = time.time()
    samples = peer.drive(5.0, 0.0, 1.5)  # asks 5 m/s: the base goes at most 0.8 m/s
    assert samples and samples[0][4:] == ("odom", "base_link")
    assert _speed(samples, t + 0.6, t + 1.5) == pytest.approx(0.8, rel=0.05)
    t_last = time.time()
    time.sleep(1.2)  # no command: after cmd_timeout (0.5 s) it stands still
    samples = peer.read()
    after = [s for s in samples if s[0] > t_last + 0.5 + 0.3]
    assert len(after) >= 5 and max(abs(s[1] - after[0][1]) for s in after) < 1e-9
    assert samples[0][1] == pytest.approx(1.0, abs=0.05) and samples[0][2] == pytest.approx(2.0, abs=1e-9)
    peer.send(math.nan, 0.0)  # a non-finite command is ignored
    time.sleep(0.2)
    assert robot.refused >= 1


@pytest.mark.parametrize("robot", ["mujoco"], indirect=True)
def test_the_mujoco_minilab_reports_its_encoder_odometry(robot, participant, types):
    pytest.importorskip("mujoco")
    peer = Peer(participant, types, "minilab1")
    t = time.time()
    samples = peer.drive(0.3, 0.0, 2.0)
    v = _speed(samples, t + 1.0, t + 2.0)
    assert 0.25 < v < 0.32  # the servos reach the set-point (wheel dynamics, no kinematic jump)
    assert abs(samples[-1][3]) < 0.05  # straight ahead


def test_twist_stamped_commands_reach_a_base_that_takes_them(domain):
    member = load_fleet(CH5).ros2.agents[0]
    from dataclasses import replace

    stamped = replace(member, twist_stamped=True)
    wire = DdsWire(domain, name="both")
    stop = threading.Event()
    try:
        sim = SimRobot(wire, "minilab1", (0.0, 0.0, 0.0), twist_stamped=True)
        thread = threading.Thread(target=run_robots, args=([sim], stop), daemon=True)
        thread.start()
        plant = RobotPlant(wire, stamped, Body("unicycle"), 0.1)
        plant.wait_first(10.0)
        plant.start(time.time())
        deadline = time.monotonic() + 5
        while sim.commands == 0 and time.monotonic() < deadline:
            plant.command(np.array([0.4, 0.3]), np.zeros(3))
            time.sleep(0.05)
        assert sim.commands >= 1 and tuple(sim.last_command) == (0.4, 0.0, 0.3)
        plant.halt()
        time.sleep(0.2)
        assert tuple(sim.last_command) == (0.0, 0.0, 0.0)
    finally:
        stop.set()
        wire.close()
