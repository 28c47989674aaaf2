"""Fault injection on whole fleets: every member kind killed, torn files, signals, a second run beside a first.

Each test runs real processes (``dmpc fleet up``, ``dmpc agent``, ``dmpc fleet record``) on loopback
addresses that stand in for robots, on a port free on all of them.  What is asserted is what the
guarantee means (no step recorded by anyone is lost; the result says what is missing; no member
waited out its timeout; every process is gone; the exit code), not an idle machine's wall time.
The file-level faults (a torn journal, a bad checkpoint) are checked on the functions first, then once
through the command.
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

import dmpc  # noqa: E402
from dmpc.runtime import CheckpointError, RecordBuilder, load_checkpoint, load_fleet  # noqa: E402
from dmpc.runtime.recorder import Journal  # noqa: E402
from dmpc.scheduler import build_team  # noqa: E402
from dmpc.transports.zenoh import session_config  # noqa: E402

from .fleet_support import (  # noqa: E402
    cli,
    finish,
    member_pid,
    nothing_left_behind,  # noqa: F401
    popen,
    procs_with,
    si_fleet,
    wait_progress,
)

pytestmark = pytest.mark.runtime
slow = pytest.mark.slow


def _mcap(path: Path) -> tuple[dict[str, set[int]], dict[str, list]]:
    """The steps of the step records per agent in an MCAP file, and its ``gaps`` metadata (mcap's own reader)."""
    from mcap.reader import make_reader

    steps: dict[str, set[int]] = {}
    with open(path, "rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages():
            rec = json.loads(message.data)
            if channel.topic.endswith("/record") and rec.get("kind") == "step":
                steps.setdefault(channel.topic.split("/")[1], set()).add(rec["k"])
        fh.seek(0)
        gaps = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}["gaps"]
    return steps, {k: json.loads(v) for k, v in gaps.items()}


# ----------------------------------------------------------------------------- SIGKILL of each member kind
@slow
def test_the_recorder_killed_and_not_restarted_loses_no_step(tmp_path):
    path = si_fleet(tmp_path, "norec", steps=60, mcap=True)
    out = tmp_path / "run"
    launcher = popen("fleet", "up", str(path), "--out", str(out), "--no-progress")
    try:
        wait_progress(out, 15)
        os.kill(member_pid(path, "fleet", "record"), signal.SIGKILL)
        output = finish(launcher)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert launcher.returncode == 0, output  # a result, not "recorder saved no result"
    assert "assembled from its journal" in output
    res = dmpc.load(out / "record")
    ref = load_fleet(path).simulate()
    assert np.array_equal(res.x, ref.x) and np.array_equal(res.u, ref.u)  # every step: from the journal and the files
    assert res.extras["completed"].tolist() == [60] * 4 and not np.any(res.status == "unrecorded")
    rec = res.meta["recorder"]
    assert rec["saved_by"] == "launcher" and "killed" in rec["stopped_by"] and len(rec["gaps"]) == 1
    merged = res.meta["runtime"]["merged_from_agent_files"]
    assert set(merged) == {"0", "1", "2", "3"} and all(0 < n < 60 for n in merged.values())  # the rest: journal
    assert json.loads((out / "launch.json").read_text())["exit_codes"]["recorder"] == -9
    steps, gaps = _mcap(out / "run.mcap")  # the MCAP file agrees with the record
    assert steps == {str(i): set(range(60)) for i in range(4)} and gaps == {}  # every step: no gap


@slow
def test_the_launcher_killed_stops_every_member_and_the_recorder_saves(tmp_path):
    path = si_fleet(tmp_path, "nolauncher", steps=5000)
    out = tmp_path / "run"
    launcher = popen("fleet", "up", str(path), "--out", str(out), "--no-progress")
    wait_progress(out, 20)
    launcher.kill()
    launcher.wait()
    deadline = time.monotonic() + 60.0
    while procs_with(str(path)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert procs_with(str(path)) == []  # no member runs on unsupervised
    res = dmpc.load(out / "record")
    completed = res.extras["completed"]
    assert res.meta["recorder"]["stopped_by"] == "launcher_gone" and np.all(completed >= 20)
    assert res.meta["runtime"]["stop_reasons"] == {str(i): "launcher_gone" for i in range(4)}
    assert res.meta["runtime"]["ends_missing"] == [] and res.meta["recorder"]["linger"]["gave_up_on"] == []
    assert all(s < 20.0 for s in res.meta["runtime"]["stop_latency"].values())  # none waited out its timeout
    head = min(int(completed.min()), 200)
    ref = load_fleet(path).simulate(head)
    np.testing.assert_array_equal(res.x[: head + 1], ref.x)  # what was recorded is the run's


def _running(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, exited and not yet reaped, does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _wait_gone(pid: int, timeout: float = 60.0) -> bool:
    """Wait (at most ``timeout``) until process ``pid`` has exited; return whether it has."""
    deadline = time.monotonic() + timeout
    while _running(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    return not _running(pid)


@slow
def test_the_launcher_killed_a_late_end_record_is_kept_and_a_missing_one_named(tmp_path):
    # Agent 3 sends its end record 1 s late (STOP_GRACE: as late as a stopping member waits for the recorder);
    # agent 2 holds its end far beyond any bound (as if it died before sending it), and is killed once the
    # recorder has saved.  The recorder, stopped by the launcher's death like every member, keeps listening
    # after its stop for finish_timeout + 1 s = 5 s at most: agent 3's reason is in the record, agent 2 is named.
    from dmpc.runtime.node import END_DELAY_ENV

    finish_timeout = 4.0
    path = si_fleet(tmp_path, "lateend", steps=5000, finish_timeout=finish_timeout)
    out = tmp_path / "run"
    launcher = popen("fleet", "up", str(path), "--out", str(out), "--no-progress",
                     env={**os.environ, END_DELAY_ENV: "3:1.0,2:3600"})  # fmt: skip
    try:
        wait_progress(out, 20)
        recorder, holder = member_pid(path, "fleet", "record"), member_pid(path, "agent", "--id", "2")
        launcher.kill()
        launcher.wait()
        assert _wait_gone(recorder)  # the recorder saved without agent 2's end record
        assert _running(holder)  # agent 2 still holds it: it never arrived
    finally:
        for pid in procs_with(str(path)):
            os.kill(pid, signal.SIGKILL)
    res = dmpc.load(out / "record")
    rec, runtime = res.meta["recorder"], res.meta["runtime"]
    assert rec["saved_by"] == "recorder" and rec["stopped_by"] == "launcher_gone"
    assert runtime["stop_reasons"] == {"0": "launcher_gone", "1": "launcher_gone", "3": "launcher_gone"}
    assert runtime["ends_missing"] == ["2"]  # said, not silently left out
    # It listened for agent 2's end until its bound, and left at the first look after it (a loaded machine's
    # scheduling delay aside).
    bound = rec["linger"]["bound"]
    assert bound == finish_timeout + 1.0 and rec["linger"]["gave_up_on"] == ["2"]
    assert bound <= rec["linger"]["seconds"] < bound + 3.0
    assert np.all(res.extras["completed"] >= 20)  # agent 2's steps are recorded: only its end is missing
    head = min(int(res.extras["completed"].min()), 200)
    np.testing.assert_array_equal(res.x[: head + 1], load_fleet(path).simulate(head).x)


@slow
@pytest.mark.parametrize("signals, finish_timeout", [(1, 1.0), (2, 30.0)], ids=["one SIGTERM", "a second one"])
def test_the_recorder_stopped_alone_saves_within_its_bound_naming_every_running_member(tmp_path, signals,
                                                                                        finish_timeout):  # fmt: skip
    # SIGTERM to the recorder only: the agents run on (none sends an end record), and the recorder does not
    # wait for them longer than its bound, finish_timeout + 1 s after the signal; a second SIGTERM (sent once
    # its progress file says it is stopping) ends the wait at once, long before a bound of 31 s.
    path = si_fleet(tmp_path, "recalone", steps=5000, finish_timeout=finish_timeout)
    out = tmp_path / "run"
    launcher = popen("fleet", "up", str(path), "--out", str(out), "--no-progress")
    try:
        wait_progress(out, 20)
        recorder = member_pid(path, "fleet", "record")
        os.kill(recorder, signal.SIGTERM)
        if signals == 2:
            deadline = time.monotonic() + 60.0
            while json.loads((out / "progress.json").read_text()).get("stopping") != "signal":
                assert time.monotonic() < deadline, "the recorder never said it was stopping"
                time.sleep(0.05)
            os.kill(recorder, signal.SIGTERM)
        assert _wait_gone(recorder)
        assert all(member_pid(path, "agent", "--id", str(i)) for i in range(4))  # the agents still run
    finally:
        launcher.send_signal(signal.SIGINT)
        finish(launcher)
    res = dmpc.load(out / "record")
    rec, runtime = res.meta["recorder"], res.meta["runtime"]
    assert rec["stopped_by"] == "signal" and rec["saved_by"] == "recorder"
    assert runtime["ends_missing"] == ["0", "1", "2", "3"] and runtime["stop_reasons"] == {}
    bound = rec["linger"]["bound"]
    assert bound == finish_timeout + 1.0 and rec["linger"]["gave_up_on"] == ["0", "1", "2", "3"]
    if signals == 1:  # it listened until its bound (the agents were heard all along), and no longer
        assert bound <= rec["linger"]["seconds"] < bound + 3.0
    else:
        assert rec["linger"]["seconds"] < bound


@slow
def test_the_leader_killed_leaves_the_followers_running_to_the_end(tmp_path):
    path = si_fleet(tmp_path, "noleader", steps=120, mode="free", rate=20.0, leader=True)
    out = tmp_path / "run"
    launcher = popen("fleet", "up", str(path), "--out", str(out), "--no-progress")
    try:
        wait_progress(out, 20)
        os.kill(member_pid(path, "--id", "leader"), signal.SIGKILL)
        output = finish(launcher)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert launcher.returncode == 0, output
    res = dmpc.load(out / "record")
    assert res.extras["completed"].tolist() == [120] * 4 and np.all(np.isfinite(res.x))
    assert json.loads((out / "launch.json").read_text())["exit_codes"]["leader"] == -9
    age = res.extras["leader_age"][:, 0]
    assert age[-1] > 20  # agent 0 kept the leader's last message and knew how old it was


@slow
@pytest.mark.parametrize("sig", [signal.SIGTERM], ids=["SIGTERM"])
def test_a_signal_ends_the_fleet_without_anyone_waiting_out_a_timeout(tmp_path, sig):
    # The lockstep timeout is 120 s, far beyond what a loaded machine adds to a stop: a member that waited it
    # out would show it in its stop latency.  No wall time of the whole launch is asserted.
    timeout = 120.0
    path = si_fleet(tmp_path, "term", steps=5000, timeout=timeout)
    out = tmp_path / "run"
    launcher = popen("fleet", "up", str(path), "--out", str(out), "--no-progress")
    wait_progress(out, 20)
    t0 = time.monotonic()
    launcher.send_signal(sig)
    output = finish(launcher, 4 * timeout)
    left = procs_with(str(path))  # at once: the launcher reaps its members before it exits
    print(f"\nfleet up ended {time.monotonic() - t0:.1f} s after {sig.name}")
    assert launcher.returncode == 130, output
    assert left == [], left
    launch = json.loads((out / "launch.json").read_text())
    assert launch["interrupted"], launch
    killed = set(launch["stop"]["killed"])  # a member outliving its grace on a starved machine is killed: no failure
    assert all(code == 0 or (name in killed and code == -signal.SIGKILL)
               for name, code in launch["exit_codes"].items()), launch  # fmt: skip
    res = dmpc.load(out / "record")
    assert res.meta["runtime"]["stop_reasons"] == {str(i): "signal" for i in range(4)}  # each stopped on the signal
    assert res.meta["runtime"]["ends_missing"] == []
    latency = res.meta["runtime"]["stop_latency"]
    assert set(latency) == {"0", "1", "2", "3"} and all(s < timeout for s in latency.values())  # none waited it out


@slow
def test_a_member_that_fails_at_start_ends_the_launch_naming_it(tmp_path):
    from dmpc.runtime.recorder import DROP_ENV

    path = si_fleet(tmp_path, "nostart")  # start_timeout = 90 s: what the others would otherwise wait out
    out = tmp_path / "run"
    t0 = time.monotonic()
    proc = cli("fleet", "up", str(path), "--out", str(out), "--no-progress", check=False, timeout=300,
               env={**os.environ, DROP_ENV: "not a rule"})  # the recorder refuses it and exits with 1  # fmt: skip
    elapsed = time.monotonic() - t0
    lines = [line for line in proc.stderr.splitlines() if line.strip() and "created the credentials" not in line]
    assert proc.returncode == 1 and len(lines) == 1, proc.stderr
    assert "did not start: recorder: " in lines[0] and DROP_ENV in lines[0]
    launch = json.loads((out / "launch.json").read_text())
    assert "recorder" in launch["start_failure"]
    # The agents did not wait out their start handshake: one that does exits with its own error (code 1, "timed
    # out"); each was stopped by the launcher (code 0), or killed after its grace on a starved machine.
    killed = set(launch["stop"]["killed"])
    assert all(code == 0 or (name in killed and code == -signal.SIGKILL)
               for name, code in launch["exit_codes"].items() if name != "recorder"), launch  # fmt: skip
    print(f"\nthe launch ended {elapsed:.1f} s after it began")


# ----------------------------------------------------------------------------- a second run beside a running one
@slow
def test_a_second_run_beside_a_running_one_fails_at_once_and_touches_nothing(tmp_path):
    path = si_fleet(tmp_path, "twice", steps=5000)
    first_out, second_out = tmp_path / "first", tmp_path / "second"
    first = popen("fleet", "up", str(path), "--out", str(first_out), "--no-progress")
    try:
        wait_progress(first_out, 10)
        journal_before = (first_out / "journal.jsonl").stat().st_size
        t0 = time.monotonic()
        again = cli("fleet", "up", str(path), "--out", str(second_out), "--no-progress", check=False)
        elapsed = time.monotonic() - t0
        lines = [line for line in again.stderr.splitlines() if line.strip()]
        assert again.returncode == 1 and 1 <= len(lines) <= 8, again.stderr
        assert "already in use" in again.stderr and "--port-base" in again.stderr
        endpoints = load_fleet(path).endpoints
        assert all(address in again.stderr for address in endpoints.values())  # every taken endpoint named
        assert not (second_out / "logs").exists()  # nothing started
        same = cli("fleet", "up", str(path), "--out", str(first_out), "--no-progress", check=False)
        assert same.returncode == 1 and "in use by another `dmpc fleet up`" in same.stderr
        agent = cli("agent", str(path), "--id", "2", check=False)
        assert agent.returncode == 1 and len(agent.stderr.strip().splitlines()) == 1, agent.stderr  # one line
        assert endpoints["2"] in agent.stderr and "already in use" in agent.stderr and "--endpoint" in agent.stderr
        # Moved out of the way, a second run runs beside the first, with its own run identity.
        moved = cli("fleet", "up", str(path), "--out", str(second_out), "--port-base", "auto", "--steps", "30",
                    "--no-progress")  # fmt: skip
        assert "completed [30, 30, 30, 30]" in moved.stdout
        assert (first_out / "journal.jsonl").stat().st_size > journal_before and first.poll() is None
        print(f"\nthe second run was refused after {elapsed:.1f} s")
    finally:
        first.send_signal(signal.SIGINT)
        finish(first)
    one, two = dmpc.load(first_out / "record"), dmpc.load(second_out / "record")
    assert one.meta["runtime"]["run"] != two.meta["runtime"]["run"]
    head = min(int(one.extras["completed"].min()), 200)
    ref = load_fleet(path).simulate(head)
    np.testing.assert_array_equal(one.x[: head + 1], ref.x)  # the first run's record is its own run's
    np.testing.assert_array_equal(two.x, load_fleet(path).simulate(30).x)
    header = json.loads((first_out / "journal.jsonl").read_text().splitlines()[0])
    assert header["run"] == one.meta["runtime"]["run"]
    assert one.meta["recorder"]["refused"].get("other_run", 0) == 0 and two.meta["recorder"]["refused"] == {}


# ----------------------------------------------------------------------------- torn and bad files
def _team():
    mpc = dmpc.CondensedMPC(dmpc.models.single_integrator(T=0.1), Hp=4, Hu=2)
    return build_team(mpc, dmpc.graphs.complete(2), [[1.0], [2.0]])


def _record_line(i: int, k: int, t: float) -> str:
    rec = {
        "kind": "step",
        "k": k,
        "g": 0,
        "x": [float(k)],
        "y": [float(k)],
        "u": [0.0],
        "du": [0.0],
        "status": "solved",
        "solve_time": 0.0,
        "iterations": 1,
        "fallback": False,
        "extras": {},
        "alive": True,
    }
    return json.dumps({"t": t, "from": i, "record": json.dumps(rec)})  # fmt: skip


def _start_line(k: int, t: float) -> str:
    return json.dumps({"kind": "start", "k": k, "x": [1.0], "y": [1.0], "resumed": k > 0, "pid": 1, "t_open": t,
                       "t_ready": t, "t0": t})  # fmt: skip


def _end_line(completed: int, t: float, reason: str | None = None) -> str:
    return json.dumps({"kind": "end", "completed": completed, "t_end": t, "stopped": reason is not None,
                       "stop_reason": reason, "stop_latency": None if reason is None else 0.1, "received": 0,
                       "refused": {}})  # fmt: skip


def test_the_record_names_the_agents_whose_end_record_it_lacks():
    builder = RecordBuilder(_team(), 10)
    assert builder.add(0, _start_line(0, 1.0), 1.0) is None and builder.add(1, _start_line(0, 1.0), 1.0) is None
    runtime = builder.runtime()
    assert runtime["ends_missing"] == ["0", "1"] and runtime["stop_reasons"] == {}  # neither has ended yet
    assert builder.add(0, _end_line(4, 2.0, "launcher_gone"), 2.0) is None
    runtime = builder.runtime()
    assert runtime["ends_missing"] == ["1"] and runtime["stop_reasons"] == {"0": "launcher_gone"}
    assert runtime["stop_latency"] == {"0": 0.1}
    assert builder.add(0, _start_line(4, 3.0), 3.0) is None  # agent 0 restarted: its earlier end is not its last
    assert builder.runtime()["ends_missing"] == ["0", "1"]
    assert builder.add(1, _end_line(10, 4.0), 4.0) is None and builder.add(0, _end_line(10, 5.0), 5.0) is None
    runtime = builder.runtime()
    assert runtime["ends_missing"] == [] and runtime["stop_reasons"] == {}  # both ran to the end


def test_a_stop_as_the_fleet_ends_still_says_what_was_waited_for():
    """The race of a stop request that comes as the recorder's loop ends for another reason (every member ended).

    The loop wrote no linger then; the record must still say it waited 0 s and whose end never came.
    """
    from dmpc.runtime.recorder import linger_record

    builder = RecordBuilder(_team(), 10)
    assert builder.add(0, _start_line(0, 1.0), 1.0) is None and builder.add(1, _start_line(0, 1.0), 1.0) is None
    assert builder.add(0, _end_line(10, 2.0), 2.0) is None
    assert linger_record(True, None, builder, 3.5) == {"bound": 3.5, "seconds": 0.0, "gave_up_on": ["1"]}
    assert builder.add(1, _end_line(10, 2.5), 2.5) is None
    assert linger_record(True, None, builder, 3.5) == {"bound": 3.5, "seconds": 0.0, "gave_up_on": []}


def test_a_member_that_never_started_is_not_waited_for_and_the_loops_linger_is_kept():
    from dmpc.runtime.recorder import linger_record

    builder = RecordBuilder(_team(), 10)
    assert linger_record(True, None, builder, 2.0) == {"bound": 2.0, "seconds": 0.0, "gave_up_on": []}
    row = json.loads(_record_line(1, 0, 1.0))["record"]
    assert builder.add(1, row, 1.0) is None  # a row without a start record: that member ran
    assert linger_record(True, None, builder, 2.0)["gave_up_on"] == ["1"]
    waited = {"bound": 2.0, "seconds": 1.25, "gave_up_on": ["1"]}
    assert linger_record(True, waited, builder, 2.0) is waited  # what the loop wrote on the stop request
    assert linger_record(False, None, builder, 2.0) is None  # never stopped: no linger claimed


@pytest.mark.parametrize("text", ["3", "3:", "x:1", "3:-1", "3:nan", "3:inf", "3:1:2"])
def test_a_bad_end_delay_rule_is_refused_naming_the_variable(text):
    from dmpc.runtime.node import END_DELAY_ENV, _end_delay

    with pytest.raises(dmpc.ParameterError, match=f"{END_DELAY_ENV} must be a comma-separated list of AGENT:SECONDS"):
        _end_delay(text, 3)


def test_an_end_delay_rule_applies_to_its_agent_only():
    from dmpc.runtime.node import _end_delay

    assert _end_delay("3:1.5, 2:600", 3) == 1.5 and _end_delay("3:1.5,2:600", 2) == 600.0
    assert _end_delay("3:1.5", 0) == 0.0 and _end_delay(None, 0) == 0.0 and _end_delay("", 1) == 0.0


@pytest.mark.parametrize("reason, latency", [("signal", 0.25), ("", math.nan)], ids=["stopped", "ran to the end"])
def test_an_agent_file_keeps_its_stop_reason_for_a_merge(tmp_path, reason, latency):
    from dmpc.runtime.recorder import agent_file_records

    path = tmp_path / "agent-0.npz"
    np.savez(path, x=np.zeros((3, 1, 1)), y=np.zeros((3, 1, 1)), u=np.zeros((2, 1, 1)), du=np.zeros((2, 1, 1)),
             status=np.array([["solved"], ["solved"]]), solve_time=np.zeros((2, 1)), iterations=np.ones((2, 1), int),
             fallback=np.zeros((2, 1), bool), graph_index=np.zeros(2, int), first_step=np.array(0),
             completed=np.array(2), t_open=np.array(1.0), t_ready=np.array(1.0), t0=np.array(1.0),
             t_end=np.array(2.0), messages_received=np.array(4), pid=np.array(7), stop_reason=np.array(reason),
             stop_latency=np.array(latency))  # fmt: skip
    _, rows, end = agent_file_records(path)
    assert len(rows) == 2 and end["completed"] == 2
    builder = RecordBuilder(_team(), 10)
    assert builder.add(0, json.dumps(end), 2.0) is None  # what a merge adds: a valid end record
    if reason:
        assert end["stop_reason"] == "signal" and end["stop_latency"] == 0.25
        assert builder.runtime()["stop_reasons"] == {"0": "signal"}
    else:
        assert "stop_reason" not in end and builder.runtime()["stop_reasons"] == {}


def test_a_torn_last_journal_line_costs_only_itself(tmp_path):
    path = tmp_path / "journal.jsonl"
    lines = [json.dumps({"run": "r1", "t": 1.0})] + [_record_line(0, k, 2.0 + k) for k in range(3)]
    path.write_text("\n".join(lines) + "\n" + _record_line(0, 3, 9.0)[:40])  # killed in the middle of a line
    journal = Journal(path)
    journal.open()  # a restarted recorder appends its next entries
    journal.write(json.loads(_record_line(0, 4, 10.0)))
    journal.write(json.loads(_record_line(1, 0, 11.0)))
    journal.close()
    builder = RecordBuilder(_team(), 10)
    again = Journal(path)
    assert again.replay(builder) == 11.0 and again.run == "r1"
    assert sorted(builder.rows[0]) == [0, 1, 2, 4] and sorted(builder.rows[1]) == [0]  # the next entry kept
    assert again.torn == 1 and again.bad == 0


def test_a_journal_of_garbage_is_counted_never_a_crash(tmp_path):
    path = tmp_path / "journal.jsonl"
    garbage = [
        "[]",
        "3",
        '{"t": "x"}',
        '{"t": 1.0}',
        '{"t": 1.0, "from": "a", "record": "{}"}',
        '{"t": 1.0, "record": 5}',
        '{"t": 1.0, "state": {"agent": 0}}',
        '{"t": 1.0, "run": "../x"}',
        '{"t": NaN, "from": 0, "record": "{}"}',
        "\x00\x01",
        _record_line(0, 99, 1.0),
        _record_line(5, 0, 1.0),
    ]
    path.write_text("\n".join([*garbage, _record_line(0, 0, 2.0)]) + "\n")
    builder = RecordBuilder(_team(), 10)
    journal = Journal(path)
    assert journal.replay(builder) == 2.0
    assert sorted(builder.rows[0]) == [0] and journal.torn + journal.bad == len(garbage)


def _checkpoint(path: Path, **fields) -> Path:
    doc = {"version": 1, "agent": 1, "run": "r1", "step": 5, "x": [1.0], "u_prev": [0.0], "t0": 100.0,
           "period": 0.05, "time": 101.0}  # fmt: skip
    doc.update(fields)
    path.write_text(json.dumps(doc, allow_nan=True))
    return path


BAD_CHECKPOINTS = [
    ("nan state", {"x": [math.nan]}, "not finite"),
    ("inf input", {"u_prev": [math.inf]}, "not finite"),
    ("wrong-size state", {"x": [1.0, 2.0]}, "x must be 1 numbers"),
    ("empty state", {"x": []}, "x must be 1 numbers"),
    ("state of strings", {"x": ["1"]}, "x must be 1 numbers"),
    ("state of booleans", {"x": [True]}, "x must be 1 numbers"),
    ("nested state", {"x": [[1.0]]}, "x must be 1 numbers"),
    ("missing state", {"x": None}, "x must be"),
    ("step beyond the run", {"step": 10**6}, "step must be an integer in 0..100"),
    ("negative step", {"step": -1}, "step must be"),
    ("fractional step", {"step": 2.5}, "step must be"),
    ("boolean step", {"step": True}, "step must be"),
    ("another agent's", {"agent": 0}, "agent 0's, not agent 1's"),
    ("a future version", {"version": 2}, "version"),
    ("nan clock", {"t0": math.nan}, "t0 must be"),
    ("zero period", {"period": 0.0}, "period must be"),
    ("bad run", {"run": "../evil"}, "run must be"),
]


@pytest.mark.parametrize("fields, word", [c[1:] for c in BAD_CHECKPOINTS], ids=[c[0] for c in BAD_CHECKPOINTS])
def test_a_bad_checkpoint_is_one_error_naming_the_file(tmp_path, fields, word):
    path = _checkpoint(tmp_path / "agent-1.json", **fields)
    with pytest.raises(CheckpointError, match=word) as info:
        load_checkpoint(path, _team(), 1, 100)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("content", [b"", b"{", b'{"step": 3, "x": [1.0], "u_p', b"\xff\xfe\x00", b"[1, 2]", b"null"],
                         ids=["empty", "one brace", "torn", "binary", "array", "null"])  # fmt: skip
def test_a_torn_checkpoint_names_the_file(tmp_path, content):
    path = tmp_path / "agent-1.json"
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match=r"torn|not a checkpoint") as info:
        load_checkpoint(path, _team(), 1, 100)
    assert str(path) in str(info.value)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.json", _team(), 1, 100)
    ok = load_checkpoint(_checkpoint(tmp_path / "ok.json"), _team(), 1, 100)
    assert ok["step"] == 5 and ok["x"].tolist() == [1.0] and ok["run"] == "r1"


@slow
def test_resume_from_a_nan_checkpoint_publishes_nothing_and_exits_naming_the_file(tmp_path):
    path = si_fleet(tmp_path, "resume", insecure=True)
    fleet = load_fleet(path)
    bad = _checkpoint(tmp_path / "agent-2.json", agent=2, x=[math.nan])
    # A listener on agent 0's endpoint: the resuming agent 2 would dial it and publish there.
    heard: list[str] = []
    listener = zenoh.open(session_config(fleet.endpoints["0"], []))
    listener.declare_subscriber("fleet/**", lambda s: heard.append(str(s.key_expr)))
    try:
        proc = cli("agent", str(path), "--id", "2", "--checkpoint", str(bad), "--resume", check=False, timeout=120)
    finally:
        listener.close()
    lines = [line for line in proc.stderr.splitlines() if line.strip() and "INSECURE" not in line]
    assert proc.returncode == 1 and len(lines) == 1 and str(bad) in lines[0] and "not finite" in lines[0], proc.stderr
    assert heard == []  # nothing was published: it never opened its session


def test_a_checkpoint_or_journal_of_another_run_is_refused(tmp_path):
    from dmpc.runtime import MemberConfig, run_agent, run_recorder, team_spec
    from dmpc.runtime.recorder import lock_directory

    team = _team()
    common = {"team": team_spec(team), "steps": 100, "base_port": 1, "run": "this-run"}
    ckpt = _checkpoint(tmp_path / "agent-1.json", run="an-earlier-run")
    with pytest.raises(CheckpointError, match="belongs to run 'an-earlier-run', not to 'this-run'"):
        run_agent(MemberConfig(role="agent", member=1, checkpoint=str(ckpt), resume=True, **common))
    out = tmp_path / "rec"
    out.mkdir()
    (out / "journal.jsonl").write_text(json.dumps({"run": "an-earlier-run", "t": 1.0}) + "\n")
    with pytest.raises(dmpc.ParameterError, match="belongs to run 'an-earlier-run'"):
        run_recorder(MemberConfig(role="recorder", member=dmpc.runtime.RECORDER, out=str(out), **common))
    held = lock_directory(out, ".recorder.lock", "another recorder")  # one recorder at a time per directory
    with pytest.raises(dmpc.ParameterError, match=f"in use by another recorder \\(pid {os.getpid()}\\)"):
        lock_directory(out, ".recorder.lock", "another recorder")
    held.close()
    lock_directory(out, ".recorder.lock", "another recorder").close()  # released with its holder
