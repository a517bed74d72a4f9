"""The report of a sweep: bias heat maps per estimator (zero-noise rows), then the noise section."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from .. import figures as fg
from ..columns import AXIS_COLUMNS, INPUT_COLUMNS, NOISE_COLUMNS, PARAMS
from ..errors import InputError
from .doc import _Doc
from .noise import _noise



def _grid_columns(folder: Path, df: pd.DataFrame) -> list[str]:
    """The result columns of the grid axes, in the spec's order, then any other input column
    that varies."""
    cols = []
    try:
        axes = json.loads((folder / "spec.json").read_text())["spec"].get("grid", {}).get("axes", {})
    except (OSError, ValueError, KeyError, AttributeError):
        axes = {}
    for name in axes:
        c = AXIS_COLUMNS.get(name.split(".")[-1])
        if c and c in df and c not in cols:
            cols.append(c)
    cols += [c for c in INPUT_COLUMNS if c in df and c not in cols]
    return [c for c in cols if df[c].nunique(dropna=False) > 1]


def _clean(df: pd.DataFrame) -> pd.DataFrame:
    """Rows without noise (and every sample kept)."""
    sel = np.ones(len(df), bool)
    for c in NOISE_COLUMNS:
        if c in df:
            sel &= (df[c] == (1 if c == "sample_every" else 0)).to_numpy()
    return df[sel]


def _sweep(folder: Path, doc: _Doc):
    from ..sweep.chunks import read_results
    df = read_results(folder)  # only the chunks the sweep's manifest vouches for
    if "status" not in df:
        raise InputError("DIR", f"{folder} holds no finished chunk of its sweep yet")
    ok = df[df.status == "ok"]
    n_imp = int((df.status == "implausible").sum())
    expected = expected_rows(folder)
    if expected is not None and len(df) < expected:
        doc.add(f"**This sweep is incomplete ({len(df)} of {expected} rows)**: rerun the same command to finish it; "
                "the figures below show the rows so far.", "")
    doc.add(f"{len(df)} rows, {len(ok)} ok, {len(df) - len(ok) - n_imp} failed, {n_imp} implausible.")
    if df.attrs.get("skipped"):
        n = df.attrs["skipped"]
        doc.add("", f"{n} entr{'y' if n == 1 else 'ies'} in results/ {'was' if n == 1 else 'were'} not read: not "
                f"{'a chunk' if n == 1 else 'chunks'} this sweep's manifest vouches for.")
    varying = _grid_columns(folder, df)
    estimators = [("closed-form", "err_", "status", "bias_heatmap.png"),
                  ("fit", "fit_err_", "fit_status", "bias_heatmap_fit.png")]
    drawn = []
    for name, prefix, status, fname in estimators:
        cols = [f"{prefix}{p}" for p in PARAMS]
        if not all(c in df for c in cols) or status not in df:
            continue
        rows = _clean(df[df[status] == "ok"])
        if not len(rows) or rows[cols].isna().all().all():
            continue
        drawn.append((rows, prefix, name, fname))
    # one colour scale for every panel of both estimators, so their biases compare by colour too
    logs = [np.log10(np.maximum(np.abs(r[[f"{pr}{p}" for p in PARAMS]].to_numpy(float)), 1e-16))
            for r, pr, _, _ in drawn]
    vrange = (float(np.nanmin([np.nanmin(v) for v in logs])), float(np.nanmax([np.nanmax(v) for v in logs]))) \
        if logs else None
    if vrange is not None and vrange[0] == vrange[1]:
        vrange = (vrange[0] - 1, vrange[1] + 1)
    for rows, prefix, name, fname in drawn:
        _bias_figure(rows, varying, prefix, name, fname, doc, vrange)
    _noise(df, ok, doc)


def _bias_figure(clean: pd.DataFrame, varying: list, prefix: str, name: str, fname: str, doc: _Doc, vrange=None):
    import itertools
    a = varying[0] if varying else None
    b = varying[1] if len(varying) > 1 else None
    rest = [c for c in varying[2:]]
    agg = (f"the other axes ({', '.join(f'{fg.axis_label(c)}: {clean[c].nunique()} values' for c in rest)}) "
           "are aggregated by the maximum over them" if rest else "no other axis varies")
    doc.add("", f"## Bias of the {name} estimator", "",
            f"Zero-noise rows ({len(clean)}); each cell or point is the maximum |relative error| of the rows it "
            f"covers; {agg}.")
    if a is None:
        for p in PARAMS:
            doc.add(f"- {p}: max |relative error| {np.nanmax(np.abs(clean[f'{prefix}{p}'])):.2e}")
        return
    if b is not None:
        na, nb = clean[a].nunique(), clean[b].nunique()
        w = min(max(0.62 * na + 2.4, 4.6), 12.0)
        h = min(max(0.34 * nb + 1.9, 3.4), 9.0)
        fig, axes = fg.figure(2, 2, size=(2 * w, 2 * h))
        for ax, p in zip(itertools.chain(*axes), PARAMS):
            piv = clean.groupby([b, a])[f"{prefix}{p}"].apply(lambda s: np.nanmax(np.abs(s)) if s.notna().any()
                                                              else np.nan).unstack()
            fg.heatmap(ax, fig, piv, fg.axis_label(a), fg.axis_label(b), "log10 max |rel. error| [-]", vrange=vrange)
            ax.set_title(f"bias in {p}", fontsize=10)
    else:
        fig, axes = fg.figure(1, len(PARAMS), size=(3.6 * len(PARAMS), 3.6))
        for ax, p in zip(axes[0], PARAMS):
            g = clean.groupby(a)[f"{prefix}{p}"].apply(lambda s: np.nanmax(np.abs(s)) if s.notna().any() else np.nan)
            xs = g.index.to_numpy()
            pos = xs if np.issubdtype(xs.dtype, np.number) else np.arange(len(xs))
            ax.semilogy(pos, np.maximum(g.to_numpy(float), 1e-16), "o-")
            if not np.issubdtype(xs.dtype, np.number):
                ax.set_xticks(pos, [fg.tick_text(v) for v in xs], rotation=30, fontsize=7)
            ax.set_xlabel(fg.axis_label(a))
            ax.set_ylabel("max |relative error| [-]")
            ax.set_title(f"bias in {p}", fontsize=10)
    over = ", ".join(f"{fg.axis_label(c)} ({clean[c].nunique()} values)" for c in rest)
    import textwrap
    title = f"{name} estimator, zero noise; " + (f"each {'cell' if b else 'point'}: max over {over}" if rest
                                                  else f"one grid point per {'cell' if b else 'point'}")
    # wrapped to the figure's width (about 15 characters per inch at 10 pt): many aggregated
    # axes make a title wider than the figure
    fig.suptitle(textwrap.fill(title, width=max(30, int(15 * fig.get_figwidth()))), fontsize=10)
    doc.figure(fig, fname, f"bias of the {name} estimator")


def expected_rows(folder: Path) -> int | None:
    """The rows the sweep's spec asks for (grid points x noise levels and replicates), from
    spec.json; None where spec.json does not say."""
    try:
        man = json.loads((folder / "spec.json").read_text())
        from ..sweep.spec import _parse_noise, rows_per_point
        return int(man["n_points"]) * rows_per_point(_parse_noise(man["spec"]))
    except (OSError, ValueError, KeyError, TypeError, AttributeError):  # an old spec.json: nothing said
        return None
