"""Command line: a thin layer that parses, calls the library and maps errors to one line."""
from __future__ import annotations

import sys

import click

from ..errors import InputError, SimulationError
from .identify import identify_cmd
from .simulate import simulate_cmd


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="rheobatch")
def cli():
    """Simulate rheological bodies and identify their physical parameters (SI units)."""


cli.add_command(simulate_cmd)
cli.add_command(identify_cmd)

try:  # command groups that need optional extras register themselves only when importable
    from .sweep import study_cmd, sweep_cmd
    cli.add_command(sweep_cmd)
    cli.add_command(study_cmd)
except ImportError:  # pragma: no cover
    pass
try:
    from .report import export_vtu_cmd, report_cmd
    cli.add_command(report_cmd)
    cli.add_command(export_vtu_cmd)
except ImportError:  # pragma: no cover
    pass


def main(argv=None) -> int:
    """Entry point: every expected failure is one line on stderr and a non-zero exit."""
    try:
        cli.main(args=argv, prog_name="rheobatch", standalone_mode=False)
    except click.exceptions.Exit as e:
        return e.exit_code
    except click.exceptions.Abort:
        click.echo("Error: aborted", err=True)
        return 1
    except click.UsageError as e:
        click.echo(f"Error: {e.format_message()}", err=True)
        return 2
    except InputError as e:
        click.echo(f"Error: {e}", err=True)
        return 2
    except SimulationError as e:
        click.echo(f"Error: {e}", err=True)
        return 1
    except KeyboardInterrupt:
        click.echo("Error: interrupted", err=True)
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
