"""ParaView export of a simulate folder: DIR/vtu/step_NNNNN.vtu per exported output time plus
run.pvd (the time series), written beside the target and swapped in when complete, so an
export with another --every leaves no file of the earlier one.

Points are the UNDEFORMED node positions; `displacement` carries the motion, so ParaView's
Warp By Vector (scale 1) shows the deformed body once.  Fields (SI units; tensors are full
3 x 3, row-major, 9 components, which ParaView names XX, XY, ... ; 2D runs are plane strain:
zero z strain, the z stress of plane strain):

  point data  displacement [m]            u at the output time
              support_reaction [N]        the support's reaction on the body at the support
                                          nodes (forces.parquet), zero elsewhere
  cell data   region_id [-]               index into rheobatch.json "regions"
              volumetric_strain [-]       theta = tr(eps) = div u (the lambda channel's strain)
              strain [-]                  eps = sym grad u (the mu channel's strain)
              dashpot_volumetric_strain,  theta_D, eps_D: the series (c2) dashpot strains of the
              dashpot_strain [-]          lambda and mu channels, the model's internal
                                          variables (suffix _<k> for the k-th stateful branch
                                          when the body has several)
              stress_lambda [Pa]          s_lambda: the lambda channel's stress (it acts as
                                          s_lambda I)
              stress_mu [Pa]              2 s_mu: the mu channel's stress tensor
              stress [Pa]                 sigma = s_lambda I + 2 s_mu, summed over branches

The folder holds the displacements, not the solver's internal variables, so the dashpot
strains and stresses are recomputed from the displacement history with the model's exact
update (models/exact.py, coefficients of the simulated effects) over each output interval,
the strain taken linear in time between outputs.  That is exact where the strain is
piecewise linear between outputs (quasi-static push and keep, and the closed form) and
second order in the output interval elsewhere (inertia, the release).  The stress at an
output time is the instantaneous kap (e - e_D) + eta r with the rate r of the interval that
ends there, extrapolated to its end within a phase as the solvers do.  rheobatch.json
records, per exported time, how far the stress field is from equilibrium ("out_of_balance":
the largest internal force on DOFs no boundary condition holds, over the peak support force);
export-vtu prints a note above 1 %.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import InputError

FIELD_DOC = {
    "displacement": "point: displacement u [m] (points are undeformed: Warp By Vector, scale 1, shows the body)",
    "support_reaction": "point: the support's reaction on the body [N] at the support nodes, 0 elsewhere",
    "node_id": "point: the node's id in the mesh file (as in nodes.parquet), to join back to the mesh",
    "region_id": "cell: region index (see regions)",
    "volumetric_strain": "cell: theta = tr(eps) = div u [-], the lambda channel's strain",
    "strain": "cell: eps = sym grad u [-], 3x3 row-major, the mu channel's strain",
    "dashpot_volumetric_strain": "cell: theta_D [-], series (c2) dashpot strain of the lambda channel",
    "dashpot_strain": "cell: eps_D [-], series (c2) dashpot strain tensor of the mu channel, 3x3 row-major",
    "stress_lambda": "cell: s_lambda [Pa], the lambda channel's stress (acts as s_lambda I)",
    "stress_mu": "cell: 2 s_mu [Pa], the mu channel's stress tensor, 3x3 row-major",
    "stress": "cell: sigma = s_lambda I + 2 s_mu [Pa], 3x3 row-major, summed over branches",
}
STATE_METHOD = ("dashpot strains and stresses recomputed from the displacement history with the exact update over "
                "each output interval (strain linear in time between outputs): exact for quasi-static push and "
                "keep phases, second order in the output interval otherwise")


def _meshio():
    try:
        import meshio
    except ImportError:
        raise InputError("export-vtu", "needs meshio: pip install 'rheobatch[report]'") from None
    return meshio


def displacement_history(d: pd.DataFrame, mesh) -> tuple[np.ndarray, np.ndarray]:
    """(times (nt,), U (nt, n_nodes, dim)) from a displacements table, rows placed by node
    number (the mesh file's ids), whatever order they come in."""
    from . import io
    idx = io.to_index(d["node"].to_numpy(np.int64), mesh, "displacements:node")
    t = d["t"].to_numpy(float)
    times, ti = np.unique(t, return_inverse=True)
    if len(d) != len(times) * mesh.n_nodes:
        raise InputError("displacements", f"needs every node at every time ({len(times)} times x {mesh.n_nodes} "
                         f"nodes; got {len(d)} rows)")
    U = np.full((len(times), mesh.n_nodes, 3), np.nan)
    U[ti, idx] = d[["ux", "uy", "uz"]].to_numpy(float)
    if np.isnan(U).any():
        raise InputError("displacements", "lists a node twice at one time")
    return times, U[:, :, : mesh.dim]


def _strains(u: np.ndarray, conn: np.ndarray, grads: np.ndarray):
    """(theta (ne,), eps tensor (ne, dim, dim)) of a nodal field u (n_nodes, dim)."""
    G = np.einsum("eai,eaj->eij", u[conn], grads)  # G[e, i, j] = d u_i / d x_j
    eps = 0.5 * (G + np.swapaxes(G, 1, 2))
    return np.trace(eps, axis1=1, axis2=2), eps


def element_history(scene, effects, times: np.ndarray, U: np.ndarray, phases: list, keep=None):
    """Yield (i, fields) at the output indices in `keep` (default all): per element theta,
    eps (ne, dim, dim), the dashpot strains thD (ne, n_slots), epD (ne, n_slots, dim, dim), and
    the mode stresses s_lam (ne,), s_mu (ne, dim, dim) (sigma = s_lam I + 2 s_mu).

    The state is carried over every output interval; only the kept times are returned, so the
    memory stays that of one time."""
    from .models.exact import CR, ETA, KAP, OMX
    m = scene.mesh
    conn, grads = m.conn, m.grads
    ne, dim = conn.shape[0], m.dim
    region = np.asarray(scene.elem_region, np.int64)
    mat = scene.material
    slot, n_slots = mat.slots(effects)
    keep = set(range(len(times))) if keep is None else set(int(k) for k in keep)
    dts = np.diff(times)
    # the coefficients of every interval at once: (n_int, n_region, n_branch, 2 modes, N_COEF)
    coef = mat.coefficients(effects, np.maximum(dts, 1e-300)) if len(dts) else None
    t0s = [float(p["t0"]) for p in phases] or [0.0]
    scale = max(1.0, float(times[-1]))
    # the phase of each interval (t_i-1, t_i]: the last phase that starts before t_i
    phase = np.maximum(np.searchsorted(np.asarray(t0s) + 1e-12 * scale, times[1:], side="left") - 1, 0)
    thD = np.zeros((ne, max(n_slots, 1)))
    epD = np.zeros((ne, max(n_slots, 1), dim, dim))
    th, ep = _strains(U[0], conn, grads)
    r_th_prev = r_ep_prev = None
    eye = np.eye(dim)
    for i in range(len(times)):
        if i == 0:
            r_th, r_ep = np.zeros(ne), np.zeros((ne, dim, dim))
            th_n, ep_n = th, ep
            c = None
        else:
            dt = dts[i - 1]
            th_n, ep_n = _strains(U[i], conn, grads)
            r_th, r_ep = (th_n - th) / dt, (ep_n - ep) / dt
            c = coef[i - 1][region]  # (ne, n_branch, 2, N_COEF)
            for b in range(slot.shape[1]):
                s = slot[region, b]
                has = s >= 0
                if not has.any():
                    continue
                e_idx = np.flatnonzero(has)
                k = s[has]
                cl, cm = c[has, b, 0], c[has, b, 1]
                thD[e_idx, k] += cl[:, OMX] * (th[has] - thD[e_idx, k]) + cl[:, CR] * r_th[has]
                epD[e_idx, k] += cm[:, OMX, None, None] * (ep[has] - epD[e_idx, k]) + cm[:, CR, None, None] * r_ep[has]
        if i in keep:
            # the step's mean rate extrapolated from its midpoint to its end, within a phase
            w = 0.0
            if i >= 2 and phase[i - 1] == phase[i - 2]:
                w = dts[i - 1] / (dts[i - 1] + dts[i - 2])
            rt = r_th if r_th_prev is None or w == 0.0 else r_th + w * (r_th - r_th_prev)
            re = r_ep if r_ep_prev is None or w == 0.0 else r_ep + w * (r_ep - r_ep_prev)
            s_lam = np.zeros(ne)
            s_mu = np.zeros((ne, dim, dim))
            if c is not None:
                for b in range(slot.shape[1]):
                    s = slot[region, b]
                    has = s >= 0
                    k = np.where(has, s, 0)
                    z_th = np.where(has, th_n - thD[np.arange(ne), k], th_n)
                    z_ep = np.where(has[:, None, None], ep_n - epD[np.arange(ne), k], ep_n)
                    cl, cm = c[:, b, 0], c[:, b, 1]
                    s_lam += cl[:, KAP] * z_th + cl[:, ETA] * rt
                    s_mu += cm[:, KAP, None, None] * z_ep + cm[:, ETA, None, None] * re
            yield i, dict(theta=th_n, eps=ep_n, thD=thD[:, :n_slots].copy(), epD=epD[:, :n_slots].copy(),
                          s_lam=s_lam, s_mu=s_mu, stress=s_lam[:, None, None] * eye + 2.0 * s_mu)
        if i > 0:
            r_th_prev, r_ep_prev = r_th, r_ep
            th, ep = th_n, ep_n


def _tensor9(a: np.ndarray) -> np.ndarray:
    """(n, dim, dim) -> (n, 9) full 3 x 3 row-major (plane strain: zero z row and column)."""
    n, d = a.shape[0], a.shape[1]
    out = np.zeros((n, 3, 3))
    out[:, :d, :d] = a
    return out.reshape(n, 9)


def out_of_balance(mesh, stress: np.ndarray, free_dofs: np.ndarray) -> float:
    """The largest internal force |sum_e V sigma g_a| [N] on the given DOFs (stresses (ne, dim,
    dim)).  DOFs that no boundary condition holds carry none in a quasi-static body, so there
    this measures the recomputed stress's error (with inertia it also holds m a)."""
    f = np.zeros((mesh.n_nodes, mesh.dim))
    np.add.at(f, mesh.conn, mesh.vol[:, None, None] * np.einsum("eij,eaj->eai", stress, mesh.grads))
    return float(np.abs(f.ravel()[free_dofs]).max()) if len(free_dofs) else 0.0


def cell_fields(f: dict, region: np.ndarray, dim: int, n_slots: int) -> dict:
    """The VTU cell data (names as FIELD_DOC) of one time of element_history."""
    stress = _tensor9(f["stress"])
    if dim == 2:  # plane strain: eps_zz = 0, so sigma_zz is the lambda channel's s_lambda alone
        stress[:, 8] = f["s_lam"]
    out = {"region_id": region.astype(np.int32), "volumetric_strain": f["theta"], "strain": _tensor9(f["eps"]),
           "stress_lambda": f["s_lam"], "stress_mu": _tensor9(2.0 * f["s_mu"]), "stress": stress}
    for k in range(n_slots):
        suffix = "" if n_slots == 1 else f"_{k}"
        out[f"dashpot_volumetric_strain{suffix}"] = f["thD"][:, k]
        out[f"dashpot_strain{suffix}"] = _tensor9(f["epD"][:, k])
    return out


def export_vtu(folder: Path, every: int = 1, out: Path | None = None, overwrite: bool = False) -> Path:
    """Write step_NNNNN.vtu (undeformed mesh + displacement, support reactions, strains,
    stresses, dashpot strains, region id; see the module docstring) at every `every`-th output
    time and the last, and run.pvd, into `out` (default DIR/vtu); returns the .pvd path."""
    meshio = _meshio()
    from . import io
    from . import scene as scn
    from .effects import Effects
    folder = Path(folder)
    if not (folder / "run.json").exists() or not (folder / "displacements.parquet").exists():
        raise InputError("DIR", f"{folder} needs run.json and displacements.parquet (simulate with "
                         "output.displacements = true)")
    if every < 1:
        raise InputError("--every", f"must be >= 1 (got {every})")
    out = Path(out) if out is not None else folder / "vtu"
    io.check_out_dir(out, overwrite, inputs=[folder])
    read_from = io.identities([folder])  # before the first read: a swap meanwhile is caught
    run = io.read_run_json(folder)
    sc = scn.from_dict(run["scene"])
    m = sc.mesh
    times, U = displacement_history(io.read_output_table(folder / "displacements.parquet"), m)
    keep = list(range(0, len(times), every))
    if keep[-1] != len(times) - 1:
        keep.append(len(times) - 1)  # the final state is the frame most looked at
    f = io.read_output_table(folder / "forces.parquet")
    ft, fnodes, _ = io.forces_matrix(f, column="fx")
    fidx = io.to_index(fnodes, m, "forces:node")
    F = np.stack([io.forces_matrix(f, column=c)[2] for c in ("fx", "fy", "fz")], axis=-1)  # (nt_f, nb, 3)
    # the effects that ran (a method may drop one), not the scene's request
    ran = run.get("effects") or sc.effects.as_dict()
    effects = Effects(**{k: v for k, v in ran.items() if k in Effects.__dataclass_fields__})
    _, n_slots = sc.material.slots(effects)
    cell = "tetra" if m.dim == 3 else "triangle"
    x0 = np.zeros((m.n_nodes, 3))
    node_ids = np.asarray(m.node_ids, np.int64)
    x0[:, : m.dim] = m.coords
    region = np.asarray(sc.elem_region)
    from .plan import free_dofs
    # the plate holds its axial DOFs in push and keep and lets them go in the release
    free = {"held": free_dofs(sc, plate_axial=True), "release": free_dofs(sc, plate_axial=False)}
    phases = run.get("phases", [])
    t0s = np.array([float(p["t0"]) for p in phases] or [0.0])
    f_peak = float(np.abs(F[..., sc.boundary.axis].sum(axis=1)).max()) or 1.0
    balance = []
    with io.atomic_dir(out, overwrite, inputs=[folder], read_from=read_from) as tmp:
        entries = []
        for n, (i, fields) in enumerate(element_history(sc, effects, times, U, phases, keep)):
            t = times[i]
            u = np.zeros((m.n_nodes, 3))
            u[:, : m.dim] = U[i]
            reaction = np.zeros((m.n_nodes, 3))
            j = np.flatnonzero(np.isclose(ft, t, rtol=0, atol=1e-9 * max(1.0, float(times[-1]))))
            if len(j):
                reaction[fidx] = F[j[0]]
            k = max(int(np.searchsorted(t0s + 1e-12 * max(1.0, float(times[-1])), t, side="left")) - 1, 0)
            release = bool(phases) and phases[k]["name"] == "release"
            balance.append(out_of_balance(m, fields["stress"], free["release" if release else "held"]) / f_peak)
            name = f"step_{n:05d}.vtu"
            cd = {k: [v] for k, v in cell_fields(fields, region, m.dim, n_slots).items()}
            meshio.write(tmp / name, meshio.Mesh(x0, [(cell, m.conn)], point_data={
                "displacement": u, "support_reaction": reaction, "node_id": node_ids}, cell_data=cd))
            entries.append(f'    <DataSet timestep="{t:.9g}" group="" part="0" file="{name}"/>')
        pvd = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1">', "  <Collection>",
               *entries, "  </Collection>", "</VTKFile>"]
        (tmp / "run.pvd").write_text("\n".join(pvd) + "\n")
        fields = dict(FIELD_DOC)
        if n_slots != 1:
            for base in ("dashpot_volumetric_strain", "dashpot_strain"):
                doc = fields.pop(base)
                for k in range(n_slots):
                    fields[f"{base}_{k}"] = doc + f" (stateful branch {k})"
        worst = int(np.argmax(balance))
        check = dict(max=balance[worst], at_t=float(times[keep[worst]]), per_frame=balance,
                     meaning="largest internal force of the recomputed stress on DOFs no boundary condition holds, "
                             "over the peak total support force: 0 for stresses in equilibrium (quasi-static); with "
                             "inertia it includes the inertial forces")
        io.write_marker(tmp, "vtu", source=str(folder.resolve()), steps=len(entries), every=every,
                        times=[float(times[i]) for i in keep], regions=list(sc.regions), fields=fields,
                        internal_variables=STATE_METHOD, out_of_balance=check)
    return out / "run.pvd"


def stress_note(vtu_dir: Path, limit: float = 1e-2) -> str | None:
    """One line when the exported stresses are out of balance by more than `limit` of the peak
    support force (rheobatch.json "out_of_balance"), else None."""
    try:
        c = json.loads((Path(vtu_dir) / "rheobatch.json").read_text())["out_of_balance"]
    except (OSError, ValueError, KeyError):
        return None
    if c["max"] <= limit:
        return None
    return (f"the exported stresses are out of balance by up to {100 * c['max']:.2g} % of the peak support force "
            f"(t = {c['at_t']:g} s): they are recomputed from displacements sampled every output.dt, and the strain "
            "is not linear between samples there; a smaller output.dt brings them closer")
