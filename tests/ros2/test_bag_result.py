"""`dmpc.load(BAG, fleet=FILE)` on a bag that `ros2 bag record` made on the robots (odom and cmd_vel only).

The bag is written with rosbags' own writer and type store (not dmpc's), and
the expected states are computed here from the clock rule's words: the first
sample stamped at or after each grid time ``t0 + k T``.
"""

import math

import numpy as np
import pytest
from conftest import CH5
from foreign import reference_store
from rosbags.rosbag2 import StoragePlugin, Writer

import dmpc

STORE = reference_store()
T = 0.1
START_NS = 1_766_000_000_000_000_000 + 37_000_000  # not on the grid
ROBOTS = {"minilab1": (20e-3, 3e-3), "minilab2": (25e-3, 11e-3), "minilab3": (20e-3, 7e-3)}  # odom period, phase


def _pose(ns, t):
    """A known trajectory per robot (world frame), t in seconds from START."""
    c = {"minilab1": (-1.0, -1.0), "minilab2": (1.0, 1.0), "minilab3": (0.0, 0.0)}[ns]
    return c[0] + 0.1 * t, c[1] + 0.05 * math.sin(t), 0.3 * t  # heading past pi: unwrapped by the loader


def _odom(ns, stamp_ns, x, y, th, frame="odom"):
    t = STORE.types
    return t["nav_msgs/msg/Odometry"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                                               nanosec=stamp_ns % 10**9),
                                        frame_id=frame),
        child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                             orientation=t["geometry_msgs/msg/Quaternion"](
                                                 x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2))),
            covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=t["geometry_msgs/msg/Vector3"](x=0.1, y=0.0, z=0.0),
                                               angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.3)),
            covariance=np.zeros(36)),
    )  # fmt: skip


def _twist(v, w):
    t = STORE.types
    V = t["geometry_msgs/msg/Vector3"]
    return t["geometry_msgs/msg/Twist"](linear=V(x=v, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=w))


@pytest.fixture(scope="module")
def robot_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("ros") / "robots"
    samples, commands = {}, {}
    rows = []
    for ns, (dt, phase) in ROBOTS.items():
        stamps = [START_NS + round((phase + j * dt) * 1e9) for j in range(int(8.0 / dt))]
        samples[ns] = [(s, _pose(ns, (s - START_NS) / 1e9)) for s in stamps]
        for s, p in samples[ns]:
            rows.append((s + 2_000_000, f"/{ns}/odom", "nav_msgs/msg/Odometry", _odom(ns, s, *p)))
        # A sample in the map frame, between two good ones: refused, never a state.
        s_bad = stamps[100] + 1_000_000
        rows.append((s_bad + 2_000_000, f"/{ns}/odom", "nav_msgs/msg/Odometry", _odom(ns, s_bad, 50.0, 50.0, 0.0,
                                                                                     frame="map")))  # fmt: skip
        commands[ns] = [(START_NS + round((0.041 + j * T) * 1e9), 0.01 * j, -0.02 * j) for j in range(75)]
        for t, v, w in commands[ns]:
            rows.append((t, f"/{ns}/cmd_vel", "geometry_msgs/msg/Twist", _twist(v, w)))
    rows.sort(key=lambda r: r[0])
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for t_ns, topic, ros_type, msg in rows:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, ros_type, typestore=STORE)
            writer.write(conns[topic], t_ns, STORE.serialize_cdr(msg, ros_type))
    return path, samples, commands


def test_a_bag_of_the_robots_topics_is_the_runs_measured_result(robot_bag):
    path, samples, commands = robot_bag
    res = dmpc.load(path, fleet=CH5)
    assert type(res).__name__ == "UnicycleResult"
    first = max(s[0][0] for s in samples.values())
    t0 = math.ceil(first / 1e9 / T - 1e-9) * T
    assert res.meta["runtime"]["t0"] == pytest.approx(t0, abs=1e-9)
    last = min(s[-1][0] for s in samples.values())
    assert res.steps == math.floor((last / 1e9 - t0) / T + 1e-9)
    for i, ns in enumerate(("minilab1", "minilab2")):
        stamps = np.array([s for s, _ in samples[ns]])
        for k in range(res.steps + 1):
            grid = round((t0 + k * T) * 1e9)
            j = int(np.argmax(stamps >= grid))
            x, y, th = samples[ns][j][1]
            assert res.x[k, i, 0] == x and res.x[k, i, 1] == y, (ns, k)
            assert res.x[k, i, 2] == pytest.approx(th, abs=1e-9)  # unwrapped, as the trajectory is
        times = np.array([t for t, _, _ in commands[ns]])
        for k in range(res.steps):
            j = np.searchsorted(times, round((t0 + (k + 1) * T) * 1e9)) - 1
            want = (0.0, 0.0) if j < 0 else commands[ns][j][1:]
            assert tuple(res.u[k, i]) == pytest.approx(want, abs=0.0), (ns, k)
    lead = np.array([s for s, _ in samples["minilab3"]])
    for k in (0, 7, res.steps):
        j = int(np.argmax(lead >= round((t0 + k * T) * 1e9)))
        assert tuple(res.leader[k, :2]) == samples["minilab3"][j][1][:2]
    assert res.meta["runtime"]["odom_refused"]["/minilab1/odom"] == {"frame": 1}
    assert np.all(res.status == "measured") and np.isnan(res.solve_time).all()
    assert np.isfinite(res.tracking_error()).all()


def test_a_bag_without_the_fleet_or_its_topics_is_refused_clearly(robot_bag, tmp_path):
    path, _, _ = robot_bag
    with pytest.raises(dmpc.ParameterError, match="give its fleet file"):
        dmpc.load(path)
    other = tmp_path / "other.toml"
    other.write_text(CH5.read_text().replace("minilab", "turtle"))
    with pytest.raises(dmpc.ParameterError, match="none of the fleet's odometry"):
        dmpc.load(path, fleet=other)
