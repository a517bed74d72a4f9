"""Make examples/measured: a CSV file set as a lab would bring it (noisy forces, CT positions)."""
import shutil
from pathlib import Path

import numpy as np

import rheobatch as rb
from rheobatch import io
from rheobatch.simulate import simulate

out = Path("examples/measured"); out.mkdir(parents=True, exist_ok=True)
sc = rb.preset("paper-case-2").replace(output={"dt": 1.0, "displacements": False})
r = simulate(sc)
rng = np.random.default_rng(2026)
f = io.forces_frame(r)
f = f[f.t <= sc.protocol.t_push + sc.protocol.t_keep]  # a sensor log of push and keep
f["fy"] = f["fy"] * (1 + 0.005 * rng.standard_normal(len(f)))
f[["t", "node", "fy"]].to_csv(out / "forces.csv", index=False, float_format="%.9g")
n = io.nodes_frame(sc.mesh.coords, r.u_final)
n[["ux", "uy", "uz"]] += 2e-6 * rng.standard_normal((len(n), 3))  # ~2 um CT position noise
n[["node", "x", "y", "z", "ux", "uy", "uz"]].to_csv(out / "nodes.csv", index=False, float_format="%.9g")
shutil.copy("rheobatch/presets/paper-case-2.toml", out / "scene.toml")
