"""Thesis-style figures of closed-loop runs.

Figures are built as :class:`matplotlib.figure.Figure` objects without
:mod:`matplotlib.pyplot`, so nothing here changes the global backend or the
pyplot state: the functions work headless (``fig.savefig("x.png")``) and in
notebooks (a returned ``Figure`` is displayed by Jupyter).

>>> fig = plot_run(result)                      # doctest: +SKIP
>>> fig.savefig("run.png")                      # doctest: +SKIP
>>> fig = plot_comparison({"Hp=3": r3, "Hp=9": r9})  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from .errors import ParameterError

__all__ = ["default_tolerance", "panel_names", "plot_comparison", "plot_run"]


def _components(result: Any, components: object) -> list[int]:
    n = result.x.shape[2]
    if components is None:
        return list(range(n))
    idx = [int(c) for c in np.atleast_1d(np.asarray(components, dtype=int))]
    if not idx or min(idx) < 0 or max(idx) >= n:
        raise ParameterError(f"components must index the {n} state components, got {components!r}")
    return idx


def _consensus_components(result: Any) -> list[int] | None:
    comps = result.meta.get("consensus_components")
    return None if comps is None else [int(c) for c in np.atleast_1d(comps)]


def default_tolerance(result: Any) -> float:
    """Return the consensus tolerance of a run.

    ``meta["tol"]`` when the run recorded one, otherwise 1% of the initial
    spread over ``meta["consensus_components"]`` (all components if absent).

    Parameters
    ----------
    result : SimulationResult

    Returns
    -------
    float
        Absolute tolerance in state units (``> 0``).
    """
    tol = result.meta.get("tol")
    if tol:
        return float(tol)
    measure = result.tracking_error if result.leader is not None else result.spread
    return 0.01 * max(float(measure(_consensus_components(result))[0]), 1e-12)


def _consensus_time(result: Any, tol: float | None) -> float:
    tol = default_tolerance(result) if tol is None else float(tol)
    measure = "tracking" if result.leader is not None else "spread"
    return result.consensus_time(tol, _consensus_components(result), measure)


def panel_names(result: Any, components: object = None, show_input: bool = True) -> list[str]:
    """Return the y-axis labels of the panels :func:`plot_run` draws, top to bottom.

    Parameters
    ----------
    result : SimulationResult
    components : sequence of int, optional
        State components shown (all by default).
    show_input : bool
        Whether the input panels are included.

    Returns
    -------
    list of str
        ``x`` (or ``x_1``, ``x_2``...) for states, ``u`` (or ``u_1``...) for inputs.
    """
    return _panel_names(result, _components(result, components), show_input)


def _panel_names(result: Any, comps: list[int], show_input: bool) -> list[str]:
    n, m = result.x.shape[2], result.u.shape[2]
    names = [f"$x_{{{c + 1}}}$" if n > 1 else "$x$" for c in comps]
    if show_input:
        names += [f"$u_{{{c + 1}}}$" if m > 1 else "$u$" for c in range(m)]
    return names


def _draw(
    axes: Sequence[Axes],
    result: Any,
    comps: list[int],
    show_input: bool,
    labels: Sequence[str] | None,
    tol: float | None,
    mark_consensus: bool,
    legend: bool,
) -> None:
    N, m = result.x.shape[1], result.u.shape[2]
    if labels is None:
        labels = [f"agent {i + 1}" for i in range(N)]
    elif len(labels) != N:
        raise ParameterError(f"labels must name the {N} agents, got {len(labels)} labels")
    t = result.t
    names = _panel_names(result, comps, show_input)
    panels: list[tuple[Axes, np.ndarray, np.ndarray | None, np.ndarray]] = []
    for ax, c in zip(axes, comps, strict=False):
        lead = None if result.leader is None else result.leader[:, c]
        panels.append((ax, result.x[:, :, c], lead, t))
    if show_input:
        # Inputs are held over each sampling interval: draw them as steps.
        tu = np.append(t[:-1], t[-1])
        for ax, c in zip(axes[len(comps) :], range(m), strict=False):
            u = result.u[:, :, c]
            panels.append((ax, np.vstack([u, u[-1:]]) if u.shape[0] else u, None, tu))
    tc = _consensus_time(result, tol) if mark_consensus else float("inf")
    for k, (ax, data, lead, tt) in enumerate(panels):
        is_input = k >= len(comps)
        for i in range(N):
            if is_input:
                ax.step(tt, data[:, i], where="post", lw=1.2, label=labels[i])
            else:
                ax.plot(tt, data[:, i], lw=1.4, label=labels[i])
        if lead is not None:
            ax.plot(tt, lead, "k--", lw=1.2, label="leader")
        if np.isfinite(tc):
            ax.axvline(tc, color="0.4", ls=":", lw=1.0, label=f"consensus {tc:.1f} s")
        ax.set_ylabel(names[k])
        ax.grid(True, alpha=0.3)
        ax.set_xlim(tt[0], tt[-1])
    axes[len(panels) - 1].set_xlabel("time (s)")
    if legend:
        axes[0].legend(loc="best", fontsize="small", ncol=2)


def plot_run(
    result: Any,
    components: object = None,
    labels: Sequence[str] | None = None,
    ax: Axes | Sequence[Axes] | None = None,
    title: str | None = None,
    *,
    show_input: bool = True,
    tol: float | None = None,
    mark_consensus: bool = True,
    legend: bool = True,
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """Draw one run: a panel per state component and per input, one line per agent.

    The leader (leader-follower runs) is drawn dashed; the consensus time is
    marked by a dotted vertical line when it is finite.

    Parameters
    ----------
    result : SimulationResult
        States ``x`` (steps+1, N, n) and inputs ``u`` (steps, N, m).
    components : sequence of int, optional
        State components to draw (all ``n`` by default).
    labels : sequence of str, optional
        One legend entry per agent (default ``agent 1 .. agent N``).
    ax : Axes or sequence of Axes, optional
        Axes to draw into, one per panel (``len(components) + m`` with inputs);
        default: a new figure with the panels stacked vertically.
    title : str, optional
        Figure title (default ``meta["label"]``).
    show_input : bool
        Draw the input panels.
    tol : float, optional
        Consensus tolerance (default :func:`default_tolerance`).
    mark_consensus : bool
        Draw the consensus-time marker.
    legend : bool
        Draw the legend in the first panel.
    figsize : (float, float), optional
        Size of a new figure in inches.

    Returns
    -------
    matplotlib.figure.Figure
        The figure holding the panels.

    Raises
    ------
    ParameterError
        Bad ``components``, ``labels`` or a wrong number of ``ax``.
    """
    comps = _components(result, components)
    n_panels = len(comps) + (result.u.shape[2] if show_input else 0)
    if n_panels == 0:
        raise ParameterError("nothing to draw: no state components and show_input=False")
    if ax is None:
        fig = Figure(figsize=figsize or (7.0, 2.2 * n_panels + 0.6), layout="constrained")
        axes = list(np.atleast_1d(fig.subplots(n_panels, 1, sharex=True)))
    else:
        axes = [ax] if isinstance(ax, Axes) else list(ax)
        if len(axes) != n_panels:
            raise ParameterError(f"ax must hold {n_panels} axes (one per panel), got {len(axes)}")
        fig = axes[0].get_figure()
    _draw(axes, result, comps, show_input, labels, tol, mark_consensus, legend)
    heading = result.meta.get("label", "") if title is None else title
    if heading and ax is None:
        fig.suptitle(heading)
    elif heading:
        axes[0].set_title(heading)
    return fig


def plot_comparison(
    results: Mapping[str, Any],
    components: object = None,
    labels: Sequence[str] | None = None,
    title: str | None = None,
    *,
    show_input: bool = True,
    show_states: bool = True,
    tol: float | None = None,
    mark_consensus: bool = True,
    sharey: bool = True,
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """Draw several runs side by side (thesis Fig. 3.2 a/b/c, Figs. 3.3 vs 3.4).

    One column per run, one row per panel of :func:`plot_run`; rows share
    their y-axis so the runs can be compared at a glance.

    Parameters
    ----------
    results : mapping of str to SimulationResult
        Column title -> run; all runs must have the same ``n`` and ``m``.
    components : sequence of int, optional
        State components to draw (all by default).
    labels : sequence of str, optional
        Agent names for the legend.
    title : str, optional
        Figure title.
    show_input, show_states : bool
        Include the input rows / the state rows.
    tol : float, optional
        Consensus tolerance for the markers (default: per run,
        :func:`default_tolerance`).
    mark_consensus : bool
        Draw the consensus-time markers.
    sharey : bool
        Share the y-axis along each row.
    figsize : (float, float), optional
        Figure size in inches.

    Returns
    -------
    matplotlib.figure.Figure
        Figure with ``rows x len(results)`` axes.

    Raises
    ------
    ParameterError
        Empty ``results``, runs of different dimensions, or nothing to draw.
    """
    if not results:
        raise ParameterError("results must hold at least one run")
    runs = list(results.values())
    shapes = {(r.x.shape[1:], r.u.shape[2]) for r in runs}
    if len(shapes) != 1:
        raise ParameterError(f"results must share (N, n) and m to be compared, got {sorted(shapes)}")
    first = runs[0]
    comps = _components(first, components) if show_states else []
    n_rows = len(comps) + (first.u.shape[2] if show_input else 0)
    if n_rows == 0:
        raise ParameterError("nothing to draw: show_states=False and show_input=False")
    cols = len(runs)
    fig = Figure(figsize=figsize or (3.6 * cols + 0.8, 2.2 * n_rows + 0.8), layout="constrained")
    grid = np.asarray(fig.subplots(n_rows, cols, sharex="col", sharey="row" if sharey else False, squeeze=False))
    for c, (name, res) in enumerate(results.items()):
        _draw(list(grid[:, c]), res, comps, show_input, labels, tol, mark_consensus, legend=(c == 0))
        grid[0, c].set_title(f"({chr(ord('a') + c)}) {name}" if cols > 1 else name)
        if c > 0:
            for a in grid[:, c]:
                a.set_ylabel("")
    if title:
        fig.suptitle(title)
    return fig
