"""The strain study (studies/strain.toml): the small-strain identification's error against the
nominal strain of the push, on data simulated with and without large strain.

    rheobatch study strain --out results/strain --workers 2
    python benchmarks/plot_strain_study.py results/strain [--figure docs/strain-study.png]

Prints a Markdown table of the bias large strain adds to the estimates (per material: its error on
large-strain data minus its error on small-strain data; median, signed median and largest over the
study's 16 materials; how many estimates were refused as implausible) and draws the median of E,
c1, c2 and the Poisson ratio against the nominal strain depth / height (log-log).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rheobatch.sweep import read_results

PARAMS = ("E", "c1", "c2", "gamma")
HEIGHT = 0.04  # m, the paper cube


def table(df):
    """Rows per nominal strain: the bias large strain adds to each material's estimate (its error on
    large-strain data minus its error on small-strain data of the same material and push: the
    grid's corners include the estimator's own bias regimes, which this takes out), median and
    largest |.| over the materials, the signed median, and how many large-strain estimates were
    refused as implausible."""
    import json
    df = df.assign(strain=df["d"] / HEIGHT,
                   large=[json.loads(e).get("large_strain", False) for e in df["effects"]])
    key = ["E", "c1", "c2", "gamma", "d"]
    small = df[~df["large"]].set_index(key)
    big = df[df["large"]].set_index(key)
    rows = []
    for strain in sorted(df["strain"].unique()):
        b = big[big["strain"] == strain]
        s_ = small.loc[b.index]
        row = dict(strain=strain, n=len(b), implausible=int((b["status"] == "implausible").sum()),
                   failed=int((b["status"] == "failed").sum()))
        for p in PARAMS:
            added = b[f"err_{p}"].to_numpy(float) - s_[f"err_{p}"].to_numpy(float)
            added = added[np.isfinite(added)]
            row[f"median_{p}"] = float(np.median(np.abs(added))) if len(added) else np.nan
            row[f"max_{p}"] = float(np.max(np.abs(added))) if len(added) else np.nan
            row[f"signed_{p}"] = float(np.median(added)) if len(added) else np.nan
        rows.append(row)
    return rows


def markdown(rows) -> str:
    out = ["| nominal strain | " + " | ".join(f"{p}: median (signed) / max" for p in PARAMS)
           + " | refused as implausible |", "|---|" + "---|" * len(PARAMS) + "---|"]
    for r in rows:
        cells = [f"{100 * r[f'median_{p}']:.3g} % ({100 * r[f'signed_{p}']:+.3g} %) / {100 * r[f'max_{p}']:.3g} %"
                 for p in PARAMS]
        out.append(f"| {100 * r['strain']:g} % | " + " | ".join(cells) + f" | {r['implausible']} of {r['n']} |")
    return "\n".join(out)


def figure(rows, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    big = rows
    x = np.array([100 * r["strain"] for r in big])
    for p, m in zip(PARAMS, "osD^"):
        y = np.array([100 * r[f"median_{p}"] for r in big])
        ax.loglog(x, y, marker=m, label=f"{p}")
    ax.loglog(x, x, "k:", lw=1, label="error = strain")
    ax.set_xlabel("nominal strain depth / height [%]")
    ax.set_ylabel("bias added by large strain [%] (median of 16 materials)")
    ax.set_title("The closed-form (small-strain) estimator on large-strain data\n"
                 "paper cube, bonded, quasi-static (studies/strain.toml)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--figure", type=Path, default=None)
    a = ap.parse_args()
    rows = table(read_results(a.folder))
    print(markdown(rows))
    if a.figure:
        figure(rows, a.figure)
        print(f"\nwrote {a.figure}")


if __name__ == "__main__":
    main()
