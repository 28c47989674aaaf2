"""The fixed-time versus DMPC comparison runs and its measures mean what they say."""

import numpy as np

from experiments import fixedtime_vs_dmpc as cmp


def test_fixed_time_settles_before_its_bound_on_the_task():
    run = cmp.run_fixed_time(10.0, "continuous", "implicit", None)
    row = run["row"]
    assert row["settling_time_s"] < row["settling_bound_s"]
    # the measure is computed from the trajectory: the error really is below tol afterwards
    after = run["t"] >= row["settling_time_s"]
    assert run["err"][after].max() <= cmp.TASK["tol"]


def test_saturation_is_respected_by_both_methods():
    ft_run = cmp.run_fixed_time(6.0, "continuous", "implicit", cmp.TASK["u_max"])
    dmpc_run = cmp.run_dmpc(6.0, "plan", cmp.TASK["u_max"], preview=True)
    assert np.abs(ft_run["u"]).max() <= cmp.TASK["u_max"] + 1e-12
    assert np.abs(dmpc_run["u"]).max() <= cmp.TASK["u_max"] + 1e-6
    unsat = cmp.run_fixed_time(6.0, "continuous", "implicit", None)
    assert np.abs(unsat["u"]).max() > 2 * cmp.TASK["u_max"]  # the cap actually binds


def test_dmpc_plan_exchange_with_preview_tracks_better_than_state_exchange():
    state = cmp.run_dmpc(20.0, "state", None)["row"]
    plan = cmp.run_dmpc(20.0, "plan", None, preview=True)["row"]
    assert plan["steady_band"] < 0.2 * state["steady_band"]


def test_energy_metric_matches_a_hand_computed_rectangle_rule():
    t = np.array([0.0, 0.5, 1.5])
    u = np.array([[1.0, 2.0], [3.0, 0.0], [9.0, 9.0]])
    m = cmp._metrics(t, np.array([1.0, 0.01, 0.0]), u, tol=0.1, bound=1.0)
    assert m["input_energy"] == 0.5 * (1 + 4) + 1.0 * 9
    assert m["settling_time_s"] == 0.5 and m["peak_abs_u"] == 9.0
