"""`dmpc ros2 up experiments/fleets/minilab-ros2.toml --sim --steps 300 --out DIR`: chapter 5 on ROS 2 topics.

The bag is read with rosbags (from its embedded definitions only) and with
mcap + mcap-ros2-support, independently of dmpc, and both must agree with
``DIR/record``.
"""

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CH5, ROOT, fleet_copy

import dmpc

pytestmark = pytest.mark.nmpc

TOPICS = [f"/minilab{i}/{t}" for i in (1, 2, 3) for t in ("odom", "cmd_vel", "dmpc/state")] + \
    ["/minilab1/dmpc/record", "/minilab2/dmpc/record"]  # fmt: skip


@pytest.fixture(scope="module")
def chapter5(tmp_path_factory):
    import os
    import random

    out = tmp_path_factory.mktemp("ch5") / "run"
    env = {**os.environ, "ROS_DOMAIN_ID": str(random.SystemRandom().randint(1, 200))}
    t = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "dmpc.cli", "ros2", "up", str(CH5), "--sim", "--steps", "300",
                           "--out", str(out), "--no-progress"], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=240)  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out, proc.stdout, time.monotonic() - t


def test_chapter5_runs_on_ros2_topics_and_the_followers_hold_the_formation(chapter5):
    out, stdout, _ = chapter5
    assert "DDS traffic is unsecured" in stdout
    res = dmpc.load(out / "record")
    assert type(res).__name__ == "UnicycleResult" and res.steps == 300
    assert np.all(np.char.startswith(res.status.astype(str), "rti_"))
    err = res.tracking_error()
    assert err[0] > 1.0 and np.isfinite(err[50:]).all() and err[100:].max() < 0.05
    assert np.nanmax(np.abs(res.u[..., 0])) <= 0.8 and np.nanmax(np.abs(res.u[..., 1])) <= 2.0
    assert np.nansum(res.extras["watchdog"]) == 0 and np.nansum(res.extras["odom_refused"]) == 0
    assert np.nanmax(res.extras["odom_age"]) < 0.5  # every state came from fresh odometry
    assert set(res.meta["runtime"]["steps_heard"]) == {300}


def test_the_bag_opens_with_rosbags_and_mcap_and_agrees_with_the_record(chapter5):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    out, _, _ = chapter5
    res = dmpc.load(out / "record")
    with AnyReader([out]) as reader:  # no type store given: the bag's own definitions
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert set(counts) == set(TOPICS)
        rb = {}
        for conn, _, raw in reader.messages([c for c in reader.connections if c.topic.endswith("dmpc/record")]):
            m = reader.deserialize(raw, conn.msgtype)
            rb[(conn.topic, int(m.step))] = (np.array(m.x), np.array(m.u))
    mc, seen = {}, {}
    for path in Path(out).glob("*.mcap"):
        with open(path, "rb") as fh:
            for _, channel, _, decoded in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                seen[channel.topic] = seen.get(channel.topic, 0) + 1
                if channel.topic.endswith("dmpc/record"):
                    mc[(channel.topic, int(decoded.step))] = (np.array(decoded.x), np.array(decoded.u))
    assert seen == counts
    assert counts["/minilab1/dmpc/record"] == 300 and counts["/minilab1/odom"] > 1000
    for i, ns in enumerate(("minilab1", "minilab2")):
        for k in range(300):
            x, u = rb[(f"/{ns}/dmpc/record", k)]
            np.testing.assert_array_equal(mc[(f"/{ns}/dmpc/record", k)][0], x)
            np.testing.assert_array_equal(res.x[k + 1, i], x)
            np.testing.assert_array_equal(res.u[k, i], u)
    again = dmpc.load(out, fleet=CH5)
    np.testing.assert_array_equal(again.x, res.x)
    np.testing.assert_array_equal(again.leader, res.leader)


def test_a_robot_that_never_appears_stops_ros2_up_with_its_topic(tmp_path, domain):
    fleet = fleet_copy(tmp_path, start_timeout=2.0, steps=20)
    t = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "dmpc.cli", "ros2", "up", str(fleet), "--out", str(tmp_path / "r"),
                           "--no-progress"], cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 1
    # its start timeout (2 s) ended it, as the message says: not a hang (that is subprocess.run's timeout)
    assert "no odometry on /minilab" in proc.stderr and "within 2 s" in proc.stderr, proc.stderr[-2000:]
    print(f"\nros2 up stopped {time.monotonic() - t:.1f} s after it began")
