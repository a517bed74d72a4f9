"""The noise section of a sweep's report: box plots of the relative errors per noise level
and the coverage table, per estimator."""
from __future__ import annotations

import numpy as np
import pandas as pd

from .. import figures as fg
from ..columns import NOISE_COLUMNS, PARAMS
from ..columns import NOISE_LABELS as NOISE_AXES
from .doc import _Doc



def _level_label(row, varying: list) -> str:
    """One line per varying noise column, in the order and units of the axis label."""
    return "\n".join(f"{row[c] * NOISE_AXES[c][2]:g}" for c in varying) or "none"


def _noise(df: pd.DataFrame, ok: pd.DataFrame, doc: _Doc):
    cols = [c for c in NOISE_COLUMNS if c in ok]
    levels = ok[cols].drop_duplicates().sort_values(cols).reset_index(drop=True)
    if len(levels) < 2:
        return
    varying = [c for c in cols if levels[c].nunique() > 1]
    doc.add("", "## Noise", "")
    from ..studies import noise_summary
    for name, pre, status, fname in (("closed-form", "", "status", "noise_box.png"),
                                     ("fit", "fit_", "fit_status", "noise_box_fit.png")):
        if status not in df or f"{pre}err_{PARAMS[0]}" not in df:
            continue
        rows = df[df[status] == "ok"]
        if not len(rows):
            continue
        fig, axes = fg.figure(1, len(PARAMS), size=(max(3.6, 0.5 * len(levels) + 1.8) * len(PARAMS), 3.9))
        for ax, p in zip(axes[0], PARAMS):
            data = []
            for _, lv in levels.iterrows():
                sel = np.ones(len(rows), bool)
                for c in cols:
                    sel &= (rows[c] == lv[c]).to_numpy()
                v = rows[sel][f"{pre}err_{p}"].to_numpy(float)
                data.append(v[np.isfinite(v)])
            ax.boxplot(data)
            ax.set_xticks(range(1, len(levels) + 1), [_level_label(lv, varying) for _, lv in levels.iterrows()],
                          fontsize=7)
            ax.set_xlabel(", ".join(f"{NOISE_AXES[c][0]} [{NOISE_AXES[c][1]}]" for c in varying))
            ax.set_ylabel(f"relative error of {p} [-]")
            ax.set_title(f"{p}: {name} estimate", fontsize=10)
        doc.add("", f"### {name} estimator", "")
        doc.figure(fig, fname, f"relative errors per noise level, {name} estimator")
        _noise_table(noise_summary(df, name), varying, doc)


def _noise_table(s: pd.DataFrame, varying: list, doc: _Doc):
    if not len(s):
        return
    # the box plots' axis names and units (relative force noise in %)
    heads = {c: f"{name} [{unit}]" for c, (name, unit, _) in NOISE_AXES.items()}
    shown = varying or ["noise_force_rel"]
    doc.add("Coverage: the fraction of replicates whose 95 % interval (estimate +- 1.96 std err) holds the "
            "truth; not shown without noise, where the interval has zero width and coverage means nothing.", "",
            "| " + " | ".join(heads[c] for c in shown) + " | param | n | bias | sd | RMSE | coverage |",
            "|" + "---|" * (len(shown) + 6))
    for _, r in s.iterrows():
        noiseless = r.noise_force_rel == 0 and r.noise_force_abs == 0 and r.noise_disp_abs == 0
        cov = "-" if noiseless or not np.isfinite(r.coverage) else f"{r.coverage:.2f}"
        sd = "-" if not np.isfinite(r.sd) else f"{r.sd:.2e}"
        doc.add("| " + " | ".join(f"{r[c] * NOISE_AXES[c][2]:g}" for c in shown) +
                f" | {r.param} | {int(r.n)} | {r.bias:.2e} | {sd} | {r.rmse:.2e} | {cov} |")
