"""Headline findings from the three studies.

Run after:
  rheobatch study accuracy --out results/accuracy
  rheobatch study bias --out results/bias --workers 2
  rheobatch study noise --out results/noise
then:  python benchmarks/summarize_studies.py results
"""
import sys
from pathlib import Path

import pandas as pd

from rheobatch.studies import (
    bias_summary,
    cheapest_at,
    noise_at_one_percent,
    noise_summary,
)
from rheobatch.sweep import read_results

root = Path(sys.argv[1] if len(sys.argv) > 1 else "results")
pd.set_option("display.width", 200)

acc = pd.read_parquet(root / "accuracy" / "results" / "accuracy.parquet")
print("== accuracy: cheapest run per scheme with identification error <= 0.01 % ==")
best = cheapest_at(acc, 1e-4)
print(best[["mesh", "scheme", "dt", "mass_scaling", "omega", "force_error", "id_error", "wall_s"]].to_string(index=False))
print("\n== accuracy: every run ==")
print(acc[["mesh", "scheme", "dt", "mass_scaling", "omega", "force_error", "id_error", "wall_s", "status"]]
      .to_string(index=False))

bias = bias_summary(read_results(root / "bias"), threshold=1e-3)
print(f"\n== bias: {int(bias.over_threshold.sum())} of {len(bias)} noise-free points exceed 0.1 % ==")
bias["alpha_tk"] = bias.E / (bias.c1 + bias.c2) * bias.tk
bias["alpha_tp"] = bias.E / (bias.c1 + bias.c2) * bias.tp
for col in ("tp", "tk", "gamma", "c2", "E"):
    print(bias.groupby(col).over_threshold.mean().rename(f"fraction over 0.1 % by {col}").to_string(), "\n")
over = bias[bias.over_threshold]
if len(over):
    print("over-threshold points: alpha t_p in", (over.alpha_tp.min(), over.alpha_tp.max()),
          "alpha t_k in", (over.alpha_tk.min(), over.alpha_tk.max()))
    ok = bias[~bias.over_threshold]
    print("under-threshold points: alpha t_p in", (ok.alpha_tp.min(), ok.alpha_tp.max()),
          "alpha t_k in", (ok.alpha_tk.min(), ok.alpha_tk.max()))
    print(over.worst_param.value_counts().to_string())

ns = noise_summary(read_results(root / "noise"))
print("\n== noise: bias, sd, RMSE (relative) and 95 % coverage per level ==")
print(ns[["noise_force_rel", "param", "n", "bias", "sd", "rmse", "coverage"]].to_string(index=False))
print("\nfirst noise level whose RMSE passes 1 %:", noise_at_one_percent(ns))

if (root / "noise-sensors").exists():
    ns2 = noise_summary(read_results(root / "noise-sensors"))
    print("\n== sensor noise: absolute force noise [N], position noise [m], sampling ==")
    print(ns2[["noise_force_abs", "noise_disp_abs", "sample_every", "param", "bias", "sd", "rmse", "coverage"]]
          .to_string(index=False))

from rheobatch.scene import preset_dict  # noqa: E402
from rheobatch.studies import sensitivity  # noqa: E402

d = preset_dict("paper-case-1")
d["effects"] = {"inertia": False}
print("\n== local sensitivities at paper case 1 (closed-form data): elasticities ==")
s = sensitivity(__import__("rheobatch").from_dict(d).to_dict())
print(s.pivot(index="input", columns="estimate", values="elasticity").to_string())
print("cond(lambda2/mu2 split):", s.cond_split.iloc[0])

if (root / "bias-discretization").exists():
    bd = read_results(root / "bias-discretization")
    print("\n== bias against mesh, 2D/3D and dt (paper case 1, inertia on) ==")
    print(bd[["dim", "nodes", "dt", "status", "err_E", "err_c1", "err_c2", "err_gamma"]].to_string(index=False))
