"""Model selection: the built-in candidate bodies, a model file, and compare() (each model
fitted to the same data, ranked by AIC and BIC)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, SimulationError
from .diagnostics import information
from .fit import fit
from .types import Data, FitOptions

CANDIDATES = ("three-element", "three-element+spring", "two-three-element", "maxwell+spring", "voigt")


def model_template(name: str, scene, field: str = "--model"):
    """The one rule for naming a model: a `.toml` path or an existing file is a model file
    (model_from_file), anything else a built-in candidate."""
    name = str(name)
    if name.endswith(".toml") or Path(name).is_file():
        return model_from_file(name, scene)
    return candidate(name, scene, field)


def candidate(name: str, scene, field: str = "--model"):
    """A named candidate model as a Material template (one region), its start values taken from
    the scene's first three-element branch (or E = 8 Pa, c1 = 5 Pa*s, c2 = 40 Pa*s)."""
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
    if name not in kinds:
        raise InputError(field, f"unknown model {name!r} (built in: {', '.join(CANDIDATES)}; or a TOML file with "
                         "[[material.branches]])")
    return Material((RegionMaterial(tuple(kinds[name]), reg.density),) * len(scene.regions))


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


# ------------------------------------------------------------------ a fit's curves
def _fit_template(row: dict, sc):
    """The material template the fit varied (the scene's, or the --model it was given)."""
    model = str(row.get("model", "scene") or "scene")
    if model == "scene":
        return sc, model
    return sc.with_material(model_template(model, sc)), model


def _data_modes(folder: Path) -> tuple[str, str]:
    """(forces, displacements) modes of what the folder holds, for io.read_fit_data."""
    from ..io import _table_columns
    fpath = next((folder / f"forces{e}" for e in (".parquet", ".csv") if (folder / f"forces{e}").exists()), None)
    forces = "none"
    if fpath is not None:
        cols = _table_columns(fpath)
        forces = "total" if "F" in cols and "node" not in cols else "nodes"
    has_nodes = any((folder / f"nodes{e}").exists() for e in (".parquet", ".csv"))
    # "surface" reads any subset of the nodes (a scan), "final" would insist on all of them
    return forces, "surface" if has_nodes else "none"


def fitted_curves(folder: Path, row: dict, scene_path: Path | None = None) -> dict:
    """The data of `folder` and the fitted model's counterparts on the same samples.

    Returns dict(scene, names, values, phases (PhaseSpec), t (nt,), phase (nt,) index,
    F_data, F_fit (nt, nb) normal support forces [N] (nb = 1: a load cell), per_node,
    u_nodes, u_data, u_fit (n, dim) [m] final displacements or None, axis)."""
    from .. import io
    from ..forward import ForwardModel, Observed
    from ..models.parameters import layout
    from ..runner import run
    sc, _ = io.read_scene_of(folder, scene_path)
    sc, model = _fit_template(row, sc)
    names = [p.name for p in layout(sc.material, sc.regions)]
    missing = [n for n in names if f"{n}_hat" not in row]
    if missing:
        have = sorted(k[:-4] for k in row if k.endswith("_hat"))
        raise InputError("--fit", f"the table has no value for {missing[0]} (it holds {', '.join(have)}): it was "
                         f"fitted to another body than the scene of {folder}")
    values = {n: float(row[f"{n}_hat"]) for n in names}
    forces, disp = _data_modes(folder)
    if forces == "none" and disp == "none":
        raise InputError("DIR", f"{folder} holds no forces or nodes table to compare the fit with")
    _, data, _ = io.read_fit_data(folder, scene_path, forces=forces, displacements=disp)
    method = row.get("integrator") if isinstance(row.get("integrator"), str) else None
    fm = ForwardModel(sc, Observed(forces="none", disp="none"), method=method)
    fm.refine_at(values)  # the fit re-freezes its step plan the same way at its solution
    res = run(fm.plan, [fm.material(values)], store_u=data.track_u is not None, fail="record")
    if not res.ok[0]:
        raise InputError("--fit", f"the fitted model's run failed: {res.errors[0]}")
    out = dict(scene=sc, model=model, names=names, values=values, phases=fm.plan.phases,
               axis="xyz"[sc.boundary.axis], t=None, F_data=None, u_data=None)
    if data.forces is not None:
        ti = fm.record_index(np.asarray(data.times, float), "forces")
        fy = res.fy[0][ti]
        if data.nodes is not None:
            col = {int(n): k for k, n in enumerate(res.bottom_nodes)}
            F_fit = fy[:, [col[int(n)] for n in data.nodes]]
        else:
            F_fit = fy.sum(axis=1, keepdims=True)
        out.update(t=np.asarray(data.times, float), phase=fm.plan.phase_of_times()[ti], F_data=np.asarray(data.forces),
                   F_fit=F_fit, per_node=data.nodes is not None, force_nodes=data.nodes)
    if data.u_final is not None:
        nodes = np.arange(sc.mesh.n_nodes) if data.disp_nodes is None else np.asarray(data.disp_nodes)
        out.update(u_nodes=nodes, u_data=np.asarray(data.u_final), u_fit=res.u_final[0][nodes])
    if data.track_u is not None:
        tti = fm.record_index(np.asarray(data.track_times, float), "tracks")
        out.update(track_t=np.asarray(data.track_times), track_nodes=np.asarray(data.track_nodes),
                   track_data=np.asarray(data.track_u), track_fit=res.displacements[0][tti][:, data.track_nodes])
    return out
