"""Figure helpers for the reports: constrained layout everywhere, SI prefixes instead of offset
texts, phase markers on time axes, heat maps that print their values, and a layout check
(`layout_problems`) that the tests run on every figure a report makes.

matplotlib is the optional `report` extra; nothing here imports it before a figure is made.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .columns import INPUT_UNITS as COLUMN_UNITS
from .errors import InputError

DPI = 110
COLUMN_MEANING = {"E": "E", "c1": "c1", "c2": "c2", "gamma": "Poisson ratio", "density": "density",
                  "d": "depth", "tp": "t_push", "tk": "t_keep", "tr": "t_release", "dt": "dt",
                  "tolerance": "integrator tolerance", "dim": "dim", "nodes": "mesh", "integrator": "integrator",
                  "effects": "effects"}
_PREFIXES = ((1e9, "G"), (1e6, "M"), (1e3, "k"), (1.0, ""), (1e-3, "m"), (1e-6, "µ"), (1e-9, "n"), (1e-12, "p"),
             (1e-15, "f"), (1e-18, "a"))


def pyplot():
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("report", "needs matplotlib: pip install 'rheobatch[report]'") from None
    return plt


def figure(nrows: int = 1, ncols: int = 1, size=(7.0, 4.0), **kw):
    """(fig, axes) with constrained layout, which keeps every label inside the figure."""
    plt = pyplot()
    return plt.subplots(nrows, ncols, figsize=size, dpi=DPI, layout="constrained", squeeze=False, **kw)


# called as hook(fig, path) after each figure is written and before it is closed (tests inspect
# every figure a report makes through it)
SAVE_HOOKS: list = []


def save(fig, path: Path) -> list[str]:
    """Write the PNG at the figure's own dpi (the layout was solved for it), close it, and return
    its layout problems (texts outside the figure or on top of each other; [] when readable),
    checked on the drawing just written."""
    fig.savefig(path, dpi=DPI)
    problems = layout_problems(fig, draw=False)
    for hook in SAVE_HOOKS:
        hook(fig, Path(path))
    pyplot().close(fig)
    return problems


def si_scale(values, unit: str) -> tuple[float, str]:
    """(factor, prefixed unit) so that values / factor lie in [1, 1000): plots say "µN" on the
    axis label instead of a "1e-6" offset text beside the title."""
    v = np.asarray(values, float)
    v = np.abs(v[np.isfinite(v)])
    m = float(v.max()) if v.size else 0.0
    if m == 0.0 or unit in ("-", ""):
        return 1.0, unit
    for f, p in _PREFIXES:
        if m >= f * (1 - 1e-12):
            return f, p + unit
    return _PREFIXES[-1][0], _PREFIXES[-1][1] + unit


def mark_phases(ax, phases: list, t_end: float | None = None) -> None:
    """Dotted lines at the phase boundaries and each phase's name at the top of its span."""
    import matplotlib.transforms as mtransforms
    if not phases:
        return
    trans = mtransforms.blended_transform_factory(ax.transData, ax.transAxes)
    for i, p in enumerate(phases):
        t0 = float(p["t0"])
        t1 = t0 + float(p["duration"])
        if i > 0:
            ax.axvline(t0, color="0.45", ls=":", lw=0.9, zorder=0)
        if t_end is not None:
            t1 = min(t1, t_end)
        ax.text(0.5 * (t0 + t1), 0.97, p["name"], transform=trans, ha="center", va="top", fontsize=7,
                color="0.3", bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))


def axis_label(col: str) -> str:
    """"E [Pa]" for a sweep column; names without a unit say what they are."""
    name = COLUMN_MEANING.get(col, col)
    unit = COLUMN_UNITS.get(col)
    return f"{name} [{unit}]" if unit else name


def tick_text(v) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{v:.3g}"
    if isinstance(v, str) and v.startswith("{"):  # effects JSON: the switched-on effects
        import json
        try:
            d = json.loads(v)
            return "+".join(k for k, x in sorted(d.items()) if x is True) or "none"
        except ValueError:
            return v
    return str(v)


def heatmap(ax, fig, table, xlabel: str, ylabel: str, clabel: str, floor: float = 1e-16, vrange=None):
    """log10 colour map of a (rows = y values, columns = x values) table with each cell's value
    printed in it (a colour scale alone cannot be read to a digit).  vrange: (lo, hi) of the
    colour scale in log10, shared by panels that are to be compared."""
    a = table.to_numpy(float)
    shown = np.log10(np.maximum(np.abs(a), floor))
    lo, hi = vrange if vrange is not None else (np.nanmin(shown), np.nanmax(shown))
    im = ax.imshow(shown, origin="lower", aspect="auto", cmap="viridis", vmin=lo, vmax=hi)
    ny, nx = a.shape
    size = 7 if max(nx, ny) <= 6 else 6 if max(nx, ny) <= 10 else 5
    mid = 0.5 * (lo + hi)
    for i in range(ny):
        for j in range(nx):
            v = a[i, j]
            txt = "-" if not np.isfinite(v) else ("0" if v == 0 else f"{v:.1e}")
            ax.text(j, i, txt, ha="center", va="center", fontsize=size,
                    color="white" if np.isfinite(shown[i, j]) and shown[i, j] < mid else "black")
    ax.set_xticks(range(nx), [tick_text(v) for v in table.columns], rotation=45 if nx > 3 else 0, fontsize=7,
                  ha="right" if nx > 3 else "center")
    ax.set_yticks(range(ny), [tick_text(v) for v in table.index], fontsize=7)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    fig.colorbar(im, ax=ax, label=clabel)
    return im


# ------------------------------------------------------------------ layout check
def _drawn_texts(fig):
    """(label, Text) of every text the figure draws: titles, labels, offset texts, legend
    entries, annotations, colorbar labels and the tick labels of ticks inside the view."""
    import matplotlib.text as mtext
    ticklabels = set()
    drawn = set()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            span = max(hi - lo, 1e-300)
            for tick in [*axis.get_major_ticks(), *axis.get_minor_ticks()]:
                for lab in (tick.label1, tick.label2):
                    ticklabels.add(id(lab))
                loc = tick.get_loc()
                if loc is not None and lo - 1e-9 * span <= loc <= hi + 1e-9 * span:
                    drawn.update((id(tick.label1), id(tick.label2)))
    out = []
    for t in fig.findobj(mtext.Text):
        if not t.get_visible() or not t.get_text().strip():
            continue
        if id(t) in ticklabels and id(t) not in drawn:
            continue
        if t.axes is not None and not t.axes.get_visible():
            continue
        out.append((t.get_text(), t))
    return out


def layout_problems(fig, draw: bool = True) -> list[str]:
    """Texts that stick out of the figure or overlap another text, one line each ([] when the
    figure is readable).  draw: draw it first (the layout is solved at draw time); False
    reuses the last drawing (just after savefig)."""
    if draw:
        if not hasattr(fig.canvas, "get_renderer"):  # a closed figure keeps only a base canvas
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            FigureCanvasAgg(fig)
        fig.canvas.draw()
    r = fig.canvas.get_renderer()
    W, H = fig.bbox.width, fig.bbox.height
    boxes = []
    problems = []
    for label, t in _drawn_texts(fig):
        bb = t.get_window_extent(r)
        if bb.x0 < -0.5 or bb.y0 < -0.5 or bb.x1 > W + 0.5 or bb.y1 > H + 0.5:
            problems.append(f"{label!r} lies outside the figure ({bb.x0:.0f}..{bb.x1:.0f} x {bb.y0:.0f}..{bb.y1:.0f}"
                            f" px in {W:.0f} x {H:.0f})")
        boxes.append((label, bb))
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            (la, a), (lb, b) = boxes[i], boxes[j]
            # overlap by more than a pixel: touching glyph boxes are not a clash
            if min(a.x1, b.x1) - max(a.x0, b.x0) > 1 and min(a.y1, b.y1) - max(a.y0, b.y0) > 1:
                problems.append(f"{la!r} overlaps {lb!r}")
    return problems
