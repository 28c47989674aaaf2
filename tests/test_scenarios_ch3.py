"""Thesis chapter 3 claims, measured directly from the closed-loop trajectories."""

from __future__ import annotations

import numpy as np
import pytest

import dmpc
from dmpc import scenarios

MINE = ("thesis-ch3-si", "thesis-ch3-compare", "thesis-ch3-di", "leader-follower-di")


def settle_time(x: np.ndarray, T: float, tol: float) -> float:
    """First time after which max_ij |x_i - x_j| stays <= tol, from raw states (K, N, c)."""
    spread = np.array([max(np.linalg.norm(a - b) for a in xk for b in xk) for xk in x])
    above = np.nonzero(spread > tol)[0]
    if above.size == 0:
        return 0.0
    k = above[-1] + 1
    return float("inf") if k >= len(spread) else k * T


def test_delta_u_at_least_twice_as_fast_as_positional():
    res = scenarios.run("thesis-ch3-compare", steps=500, progress=False)
    x0 = np.array([50.0, -35.0, 60.0, -200.0])
    tol = 0.01 * (x0.max() - x0.min())
    times = {k: settle_time(r.x, 0.1, tol) for k, r in res.items()}
    assert np.isfinite(times["delta-u"]) and np.isfinite(times["positional"])
    assert 2.0 * times["delta-u"] <= times["positional"]
    # Both forms were really run with the thesis horizons.
    assert res["delta-u"].meta["controller"]["form"] == "incremental"
    assert res["positional"].meta["controller"]["form"] == "positional"
    assert res["delta-u"].meta["controller"]["Hp"] == 10 and res["delta-u"].meta["controller"]["Hu"] == 6


def test_double_integrator_position_consensus_time_decreases_with_hp():
    res = scenarios.run("thesis-ch3-di", steps=700, progress=False)
    assert list(res) == ["Hp=3", "Hp=6", "Hp=9"]
    tol = 0.01 * (10.0 - (-2.0))
    times = [settle_time(r.x[:, :, :1], 0.1, tol) for r in res.values()]
    assert all(np.isfinite(t) and t > 0 for t in times)
    assert times[0] > times[1] > times[2]
    # Velocities also agree at the end and the agents come to rest.
    for r in res.values():
        assert np.ptp(r.x[-1, :, 1]) < 1e-2 and np.abs(r.x[-1, :, 1]).max() < 1e-2


def test_single_integrator_reaches_consensus_inside_initial_hull():
    res = scenarios.run("thesis-ch3-si", progress=False)
    for r in res.values():
        final = r.x[-1, :, 0]
        assert np.ptp(final) < 0.5
        assert -200.0 <= final.mean() <= 60.0
        assert np.isfinite(settle_time(r.x, r.T, 2.6))


def test_meta_records_weights_and_tolerance():
    res = scenarios.run("thesis-ch3-di", steps=50, Hp=[3], progress=False)
    meta = res["Hp=3"].meta
    assert meta["Q"] == "identity" and meta["R"] == "identity"
    assert meta["tol"] == pytest.approx(0.12)
    assert meta["consensus_components"] == [0]
    assert "initial spread" in meta["tolerance_rule"]


def test_overrides_are_applied_and_unknown_ones_rejected():
    res = scenarios.run("thesis-ch3-si", steps=20, Hp=4, Hu=3, Q=2.0, tol=1.0, progress=False)
    r = res["Hp=4"]
    assert r.x.shape == (21, 4, 1)
    assert r.meta["controller"]["Hu"] == 3 and r.meta["controller"]["Q"] == [[2.0]]
    assert r.meta["tol"] == 1.0
    with pytest.raises(ValueError, match="has no parameter"):
        scenarios.run("thesis-ch3-si", bogus=1)


def test_leader_follower_tracks_static_leader():
    res = scenarios.run("leader-follower-di", steps=400, progress=False)
    static = res["static"]
    assert static.leader is not None and static.leader.shape == (401, 2)
    err = np.abs(static.x[-1, :, 0] - 3.0).max()
    assert err < 0.1
    # Pinning every follower to a moving leader tracks it better than pinning one.
    tail = slice(-100, None)
    one = np.abs(res["sine"].x[tail, :, 0] - res["sine"].leader[tail, None, 0]).max()
    allp = np.abs(res["sine-all-pinned"].x[tail, :, 0] - res["sine-all-pinned"].leader[tail, None, 0]).max()
    assert allp < one


@pytest.mark.parametrize("name", MINE)
def test_scenario_runs_small_and_round_trips(name, tmp_path):
    assert name in scenarios.names()
    results = scenarios.run(name, steps=15, progress=False)
    assert results
    for label, r in results.items():
        assert r.x.shape[0] == 16
        path = r.save(tmp_path / label.replace("=", "_"))
        back = dmpc.load(path)
        np.testing.assert_allclose(back.x, r.x)
        np.testing.assert_allclose(back.u, r.u)
        assert back.meta["scenario"] == name
        assert float(back.meta["tol"]) == pytest.approx(r.meta["tol"])
        assert back.T == r.T
        if r.leader is not None:
            np.testing.assert_allclose(back.leader, r.leader)
    figs = scenarios.get(name).figures(results)
    assert figs and all(hasattr(f, "savefig") for f in figs.values())


@pytest.mark.parametrize("name", ["thesis-ch3-si", "thesis-ch3-di"])
@pytest.mark.parametrize("Hp", [3, [3], [3, 4]])
def test_a_horizon_override_is_a_number_or_a_list(name, Hp):
    """``Hp`` is declared ``int|list``: a single number is one run, as ``[n]`` is (``--set Hp=3``)."""
    results = scenarios.run(name, steps=5, Hp=Hp, progress=False)
    assert sorted(results) == [f"Hp={h}" for h in ([Hp] if isinstance(Hp, int) else Hp)]
    for label, r in results.items():
        assert r.meta["controller"]["Hp"] == int(label.split("=")[1])
