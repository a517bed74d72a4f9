"""Reports: report.md plus PNG figures, written into DIR/report (or --out) beside the target and
swapped in when complete.  matplotlib is the optional `report` extra.

- A simulate folder: the paper's Fig. 6 (normal support forces along the push axis, per
  support node and in total), Fig. 5 (displacement of the centre column), Fig. 4 (the final
  deformed shape), and the closed-form estimator's identification table (or why it refuses).
- A simulate or measured-data folder with a fit (`--fit FIT.parquet` from `rheobatch fit
  --out`): the data against the fitted model's curves, residuals per phase, and the fitted
  parameters.
- A sweep folder: bias heat maps (value printed in each cell, the other axes aggregated by
  the maximum, zero-noise rows only) for each estimator the sweep ran, noise box plots and
  the noise table (no coverage at zero noise, where it means nothing).
- An accuracy-study folder: the accuracy-cost plot with the Pareto front per mesh.

Every time axis marks the phase boundaries; every axis has SI units, with a prefix chosen
from the data (µN) rather than an offset text.  The ParaView export is rheobatch.vtu.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from . import figures as fg
from .errors import InputError
from .columns import AXIS_COLUMNS, INPUT_COLUMNS, NOISE_COLUMNS, PARAMS
from .columns import NOISE_LABELS as NOISE_AXES
from .vtu import export_vtu  # noqa: F401  (rheobatch.report.export_vtu: the name before the split)


def kind_of_folder(folder: Path) -> str:
    folder = Path(folder)
    if (folder / "run.json").exists() and (folder / "forces.parquet").exists():
        return "simulation"
    if (folder / "results" / "accuracy.parquet").exists():
        return "accuracy"
    if (folder / "results").is_dir() and (folder / "spec.json").exists():
        return "sweep"
    raise InputError("DIR", f"{folder} is not a simulate, sweep or accuracy-study folder")


class _Doc:
    """The Markdown body and the figures, in reading order."""

    def __init__(self, outdir: Path):
        self.outdir = outdir
        self.lines: list[str] = []
        self.figs: list[Path] = []
        self.layout: dict = {}

    def add(self, *lines: str):
        self.lines.extend(lines)

    def figure(self, fig, name: str, caption: str):
        problems = fg.save(fig, self.outdir / name)
        self.figs.append(self.outdir / name)
        if problems:  # recorded, not fatal: an unreadable label should not cost the user the report
            self.layout[name] = problems
        self.add("", f"![{caption}]({name})", "")


def build_report(folder: Path, out: Path | None = None, overwrite: bool = False, fit: Path | None = None,
                 scene_path: Path | None = None) -> Path:
    """Write report.md and its PNG figures into `out` (default DIR/report); returns the
    Markdown path.  fit: a `rheobatch fit --out` table of a fit to DIR's data (scene_path: the
    scene of measured data, as given to fit).  The folder is built beside `out` and swapped in
    when complete."""
    from . import io
    folder = Path(folder)
    if fit is None:
        if scene_path is not None:
            raise InputError("--scene", "is for --fit (the scene of measured data)")
        kind = kind_of_folder(folder)
    else:
        row = read_fit_table(Path(fit))
        if not folder.is_dir():
            raise InputError("DIR", f"{folder} is not a folder")
        if kind_of_folder_or_none(folder) in ("sweep", "accuracy"):
            raise InputError("--fit", f"{folder} is a sweep or study folder; give the data folder the fit was run on")
        kind = "fit"
    out = Path(out) if out is not None else folder / "report"
    fg.pyplot()  # a missing extra is an input error before anything is made
    with io.atomic_dir(out, overwrite, inputs=[folder, *([fit] if fit is not None else [])]) as outdir:
        doc = _Doc(outdir)
        doc.add(f"# rheobatch report: {folder.resolve().name}", "")
        if kind == "simulation":
            _simulation(folder, doc)
        elif kind == "accuracy":
            _accuracy(folder, doc)
        elif kind == "sweep":
            _sweep(folder, doc)
        else:
            _fit(folder, Path(fit), row, scene_path, doc)
        (outdir / "report.md").write_text("\n".join(doc.lines).rstrip() + "\n")
        info = dict(source=str(folder.resolve()), figures=[f.name for f in doc.figs])
        if doc.layout:
            info["layout_problems"] = doc.layout
        if fit is not None:
            info["fit"] = str(Path(fit).resolve())
        io.write_marker(outdir, "report", **info)
    return out / "report.md"


def kind_of_folder_or_none(folder: Path) -> str | None:
    try:
        return kind_of_folder(folder)
    except InputError:
        return None


# ------------------------------------------------------------------ one run
def _normal_forces(folder: Path, run: dict, scene):
    """(times, support node ids, F (nt, nb) [N] along the push axis, compression > 0)."""
    from . import io
    axis = run.get("push_axis", "xyz"[scene.boundary.axis])
    direction = run.get("push_direction", scene.boundary.direction)
    f = io.read_output_table(folder / "forces.parquet")
    t, nodes, F = io.forces_matrix(f, column=f"f{axis}")
    return t, nodes, -direction * F, axis


def _simulation(folder: Path, doc: _Doc):
    from . import io
    from . import scene as scn
    run = io.read_run_json(folder)
    sc = scn.from_dict(run["scene"])
    phases = run.get("phases", [])
    t, _, F, axis = _normal_forces(folder, run, sc)
    tot = F.sum(axis=1)
    ax_i = "xyz".index(axis)
    doc.add("## Run", "",
            f"- Integrator: {run['method']}" + (f" ({run['solver']})" if run.get("solver") else "") +
            f", {run['steps']} steps, wall time {run['wall_time_s']:.3g} s.",
            f"- Effects simulated: {', '.join(k for k, v in run['effects'].items() if v is True) or 'none'}.",
            "- Phases: " + ", ".join(f"{p['name']} {p['t0']:g}-{p['t0'] + p['duration']:g} s" for p in phases) + ".",
            f"- Peak total normal support force (along {axis}, compression > 0): {tot.max():.6g} N.")
    for n in run.get("notes", []):
        doc.add(f"- Note: {n}")
    for w in run.get("warnings", []):
        doc.add(f"- Warning: {w}")
    doc.add("")
    # Fig. 6: normal support forces
    fig, axs = fg.figure(2, 1, size=(7.5, 5.6), sharex=True)
    a1, a2 = axs[:, 0]
    fs, fu = fg.si_scale(F, "N")
    for k in range(F.shape[1]):
        a1.plot(t, F[:, k] / fs, lw=0.7)
    ts, tu = fg.si_scale(tot, "N")
    a2.plot(t, tot / ts, "k", lw=1.2)
    a1.set_ylabel(f"per support node [{fu}]")
    a2.set_ylabel(f"total [{tu}]")
    a2.set_xlabel("t [s]")
    a1.set_title(f"normal support force along {axis} (compression > 0), {F.shape[1]} support nodes; "
                 f"{run['method']}", fontsize=10)
    for a in (a1, a2):
        fg.mark_phases(a, phases, float(t[-1]))
    doc.add("## Forces", "")
    doc.figure(fig, "fig6_bottom_forces.png", "normal support forces")
    # Fig. 5: displacement along the push axis of the column of nodes nearest the body's centre
    nd = io.read_output_table(folder / "nodes.parquet")
    if (folder / "displacements.parquet").exists():
        from .vtu import displacement_history
        times, U = displacement_history(io.read_output_table(folder / "displacements.parquet"), sc.mesh)
        x = sc.mesh.coords
        lateral = [a for a in range(sc.mesh.dim) if a != ax_i]
        centre = x[:, lateral].mean(axis=0)
        dist = np.linalg.norm(x[:, lateral] - centre, axis=1)
        col = np.flatnonzero(dist <= dist.min() + 1e-9 * max(sc.height, 1e-300))
        what = "the centre column"
        if len(col) < 3:  # an unstructured mesh has no column of nodes: those nearest the axis at 8 heights
            width = min(sc.mesh.extent(a) for a in lateral)
            near = np.flatnonzero(dist <= dist.min() + 0.1 * width)
            y = x[near, ax_i]
            span = max(float(np.ptp(y)), 1e-300)
            col = np.unique([near[np.argmin(np.abs(y - h) / span + 0.1 * dist[near] / width)]
                             for h in np.linspace(y.min(), y.max(), 8)])
            what = "nodes near the centre axis"
        col = col[np.argsort(x[col, ax_i])]
        if len(col) > 8:  # a legend of eight heights stays readable
            col = col[np.unique(np.linspace(0, len(col) - 1, 8).round().astype(int))]
        us, uu = fg.si_scale(U[:, col, ax_i], "m")
        ps, pu = fg.si_scale(x[col, ax_i], "m")
        fig, ax = fg.figure(size=(7.5, 4.0))
        ax = ax[0, 0]
        for n in col:
            ax.plot(times, U[:, n, ax_i] / us,
                    label=f"{axis} = {x[n, ax_i] / ps:.3g} {pu} (node {sc.mesh.node_ids[n]})")
        fg.mark_phases(ax, phases, float(times[-1]))
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"u{axis} [{uu}]")
        ax.set_title(f"displacement along {axis} of {what}", fontsize=10)
        fig.legend(loc="outside right upper", fontsize=7, title="initial position", title_fontsize=7)
        doc.add("## Displacements", "")
        doc.figure(fig, "fig5_displacements.png", f"displacements of {what}")
    # Fig. 4: the final shape, projected on the plane of the push axis and the first lateral axis
    h = "xyz"[next(a for a in range(3) if a != ax_i)]
    fig, ax = fg.figure(size=(6.0, 5.0))
    ax = ax[0, 0]
    xs, xu = fg.si_scale(np.concatenate([nd[h], nd[axis]]), "m")
    ax.scatter(nd[h] / xs, nd[axis] / xs, s=8, c="0.65", label="initial")
    ax.scatter((nd[h] + nd[f"u{h}"]) / xs, (nd[axis] + nd[f"u{axis}"]) / xs, s=10, c="C3", label="final")
    ax.set_aspect("equal", adjustable="datalim")  # "box" would shrink the axes past constrained layout
    ax.set_xlabel(f"{h} [{xu}]")
    ax.set_ylabel(f"{axis} [{xu}]")
    ax.set_title(f"deformed shape ({h}-{axis} projection of every node)", fontsize=10)
    fig.legend(loc="outside right upper", fontsize=8)
    doc.add("## Final shape", "")
    doc.figure(fig, "fig4_deformed.png", "deformed shape")
    _identification(folder, doc)


def _identification(folder: Path, doc: _Doc):
    """The closed-form estimator (Eq. 9 -> 8 -> 14) on the run's own data, with its defaults."""
    from . import io
    from .errors import EstimateError, ImplausibleEstimate
    from .identify import MEANING, UNITS, identify_observations
    doc.add("## Identification (closed-form estimator, default windows)", "")
    try:
        obs = io.read_observations(folder)
        est = identify_observations(obs)
    except ImplausibleEstimate as e:
        doc.add(f"The estimate is physically impossible, so it is not shown: {e}")
        return
    except (InputError, EstimateError) as e:
        doc.add(f"The closed-form estimator refuses these data: {e}")
        return
    truth = obs.truth or {}
    errs = est.errors_pct(truth) if truth else {}
    head = "| parameter | estimate | std err | unit |" + (" truth | error % |" if truth else "") + " meaning |"
    doc.add(head, "|" + "---|" * (head.count("|") - 1))
    for k in PARAMS:
        line = f"| {k} | {est.values[k]:.6g} | {est.stderr[k]:.3g} | {UNITS[k]} |"
        if truth:
            e = errs.get(k)
            line += f" {truth[k]:.6g} | {'-' if e is None else f'{e:.3e}'} |"
        doc.add(line + f" {MEANING[k]} |")
    dg = est.diagnostics
    doc.add("", f"Windows: push [{dg['t1']:g}, t_p] s ({dg['n_push']} samples), keep [{dg['t2']:g}, "
            f"{dg['keep_end']:g}] s ({dg['n_keep']} samples); residual rms / peak: push {dg['rms_push']:.2e}, "
            f"keep {dg['rms_keep']:.2e}; cond(lambda2/mu2 split) {dg['cond_split']:.3g}.")
    for w in est.warnings:
        doc.add(f"Warning: {w}")


# ------------------------------------------------------------------ accuracy study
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


# ------------------------------------------------------------------ sweeps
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
    from .sweep.chunks import read_results
    df = read_results(folder)  # only the chunks the sweep's manifest vouches for
    if "status" not in df:
        raise InputError("DIR", f"{folder} holds no finished chunk of its sweep yet")
    ok = df[df.status == "ok"]
    n_imp = int((df.status == "implausible").sum())
    doc.add(f"{len(df)} rows, {len(ok)} ok, {len(df) - len(ok) - n_imp} failed, {n_imp} implausible.")
    if df.attrs.get("skipped"):
        doc.add("", f"{df.attrs['skipped']} entries in results/ were not read: not chunks this sweep's manifest "
                "vouches for.")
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
    from .studies import noise_summary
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


# ------------------------------------------------------------------ fits
def read_fit_table(path: Path) -> dict:
    """The one row of a `rheobatch fit --out` table, as a dict."""
    from . import io
    path = Path(path)
    if not path.is_file():
        raise InputError("--fit", f"{path} not found" if not path.exists() else f"{path} is not a file")
    sig = io.parquet_signature(path)
    if sig is None or sig.get("kind") != "fit":
        raise InputError("--fit", f"{path} is not a table written by `rheobatch fit --out` (no fit signature in its "
                         "Parquet metadata)")
    df = pd.read_parquet(path)
    if len(df) != 1:
        raise InputError("--fit", f"{path} has {len(df)} rows; a fit table has one")
    return df.iloc[0].to_dict()


def _fit_template(row: dict, sc):
    """The material template the fit varied (the scene's, or the --model it was given)."""
    from .updating import candidate, model_from_file
    model = str(row.get("model", "scene") or "scene")
    if model == "scene":
        return sc, model
    tpl = model_from_file(model, sc) if model.endswith(".toml") or Path(model).is_file() else candidate(model, sc)
    return sc.with_material(tpl), model


def _data_modes(folder: Path) -> tuple[str, str]:
    """(forces, displacements) modes of what the folder holds, for io.read_fit_data."""
    from .io import _table_columns
    fpath = next((folder / f"forces{e}" for e in (".parquet", ".csv") if (folder / f"forces{e}").exists()), None)
    forces = "none"
    if fpath is not None:
        cols = _table_columns(fpath)
        forces = "total" if "F" in cols and "node" not in cols else "nodes"
    has_nodes = any((folder / f"nodes{e}").exists() for e in (".parquet", ".csv"))
    # "surface" reads any subset of the nodes (a scan), "final" would insist on all of them
    return forces, "surface" if has_nodes else "none"


def fitted_curves(folder: Path, row: dict, scene_path: Path | None = None) -> dict:
    """The data of `folder` and the fitted model's counterparts on the same samples.

    Returns dict(scene, names, values, phases (PhaseSpec), t (nt,), phase (nt,) index,
    F_data, F_fit (nt, nb) normal support forces [N] (nb = 1: a load cell), per_node,
    u_nodes, u_data, u_fit (n, dim) [m] final displacements or None, axis)."""
    from . import io
    from .forward import ForwardModel, Observed
    from .models.parameters import layout
    from .runner import run
    sc, _ = io.read_scene_of(folder, scene_path)
    sc, model = _fit_template(row, sc)
    names = [p.name for p in layout(sc.material, sc.regions)]
    missing = [n for n in names if f"{n}_hat" not in row]
    if missing:
        have = sorted(k[:-4] for k in row if k.endswith("_hat"))
        raise InputError("--fit", f"the table has no value for {missing[0]} (it holds {', '.join(have)}): it was "
                         f"fitted to another body than the scene of {folder}")
    values = {n: float(row[f"{n}_hat"]) for n in names}
    forces, disp = _data_modes(folder)
    if forces == "none" and disp == "none":
        raise InputError("DIR", f"{folder} holds no forces or nodes table to compare the fit with")
    _, data, _ = io.read_fit_data(folder, scene_path, forces=forces, displacements=disp)
    method = row.get("integrator") if isinstance(row.get("integrator"), str) else None
    fm = ForwardModel(sc, Observed(forces="none", disp="none"), method=method)
    fm.refine_at(values)  # the fit re-freezes its step plan the same way at its solution
    res = run(fm.plan, [fm.material(values)], store_u=data.track_u is not None, fail="record")
    if not res.ok[0]:
        raise InputError("--fit", f"the fitted model's run failed: {res.errors[0]}")
    out = dict(scene=sc, model=model, names=names, values=values, phases=fm.plan.phases,
               axis="xyz"[sc.boundary.axis], t=None, F_data=None, u_data=None)
    if data.forces is not None:
        ti = fm.record_index(np.asarray(data.times, float), "forces")
        fy = res.fy[0][ti]
        if data.nodes is not None:
            col = {int(n): k for k, n in enumerate(res.bottom_nodes)}
            F_fit = fy[:, [col[int(n)] for n in data.nodes]]
        else:
            F_fit = fy.sum(axis=1, keepdims=True)
        out.update(t=np.asarray(data.times, float), phase=fm.plan.phase_of_times()[ti], F_data=np.asarray(data.forces),
                   F_fit=F_fit, per_node=data.nodes is not None, force_nodes=data.nodes)
    if data.u_final is not None:
        nodes = np.arange(sc.mesh.n_nodes) if data.disp_nodes is None else np.asarray(data.disp_nodes)
        out.update(u_nodes=nodes, u_data=np.asarray(data.u_final), u_fit=res.u_final[0][nodes])
    if data.track_u is not None:
        tti = fm.record_index(np.asarray(data.track_times, float), "tracks")
        out.update(track_t=np.asarray(data.track_times), track_nodes=np.asarray(data.track_nodes),
                   track_data=np.asarray(data.track_u), track_fit=res.displacements[0][tti][:, data.track_nodes])
    return out


def _fmt(v, spec=".6g") -> str:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return str(v)
    return "-" if not math.isfinite(v) else format(v, spec)


def _fit(folder: Path, fit_path: Path, row: dict, scene_path: Path | None, doc: _Doc):
    from .models.parameters import layout
    c = fitted_curves(folder, row, scene_path)
    sc = c["scene"]
    units = {p.name: p.unit for p in layout(sc.material, sc.regions)}
    truth = any(n in row for n in c["names"])  # the fit table's truth columns (simulated data)
    doc.add("", f"## Fit ({fit_path.name}, model: {c['model']})", "",
            f"Fitted on `{row.get('source', '?')}`: {_fmt(row.get('n_forward_runs'), 'g')} forward runs, cost "
            f"{_fmt(row.get('cost'), '.4g')}, {_fmt(row.get('wall_time_s'), '.3g')} s.  The curves below are the "
            "fitted model re-run with the fit's frozen step plan on this folder's scene; residuals are "
            "measured - fitted.", "")
    head = "| parameter | fitted | std err | identifiable | unit |" + (" truth | error % |" if truth else "")
    doc.add(head, "|" + "---|" * (head.count("|") - 1))
    for n in c["names"]:
        ident = row.get(f"{n}_identifiable")
        line = (f"| {n} | {_fmt(c['values'][n])} | {_fmt(row.get(f'{n}_se'), '.3g')} | "
                f"{'-' if ident is None else ('yes' if bool(ident) else 'no')} | {units.get(n, '-')} |")
        if truth:
            err = row.get(f"err_{n}")
            line += f" {_fmt(row.get(n))} | {_fmt(None if err is None else 100.0 * err, '.3e')} |"
        doc.add(line)
    rms = {k[4:].replace("_", "/", 1): row[k] for k in sorted(row) if k.startswith("rms_") and row[k] == row[k]}
    if rms:
        doc.add("", "Residual rms in units of the noise level the fit used (about 1 where the model follows "
                "the data to its noise): " + ", ".join(f"{k} {v:.3g}" for k, v in rms.items()) + ".")
    lag = row.get("residual_lag1")
    if lag is not None and lag == lag:
        doc.add(f"Lag-1 autocorrelation of the force residuals over push and keep: {lag:.2f} (noise gives "
                "about 0; a model that cannot follow the data, towards 1).")
    for w in filter(None, str(row.get("warnings") or "").split("; ")):
        doc.add("", f"**Warning:** {w}")
    phases = [dict(name=p.name, t0=p.t0, duration=p.duration) for p in c["phases"]]
    if c["F_data"] is not None:
        _fit_forces(c, phases, doc)
    if c.get("u_data") is not None:
        _fit_displacements(c, doc)
    if c.get("track_data") is not None:
        _fit_tracks(c, phases, doc)


def _fit_forces(c: dict, phases: list, doc: _Doc):
    t, Fd, Ff = c["t"], c["F_data"], c["F_fit"]
    r = Fd - Ff
    td, tf, tr = Fd.sum(axis=1), Ff.sum(axis=1), r.sum(axis=1)
    peak = float(np.max(np.abs(td))) or 1.0
    what = f"sum of {Fd.shape[1]} support nodes" if c["per_node"] else "load cell"
    doc.add("", f"### Forces ({'per support node' if c['per_node'] else 'one total force'})", "",
            f"Residuals per phase; total = {what}; relative to the peak total force {peak:.4g} N.", "",
            "| phase | samples | rms total [N] | rms / peak [-] | max abs total [N] |" +
            (" rms per node [N] |" if c["per_node"] else ""), "|" + "---|" * (6 if c["per_node"] else 5))
    for k, p in enumerate(c["phases"]):
        sel = c["phase"] == k
        if not sel.any():
            continue
        rms = float(np.sqrt(np.mean(tr[sel] ** 2)))
        line = f"| {p.name} | {int(sel.sum())} | {rms:.3e} | {rms / peak:.3e} | {np.max(np.abs(tr[sel])):.3e} |"
        if c["per_node"]:
            line += f" {float(np.sqrt(np.mean(r[sel] ** 2))):.3e} |"
        doc.add(line)
    fig, axs = fg.figure(2, 1, size=(7.5, 5.8), sharex=True)
    a1, a2 = axs[:, 0]
    fs, fu = fg.si_scale(td, "N")
    a1.plot(t, tf / fs, "-", color="C3", lw=1.1, label="fitted")
    a1.plot(t, td / fs, "o", ms=2.5, mfc="none", color="0.2", label="measured")
    a1.set_ylabel(f"total normal force [{fu}]")
    a1.set_title(f"data against the fitted model ({what}, compression > 0)", fontsize=10)
    rs, ru = fg.si_scale(np.concatenate([r.ravel(), tr]), "N")
    if c["per_node"]:
        for k in range(r.shape[1]):
            a2.plot(t, r[:, k] / rs, color="0.7", lw=0.6, label="per node" if k == 0 else None)
    a2.plot(t, tr / rs, "k", lw=0.9, label="total")
    a2.axhline(0, color="C3", lw=0.6)
    a2.set_ylabel(f"measured - fitted [{ru}]")
    a2.set_xlabel("t [s]")
    for a in (a1, a2):
        fg.mark_phases(a, phases, float(t[-1]))
    fig.legend(loc="outside right upper", fontsize=8)
    doc.figure(fig, "fit_forces.png", "forces: data, fitted model and residuals")


def _fit_displacements(c: dict, doc: _Doc):
    sc = c["scene"]
    ax_i = sc.boundary.axis
    axis = c["axis"]
    ud, uf = c["u_data"], c["u_fit"]
    r = ud - uf
    norm = np.linalg.norm(r, axis=1)
    peak = float(np.max(np.abs(ud))) or 1.0
    doc.add("", f"### Final displacements ({len(ud)} nodes)", "",
            f"rms residual per component {float(np.sqrt(np.mean(r ** 2))):.3e} m, largest |residual| "
            f"{norm.max():.3e} m ({norm.max() / peak:.3e} of the largest displacement).")
    fig, axs = fg.figure(1, 2, size=(9.0, 4.0))
    a1, a2 = axs[0]
    us, uu = fg.si_scale(np.concatenate([ud[:, ax_i], uf[:, ax_i]]), "m")
    lim = [min(ud[:, ax_i].min(), uf[:, ax_i].min()) / us, max(ud[:, ax_i].max(), uf[:, ax_i].max()) / us]
    a1.plot(lim, lim, color="0.6", lw=0.8)
    a1.plot(uf[:, ax_i] / us, ud[:, ax_i] / us, "o", ms=3, color="C0")
    a1.set_xlabel(f"fitted u{axis} [{uu}]")
    a1.set_ylabel(f"measured u{axis} [{uu}]")
    a1.set_title(f"final u{axis} per node", fontsize=10)
    rs, ru = fg.si_scale(norm, "m")
    h = sc.mesh.coords[c["u_nodes"], ax_i]
    hs, hu = fg.si_scale(h, "m")
    a2.plot(h / hs, norm / rs, "o", ms=3, color="C1")
    a2.set_xlabel(f"initial {axis} of the node [{hu}]")
    a2.set_ylabel(f"|measured - fitted| [{ru}]")
    a2.set_title("residual per node", fontsize=10)
    doc.figure(fig, "fit_displacements.png", "final displacements: data against the fitted model")


def _fit_tracks(c: dict, phases: list, doc: _Doc):
    ax_i = c["scene"].boundary.axis
    axis = c["axis"]
    t, d, f = c["track_t"], c["track_data"][:, :, ax_i], c["track_fit"][:, :, ax_i]
    doc.add("", f"### Tracked nodes ({d.shape[1]})", "",
            f"rms residual {float(np.sqrt(np.mean((c['track_data'] - c['track_fit']) ** 2))):.3e} m.")
    fig, ax = fg.figure(size=(7.5, 4.0))
    ax = ax[0, 0]
    s, u = fg.si_scale(d, "m")
    for k in range(d.shape[1]):
        ax.plot(t, d[:, k] / s, ".", ms=2, color=f"C{k % 10}")
        ax.plot(t, f[:, k] / s, "-", lw=0.9, color=f"C{k % 10}",
                label=f"node {c['scene'].mesh.node_ids[c['track_nodes'][k]]}")
    fg.mark_phases(ax, phases, float(t[-1]))
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"u{axis} [{u}]")
    ax.set_title("tracked displacements: measured (dots), fitted (lines)", fontsize=10)
    fig.legend(loc="outside right upper", fontsize=7)
    doc.figure(fig, "fit_tracks.png", "tracked displacements")
