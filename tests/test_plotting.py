from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure

import dmpc
from dmpc import graphs, models
from dmpc.plotting import plot_comparison, plot_run

TOPO = graphs.thesis_ch3_switching()


def _run(model, x0, steps=60, Hp=6, **options):
    mpc = dmpc.CondensedMPC(model, Hp=Hp, Hu=2)
    return dmpc.simulate(mpc, graphs.periodic(TOPO), x0, steps, dmpc.TeamOptions(**options), progress=False)


@pytest.fixture(scope="module")
def si():
    return _run(models.single_integrator(0.1), [[50], [-35], [60], [-200]])


@pytest.fixture(scope="module")
def di():
    return _run(models.double_integrator(0.1, output="state"), [[10, 0], [0, 0], [-2, 0], [6, 0]])


def _agent_lines(ax):
    return [ln for ln in ax.get_lines() if ln.get_label().startswith("agent")]


def test_plot_run_single_integrator(si, tmp_path):
    fig = plot_run(si)
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 2  # x and u
    for ax in fig.axes:
        assert len(_agent_lines(ax)) == 4
    np.testing.assert_allclose(_agent_lines(fig.axes[0])[3].get_ydata(), si.x[:, 3, 0])
    path = tmp_path / "si.png"
    fig.savefig(path)
    assert path.stat().st_size > 1000 and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_run_double_integrator_and_consensus_marker(di):
    fig = plot_run(di, tol=6.0)
    assert len(fig.axes) == 3  # position, velocity, input
    marked = [ln for ln in fig.axes[0].get_lines() if ln.get_label().startswith("consensus")]
    assert len(marked) == 1
    fig = plot_run(di, components=[0], show_input=False, mark_consensus=False)
    assert len(fig.axes) == 1 and len(fig.axes[0].get_lines()) == 4


def test_plot_run_into_given_axes_and_bad_axes(di):
    fig = Figure()
    axes = fig.subplots(3, 1)
    assert plot_run(di, ax=list(axes)) is fig
    with pytest.raises(ValueError, match="ax must hold 3 axes"):
        plot_run(di, ax=axes[0])
    with pytest.raises(ValueError, match="labels"):
        plot_run(di, labels=["a", "b"])


def test_leader_is_dashed():
    leader = np.array([3.0, 0.0])
    r = _run(models.double_integrator(0.1), [[10, 0], [0, 0], [-2, 0], [6, 0]], leader=leader, pinning=[1, 0, 0, 0])
    fig = plot_run(r)
    lead = [ln for ln in fig.axes[0].get_lines() if ln.get_label() == "leader"]
    assert len(lead) == 1 and lead[0].get_linestyle() == "--"
    np.testing.assert_allclose(lead[0].get_ydata(), 3.0)


def test_plot_comparison_grid(si, tmp_path):
    other = _run(models.single_integrator(0.1), [[50], [-35], [60], [-200]], Hp=3)
    fig = plot_comparison({"Hp=6": si, "Hp=3": other}, title="cmp")
    assert len(fig.axes) == 4  # 2 rows x 2 columns
    assert fig.axes[0].get_title().startswith("(a)")
    for ax in fig.axes:
        assert len(_agent_lines(ax)) == 4
    fig.savefig(tmp_path / "cmp.png")
    assert (tmp_path / "cmp.png").exists()
    assert len(plot_comparison({"a": si}, show_states=False).axes) == 1
    with pytest.raises(ValueError):
        plot_comparison({})


def test_result_plot_method_uses_plot_run(si):
    assert len(si.plot(show_input=False).axes) == 1
