"""The large-strain model as users see it (docs/models.md section 7): its name, the strain it is
needed from, and the strain measure runs report.  numpy only: the small-strain path checks its
strain with it without loading the finite-strain kernels."""
from __future__ import annotations

import numpy as np

MODEL = "neo-Hookean base, Simo branches"
# Above this peak nominal strain the small-strain model's force is off by about the strain times
# 1.4 (tests/test_large_strain.py: 1.36 x the push on the small cube), so a run warns
WARN_STRAIN = 0.05


def peak_nominal_strain(mesh, *us: np.ndarray) -> float:
    """The largest |principal stretch - 1| of any element for the displacement u [m], or for any
    of several (dimensionless: 0.1 is 10 % compression or extension).  Every small-strain run
    checks its phase ends with this, so the gradients are formed component by component over
    all elements and fields at once (no per-element matrices, no scipy.sparse: a modal run
    does not load it) and the principal stretches come in closed form (the extreme
    eigenvalues of C = F^T F), a few array operations instead of one LAPACK call per element
    (within 1e-13 of numpy's eigvalsh)."""
    d = mesh.dim
    if not mesh.n_elem or not us:
        return 0.0
    U = np.stack([np.asarray(u, dtype=float).reshape(-1) for u in us], axis=1)  # (ndof, k)
    base = mesh.conn * d  # (ne, nen): each node's first DOF
    grads = mesh.grads  # (ne, nen, d)
    F = [[None] * d for _ in range(d)]
    for i in range(d):
        Ui = [U[base[:, a] + i] for a in range(base.shape[1])]  # (ne, k) per element node
        for j in range(d):
            g = Ui[0] * grads[:, 0, j, None]
            for a in range(1, len(Ui)):
                g += Ui[a] * grads[:, a, j, None]
            F[i][j] = g + 1.0 if i == j else g
    C = {(a, b): sum(F[i][a] * F[i][b] for i in range(d)) for a in range(d) for b in range(a, d)}
    if d == 2:
        lo, hi = _extreme_2(C[0, 0], C[1, 1], C[0, 1])
    else:
        lo, hi = _extreme_3(C[0, 0], C[1, 1], C[2, 2], C[0, 1], C[0, 2], C[1, 2])
    return float(max(np.sqrt(max(float(hi.max()), 0.0)) - 1.0, 1.0 - np.sqrt(max(float(lo.min()), 0.0))))


def _extreme_eigenvalues(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(smallest, largest) eigenvalue of each symmetric (n, d, d) matrix, d = 2 or 3."""
    if C.shape[1] == 2:
        return _extreme_2(C[:, 0, 0], C[:, 1, 1], C[:, 0, 1])
    return _extreme_3(C[:, 0, 0], C[:, 1, 1], C[:, 2, 2], C[:, 0, 1], C[:, 0, 2], C[:, 1, 2])


def _extreme_2(c00, c11, c01):
    """The quadratic's roots: (smallest, largest) eigenvalue of [[c00, c01], [c01, c11]]."""
    m = 0.5 * (c00 + c11)
    r = np.hypot(0.5 * (c00 - c11), c01)
    return m - r, m + r


def _extreme_3(c00, c11, c22, a01, a02, a12):
    """The trigonometric solution of the characteristic cubic of a symmetric 3 x 3 matrix."""
    q = (c00 + c11 + c22) / 3.0
    b00, b11, b22 = c00 - q, c11 - q, c22 - q
    p2 = (b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0
    p = np.sqrt(p2)
    det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    r = np.divide(det, 2.0 * p * p2, out=np.zeros_like(det), where=p > 0)  # an isotropic C: any angle
    phi = np.arccos(np.clip(r, -1.0, 1.0)) / 3.0
    return q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0), q + 2.0 * p * np.cos(phi)


def strain_warning(peak: float) -> str | None:
    """The warning of a small-strain run whose peak nominal strain is past WARN_STRAIN, or None."""
    if peak <= WARN_STRAIN:
        return None
    # "of any element": a bulging body's peak exceeds the push's depth / height, which is the strain
    # identify and fit quote (paper case 1: 20.5 % here, 15 % there)
    return (f"peak nominal strain {100 * peak:.3g} % (the largest |principal stretch - 1| of any element) > "
            f"{100 * WARN_STRAIN:g} %: the model is small-strain and its "
            f"forces are off by the order of the strain; effects.large_strain = true simulates it ({MODEL})")


# The bias large strain adds to the closed-form (small-strain) estimator's answers: its error on
# large-strain data minus its error on small-strain data, signed median over the 108 materials of
# the bias grid (studies/bias.toml's E, c1, c2 and Poisson axes; studies/strain-grid.toml: the
# paper cube, bonded, quasi-static), at three nominal strains (benchmarks/plot_strain_study.py;
# docs/studies.md).  The grid's 16 corners alone (studies/strain.toml) give about half the E and
# c2 bias: the nearly incompressible materials take the most.
CLOSED_FORM_BIAS = ((0.05, {"E": 0.101, "c1": -0.43, "c2": 0.146, "gamma": -0.0216}),
                    (0.10, {"E": 0.200, "c1": -1.16, "c2": 0.304, "gamma": -0.0444}),
                    (0.20, {"E": 0.395, "c1": -4.85, "c2": 0.665, "gamma": -0.0942}))


def expected_bias(strain: float) -> dict:
    """The closed-form estimates' relative bias at a nominal strain (CLOSED_FORM_BIAS; in
    proportion to the strain below 5 %, linear between the measured points, held past 20 %)."""
    pts = CLOSED_FORM_BIAS
    if strain <= pts[0][0]:
        return {k: v * strain / pts[0][0] for k, v in pts[0][1].items()}
    for (s0, b0), (s1, b1) in zip(pts, pts[1:]):
        if strain <= s1:
            w = (strain - s0) / (s1 - s0)
            return {k: b0[k] + w * (b1[k] - b0[k]) for k in b0}
    return dict(pts[-1][1])


def estimator_warnings(scene) -> list[str]:
    """The closed-form estimator is small-strain by derivation: past WARN_STRAIN nominal strain
    (depth / height) of the scene's push, or for a scene simulated with large strain, a warning
    with the strain and the bias to expect."""
    strain = scene.protocol.depth / scene.height
    if strain <= WARN_STRAIN and not scene.effects.large_strain:
        return []
    b = expected_bias(strain)
    past = " (or more)" if strain > CLOSED_FORM_BIAS[-1][0] else ""
    return [f"large strain: the push reaches {100 * strain:.3g} % nominal strain (depth / height) and the closed-form "
            f"estimator is small-strain; expect biases of about E {100 * b['E']:+.3g} %, c2 {100 * b['c2']:+.3g} %, "
            f"gamma {100 * b['gamma']:+.3g} % and c1 {100 * b['c1']:+.3g} %{past} (c1 worst where c1 << c2; median "
            "over the bias grid's 108 materials, studies/strain-grid.toml); `rheobatch fit` with "
            "effects.large_strain = true has none"]
