"""What the estimator is asked (Settings) and what it answers (Estimate)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

from ..columns import INTERMEDIATE, PARAMS, UNITS, relative_error  # noqa: F401  (re-exported)
MEANING = {"E": "Voigt spring modulus",
           "c1": "Voigt dashpot viscosity",
           "c2": "series (plastic) dashpot viscosity",
           "gamma": "Poisson ratio",
           "alpha": "keep-phase relaxation rate E/(c1+c2) (Eq. 9)",
           "lambda2": "series dashpot, Lame lambda mode (Eq. 8)",
           "mu2": "series dashpot, Lame mu mode (Eq. 8)",
           "r": "force ratio F_p/F_k at t_p = (c1+c2)/c2 (Eq. 14)"}

# Lag-aware default windows: each phase starts with a transient that decays over the Voigt
# retardation time c1/E; the fits start LAG_MULTIPLE c1/E after the phase start (at most
# 1/alpha).  Measured on case 1 with the default integrator: c1 is 2.1e-2 % off with no lag,
# 1.6e-4 % at 6 c1/E, 1.8e-5 % at 8 c1/E; 8 is the smallest multiple meeting 1e-4 %.
from ..catalog import LAG_MULTIPLE  # noqa: E402

# ... but never more than this fraction of the phase, so >= 3/4 of its samples remain
LAG_CAP = 0.25
# ... and only on clean data: where the first pass's residual RMS exceeds this fraction of
# the peak force, noise outweighs the transient and the plain windows are more precise.
# Case 1: the transient biases c1 by 2.1e-4; the lag costs c1 precision 0.23 x the relative
# noise sd (RMSE 0.62 % -> 0.85 % at 1 %), and a relative sd s shows as an RMS of 0.65 s; the
# two balance near an RMS of 2e-4.  Simulated records show 1e-9 .. 4e-6.
LAG_MAX_NOISE = 1e-4
# cond of the normalised [a, b] above which the lambda2 / mu2 split is refused.  On the
# paper mesh cond ~ 5 / nu (nu = 0.01: 505; nu = 0.001: 5,100; nu = 0: 5e15, a and b collinear),
# and relative errors in a, b reach lambda2 / mu2 amplified by up to cond.
from ..catalog import MAX_COND  # noqa: E402


# a standard error above these is a verdict (exit 3), not a number to report
MAX_REL_SE = 0.5  # of the value, for E, c1, c2
MAX_POISSON_SE = 0.1  # absolute, for the Poisson ratio (the fit's practical limit)


@dataclass(frozen=True)
class Settings:
    """Fit windows [s], weighting and limits.  None means the documented default:
    t1 = the first sample at or after lag; t2 = the first sample at or after t_p + lag,
    with lag = min(lag_multiple * c1/E, 1/alpha) from a first pass on the plain windows
    (first sample after 0 and after t_p), capped at LAG_CAP of each phase; no lag (the plain
    windows) when lag_multiple = 0 or the first pass's residual RMS exceeds lag_max_noise of
    the peak force; keep_end = the last keep sample where
    the total force is still >= keep_fraction of its value at t2.

    sigma_disp [m]: the sd of the position noise on each final displacement component, for
    the standard errors; "auto" estimates it from the coordinates the protocol holds at zero
    (bottom x, y, z; top x, z), 0 leaves position noise out."""

    t1: float | None = None
    t2: float | None = None
    keep_end: float | None = None
    keep_fraction: float = 0.05
    weights: str = "relative"
    min_samples: int = 4
    lag_multiple: float = LAG_MULTIPLE
    lag_max_noise: float = LAG_MAX_NOISE
    max_cond: float = MAX_COND
    sigma_disp: float | str = "auto"

    def __post_init__(self):
        if self.weights not in ("relative", "uniform"):
            raise InputError("weights", f"must be 'relative' or 'uniform' (got {self.weights!r})")
        if not (0 < self.keep_fraction < 1):
            raise InputError("keep_fraction", f"must be in (0, 1) (got {self.keep_fraction!r})")
        for name in ("t1", "t2", "keep_end"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
                raise InputError(name, f"must be a number of seconds (got {v!r})")
        if not _number(self.lag_multiple) or self.lag_multiple < 0:
            raise InputError("lag_multiple", f"must be a number >= 0 (got {self.lag_multiple!r})")
        if not _number(self.lag_max_noise) or self.lag_max_noise < 0:
            raise InputError("lag_max_noise", f"must be a number >= 0 (got {self.lag_max_noise!r})")
        if not _number(self.max_cond) or self.max_cond <= 1:
            raise InputError("max_cond", f"must be a number > 1 (got {self.max_cond!r})")
        if self.sigma_disp != "auto" and (not _number(self.sigma_disp) or self.sigma_disp < 0):
            raise InputError("sigma_disp", f"must be 'auto' or a number of metres >= 0 (got {self.sigma_disp!r})")


def _number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


@dataclass
class Estimate:
    """The closed-form estimator's answer: values and stderr by name (E [Pa], c1 [Pa*s],
    c2 [Pa*s], gamma, alpha [1/s], lambda2 [Pa*s], mu2 [Pa*s], r), diagnostics (fit windows
    [s], residual RMS, condition number of the lambda2 / mu2 split) and warnings."""

    values: dict  # E [Pa], c1 [Pa*s], c2 [Pa*s], gamma [-], alpha [1/s], lambda2, mu2 [Pa*s], r [-]
    stderr: dict
    diagnostics: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)

    def imprecise(self) -> list[str]:
        """The parameters the data do not determine to better than MAX_REL_SE of their value
        (MAX_POISSON_SE for the Poisson ratio, whose value can be near 0): a verdict, not a
        number to report."""
        out = []
        for k in PARAMS:
            v, se = self.values[k], self.stderr[k]
            limit = MAX_POISSON_SE if k == "gamma" else MAX_REL_SE * abs(v)
            if not se <= limit:
                out.append(k)
        return out

    def imprecise_text(self, k: str) -> str:
        """Why parameter k's value is not reported: its standard error [its unit] against the limit."""
        v, se = self.values[k], self.stderr[k]
        limit = f"{MAX_POISSON_SE:g}" if k == "gamma" else f"{100 * MAX_REL_SE:g} % of the value"
        return (f"standard error {se:.3g} {UNITS[k]} for {k} = {v:.4g}, over {limit}: these data do not determine "
                "it (more samples, less noise, or a longer push and keep)")

    def errors(self, truth: dict) -> dict:
        """Relative errors (fractions, as in every table rheobatch writes); None where the
        truth is 0 (a relative error is undefined)."""
        return {k: (relative_error(self.values[k], truth[k]) if truth[k] != 0 else None)
                for k in PARAMS if k in truth}

    def errors_pct(self, truth: dict) -> dict:
        """Relative errors [%] (for display)."""
        return {k: (None if v is None else 100.0 * v) for k, v in self.errors(truth).items()}

    def as_row(self) -> dict:
        """One flat row: <name>_hat, <name>_se (units as in values), diag_<key>, warnings."""
        row = {f"{k}_hat": v for k, v in self.values.items()}
        row.update({f"{k}_se": v for k, v in self.stderr.items()})
        # the same names as the sweep tables' diagnostics columns
        row.update({k: v for k, v in self.diagnostics.items() if np.isscalar(v) and k not in row})
        row["warnings"] = "; ".join(self.warnings)
        return row
