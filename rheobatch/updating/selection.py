"""Model selection: the built-in candidate bodies, a model file, and compare() (each model
fitted to the same data, ranked by AIC and BIC)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError, SimulationError
from .diagnostics import information
from .fit import fit
from .types import Data, FitOptions

PRONY = tuple(f"prony-{n}" for n in range(1, 5))  # generalized Maxwell: a spring and n Maxwell branches
CANDIDATES = ("three-element", "three-element+spring", "two-three-element", "maxwell+spring", "voigt", *PRONY)


def expand(names: list[str]) -> list[str]:
    """Model names with "prony" standing for prony-1 .. prony-4 (the number of Maxwell
    branches chosen by comparing them)."""
    out = []
    for n in names:
        out.extend(PRONY if n == "prony" else [n])
    return list(dict.fromkeys(out))


def model_template(name: str, scene, field: str = "--model"):
    """The one rule for naming a model: a `.toml` path or an existing file is a model file
    (model_from_file), anything else a built-in candidate."""
    name = str(name)
    if name.endswith(".toml") or Path(name).is_file():
        return model_from_file(name, scene)
    return candidate(name, scene, field)


def candidate(name: str, scene, field: str = "--model"):
    """A named candidate model as a Material template (one region), its start values taken from
    the scene's first three-element branch (or E = 8 Pa, c1 = 5 Pa*s, c2 = 40 Pa*s).

    prony-n, the generalized Maxwell (Prony) body: an equilibrium spring (b0, E/4) and n
    Maxwell branches of E/n each, their relaxation times log-spaced from (c1 + c2)/E over a
    factor 100 of the protocol's push and keep (a fit orders them by relaxation time)."""
    from ..models import Branch, Material, RegionMaterial
    reg = scene.material.regions[0]
    te = next((b for b in reg.branches if b.kind == "three-element"), None)
    E, c1, c2 = (te.values if te is not None else (8.0, 5.0, 40.0))
    nu = reg.branches[0].poisson
    kinds = {
        "three-element": [Branch("three-element", (E, c1, c2), nu)],
        "three-element+spring": [Branch("three-element", (E, c1, c2), nu), Branch("spring", (E / 4,), nu)],
        "two-three-element": [Branch("three-element", (E, c1, c2), nu),
                              Branch("three-element", (E / 2, 4 * c1, 4 * c2), nu)],
        "maxwell+spring": [Branch("maxwell", (E, c2), nu), Branch("spring", (E / 4,), nu)],
        "voigt": [Branch("voigt", (E, c1), nu)],
    }
    for name_ in PRONY:
        n = int(name_.split("-")[1])
        kinds[name_] = [Branch("spring", (E / 4,), nu)] + [Branch("maxwell", (E / n, E / n * tau), nu)
                                                           for tau in _relaxation_times(n, E, c1, c2, scene)]
    if name not in kinds:
        raise InputError(field, f"unknown model {name!r} (built in: {', '.join(CANDIDATES)}; or a TOML file with "
                         "[[material.branches]])")
    return Material((RegionMaterial(tuple(kinds[name]), reg.density),) * len(scene.regions))


def _relaxation_times(n: int, E: float, c1: float, c2: float, scene) -> list[float]:
    """n start relaxation times [s]: (c1 + c2)/E for one; for more, log-spaced over a factor 100
    ending at the push and keep's duration (the times a record can show)."""
    tau = (c1 + c2) / E
    if n == 1:
        return [tau]
    pr = scene.protocol
    hi = max(pr.t_push + pr.t_keep, tau)
    return [hi * 100.0 ** (k / (n - 1) - 1.0) for k in range(n)]


def model_from_file(path, scene):
    """A Material template from a TOML file's [material] section (branches or E, c1, c2)."""
    from ..scene import read_toml
    d = read_toml(path, "model file")
    raw = scene.to_dict()
    mat = d.get("material")
    if not isinstance(mat, dict):
        raise InputError(str(path), "needs a [material] table (with [[material.branches]] or E, c1, c2)")
    new = {k: v for k, v in raw["material"].items() if k not in ("E", "c1", "c2", "branches")}
    new.update(mat)
    raw["material"] = new
    from ..scene import from_dict
    return from_dict(raw).material


@dataclass
class Comparison:
    names: list
    results: list  # FitResult per model (None where the fit failed)
    errors: list  # reason per model, or None
    aic: list
    bic: list

    def ranking(self, by: str = "bic") -> list[int]:
        crit = self.bic if by == "bic" else self.aic
        return sorted(range(len(self.names)), key=lambda i: (not math.isfinite(crit[i]), crit[i]))



def compare(scene, data: Data, models: list, opts: FitOptions | None = None) -> Comparison:
    """Fit each (name, Material template) to the same data; rank by AIC and BIC."""
    opts = opts or FitOptions()
    names, results, errors, aic, bic = [], [], [], [], []
    for name, template in models:
        names.append(name)
        try:
            sc = scene.with_material(template)
            res = fit(sc, data, FitOptions(**{**opts.__dict__, "start": None}))
            results.append(res)
            errors.append(None)
            # the likelihood with every group's noise given, else the profile over the estimated ones
            a, b = information(res, res.group_rss, not any(res.sigma_estimated.values()))
        except (InputError, SimulationError) as e:
            results.append(None)
            errors.append(str(e))
            a = b = math.inf
        aic.append(a)
        bic.append(b)
    return Comparison(names, results, errors, aic, bic)
