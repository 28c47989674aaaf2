"""`dmpc ros2 up` drives robots dmpc's code never touched (rosbags-built types, raw cyclonedds) to the chapter 5
formation, and stops them with zero Twists when it is told to stop."""

import math
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from conftest import CH5, ROOT
from foreign import ForeignRobot

import dmpc
from dmpc.ros2.bag import read_bag
from dmpc.ros2.launch import ros2_up

pytestmark = pytest.mark.nmpc

ROBOTS = {"minilab1": (-1.0, -1.0, 0.0), "minilab2": (1.0, 1.0, 0.0), "minilab3": (0.0, 0.0, 0.0)}


def _robots(participant, types):
    # One best-effort and two reliable odometry publishers: dmpc's best-effort subscription must match both.
    return {ns: ForeignRobot(participant, types, ns, pose, reliable_odom=(ns != "minilab1")).start()
            for ns, pose in ROBOTS.items()}  # fmt: skip


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def _pause(robots, after, seconds, window):
    """Stop minilab2's odometry once minilab1 has had ``after`` commands, for ``seconds``; note when."""
    while len(robots["minilab1"].received()) < after:
        time.sleep(0.01)
    window.append(time.time())
    robots["minilab2"].odometry_on.clear()
    time.sleep(seconds)
    robots["minilab2"].odometry_on.set()
    window.append(time.time())


def test_foreign_robots_reach_the_chapter5_formation_and_their_odometry_is_the_state(participant, types, tmp_out):
    robots = _robots(participant, types)
    window = []
    pauser = threading.Thread(target=_pause, args=(robots, 50, 1.5, window), daemon=True)
    pauser.start()
    try:
        res = ros2_up(CH5, steps=150, out=tmp_out / "run", say=lambda *_: None)
    finally:
        for r in robots.values():
            r.stop()
    # minilab2's odometry stopped for 1.5 s: it got zero Twists within the watchdog's timeout, while
    # minilab1 went on being commanded at the fleet's rate (a stale robot blocks nobody).
    t_pause, t_resume = window
    quiet = [(v, w) for t, v, w in robots["minilab2"].received() if t_pause + 0.9 < t < t_resume]
    assert quiet and all(c == (0.0, 0.0) for c in quiet), quiet[:5]
    busy = [(v, w) for t, v, w in robots["minilab1"].received() if t_pause + 0.9 < t < t_resume]
    # (at least a third of the fleet's 10 Hz: a loaded machine may stretch steps, it must not stop minilab1)
    assert len(busy) >= 0.3 * 10 * (t_resume - t_pause - 0.9) and any(c != (0.0, 0.0) for c in busy)
    ages = res.extras["age_steps"][:, 0, 1]  # how old agent 1's newest state was when agent 0 decided
    assert np.nanmax(ages) > res.meta["max_age"]  # ... beyond max_age: no longer used
    assert np.nansum(res.extras["watchdog"][:, 1]) >= 3 and np.nansum(res.extras["watchdog"][:, 0]) == 0
    # Commands arrived at every robot, the last ones zero (the members' halt).
    for ns, robot in robots.items():
        cmds = robot.received()
        assert len(cmds) >= 75, (ns, len(cmds))  # half the 150 steps at least, however loaded the machine
        assert cmds[-1][1:] == (0.0, 0.0)
        assert any(abs(v) > 0.05 for _, v, _ in cmds), ns  # it was driven
    # The formation converged (thesis 5.4.2: followers 0.6 m either side of the circling leader).
    err = res.tracking_error()
    assert np.isfinite(err[-30:]).all()
    assert err[0] > 0.5 and err[-30:].max() < 0.05
    # The states are the robots' own odometry samples, chosen by the clock rule.
    t0 = res.meta["runtime"]["t0"]
    T = res.T
    for i, ns in enumerate(("minilab1", "minilab2")):
        sent = {stamp: pose for stamp, *pose in robots[ns].sent}
        stamps = np.array(sorted(sent))
        states = [m.message for m in read_bag(tmp_out / "run", [f"/{ns}/dmpc/state"])]
        assert len(states) >= 75
        first_after = 0
        for msg in states:
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert stamp in sent, "the state's stamp is no sample the robot sent"
            x, y, th = sent[stamp]
            assert msg.state[0] == x and msg.state[1] == y and abs(_wrap(msg.state[2] - th)) < 1e-9
            k = msg.step
            grid = round((t0 + k * T) * 1e9)
            j = np.searchsorted(stamps, grid)
            first_after += int(j < len(stamps) and stamps[j] == stamp)
            np.testing.assert_array_equal(res.x[k, i, :2], msg.state[:2])
        assert first_after >= 0.9 * len(states), (ns, first_after, len(states))


def test_sigterm_to_ros2_up_leaves_zero_twists_and_no_process(participant, types, tmp_out, domain):
    robots = _robots(participant, types)
    out = tmp_out / "run"
    try:
        proc = subprocess.Popen([sys.executable, "-m", "dmpc.cli", "ros2", "up", str(CH5), "--steps", "3000", "--out",
                                 str(out), "--no-progress"], cwd=ROOT, env={**os.environ},
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and len(robots["minilab1"].received()) < 30:
            assert proc.poll() is None, proc.stdout.read().decode()
            time.sleep(0.1)
        assert len(robots["minilab1"].received()) >= 30, "the run did not start"
        t_kill = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=20)
        waited = time.monotonic() - t_kill
        time.sleep(0.6)  # longer than any member's command period: a command still coming would show
    finally:
        for r in robots.values():
            r.stop()
    assert waited < 15.0, waited
    assert proc.returncode == 130, output.decode()
    assert b"DDS traffic is unsecured" in output
    for ns, robot in robots.items():
        assert robot.received()[-1][1:] == (0.0, 0.0), ns
    launch = (out / "logs" / "launch.json").read_text()
    assert '"interrupted": true' in launch and "null" not in launch  # every process had an exit code
    res = dmpc.load(out / "record")
    assert 10 < res.steps < 3000  # saved with the steps it reached
