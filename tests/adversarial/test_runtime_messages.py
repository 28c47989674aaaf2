"""Forged, replayed and foreign messages, states and records, on secured and insecure sessions.

Real Zenoh sessions on loopback in this process: a receiver of one run takes no other run's messages
(``other_run``), a member started without a run adopts agent 0's, records are checked as states are
(authentic, of this run, of the right sizes, finite, new), and the envelope's run is covered by the
authenticator.  The last test runs a whole fleet with a forger that pre-publishes step records with
x = 999 (the issue's finding 3): the saved record is the genuine one, on a fleet with and without
credentials.
"""

from __future__ import annotations

import base64
import json
import math
import threading
import time

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

import dmpc  # noqa: E402
from dmpc.messages import ENVELOPE_VERSION, Envelope, StateMessage  # noqa: E402
from dmpc.runtime import RECORDER, RecordBuilder, ZenohTransport, create_keys, free_port_block, load_fleet  # noqa: E402
from dmpc.runtime.security import Credentials  # noqa: E402
from dmpc.scheduler import build_team  # noqa: E402
from dmpc.transports.zenoh import PlainAuthenticator, session_config  # noqa: E402

from .fleet_support import HOSTS, cli, concurrently, nothing_left_behind, si_fleet  # noqa: E402, F401

pytestmark = pytest.mark.runtime


def _wait(cond, timeout: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


@pytest.fixture
def closing():
    opened: list = []
    yield opened.append
    for t in opened:
        t.close()


# ----------------------------------------------------------------------------- one run, its own messages
def test_a_receiver_takes_no_other_runs_messages(closing):
    base = free_port_block(2)
    a = ZenohTransport(0, [1], [0, 1], base, 2, run="run-a", timeout=0.05)
    closing(a)
    b = ZenohTransport(1, [0], [0, 1], base, 2, run="run-b", timeout=0.05)
    closing(b)
    assert _wait(lambda: a.peers() == 1)
    out_a, out_b = concurrently("barrier", (a, b), 2.0)  # each hears the other's hellos, of another run: not heard
    assert isinstance(out_a, dmpc.runtime.TransportTimeout) and isinstance(out_b, dmpc.runtime.TransportTimeout)
    assert "agent 0" in str(out_a) and "another run ('run-b'" in str(out_a) and "ours 'run-a'" in str(out_a)
    assert "agent 1" in str(out_b) and "another run ('run-a'" in str(out_b)
    b.publish(StateMessage.from_arrays(1, 0, np.array([1.0])))
    assert _wait(lambda: a.refused["other_run"] >= 2)
    assert a.collect(0, [1], 0) == {} and a.foreign_runs["run-b"] >= 2


def test_a_member_without_a_run_adopts_agent_0s_and_then_refuses_others(closing):
    base = free_port_block(3)
    a = ZenohTransport(0, [1], [0, 1], base, 2, run=None)  # agent 0 draws a run of its own
    closing(a)
    assert a.run and dmpc.runtime.new_run_id() != a.run
    b = ZenohTransport(1, [0], [0, 1], base, 2, run=None)
    closing(b)
    assert b.run is None
    concurrently("barrier", (a, b))
    assert b.run == a.run  # adopted from agent 0's authentic hello
    b.publish(StateMessage.from_arrays(1, 0, np.array([2.0])))
    assert a.wait_for([1], 0, 10.0)
    raw = zenoh.open(session_config(None, [f"127.0.0.1:{base + 1}"]))
    try:
        assert _wait(lambda: len(raw.info.peers_zid()) == 1)
        forged = StateMessage.from_arrays(0, 1, np.array([999.0]))
        raw.put("fleet/0/state", PlainAuthenticator().seal("0", "fleet/0/state", forged.to_bytes(), "another-run"))
        assert _wait(lambda: b.refused["other_run"] >= 1)
        assert b.at_step(0, 1) is None
    finally:
        raw.close()


# ----------------------------------------------------------------------------- records, checked as states
def _recorder(base: int, run: str, team, builder: RecordBuilder, **kwargs) -> ZenohTransport:
    lock = threading.Lock()
    box: list = []

    def on_record(sender: int, body: bytes, recv_time: float) -> None:
        with lock:
            why = builder.add(sender, body.decode(), recv_time)
        if why is not None:
            box[0].count_refused(why)

    t = ZenohTransport(RECORDER, [], [0, 1, RECORDER], base, 2, run=run, on_record=on_record, subscribe_all=True,
                       **kwargs)  # fmt: skip
    box.append(t)
    return t


def _step(step: int, value: float, **fields) -> bytes:
    rec = {"kind": "step", "k": step, "g": 0, "x": [value], "y": [value], "u": [0.0], "du": [0.0], "status": "solved",
           "solve_time": 0.001, "iterations": 5, "fallback": False, "extras": {}, "alive": True}  # fmt: skip
    rec.update(fields)
    return json.dumps(rec).encode()


@pytest.mark.parametrize("secured", [False, True], ids=["insecure", "ed25519"])
def test_forged_and_replayed_records_never_reach_the_record(tmp_path, closing, secured):
    mpc = dmpc.CondensedMPC(dmpc.models.single_integrator(T=0.1), Hp=4, Hu=2)
    team = build_team(mpc, dmpc.graphs.complete(2), [[1.0], [2.0]])
    builder = RecordBuilder(team, 12)
    base = free_port_block(3)
    auth: dict = {}
    agent_auth = other_auth = PlainAuthenticator()
    if secured:
        create_keys(tmp_path / "k", {"0": "127.0.0.1", "1": "127.0.0.1", "recorder": "127.0.0.1"})
        auth = {"authenticator": Credentials(tmp_path / "k", "recorder").authenticator()}
        agent_auth = Credentials(tmp_path / "k", "1").authenticator()
        other_auth = Credentials(tmp_path / "k", "0").authenticator()  # another member's key
    rec = _recorder(base, "this-run", team, builder, **auth)
    closing(rec)
    raw = zenoh.open(session_config(None, [f"127.0.0.1:{base + 3}"]))  # the recorder's endpoint (base + N + 1)
    key = "fleet/1/record"

    def put(body: bytes, run: str = "this-run", sealer=None) -> None:
        raw.put(key, (sealer or agent_auth).seal("1", key, body, run))

    try:
        assert _wait(lambda: len(raw.info.peers_zid()) == 1)
        # Pre-published before the run (the finding 3): x = 999 for every step, without the run's
        # identity or with a guess, and an earlier run's genuine record, replayed.
        for k in range(12):
            put(_step(k, 999.0), "")
            put(_step(k, 999.0), "guessed-run")
        put(_step(0, 999.0), "an-earlier-run")
        if secured:  # of this run, but not signed by agent 1's key, untagged, or with the run edited after sealing
            for k in range(12):
                put(_step(k, 999.0), sealer=other_auth)
            raw.put(key, Envelope(ENVELOPE_VERSION, "1", key, _step(1, 999.0), run="this-run").to_bytes())
            sealed = Envelope.from_bytes(agent_auth.seal("1", key, _step(2, 999.0), "another-run"))
            raw.put(key, Envelope(sealed.version, "1", key, sealed.body, sealed.alg, sealed.tag,
                                  "this-run").to_bytes())  # fmt: skip
        for k in range(9):
            put(_step(k, 1.0 + k))  # the genuine records
        for body in (_step(0, 5.0), _step(3, math.nan), _step(4, 1.0, x=[1.0, 2.0]), _step(12, 1.0),
                     _step(-1, 1.0), _step(5, 1.0, status=5), _step(7, 1.0, k=True), b"not json",
                     b'{"kind": "boom"}', json.dumps({"kind": "start", "k": 0, "x": ["a"]}).encode()):  # fmt: skip
            put(body)
        put(_step(10, 1.0, extras={"age": [[1, 2], [3]]}))  # a ragged extra: kept, without a column of its own
        put(_step(11, 12.0))  # last: once it is in, everything before it was checked
        assert _wait(lambda: 11 in builder.rows[1]), dict(rec.refused)
    finally:
        raw.close()
    genuine = {k: [1.0 + k] for k in range(9)} | {10: [1.0], 11: [12.0]}
    assert {k: r["x"] for k, r in builder.rows[1].items()} == genuine
    refused = {r: c for r, c in rec.refused.items() if c}
    expected = {"other_run": 25, "replayed": 1, "nonfinite": 1, "wrong_length": 1, "step_window": 2, "undecodable": 5}
    assert refused == expected | ({"unauthenticated": 14} if secured else {}), refused
    res = builder.result(dmpc.scheduler.run_meta(team, steps=12))  # the result is assembled: nothing crashed
    np.testing.assert_array_equal(res.x[1:10, 1, 0], 1.0 + np.arange(9))
    assert res.status[9, 1] == "unrecorded" and "age" not in res.extras  # step 9 ran (10, 11 did) but is not held


def test_the_envelopes_run_is_covered_by_every_authenticator(tmp_path):
    create_keys(tmp_path / "k", {"0": "127.0.0.1", "recorder": "127.0.0.1"})
    for auth in ("ed25519", "hmac"):
        a = Credentials(tmp_path / "k", "0").authenticator(auth)
        env = Envelope.from_bytes(a.seal("0", "fleet/0/state", b"{}", "run-1"))
        assert env.run == "run-1" and a.verify(env)
        assert not a.verify(Envelope(env.version, env.sender, env.key, env.body, env.alg, env.tag, "run-2"))
    legacy = json.loads(Envelope(1, "0", "fleet/0/state", b"{}").to_bytes())
    legacy.pop("run")
    assert Envelope.from_bytes(json.dumps(legacy).encode()).run == ""  # read; refused as unknown_version by receivers


# ----------------------------------------------------------------------------- a whole fleet and a forger
slow = pytest.mark.slow


@slow
@pytest.mark.parametrize("insecure", [True, False], ids=["insecure fleet", "secured fleet"])
def test_prepublished_forged_records_do_not_end_up_in_the_record(tmp_path, insecure):
    path = si_fleet(tmp_path, "forge", steps=40, insecure=insecure)
    fleet = load_fleet(path)
    endpoints = list(fleet.endpoints.values())
    stop = threading.Event()
    sent = [0]
    heard: list[str] = []

    def forge() -> None:
        session = zenoh.open(session_config(None, endpoints))
        # What it reads of the fleet (its own puts on fleet/*/record come back to its own subscriber: not counted).
        session.declare_subscriber("fleet/**", lambda s: None if str(s.key_expr).endswith("/record") else
                                   heard.append(str(s.key_expr)))  # fmt: skip
        try:
            while not stop.is_set():
                for i in range(4):
                    key = f"fleet/{i}/record"
                    for k in range(40):  # before and during the run; an untagged envelope, as an insecure member's
                        body = base64.b64encode(_step(k, 999.0)).decode()
                        session.put(key, json.dumps({"v": ENVELOPE_VERSION, "sender": str(i), "key": key,
                                                     "alg": "none", "body": body, "tag": ""}))  # fmt: skip
                    sent[0] += 40
                stop.wait(0.05)
        finally:
            session.close()

    forger = threading.Thread(target=forge, daemon=True)
    forger.start()
    try:
        time.sleep(0.5)  # its records are out before the fleet starts: the old recorder took the first as genuine
        out = tmp_path / "run"
        proc = cli("fleet", "up", str(path), "--out", str(out), "--no-progress")
    finally:
        stop.set()
        forger.join(10.0)
    assert ("INSECURE" in proc.stderr) is insecure
    res = dmpc.load(out / "record")
    ref = fleet.simulate()
    assert sent[0] > 1000
    assert np.array_equal(res.x, ref.x) and np.nanmax(np.abs(res.x)) < 999.0  # the genuine record, bit for bit
    assert res.meta["runtime"]["security"]["insecure"] is insecure
    if insecure:
        assert res.meta["recorder"]["refused"].get("other_run", 0) > 100  # it heard the forgeries and refused them
        assert heard  # without credentials, an outsider reads the fleet (the documented limit)
    else:
        assert heard == [] and res.meta["recorder"]["refused"] == {}  # no link: it reached no one, read nothing
