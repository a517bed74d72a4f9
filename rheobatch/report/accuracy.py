"""The report of an accuracy study: error against wall time, with the Pareto front per mesh."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .. import figures as fg
from .doc import _Doc


def _accuracy(folder: Path, doc: _Doc):
    df = pd.read_parquet(folder / "results" / "accuracy.parquet")
    pareto = pd.read_parquet(folder / "pareto.parquet")
    ok = df[df.status == "ok"]
    floor = 1e-16
    fig, ax = fg.figure(size=(9.0, 5.5))
    ax = ax[0, 0]
    schemes = sorted(ok.scheme.unique())
    meshes = sorted(ok.mesh.unique())
    styles = ["-", "--", ":", "-."]
    markers = ["o", "s", "^", "D"]
    for (scheme, mesh), g in ok.groupby(["scheme", "mesh"]):
        k = meshes.index(mesh) % 4
        g = g.sort_values("wall_s")
        ax.loglog(g.wall_s, np.maximum(g.force_error, floor), ls=styles[k], marker=markers[k], ms=4,
                  color=f"C{schemes.index(scheme) % 10}", label=f"{scheme} ({mesh})")
    # a front is a line through two or more runs; a mesh where one run beats every other in
    # both time and error has no front, only that run, which gets its own marker and label
    front_drawn = best_drawn = False
    for mesh, g in pareto.groupby("mesh"):
        g = g.sort_values("wall_s")
        if len(g) >= 2:
            ax.loglog(g.wall_s, np.maximum(g.force_error, floor), "k--", lw=1,
                      label=None if front_drawn else "Pareto front (per mesh)")
            front_drawn = True
        else:
            ax.loglog(g.wall_s, np.maximum(g.force_error, floor), "k*", ms=12, mfc="none",
                      label=None if best_drawn else "fastest and most accurate run (no front)")
            best_drawn = True
    ax.set_xlabel("wall time per run [s]")
    ax.set_ylabel("force error: max |F - F_ref| / peak [-]")
    ax.set_title("what accuracy costs in time", fontsize=10)
    fig.legend(loc="outside right upper", fontsize=7)
    doc.add(f"{len(df)} runs, {len(ok)} ok.  Force error: the largest deviation of the total support force from the "
            f"reference run, over its peak; an error of 0 is drawn at {floor:g}.", "")
    doc.figure(fig, "pareto.png", "accuracy against wall time")
    doc.add("Pareto-optimal runs:", "", "| scheme | mesh | dt [s] | force error | id error | wall [s] |",
            "|---|---|---|---|---|---|")
    for _, r in pareto.iterrows():
        dt = "-" if not np.isfinite(r["dt"]) else f"{r['dt']:g}"
        doc.add(f"| {r['scheme']} | {r['mesh']} | {dt} | {r['force_error']:.2e} | {r['id_error']:.2e} "
                f"| {r['wall_s']:.3g} |")
