"""`rheobatch identify`: the Eq. 9 -> 8 -> 14 estimator on a folder of forces and node positions."""
from __future__ import annotations

import json
import math
from pathlib import Path

import click

from ..catalog import LAG_MULTIPLE, MAX_COND
from ..errors import InputError


OPTIONS = ("t1", "t2", "keep_end", "keep_fraction", "lag_multiple", "weights", "sigma_disp", "max_cond")


def _sigma(value: str):
    if value == "auto":
        return "auto"
    try:
        v = float(value)
    except ValueError:
        raise InputError("--sigma-disp", f"must be 'auto' or a number of metres >= 0 (got {value!r})") from None
    if not (math.isfinite(v) and v >= 0):
        raise InputError("--sigma-disp", f"must be 'auto' or a number of metres >= 0 (got {value!r})")
    return v


@click.command("identify")
@click.argument("folder", type=click.Path())
@click.option("--scene", "scene_path", type=click.Path(dir_okay=False), default=None,
              help="scene TOML with the mesh and protocol (measured data without run.json)")
@click.option("--t1", type=float, default=None,
              help=f"push-fit start [s] (default: the first sample >= {LAG_MULTIPLE:g} c1/E, at most 1/alpha)")
@click.option("--t2", type=float, default=None,
              help=f"keep-fit start [s] (default: the first sample >= t_p + {LAG_MULTIPLE:g} c1/E, at most 1/alpha)")
@click.option("--keep-end", type=float, default=None, help="keep-fit end [s] (default: by --keep-fraction)")
@click.option("--keep-fraction", type=float, default=0.05, show_default=True,
              help="default keep-fit end: where the total force falls to this fraction of F(t2)")
@click.option("--lag-multiple", type=float, default=LAG_MULTIPLE, show_default=True,
              help="default windows start this many c1/E after each phase start (0: at its first sample)")
@click.option("--weights", type=click.Choice(["relative", "uniform"]), default="relative", show_default=True,
              help="residual weights: relative (sensor error ~ reading) or uniform")
@click.option("--sigma-disp", default="auto", show_default=True,
              help="position noise sd [m] of the final displacements, for the standard errors; 'auto' "
                   "estimates it from the coordinates the protocol holds at zero, 0 leaves it out")
@click.option("--max-cond", type=float, default=MAX_COND, show_default=True,
              help="refuse the lambda2/mu2 split above this condition number")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object instead of the table")
@click.option("--out", type=click.Path(), default=None, help="write a one-row Parquet table")
@click.option("--overwrite", is_flag=True, help="replace an --out file that rheobatch wrote")
def identify_cmd(folder, scene_path, t1, t2, keep_end, keep_fraction, lag_multiple, weights, sigma_disp, max_cond,
                 as_json, out, overwrite):
    """Identify E [Pa], c1 [Pa*s], c2 [Pa*s] and Poisson ratio from FOLDER.

    FOLDER holds forces.{parquet,csv} (t, node, fy) and nodes.{parquet,csv} (node, ux, uy, uz,
    optionally x, y, z), plus run.json (from `rheobatch simulate`) or scene.toml (or --scene)
    for the mesh and protocol.  Exit 3: not identifiable; exit 4: a physically impossible estimate."""
    import pandas as pd

    from .. import io
    from ..identify import INTERMEDIATE, MEANING, PARAMS, UNITS, Settings, identify_observations
    if out is not None:
        io.check_out_file(Path(out), overwrite, inputs=[p for p in (folder, scene_path) if p])
    try:
        settings = Settings(t1=t1, t2=t2, keep_end=keep_end, keep_fraction=keep_fraction, weights=weights,
                            lag_multiple=lag_multiple, max_cond=max_cond, sigma_disp=_sigma(sigma_disp))
        obs = io.read_observations(Path(folder), Path(scene_path) if scene_path else None)
        est = identify_observations(obs, settings)
    except InputError as e:
        if e.field in OPTIONS:  # the library names its Settings field; here the user typed the option
            raise InputError(f"--{e.field.replace('_', '-')}", e.message) from None
        raise
    truth = obs.truth
    errs = est.errors_pct(truth) if truth else {}
    if out is not None:
        row = {"source": str(folder), **est.as_row()}
        if truth:
            row.update({k: v for k, v in truth.items()})
            row.update({f"err_{k}": (v / 100.0 if v is not None else float("nan")) for k, v in errs.items()})
        io.write_parquet_atomic(pd.DataFrame([row]), Path(out), kind="estimate", units=io.column_units(row, UNITS))
    if as_json:
        d = {k: est.values[k] for k in (*PARAMS, *INTERMEDIATE)}
        d["stderr"] = est.stderr
        d["units"] = {k: UNITS[k] for k in (*PARAMS, *INTERMEDIATE)}  # of the values and standard errors
        d["stderr_includes"] = est.diagnostics["stderr_includes"]
        d["diagnostics"] = est.diagnostics
        d["warnings"] = est.warnings
        if truth:
            d["truth"] = truth
            d["error"] = {k: (None if v is None else v / 100.0) for k, v in errs.items()}  # fractions
            d["error_unit"] = "fraction of the truth (the table's error % is 100 x)"
        click.echo(json.dumps(d, sort_keys=True))
        _verdict(est)
        return
    head = f"{'parameter':<10}{'estimate':>14}{'std err':>12}  {'unit':<6}"
    if truth:
        head += f"{'truth':>10}{'error %':>12}"
    click.echo(head + "  meaning")
    for k in (*PARAMS, *INTERMEDIATE):
        line = f"{k:<10}{est.values[k]:>14.6g}{est.stderr[k]:>12.3g}  {UNITS[k]:<6}"
        if truth:
            e = errs.get(k)
            line += f"{truth[k]:>10.6g}{e:>12.3e}" if e is not None else (f"{truth[k]:>10.6g}{'':>12}"
                                                                          if k in truth else " " * 22)
        click.echo(f"{line}  {MEANING[k]}")
    dg = est.diagnostics
    click.echo(f"windows: push [{dg['t1']:g}, t_p] s ({dg['n_push']} samples), "
               f"keep [{dg['t2']:g}, {dg['keep_end']:g}] s ({dg['n_keep']} samples): {dg['windows']}")
    click.echo(f"residual rms / peak: push {dg['rms_push']:.2e}, keep {dg['rms_keep']:.2e}; "
               f"cond(lambda2/mu2 split) {dg['cond_split']:.3g} (limit {dg['max_cond']:g})")
    click.echo(f"std errors include {dg['stderr_includes']}")
    for w in est.warnings:
        click.echo(f"warning: {w}")
    _verdict(est)


def _verdict(est):
    """Exit 3 after the table when a standard error says the data do not determine a value."""
    bad = est.imprecise()
    if bad:
        from ..errors import NotIdentifiable
        raise NotIdentifiable(bad[0], est.imprecise_text(bad[0]))
