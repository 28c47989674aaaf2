"""Checks every saved figure meets: big enough to read, nothing drawn off the canvas, a legend or a key."""

from __future__ import annotations

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.legend import Legend

#: Smallest side of a saved figure, in pixels.
MIN_PIXELS = 400


def figure_problems(fig: Figure, dpi: float, min_pixels: int = MIN_PIXELS, need_key: bool = True) -> list[str]:
    """Return what is wrong with ``fig`` saved at ``dpi`` (an empty list: nothing).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure, as it will be saved (its layout engine runs on the draw).
    dpi : float
        The resolution it is saved at.
    min_pixels : int
        Smallest width and height in pixels.
    need_key : bool
        Whether a legend or a colour bar must say what the marks mean.
    """
    problems = []
    w, h = fig.get_size_inches() * dpi
    if min(w, h) < min_pixels - 0.5:
        problems.append(f"{w:.0f} x {h:.0f} px: a side below {min_pixels} px")
    fig.set_dpi(dpi)
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()  # as savefig draws it: the layout engine runs
    renderer = canvas.get_renderer()
    area = fig.bbox

    def outside(box) -> bool:
        return box.x0 < area.x0 - 1 or box.y0 < area.y0 - 1 or box.x1 > area.x1 + 1 or box.y1 > area.y1 + 1

    # what is drawn: each axes with its title, labels, visible tick labels and legend; the figure's own texts
    for ax in fig.axes:
        box = ax.get_tightbbox(renderer)
        if box is not None and outside(box):
            what = ax.get_title() or ax.get_ylabel() or ax.get_xlabel() or "an axes"
            problems.append(f"{what!r} (its axes, title, labels or legend) is drawn outside the canvas")
    for artist in [*set(fig.findobj(Legend)), *fig.texts]:  # every legend, also one added as an artist
        if artist.get_visible() and outside(artist.get_window_extent(renderer)):
            problems.append(f"{artist!r} is drawn outside the canvas")
    if need_key:
        legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
        colorbars = [ax for ax in fig.axes if getattr(ax, "_colorbar", None) is not None]
        if not legends and not colorbars:
            problems.append("no legend and no colour bar: nothing says what the marks mean")
    return problems
