"""Errors that the command line turns into one line and a documented exit code.

exit 1  SimulationError: a run that cannot proceed
exit 2  InputError: bad input (scene, spec, options, data files, output place)
exit 3  NotIdentifiable: the data do not determine the parameters (ill-conditioned split)
exit 4  ImplausibleEstimate: the estimator's answer is outside the physical domain
exit 130 Interrupted (Ctrl-C): state left resumable where the command supports it
"""


class InputError(ValueError):
    """Bad user input.  `field` names the scene key, column or option at fault."""

    exit_code = 2

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


class SimulationError(RuntimeError):
    """A run that cannot proceed (instability, inverted element, step limit)."""

    exit_code = 1


class EstimateError(ValueError):
    """The estimator ran but its answer must not be reported as a result.  Not an
    InputError: the input was well-formed, the data just do not support an estimate."""

    exit_code = 1

    def __init__(self, field: str, message: str, values: dict | None = None):
        self.field = field
        self.message = message
        self.values = values or {}  # the estimates as computed, for the record (sweep rows)
        super().__init__(f"{field}: {message}")


class NotIdentifiable(EstimateError):
    """The lambda2 / mu2 split (or another stage) is too ill-conditioned to solve."""

    exit_code = 3


class ImplausibleEstimate(EstimateError):
    """E, c1 or c2 <= 0, or a Poisson ratio outside (-1, 0.5)."""

    exit_code = 4


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, with a message saying what was kept."""

    exit_code = 130

    def __init__(self, message: str):
        self.message = message
        super().__init__(message)
