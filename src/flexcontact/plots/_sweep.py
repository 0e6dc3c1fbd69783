"""The figure of a parameter study: one metric against one parameter."""

from __future__ import annotations

import re

import numpy as np

from .._errors import ConfigError
from ._common import log_y, subplots

_INDEXED = re.compile(r"^(?P<name>[A-Za-z_][A-Za-z0-9_.]*)\[(?P<index>-?\d+)\]$")


def column_values(df, expr: str) -> np.ndarray:
    """Values of ``expr``: a column name, or ``name[i]`` for element i of a list column
    (e.g. ``tr_H[2]``: H of the third transition; NaN where a run has fewer)."""
    m = _INDEXED.match(expr)
    name, index = (m["name"], int(m["index"])) if m else (expr, None)
    if name not in df.columns:
        raise ConfigError(f"no column {name!r} in the results; available: "
                          f"{', '.join(map(str, df.columns))}")
    col = df[name]
    if index is None:
        values = col.tolist()
        if any(isinstance(v, (list, tuple, np.ndarray)) for v in values):
            raise ConfigError(f"column {name!r} holds a list per run; pick an element, "
                              f"e.g. {name}[0]")
    else:
        values = []
        for v in col.tolist():
            seq = list(v) if isinstance(v, (list, tuple, np.ndarray)) else []
            ok = -len(seq) <= index < len(seq)
            values.append(seq[index] if ok else np.nan)
    try:
        return np.asarray([np.nan if v is None else v for v in values], dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"column {expr!r} is not numeric") from None


def figure_sweep(df, x: str, y: str, *, by: str | None = None, logx: bool = False,
                 logy: bool = False):
    """``y`` against ``x`` (``column_values`` expressions), one line per value of ``by``,
    for the rows of ``df`` (a results table, one row per run). Points of a grid axis are
    joined; scattered samples are drawn as points."""
    xs, ys = column_values(df, x), column_values(df, y)
    groups = [(None, np.ones(len(df), bool))]
    if by is not None:
        keys = column_values(df, by)
        groups = [(k, keys == k) for k in np.unique(keys[~np.isnan(keys)])]
    fig, ax = subplots(figsize=(6, 4))
    for key, sel in groups:
        order = np.argsort(xs[sel], kind="stable")
        xv, yv = xs[sel][order], ys[sel][order]
        distinct = np.unique(xv).size
        line = distinct == xv.size and distinct <= 50
        ax.plot(xv, yv, "o-" if line else "o", markersize=6 if line else 3,
                alpha=1.0 if line else 0.6, label=None if key is None else f"{by} = {key:g}")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    if logx:
        ax.set_xscale("log")
    if logy:
        log_y(ax)
    if by is not None:
        ax.legend(loc="upper right")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{y} vs {x} ({len(df)} runs)")
    return fig
