"""Make examples/measured: a CSV file set as a lab would bring it (noisy forces, CT positions)."""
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
# the scene as simulated: the preset with its output interval set to the data's sampling
# interval, as the README asks of a measured set
text = Path("rheobatch/presets/paper-case-2.toml").read_text()
out_section = "[output]\ndt = 0.5\n"
assert out_section in text, "the preset's [output] section changed: update this script"
(out / "scene.toml").write_text(text.replace(out_section, "[output]\ndt = 1.0\n"))
