"""`rheobatch fit`: model updating (FEMU) on a folder of forces and displacements."""
from __future__ import annotations

import json
import math
from pathlib import Path

import click

from ..errors import InputError

FIT_HELP = """Fit the simulator itself to the data in FOLDER (model updating) and report E [Pa], c1 [Pa*s],
c2 [Pa*s] and the Poisson ratio of the body, or of each region, layer or branch, with standard
errors, correlations and an identifiability verdict.

FOLDER holds forces.{parquet,csv} (t, node, fy per support node; or t, F for one load cell with
--forces total), nodes.{parquet,csv} (node, ux, uy, uz: every node, or a scanned surface with
--displacements surface), optionally tracks.{parquet,csv} (t, node, ux, uy, uz of tracked nodes),
plus run.json or scene.toml (or --scene).  Exit 3: a parameter is not identifiable from the data
(named, unless held with --fix)."""


def _fix(items) -> dict:
    out = {}
    for it in items:
        if "=" not in it:
            raise InputError("--fix", f"must be NAME=VALUE (got {it!r})")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise InputError("--fix", f"{k.strip()} must be a number (got {v!r})") from None
    return out


def _positive(name: str, v):
    if v is not None and not (math.isfinite(v) and v > 0):
        raise InputError(name, f"must be a number > 0 (got {v!r})")


@click.command("fit", help=FIT_HELP)
@click.argument("folder", type=click.Path())
@click.option("--scene", "scene_path", type=click.Path(dir_okay=False), default=None,
              help="scene TOML with the mesh, boundary, protocol and the start material (measured data)")
@click.option("--forces", type=click.Choice(["nodes", "total", "none"]), default="nodes", show_default=True,
              help="per support node (a sensor array), total (one load cell) or none")
@click.option("--displacements", type=click.Choice(["final", "surface", "none"]), default="final",
              show_default=True, help="final displacements of every node, of the outer surface only, or none")
@click.option("--sigma-force", type=float, default=None,
              help="force noise sd [N] (default: estimated from the residuals)")
@click.option("--sigma-force-rel", type=float, default=0.0, show_default=True,
              help="force noise as a fraction of the reading (a sensor whose error scales with its value)")
@click.option("--sigma-disp", type=float, default=None,
              help="displacement noise sd [m] (default: estimated from the residuals)")
@click.option("--fix", "fix", multiple=True, metavar="NAME=VALUE", help="hold a parameter (repeatable)")
@click.option("--model", default=None,
              help="the body to fit: a built-in model (three-element, three-element+spring, two-three-element, "
                   "maxwell+spring, voigt) or a TOML file with [[material.branches]] (default: the scene's)")
@click.option("--compare", default=None, metavar="M1,M2,...",
              help="fit several models to the same data and rank them by AIC and BIC")
@click.option("--integrator", "method", default=None, help="override the scene's integrator.method")
@click.option("--threads", type=int, default=1, show_default=True, help="threads for the batched forward runs")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object instead of the table")
@click.option("--out", type=click.Path(), default=None, help="write a one-row Parquet table")
@click.option("--overwrite", is_flag=True, help="replace an --out file that rheobatch wrote")
def fit_cmd(folder, scene_path, forces, displacements, sigma_force, sigma_force_rel, sigma_disp, fix, model, compare,
            method, threads, as_json, out, overwrite):
    from .. import io
    from ..updating import FitOptions, candidate, model_from_file
    _positive("--sigma-force", sigma_force)
    _positive("--sigma-disp", sigma_disp)
    if not (math.isfinite(sigma_force_rel) and sigma_force_rel >= 0):
        raise InputError("--sigma-force-rel", f"must be a number >= 0 (got {sigma_force_rel!r})")
    if threads < 1:
        raise InputError("--threads", f"must be >= 1 (got {threads})")
    if forces == "none" and displacements == "none":
        raise InputError("--forces", "with --displacements none there are no data to fit")
    if out is not None:
        io.check_out_file(Path(out), overwrite)
    sc, data, truth = io.read_fit_data(Path(folder), Path(scene_path) if scene_path else None, forces, displacements)
    opts = FitOptions(forces=forces, displacements=displacements, sigma_force=sigma_force,
                      sigma_force_rel=sigma_force_rel, sigma_disp=sigma_disp, fix=_fix(fix), method=method,
                      threads=threads, progress=_Progress())

    def template(name):
        return model_from_file(name, sc) if name.endswith(".toml") or Path(name).is_file() else candidate(name, sc)

    if compare:
        _compare(sc, data, [m.strip() for m in compare.split(",") if m.strip()], template, opts, as_json, out)
        return
    if model:
        sc = sc.with_material(template(model))
        truth = None if truth is None or set(truth) != set(_names(sc)) else truth
    from ..updating import fit
    try:
        res = fit(sc, data, opts)
    finally:
        opts.progress.done()
    from ..columns import relative_error
    errs = {k: 100.0 * relative_error(res.values[k], v) for k, v in (truth or {}).items() if v and k in res.values}
    if out is not None:
        import pandas as pd
        row = {"source": str(folder), "model": model or "scene", **{f"{k}_hat": v for k, v in res.values.items()},
               **{f"{k}_se": v for k, v in res.stderr.items()},
               **{f"{k}_identifiable": v for k, v in res.identifiable.items()},
               "n_forward_runs": res.n_forward_runs, "wall_time_s": res.wall_time_s, "cost": res.cost,
               # what was fitted, so `rheobatch report --fit` re-runs the same forward model
               "forces": forces, "displacements": displacements, "integrator": method or sc.integrator.method,
               "sigma_force_rel": sigma_force_rel,
               # the noise levels used and the goodness of fit (residual rms in units of the noise)
               "sigma_force_N": res.sigma_force if res.sigma_force is not None else math.nan,
               "sigma_disp_m": res.sigma_disp if res.sigma_disp is not None else math.nan,
               **{f"rms_{k.replace('/', '_')}": v for k, v in res.residual_rms.items()},
               "residual_lag1": res.residual_lag1 if res.residual_lag1 is not None else math.nan,
               "warnings": "; ".join(res.warnings)}
        if truth:
            row.update({k: v for k, v in truth.items() if k not in row})
            row.update({f"err_{k}": v / 100.0 for k, v in errs.items()})
        io.write_parquet_atomic(pd.DataFrame([row]), Path(out), kind="fit", units=io.column_units(row, res.units))
    if as_json:
        click.echo(json.dumps(_json(res, sc, truth, errs), sort_keys=True, default=float))
    else:
        _table(res, truth, errs, sigma_force_rel)
    bad = [k for k, ok in res.identifiable.items() if not ok]
    if bad:
        from ..errors import NotIdentifiable
        who, _, rest = res.directions[0].partition(" not identifiable")  # "gamma", "E and c1", ...
        one = "it" if (not rest or " and " not in who) else "one of them"
        raise NotIdentifiable(who if rest else bad[0], "not identifiable" + rest + f"; hold {one} with --fix "
                              "NAME=VALUE or add data (per-node forces or displacements)")


class _Progress:
    """On a terminal, a line on stderr every few seconds of a long fit (forward runs so far,
    elapsed time), so a minute-long fit does not look hung; silent when stderr is captured."""

    def __init__(self, every_s: float = 5.0):
        import sys
        import time
        self.clock = time.perf_counter
        self.on = sys.stderr.isatty()
        self.t0 = self.last = self.clock()
        self.every = every_s
        self.shown = False

    def __call__(self, n_runs: int):
        now = self.clock()
        if self.on and now - self.last >= self.every:
            self.last, self.shown = now, True
            click.echo(f"\rfit: {n_runs} forward runs, {now - self.t0:.0f} s", err=True, nl=False)

    def done(self):
        if self.shown:
            click.echo("", err=True)


def _names(sc):
    from ..models.parameters import layout
    return [p.name for p in layout(sc.material, sc.regions)]


def _json(res, sc, truth, errs) -> dict:
    d = {}
    if len(sc.regions) == 1:
        d.update(res.values)
    else:
        regions: dict = {}
        for k, v in res.values.items():
            reg, key = k.split(".", 1)
            regions.setdefault(reg, {})[key] = v
        d["regions"] = regions
    d.update(values=res.values, stderr=res.stderr, identifiable=res.identifiable, fixed=res.fixed,
             correlation=dict(names=res.names, matrix=res.correlation.tolist()), directions=res.directions,
             n_forward_runs=res.n_forward_runs, n_jacobians=res.n_jacobians, iterations=res.iterations,
             cost=res.cost, status=res.status, wall_time_s=res.wall_time_s, start=res.start,
             start_from=res.start_from, sigma_force_N=res.sigma_force, sigma_disp_m=res.sigma_disp,
             residual_rms=res.residual_rms, singular_values=res.singular_values, residual_lag1=res.residual_lag1,
             warnings=res.warnings)
    if truth:
        d["truth"] = truth
        d["error"] = {k: v / 100.0 for k, v in errs.items()}
    return d


def _table(res, truth, errs, sigma_force_rel: float = 0.0):
    head = f"{'parameter':<14}{'estimate':>14}{'std err':>12}  {'unit':<6}"
    if truth:
        head += f"{'truth':>12}{'error %':>12}"
    click.echo(head)
    for k, v in res.values.items():
        ident = res.identifiable.get(k, True)
        if k in res.fixed:
            line = f"{k:<14}{v:>14.6g}{'fixed':>12}  {res.units.get(k, '-'):<6}"
        elif not ident:
            line = f"{k:<14}{'not identifiable':>26}  {res.units.get(k, '-'):<6}"
        else:
            line = f"{k:<14}{v:>14.6g}{res.stderr[k]:>12.3g}  {res.units.get(k, '-'):<6}"
        if truth and k in truth:
            line += f"{truth[k]:>12.6g}" + (f"{errs[k]:>12.3e}" if ident and k in errs else "")
        click.echo(line)
    sf = f"{res.sigma_force:.3g} N" if res.sigma_force is not None else "-"
    if res.sigma_force is not None and sigma_force_rel > 0:
        sf = f"{100 * sigma_force_rel:g} % of each reading, with a floor of {res.sigma_force:.3g} N in quadrature"
    sd = f"{res.sigma_disp:.3g} m" if res.sigma_disp is not None else "-"
    click.echo(f"fit: {res.iterations} iterations, {res.n_forward_runs} forward runs, {res.n_jacobians} Jacobians, "
               f"cost {res.cost:.4g}, {res.wall_time_s:.3g} s; start: {res.start_from}; stopped: {res.status}")
    click.echo(f"noise levels used: force {sf}, displacement {sd}; residual rms / noise: " +
               ", ".join(f"{k} {v:.3g}" for k, v in res.residual_rms.items()))
    for d in res.directions:
        click.echo(f"not identified: {d}")
    for w in res.warnings:
        click.echo(f"Warning: {w}", err=True)


def _compare(sc, data, names, template, opts, as_json, out=None):
    from ..updating import compare
    if len(names) < 2:
        raise InputError("--compare", "needs at least two models, comma-separated")
    try:
        c = compare(sc, data, [(n, template(n)) for n in names], opts)
    finally:
        opts.progress.done()
    order = c.ranking("bic")
    rank_of = {i: k for k, i in enumerate(order, 1)}

    def weak(r):
        return [] if r is None else [k for k, ok in r.identifiable.items() if not ok]

    if out is not None:
        import pandas as pd

        from .. import io
        rows = []
        for i, n in enumerate(c.names):
            r = c.results[i]
            row = {"model": n, "rank_bic": rank_of[i], "aic": c.aic[i], "bic": c.bic[i], "error": c.errors[i] or ""}
            if r is not None:
                row.update({f"{k}_hat": v for k, v in r.values.items()})
                row.update({f"{k}_se": v for k, v in r.stderr.items()})
                row.update(not_identifiable=", ".join(weak(r)), warnings="; ".join(r.warnings),
                           residual_lag1=r.residual_lag1, n_forward_runs=r.n_forward_runs)
            rows.append(row)
        units = {k: v for r in c.results if r is not None for k, v in r.units.items()}
        io.write_parquet_atomic(pd.DataFrame(rows), Path(out), kind="fit-compare",
                                units=io.column_units([k for row in rows for k in row], units))
    if as_json:
        click.echo(json.dumps(dict(ranking=[c.names[i] for i in order], models={
            n: dict(aic=c.aic[i], bic=c.bic[i], error=c.errors[i],
                    values=None if c.results[i] is None else c.results[i].values,
                    stderr=None if c.results[i] is None else c.results[i].stderr,
                    identifiable=None if c.results[i] is None else c.results[i].identifiable,
                    warnings=None if c.results[i] is None else c.results[i].warnings,
                    residual_rms=None if c.results[i] is None else c.results[i].residual_rms)
            for i, n in enumerate(c.names)}), sort_keys=True, default=float))
        return
    click.echo(f"{'rank':<6}{'model':<24}{'AIC':>14}{'BIC':>14}  residual rms / noise by phase")
    for rank, i in enumerate(order, 1):
        r = c.results[i]
        rms = "failed: " + c.errors[i] if r is None else ", ".join(f"{k} {v:.3g}" for k, v in r.residual_rms.items()
                                                                   if "/" in k)
        if weak(r):
            rms += f"; not identifiable: {', '.join(weak(r))}"
        click.echo(f"{rank:<6}{c.names[i]:<24}{c.aic[i]:>14.6g}{c.bic[i]:>14.6g}  {rms}")
