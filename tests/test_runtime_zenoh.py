"""The decentralised runtime over real Zenoh sessions on loopback (SPEC section 8).

Every fleet runs one OS process per agent; ``run_fleet`` kills any process
left when it returns or raises, and each call is bounded by ``run_timeout``.
"""

from __future__ import annotations

import os
import threading
import warnings

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")

import dmpc  # noqa: E402
from dmpc import graphs, models  # noqa: E402
from dmpc.messages import StateMessage  # noqa: E402
from dmpc.runtime import RuntimeResult, ZenohTransport, free_port_block, run_fleet, state_topic  # noqa: E402

X0 = [[50.0], [-35.0], [60.0], [-200.0]]
EXACT = 1e-9


@pytest.fixture(scope="module")
def setup():
    mpc = dmpc.CondensedMPC(models.single_integrator(T=0.1), Hp=6, Hu=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        topo = graphs.periodic(graphs.thesis_ch3_switching())
    return mpc, topo


def _concurrently(method: str, transports: tuple[ZenohTransport, ...], timeout: float) -> list:
    """Run ``transport.<method>(timeout)`` on every transport at once (handshakes need all sides)."""
    out: list = [None] * len(transports)

    def run(k: int) -> None:
        try:
            out[k] = getattr(transports[k], method)(timeout)
        except BaseException as exc:  # re-raised below
            out[k] = exc

    threads = [threading.Thread(target=run, args=(k,)) for k in range(len(transports))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout + 5.0)
    for value in out:
        if isinstance(value, BaseException):
            raise value
    return out


def _last_step_heard(res: RuntimeResult, topo, j: int, steps) -> int:
    """Return the step of ``j``'s state its receivers used after it died; it must be the same at every use.

    A process killed right after publishing may take its last messages with it (still
    in Zenoh's transmit queue), so the last state heard is ``x_j(s)`` for some ``s <= crash``.
    """
    heard = {k - int(res.age_steps[k, i, j]) for k in steps for i in np.flatnonzero(topo.adjacency(k)[:, j] > 0)
             if i != j}  # fmt: skip
    assert len(heard) == 1, heard
    return heard.pop()


def test_transport_round_trip_between_two_sessions():
    base = free_port_block(2)
    a = b = None
    try:
        a = ZenohTransport(0, [1], [0, 1], base, 2)
        b = ZenohTransport(1, [0], [0, 1], base, 2)
        t_a, t_b = _concurrently("barrier", (a, b), 10.0)
        assert t_a == t_b  # the common time origin is the same on both sides
        assert a.peers() == 1 and b.peers() == 1
        sent = StateMessage.from_arrays(0, 7, np.array([1.5, -2.25]), np.array([[1.0, 2.0], [3.0, 4.0]]), 0.7)
        a.publish(sent)
        assert b.wait_for([0], 7, timeout=5.0)
        got = b.at_step(0, 7)
        assert got is not None and got.message == sent
        assert b.newest(0) is got and b.newest_upto(0, 10) is got and b.newest_upto(0, 6) is None
        assert 0.0 <= got.transit < 1.0
        reply = StateMessage.from_arrays(1, 8, np.array([0.1, 0.2]), None, 0.8)
        b.publish(reply)
        assert a.wait_for([1], 8, timeout=5.0)
        assert a.newest(1).message == reply
        assert not a.wait_for([1], 9, timeout=0.05)  # nothing sent for step 9
        assert state_topic(3) == "fleet/3/state" and state_topic(dmpc.LEADER) == "fleet/leader/state"
        assert _concurrently("finish", (a, b), 5.0) == [[], []]
    finally:
        for t in (a, b):
            if t is not None:
                t.close()


def test_sync_fleet_of_processes_matches_simulate(setup):
    mpc, topo = setup
    res = run_fleet(mpc, topo, X0, 30, mode="sync", timeout=5.0, start_timeout=20.0, run_timeout=50.0)
    ref = dmpc.simulate(mpc, topo, X0, 30)
    assert isinstance(res, RuntimeResult)
    pids = res.meta["runtime"]["pids"]
    assert len(set(pids)) == 4 and os.getpid() not in pids
    assert res.completed.tolist() == [30] * 4
    for name in ("x", "u", "du"):
        np.testing.assert_allclose(getattr(res, name), getattr(ref, name), rtol=0, atol=EXACT)
    np.testing.assert_array_equal(res.graph_index, ref.graph_index)
    np.testing.assert_array_equal(res.status, ref.status)
    np.testing.assert_array_equal(res.iterations, ref.iterations)
    np.testing.assert_array_equal(res.fallback, ref.fallback)
    assert not res.timed_out.any()
    used = res.age_steps[~np.isnan(res.age_steps)]
    assert used.size == sum(int((topo.adjacency(k) > 0).sum()) for k in range(30))  # one state per edge and step
    assert np.all(used == 0)  # synchronous: always the state of the same step
    assert res.age_histogram() == {0: used.size}
    stats = res.latency_summary()
    assert stats["step_median_ms"] > 0 and stats["transit_median_ms"] > 0


def test_async_fleet_keeps_running_when_one_agent_stalls_and_one_dies(setup):
    mpc, topo = setup
    steps, crash = 60, 20
    faults = {3: {"crash_at": crash}, 1: {"stall_at": 10, "stall_seconds": 0.15}}
    res = run_fleet(mpc, topo, X0, steps, mode="async", period=0.02, faults=faults, finish_timeout=1.0,
                    start_timeout=20.0, run_timeout=50.0)  # fmt: skip
    runtime = res.meta["runtime"]
    assert runtime["exit_codes"][3] == -9  # killed, no record, no goodbye
    assert [runtime["exit_codes"][i] for i in range(3)] == [0, 0, 0]
    assert res.completed.tolist() == [steps, steps, steps, 0]
    assert np.all(np.isfinite(res.x[:, :3])) and np.all(np.isnan(res.x[1:, 3]))
    # Receivers of the dead agent keep using the last state they got from it and know how old it is.
    assert 0 <= _last_step_heard(res, topo, 3, range(crash + 1, steps)) <= crash
    # The stalled agent's states arrive late, then fresh again once it has caught up.
    from_1 = res.age_steps[:, :, 1]
    assert np.nanmax(from_1[10:20]) >= 3
    assert np.nanmedian(from_1[40:]) == 0
    # Between the survivors, once the stall is over, states arrive within a period most of the time
    # (the machine may be loaded: the bound is loose).
    healthy = res.age_steps[30:, :3, :3]
    assert np.mean(healthy[~np.isnan(healthy)] == 0) >= 0.7
    # The survivors still agree better and better.
    spread = np.ptp(res.x[:, :3, 0], axis=1)
    assert spread[-1] < 0.5 * spread[crash]
    assert not res.fallback[:, :3].any()


def test_sync_fleet_times_out_on_a_dead_neighbour_then_forgets_it(setup):
    mpc, topo = setup
    steps, crash, max_age = 60, 5, 3
    res = run_fleet(mpc, topo, X0, steps, mode="sync", timeout=0.15, max_age=max_age, faults={3: {"crash_at": crash}},
                    finish_timeout=0.5, start_timeout=20.0, run_timeout=50.0)  # fmt: skip
    ref = dmpc.simulate(mpc, topo, X0, steps)
    assert res.completed.tolist() == [steps, steps, steps, 0]
    np.testing.assert_allclose(res.x[: crash + 1, :3], ref.x[: crash + 1, :3], atol=EXACT)  # same until the crash
    assert not res.timed_out[:crash].any()
    last = _last_step_heard(res, topo, 3, range(crash + 1, steps))
    assert 0 <= last <= crash
    # While agent 3 may only be late (age <= max_age) its receivers wait for it and time out...
    for k in range(crash + 1, last + max_age + 1):
        assert res.timed_out[k, :3][topo.adjacency(k)[:3, 3] > 0].all()
    # ...then they stop waiting for it.  A time-out delays the agent's next state by about
    # `timeout`, so a neighbour waiting on it may just time out in turn; the ripple dies out
    # once every survivor has absorbed the delay, a few steps, long before the last 20 steps.
    assert last + max_age + 1 < steps - 20
    assert not res.timed_out[steps - 20 :].any()
    # They still see its state age, but no longer use it:
    assert np.nanmax(res.age_steps[:, :3, 3]) > max_age
    # the survivors agree among themselves instead of being pulled to agent 3's last state
    # (without max_age their spread stays at about 40 % of its value at the crash).
    spread = np.ptp(res.x[:, :3, 0], axis=1)
    assert spread[-1] < 0.05 * spread[crash]
    assert np.all(np.isfinite(res.x[:, :3]))


def test_sync_fleet_with_leader_process_matches_simulate(setup):
    mpc, topo = setup
    leader, pinning = np.array([10.0]), [1.0, 0.0, 0.0, 1.0]
    res = run_fleet(mpc, topo, X0, 20, leader=leader, pinning=pinning, timeout=5.0, start_timeout=20.0,
                    run_timeout=50.0)  # fmt: skip
    ref = dmpc.simulate(mpc, topo, X0, 20, leader=leader, pinning=pinning)
    assert res.meta["runtime"]["processes"] == 5
    np.testing.assert_allclose(res.x, ref.x, atol=EXACT)
    np.testing.assert_allclose(res.leader, ref.leader, atol=EXACT)
    assert np.all(res.leader_age[:, [0, 3]] == 0) and np.all(np.isnan(res.leader_age[:, [1, 2]]))


def test_run_fleet_rejects_bad_arguments(setup):
    mpc, topo = setup
    with pytest.raises(ValueError, match="period"):
        run_fleet(mpc, topo, X0, 5, mode="async")
    with pytest.raises(ValueError, match="mode"):
        run_fleet(mpc, topo, X0, 5, mode="lockstep")
    with pytest.raises(ValueError, match="module-level"):
        run_fleet(mpc, topo, X0, 5, leader=lambda t: np.zeros(1), pinning=[1, 0, 0, 0])
    with pytest.raises(ValueError, match="unknown keys"):
        run_fleet(mpc, topo, X0, 5, faults={0: {"explode_at": 3}})
