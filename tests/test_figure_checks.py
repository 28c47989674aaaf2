"""The figures of the sweep and of the benchmark report: at least 400 px a side, nothing off the canvas, a key."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from figure_checks import figure_problems
from matplotlib.figure import Figure
from matplotlib.legend import Legend

from solvers.bench import report

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "horizon_sweep.py"


def _sweep_module():
    if "horizon_sweep" not in sys.modules:
        spec = importlib.util.spec_from_file_location("horizon_sweep", SCRIPT)
        module = importlib.util.module_from_spec(spec)
        sys.modules["horizon_sweep"] = module
        spec.loader.exec_module(module)
    return sys.modules["horizon_sweep"]


def test_the_checks_catch_what_they_are_for():
    fig = Figure(figsize=(2.5, 2.3))  # the --quick heatmaps' old size: 275 x 253 px at 110 dpi
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1])
    ax.set_title("a title far too long for so small a figure, clipped at both ends of the canvas")
    problems = figure_problems(fig, dpi=110)
    assert any("below 400 px" in p for p in problems)
    assert any("outside the canvas" in p for p in problems)
    assert any("no legend" in p for p in problems)
    wide = Figure(figsize=(6, 4), layout="constrained")
    ax = wide.subplots()
    ax.plot([0, 1], [0, 1], label="a label")
    ax.add_artist(ax.legend(loc="upper left", bbox_to_anchor=(1.3, 1.0)))  # the layout does not see it
    assert any("outside the canvas" in p for p in figure_problems(wide, dpi=110))


def _sweep_rows(hps=(3, 6), hus=(1, 2)):
    return [{"Hp": hp, "Hu": hu, "settling_time_s": float("inf") if hp == 3 and hu == 2 else 0.1 * hp * hu}
            for hp in hps for hu in hus if hu <= hp]  # fmt: skip


def test_the_quick_sweep_heatmap_is_readable():
    title = ("double integrator (positions): settling time [s]\n"
             "T=0.1 s, dwell=1, periodic, tol=1% of initial spread")  # fmt: skip
    fig = _sweep_module().heatmap(_sweep_rows(), "settling_time_s", title)
    assert figure_problems(fig, dpi=110) == []


def test_the_full_sweep_heatmap_is_readable():
    fig = _sweep_module().heatmap(_sweep_rows(hps=range(2, 21), hus=range(1, 11)), "settling_time_s", "settling")
    assert figure_problems(fig, dpi=110) == []


def test_the_accuracy_figure_has_a_legend_and_no_pile_of_labels():
    solvers = ["daqp", "osqp", "qpsolvers:quadprog", "qpsolvers:clarabel", "qpsolvers:highs", "explicit"]
    summary = [{"solver": s, "preset": p, "median_wall_us": 10.0 * (1 + i) * (1 + j), "max_first_move_error": 10.0 ** -(3 + 3 * j)}
               for i, s in enumerate(solvers) for j, p in enumerate(("low", "mid", "high"))]  # fmt: skip
    fig = report.accuracy_figure(summary)
    assert figure_problems(fig, dpi=110) == []
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert texts == [], texts  # each point is keyed by the legend, not labelled where it lies
    labels = {t.get_text() for leg in fig.findobj(Legend) for t in leg.get_texts()}
    assert set(solvers) <= labels and {"low", "mid", "high"} <= {lab.split()[0] for lab in labels}
