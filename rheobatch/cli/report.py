"""`rheobatch report` and `rheobatch export-vtu`."""
from __future__ import annotations

import contextlib
from pathlib import Path

import click

REPORT_HELP = """Write a Markdown report with PNG figures for FOLDER: a simulate folder (forces, displacements,
deformed shape, closed-form identification table), a sweep folder (bias heat maps, noise box
plots and table) or an accuracy-study folder (accuracy against wall time, Pareto front).

With --fit FIT.parquet (written by `rheobatch fit FOLDER --out FIT.parquet`), FOLDER is the data
folder that was fitted (simulate output, or measured forces/nodes with run.json or scene.toml,
or --scene as given to fit): the report shows the data against the fitted model's curves and
the residuals (measured - fitted) per phase, for the forces and the final displacements, plus
the fitted parameters (a fit report only: report FOLDER without --fit, with another --out, for
the run's own figures).

The report goes to FOLDER/report unless --out says where; --overwrite replaces an earlier report."""


@click.command("report", help=REPORT_HELP)
@click.argument("folder", type=click.Path())
@click.option("--fit", "fit_path", type=click.Path(dir_okay=False), default=None,
              help="a `rheobatch fit --out` table of a fit to FOLDER's data: data against fitted curves, residuals")
@click.option("--scene", "scene_path", type=click.Path(dir_okay=False), default=None,
              help="with --fit: the scene TOML of measured data without run.json or scene.toml")
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="report folder (default: FOLDER/report); use it when FOLDER is read-only")
@click.option("--overwrite", is_flag=True, help="replace an earlier report")
def report_cmd(folder, fit_path, scene_path, out, overwrite):
    from ..report import build_report
    target = Path(out) if out else Path(folder) / "report"
    with _held(target):  # one run on the report folder at a time, for the whole run
        md = build_report(Path(folder), Path(out) if out else None, overwrite=overwrite,
                          fit=Path(fit_path) if fit_path else None,
                          scene_path=Path(scene_path) if scene_path else None)
    click.echo(f"wrote {md}")


@contextlib.contextmanager
def _held(target: Path):
    """io.holding(target), saying what it removed of killed runs."""
    from .. import io
    with io.holding(target) as notes:
        for note in notes:
            click.echo(f"Note: {note}", err=True)
        yield


@click.command("export-vtu")
@click.argument("folder", type=click.Path())
@click.option("--every", type=int, default=1, show_default=True,
              help="write every k-th output time (and the last)")
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="VTU folder (default: FOLDER/vtu); use it when FOLDER is read-only")
@click.option("--overwrite", is_flag=True, help="replace an earlier export (none of its files remain)")
@click.option("--quiet", is_flag=True, help="print nothing but errors")
def export_vtu_cmd(folder, every, out, overwrite, quiet):
    """Write step_NNNNN.vtu and run.pvd for ParaView: the undeformed mesh with the point field
    `displacement` [m] (Warp By Vector, scale 1, shows the deformed body) and `support_reaction`
    [N]; cell fields region_id, volumetric_strain, strain, stress_lambda, stress_mu, stress [Pa]
    and the dashpot strains (internal variables, recomputed from the displacement history).
    rheobatch.json in the folder describes every field."""
    from ..vtu import export_vtu, stress_note
    with _held(Path(out) if out else Path(folder) / "vtu"):
        pvd = export_vtu(Path(folder), every, Path(out) if out else None, overwrite=overwrite)
    if quiet:
        return
    click.echo(f"wrote {pvd}")
    note = stress_note(pvd.parent)
    if note:
        click.echo(f"Note: {note}", err=True)
