"""`rheobatch identify`: the Eq. 9 -> 8 -> 14 estimator on a folder of forces and node positions."""
from __future__ import annotations

import json
from pathlib import Path

import click
import pandas as pd

from .. import io
from ..errors import InputError
from ..identify import PARAMS, Settings, identify_observations

UNITS = {"E": "Pa", "c1": "Pa*s", "c2": "Pa*s", "gamma": "-", "alpha": "1/s", "lambda2": "Pa*s",
         "mu2": "Pa*s", "r": "-"}


@click.command("identify")
@click.argument("folder", type=click.Path())
@click.option("--scene", "scene_path", type=click.Path(dir_okay=False), default=None,
              help="scene TOML with the mesh and protocol (measured data without run.json)")
@click.option("--t1", type=float, default=None, help="push-fit start [s] (default: first sample after 0)")
@click.option("--t2", type=float, default=None, help="keep-fit start [s] (default: first sample after t_p)")
@click.option("--keep-end", type=float, default=None, help="keep-fit end [s] (default: by --keep-fraction)")
@click.option("--keep-fraction", type=float, default=0.05, show_default=True,
              help="default keep-fit end: where the total force falls to this fraction of F(t2)")
@click.option("--weights", type=click.Choice(["relative", "uniform"]), default="relative", show_default=True,
              help="residual weights: relative (sensor error ~ reading) or uniform")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object instead of the table")
@click.option("--out", type=click.Path(dir_okay=False), default=None, help="write a one-row Parquet table")
@click.option("--overwrite", is_flag=True, help="replace an existing --out file")
def identify_cmd(folder, scene_path, t1, t2, keep_end, keep_fraction, weights, as_json, out, overwrite):
    """Identify E [Pa], c1 [Pa*s], c2 [Pa*s] and Poisson ratio from FOLDER.

    FOLDER holds forces.{parquet,csv} (t, node, fy) and nodes.{parquet,csv} (node, ux, uy, uz),
    plus run.json (from `rheobatch simulate`) or scene.toml (or --scene) for the mesh and protocol."""
    if out is not None:
        outp = Path(out)
        if outp.exists() and not overwrite:
            raise InputError("--out", f"{outp} exists; choose a new file or pass --overwrite")
        if not outp.resolve().parent.is_dir():
            raise InputError("--out", f"folder {outp.resolve().parent} does not exist")
    settings = Settings(t1=t1, t2=t2, keep_end=keep_end, keep_fraction=keep_fraction, weights=weights)
    obs = io.read_observations(Path(folder), Path(scene_path) if scene_path else None)
    est = identify_observations(obs, settings)
    truth = obs.truth
    errs = est.errors_pct(truth) if truth else {}
    if out is not None:
        row = {"source": str(folder), **est.as_row()}
        if truth:
            row.update({k: v for k, v in truth.items()})
            row.update({f"err_{k}_pct": v for k, v in errs.items()})
        io.write_parquet_atomic(pd.DataFrame([row]), Path(out))
    if as_json:
        d = {k: est.values[k] for k in (*PARAMS, "alpha", "lambda2", "mu2", "r")}
        d["stderr"] = est.stderr
        d["diagnostics"] = est.diagnostics
        if truth:
            d["truth"] = truth
            d["error_pct"] = errs
        click.echo(json.dumps(d, sort_keys=True))
        return
    head = f"{'parameter':<10}{'estimate':>14}{'std err':>12}  {'unit':<6}"
    if truth:
        head += f"{'truth':>10}{'error %':>12}"
    click.echo(head)
    for k in (*PARAMS, "alpha", "lambda2", "mu2", "r"):
        line = f"{k:<10}{est.values[k]:>14.6g}{est.stderr[k]:>12.3g}  {UNITS[k]:<6}"
        if truth and k in truth:
            line += f"{truth[k]:>10.6g}{errs[k]:>12.3e}"
        click.echo(line)
    dg = est.diagnostics
    click.echo(f"windows: push [{dg['t1']:g}, t_p] s ({dg['n_push']} samples), keep [{dg['t2']:g}, {dg['keep_end']:g}] s "
               f"({dg['n_keep']} samples); residual rms / peak: push {dg['rms_push']:.2e}, keep {dg['rms_keep']:.2e}; "
               f"cond(lambda2/mu2 split) {dg['cond_split']:.3g}")
