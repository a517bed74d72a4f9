"""The names and defaults the command line offers, in a module that imports nothing, so that
`rheobatch --help` and each command's help start instantly (the heavy modules import these,
so each value has one source)."""

METHODS = ("auto", "closed-form", "semi-implicit", "quasi-static", "explicit", "reference")
SOLVERS = ("auto", "modal", "sparse", "large-strain")
PRESETS = ("paper-case-1", "paper-case-2")
LAG_MULTIPLE = 8.0  # identify: the default windows start this many c1/E after each phase start
MAX_COND = 1e3  # identify: refuse the lambda2 / mu2 split above this condition number
