"""What the figures share: saving, the shading of the controller's modes, the plane of
the end effector with its constraints and desired circle, the rounds of a periodic task."""

from __future__ import annotations

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.ticker import LogFormatter, NullFormatter

from .._files import atomic_path
from .._modes import MODE_SHORT_LABELS

__all__ = ["MODE_NAMES", "circle_points", "colormap", "save_figure", "subplots"]

#: Legend of the shading of the modes (``flexcontact.control.MODE``), in mode order.
MODE_NAMES = [MODE_SHORT_LABELS[m] for m in sorted(MODE_SHORT_LABELS)]

#: Colour of each mode in the task figure (None: not shaded): the transition before its
#: first impact, after it, the constrained phase, the release.
TASK_MODE_COLOURS = {0: None, 1: "tab:orange", 2: "tab:red", 3: "tab:green", 4: "tab:purple"}


def subplots(nrows=1, ncols=1, **kw):
    """A new figure and its axes, as ``matplotlib.pyplot.subplots`` returns them, without
    pyplot: the figure belongs to no global state (nothing to close, safe in threads) and
    is drawn with Agg; ``figsize`` goes to the figure, the rest to ``Figure.subplots``.

    The figure gets its Agg canvas here: without one, every text extent (legends, tight
    layout, ``bbox_inches="tight"``) would draw the whole figure to find a renderer."""
    fig = Figure(figsize=kw.pop("figsize", None))
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kw)


def log_y(ax) -> None:
    """A log scale on the y axis, its ticks labelled in plain text ("1e-08"): the default
    labels are mathtext, whose first parse in a process costs about 0.1 s a figure."""
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(LogFormatter())
    ax.yaxis.set_minor_formatter(NullFormatter())


def colormap(name: str):
    """A Matplotlib colormap by name."""
    return matplotlib.colormaps[name]


#: zlib's level for the PNG files: 1 writes them in about a third of the time of the
#: default 6 (0.08 against 0.03 s for the task figure of paper-8.1), 10-15 % larger.
PNG_COMPRESS_LEVEL = 1


def save_figure(fig, path, crop: bool = True) -> None:
    """Save a figure as PNG (120 dpi) atomically (a figure made with pyplot stays open in
    pyplot: close it there). ``crop``: the figure's box cut to what is drawn
    (``bbox_inches="tight"``: text placed outside the figure, such as ``add_note``'s, is
    kept). False saves the figure's own box, for a figure laid out by ``tight_layout``
    with nothing outside its axes (the cut costs a layout pass of its own); a figure
    with text or legends of its own is cut all the same."""
    cut = crop or bool(fig.texts) or bool(fig.legends)
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=120, format="png", bbox_inches="tight" if cut else None,
                    pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})


def phase_spans(t, phase):
    """(start time, end time, index of the first point) of every run of equal ``phase``."""
    t, phase = np.asarray(t), np.asarray(phase)
    if phase.size == 0:
        return []
    starts = np.r_[0, np.flatnonzero(phase[1:] != phase[:-1]) + 1]
    ends = np.r_[starts[1:] - 1, phase.size - 1]
    return [(t[a], t[b], int(a)) for a, b in zip(starts, ends, strict=True)]


def shade_spans(ax, spans, alpha):
    """Vertical bands over the whole height of ``ax``: ``spans`` = [(start, end, colour)]
    (time, time, a Matplotlib colour), drawn as one collection (one ``axvspan`` each would
    cost a patch and a limits update apiece)."""
    if not spans:
        return
    boxes = [[(lo, 0.0), (hi, 0.0), (hi, 1.0), (lo, 1.0)] for lo, hi, _ in spans]
    ax.add_collection(PolyCollection(boxes, facecolors=[c for _, _, c in spans], alpha=alpha,
                                     linewidths=0, transform=ax.get_xaxis_transform(),
                                     zorder=0.5), autolim=False)


def circle_points(path, t) -> np.ndarray:
    """The points of a ``Circle`` summary (``Scenario.meta()["task"]["tip_path"]``:
    ``centre``, ``radius``, ``period``, ``phase``) at the times ``t``, shape ``(len(t), 2)``."""
    a = 2 * np.pi * np.asarray(t) / path["period"] + path["phase"]
    c = np.asarray(path["centre"], float)
    return np.stack([c[0] + path["radius"] * np.cos(a), c[1] + path["radius"] * np.sin(a)],
                    axis=1)


def draw_circle(ax, path, **kw):
    """The whole circle of a ``Circle`` summary, dashed grey (nothing for None or another
    kind of path)."""
    if path is None or path.get("type") != "Circle":
        return
    th = np.linspace(0, 2 * np.pi, 400)
    c = np.asarray(path["centre"], float)
    ax.plot(c[0] + path["radius"] * np.cos(th), c[1] + path["radius"] * np.sin(th), "--",
            color="tab:gray", lw=1, **kw)


def draw_constraints(ax, wall_x=None):
    """The floor y = 0 and (``wall_x`` not None) the wall x = wall_x, the forbidden side
    grey."""
    ax.axhline(0.0, color="k", lw=1.2)
    ax.fill_between([-0.2, 1.3], -0.6, 0.0, color="0.85", zorder=0)
    if wall_x is not None:
        ax.axvline(wall_x, color="k", lw=1.2)
        ax.fill_betweenx([-0.6, 0.9], wall_x, 1.3, color="0.85", zorder=0)


def plane_axes(ax, title, wall_x=None):
    """The (x, y) plane of the report's figures, with its constraints."""
    draw_constraints(ax, wall_x)
    ax.set(xlabel="x (m)", ylabel="y (m)", title=title, xlim=(0.0, 1.0), ylim=(-0.15, 0.85),
           aspect="equal")


def round_mask(t, period, k=1):
    """The points of round ``k`` (1-based) of a task of ``period`` s."""
    return (t >= (k - 1) * period) & (t <= k * period)


def add_note(fig, note):
    """A red note below the figure (a failed or shortened run); nothing for None."""
    if note:
        fig.text(0.5, -0.02, note, ha="center", va="top", fontsize=8, color="tab:red")


def record(run, name) -> np.ndarray:
    """A controller record of a run (``run.traj.records[name]``) as a NumPy array."""
    return np.asarray(run.traj.records[name])


def tip_path_of(run):
    """The run's desired tip path summary from its run context, or None."""
    return ((run.traj.meta or {}).get("task") or {}).get("tip_path")


def wall_of(run):
    """The wall's x of a run of the two-constraint task (parameter ``wall_x``), or None."""
    return ((run.traj.meta or {}).get("params") or {}).get("wall_x")
