"""Where a fit starts: given values, the closed-form estimate (Eq. 9 -> 8 -> 14) where its
data exist, or the best point of a small Latin-hypercube search around the scene's material."""
from __future__ import annotations

import math

import numpy as np

from ..errors import InputError, SimulationError
from ..forward import ForwardModel
from .problem import _Problem, given_sigma, unit_sigma
from .types import Data, FitOptions

START_RCOND = 1e-4  # looser at the start: a direction nearly flat there is held while the others converge
LHS_POINTS = 16


def _start(scene, data: Data, opts: FitOptions, fm: ForwardModel, free: list) -> tuple[dict, str]:
    """(start values, how they were found)."""
    if opts.start is not None:
        return {**fm.start(), **opts.start}, "given", []
    if (data.forces is not None and opts.forces == "nodes" and data.u_final is not None and data.full_u
            and (data.disp_nodes is None or len(data.disp_nodes) == scene.mesh.n_nodes)
            and scene.material.is_three_element() and data.times is not None):
        # the closed-form estimate of the body as if it were uniform: the start of every region
        try:
            from ..identify import identify
            pr = scene.protocol
            est = identify(data.times, data.forces, data.u_final, scene.mesh, pr.t_push, pr.t_keep,
                           nodes=data.nodes, boundary=scene.boundary)
            v = est.values
            if all(math.isfinite(v[k]) for k in ("E", "c1", "c2", "gamma")) and v["E"] > 0 and v["c1"] > 0 and \
                    v["c2"] > 0 and -1 < v["gamma"] < 0.5:
                key = {"E": "E", "c1": "c1", "c2": "c2", "poisson": "gamma"}
                start = {p.name: v[key[p.key]] for p in fm.params}
                how = "closed-form estimate" + ("" if scene.material.uniform else " (of the body as uniform)")
                return start, how, []
        except (InputError, SimulationError, np.linalg.LinAlgError, ValueError):
            pass
    return _lhs_start(fm, data, opts, free)


def _lhs_start(fm: ForwardModel, data: Data, opts: FitOptions, free: list) -> tuple[dict, str, list]:
    """The best of a Latin-hypercube sample: moduli within a factor 10 of the scene's values
    (log-uniform), Poisson ratios in [0.05, 0.48]; one batched run.  Also returns the next
    best points (best first), for a restart."""
    rng = np.random.default_rng(opts.seed)
    base = fm.start()
    # each group weighted by its given noise or 1e-3 of its own peak (tracks too: not the
    # final displacements' scale, which a record without a nodes file does not have)
    prob = _Problem(fm, data, opts, free, {**unit_sigma(data, opts), **given_sigma(opts)})
    scaled = ""
    if data.forces is not None and opts.forces != "none":
        # the forces of a linear body scale with all its moduli and viscosities together: one
        # run sets the level, so a record in other units or of a much stiffer body starts right
        nf = prob._force_data().size
        pred = prob.predictions([{**base, **opts.fix}])[0]
        if pred is not None:
            pf, yf = pred[:nf], prob.y[:nf]
            k = float(pf @ yf / (pf @ pf)) if pf @ pf > 0 else float("nan")
            if math.isfinite(k) and k > 0 and not 1 / 3 < k < 3:
                base = {name: v * k if fm.parameter(name).positive and name not in opts.fix else v
                        for name, v in base.items()}
                scaled = f", around the scene's moduli and viscosities x {k:.3g} (the force level)"
    n = LHS_POINTS
    sets = []
    cols = {}
    for p in free:
        u = (rng.permutation(n) + rng.random(n)) / n
        cols[p.name] = base[p.name] * 10 ** (2 * u - 1) if p.positive else 0.05 + 0.43 * u
    for i in range(n):
        v = dict(base)
        v.update({k: float(c[i]) for k, c in cols.items()})
        v.update(opts.fix)
        sets.append(v)
    sets.append({**base, **opts.fix})
    preds = prob.predictions(sets)
    w = prob.weights()
    costs = [np.inf if p is None else float(np.sum(((p - prob.y) * w) ** 2)) for p in preds]
    order = [int(i) for i in np.argsort(costs) if np.isfinite(costs[i])]
    if not order:
        raise SimulationError("fit: every start point of the Latin-hypercube search failed to run")
    return sets[order[0]], f"best of {len(sets)} Latin-hypercube points{scaled}", [sets[i] for i in order[1:]]

