"""A Table's pieces as the run plan's phases (rheobatch.plan.prepare calls table_phases).

Each linear piece is one phase, so every solver steps it as it steps push and keep:
  displacement piece  free set 0 (the plate's axial DOFs prescribed): vc = the plate's speed,
                      gc0 = its position at the piece start, along the push direction;
  force piece         free set 2 (the same DOFs as the release's set 1, the plate's axial DOFs
                      free) with control = "force" and force = (F at the piece start [N], its
                      rate [N/s]): the plate is rigid (one axial displacement for all its
                      nodes) and its total force on the body follows the table.  Only the
                      solvers that say so run it (protocols.unsupported).
Record times: every output.dt from each piece start and each piece end (the table's rows); for
a record's simplified path run by a method that evaluates at any time (closed-form,
reference), the record's own sample times instead.
"""
from __future__ import annotations

import numpy as np

SAMPLED = ("closed-form", "reference")  # methods whose record times can be any times


def table_phases(scene, method: str, free_sets: tuple, out_dt: float, make) -> tuple[list, tuple, list]:
    """(phase specs, free sets, notes) of the scene's Table; make(name, t0, duration, free_id,
    vc, gc0, out_times, control, force) builds one PhaseSpec."""
    from ..plan import record_grid
    tab = scene.protocol.table
    b = scene.boundary
    ndof = scene.mesh.n_dof
    pd = b.plate * scene.mesh.dim + b.axis
    sampled = method in SAMPLED and not tab.exact
    specs = []
    notes = []
    for k in range(tab.n):
        t0, t1 = float(tab.t[k]), float(tab.t[k + 1])
        T = t1 - t0
        if sampled:
            s = tab.samples
            rel = s[(s > t0 + 1e-12 * max(1.0, t0)) & (s < t1 - 1e-12 * max(1.0, t1))] - t0
            rel = np.append(rel, T)
        else:
            rel = record_grid(T, out_dt)
        vc = np.zeros(ndof)
        gc0 = np.zeros(ndof)
        if tab.control[k] == "d":
            vc[pd] = b.direction * tab.rate(k)
            gc0[pd] = b.direction * tab.start[k]
            specs.append(make(tab.names[k], t0, T, 0, vc, gc0, rel, "displacement", (0.0, 0.0)))
        else:
            specs.append(make(tab.names[k], t0, T, 2, vc, gc0, rel, "force", (float(tab.start[k]), tab.rate(k))))
    if tab.has_force:
        free_sets = (free_sets[0], free_sets[1], free_sets[1])
    if sampled:
        notes.append(f"output: the record's own {len(tab.samples):,} sample times ({method} evaluates at any time)")
    return specs, free_sets, notes


def n_samples(tab, out_dt: float) -> float:
    """About how many record times the plan of a Table has (the memory check before a run)."""
    return tab.duration / out_dt + tab.n + (len(tab.samples) if not tab.exact else 0) + 1
