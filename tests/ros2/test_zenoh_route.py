"""The same fleet on Zenoh (`[ros2] middleware = "zenoh"`): rmw_zenoh's keys through a router, chapter 5 converges."""

import numpy as np
import pytest
from conftest import CH5

zenoh = pytest.importorskip("zenoh")


@pytest.fixture
def router():
    """A Zenoh router on a free loopback port, standing in for the robots' rmw_zenohd."""
    from dmpc.transports.zenoh import free_port_block, session_config

    port = free_port_block(1)
    cfg = session_config(f"127.0.0.1:{port}", [])
    cfg.insert_json5("mode", '"router"')
    session = zenoh.open(cfg)
    keys = set()
    session.declare_subscriber("**", lambda sample: keys.add(str(sample.key_expr)))
    yield port, keys
    session.close()


def test_chapter5_runs_over_rmw_zenoh_keys_through_a_router(router, tmp_path, domain):
    from dmpc.ros2.launch import ros2_up

    port, keys = router
    text = CH5.read_text().split("[ros2.discovery]")[0]
    text += f'middleware = "zenoh"\n[ros2.zenoh]\nconnect = ["127.0.0.1:{port}"]\nroute = "rmw_zenoh"\n'
    fleet = tmp_path / "zenoh.toml"
    fleet.write_text(text)
    res = ros2_up(fleet, steps=120, out=tmp_path / "run", sim=True, say=lambda *_: None)
    err = res.tracking_error()
    assert err[0] > 1.0 and err[-20:].max() < 0.05
    assert res.meta["transport"]["wire"]["middleware"] == "zenoh"
    from dmpc.ros2 import msgs

    want = f"{domain}/minilab1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{msgs.Twist.ros_type_hash()}"
    assert want in keys, sorted(k for k in keys if "cmd_vel" in k)[:3]
    assert np.nansum(res.extras["watchdog"]) == 0
