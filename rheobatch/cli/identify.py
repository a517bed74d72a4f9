"""`rheobatch identify` (placeholder until the estimator lands)."""
import click


@click.command("identify")
def identify_cmd():
    """Identify E, c1, c2 and Poisson ratio (not built yet)."""
    raise click.UsageError("identify is not built yet")
