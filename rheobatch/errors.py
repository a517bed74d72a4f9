"""Errors that the command line turns into one line and exit code 2."""


class InputError(ValueError):
    """Bad user input.  `field` names the scene key, column or option at fault."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


class SimulationError(RuntimeError):
    """A run that cannot proceed (instability, inverted element, step limit)."""
