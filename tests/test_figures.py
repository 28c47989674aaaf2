"""Figure conventions (dmpc.figures) on the matplotlib objects of every figure function.

Checked on the Figure objects, not on pixels: axis labels carry a unit in the
one style ``name (unit)``, every labelled line is in a legend, held inputs are
drawn with ``drawstyle="steps-post"``, planar teams get an x-y axis, and a
figure that cuts a path says so.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.patches import Circle

import dmpc
from dmpc import figures, graphs, models, scenarios
from dmpc.fixedtime.result import FixedTimeResult
from dmpc.plotting import plot_comparison, plot_run
from dmpc.results import SimulationResult

UNIT = re.compile(r"^.+ \(([^()]+)\)$")  # "quantity (unit)", the one style
TOPO = graphs.periodic(graphs.thesis_ch3_switching())


def _team(model, x0, steps=40, **options):
    return dmpc.simulate(dmpc.CondensedMPC(model, Hp=6, Hu=2), TOPO, x0, steps, dmpc.TeamOptions(**options),
                         progress=False)  # fmt: skip


@pytest.fixture(scope="module")
def si():
    return _team(models.single_integrator(0.1), [[50.0], [-35.0], [60.0], [-200.0]])


@pytest.fixture(scope="module")
def planar():
    return _team(models.single_integrator(0.1, dim=2), [[5.0, 1.0], [-3.0, 2.0], [0.0, -4.0], [2.0, 3.0]])


@pytest.fixture(scope="module")
def tracked():
    return _team(models.double_integrator(0.1), [[10.0, 0], [0, 0], [-2, 0], [6, 0]], leader=np.array([3.0, 0.0]),
                 pinning=[1, 0, 0, 0])  # fmt: skip


def _legend_texts(fig: Figure) -> set[str]:
    legends = [ax.get_legend() for ax in fig.axes] + list(fig.legends)
    return {t.get_text() for lg in legends if lg is not None for t in lg.get_texts()}


def _labelled_lines(fig: Figure) -> list[str]:
    return [ln.get_label() for ax in fig.axes for ln in ax.get_lines() if not ln.get_label().startswith("_")]


def _check_conventions(fig: Figure, units_known: bool = True) -> None:
    """Every drawn axis: y label (and the bottom x label) with a unit; every labelled line in a legend."""
    texts = _legend_texts(fig)
    labelled_rows = {round(a.get_position().y0, 3) for a in fig.axes if UNIT.match(a.get_ylabel())}
    for ax in fig.axes:
        if not ax.get_lines() and not ax.patches:
            continue
        if not ax.get_ylabel() and round(ax.get_position().y0, 3) in labelled_rows:
            continue  # a comparison's later column: the row's label is on its first column
        m = UNIT.match(ax.get_ylabel())
        assert m, f"y label without a unit: {ax.get_ylabel()!r}"
        assert "[" not in ax.get_ylabel() + ax.get_xlabel(), "one unit style: parentheses, no brackets"
        if units_known:
            assert m.group(1) != figures.UNKNOWN_UNIT, ax.get_ylabel()
        if ax.get_xlabel():
            assert UNIT.match(ax.get_xlabel()), ax.get_xlabel()
    missing = set(_labelled_lines(fig)) - texts
    assert not missing, f"labelled lines missing from every legend: {sorted(missing)}"


def test_axis_label_style_and_unknown_units():
    assert figures.axis_label("position $p_1$", "m") == "position $p_1$ (m)"
    assert figures.axis_label("q", None) == "q (a.u.)"
    assert figures.TIME_LABEL == "t (s)"
    assert figures.quantity("p_1") == "position $p_{1}$" and figures.quantity("v_2") == "velocity $v_{2}$"


def test_plot_run_labels_units_and_legend(si, tracked):
    fig = plot_run(si)
    assert [a.get_ylabel() for a in fig.axes] == ["position $p_{1}$ (m)", "input $u_{1}$ (m/s)"]
    assert fig.axes[-1].get_xlabel() == "t (s)"
    _check_conventions(fig)
    fig = plot_run(tracked, tol=5.0)  # tracking error 7 m at t = 0, 3.9 m at t = 4 s
    assert [a.get_ylabel() for a in fig.axes] == ["position $p_{1}$ (m)", "velocity $v_{1}$ (m/s)",
                                                   "input $u_{1}$ (m/s^2)"]  # fmt: skip
    texts = _legend_texts(fig)
    assert "leader" in texts and any(t.startswith("consensus") for t in texts)
    # the consensus marker is on every panel, under the one label of the legend
    marks = {ln.get_label() for a in fig.axes for ln in a.get_lines() if ln.get_label().startswith("consensus")}
    assert len(marks) == 1 and marks <= texts
    _check_conventions(fig)


def test_inputs_are_steps_with_the_held_values(si):
    fig = plot_run(si)
    lines = [ln for ln in fig.axes[1].get_lines() if ln.get_label().startswith("agent")]
    assert len(lines) == 4 and all(ln.get_drawstyle() == "steps-post" for ln in lines)
    # u[k] held on [t_k, t_k+1): the last value is repeated at t[-1]
    np.testing.assert_array_equal(lines[2].get_xdata(), si.t)
    np.testing.assert_array_equal(lines[2].get_ydata(), np.append(si.u[:, 2, 0], si.u[-1, 2, 0]))
    state = [ln for ln in fig.axes[0].get_lines() if ln.get_label().startswith("agent")]
    assert all(ln.get_drawstyle() == "default" for ln in state)


def test_planar_linear_team_gets_an_xy_axis(planar):
    fig = plot_run(planar)
    xy = [a for a in fig.axes if a.get_xlabel() == "position $p_{1}$ (m)"]
    assert len(xy) == 1
    ax = xy[0]
    assert ax.get_ylabel() == "position $p_{2}$ (m)" and ax.get_aspect() == 1.0
    paths = [ln for ln in ax.get_lines() if ln.get_label().startswith("agent")]
    assert len(paths) == 4
    np.testing.assert_array_equal(paths[1].get_xdata(), planar.x[:, 1, 0])
    np.testing.assert_array_equal(paths[1].get_ydata(), planar.x[:, 1, 1])
    assert {"start", "end"} <= _legend_texts(fig)
    lo, hi = ax.get_xlim(), ax.get_ylim()  # every path in view
    assert lo[0] <= planar.x[:, :, 0].min() and planar.x[:, :, 0].max() <= lo[1]
    assert hi[0] <= planar.x[:, :, 1].min() and planar.x[:, :, 1].max() <= hi[1]
    _check_conventions(fig)
    assert len(plot_run(planar, planar=False).axes) == 4  # 2 positions + 2 inputs, no plane
    with pytest.raises(dmpc.errors.ParameterError, match="planar"):
        plot_run(_team(models.single_integrator(0.1), [[1.0], [2.0], [3.0], [4.0]], steps=3), planar=True)


def test_comparison_legends_every_column_and_zoom_row(si):
    other = _team(models.single_integrator(0.1), [[50.0], [-35.0], [60.0], [-200.0]], steps=40, tol=2.6)
    fig = plot_comparison({"a": si, "b": other}, zoom=1.0, sharey=False)
    assert len(fig.axes) == 6  # (state, input, zoomed input) x 2 runs
    zoomed = fig.axes[4:]
    for ax in zoomed:
        assert ax.get_xlim() == pytest.approx((0.0, 1.0))
        assert all(ln.get_drawstyle() == "steps-post" for ln in ax.get_lines() if ln.get_label().startswith("agent"))
    assert "first 1 s" in zoomed[0].get_ylabel()
    _check_conventions(fig)
    with pytest.raises(dmpc.errors.ParameterError, match="zoom"):
        plot_comparison({"a": si}, zoom=-1.0)


def test_keep_in_view_notes_cut_paths():
    fig = Figure()
    ax = fig.subplots()
    near, far = np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([[0.0, 0.0], [50.0, -3.0]])
    assert figures.keep_in_view(ax, [near, far]) == 0
    assert ax.get_xlim()[1] >= 50.0 and not ax.texts
    ax2 = fig.add_subplot(2, 1, 2)
    assert figures.keep_in_view(ax2, [near, far], focus=near) == 1
    assert ax2.get_xlim()[1] < 50.0
    assert "1 of 2 trajectories leave the axes" in ax2.texts[0].get_text()


def test_plane_safety_circles_at_closest_approach():
    t = np.linspace(0.0, 1.0, 11)
    a = np.column_stack([t, np.zeros_like(t)])
    b = np.column_stack([t, 0.1 + 1.6 * np.abs(t - 0.5)])  # closest at t = 0.5: distance 0.1
    fig = Figure()
    ax = fig.subplots()
    figures.plane(ax, [a, b], ["r1", "r2"], safety=0.4)
    circles = [p for p in ax.patches if isinstance(p, Circle)]
    assert len(circles) == 2 and all(c.get_radius() == pytest.approx(0.2) for c in circles)
    assert circles[1].center == pytest.approx((0.5, 0.1))
    assert any(s.startswith("d_min/2 = 0.2 m") for s in _legend_texts(fig))
    _check_conventions(fig)


def _fixed_time(N: int = 3, n: int = 2) -> FixedTimeResult:
    t = np.linspace(0.0, 2.0, 21)
    lead = np.column_stack([np.sin(t), np.cos(t)])[:, :n]
    x = lead[:, None, :] + np.exp(-3 * t)[:, None, None] * np.arange(1, N + 1)[None, :, None]
    u = np.tile(np.sign(np.sin(7 * t[:-1]))[:, None, None], (1, N, 1))
    meta = {"protocol": "double-integrator", "observer_time": 0.5, "settling_bound": 1.5, "label": "synthetic"}
    return FixedTimeResult.from_ode(t, x, lead, x.copy(), u, meta)


def test_fixed_time_plot_conventions():
    r = _fixed_time()
    fig = r.plot()
    assert len(fig.axes) == 2 * 2 + 1
    ylabels = [a.get_ylabel() for a in fig.axes]
    assert ylabels[0].endswith("(m)") and ylabels[1].endswith("(m/s)") and ylabels[-1].endswith("(m/s^2)")
    texts = _legend_texts(fig)
    assert "observer time $T_o$ = 0.50 s" in texts and "settling bound $T$ = 1.50 s" in texts
    u_lines = [ln for ln in fig.axes[-1].get_lines() if ln.get_label().startswith("follower")]
    assert len(u_lines) == 3 and all(ln.get_drawstyle() == "steps-post" for ln in u_lines)
    _check_conventions(fig)


def test_scenario_figures_follow_the_conventions():
    res = scenarios.run("thesis-ch3-compare", steps=40, progress=False)
    figs = scenarios.get("thesis-ch3-compare").figures(res)
    for fig in figs.values():
        _check_conventions(fig)
    zoomed = [a for a in figs["fig3_3_vs_3_4"].axes if "first 3 s" in a.get_ylabel()]
    assert len(zoomed) == 1 and zoomed[0].get_xlim() == pytest.approx((0.0, 3.0))
    res = scenarios.run("thesis-2.3.2", modes=["sampled"], t_final=1.5)
    for fig in scenarios.get("thesis-2.3.2").figures(res).values():
        _check_conventions(fig)
    res = scenarios.run("thesis-ch5-unicycle", t_final=1.0, variants=["10Hz-saturated"])
    figs = scenarios.get("thesis-ch5-unicycle").figures(res)
    for fig in figs.values():
        _check_conventions(fig)
    assert figs["fig5_13"].axes[0].get_aspect() == 1.0


def test_swap_figure_from_a_synthetic_team():
    from dmpc.controllers.nmpc.result import UnicycleResult
    from dmpc.scenarios.unicycle_swap import figures_swap

    K, N = 11, 2
    t = np.linspace(0.0, 1.0, K)
    x = np.zeros((K, N, 3))
    x[:, 0, 0], x[:, 1, 0] = -1 + t, 1 - t
    x[:, 1, 1] = 0.3
    x[:, 1, 2] = np.pi
    r = UnicycleResult(t=t, y=x[:, :, :2], u=np.ones((K - 1, N, 2)), du=np.zeros((K - 1, N, 2)),
                       status=np.full((K - 1, N), "ok"), solve_time=np.zeros((K - 1, N)),
                       iterations=np.zeros((K - 1, N), int), fallback=np.zeros((K - 1, N), bool),
                       graph_index=np.zeros(K - 1, int), T=0.1, x=x, meta={"d_safe": 0.6}, kind="unicycle-nmpc")  # fmt: skip
    figs = figures_swap({"avoidance": r})
    ax = figs["unicycle_swap_paths"].axes[0]
    assert len([p for p in ax.patches if isinstance(p, Circle)]) == N
    for fig in figs.values():
        _check_conventions(fig)
    assert isinstance(r, SimulationResult)
