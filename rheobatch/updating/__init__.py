"""Model updating (FEMU): fit the simulator itself to measured forces and displacements by
weighted least squares, with standard errors, correlations and an identifiability verdict.

    fit(scene, data, FitOptions(...)) -> FitResult

The forward map is the scene's own run (rheobatch.forward.ForwardModel: its effects, a step
plan frozen at the start).  The fit works in log coordinates for moduli and viscosities and
in the Poisson ratio itself (bounded to (-1, 0.5)), with scipy's trust-region reflective
least_squares.  Jacobians are forward finite differences, the p perturbed parameter sets run
as one batch, or tangent sensitivities (FitOptions(jacobian="tangent"), `fit --jacobian
tangent`: solvers.tangent and solvers.closed_form_tangent, where the solver has them; the
residuals at a new point then come from the same run).  The default, "auto", takes tangents
where they cost less: on closed-form plans.  The forward model keeps the observables of the
parameter sets it ran, so the identifiability tests, the optimiser's passes and the final Jacobian share their runs.
The start is the closed-form estimate (Eq. 9 -> 8 -> 14) where its data exist
(per-node forces and final displacements of a uniform three-element body), otherwise the best
point of a small Latin-hypercube search around the scene's material.

Residuals: (simulated - measured) / sigma, per force sample (per node or total) and per
displacement component.  sigma_force [N] and sigma_disp [m] are the noise levels; where not
given they are estimated from the residuals of a first fit (each group's RMS) and the fit is
repeated with them, so the weights and the covariance follow the data.  sigma_force_rel adds
a noise proportional to the reading (a sensor whose error is a fraction of its value).

Uncertainty: cov = (J^T J)^-1 of the weighted residuals at the solution (Gauss-Newton);
standard errors and correlations follow.  Identifiability: the singular values of J (columns
in log units for moduli, in units of 0.1 for the Poisson ratio); a direction whose singular
value is below IDENT_RCOND times the largest is poorly determined, and the parameters it
mixes are named.
"""
from __future__ import annotations

from ..data import Measurements
from .diagnostics import IDENT_RCOND, information
from .fit import IDENT_SE_LOG, fit
from .problem import FD_STEP, POISSON_SCALE, observed_for
from .curves import fitted_curves
from .selection import CANDIDATES, Comparison, candidate, compare, expand, model_from_file, model_template
from .types import Data, Direction, FitOptions, FitResult

__all__ = ["CANDIDATES", "Comparison", "Data", "Direction", "FD_STEP", "FitOptions", "FitResult", "IDENT_RCOND",
           "IDENT_SE_LOG", "Measurements", "POISSON_SCALE", "candidate", "compare", "expand", "fit", "fitted_curves",
           "information", "model_from_file", "model_template", "observed_for"]
