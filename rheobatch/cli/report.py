"""`rheobatch report` and `rheobatch export-vtu`."""
from __future__ import annotations

from pathlib import Path

import click


@click.command("report")
@click.argument("folder", type=click.Path())
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="report folder (default: FOLDER/report); use it when FOLDER is read-only")
@click.option("--overwrite", is_flag=True, help="replace an earlier report")
def report_cmd(folder, out, overwrite):
    """Write a Markdown report with PNG figures for FOLDER (simulate, sweep or accuracy-study folder)."""
    from ..report import build_report
    md = build_report(Path(folder), Path(out) if out else None, overwrite=overwrite)
    click.echo(f"wrote {md}")


@click.command("export-vtu")
@click.argument("folder", type=click.Path())
@click.option("--every", type=int, default=1, show_default=True, help="write every k-th output time")
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="VTU folder (default: FOLDER/vtu); use it when FOLDER is read-only")
@click.option("--overwrite", is_flag=True, help="replace an earlier export")
def export_vtu_cmd(folder, every, out, overwrite):
    """Write *.vtu and run.pvd (deformed mesh over time, with bottom forces) for ParaView."""
    from ..report import export_vtu
    pvd = export_vtu(Path(folder), every, Path(out) if out else None, overwrite=overwrite)
    click.echo(f"wrote {pvd}")
