"""The report of one run: the paper's Fig. 6 (normal support forces), Fig. 5 (displacements
of the centre column) and Fig. 4 (the final shape), then the closed-form identification."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import figures as fg
from .doc import _Doc
from .identification import _identification


def _normal_forces(folder: Path, run: dict, scene):
    """(times, support node ids, F (nt, nb) [N] along the push axis, compression > 0)."""
    from .. import io
    axis = run.get("push_axis", "xyz"[scene.boundary.axis])
    direction = run.get("push_direction", scene.boundary.direction)
    f = io.read_output_table(folder / "forces.parquet")
    t, nodes, F = io.forces_matrix(f, column=f"f{axis}")
    return t, nodes, -direction * F, axis


def _simulation(folder: Path, doc: _Doc):
    from .. import io
    from .. import scene as scn
    run = io.read_run_json(folder)
    sc = scn.from_dict(run["scene"])
    phases = run.get("phases", [])
    t, _, F, axis = _normal_forces(folder, run, sc)
    tot = F.sum(axis=1)
    ax_i = "xyz".index(axis)
    doc.add("## Run", "",
            f"- Integrator: {run['method']}" + (f" ({run['solver']})" if run.get("solver") else "") +
            f", {run['steps']} steps, wall time {run['wall_time_s']:.3g} s.",
            f"- Effects simulated: {', '.join(k for k, v in run['effects'].items() if v is True) or 'none'}.",
            "- Phases: " + ", ".join(f"{p['name']} {p['t0']:g}-{p['t0'] + p['duration']:g} s" for p in phases) + ".",
            f"- Peak total normal support force (along {axis}, compression > 0): {tot.max():.6g} N.")
    for n in run.get("notes", []):
        doc.add(f"- Note: {n}")
    for w in run.get("warnings", []):
        doc.add(f"- Warning: {w}")
    doc.add("")
    # Fig. 6: normal support forces
    fig, axs = fg.figure(2, 1, size=(7.5, 5.6), sharex=True)
    a1, a2 = axs[:, 0]
    fs, fu = fg.si_scale(F, "N")
    for k in range(F.shape[1]):
        a1.plot(t, F[:, k] / fs, lw=0.7)
    ts, tu = fg.si_scale(tot, "N")
    a2.plot(t, tot / ts, "k", lw=1.2)
    a1.set_ylabel(f"per support node [{fu}]")
    a2.set_ylabel(f"total [{tu}]")
    a2.set_xlabel("t [s]")
    a1.set_title(f"normal support force along {axis} (compression > 0), {F.shape[1]} support nodes; "
                 f"{run['method']}", fontsize=10)
    for a in (a1, a2):
        fg.mark_phases(a, phases, float(t[-1]))
    doc.add("## Forces", "")
    doc.figure(fig, "fig6_bottom_forces.png", "normal support forces")
    # Fig. 5: displacement along the push axis of the column of nodes nearest the body's centre
    nd = io.read_output_table(folder / "nodes.parquet")
    if (folder / "displacements.parquet").exists():
        from ..vtu import displacement_history
        times, U = displacement_history(io.read_output_table(folder / "displacements.parquet"), sc.mesh)
        x = sc.mesh.coords
        lateral = [a for a in range(sc.mesh.dim) if a != ax_i]
        centre = x[:, lateral].mean(axis=0)
        dist = np.linalg.norm(x[:, lateral] - centre, axis=1)
        col = np.flatnonzero(dist <= dist.min() + 1e-9 * max(sc.height, 1e-300))
        what = "the centre column"
        if len(col) < 3:  # an unstructured mesh has no column of nodes: those nearest the axis at 8 heights
            width = min(sc.mesh.extent(a) for a in lateral)
            near = np.flatnonzero(dist <= dist.min() + 0.1 * width)
            y = x[near, ax_i]
            span = max(float(np.ptp(y)), 1e-300)
            col = np.unique([near[np.argmin(np.abs(y - h) / span + 0.1 * dist[near] / width)]
                             for h in np.linspace(y.min(), y.max(), 8)])
            what = "nodes near the centre axis"
        col = col[np.argsort(x[col, ax_i])]
        if len(col) > 8:  # a legend of eight heights stays readable
            col = col[np.unique(np.linspace(0, len(col) - 1, 8).round().astype(int))]
        us, uu = fg.si_scale(U[:, col, ax_i], "m")
        ps, pu = fg.si_scale(x[col, ax_i], "m")
        fig, ax = fg.figure(size=(7.5, 4.0))
        ax = ax[0, 0]
        for n in col:
            ax.plot(times, U[:, n, ax_i] / us,
                    label=f"{axis} = {x[n, ax_i] / ps:.3g} {pu} (node {sc.mesh.node_ids[n]})")
        fg.mark_phases(ax, phases, float(times[-1]))
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"u{axis} [{uu}]")
        ax.set_title(f"displacement along {axis} of {what}", fontsize=10)
        fig.legend(loc="outside right upper", fontsize=7, title="initial position", title_fontsize=7)
        doc.add("## Displacements", "")
        doc.figure(fig, "fig5_displacements.png", f"displacements of {what}")
    # Fig. 4: the final shape, projected on the plane of the push axis and the first lateral axis
    h = "xyz"[next(a for a in range(3) if a != ax_i)]
    fig, ax = fg.figure(size=(6.0, 5.0))
    ax = ax[0, 0]
    xs, xu = fg.si_scale(np.concatenate([nd[h], nd[axis]]), "m")
    ax.scatter(nd[h] / xs, nd[axis] / xs, s=8, c="0.65", label="initial")
    ax.scatter((nd[h] + nd[f"u{h}"]) / xs, (nd[axis] + nd[f"u{axis}"]) / xs, s=10, c="C3", label="final")
    ax.set_aspect("equal", adjustable="datalim")  # "box" would shrink the axes past constrained layout
    ax.set_xlabel(f"{h} [{xu}]")
    ax.set_ylabel(f"{axis} [{xu}]")
    ax.set_title(f"deformed shape ({h}-{axis} projection of every node)", fontsize=10)
    fig.legend(loc="outside right upper", fontsize=8)
    doc.add("## Final shape", "")
    doc.figure(fig, "fig4_deformed.png", "deformed shape")
    _identification(folder, doc)
