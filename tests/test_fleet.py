"""Fleets of real robots on loopback: fleet files, ``dmpc fleet`` / ``dmpc agent``, the recorder, faults, security.

Endpoints on distinct loopback addresses (127.0.0.2, 127.0.0.3, ...) stand in for
robots.  Every fleet runs as real processes started by ``dmpc fleet up`` or
``dmpc agent``; an autouse fixture checks that no process of the test (found by
the test's temporary directory or fleet file in its command line) and no
endpoint port outlives it.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

from adversarial.fleet_support import procs_with  # noqa: E402

import dmpc  # noqa: E402
from dmpc.messages import ENVELOPE_VERSION, Envelope, StateMessage  # noqa: E402
from dmpc.runtime import REFUSALS, ZenohTransport, create_keys, free_port_block, load_fleet  # noqa: E402
from dmpc.runtime.security import Credentials, access_control  # noqa: E402
from dmpc.transports.zenoh import (  # noqa: E402
    RETRY_MAX_MS,
    PlainAuthenticator,
    is_loopback,
    session_config,
    split_endpoint,
)

pytestmark = pytest.mark.runtime
fleet = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
FLEETS = ROOT / "experiments" / "fleets"
HOSTS = [f"127.0.0.{k}" for k in range(2, 8)]  # agents 0..3, the recorder, spare


# ----------------------------------------------------------------------------- helpers
def _port_free(address: str) -> bool:
    host, port = split_endpoint(address)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # closed links in TIME_WAIT do not count
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _free_port(hosts: list[str]) -> int:
    """A port free on every host of ``hosts``."""
    for _ in range(200):
        port = random.randint(20000, 60000)
        if all(_port_free(f"{h}:{port}") for h in hosts):
            return port
    raise OSError("no common free port")


@pytest.fixture(autouse=True)
def nothing_left_behind(tmp_path):
    yield
    deadline = time.monotonic() + 5.0
    while procs_with(str(tmp_path)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not procs_with(str(tmp_path)), "a fleet process outlived its test"
    for path in tmp_path.glob("*.toml"):
        try:
            endpoints = load_fleet(path).endpoints.values()
        except dmpc.ParameterError:
            continue  # the files of the validation test
        for address in endpoints:
            if is_loopback(split_endpoint(address)[0]):
                assert _port_free(address), f"{address} is still bound after the test"


def _cli(*args: str, timeout: float = 240.0, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "dmpc.cli", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)  # fmt: skip
    if check:
        assert proc.returncode == 0, f"dmpc {' '.join(args)} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return proc


def _popen(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "dmpc.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=ROOT)  # fmt: skip


SI_FLEET = """
name = "{name}"
steps = {steps}
mode = "{mode}"
rate = {rate}
timeout = 20.0
max_age = 3
solver = "osqp"
start_timeout = 90.0
finish_timeout = 1.0
[topology]
kind = "periodic"
library = "thesis_ch3_switching"
[controllers.si]
type = "CondensedMPC"
Hp = 6
Hu = 2
model = {{ kind = "single_integrator", T = 0.1 }}
{agents}
[recorder]
endpoint = "{recorder}"
mcap = false
[security]
step_window = 100
"""


def _si_fleet(tmp_path: Path, name: str = "si", steps: int = 100, mode: str = "lockstep", rate: float = 20.0) -> Path:
    """The thesis ch. 3 SI team, agents on 127.0.0.2..5, the recorder on 127.0.0.6, one free port."""
    port = _free_port(HOSTS)
    agents = "".join(f'[[agents]]\ncontroller = "si"\nx0 = [{x}]\nendpoint = "{HOSTS[i]}:{port}"\n'
                      for i, x in enumerate((50.0, -35.0, 60.0, -200.0)))  # fmt: skip
    path = tmp_path / f"{name}.toml"
    path.write_text(SI_FLEET.format(name=name, steps=steps, mode=mode, rate=rate, agents=agents,
                                    recorder=f"{HOSTS[4]}:{port}"))  # fmt: skip
    return path


def _wait_progress(out: Path, step: int, timeout: float = 180.0, agent: str | None = None) -> dict:
    """Wait until the recorder's progress says every agent (or ``agent``) completed ``step``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            done = json.loads((out / "progress.json").read_text())["completed"]
            values = [done[agent]] if agent is not None else list(done.values())
            if values and min(values) >= step:
                return done
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.05)
    raise AssertionError(f"the fleet did not reach step {step} within {timeout} s")


# ----------------------------------------------------------------------------- fleet files
def test_fleet_files_validate_and_name_what_is_wrong(tmp_path):
    si = load_fleet(FLEETS / "thesis-ch3-si.toml")
    assert si.team.N == 4 and si.mode == "lockstep" and si.steps == 200 and si.secured  # secured by default
    assert [a.controller.Hp for a in si.team.agents] == [6] * 4 and si.team.agents[0].controller.Hu == 2
    uni = load_fleet(FLEETS / "unicycle-leader-follower.toml")
    assert uni.team.leader is not None and uni.mode == "free" and uni.period == pytest.approx(0.1)
    np.testing.assert_allclose(uni.team.leader(0.0), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(uni.team.leader(math.pi / 0.8), [0.0, 0.5, math.pi], atol=1e-12)  # half a circle
    bad = tmp_path / "bad.toml"
    bad.write_text((FLEETS / "thesis-ch3-si.toml").read_text().replace("Hu = 2\nmodel", "Hu = 2\nHz = 3\nmodel"))
    with pytest.raises(dmpc.ParameterError, match="Hz"):
        load_fleet(bad)
    bad.write_text((FLEETS / "thesis-ch3-si.toml").read_text().replace('mode = "lockstep"', 'mode = "sometimes"'))
    with pytest.raises(dmpc.ParameterError, match="mode"):
        load_fleet(bad)
    # Every fleet is secured, outside loopback too; its file loads before its credentials exist (`dmpc fleet keys`
    # and `dmpc fleet up` create them from it), and running a member without them is refused (tests/adversarial).
    outside = tmp_path / "outside.toml"
    outside.write_text((FLEETS / "thesis-ch3-si.toml").read_text().replace("127.0.0.1:17402", "192.0.2.10:17402"))
    fl = load_fleet(outside)
    assert fl.secured and not fl.has_keys and fl.keys == tmp_path / "thesis-ch3-si.keys"
    create_keys(fl.keys, fl.hosts(), fleet=fl.name)
    assert load_fleet(outside).has_keys  # once its credentials exist
    with pytest.raises(dmpc.ParameterError, match="already holds"):
        create_keys(fl.keys, {"0": "127.0.0.1"})


@fleet
def test_fleet_up_thesis_lockstep_equals_simulate(tmp_path):
    out = tmp_path / "run"
    proc = _cli("fleet", "up", "experiments/fleets/thesis-ch3-si.toml", "--mode", "lockstep", "--steps", "100",
                "--out", str(out), "--port-base", "auto")  # free ports, not the file's  # fmt: skip
    assert "completed [100, 100, 100, 100]" in proc.stdout
    res = dmpc.load(out / "record")
    ref = load_fleet(FLEETS / "thesis-ch3-si.toml").simulate(100)
    scenario = dmpc.scenarios.run("thesis-ch3-si", steps=100, Hp=6)["Hp=6"]  # on the array engine
    assert np.array_equal(res.x, ref.x)  # bit for bit: the fleet's processes run the per-agent loop
    np.testing.assert_allclose(res.x, scenario.x, rtol=0, atol=1e-9)
    assert np.array_equal(res.u, ref.u) and np.array_equal(res.status, ref.status)
    ages = res.extras["age_steps"]
    assert np.all(ages[~np.isnan(ages)] == 0) and res.age_histogram() == {0: 300}
    stats = res.latency_summary()
    assert stats["transit_median_ms"] > 0 and stats["step_median_ms"] > 0
    assert res.extras["completed"].tolist() == [100] * 4 and res.meta["runtime"]["stopped"] == {}
    # The MCAP file has a channel per topic, JSON messages.
    from mcap.reader import make_reader

    with open(out / "run.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    topics = {c.topic for c in summary.channels.values()}
    assert {"fleet/0/state", "fleet/3/record"} <= topics
    assert summary.statistics.message_count >= 4 * 101 + 4 * 100


@fleet
@pytest.mark.nmpc
def test_unicycle_fleet_runs_free_at_10_hz_and_reaches_its_formation(tmp_path):
    pytest.importorskip("casadi")
    out = tmp_path / "run"
    _cli("fleet", "up", "experiments/fleets/unicycle-leader-follower.toml", "--mode", "free", "--steps", "80",
         "--out", str(out), "--port-base", "auto")  # free ports, not the file's  # fmt: skip
    res = dmpc.load(out / "record")
    assert type(res).__name__ == "UnicycleResult" and res.extras["completed"].tolist() == [80, 80]
    assert res.meta["runtime"]["mode"] == "async" and res.meta["runtime"]["period"] == pytest.approx(0.1)
    err = np.asarray(res.tracking_error())
    assert err[0] > 1.0 and err[-1] < 0.05  # from over a metre away to within 5 cm of the formation slot
    assert np.min(res.min_distance()) > 0.3
    ages = res.extras["age_steps"]
    assert np.mean(np.abs(ages[~np.isnan(ages)]) <= 1) > 0.9  # free-running: the neighbour's state of about now
    loop = res.meta["runtime"]["loop_seconds"]
    assert all(7.5 < s < 12.0 for s in loop)  # 80 steps at 10 Hz


# ----------------------------------------------------------------------------- message checks (transport level)
def _raw_session(endpoints: list[str]) -> zenoh.Session:
    return zenoh.open(session_config(None, endpoints))


def _wait(cond, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_every_bad_message_is_refused_counted_and_never_raises():
    base = free_port_block(2)
    shapes = {0: (1, 1), 1: (1, 1)}
    a = b = raw = None
    try:
        a = ZenohTransport(0, [1], [0, 1], base, 2, shapes=shapes, step_window=10, max_step=100, timeout=0.05,
                           subscribe_all=True)  # fmt: skip
        b = ZenohTransport(1, [0], [0, 1], base, 2, shapes=shapes, step_window=10, max_step=100)
        threads = [threading.Thread(target=t.barrier, args=(10.0,)) for t in (a, b)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        raw = _raw_session([f"127.0.0.1:{base}"])
        assert _wait(lambda: len(raw.info.peers_zid()) == 1)
        time.sleep(0.2)
        good = StateMessage.from_arrays(1, 0, np.array([1.0]))
        b.publish(good)
        assert a.wait_for([1], 0, 5.0)
        seal = PlainAuthenticator().seal

        def put(key, payload):
            raw.put(key, payload)

        key = "fleet/1/state"
        body = good.to_dict()
        put(key, b"\x00 not json")  # undecodable
        put(key, Envelope(ENVELOPE_VERSION + 1, "1", key, good.to_bytes()).to_bytes())  # unknown_version
        put("fleet/7/state", seal("7", "fleet/7/state", good.to_bytes()))  # unknown_sender (N = 2)
        put(key, seal("0", key, good.to_bytes()))  # sender_mismatch: envelope names another sender
        put(key, seal("1", key, json.dumps({**body, "agent": 0}).encode()))  # sender_mismatch: payload's agent
        put(key, Envelope(ENVELOPE_VERSION, "1", key, good.to_bytes(), "ed25519", b"x" * 64).to_bytes())  # unauth.
        put(key, seal("1", key, json.dumps({**body, "step": 1, "state": [1.0, 2.0]}).encode()))  # wrong_length
        put(key, seal("1", key, json.dumps({**body, "step": 2, "state": [float("nan")]}).encode()))  # nonfinite
        put(key, seal("1", key, json.dumps({**body, "step": 10**12}).encode()))  # step_window (far future)
        put(key, seal("1", key, json.dumps({**body, "step": 50}).encode()))  # step_window (out of +-10)
        put(key, seal("1", key, good.to_bytes()))  # replayed: step 0 is already there
        expected = {"undecodable": 1, "unknown_version": 1, "unknown_sender": 1, "sender_mismatch": 2,
                    "unauthenticated": 1, "wrong_length": 1, "nonfinite": 1, "step_window": 2, "replayed": 1}  # fmt: skip
        assert _wait(lambda: sum(a.refused.values()) >= sum(expected.values()), 5.0), dict(a.refused)
        assert dict(a.refused) == expected
        assert a.collect(0, [1], 0) == {1: good}  # only the good one was stored
        refused = a.stats(0)["refused"]
        assert refused.shape == (len(REFUSALS),) and refused.sum() == sum(expected.values())
        assert a.newest(1).message == good  # the far-future message did not become the newest
    finally:
        for t in (a, b, raw):
            if t is not None:
                t.close()


def test_message_authenticators_bind_the_sender(tmp_path):
    create_keys(tmp_path / "keys", {"0": "127.0.0.1", "1": "127.0.0.1", "recorder": "127.0.0.1"})
    for auth in ("ed25519", "hmac"):
        c0, c1 = (
            Credentials(tmp_path / "keys", "0").authenticator(auth),
            Credentials(tmp_path / "keys", "1").authenticator(auth),
        )
        env = Envelope.from_bytes(c0.seal("0", "fleet/0/state", b"{}"))
        assert c1.verify(env) and env.alg in ("ed25519", "hmac-sha256")
        tampered = Envelope(env.version, env.sender, "fleet/1/state", env.body, env.alg, env.tag)
        assert not c1.verify(tampered)  # the key expression is covered
        forged = Envelope.from_bytes(c1.seal("0", "fleet/0/state", b"{}"))  # agent 1 signs as agent 0
        assert c0.verify(forged) is (auth == "hmac")  # Ed25519 binds the sender; HMAC relies on access control
        assert not c1.verify(Envelope.from_bytes(PlainAuthenticator().seal("0", "fleet/0/state", b"{}")))
    acl = access_control(["0", "1", "recorder"])
    publish = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["id"].startswith("publish-")}
    assert acl["default_permission"] == "deny" and publish["publish-0"] == ["fleet/0/**"]


def test_a_link_that_comes_up_late_is_connected_within_the_retry_period():
    base = free_port_block(2)
    a = b = None
    try:
        a = ZenohTransport(1, [0], [0, 1], base, 2)  # dials agent 0, which is not listening yet
        time.sleep(1.5)
        b = ZenohTransport(0, [], [0], N=2, endpoints={0: f"127.0.0.1:{base}"})  # listens only, never dials
        waited = a.wait_peers(1, 30.0)
        assert waited is not None, "the late link never connected"
        print(f"\nlate link connected {waited * 1000:.0f} ms after its peer came up")
        # The dialler retries at most every RETRY_MAX_MS = 250 ms (its session's own settings, read back);
        # Zenoh's default (1 s doubling to 4 s) would try next about 1.5 s after the peer came up.  The bound
        # separates the two schedules with room for a loaded machine's handshake, not an idle machine's time.
        retry = json.loads(session_config(None, [f"127.0.0.1:{base}"]).get_json("connect/retry"))
        assert retry["period_max_ms"] == RETRY_MAX_MS == 250
        assert waited < 1.25, waited
    finally:
        for t in (a, b):
            if t is not None:
                t.close()


def test_a_stopping_member_stops_waiting_for_a_neighbour():
    from dmpc.transports.zenoh import TransportInterrupted

    t = ZenohTransport(0, [1], [0], N=2, endpoints={0: f"127.0.0.1:{free_port_block(1)}"}, timeout=30.0)
    try:
        threading.Timer(0.2, t.interrupt).start()  # what SIGTERM / SIGINT do in a member process
        t0 = time.monotonic()
        with pytest.raises(TransportInterrupted, match="step 3"):
            t.collect(0, [1], 3)  # agent 1 never publishes: without the interrupt, a 30 s wait
        assert time.monotonic() - t0 < t.timeout  # the interrupt ended the wait, not its 30 s timeout
        t.say(done=True)  # the session still works for the stop handshake
    finally:
        t.close()


def test_an_agent_that_finished_but_is_missing_from_the_record_is_reported():
    from types import SimpleNamespace

    from dmpc.runtime.launch import _check_recorded

    res = SimpleNamespace(extras={"completed": np.array([50, 0, 50])}, status=np.zeros((50, 3)), meta={})
    _check_recorded(res, [True, False, True])  # agent 1 did not finish on its own (killed, or stopped)
    assert "unrecorded_agents" not in res.meta.get("runtime", {})
    with pytest.warns(RuntimeWarning, match=r"agents \[1\] ran to the end.*only \{1: 0\} of their 50 steps"):
        _check_recorded(res, [True, True, True])
    assert res.meta["runtime"]["unrecorded_agents"] == [1]


# ----------------------------------------------------------------------------- security, a whole fleet
class _Attacker:
    """A Zenoh session that reads what it can and publishes forged messages until stopped."""

    def __init__(self, cfg: zenoh.Config, payloads, genuine=lambda payload: False):
        self.genuine = genuine
        self.session = zenoh.open(cfg)
        self.heard: list[str] = []
        self.captured: list[bytes] = []
        self.payloads = payloads
        self.sent = 0
        self.run = None  # the run's identity, read off the first envelope it hears (an insider reads everything)
        self.max_peers = 0  # the most members it was linked to at once
        self._stop = threading.Event()
        self._sub = self.session.declare_subscriber("fleet/**", self._on)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on(self, sample) -> None:
        key = str(sample.key_expr)
        if self.run is None:
            try:
                self.run = Envelope.from_bytes(sample.payload.to_bytes()).run or None
            except ValueError:
                pass
        if key.startswith(("fleet/2/", "fleet/3/", "fleet/recorder/")) or key.endswith("/record"):
            self.heard.append(key)  # keys this attacker never publishes on itself
        if key == "fleet/1/state" and not self.captured and self.genuine(sample.payload.to_bytes()):
            self.captured.append(sample.payload.to_bytes())  # one of agent 1's real messages, to replay

    def _run(self) -> None:
        while not self._stop.is_set():
            self.max_peers = max(self.max_peers, len(self.session.info.peers_zid()))
            for key, payload in self.payloads(self):
                self.session.put(key, payload)
                self.sent += 1
            self._stop.wait(0.02)

    def close(self) -> int:
        self._stop.set()
        self._thread.join(5.0)
        peers = len(self.session.info.peers_zid())
        self._sub.undeclare()
        self.session.close()
        return peers


@fleet
def test_outsiders_cannot_read_or_steer_and_an_insider_cannot_speak_for_another(tmp_path):
    path = _si_fleet(tmp_path, "secure", steps=100)
    _cli("fleet", "keys", str(path))
    fl = load_fleet(path)
    assert fl.secured
    endpoints = list(fl.endpoints.values())
    spoof = StateMessage.from_arrays(0, 1, np.array([1e6]))
    body = spoof.to_dict()

    def outsider_payloads(_):
        seal = PlainAuthenticator().seal
        return [("fleet/0/state", seal("0", "fleet/0/state", spoof.to_bytes())), ("fleet/0/state", spoof.to_bytes())]

    # 1. No credentials at all: plain TCP to every endpoint.
    plain = _Attacker(session_config(None, endpoints), outsider_payloads)
    # 2. TLS with certificates of another CA (a fleet of its own).
    create_keys(tmp_path / "foreign", fl.hosts())
    foreign = Credentials(tmp_path / "foreign", "1")
    foreign_auth = foreign.authenticator()
    tls = _Attacker(session_config(None, endpoints, tls=foreign.tls_config()),
                    lambda _: [("fleet/1/state", foreign_auth.seal("1", "fleet/1/state", spoof.to_bytes()))])  # fmt: skip
    # 3. An insider: agent 1's own credentials, trying everything.
    insider = Credentials(fl.keys, "1")
    sign = insider.authenticator()
    k1 = "fleet/1/state"

    def insider_payloads(att):
        if att.run is None:
            return []  # it learns the run's identity from the first message it hears
        run = att.run
        own = json.dumps({**body, "agent": 1}).encode()
        bad = [
            ("fleet/0/state", sign.seal("0", "fleet/0/state", spoof.to_bytes(), run)),  # as agent 0: access control
            (k1, sign.seal("1", k1, spoof.to_bytes(), run)),  # payload says agent 0: sender_mismatch
            (k1, sign.seal("1", k1, own, "an-earlier-run")),  # signed, but of another run: other_run
            (k1, sign.seal("1", k1, json.dumps({**body, "agent": 1, "state": [1.0, 2.0]}).encode(), run)),  # length
            (k1, sign.seal("1", k1, json.dumps({**body, "agent": 1, "state": [float("nan")]}).encode(), run)),  # nan
            (k1, sign.seal("1", k1, json.dumps({**body, "agent": 1, "step": 10**12}).encode(), run)),  # step_window
            (k1, Envelope(ENVELOPE_VERSION + 1, "1", k1, spoof.to_bytes(), run=run).to_bytes()),  # unknown_version
            (k1, PlainAuthenticator().seal("1", k1, spoof.to_bytes(), run)),  # unauthenticated
            (k1, b"garbage"),  # undecodable
        ]
        return bad + [(k1, p) for p in att.captured]  # replayed

    def genuine(payload: bytes) -> bool:
        try:
            env = Envelope.from_bytes(payload)
            msg = StateMessage.from_bytes(env.body)
        except ValueError:
            return False
        real = len(msg.state) == 1 and math.isfinite(msg.state[0]) and msg.state[0] != spoof.state[0]
        return sign.verify(env) and msg.agent == 1 and real and 0 <= msg.step <= 100

    inside = _Attacker(session_config(None, endpoints, tls=insider.tls_config()), insider_payloads, genuine)
    try:
        out = tmp_path / "run"
        _cli("fleet", "up", str(path), "--out", str(out))
    finally:
        peers = {"plain": plain.close(), "tls": tls.close(), "insider": inside.close()}
    res = dmpc.load(out / "record")
    # The outsiders never got a link, so they read nothing, and the run is the clean run exactly.
    assert peers["plain"] == 0 and peers["tls"] == 0 and plain.heard == [] and tls.heard == []
    # How many each attacker sent depends on how long the run took; that they sent is what matters here.
    assert plain.sent > 0 and tls.sent > 0 and inside.sent > 0 and inside.captured
    assert np.array_equal(res.x, fl.simulate().x) and np.array_equal(res.u, fl.simulate().u)
    refused = res.meta["runtime"]["refused"]
    # Agents 0, 2 and 3 hear agent 1: every forged message on fleet/1/state was refused and counted, per reason.
    for agent in ("0", "2", "3"):
        for reason in ("sender_mismatch", "other_run", "wrong_length", "nonfinite", "step_window", "unknown_version",
                       "unauthenticated", "undecodable", "replayed"):  # fmt: skip
            assert refused[agent].get(reason, 0) > 0, (agent, reason, refused[agent])
    # Agent 1 hears agents 0 and 2 only: the insider's messages as agent 0 never reached it (access control),
    # so it refused nothing at all; nor did anything the outsiders sent reach anyone.
    assert refused["1"] == {}
    per_step = res.extras["refused"]
    assert per_step.shape == (100, 4, len(REFUSALS)) and np.nansum(per_step[:, 1]) == 0
    assert sum(res.meta["recorder"]["refused"].values()) > 0  # the recorder checks everything too
    print("\nrefusals per agent:", json.dumps(refused), "\nrecorder:", res.meta["recorder"]["refused"],
          "\nsent: plain", plain.sent, "tls", tls.sent, "insider", inside.sent)  # fmt: skip


@fleet
def test_an_outsider_with_a_fleet_certificate_but_not_the_message_key_is_refused_and_counted(tmp_path):
    # The outsider holds agent 1's TLS certificate and key (copied off a robot, say), so it gets a link to every
    # member and access control lets it publish on fleet/1/**; it does not hold the fleet's HMAC key.
    path = _si_fleet(tmp_path, "hmac", steps=60)
    path.write_text(path.read_text().replace("step_window = 100", 'step_window = 100\nauth = "hmac"'))
    _cli("fleet", "keys", str(path))
    fl = load_fleet(path)
    assert fl.secured and fl.auth == "hmac"
    from dmpc.runtime.security import HmacAuthenticator

    forge = HmacAuthenticator(os.urandom(32))  # a key of its own: the envelope is well formed, the tag is wrong
    k1 = "fleet/1/state"

    def forged(att):
        if att.run is None:
            return []  # it reads the run's identity off the traffic first (its certificate lets it subscribe)
        step = att.sent % 60  # plausible steps, inside every step window
        msg = StateMessage.from_arrays(1, step, np.array([1e6]))
        return [(k1, forge.seal("1", k1, msg.to_bytes(), att.run)),
                ("fleet/0/state", forge.seal("0", "fleet/0/state", StateMessage.from_arrays(0, step, np.array([1e6]))
                                             .to_bytes(), att.run))]  # fmt: skip

    outsider = _Attacker(session_config(None, list(fl.endpoints.values()),
                                        tls=Credentials(fl.keys, "1").tls_config()), forged)  # fmt: skip
    try:
        out = tmp_path / "run"
        _cli("fleet", "up", str(path), "--out", str(out))
    finally:
        outsider.close()
    res = dmpc.load(out / "record")
    assert outsider.max_peers >= 4 and outsider.sent > 0  # it reached the members and sent (how much: the run's length)
    ref = fl.simulate()
    assert np.array_equal(res.x, ref.x) and np.array_equal(res.u, ref.u)  # the clean run, bit for bit
    refused = res.meta["runtime"]["refused"]
    # Agents 0, 2 and 3 hear agent 1: every forgery on fleet/1/state was refused as unauthenticated, and only that
    # (how many each one heard depends on how long the run took, so only that each heard some is asserted).
    for agent in ("0", "2", "3"):
        assert set(refused[agent]) == {"unauthenticated"} and refused[agent]["unauthenticated"] > 0, refused
    assert refused["1"] == {}  # agent 1 hears 0 and 2: the forgeries "as agent 0" never passed access control
    per_step = res.extras["refused"]
    col = REFUSALS.index("unauthenticated")
    assert np.nansum(per_step[:, [0, 2, 3], col]) > 0 and np.nansum(per_step) == np.nansum(per_step[..., col])
    assert set(res.meta["recorder"]["refused"]) == {"unauthenticated"}  # the recorder refused them too
    print("\nrefused per agent:", json.dumps(refused), "recorder:", res.meta["recorder"]["refused"],
          "sent:", outsider.sent)  # fmt: skip


@fleet
def test_fleet_up_merges_an_agents_own_record_when_the_recorder_missed_it(tmp_path, monkeypatch):
    # The recorder drops everything agent 1 sends after the start handshake, and agent 2's steps 5..14 (the
    # intermittent defect, made deterministic); the launcher fills both from the agents' own record files.
    from dmpc.runtime.recorder import DROP_ENV

    monkeypatch.setenv(DROP_ENV, "1,2:5:15")
    path = _si_fleet(tmp_path, "merge", steps=30)
    out = tmp_path / "run"
    proc = _cli("fleet", "up", str(path), "--out", str(out))
    assert "RuntimeWarning" not in proc.stderr, proc.stderr  # nothing is missing after the merge
    assert "completed [30, 30, 30, 30]" in proc.stdout and "merged from the agents' own record files" in proc.stdout
    # The recorder really heard nothing of agent 1 and missed agent 2's steps 5..14 ...
    journal = [json.loads(line) for line in (out / "journal.jsonl").read_text().splitlines()]
    steps_of = {i: sorted(json.loads(e["record"]).get("k", -1) for e in journal if e.get("from") == i
                          and json.loads(e["record"])["kind"] == "step") for i in range(4)}  # fmt: skip
    assert steps_of[1] == [] and not any(e["state"]["agent"] == 1 for e in journal if "state" in e)
    assert steps_of[2] == [k for k in range(30) if not 5 <= k < 15]
    # ... and the result is the whole run all the same: the simulation's, bit for bit.
    res = dmpc.load(out / "record")
    ref = load_fleet(path).simulate()
    assert np.array_equal(res.x, ref.x) and np.array_equal(res.u, ref.u) and np.array_equal(res.status, ref.status)
    ages = res.extras["age_steps"]
    assert np.all(ages[~np.isnan(ages)] == 0) and res.age_histogram() == {0: 90}  # their statistics too
    runtime = res.meta["runtime"]
    # (Under heavy load the recorder may also miss another agent for real: that one is merged too.)
    merged, ranges = runtime["merged_from_agent_files"], runtime["merged_steps"]
    assert merged["1"] == 30 and merged["2"] == 10 and ranges["1"] == [[0, 30]] and ranges["2"] == [[5, 15]]
    assert res.extras["completed"].tolist() == [30] * 4 and runtime["stopped"] == {}
    assert res.meta["recorder"]["unrecorded"] == {} and "unrecorded_agents" not in runtime
    assert len(set(runtime["pids"])) == 4 and None not in runtime["t_ready"]  # agent 1's, from its own file


def _mcap_steps(path: Path) -> tuple[dict[str, dict[int, list[float]]], dict[str, list[int]]]:
    """Return ``({agent: {k: x}}, gaps)``: the step records of an MCAP file and its ``gaps`` metadata record."""
    from mcap.reader import make_reader

    steps: dict[str, dict[int, list[float]]] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for _, channel, message in reader.iter_messages():
            if channel.topic.endswith("/record"):
                rec = json.loads(message.data)
                if rec["kind"] == "step":
                    agent = channel.topic.split("/")[1]
                    assert rec["k"] not in steps.setdefault(agent, {}), "a step recorded twice"
                    steps[agent][rec["k"]] = rec["x"]
        fh.seek(0)
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    return steps, {agent: json.loads(v) for agent, v in meta["gaps"].items()}


# ----------------------------------------------------------------------------- faults
def _kill_agent(fleet_file: Path, member: str) -> int:
    pids = [p for p in procs_with(str(fleet_file)) if f"--id {member} " in
            Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ").decode() + " "]  # fmt: skip
    assert len(pids) == 1, pids
    os.kill(pids[0], signal.SIGKILL)
    return pids[0]


@fleet
def test_fleet_up_survives_an_external_sigkill_of_one_agent(tmp_path):
    path = _si_fleet(tmp_path, "kill", steps=100, mode="free", rate=20.0)
    out = tmp_path / "run"
    launcher = _popen("fleet", "up", str(path), "--out", str(out), "--no-progress")
    try:
        _wait_progress(out, 30)
        _kill_agent(path, "2")
        stdout, _ = launcher.communicate(timeout=120)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 0, stdout
    res = dmpc.load(out / "record")
    completed = res.extras["completed"].tolist()
    saved = json.loads((out / "state" / "agent-2.json").read_text())["step"]
    assert completed[:2] == [100, 100] and completed[3] == 100
    assert 30 <= completed[2] < 100 and abs(completed[2] - saved) <= 1  # where it really stopped
    assert res.meta["runtime"]["stopped"] == {"2": completed[2]}
    c = completed[2]
    assert np.all(np.isfinite(res.x[: c + 1, 2])) and np.all(np.isnan(res.x[c + 1 :, 2]))
    assert np.all(res.status[c:, 2] == "lost") and np.all(res.status[:, [0, 1, 3]] != "lost")
    launch = json.loads((out / "launch.json").read_text())
    assert launch["exit_codes"]["agent-2"] == -9 and launch["exit_codes"]["agent-0"] == 0


@fleet
def test_ctrl_c_stops_fleet_up_cleanly_and_the_recorder_keeps_what_it_had(tmp_path):
    # Lockstep, the harder case: an agent may be waiting for a neighbour that has already stopped; it stops
    # waiting.  5000 steps: interrupted long before the end.  What is asserted is what a prompt stop means,
    # not an idle machine's wall time: every agent stopped on the signal itself (its own end record says so),
    # none waited out its timeout (120 s here, far beyond what a loaded machine adds to a stop), no member
    # failed, every process is gone when `fleet up` returns, and its exit code is 130.  A member may be
    # killed after its grace (6 s) on a starved machine: that is the launcher's bound doing its job.
    steps, timeout = 5000, 120.0
    path = _si_fleet(tmp_path, "interrupt", steps=steps, mode="lockstep")
    path.write_text(path.read_text().replace("timeout = 20.0", f"timeout = {timeout}"))
    out = tmp_path / "run"
    launcher = _popen("fleet", "up", str(path), "--out", str(out))  # no --progress: on a pipe, a line every 2 s
    try:
        _wait_progress(out, 20)
        launcher.send_signal(signal.SIGINT)  # what Ctrl-C on its terminal sends (the members run in their own sessions)
        t_sigint = time.monotonic()
        output, _ = launcher.communicate(timeout=4 * timeout)
        stop_seconds = time.monotonic() - t_sigint
        left = procs_with(str(path))  # at once: the launcher reaps its members before it exits
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    launch = json.loads((out / "launch.json").read_text())
    print(f"\nfleet up stopped {stop_seconds:.1f} s after SIGINT; its stop phases: {launch['stop']}")
    assert launcher.returncode == 130 and "interrupted" in output, output
    assert left == [], f"processes of the fleet outlived fleet up: {left}"
    assert re.search(rf"^interrupt: step \d+/{steps}  \[", output, re.MULTILINE), output  # progress lines, no "\r"
    assert "\r" not in output
    assert launch["interrupted"], launch
    killed = set(launch["stop"]["killed"])
    assert all(code == 0 or (name in killed and code == -signal.SIGKILL)
               for name, code in launch["exit_codes"].items()), launch  # fmt: skip
    # The agents stopped between two steps; the recorder saved every step they ran, and only those.
    res = dmpc.load(out / "record")
    latency = res.meta["runtime"]["stop_latency"]
    assert set(latency) == {"0", "1", "2", "3"} and max(latency.values()) < timeout, latency  # nobody waited it out
    assert res.meta["runtime"]["stop_reasons"] == {str(i): "signal" for i in range(4)}
    completed = res.extras["completed"]
    reached = int(completed.max())
    assert np.all(completed >= 20) and reached < steps and res.meta["runtime"]["planned_steps"] == steps
    assert res.x.shape == (reached + 1, 4, 1) and res.status.shape == (reached, 4)
    assert res.meta["runtime"]["stopped"] == {str(i): int(c) for i, c in enumerate(completed) if c < reached}
    for i, c in enumerate(completed):
        assert np.all(np.isfinite(res.x[: c + 1, i])) and np.all(res.status[:c, i] != "lost")
        assert np.all(np.isnan(res.x[c + 1 :, i])) and np.all(res.status[c:, i] == "lost")
    # The autouse fixture then checks that no member process and no endpoint port is left.


@fleet
def test_a_restarted_agent_rejoins_and_a_restarted_recorder_marks_its_gap(tmp_path):
    # 1200 steps, 60 s at 20 Hz: a restarted process takes 5 to 25 s to start on a loaded machine (its imports), and
    # a restarted recorder hears nothing for about one Zenoh lease (10 s) with access control on (docs/runtime.md).
    steps = 1200
    path = _si_fleet(tmp_path, "restart", steps=steps, mode="free", rate=20.0)
    path.write_text(path.read_text().replace("mcap = false", "mcap = true"))
    _cli("fleet", "keys", str(path))  # members started one by one use the fleet's credentials; none mints its own
    out, state = tmp_path / "run", tmp_path / "state"
    state.mkdir()
    procs = {"recorder": _popen("fleet", "record", str(path), "--out", str(out))}
    for i in range(4):
        procs[str(i)] = _popen("agent", str(path), "--id", str(i), "--checkpoint", str(state / f"agent-{i}.json"))
    try:
        _wait_progress(out, 30)
        _kill_agent(path, "3")
        saved = json.loads((state / "agent-3.json").read_text())
        killed_at = saved["step"]
        procs["3b"] = _popen("agent", str(path), "--id", "3", "--checkpoint", str(state / "agent-3.json"), "--resume")
        _wait_progress(out, killed_at + 25, timeout=240.0, agent="3")  # it rejoined and runs again
        procs["recorder"].send_signal(signal.SIGKILL)
        procs["recorder"].wait()
        time.sleep(1.0)
        procs["recorder2"] = _popen("fleet", "record", str(path), "--out", str(out))
        for name in ("0", "1", "2", "3b", "recorder2"):
            procs[name].wait(timeout=300)
            assert procs[name].returncode == 0, (name, procs[name].stdout.read())
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    res = dmpc.load(out / "record")
    runtime, recorder = res.meta["runtime"], res.meta["recorder"]
    assert res.extras["completed"].tolist() == [steps] * 4  # the survivors finished, and so did agent 3 after rejoining
    (rejoined,) = runtime["rejoined"]["3"]
    assert rejoined > killed_at
    alive = res.extras["alive"]
    stop = int(np.flatnonzero(~alive[:, 3])[0]) - 1  # its last state before the outage
    # The checkpoint is written just after the step record is published; a SIGKILL right then may take that
    # record along, still in the transmit queue (seen once in a loaded run: stop = killed_at - 1).
    assert killed_at - 1 <= stop <= killed_at + 1
    assert not alive[stop + 1 : rejoined, 3].any() and alive[rejoined, 3] and alive[-1, 3]
    np.testing.assert_array_equal(res.x[rejoined, 3], saved["x"])  # resumed from its saved state
    # The recorder's gap: marked, and nothing else lost.
    assert len(recorder["gaps"]) == 1 and recorder["restarts"] == 1
    missing = {int(a): ks for a, ks in recorder["unrecorded"].items()}
    assert set(missing) == {0, 1, 2, 3} and all(len(ks) > 5 for ks in missing.values())
    for i in range(4):
        unrec = res.status[:, i] == "unrecorded"
        assert np.flatnonzero(unrec).tolist() == missing[i]
        ran = ~unrec & (res.status[:, i] != "lost")
        assert (
            np.all(np.isfinite(res.u[ran, i])) and ran.sum() + unrec.sum() + (res.status[:, i] == "lost").sum() == steps
        )
    lost3 = np.flatnonzero(res.status[:, 3] == "lost")
    assert lost3.min() >= killed_at - 1 and lost3.max() < rejoined
    # The survivors kept consensus among themselves while agent 3 was away, and with it after it came back.
    spread = np.ptp(res.x[-1, :, 0])
    assert spread < 0.05 * np.ptp(res.x[0, :, 0])
    # run.mcap holds exactly the step records of the result (read with the mcap package's reader), and its
    # metadata record "gaps" lists, per member, the steps nobody recorded.
    steps_in, gaps = _mcap_steps(out / "run.mcap")
    for i in range(4):
        recorded = np.flatnonzero(~np.isin(res.status[:, i], ("unrecorded", "lost")))
        assert sorted(steps_in[str(i)]) == recorded.tolist()
        for k, x in steps_in[str(i)].items():
            assert x == res.x[k + 1, i].tolist()
        expected = np.flatnonzero(res.status[:, i] == "unrecorded")
        assert gaps.get(str(i), []) == expected.tolist() == missing[i]
