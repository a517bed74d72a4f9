"""Identification of E, c1, c2 and the Poisson ratio from bottom forces and final positions.

closed_form  the paper's estimator (Eq. 9 -> 8 -> 14)
windows      fit windows: the user's, checked, and the lag-aware defaults
uncertainty  standard errors (force and position noise, delta method)
checks       data against the scene before the fit, the estimate against physics after
settings     Settings (the question) and Estimate (the answer)
"""
from .closed_form import check_data, estimate, geometry_vectors, identify, identify_observations
from .settings import INTERMEDIATE, MEANING, PARAMS, UNITS, Estimate, Settings

__all__ = ["INTERMEDIATE", "MEANING", "PARAMS", "UNITS", "Estimate", "Settings", "check_data", "estimate",
           "geometry_vectors", "identify", "identify_observations"]
