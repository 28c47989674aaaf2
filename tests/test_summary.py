"""Summary tables per result kind: only the columns that apply, each with a correct definition."""

from __future__ import annotations

import numpy as np
import pytest

import dmpc
from dmpc import graphs, models
from dmpc.controllers.nmpc.result import UnicycleResult
from dmpc.fixedtime.result import FixedTimeResult
from dmpc.results import SUMMARY_KINDS, format_summary, summary_kind, summary_tables

TOPO = graphs.periodic(graphs.thesis_ch3_switching())


def _team(x0, steps=30, **options):
    return dmpc.simulate(dmpc.CondensedMPC(models.single_integrator(0.1), Hp=6, Hu=2), TOPO, x0, steps,
                         dmpc.TeamOptions(**options), progress=False)  # fmt: skip


def _unicycles(N: int, leader: bool, d_min: float | None = None) -> UnicycleResult:
    K = 21
    t = np.linspace(0.0, 2.0, K)
    x = np.zeros((K, N, 3))
    for i in range(N):
        x[:, i, 0] = t + i
        x[:, i, 1] = np.exp(-3 * t) * (i + 1)
    ctrl = {"collision_radius": d_min, "u_bounds": [[-0.8, -2.0], [0.8, 2.0]]}
    lead = np.column_stack([t + np.arange(N).mean(), np.zeros(K), np.zeros(K)]) if leader else None
    extras = {}
    if leader:  # as the loop records them: offsets and the leader's output (its position)
        extras = {"offsets": np.column_stack([np.arange(N) - np.arange(N).mean(), np.zeros(N)]),
                  "leader_output": lead[:, :2]}  # fmt: skip
    return UnicycleResult(t=t, y=x[:, :, :2], u=np.full((K - 1, N, 2), 0.5), du=np.zeros((K - 1, N, 2)),
                          status=np.full((K - 1, N), "ok"), solve_time=np.full((K - 1, N), 0.01),
                          iterations=np.full((K - 1, N), 7), fallback=np.zeros((K - 1, N), bool),
                          graph_index=np.zeros(K - 1, int), T=0.1, x=x, leader=lead, extras=extras,
                          meta={"controller": ctrl, "tol": 0.05}, kind="unicycle-nmpc")  # fmt: skip


def _fixed_time(N: int, protocol: str) -> FixedTimeResult:
    t = np.linspace(0.0, 2.0, 21)
    lead = np.zeros((21, 1))
    x = np.exp(-4 * t)[:, None, None] * np.ones((1, N, 1))
    meta = {"protocol": protocol, "settling_bound": 1.5, "observer_time": 0.5 if N > 1 else float("nan"),
            "remark1_bound": float("nan"), "tol": 0.01}  # fmt: skip
    return FixedTimeResult.from_ode(t, x, lead, x.copy(), np.zeros((20, N, 1)), meta)


def test_every_kind_defines_each_column_in_one_line():
    for title, defs in SUMMARY_KINDS.values():
        assert title and "label" in defs
        for column, text in defs.items():
            assert text and "\n" not in text, column


def test_kinds_of_results():
    assert summary_kind(_team([[1.0], [2.0], [3.0], [4.0]], steps=3)) == "linear consensus"
    assert summary_kind(_team([[1.0], [2.0], [3.0], [4.0]], steps=3, leader=np.array([0.0]),
                              pinning=[1, 0, 0, 0])) == "leader tracking"  # fmt: skip
    assert summary_kind(_unicycles(1, True)) == "single-robot tracking"
    assert summary_kind(_unicycles(3, True, 0.5)) == "formation NMPC"
    assert summary_kind(_unicycles(3, False, 0.5)) == "NMPC team"
    assert summary_kind(_fixed_time(3, "single-integrator")) == "fixed-time"
    assert summary_kind(_fixed_time(1, "unicycle-tracking")) == "fixed-time tracking"


def test_consensus_table_against_a_hand_computed_settling_time():
    r = _team([[50.0], [-35.0], [60.0], [-200.0]], steps=60, tol=2.6)
    (table,) = summary_tables({"run": r})
    assert table.kind == "linear consensus"
    # independent reference: the spread from the raw states, the last sample above tol
    spread = r.x[:, :, 0].max(axis=1) - r.x[:, :, 0].min(axis=1)
    above = np.flatnonzero(spread > 2.6)
    expected = r.t[above[-1] + 1]
    assert table.rows[0]["settling_time_s"] == pytest.approx(expected)
    assert "spread max_ij" in table.definitions["settling_time_s"]
    assert table.columns[:3] == ["label", "tol", "settling_time_s"]


def test_nmpc_formation_table_names_the_formation_error():
    (table,) = summary_tables({"avoid": _unicycles(3, True, 0.5)})
    text = table.format()
    assert "formation error max_i ||p_i - delta_i - p_0||" in table.definitions["settling_time_s"]
    assert "consensus" not in text and "spread" not in text
    assert {"min_distance", "d_min", "peak_abs_v", "median_solve_ms"} <= set(table.columns)
    # the formation error from the raw data: robots at x = t + i, y = e^-3t (i + 1), offsets (i - 1, 0)
    r = table.rows[0]
    t = np.linspace(0.0, 2.0, 21)
    err = np.max(np.exp(-3 * t)[:, None] * np.arange(1, 4)[None, :], axis=1)  # max_i |y_i|, x error is zero
    assert r["final_tracking_error_m"] == pytest.approx(err[-1])
    assert r["settling_time_s"] == pytest.approx(t[np.flatnonzero(err > 0.05)[-1] + 1])


def test_single_robot_table_has_no_team_columns():
    (table,) = summary_tables({"nmpc": _unicycles(1, True)})
    text = table.format()
    assert table.kind == "single-robot tracking"
    assert "spread" not in text and "max_ij" not in text and "consensus" not in text
    assert "min_distance" not in table.columns and "d_min" not in table.columns
    assert "position error ||p - p_ref||" in table.definitions["settling_time_s"]


def test_fixed_time_tracking_drops_observer_and_nan_columns():
    (table,) = summary_tables({"corrected": _fixed_time(1, "unicycle-tracking")})
    assert not {"observer_time", "observer_settling_time", "remark1_bound"} & set(table.columns)
    assert "max_c |x_c - x_d,c|" in table.definitions["settling_time"]
    (team,) = summary_tables({"10Hz": _fixed_time(3, "single-integrator")})
    assert "observer_time" in team.columns and "remark1_bound" not in team.columns  # all NaN: does not apply
    assert "settling_time" in team.columns


def test_mixed_scenario_gives_one_short_table_per_kind():
    results = {"nmpc": _unicycles(1, True), "fixed-time-10Hz": _fixed_time(1, "unicycle-tracking"),
               "nmpc-team": _unicycles(4, True, 0.5)}  # fmt: skip
    tables = summary_tables(results)
    assert [t.kind for t in tables] == ["single-robot tracking", "fixed-time tracking", "formation NMPC"]
    assert [len(t.rows) for t in tables] == [1, 1, 1]
    assert all(len(t.columns) <= 14 for t in tables)
    text = format_summary(results)
    for t in tables:
        assert t.title in text
        for c in t.columns:
            assert f"  {c}  " in text  # every column printed with its definition


def test_inf_is_kept_and_tolerance_rule_is_stated():
    r = _team([[50.0], [-35.0], [60.0], [-200.0]], steps=5, tol=1e-6)
    r.meta["tolerance_rule"] = "given"
    (table,) = summary_tables({"short": r})
    assert table.rows[0]["settling_time_s"] == float("inf") and "settling_time_s" in table.columns
    text = table.format()
    assert "inf" in text and text.endswith("tol = given")
