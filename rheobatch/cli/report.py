"""`rheobatch report` and `rheobatch export-vtu`."""
from __future__ import annotations

from pathlib import Path

import click


@click.command("report")
@click.argument("folder", type=click.Path())
def report_cmd(folder):
    """Write FOLDER/report/report.md with PNG figures (simulate, sweep or accuracy-study folder)."""
    from ..report import build_report
    md = build_report(Path(folder))
    click.echo(f"wrote {md}")


@click.command("export-vtu")
@click.argument("folder", type=click.Path())
@click.option("--every", type=int, default=1, show_default=True, help="write every k-th output time")
def export_vtu_cmd(folder, every):
    """Write FOLDER/vtu/*.vtu and run.pvd (deformed mesh over time, with bottom forces) for ParaView."""
    from ..report import export_vtu
    pvd = export_vtu(Path(folder), every)
    click.echo(f"wrote {pvd}")
