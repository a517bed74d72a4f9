"""Studies: what accuracy costs in time, estimator bias and sensitivity, robustness to noise.

Two kinds of spec (TOML, `[study] kind = ...`):
- kind = "sweep" (default): a grid of runs + identification (rheobatch.sweep); the bias and
  noise studies are sweeps, summarised here by `bias_summary` and `noise_summary`.
- kind = "accuracy": every scheme x step x mesh against the reference integrator:
    [study]  name, kind = "accuracy", reference_rtol (default 1e-8)
    [base]   scene or preset
    [[meshes]]  dim, nodes, spacing (each a mesh to run on)
    [[schemes]] method, and lists for dt / mass_scaling / omega, plus iv_update / constraints
  It writes DIR/results/accuracy.parquet (one row per run: force error vs the reference
  [relative to its peak], identification errors, wall time [s]) and DIR/pareto.parquet
  (per mesh, the cheapest run at each accuracy level).
"""
from __future__ import annotations

import copy
import itertools
import time
from pathlib import Path

import numpy as np
import pandas as pd

from . import io
from .columns import NOISE_COLUMNS, relative_error
from .errors import EstimateError, ImplausibleEstimate, InputError, SimulationError
from .identify import PARAMS, Settings, identify
from .scene import from_dict, read_toml, with_preset
from .simulate import simulate

SCHEME_KEYS = {"method", "dt", "iv_update", "mass_scaling", "constraints", "omega", "label"}


def load_study(path) -> dict:
    return read_toml(path, "study spec")


def kind_of(raw: dict) -> str:
    k = raw.get("study", {}).get("kind", "sweep")
    if k not in ("sweep", "accuracy"):
        raise InputError("study.kind", f"must be 'sweep' or 'accuracy' (got {k!r})")
    return k


def _as_list(v):
    return v if isinstance(v, list) else [v]


def accuracy_runs(raw: dict):
    """(mesh label, scene dict, scheme label, settings) for every run of an accuracy spec."""
    for k in raw:
        if k not in ("study", "base", "meshes", "schemes", "identify"):
            raise InputError(k, "unknown section (allowed: study, base, meshes, schemes, identify)")
    base = with_preset(raw.get("base", {}))
    meshes = raw.get("meshes") or [dict(base["mesh"])]
    schemes = raw.get("schemes")
    if not schemes:
        raise InputError("schemes", "an accuracy study needs at least one [[schemes]] table")
    for n, s in enumerate(schemes):
        for k in s:
            if k not in SCHEME_KEYS:
                raise InputError(f"schemes[{n}].{k}", f"unknown key (allowed: {', '.join(sorted(SCHEME_KEYS))})")
        if "method" not in s:
            raise InputError(f"schemes[{n}].method", "is required")
    for mesh in meshes:
        d = copy.deepcopy(base)
        d["mesh"] = {**d["mesh"], **mesh}
        if "spacing" not in mesh and "nodes" in mesh:  # keep the body size, refine the mesh
            size = [(n - 1) * h for n, h in zip(base["mesh"]["nodes"], base["mesh"]["spacing"])]
            dim = mesh.get("dim", base["mesh"]["dim"])
            d["mesh"]["spacing"] = [size[i] / (mesh["nodes"][i] - 1) for i in range(dim)]
        d["mesh"]["nodes"] = list(d["mesh"]["nodes"])[: d["mesh"]["dim"]]
        d["mesh"]["spacing"] = list(d["mesh"]["spacing"])[: d["mesh"]["dim"]]
        mlabel = f"{d['mesh']['dim']}D " + "x".join(str(n) for n in d["mesh"]["nodes"])
        for s in schemes:
            varying = {k: _as_list(s[k]) for k in ("dt", "mass_scaling", "omega") if k in s}
            for combo in itertools.product(*varying.values()) if varying else [()]:
                setting = dict(zip(varying, combo))
                yield mlabel, d, s, setting


def run_accuracy(raw: dict, out: Path, overwrite: bool = False, progress=None) -> pd.DataFrame:
    rtol = float(raw.get("study", {}).get("reference_rtol", 1e-8))
    st = Settings(**raw.get("identify", {}))
    runs = list(accuracy_runs(raw))
    out = Path(out)
    with io.atomic_dir(out, overwrite) as tmp:
        rows, refs = [], {}
        if progress is not None:  # a fresh tqdm(total=0) is falsy
            progress.total = len(runs)
        for mlabel, d, s, setting in runs:
            if mlabel not in refs:
                sc = from_dict(d)
                t0 = time.perf_counter()
                refs[mlabel] = (sc, simulate(sc.replace(integrator={"rtol": rtol}), "reference"),
                                time.perf_counter() - t0)
            sc0, ref, ref_wall = refs[mlabel]
            dd = copy.deepcopy(d)
            dd["integrator"]["method"] = s["method"]
            for k in ("dt", "mass_scaling"):
                if k in setting:
                    dd["integrator"][k] = setting[k]
            if "iv_update" in s:
                dd["integrator"]["iv_update"] = s["iv_update"]
            if "constraints" in s:
                dd["effects"]["constraints"] = s["constraints"]
            if "omega" in setting:
                dd["effects"]["omega"] = setting["omega"]
            label = s.get("label") or _label(s)
            dt_set = setting.get("dt", dd["integrator"]["dt"])
            row = dict(mesh=mlabel, dim=d["mesh"]["dim"], scheme=label, method=s["method"],
                       dt=np.nan if isinstance(dt_set, str) else float(dt_set), dt_auto=isinstance(dt_set, str),
                       mass_scaling=setting.get("mass_scaling", 1.0),
                       omega=setting.get("omega", np.nan), reference_wall_s=ref_wall)
            try:
                sc = from_dict(dd)
                simulate(sc)  # warm (compile) so wall times compare steady-state costs
                t0 = time.perf_counter()
                res = simulate(sc)
                row["wall_s"] = time.perf_counter() - t0
                row["steps"] = res.steps
                row["force_error"] = float(np.max(np.abs(res.total_normal - ref.total_normal)) /
                                           np.max(np.abs(ref.total_normal)))
                est = identify(res.times, res.normal, res.u_final, sc.mesh, sc.protocol.t_push, sc.protocol.t_keep, st,
                               boundary=sc.boundary)
                truth = dict(E=d["material"]["E"], c1=d["material"]["c1"], c2=d["material"]["c2"],
                             gamma=d["material"]["poisson"])
                for p in PARAMS:
                    row[f"err_{p}"] = relative_error(est.values[p], truth[p])
                row["alpha_hat"] = est.values["alpha"]
                row["id_error"] = max(abs(row[f"err_{p}"]) for p in PARAMS)
                row["status"], row["error"] = "ok", ""
            except ImplausibleEstimate as e:
                row["status"], row["error"] = "implausible", str(e)
            except (InputError, SimulationError, EstimateError) as e:
                row["status"], row["error"] = "failed", str(e)
            rows.append(row)
            if progress is not None:
                progress.update(1)
        df = pd.DataFrame(rows)
        io.make_dir(tmp / "results")
        df.to_parquet(tmp / "results" / "accuracy.parquet", index=False)
        pd.concat([pareto_front(g) for _, g in df.groupby("mesh", sort=False)], ignore_index=True) \
            .to_parquet(tmp / "pareto.parquet", index=False)
        io.write_json_atomic({io.SIGNATURE: io.signature("accuracy"), "kind": "accuracy", "spec": raw,
                              "versions": io.versions(), io.RECORD_KEY: io.record_files(tmp)}, tmp / "spec.json")
    return df


def _label(s: dict) -> str:
    parts = [s["method"]]
    if s.get("iv_update") == "backward-euler":
        parts.append("BE iv")
    if s.get("constraints") == "lagrange":
        parts.append("Eq.2")
    if "mass_scaling" in s:
        parts.append("mass-scaled")
    return " ".join(parts)


def pareto_front(df: pd.DataFrame, error: str = "force_error") -> pd.DataFrame:
    """The runs not beaten on both wall time and error: the cheapest run at each accuracy level."""
    ok = df[df.status == "ok"].sort_values(["wall_s", error])
    best = np.inf
    keep = []
    for i, r in ok.iterrows():
        if r[error] < best:
            keep.append(i)
            best = r[error]
    return ok.loc[keep].reset_index(drop=True)


def cheapest_at(df: pd.DataFrame, level: float, error: str = "id_error") -> pd.DataFrame:
    """Per scheme: the cheapest run whose `error` is <= level."""
    ok = df[(df.status == "ok") & (df[error] <= level)]
    return ok.sort_values("wall_s").groupby(["mesh", "scheme"], as_index=False).first()


# ------------------------------------------------------------------ bias, sensitivity, noise
def bias_summary(df: pd.DataFrame, threshold: float = 1e-3) -> pd.DataFrame:
    """Rows (noise-free) where some |err_p| exceeds threshold, with the worst parameter named."""
    clean = df[(df.status == "ok") & (df.noise_force_rel == 0) & (df.noise_force_abs == 0)].copy()
    errs = clean[[f"err_{p}" for p in PARAMS]].abs()
    clean["worst_param"] = errs.idxmax(axis=1).str[4:]
    clean["worst_abs_err"] = errs.max(axis=1)
    clean["over_threshold"] = clean["worst_abs_err"] > threshold
    return clean


def sensitivity(scene_dict: dict, inputs=("E", "c1", "c2", "poisson", "t_push", "t_keep"), rel_step: float = 1e-3,
                settings: Settings | None = None) -> pd.DataFrame:
    """Local sensitivities d(estimate)/d(input) by central differences, and elasticities
    (input / estimate) d(estimate)/d(input), at one scene."""
    sec = {"E": "material", "c1": "material", "c2": "material", "poisson": "material", "density": "material",
           "t_push": "protocol", "t_keep": "protocol", "depth": "protocol"}
    st = settings or Settings()

    def est_at(d):
        sc = from_dict(d)
        r = simulate(sc)
        e = identify(r.times, r.normal, r.u_final, sc.mesh, sc.protocol.t_push, sc.protocol.t_keep, st,
                     boundary=sc.boundary)
        return {p: e.values[p] for p in PARAMS}, e.diagnostics["cond_split"]

    base_vals, cond = est_at(scene_dict)
    rows = []
    for name in inputs:
        s = sec[name]
        x0 = scene_dict[s][name]
        h = rel_step * abs(x0)
        vals = []
        for sign in (+1, -1):
            d = copy.deepcopy(scene_dict)
            d[s][name] = x0 + sign * h
            vals.append(est_at(d)[0])
        for p in PARAMS:
            deriv = (vals[0][p] - vals[1][p]) / (2 * h)
            rows.append(dict(input=name, estimate=p, derivative=deriv, elasticity=deriv * x0 / base_vals[p],
                             cond_split=cond))
    return pd.DataFrame(rows)


def noise_summary(df: pd.DataFrame, estimator: str = "closed-form") -> pd.DataFrame:
    """Per noise level and parameter: bias, sd, RMSE of the relative error, and the coverage
    of the 95 % interval (|error| <= 1.96 se), of the closed-form estimator's columns (err_E,
    E_hat, E_se) or, with estimator="fit", of model updating's (fit_err_E, ...; rows whose fit
    succeeded)."""
    pre, status = ("fit_", "fit_status") if estimator == "fit" else ("", "status")
    if status not in df:
        return pd.DataFrame()
    ok = df[df[status] == "ok"]
    rows = []
    for (rel, ab, dn, every), g in ok.groupby(list(NOISE_COLUMNS)):
        for p in PARAMS:
            e = g[f"{pre}err_{p}"].to_numpy()
            truth = g[p].to_numpy()
            cover = np.abs(g[f"{pre}{p}_hat"] - truth) <= 1.96 * g[f"{pre}{p}_se"]
            rows.append(dict(noise_force_rel=rel, noise_force_abs=ab, noise_disp_abs=dn, sample_every=every,
                             param=p, n=len(g), bias=float(e.mean()), sd=float(e.std(ddof=1)) if len(e) > 1 else np.nan,
                             rmse=float(np.sqrt(np.mean(e**2))), coverage=float(cover.mean())))
    return pd.DataFrame(rows)


def noise_at_one_percent(summary: pd.DataFrame) -> dict:
    """Per parameter: the smallest relative force-noise level whose RMSE passes 1 %."""
    out = {}
    for p, g in summary[(summary.noise_force_abs == 0) & (summary.noise_disp_abs == 0)].groupby("param"):
        g = g.sort_values("noise_force_rel")
        over = g[g.rmse > 0.01]
        out[p] = float(over.noise_force_rel.iloc[0]) if len(over) else None
    return out
