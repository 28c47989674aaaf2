"""The rows of the issue's table under the Minilab's limits: each settles, stays within the limits, reads by script.

Every test here failed on the thesis's laws (measured then: the capped 5.4.1 row never settled, final error
1.556 m, peak input 2669; the uncapped and continuous rows commanded 3663 and 2.5e4; the fixed-time rows of
``physics-track`` never settled, 1.62 m / 2.73 m; the MuJoCo consensus row never settled, 1.25 m).

Independent references: the position errors are recomputed here from the recorded poses and the reference
(not read from the code's measures), the input limits are checked over random poses and references drawn
by hypothesis, and the minimum-time argument of ``docs/fixedtime_unicycle.md`` (section 7.8) is checked
by brute force against the measured continuous run on the Assumption 5 circle.
"""

from __future__ import annotations

import csv
import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpc import fixedtime as ft
from dmpc import scenarios
from dmpc.errors import GainConditionWarning
from dmpc.fixedtime.chained import chained_to_pose
from dmpc.fixedtime.pathframe import PathFrameLaw
from dmpc.metrics import settling_time

V_MAX, OMEGA_MAX = 0.8, 2.0


def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GainConditionWarning)
        return fn(*args, **kwargs)


def _within_limits(v: np.ndarray, w: np.ndarray) -> None:
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(w))
    assert np.max(np.abs(v)) <= V_MAX + 1e-9 and np.max(np.abs(w)) <= OMEGA_MAX + 1e-9


# ----------------------------------------------------------------------------- thesis-ch5-unicycle
@pytest.mark.parametrize("variant", ["10Hz-saturated", "10Hz"])
def test_ch5_rows_settle_at_10hz_under_the_limits(variant):
    out = _quiet(scenarios.run, "thesis-ch5-unicycle", t_final=10.0, variants=[variant])
    res = out[variant]
    row = res.meta["summary_extra"]
    tol = res.meta["tol"]
    # position error recomputed from the recorded poses and the reference's chained state
    pose = res.extras["state"][:, 0, :3]
    ref, _ = chained_to_pose(res.x_leader)
    err = np.hypot(pose[:, 0] - ref[:, 0], pose[:, 1] - ref[:, 1])
    t_settle = settling_time(res.t, err, tol)
    assert t_settle <= 8.0 and row["position_settling_time_s"] == pytest.approx(t_settle)
    assert err[-1] <= tol and row["final_error_m"] == pytest.approx(err[-1], abs=1e-12)
    assert row["settling_time_s"] <= res.meta["settling_bound"] < math.inf
    v, w = res.extras["state"][1:, 0, 3], res.extras["state"][1:, 0, 4]  # the commands the robot received
    _within_limits(v, w)
    assert row["peak_abs_v"] == pytest.approx(np.max(np.abs(v))) and row["peak_abs_omega"] <= OMEGA_MAX
    assert res.observer_settling_time(tol) == 0.0  # a tracker has no observer: it knows its reference exactly


def test_ch5_continuous_row_settles_within_the_limits():
    """The issue's continuous row commanded 2.5e4 m/s; the bounded law in continuous time stays within the limits."""
    res = _quiet(scenarios.run, "thesis-ch5-unicycle", t_final=9.0, dt=5e-3, variants=["continuous"])["continuous"]
    pose = res.extras["state"][:, 0, :3]
    ref, _ = chained_to_pose(res.x_leader)
    err = np.hypot(pose[:, 0] - ref[:, 0], pose[:, 1] - ref[:, 1])
    assert settling_time(res.t, err, 0.01) <= min(8.0, res.meta["settling_bound"]) and err[-1] < 1e-6
    _within_limits(res.extras["state"][1:, 0, 3], res.extras["state"][1:, 0, 4])


def test_ch5_defaults_keep_the_capped_label_and_every_row_within_the_limits():
    spec = scenarios.get("thesis-ch5-unicycle")
    default = next(p.default for p in spec.params if p.name == "variants")
    assert any("saturated" in v for v in default)
    assert not any("explicit" in v for v in default)  # the explicit scheme is an option, not a default row
    assert "10Hz-saturated-explicit" in next(p.choices for p in spec.params if p.name == "variants")
    # the thesis's (unbounded) tracker is an option too: the default rows are the laws that respect the robot
    assert not any(v.startswith("thesis") for v in default)


def test_continuous_run_on_the_assumption5_circle_within_limits_and_the_minimum_time_gap():
    """Bounded law, continuous, on the circle (omega_d != 0): settles, within the limits, after the minimum time.

    No law with ``|v| <= 0.8`` can be within 0.01 m of this reference before ``t*`` with
    ``|r(t*) - p0| - 0.01 = 0.8 t*`` (brute force over a fine grid): 5.31 s > Theorem 5's 5.06 s.
    """
    out = _quiet(scenarios.run, "thesis-ch5-unicycle", t_final=9.0, dt=5e-3, variants=["continuous-assumption5"])
    res = out["continuous-assumption5"]
    pose = res.extras["state"][:, 0, :3]
    t = res.t
    ref = np.column_stack([np.sin(0.3 * t), 1.0 - np.cos(0.3 * t)])  # the circle of radius 1 m at 0.3 m/s
    err = np.linalg.norm(pose[:, :2] - ref, axis=1)
    t_settle = settling_time(t, err, 0.01)
    grid = np.linspace(0.0, 10.0, 200001)
    gap = np.hypot(np.sin(0.3 * grid) + 2.0, 1.0 - np.cos(0.3 * grid) + 2.0) - 0.01 - V_MAX * grid
    t_min = grid[np.argmax(gap <= 0)]
    assert 5.30 < t_min < 5.32 and t_min > 5.0596  # Theorem 5's bound cannot be met under the limit
    assert t_min <= t_settle <= res.meta["settling_bound"]
    assert err[-1] < 1e-6
    _within_limits(res.extras["state"][1:, 0, 3], res.extras["state"][1:, 0, 4])


# ----------------------------------------------------------------------------- physics rows
def _physics_rows(name: str, t_final: float) -> dict:
    out = _quiet(scenarios.run, name, controllers=["fixed-time"], t_final=t_final)
    return {label: (res, res.meta["summary_extra"]) for label, res in out.items()}


def test_physics_track_fixed_time_settles_in_kinematic_and_mujoco():
    rows = _physics_rows("physics-track", 10.0)
    assert set(rows) == {"fixed-time-kinematic", "fixed-time-mujoco"}
    for label, (res, row) in rows.items():
        true = res.extras["robot_pose"][:, 0, :2]  # MuJoCo: ground truth, not odometry
        err = np.linalg.norm(true - res.leader[:, :2], axis=1)
        assert settling_time(res.t, err, 0.05) <= 9.0, label
        assert err[-1] <= 0.05 and row["final_error_m"] == pytest.approx(err[-1]), label
        assert row["settling_time_s"] <= row["settling_bound"], label
        _within_limits(res.extras["v_command"], res.extras["omega_command"])


def test_physics_leader_follower_fixed_time_settles_in_kinematic_and_mujoco():
    rows = _physics_rows("physics-leader-follower", 8.0)
    for label, (res, row) in rows.items():
        off = np.asarray(res.meta["offsets"])
        true = res.extras["robot_pose"][:, :, :2]
        err = np.linalg.norm(true - (res.leader[:, None, :2] + off[None]), axis=2).max(axis=1)
        assert settling_time(res.t, err, 0.05) <= 7.0, label
        assert err[-1] <= 0.05 and row["final_error_m"] == pytest.approx(err[-1]), label
        _within_limits(res.extras["v_command"], res.extras["omega_command"])
        # the result's own tracking error measures the formation (leader plus each offset), not the leader itself
        assert res.settling_time(0.05, components=[0, 1]) < math.inf, label
        assert np.max(res.tracking_error([0, 1])[-1]) < 0.05, label


def test_summary_csv_has_nmpc_and_fixed_time_side_by_side(tmp_path):
    from dmpc.cli import main

    out = tmp_path / "track"
    code = main(["run", "physics-track", "--out", str(out), "--no-figures", "--set", "t_final=9",
                 "--set", "plants=kinematic", "--set", 'controllers=["nmpc", "fixed-time"]'])  # fmt: skip
    assert code == 0
    with open(out / "summary.csv", newline="") as fh:
        rows = {r["label"]: r for r in csv.DictReader(fh)}
    assert set(rows) == {"nmpc-kinematic", "fixed-time-kinematic"}
    for col in ("label", "settling_time_s", "final_error_m", "peak_abs_v", "peak_abs_omega", "settling_bound",
                "input_energy", "band_m"):  # fmt: skip
        assert col in rows["nmpc-kinematic"] and col in rows["fixed-time-kinematic"], col
    ft_row = rows["fixed-time-kinematic"]
    assert float(ft_row["settling_time_s"]) <= float(ft_row["settling_bound"]) < math.inf
    for r in rows.values():
        assert float(r["peak_abs_v"]) <= V_MAX + 1e-6 and float(r["peak_abs_omega"]) <= OMEGA_MAX + 1e-6
        assert float(r["final_error_m"]) <= 0.05


# ----------------------------------------------------------------------------- input limits, any pose
_coord = st.floats(-5.0, 5.0, allow_nan=False)
_angle = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(x=_coord, y=_coord, th=_angle, th_d=_angle, v_d=st.floats(0.12, 0.4), kappa=st.sampled_from([0.0, 0.5, 1.0, 4.0]),
       mode=st.sampled_from([0, 1, 2]), h=st.sampled_from([0.1, 0.05, 0.01]),
       scheme=st.sampled_from(["consistent", "explicit"]))  # fmt: skip
def test_commands_respect_the_limits_from_any_pose(x, y, th, th_d, v_d, kappa, mode, h, scheme):
    """Whatever the pose, reference and mode, the law's commands are finite and within the robot's limits."""
    law = PathFrameLaw()
    ref = np.array([[0.0, 0.0, th_d, v_d, kappa * v_d]])
    v, w, modes, _ = law.command(h, np.array([[x, y, th]]), ref, [mode], scheme)
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(w))
    assert 0.0 <= v[0] <= V_MAX and abs(w[0]) <= OMEGA_MAX
    assert modes[0] in (0, 1, 2)
    if modes[0] != 0:  # align and escape turn no faster than turn_rate (the explicit align once ignored it)
        assert abs(w[0]) <= law.turn_rate + 1e-12


def test_consensus_result_measures_the_formation_not_the_leader():
    net = ft.LeaderFollowerNetwork(np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([1.0, 0.0]))
    p = ft.BoundedUnicycleProtocol(net, eps=10.0, offsets=[[0.0, -0.4], [0.0, 0.4]])
    res = _quiet(p.simulate, [[-1.0, -1.0, 0.0], [1.0, 1.0, 0.0]], [0.0, 0.0, 0.0, 0.2, 0.8], 12.0,
                 sample_period=0.1, dt=0.1)  # fmt: skip
    target = res.x_leader[:, None, :2] + np.array([[0.0, -0.4], [0.0, 0.4]])[None]
    pos = np.abs(res.x[..., :2] - target).max(axis=2)
    assert np.allclose(res.tracking_error([0, 1]), pos)
    assert np.max(pos[-1]) < 1e-6 and res.settling_time(0.05, components=[0, 1]) <= res.meta["settling_bound"]
