"""The names every table rheobatch writes shares: parameters and their SI units, the sweep's
input and noise columns, grid-axis aliases, result columns, and the one relative error.

Import-free on purpose: the estimator, the sweep, the summary, the report and the command
line all read these, and none of them may pay for another's imports to do so.
"""
from __future__ import annotations

import math

# the closed-form estimator's parameters, as the columns name them (gamma: the Poisson ratio)
PARAMS = ("E", "c1", "c2", "gamma")
# what the estimator computes on the way (Eq. 9 -> 8 -> 14)
INTERMEDIATE = ("alpha", "lambda2", "mu2", "r")
UNITS = {"E": "Pa", "c1": "Pa*s", "c2": "Pa*s", "gamma": "-", "alpha": "1/s", "lambda2": "Pa*s",
         "mu2": "Pa*s", "r": "-"}

# one row's noise level: relative force sd (fraction), absolute force sd [N], position sd [m],
# and the force decimation (keep every k-th sample)
NOISE_COLUMNS = ("noise_force_rel", "noise_force_abs", "noise_disp_abs", "sample_every")
NOISE_DEFAULTS = {"noise_force_rel": 0.0, "noise_force_abs": 0.0, "noise_disp_abs": 0.0, "sample_every": 1}
# (axis name, unit, factor shown) of each noise column: the relative sd is shown in %
NOISE_LABELS = {"noise_force_rel": ("relative force sd", "%", 100.0), "noise_force_abs": ("force sd", "N", 1.0),
                "noise_disp_abs": ("position sd", "m", 1.0), "sample_every": ("every k-th sample", "-", 1.0)}

# short grid-axis names of a sweep spec -> the scene key ("section.key") they vary
ALIASES = {"E": "material.E", "c1": "material.c1", "c2": "material.c2", "poisson": "material.poisson",
           "gamma": "material.poisson", "density": "material.density", "depth": "protocol.depth",
           "t_push": "protocol.t_push", "t_keep": "protocol.t_keep", "t_release": "protocol.t_release",
           "dt": "integrator.dt", "method": "integrator.method", "nodes": "mesh.nodes", "dim": "mesh.dim",
           "iv_update": "integrator.iv_update", "inertia": "effects.inertia"}

# the sweep's input columns (one per row: what the point ran) and their units
INPUT_COLUMNS = ("E", "c1", "c2", "gamma", "density", "d", "tp", "tk", "tr", "dt", "tolerance", "nodes", "dim",
                 "effects")
INPUT_UNITS = {"E": "Pa", "c1": "Pa*s", "c2": "Pa*s", "gamma": "-", "density": "kg/m^3", "d": "m", "tp": "s",
               "tk": "s", "tr": "s", "dt": "s", "tolerance": "-", "dim": "-", "nodes": "nodes per axis"}
# a grid axis (alias, or the last part of a dotted key) -> the input column that shows it
AXIS_COLUMNS = {"E": "E", "c1": "c1", "c2": "c2", "poisson": "gamma", "gamma": "gamma", "density": "density",
                "depth": "d", "t_push": "tp", "t_keep": "tk", "t_release": "tr", "dt": "dt", "tolerance": "tolerance",
                "method": "integrator", "nodes": "nodes", "dim": "dim", "inertia": "effects",
                "voigt_viscosity": "effects", "plastic_flow": "effects", "release": "effects"}

# the closed-form estimator's float columns of a sweep row (NaN where the row failed)
RESULT_FLOATS = [f"{p}_{s}" for p in PARAMS for s in ("hat", "se")] + [f"err_{p}" for p in PARAMS] + \
    ["alpha_hat", "lambda2_hat", "mu2_hat", "r_hat", "cond_split", "rms_push", "rms_keep", "t1", "t2", "keep_end",
     "lag_s", "sigma_disp"]
# the text columns of a sweep row
TEXT_COLUMNS = ("status", "error", "warnings", "fit_status", "fit_error", "fit_start", "fit_warnings")


def relative_error(hat, truth) -> float:
    """(hat - truth) / |truth|, a fraction: its sign is that of hat - truth whatever the sign
    of the truth (a negative Poisson ratio estimated too high has a positive error).  NaN where
    the truth is 0 or missing: a relative error of a true 0 is undefined, not infinite."""
    if truth is None or hat is None:
        return math.nan
    truth, hat = float(truth), float(hat)
    if truth == 0 or math.isnan(truth):
        return math.nan
    return (hat - truth) / abs(truth)
