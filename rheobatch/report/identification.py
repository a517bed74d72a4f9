"""The closed-form estimator's table in a run's report."""
from __future__ import annotations

from pathlib import Path

from ..columns import PARAMS
from ..errors import InputError
from .doc import _Doc


def _identification(folder: Path, doc: _Doc):
    """The closed-form estimator (Eq. 9 -> 8 -> 14) on the run's own data, with its defaults."""
    from .. import io
    from ..errors import EstimateError, ImplausibleEstimate
    from ..identify import MEANING, UNITS, identify_observations
    doc.add("## Identification (closed-form estimator, default windows)", "")
    try:
        obs = io.read_observations(folder)
        est = identify_observations(obs)
    except ImplausibleEstimate as e:
        doc.add(f"The estimate is physically impossible, so it is not shown: {e}")
        return
    except (InputError, EstimateError) as e:
        doc.add(f"The closed-form estimator refuses these data: {e}")
        return
    truth = obs.truth or {}
    errs = est.errors_pct(truth) if truth else {}
    head = "| parameter | estimate | std err | unit |" + (" truth | error % |" if truth else "") + " meaning |"
    doc.add(head, "|" + "---|" * (head.count("|") - 1))
    for k in PARAMS:
        line = f"| {k} | {est.values[k]:.6g} | {est.stderr[k]:.3g} | {UNITS[k]} |"
        if truth:
            e = errs.get(k)
            line += f" {truth[k]:.6g} | {'-' if e is None else f'{e:.3e}'} |"
        doc.add(line + f" {MEANING[k]} |")
    dg = est.diagnostics
    doc.add("", f"Windows: push [{dg['t1']:g}, t_p] s ({dg['n_push']} samples), keep [{dg['t2']:g}, "
            f"{dg['keep_end']:g}] s ({dg['n_keep']} samples); residual rms / peak: push {dg['rms_push']:.2e}, "
            f"keep {dg['rms_keep']:.2e}; cond(lambda2/mu2 split) {dg['cond_split']:.3g}.")
    for w in est.warnings:
        doc.add(f"Warning: {w}")
