"""Fleet files with a [ros2] table (one loader: dmpc.runtime.fleetfile), discovery settings, bodies and limits."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import CH5, ROOT

import dmpc
from dmpc import models
from dmpc.plants.kinematics import exact_step
from dmpc.ros2.body import Body, body_for, clamp_command
from dmpc.ros2.discovery import LOOPBACK, Discovery
from dmpc.ros2.member import TrackingLaw
from dmpc.runtime.fleetfile import load_fleet

BASE = CH5.read_text()


def _fleet(tmp_path, text):
    path = tmp_path / "f.toml"
    path.write_text(text)
    return load_fleet(path)


def test_the_chapter5_fleet_names_every_topic_frame_and_limit():
    f = load_fleet(CH5)
    s = f.ros2
    assert [m.namespace for m in s.members()] == ["minilab1", "minilab2", "minilab3"]
    assert [m.cmd_vel for m in s.members()] == ["/minilab1/cmd_vel", "/minilab2/cmd_vel", "/minilab3/cmd_vel"]
    assert s.agents[0].odom == "/minilab1/odom" and s.agents[0].state == "/minilab1/dmpc/state"
    assert s.leader.x0 == (0.0, 0.0, 0.0) and s.agents[1].x0 == (1.0, 1.0, 0.0)
    assert (s.v_max, s.omega_max, s.odom_frame, s.base_frame, s.domain) == (0.8, 2.0, "odom", "base_link", None)
    assert f.team.dt == 0.1 and f.rate == 10.0 and f.endpoints == {}
    assert f.spec["controllers"][0]["method"] == "rti"
    with pytest.raises(dmpc.ParameterError, match="names no Zenoh endpoints"):
        f.member_config(0)


def test_ros2_keys_remaps_origins_and_defaults(tmp_path):
    text = BASE.replace('namespace = "minilab1"', 'namespace = "/minilab1"\nremap = { cmd_vel = "/safety/cmd", odom = '
                        '"odometry/filtered" }\ntwist_stamped = true\nodom_origin = [-1.0, -1.0, 0.0]')  # fmt: skip
    text = text.replace("[ros2]\n", "[ros2]\ndomain = 42\nrate = 10.0\n")
    s = _fleet(tmp_path, text).ros2
    a = s.agents[0]
    assert (a.namespace, a.cmd_vel, a.odom, a.twist_stamped, a.odom_origin) == (
        "minilab1",
        "/safety/cmd",
        "/minilab1/odometry/filtered",
        True,
        (-1.0, -1.0, 0.0),
    )
    assert s.domain == 42 and s.rate == 10.0


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ("[ros2]\n", "[ros2]\nspeed = 1\n", r"ros2 has unknown keys \['speed'\]"),
        ("[ros2]\n", "[ros2]\ndomain = 300\n", r"ros2.domain must be an integer in 0..232"),
        ("[ros2]\n", "[ros2]\ndomain = true\n", r"ros2.domain must be an integer"),
        ("v_max = 0.8 ", "v_max = -0.8 ", r"ros2.v_max must be a positive number"),
        ("omega_max = 2.0", "omega_max = nan", r"ros2.omega_max must be a positive number"),
        ('namespace = "minilab2"', 'namespace = "minilab1"', r"share the topic /minilab1/odom"),
        ('namespace = "minilab2"\n', "", r"agents\[1\].namespace .* is required"),
        ('namespace = "minilab2"', 'namespace = "2robot"', r"token '2robot' starts with a digit"),
        ('namespace = "minilab1"', 'namespace = "minilab1"\nremap = { scan = "x" }', r"remap has unknown keys"),
        ('namespace = "minilab1"', 'namespace = "minilab1"\nodom_origin = [0, 0]', r"odom_origin must be a pose"),
        ('namespace = "minilab1"', 'namespace = "minilab1"\ntwist_stamped = 1', r"twist_stamped must be true"),
        ('interface = "lo"', "interface = 3", r"discovery interface must be a non-empty string"),
        ("multicast = false", 'multicast = "no"', r"discovery multicast must be true, false"),
        ('interface = "lo"', 'interface = "lo"\nports = 1', r"discovery has unknown keys \[.ports.\]"),
        ("[leader]\n", "[leader]\nx0 = [0.0]\n", r"leader.x0 must be a pose"),
    ],
)
def test_bad_ros2_keys_are_refused_by_name(tmp_path, old, new, match):
    assert old in BASE
    with pytest.raises(dmpc.ParameterError, match=match):
        _fleet(tmp_path, BASE.replace(old, new, 1))


def test_a_zenoh_fleet_still_needs_its_endpoints_and_has_no_ros2_settings(tmp_path):
    f = load_fleet(ROOT / "experiments" / "fleets" / "unicycle-leader-follower.toml")
    assert f.ros2 is None and set(f.endpoints) == {"0", "1", "leader", "recorder"}
    text = (ROOT / "experiments" / "fleets" / "unicycle-leader-follower.toml").read_text()
    with pytest.raises(dmpc.ParameterError, match=r"agents\[1\].endpoint .* is required"):
        _fleet(tmp_path, text.replace('endpoint = "127.0.0.1:17422"\n', ""))


def test_discovery_renders_cyclone_xml_and_an_existing_cyclonedds_uri_wins(tmp_path):
    xml = Discovery(interface="192.168.1.5", peers=("10.0.0.2", "robot3.local"), multicast=True).to_xml()
    assert '<NetworkInterface address="192.168.1.5"/>' in xml and "<AllowMulticast>true</AllowMulticast>" in xml
    assert '<Peer address="10.0.0.2"/><Peer address="robot3.local"/>' in xml
    assert '<NetworkInterface name="lo"/>' in LOOPBACK.to_xml() and "<AllowMulticast>false" in LOOPBACK.to_xml()
    with pytest.raises(dmpc.ParameterError, match="max_participants"):
        Discovery(max_participants=200)
    code = ("import os; from dmpc.ros2.dds import DdsWire; from dmpc.ros2.discovery import LOOPBACK\n"
            "w = DdsWire(int(os.environ['D']), LOOPBACK); print(w.config_source, os.environ['CYCLONEDDS_URI'][:11])\n"
            "w.close()")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "CYCLONEDDS_URI"}
    out = subprocess.run([sys.executable, "-c", code], env={**env, "D": "17"}, capture_output=True, text=True,
                         timeout=60, check=True)  # fmt: skip
    assert out.stdout.split() == ["fleet", "<CycloneDDS"]  # rendered, and Cyclone accepted it
    mine = '<CycloneDDS xmlns="https://cdds.io/config"><Domain Id="any"></Domain></CycloneDDS>'
    out = subprocess.run([sys.executable, "-c", code.replace("[:11]", "")],
                         env={**env, "D": "17", "CYCLONEDDS_URI": mine}, capture_output=True, text=True, timeout=60,
                         check=True)  # fmt: skip
    assert out.stdout.strip() == f"environment {mine}"


def test_bodies_follow_the_controllers_units_and_others_are_refused():
    assert body_for(dmpc.UnicycleNMPC(T=0.1, Hp=3, method="rti")).kind == "unicycle"
    si = body_for(dmpc.CondensedMPC(models.single_integrator(0.1, 2), Hp=3, Hu=1))
    di = body_for(dmpc.CondensedMPC(models.double_integrator(0.1, 2), Hp=3, Hu=1))
    assert (si.kind, si.dim, di.kind, di.dim) == ("holonomic", 2, "double-integrator", 2)
    with pytest.raises(dmpc.ParameterError, match="a ROS 2 robot carries"):
        body_for(dmpc.CondensedMPC(models.LinearModel(np.eye(3), np.ones((3, 1)), 0.1), Hp=3, Hu=1))
    # A holonomic base heading 90 degrees: a world velocity along +x is its -y.
    np.testing.assert_allclose(si.command(np.array([0.3, 0.0]), np.array([0, 0, math.pi / 2]), np.zeros(2), 0.1),
                               [0.0, -0.3, 0.0], atol=1e-15)  # fmt: skip
    # A double integrator moving at +0.2 m/s along x, accelerating at 1 m/s^2: set-point 0.3 m/s.
    np.testing.assert_allclose(di.command(np.array([1.0, 0.0]), np.zeros(3), np.array([0.2, 0.0]), 0.1),
                               [0.3, 0.0, 0.0], atol=1e-15)  # fmt: skip


def test_clamping_keeps_the_limits_and_a_holonomic_direction():
    out, changed = clamp_command(np.array([3.0, 4.0, -9.0]), 0.8, 2.0, Body("holonomic", 2))
    np.testing.assert_allclose(out, [0.48, 0.64, -2.0])
    assert changed
    out, changed = clamp_command(np.array([0.1, 7.0, 0.3]), 0.8, 2.0, Body("unicycle"))
    np.testing.assert_allclose(out, [0.1, 0.0, 0.3])  # a unicycle has no lateral command
    out, changed = clamp_command(np.array([np.nan, 0.1, 0.1]), 0.8, 2.0, Body("unicycle"))
    assert not np.any(out) and changed


def test_the_leaders_tracking_law_converges_on_the_thesis_circle():
    from dmpc.runtime.node import UnicycleLeader

    ref = UnicycleLeader(0.2, 0.8, (0.0, 0.0, 0.0))
    law, x, T = TrackingLaw(), np.array([0.3, -0.2, 0.5]), 0.1
    for k in range(300):
        u = np.clip(law(x, ref(k * T), ref((k + 1) * T), T), [-0.8, -2.0], [0.8, 2.0])
        x = exact_step(x, u, T)
    assert np.linalg.norm(x[:2] - ref(300 * T)[:2]) < 0.01
