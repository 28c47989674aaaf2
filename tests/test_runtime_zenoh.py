"""The decentralised runtime over real Zenoh sessions on loopback (SPEC section 8).

Every fleet runs one OS process per agent; ``run_fleet`` kills any process
left when it returns or raises, and each call is bounded by ``run_timeout``.
Every member runs the step of ``dmpc.simulate`` for its own agent, so a
synchronous fleet must equal the simulation exactly, for every controller kind.
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")

from adversarial.fleet_support import concurrently  # noqa: E402

import dmpc  # noqa: E402
from dmpc import graphs, models  # noqa: E402
from dmpc.errors import ParameterError  # noqa: E402
from dmpc.messages import StateMessage  # noqa: E402
from dmpc.runtime import (  # noqa: E402
    COMMUNICATION,
    FleetOptions,
    ZenohTransport,
    free_port_block,
    run_fleet,
    state_topic,
)

pytestmark = pytest.mark.runtime
# Tests that start fleets of processes (about 6 to 9 s each, most of it interpreter start-up).
fleet = pytest.mark.slow

X0 = [[50.0], [-35.0], [60.0], [-200.0]]
EXACT = 1e-9
FAST = {"start_timeout": 20.0, "run_timeout": 60.0}


@pytest.fixture(scope="module")
def setup():
    mpc = dmpc.CondensedMPC(models.single_integrator(T=0.1), Hp=6, Hu=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        topo = graphs.periodic(graphs.thesis_ch3_switching())
    return mpc, topo


# Three unicycles on a ring, avoiding each other (collision_graph "all"), in a formation behind a leader.
NMPC_X0 = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.5], [0.0, 1.0, -0.5]]
NMPC_KW = {"leader": [2.0, 1.0, 0.0], "pinning": [1.0, 0.0, 0.0], "offsets": [[0.0, 0.0], [0.5, 0.0], [0.0, 0.5]]}


@pytest.fixture(scope="module")
def nmpc_runs():
    pytest.importorskip("casadi")
    ctrl = dmpc.UnicycleNMPC(Hp=8, collision_radius=0.4)
    topo = graphs.ring(3)
    res = run_fleet(
        ctrl, topo, NMPC_X0, 15, dmpc.TeamOptions(**NMPC_KW), FleetOptions(mode="sync", timeout=5.0, **FAST)
    )
    ref = dmpc.simulate(ctrl, topo, NMPC_X0, 15, dmpc.TeamOptions(**NMPC_KW))
    return res, ref


# The free-running fault run: 60 steps of 50 ms, agent 1 stalls 0.3 s (6 periods) at step 10, agent 3 dies at 20.
# 50 ms leave room for a loaded machine (a step takes 1 to 5 ms); every timing claim of the test is checked
# against the lags the agents recorded, not against the wall clock of the test.
ASYNC = {"steps": 60, "period": 0.05, "stall_at": 10, "stall": 0.3, "crash": 20}


@pytest.fixture(scope="module")
def async_faulty(setup):
    mpc, topo = setup
    a = ASYNC
    faults = {3: {"crash_at": a["crash"]}, 1: {"stall_at": a["stall_at"], "stall_seconds": a["stall"]}}
    fleet = FleetOptions(mode="async", period=a["period"], faults=faults, finish_timeout=1.0, **FAST)
    return run_fleet(mpc, topo, X0, a["steps"], fleet=fleet)


def _children() -> set[int]:
    """Process ids whose parent is this process (Linux /proc; empty elsewhere)."""
    out = set()
    for entry in os.listdir("/proc") if os.path.isdir("/proc") else []:
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == os.getpid() and fields[0] != "Z":
                out.add(int(entry))
    return out


@pytest.fixture(autouse=True)
def no_process_left_behind():
    before = _children()
    yield
    assert _children() <= before, "a fleet member outlived its test"


@pytest.fixture(scope="module", autouse=True)
def no_process_left_behind_by_the_module_fixtures():
    before = _children()
    yield
    assert _children() <= before, "a fleet member outlived the module's fleets"


def _concurrently(method: str, transports: tuple[ZenohTransport, ...], timeout: float) -> list:
    """Run ``transport.<method>(timeout)`` on every transport at once; a call that raised fails the test."""
    out = concurrently(method, transports, timeout)
    for value in out:
        if isinstance(value, BaseException):
            raise value
    return out


def _last_step_heard(res, topo, j: int, steps) -> int:
    """Return the step of ``j``'s state its receivers used after it died; it must be the same at every use.

    A process killed right after publishing may take its last messages with it (still
    in Zenoh's transmit queue), so the last state heard is ``x_j(s)`` for some ``s <= crash``.
    """
    ages = res.extras["age_steps"]
    heard = {k - int(ages[k, i, j]) for k in steps for i in np.flatnonzero(topo.adjacency(k)[:, j] > 0) if i != j}
    assert len(heard) == 1, heard
    return heard.pop()


def _steps_heard_after_death(res, topo, j: int, steps) -> dict[int, list[int]]:
    """Return, per receiver, the step of ``j``'s state it used at each use after ``j`` died (free-running).

    Free-running, a receiver does not wait: under load, ``j``'s last message may reach one receiver a
    period or two after the others, so a receiver may use ``x_j(s - 1)`` once before ``x_j(s)``.
    """
    ages = res.extras["age_steps"]
    out: dict[int, list[int]] = {}
    for k in steps:
        for i in np.flatnonzero(topo.adjacency(k)[:, j] > 0):
            if i != j and not np.isnan(ages[k, i, j]):
                out.setdefault(int(i), []).append(k - int(ages[k, i, j]))
    return out


def _assert_same_run(res, ref) -> None:
    for name in ("x", "y", "u", "du"):
        np.testing.assert_allclose(getattr(res, name), getattr(ref, name), rtol=0, atol=EXACT, err_msg=name)
    for name in ("graph_index", "status", "iterations", "fallback"):
        np.testing.assert_array_equal(getattr(res, name), getattr(ref, name), err_msg=name)
    assert type(res) is type(ref) and res.kind == ref.kind
    for name, value in ref.extras.items():  # the controllers' own fields, offsets, leader output
        np.testing.assert_allclose(res.extras[name], value, rtol=0, atol=EXACT, err_msg=name)


# ----------------------------------------------------------------------------- transport
def test_transport_round_trip_between_two_sessions():
    base = free_port_block(2)
    a = b = None
    try:
        a = ZenohTransport(0, [1], [0, 1], base, 2)
        b = ZenohTransport(1, [0], [0, 1], base, 2, timeout=0.05)
        t_a, t_b = _concurrently("barrier", (a, b), 10.0)
        assert t_a == t_b  # the common time origin is the same on both sides
        assert a.peers() == 1 and b.peers() == 1
        sent = StateMessage.from_arrays(0, 7, np.array([1.5, -2.25]), np.array([[1.0, 2.0], [3.0, 4.0]]), 0.7,
                                        output=np.array([1.5]), kind="test", extras={"estimate": [0.5]})  # fmt: skip
        a.publish(sent)
        assert b.wait_for([0], 7, timeout=5.0)
        got = b.at_step(0, 7)
        assert got is not None and got.message == sent
        assert b.newest(0) is got and b.newest_upto(0, 10) is got and b.newest_upto(0, 6) is None
        assert 0.0 <= got.transit < 1.0
        # The Transport contract: collect the step's messages, then the statistics of that collect.
        assert b.collect(1, [0], 7) == {0: sent}
        st = b.stats(1)
        assert st["age_steps"][0] == 0 and np.isnan(st["age_steps"][1]) and np.isnan(st["leader_age"])
        assert 0.0 <= st["transit"][0] < 1.0 and st["age_seconds"][0] >= st["transit"][0]
        assert not st["timed_out"] and st["wait_time"] >= 0.0
        assert b.stats(1) == {}  # consumed: a step without a collect records nothing
        assert b.collect(1, [0, dmpc.LEADER], 9) == {0: sent}  # nothing for step 9: the newest <= 9, after timeout
        st = b.stats(1)
        assert st["timed_out"] and st["age_steps"][0] == 2 and st["leader_age"] == np.inf
        assert st["wait_time"] >= 0.05
        assert b.collect(1, [0], 6) == {}  # never a message from the future in sync mode
        assert b.stats(1)["age_steps"][0] == np.inf
        reply = StateMessage.from_arrays(1, 8, np.array([0.1, 0.2]), None, 0.8)
        b.publish(reply)
        assert a.wait_for([1], 8, timeout=5.0)
        assert a.newest(1).message == reply
        assert not a.wait_for([1], 9, timeout=0.05)  # nothing sent for step 9
        assert state_topic(3) == "fleet/3/state" and state_topic(dmpc.LEADER) == "fleet/leader/state"
        assert b.describe()["type"] == "ZenohTransport" and b.describe()["mode"] == "sync"
        assert _concurrently("finish", (a, b), 5.0) == [[], []]
    finally:
        for t in (a, b):
            if t is not None:
                t.close()


def test_transport_refuses_an_unknown_mode():
    with pytest.raises(ParameterError, match="mode"):
        ZenohTransport(0, [], [0], free_port_block(1), 1, mode="lockstep")


# ----------------------------------------------------------------------------- synchronous fleets == simulate
@fleet
def test_sync_fleet_of_processes_matches_simulate(setup):
    mpc, topo = setup
    res = run_fleet(mpc, topo, X0, 30, fleet=FleetOptions(mode="sync", timeout=5.0, **FAST))
    ref = dmpc.simulate(mpc, topo, X0, 30)
    assert type(res) is dmpc.SimulationResult and res.kind == "linear-mpc"
    pids = res.meta["runtime"]["pids"]
    assert len(set(pids)) == 4 and os.getpid() not in pids
    assert res.extras["completed"].tolist() == [30] * 4
    _assert_same_run(res, ref)
    assert res.meta["controller"] == ref.meta["controller"] and res.meta["topology"] == ref.meta["topology"]
    assert res.meta["transport"]["type"] == "ZenohTransport"
    ex = res.extras
    assert ex["age_steps"].shape == ex["transit"].shape == ex["age_seconds"].shape == (30, 4, 4)
    assert ex["step_time"].shape == ex["wait_time"].shape == ex["leader_age"].shape == (30, 4)
    assert ex["timed_out"].dtype == bool and not ex["timed_out"].any()
    used = ex["age_steps"][~np.isnan(ex["age_steps"])]
    assert used.size == sum(int((topo.adjacency(k) > 0).sum()) for k in range(30))  # one state per edge and step
    assert np.all(used == 0)  # synchronous: always the state of the same step
    assert res.age_histogram() == {0: used.size}
    stats = res.latency_summary()
    assert stats["step_median_ms"] > 0 and stats["transit_median_ms"] > 0


@fleet
@pytest.mark.nmpc
def test_sync_fleet_of_unicycle_nmpc_agents_matches_simulate(nmpc_runs):
    res, ref = nmpc_runs
    assert type(res).__name__ == "UnicycleResult" and res.kind == "unicycle-nmpc"
    assert res.extras["completed"].tolist() == [15] * 3
    _assert_same_run(res, ref)  # x, u, the IPOPT statuses and iterations, the references and slacks
    assert not res.extras["timed_out"].any()
    # Each agent collects from every other robot (it avoids them all), and from the leader when pinned.
    ages = res.extras["age_steps"]
    off = ~np.eye(3, dtype=bool)
    assert np.all(ages[:, off] == 0) and np.all(np.isnan(ages[:, ~off]))
    assert np.all(res.extras["leader_age"][:, 0] == 0) and np.all(np.isnan(res.extras["leader_age"][:, 1:]))
    assert res.meta["runtime"]["processes"] == 4


@fleet
@pytest.mark.nmpc
def test_sync_fleet_of_mixed_kinds_matches_simulate():
    # Two unicycles (n = 3, m = 2) and a planar single integrator (n = m = 2) agreeing on positions.
    nmpc = dmpc.UnicycleNMPC(Hp=8, collision_radius=0.3)
    planar = dmpc.CondensedMPC(models.single_integrator(0.1, dim=2), Hp=8, Hu=2, u_bounds=(-0.5, 0.5))
    ctrls, x0 = [nmpc, planar, nmpc], [[0.0, 0.0, 0.0], [1.0, 1.0], [1.0, 0.0, 1.0]]
    res = run_fleet(ctrls, graphs.ring(3), x0, 12, fleet=FleetOptions(timeout=5.0, **FAST))
    ref = dmpc.simulate(ctrls, graphs.ring(3), x0, 12)
    assert res.kind == "mixed" and res.x is None and res.u.shape == ref.u.shape == (12, 3, 2)
    for i in range(3):
        np.testing.assert_allclose(res.states(i), ref.states(i), rtol=0, atol=EXACT)
        np.testing.assert_allclose(res.inputs(i), ref.inputs(i), rtol=0, atol=EXACT)
    np.testing.assert_array_equal(res.status, ref.status)
    np.testing.assert_allclose(res.y, ref.y, rtol=0, atol=EXACT)
    # The unicycles avoid everyone, the planar agent only hears its ring neighbour.
    ages = res.extras["age_steps"]
    assert np.all(ages[:, [0, 2]][:, :, [1]] == 0) and np.isnan(ages[:, 1, 2]).all() and np.all(ages[:, 1, 0] == 0)


@fleet
def test_sync_fleet_with_formation_and_leader_process_matches_simulate(setup):
    mpc, topo = setup
    # A ramp leader y_0(t) = t: numpy.atleast_1d is an importable module-level function of t of shape (1,).
    kw = {"leader": np.atleast_1d, "pinning": [1.0, 0.0, 0.0, 1.0], "offsets": [[0.0], [2.0], [-2.0], [4.0]]}
    res = run_fleet(mpc, topo, X0, 20, dmpc.TeamOptions(**kw), FleetOptions(timeout=5.0, **FAST))
    ref = dmpc.simulate(mpc, topo, X0, 20, dmpc.TeamOptions(**kw))
    assert res.meta["runtime"]["processes"] == 5 and res.meta["runtime"]["leader_exit_code"] == 0
    assert res.meta["runtime"]["leader"] == {"kind": "function", "ref": "numpy:atleast_1d"}
    _assert_same_run(res, ref)
    np.testing.assert_allclose(res.leader, ref.leader, atol=EXACT)
    np.testing.assert_array_equal(res.offsets, ref.offsets)
    np.testing.assert_allclose(res.tracking_error(), ref.tracking_error(), atol=EXACT)
    leader_age = res.extras["leader_age"]
    assert np.all(leader_age[:, [0, 3]] == 0) and np.all(np.isnan(leader_age[:, [1, 2]]))


@fleet
def test_what_the_recorder_missed_is_merged_from_the_agents_own_records(setup, tmp_path, monkeypatch):
    from dmpc.runtime.launch import _check_recorded
    from dmpc.runtime.recorder import DROP_ENV, Journal, RecordBuilder, merge_agent_files
    from dmpc.scheduler import build_team

    mpc, topo = setup
    # The recorder drops everything of agent 0 after the start handshake and agent 2's steps 5..14.
    monkeypatch.setenv(DROP_ENV, "0,2:5:15")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # nothing is missing after the merge: no warning
        res = run_fleet(mpc, topo, X0, 20, fleet=FleetOptions(mode="sync", timeout=5.0, workdir=tmp_path, **FAST))
    _assert_same_run(res, dmpc.simulate(mpc, topo, X0, 20))  # states, inputs, statuses: the whole run
    assert res.extras["completed"].tolist() == [20] * 4 and res.meta["runtime"]["stopped"] == {}
    merged, ranges = res.meta["runtime"]["merged_from_agent_files"], res.meta["runtime"]["merged_steps"]
    # (Under heavy load the recorder may also miss another agent for real: that one is merged too.)
    assert merged["0"] == 20 and merged["2"] == 10 and ranges["0"] == [[0, 20]] and ranges["2"] == [[5, 15]]
    assert res.meta["recorder"]["unrecorded"] == {} and not np.any(res.status == "unrecorded")
    used = res.extras["age_steps"][~np.isnan(res.extras["age_steps"])]
    assert used.size == sum(int((topo.adjacency(k) > 0).sum()) for k in range(20)) and np.all(used == 0)
    saved = dmpc.load(tmp_path / "recorder" / "record")  # the merged result replaced the recorder's
    assert np.array_equal(saved.x, res.x) and saved.meta["runtime"]["merged_from_agent_files"] == merged
    # Without agent 0's file (an agent killed before it could write it), agent 0 is still missing, and said so.
    team = build_team(mpc, topo, X0)
    journal = tmp_path / "recorder" / "journal.jsonl"
    heard = RecordBuilder(team, 20)
    Journal(journal).replay(heard)
    recorder_only = heard.result(dict(res.meta))  # what the recorder saved: none of agent 0, a gap in agent 2
    assert np.all(recorder_only.status[:, 0] == "lost") and np.all(recorder_only.status[5:15, 2] == "unrecorded")
    files = {0: tmp_path / "missing.npz", **{i: tmp_path / f"agent_{i}.npz" for i in (1, 2, 3)}}
    partial, again = merge_agent_files(recorder_only, team, journal, files)
    assert again["2"] == 10 and "0" not in again and partial.extras["completed"].tolist() == [0, 20, 20, 20]
    assert np.all(np.isnan(partial.x[1:, 0])) and np.array_equal(partial.x[:, 1:], res.x[:, 1:])
    assert np.all(partial.status[:, 0] == "lost") and partial.meta["runtime"]["stopped"] == {"0": 0}
    with pytest.warns(RuntimeWarning, match=r"agents \[0\] ran to the end.*only \{0: 0\} of their 20 steps"):
        _check_recorded(partial, [True] * 4)
    assert partial.meta["runtime"]["unrecorded_agents"] == [0]


# ----------------------------------------------------------------------------- faults
@fleet
def test_async_fleet_keeps_running_when_one_agent_stalls_and_one_dies(setup, async_faulty):
    _, topo = setup
    res, steps, crash, P = async_faulty, ASYNC["steps"], ASYNC["crash"], ASYNC["period"]
    stall_at, stall = ASYNC["stall_at"], ASYNC["stall"]
    runtime = res.meta["runtime"]
    assert runtime["exit_codes"][3] == -9  # killed, no goodbye
    assert runtime["exit_codes"][:3] == [0, 0, 0]
    assert res.extras["completed"].tolist()[:3] == [steps] * 3 and np.all(np.isfinite(res.x[:, :3]))
    lag, ages = res.extras["lag"], res.extras["age_steps"]
    if np.median(lag[:, 0]) > P / 2:  # agent 0 is never stalled: its lag is the machine's
        pytest.skip(f"the machine did not keep a {P * 1e3:.0f} ms schedule (agent 0 started its steps a median "
                    f"{np.median(lag[:, 0]) * 1e3:.0f} ms late): its timing cannot be checked")  # fmt: skip
    # The recorder heard its step records until it died: it ran steps 0..c-1 (c = crash, unless the last
    # records died in its transmit queue with it).
    c = res.extras["completed"][3]
    assert res.extras["completed"].tolist()[:3] == [steps] * 3 and crash - 3 <= c <= crash
    assert runtime["stopped"] == {"3": int(c)}
    assert np.all(np.isfinite(res.x[:, :3])) and np.all(np.isfinite(res.x[: c + 1, 3]))
    assert np.all(np.isnan(res.x[c + 1 :, 3]))
    assert np.all(res.status[c:, 3] == "lost") and np.all(np.isnan(res.extras["age_steps"][c:, 3]))
    # Receivers of the dead agent keep using the last state they got from it and know how old it is:
    # never a newer one than it sent, never an older one than they had, the same one in the end.
    heard = _steps_heard_after_death(res, topo, 3, range(crash + 1, steps))
    assert set(heard) == {i for k in range(steps) for i in np.flatnonzero(topo.adjacency(k)[:3, 3] > 0)}
    assert all(0 <= s[0] and s == sorted(s) and s[-1] <= crash for s in heard.values()), heard
    assert len({s[-1] for s in heard.values()}) == 1, heard
    # Each agent's lag: how late it started each step after its slot t0 + k P.  The stalled agent is behind by
    # the stall, and, running its missed steps back to back, it gains at most one period per step.
    assert lag.shape == (steps, 4) and np.all(lag[:c] >= -0.005) and np.all(np.isnan(lag[c:, 3]))
    assert lag[stall_at, 1] >= stall
    behind = round(stall / P)  # 6 periods
    caught = stall_at + 1 + int(np.flatnonzero(lag[stall_at + 1 :, 1] < P / 2)[0])  # first step on time again
    assert caught <= stall_at + behind + 10, lag[:, 1]  # it did catch up, within a few steps of the stall's length
    # Its state x_1(stall_at + 1) went out at least `stall` after the slot of step stall_at, so an agent on
    # time at step stall_at + d (d < behind) still collects x_1(stall_at) or older: age >= d.
    seen = 0
    for d in range(1, behind - 1):
        k = stall_at + d
        for i in np.flatnonzero(topo.adjacency(k)[:3, 1] > 0):
            if lag[k, i] < (behind - 1 - d) * P:
                assert ages[k, i, 1] >= d, (k, i, ages[k, :, 1], lag[k])
                seen += 1
    assert seen >= 2  # the receivers kept their schedule during the stall at least twice
    # Once it is on time again, receivers on time use its state of the same step, or already the next one
    # when the receiver starts its step later in the slot than agent 1 (age -1): fresh again.
    recv_ok = lag[:, :3] < P / 4  # receiver i on time at step k
    sent_ok = np.roll(lag[:, :3], 1, axis=0) < P / 4  # sender j on time at step k - 1, when it sent x_j(k)
    after = slice(caught + 1, steps)
    fresh = ages[after, :3, 1][recv_ok[after] & sent_ok[after, [1]]]
    fresh = fresh[~np.isnan(fresh)]
    assert fresh.size >= 15 and np.mean((fresh == 0) | (fresh == -1)) >= 0.9, fresh
    # The same between all the survivors once the stall is over.
    healthy = ages[after, :3, :3][recv_ok[after][:, :, None] & sent_ok[after][:, None, :]]
    healthy = healthy[~np.isnan(healthy)]
    assert healthy.size >= 30 and np.mean((healthy == 0) | (healthy == -1)) >= 0.9, healthy
    assert not res.extras["timed_out"].any() and np.all(res.extras["wait_time"][:, :3] == 0)
    # The survivors still agree better and better.
    spread = np.ptp(res.x[:, :3, 0], axis=1)
    assert spread[-1] < 0.5 * spread[crash]
    assert not res.fallback[:, :3].any()


@fleet
def test_sync_fleet_times_out_on_a_dead_neighbour_then_forgets_it(setup):
    mpc, topo = setup
    steps, crash, max_age = 60, 5, 3
    # 0.5 s: a loaded 2-core machine can hold a message back for a few tenths of a second at the start.
    fleet = FleetOptions(mode="sync", timeout=0.5, faults={3: {"crash_at": crash}}, finish_timeout=0.5, **FAST)
    res = run_fleet(mpc, topo, X0, steps, dmpc.TeamOptions(max_age=max_age), fleet)
    ref = dmpc.simulate(mpc, topo, X0, steps, dmpc.TeamOptions(max_age=max_age))
    timed_out = res.extras["timed_out"]
    # Lockstep runs steps 0..4 within tens of ms of the start; SIGKILL loses what is still in the killed
    # process's transmit queue, which under load can be every step record it sent: completed[3] <= crash only.
    assert res.extras["completed"].tolist()[:3] == [steps] * 3 and 0 <= res.extras["completed"][3] <= crash
    np.testing.assert_allclose(res.x[: crash + 1, :3], ref.x[: crash + 1, :3], atol=EXACT)  # same until the crash
    assert not timed_out[:crash].any()
    last = _last_step_heard(res, topo, 3, range(crash + 1, steps))
    assert 0 <= last <= crash
    # While agent 3 may only be late (age <= max_age) its receivers wait for it and time out...
    for k in range(crash + 1, last + max_age + 1):
        assert timed_out[k, :3][topo.adjacency(k)[:3, 3] > 0].all()
    # ...then they stop waiting for it.  A time-out delays the agent's next state by about
    # `timeout`, so a neighbour waiting on it may just time out in turn; the ripple dies out
    # once every survivor has absorbed the delay, a few steps, long before the last 20 steps.
    assert last + max_age + 1 < steps - 20
    assert not timed_out[steps - 20 :].any()
    # They still see its state age, but no longer use it:
    assert np.nanmax(res.extras["age_steps"][:, :3, 3]) > max_age
    # the survivors agree among themselves instead of being pulled to agent 3's last state
    # (without max_age their spread stays at about 40 % of its value at the crash).
    spread = np.ptp(res.x[:, :3, 0], axis=1)
    assert spread[-1] < 0.05 * spread[crash]
    assert np.all(np.isfinite(res.x[:, :3]))


# ----------------------------------------------------------------------------- results
@fleet
@pytest.mark.parametrize("which", [pytest.param("nmpc", marks=pytest.mark.nmpc), "async_faulty"])
def test_runtime_result_save_load_round_trip_is_exact(which, request, tmp_path):
    res = request.getfixturevalue("nmpc_runs")[0] if which == "nmpc" else request.getfixturevalue("async_faulty")
    back = dmpc.load(res.save(tmp_path / "run"))
    assert type(back) is type(res) and back.kind == res.kind
    assert set(COMMUNICATION) <= set(back.extras)
    arrays, loaded = res.arrays(), back.arrays()
    assert set(loaded) == set(arrays)
    for name, (value, _) in arrays.items():  # every array, nan and inf included, bit for bit
        got = loaded[name][0]
        assert got.dtype == value.dtype and got.shape == value.shape, name
        np.testing.assert_array_equal(got, value, err_msg=name)
    assert back.meta["runtime"] == res.meta["runtime"]
    assert back.age_histogram() == res.age_histogram()


# ----------------------------------------------------------------------------- arguments
def test_run_fleet_rejects_bad_arguments(setup):
    mpc, topo = setup
    with pytest.raises(ParameterError, match="period"):
        run_fleet(mpc, topo, X0, 5, fleet=FleetOptions(mode="async"))
    with pytest.raises(ParameterError, match="mode"):
        run_fleet(mpc, topo, X0, 5, fleet=FleetOptions(mode="lockstep"))
    with pytest.raises(ParameterError, match="module-level"):
        run_fleet(mpc, topo, X0, 5, dmpc.TeamOptions(leader=lambda t: np.zeros(1), pinning=[1, 0, 0, 0]))
    with pytest.raises(ParameterError, match="unknown keys"):
        run_fleet(mpc, topo, X0, 5, fleet=FleetOptions(faults={0: {"explode_at": 3}}))
    with pytest.raises(ParameterError, match="faults agent"):
        run_fleet(mpc, topo, X0, 5, fleet=FleetOptions(faults={4: {"crash_at": 3}}))
    with pytest.raises(dmpc.DimensionError, match="x0"):
        run_fleet(mpc, topo, X0[:3], 5)  # validated by build_team, before any process starts
    with pytest.raises(ParameterError, match="pinning"):
        run_fleet(mpc, topo, X0, 5, dmpc.TeamOptions(leader=[1.0]))
    with pytest.raises((ParameterError, TypeError)):  # not JSON-able (the solver settings check may see it first)
        run_fleet(mpc, topo, X0, 5, dmpc.TeamOptions(solver_settings={"eps_abs": np.float32}))


def test_run_fleet_refuses_what_a_decentralised_runtime_cannot_honour(setup):
    mpc, topo = setup
    with pytest.raises(ParameterError, match=r"channel=.*Zenoh"):
        run_fleet(mpc, topo, X0, 5, channel=dmpc.Channel(loss=0.1))
    with pytest.raises(ParameterError, match=r"disturbance=.*own"):
        run_fleet(mpc, topo, X0, 5, disturbance=lambda t, x: np.zeros((4, 1)))
    with pytest.raises(ParameterError, match=r"channel=.*disturbance="):
        run_fleet(mpc, topo, X0, 5, channel=dmpc.Channel(), disturbance=lambda t, x: np.zeros((4, 1)))
    with pytest.raises(ParameterError, match="plant="):
        run_fleet(mpc, topo, X0, 5, plant=object())
    with pytest.raises(ParameterError, match="batched"):
        run_fleet(mpc, topo, X0, 5, solver="batched")
    with pytest.raises(ParameterError, match="strategy="):
        run_fleet(mpc, topo, X0, 5, strategy="batched")
    with pytest.raises(ParameterError, match="hooks="):
        run_fleet(mpc, topo, X0, 5, hooks=[lambda k, agent, decision: None])


def test_a_port_block_is_drawn_below_the_kernels_ephemeral_range():
    # outgoing connections (the members' own, while the later ones start) take their source ports from the
    # ephemeral range: a block there could lose a port before its member listens on it
    import socket

    from dmpc.transports.zenoh import ephemeral_ports

    low, _ = ephemeral_ports()
    for count in (1, 3, 8):
        base = free_port_block(count)
        assert base + count <= low
        for port in range(base, base + count):  # every port of the block can be listened on
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
                s.bind(("127.0.0.1", port))


def test_a_port_block_falls_back_to_the_kernels_pick_when_nothing_is_below_the_range(monkeypatch):
    import dmpc.transports.zenoh as zt

    monkeypatch.setattr(zt, "ephemeral_ports", lambda: (zt._FIRST_UNPRIVILEGED_BLOCK, 65535))
    base = zt.free_port_block(2)
    assert base >= zt._FIRST_UNPRIVILEGED_BLOCK and base + 2 <= 65535


@pytest.mark.parametrize(("text", "expected"), [("32768\t60999\n", (32768, 60999)), ("1024 65000", (1024, 65000)),
                                                ("", None), ("abc def", None), ("70000 80000", None),
                                                ("500 400", None), ("1 2 3", None)])  # fmt: skip
def test_the_ephemeral_range_is_read_or_the_linux_default(tmp_path, text, expected):
    from dmpc.transports.zenoh import _DEFAULT_EPHEMERAL, ephemeral_ports

    path = tmp_path / "ip_local_port_range"
    path.write_text(text)
    assert ephemeral_ports(str(path)) == (expected or _DEFAULT_EPHEMERAL)
    assert ephemeral_ports(str(tmp_path / "missing")) == _DEFAULT_EPHEMERAL
