"""Reports (Markdown + PNG figures) and ParaView export.  matplotlib and meshio are optional
extras (`pip install 'rheobatch[report]'`).

- A simulate folder: the paper's Fig. 5 (normal displacement of some nodes), Fig. 6 (normal
  bottom forces) and Fig. 4 (the final deformed shape).
- A sweep folder: bias heat map (|err| over the first two grid axes), noise box plots
  (relative errors per noise level) when the sweep has noise levels.
- An accuracy-study folder: the accuracy-cost Pareto plot (error against wall time).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import InputError
from .identify import PARAMS


def _plt():
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("report", "needs matplotlib: pip install 'rheobatch[report]'") from None
    return plt


def kind_of_folder(folder: Path) -> str:
    folder = Path(folder)
    if (folder / "run.json").exists() and (folder / "forces.parquet").exists():
        return "simulation"
    if (folder / "results" / "accuracy.parquet").exists():
        return "accuracy"
    if (folder / "results").is_dir() and (folder / "spec.json").exists():
        return "sweep"
    raise InputError("DIR", f"{folder} is not a simulate, sweep or accuracy-study folder")


def build_report(folder: Path, out: Path | None = None, overwrite: bool = False) -> Path:
    """Write report.md and its PNG figures into `out` (default DIR/report); returns the
    Markdown path.  The folder is built beside `out` and swapped in when complete."""
    from . import io
    folder = Path(folder)
    kind = kind_of_folder(folder)
    out = Path(out) if out is not None else folder / "report"
    _plt()  # a missing extra is an input error before anything is made
    with io.atomic_dir(out, overwrite) as outdir:
        if kind == "simulation":
            figs, text = _simulation_figures(folder, outdir)
        elif kind == "accuracy":
            figs, text = _accuracy_figures(folder, outdir)
        else:
            figs, text = _sweep_figures(folder, outdir)
        body = [f"# rheobatch report: {folder.resolve().name}", "", *text, ""]
        body += [f"![{f.stem}]({f.name})" for f in figs]
        (outdir / "report.md").write_text("\n".join(body) + "\n")
        io.write_marker(outdir, "report", source=str(folder.resolve()), figures=[f.name for f in figs])
    return out / "report.md"


def _simulation_figures(folder: Path, outdir: Path):
    plt = _plt()
    run = json.loads((folder / "run.json").read_text())
    f = pd.read_parquet(folder / "forces.parquet")
    nodes = pd.read_parquet(folder / "nodes.parquet")
    figs = []
    # Fig. 6: normal bottom forces
    fig, ax = plt.subplots(figsize=(7, 4))
    for n, g in f.groupby("node"):
        ax.plot(g.t, g.fy, lw=0.8)
    tot = f.groupby("t").fy.sum()
    ax.set_xlabel("t [s]")
    ax.set_ylabel("normal force per bottom node [N]")
    ax.set_title(f"bottom forces ({run['method']}); total peak {tot.max():.4g} N")
    figs.append(_save(fig, outdir / "fig6_bottom_forces.png", plt))
    # Fig. 5: normal displacement of some nodes (one column of nodes at the body centre)
    if (folder / "displacements.parquet").exists():
        d = pd.read_parquet(folder / "displacements.parquet")
        xs = nodes.x.unique()
        zs = nodes.z.unique()
        xc, zc = xs[np.argmin(np.abs(xs - xs.mean()))], zs[np.argmin(np.abs(zs - zs.mean()))]
        col = nodes[(nodes.x == xc) & (nodes.z == zc)].node
        fig, ax = plt.subplots(figsize=(7, 4))
        for n in col:
            g = d[d.node == n]
            ax.plot(g.t, g.uy, label=f"node {n} (y = {nodes.y[n]:.3g} m)")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("uy [m]")
        ax.legend(fontsize=7)
        ax.set_title("normal displacement of the centre column")
        figs.append(_save(fig, outdir / "fig5_displacements.png", plt))
    # Fig. 4: deformed shape (x-y projection of the final positions)
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.scatter(nodes.x, nodes.y, s=8, c="0.7", label="initial")
    ax.scatter(nodes.x + nodes.ux, nodes.y + nodes.uy, s=10, c="C3", label="final")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend()
    ax.set_title("deformed shape (x-y projection)")
    figs.append(_save(fig, outdir / "fig4_deformed.png", plt))
    text = [f"Integrator: {run['method']}, {run['steps']} steps, wall time {run['wall_time_s']:.3g} s.",
            f"Effects: {', '.join(k for k, v in run['effects'].items() if v is True)}.",
            f"Peak total bottom force: {tot.max():.6g} N."]
    return figs, text


def _accuracy_figures(folder: Path, outdir: Path):
    plt = _plt()
    df = pd.read_parquet(folder / "results" / "accuracy.parquet")
    pareto = pd.read_parquet(folder / "pareto.parquet")
    ok = df[df.status == "ok"]
    fig, ax = plt.subplots(figsize=(8, 5.5))
    schemes = sorted(ok.scheme.unique())
    meshes = sorted(ok.mesh.unique())
    styles = ["-", "--", ":", "-."]
    markers = ["o", "s", "^", "D"]
    for (scheme, mesh), g in ok.groupby(["scheme", "mesh"]):
        k = meshes.index(mesh) % 4
        ax.loglog(g.wall_s, np.maximum(g.force_error, 1e-16), ls=styles[k], marker=markers[k], ms=4,
                  color=f"C{schemes.index(scheme) % 10}", label=f"{scheme} ({mesh})")
    for i, (mesh, g) in enumerate(pareto.groupby("mesh")):
        ax.loglog(g.wall_s, np.maximum(g.force_error, 1e-16), "k--", lw=1, label="Pareto front (per mesh)" if i == 0 else None)
    ax.set_xlabel("wall time per run [s]")
    ax.set_ylabel("force error / peak")
    ax.legend(fontsize=6)
    ax.set_title("what accuracy costs in time")
    figs = [_save(fig, outdir / "pareto.png", plt)]
    text = ["| scheme | mesh | dt [s] | force error | id error | wall [s] |", "|---|---|---|---|---|---|"]
    for _, r in pareto.iterrows():
        text.append(f"| {r['scheme']} | {r['mesh']} | {r['dt']:g} | {r['force_error']:.2e} | {r['id_error']:.2e} "
                    f"| {r['wall_s']:.3g} |")
    return figs, text


def _sweep_figures(folder: Path, outdir: Path):
    plt = _plt()
    df = pd.read_parquet(folder / "results")
    figs, text = [], []
    ok = df[df.status == "ok"]
    n_imp = int((df.status == "implausible").sum())
    text.append(f"{len(df)} rows, {len(ok)} ok, {len(df) - len(ok) - n_imp} failed, {n_imp} implausible.")
    clean = ok[(ok.noise_force_rel == 0) & (ok.noise_force_abs == 0)]
    varying = [c for c in ("E", "c1", "c2", "gamma", "tp", "tk", "d", "dt") if c in clean and clean[c].nunique() > 1]
    if len(varying) >= 1 and len(clean):
        a = varying[0]
        b = varying[1] if len(varying) > 1 else None
        fig, axes = plt.subplots(1, len(PARAMS), figsize=(4 * len(PARAMS), 3.6))
        for ax, p in zip(axes, PARAMS):
            if b:
                piv = clean.groupby([b, a])[f"err_{p}"].apply(lambda s: np.max(np.abs(s))).unstack()
                im = ax.imshow(np.log10(np.maximum(piv.to_numpy(float), 1e-16)), origin="lower", aspect="auto")
                ax.set_xticks(range(piv.shape[1]), [f"{v:.3g}" for v in piv.columns], rotation=60, fontsize=6)
                ax.set_yticks(range(piv.shape[0]), [f"{v:.3g}" for v in piv.index], fontsize=6)
                ax.set_xlabel(a)
                ax.set_ylabel(b)
                fig.colorbar(im, ax=ax, label="log10 max |rel. error|")
            else:
                g = clean.groupby(a)[f"err_{p}"].apply(lambda s: np.max(np.abs(s)))
                ax.semilogy(g.index, np.maximum(g.to_numpy(), 1e-16), "o-")
                ax.set_xlabel(a)
            ax.set_title(f"bias in {p}")
        fig.tight_layout()
        figs.append(_save(fig, outdir / "bias_heatmap.png", plt))
    levels = sorted(ok.noise_force_rel.unique())
    if len(levels) > 1:
        fig, axes = plt.subplots(1, len(PARAMS), figsize=(4 * len(PARAMS), 3.6))
        for ax, p in zip(axes, PARAMS):
            data = [ok[ok.noise_force_rel == lv][f"err_{p}"].to_numpy() for lv in levels]
            ax.boxplot(data)
            ax.set_xticks(range(1, len(levels) + 1), [f"{lv:g}" for lv in levels])
            ax.set_xlabel("relative force noise")
            ax.set_title(f"relative error of {p}")
        fig.tight_layout()
        figs.append(_save(fig, outdir / "noise_box.png", plt))
        from .studies import noise_summary
        s = noise_summary(df)
        text += ["", "| noise | param | bias | sd | RMSE | coverage |", "|---|---|---|---|---|---|"]
        for _, r in s.iterrows():
            text.append(f"| {r.noise_force_rel:g} | {r.param} | {r.bias:.2e} | {r.sd:.2e} | {r.rmse:.2e} | {r.coverage:.2f} |")
    return figs, text


def _save(fig, path: Path, plt) -> Path:
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def export_vtu(folder: Path, every: int = 1, out: Path | None = None, overwrite: bool = False) -> Path:
    """Write step_NNNNN.vtu (deformed mesh, displacement, bottom forces) and run.pvd into
    `out` (default DIR/vtu), built beside it and swapped in when complete."""
    try:
        import meshio
    except ImportError:
        raise InputError("export-vtu", "needs meshio: pip install 'rheobatch[report]'") from None
    from . import io
    from . import scene as scn
    folder = Path(folder)
    if not (folder / "run.json").exists() or not (folder / "displacements.parquet").exists():
        raise InputError("DIR", f"{folder} needs run.json and displacements.parquet (simulate with "
                         "output.displacements = true)")
    if every < 1:
        raise InputError("--every", f"must be >= 1 (got {every})")
    out = Path(out) if out is not None else folder / "vtu"
    io.check_out_dir(out, overwrite)
    sc = scn.from_dict(json.loads((folder / "run.json").read_text())["scene"])
    m = sc.mesh
    d = pd.read_parquet(folder / "displacements.parquet")
    f = pd.read_parquet(folder / "forces.parquet")
    times = np.sort(d.t.unique())[::every]
    cell = "tetra" if m.dim == 3 else "triangle"
    x0 = np.zeros((m.n_nodes, 3))
    x0[:, : m.dim] = m.coords
    with io.atomic_dir(out, overwrite) as tmp:
        entries = []
        for i, t in enumerate(times):
            u = d[d.t == t].sort_values("node")[["ux", "uy", "uz"]].to_numpy()
            force = np.zeros((m.n_nodes, 3))
            ft = f[np.isclose(f.t, t)]
            force[ft.node.to_numpy()] = ft[["fx", "fy", "fz"]].to_numpy()
            name = f"step_{i:05d}.vtu"
            meshio.write(tmp / name, meshio.Mesh(x0 + u, [(cell, m.conn)],
                                                 point_data={"displacement": u, "bottom_force": force}))
            entries.append(f'    <DataSet timestep="{t:.9g}" group="" part="0" file="{name}"/>')
        pvd = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1">', "  <Collection>",
               *entries, "  </Collection>", "</VTKFile>"]
        (tmp / "run.pvd").write_text("\n".join(pvd) + "\n")
        io.write_marker(tmp, "vtu", source=str(folder.resolve()), steps=len(times))
    return out / "run.pvd"
