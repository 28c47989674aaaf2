"""Safety of the ROS 2 plant against a foreign base: watchdog, clamping, refused odometry, a robot that never appears.

The robot is :class:`foreign.ForeignRobot` (types from rosbags, raw cyclonedds);
what it *received* is what is checked, not what dmpc meant to send.
"""

import math
import time

import numpy as np
import pytest
from conftest import CH5
from foreign import ForeignRobot

from dmpc.ros2.body import Body
from dmpc.ros2.dds import DdsWire
from dmpc.ros2.odometry import RobotNotFound
from dmpc.ros2.plant import RobotPlant
from dmpc.runtime.fleetfile import load_fleet

SETTINGS = load_fleet(CH5).ros2
MEMBER = SETTINGS.agents[0]  # /minilab1/odom, /minilab1/cmd_vel
TIMEOUT = 0.5
#: Slack on a loaded 2-core machine: the watchdog ticks every 50 ms, a command crosses loopback in ~1 ms,
#: but a starved process can be late by a few hundred ms.
SLACK = 0.4


@pytest.fixture
def rig(domain, participant, types):
    robot = ForeignRobot(participant, types, "minilab1", (0.0, 0.0, 0.0)).start()
    wire = DdsWire(domain, name="test-agent")
    plant = RobotPlant(wire, MEMBER, Body("unicycle"), 0.1, watchdog=TIMEOUT)
    yield robot, plant
    plant.halt()
    robot.stop()
    wire.close()


def _wait(cond, timeout, what):
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, what
        time.sleep(0.005)


def _drive(plant, steps, u, x=None):
    x = plant.sample(0.0) if x is None else x
    k0 = round((time.time() - plant.t0) / 0.1)
    for k in range(k0, k0 + steps):
        x = plant.step(k * 0.1, 0.1, [x], [np.asarray(u, dtype=float)])[0]
    return x


def test_watchdog_sends_zero_twists_when_the_odometry_stops_and_resumes_after(rig):
    robot, plant = rig
    plant.wait_first(10.0)
    plant.start(time.time())
    x = _drive(plant, 5, (0.3, 0.2))
    _wait(lambda: any(v > 0 for _, v, _ in robot.received()), 5.0, "no command arrived")
    robot.odometry_on.clear()
    t_stop = robot.sent[-1][0] / 1e9  # the stamp of the last odometry sample
    x = _drive(plant, 15, (0.3, 0.2), x)  # the loop keeps deciding for 1.5 s without odometry
    cmds = robot.received()
    zeros = [t for t, v, w in cmds if t > t_stop and v == 0.0 and w == 0.0]
    assert zeros, "no zero Twist after the odometry stopped"
    assert zeros[0] - t_stop <= TIMEOUT + SLACK, zeros[0] - t_stop
    late = [(t, v, w) for t, v, w in cmds if t > t_stop + TIMEOUT + SLACK]
    assert late and all(v == 0.0 and w == 0.0 for _, v, w in late), late[:3]
    assert plant.stats()["watchdog"] == 1.0 and plant.watchdog_trips >= 1
    robot.odometry_on.set()  # back: fresh odometry, decisions go out again
    n = len(robot.received())
    _drive(plant, 5, (0.3, 0.2), x)
    _wait(lambda: any(v > 0 for _, v, _ in robot.received()[n:]), 5.0, "commands did not resume")


def test_watchdog_sends_zero_twists_when_no_decision_comes(rig):
    robot, plant = rig
    plant.wait_first(10.0)
    plant.start(time.time())
    plant.command(np.array([0.3, 0.1]), np.zeros(3))
    _wait(lambda: any(v > 0 for _, v, _ in robot.received()), 5.0, "no command arrived")
    t_decision = next(t for t, v, _ in robot.received() if v > 0)
    time.sleep(TIMEOUT + SLACK + 0.3)  # a stalled loop: odometry is fresh, no decision comes
    zeros = [t for t, v, w in robot.received() if t > t_decision and v == 0.0 and w == 0.0]
    assert zeros and zeros[0] - t_decision <= TIMEOUT + SLACK, zeros[:1]
    assert robot.received()[-1][1:] == (0.0, 0.0)


@pytest.mark.parametrize(
    ("u", "expected"),
    [((5.0, -10.0), (0.8, -2.0)), ((-3.0, 0.5), (-0.8, 0.5)), ((0.2, 0.1), (0.2, 0.1)), ((math.nan, 0.3), (0.0, 0.0)),
     ((0.3, math.inf), (0.0, 0.0)), ((-math.inf, -math.inf), (0.0, 0.0))],
)  # fmt: skip
def test_every_command_is_clamped_and_finite(rig, u, expected):
    robot, plant = rig
    plant.wait_first(10.0)
    plant.start(time.time())
    n = len(robot.received())
    sent = plant.command(np.array(u), np.zeros(3))
    assert not sent["watchdog"]
    _wait(lambda: len(robot.received()) > n, 5.0, "the command did not arrive")
    _, v, w = robot.received()[n]
    assert (v, w) == pytest.approx(expected, abs=0.0)
    assert math.isfinite(v) and math.isfinite(w)


def test_bad_odometry_is_refused_counted_and_never_used(rig):
    robot, plant = rig
    robot.odometry_on.clear()
    time.sleep(0.05)
    now = time.time_ns()
    good = robot.odometry(1.0, 2.0, 0.5, now)
    bad = [
        ("nonfinite", robot.odometry(math.nan, 2.0, 0.5, now + 1_000_000)),
        ("nonfinite", robot.odometry(1.5, math.inf, 0.5, now + 2_000_000)),
        ("backwards", robot.odometry(9.0, 9.0, 0.0, now - 1_000_000)),
        ("backwards", robot.odometry(9.0, 9.0, 0.0, now)),  # the same stamp again
        ("frame", robot.odometry(9.0, 9.0, 0.0, now + 3_000_000, frame="map")),
        ("frame", robot.odometry(9.0, 9.0, 0.0, now + 4_000_000, child="base_footprint")),
        ("ahead", robot.odometry(9.0, 9.0, 0.0, now + 2_000_000_000)),  # 2 s ahead of this clock
    ]
    zero_q = robot.odometry(9.0, 9.0, 0.0, now + 5_000_000)
    zero_q.pose.pose.orientation.w = 0.0
    bad.append(("nonfinite", zero_q))
    robot.publish(good)
    plant.wait_first(10.0)
    for _, msg in bad:
        robot.publish(msg)
    expected = {r: sum(1 for reason, _ in bad if reason == r) for r in {r for r, _ in bad}}
    _wait(lambda: sum(plant.feed.refused.values()) >= len(bad), 5.0, f"refusals: {dict(plant.feed.refused)}")
    assert dict(plant.feed.refused) == expected
    newest = plant.feed.newest()
    np.testing.assert_allclose(newest.pose, [1.0, 2.0, 0.5], atol=1e-12)
    assert newest.stamp_ns == now
    plant.start(now / 1e9)
    x = plant.sample(0.0)
    np.testing.assert_allclose(x, [1.0, 2.0, 0.5], atol=1e-12)
    assert plant.stats()["odom_refused"] == len(bad)


def test_a_robot_that_never_appears_is_a_clear_error_naming_its_topic(domain):
    wire = DdsWire(domain, name="alone")
    try:
        plant = RobotPlant(wire, MEMBER, Body("unicycle"), 0.1)
        t = time.monotonic()
        with pytest.raises(RobotNotFound, match=r"no odometry on /minilab1/odom .*within 1.5 s"):
            plant.wait_first(1.5)
        assert 1.4 < time.monotonic() - t < 30.0  # it waited its 1.5 s, then gave up (30 s: not a hang)
    finally:
        wire.close()
