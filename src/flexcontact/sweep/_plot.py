"""``plot-sweep``: one metric against one parameter, from a results store, as a PNG
(drawn by ``flexcontact.plots.figure_sweep``)."""

from __future__ import annotations

import re
from pathlib import Path

from .._checks import ConfigError
from ..plots import column_values, figure_sweep, save_figure
from ._store import read_store

__all__ = ["column_values", "plot_sweep"]


def plot_sweep(out, x: str, y: str, *, by: str | None = None, path=None, logx: bool = False,
               logy: bool = False) -> Path:
    """Plot ``y`` against ``x`` (one line per value of ``by``) for the runs with status ok;
    writes the PNG atomically (default ``OUT/plot-<y>-vs-<x>.png``) and returns its path."""
    df = read_store(out)
    ok = df[df["status"] == "ok"] if "status" in df.columns else df
    if ok.empty:
        raise ConfigError(f"{out}: no run with status ok to plot")
    fig = figure_sweep(ok, x, y, by=by, logx=logx, logy=logy)
    safe = lambda s: re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("_")  # noqa: E731
    path = Path(path) if path is not None else Path(out) / f"plot-{safe(y)}-vs-{safe(x)}.png"
    save_figure(fig, path)
    return path
