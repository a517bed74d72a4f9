"""Command line: a thin layer that parses, calls the library and maps errors to one line.

Exit codes: 0 success; 1 a run that cannot proceed (SimulationError) or no memory;
2 bad input, including an output place that cannot be written; 3 parameters not
identifiable from the data; 4 an estimate outside the physical domain; 130 interrupted."""
from __future__ import annotations

import sys

import click

from .. import __version__
from ..errors import EstimateError, InputError, Interrupted, SimulationError
from .fit import fit_cmd
from .identify import identify_cmd
from .simulate import simulate_cmd
from .summary import summary_cmd


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(version=__version__, prog_name="rheobatch")
def cli():
    """Simulate rheological bodies and identify their physical parameters (SI units)."""


cli.add_command(simulate_cmd)
cli.add_command(identify_cmd)
cli.add_command(fit_cmd)
cli.add_command(summary_cmd)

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


# an error line quotes what the user gave; a quoted value longer than this is cut (a 20 MB
# node-set name must not become a 20 MB line), and no line is longer than MAX_LINE
QUOTED_CHARS = 80
MAX_LINE = 2000


def _one_line(text: str) -> str:
    import re
    line = " ".join(str(text).split())
    if len(line) <= QUOTED_CHARS:
        return line
    quoted = re.compile("'[^']{%d,}'|\"[^\"]{%d,}\"" % (QUOTED_CHARS, QUOTED_CHARS))
    line = quoted.sub(lambda m: f"{m.group(0)[:QUOTED_CHARS - 4]}...{m.group(0)[0]} "
                                f"({len(m.group(0)) - 2:,} characters)", line)
    return line if len(line) <= MAX_LINE else line[:MAX_LINE - 3] + "..."


def main(argv=None) -> int:
    """Entry point: every expected failure is one line on stderr and a non-zero exit."""
    code = _main(argv)
    if argv is None:
        # the console script is about to exit: spare the interpreter's final collection a walk
        # over numba's ~10^5 objects (measured 0.11 s of a 0.8 s simulate); tests call main()
        # with argv and keep their collector as it was
        import gc
        gc.freeze()
    return code


def _main(argv) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        # not cli.main: it turns Ctrl-C into Abort after printing a blank line
        with cli.make_context("rheobatch", args) as ctx:
            cli.invoke(ctx)
    except click.exceptions.Exit as e:
        return e.exit_code
    except click.exceptions.Abort:
        click.echo("Error: aborted", err=True)
        return 1
    except click.UsageError as e:
        if isinstance(e, getattr(click.exceptions, "NoArgsIsHelpError", ())):
            click.echo(e.ctx.get_help())
            return 0
        click.echo(f"Error: {_one_line(e.format_message())}", err=True)
        return InputError.exit_code
    except (InputError, EstimateError, SimulationError) as e:  # each class carries its exit code (errors.py)
        click.echo(f"Error: {_one_line(e)}", err=True)
        return e.exit_code
    except Interrupted as e:
        click.echo(f"Error: interrupted: {_one_line(e.message)}", err=True)
        return e.exit_code
    except KeyboardInterrupt:
        click.echo("Error: interrupted", err=True)
        return Interrupted.exit_code
    except BrokenPipeError:  # `rheobatch identify DIR | head`: the reader left; say nothing, as cat does
        import os
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush does not raise again
        return 141  # 128 + SIGPIPE, what a shell reports for a tool the pipe closed
    except OSError as e:  # a place that changed under the run (permissions, disk full)
        where = e.filename or "output"
        click.echo(f"Error: {where}: {_one_line(e.strerror or e)}", err=True)
        return InputError.exit_code
    except MemoryError:
        click.echo("Error: memory: the run needs more memory than this machine has; use a smaller mesh or grid",
                   err=True)
        return SimulationError.exit_code
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
