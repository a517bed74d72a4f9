"""`rheobatch summary`: a sweep's state in the terminal (also while it runs)."""
from __future__ import annotations

from pathlib import Path

import click

# a pipe or a file gets lines of this width; a terminal gets its own width
DEFAULT_WIDTH = 100


@click.command("summary")
@click.argument("folder", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="print one JSON object instead of the text")
def summary_cmd(folder, as_json):
    """Show the sweep in FOLDER: chunks done, rows by status, the most common failure reasons
    and relative-error quantiles (fractions) per parameter and noise level.

    Reads only finished chunks, so it works while `rheobatch sweep` is still running."""
    # imported here, not at the top: `rheobatch --help` must not pay for pandas
    import json
    import shutil
    import sys

    from ..summary import format_summary, summarize
    s = summarize(Path(folder))
    if as_json:
        click.echo(json.dumps(s, sort_keys=True))
        return
    width = shutil.get_terminal_size((DEFAULT_WIDTH, 24)).columns if sys.stdout.isatty() else DEFAULT_WIDTH
    for line in format_summary(s, width=max(40, width)):
        click.echo(line)
