"""The large-strain model as users see it (docs/models.md section 7): its name, the strain it is
needed from, and the strain measure runs report.  numpy only: the small-strain path checks its
strain with it without loading the finite-strain kernels."""
from __future__ import annotations

import numpy as np

MODEL = "neo-Hookean base, Simo branches"
# Above this peak nominal strain the small-strain model's force is off by about the strain times
# 1.4 (tests/test_large_strain.py: 1.36 x the push on the small cube), so a run warns
WARN_STRAIN = 0.05


def peak_nominal_strain(mesh, u: np.ndarray) -> float:
    """The largest |principal stretch - 1| of any element for the displacement u [m]
    (dimensionless: 0.1 is 10 % compression or extension)."""
    d = mesh.dim
    H = np.einsum("eai,eaj->eij", u.reshape(-1, d)[mesh.conn], mesh.grads)
    F = H + np.eye(d)
    lam = np.sqrt(np.clip(np.linalg.eigvalsh(np.einsum("eki,ekj->eij", F, F)), 0.0, None))
    return float(np.max(np.abs(lam - 1.0))) if lam.size else 0.0


def strain_warning(peak: float) -> str | None:
    """The warning of a small-strain run whose peak nominal strain is past WARN_STRAIN, or None."""
    if peak <= WARN_STRAIN:
        return None
    return (f"peak nominal strain {100 * peak:.3g} % > {100 * WARN_STRAIN:g} %: the model is small-strain and its "
            f"forces are off by the order of the strain; effects.large_strain = true simulates it ({MODEL})")
