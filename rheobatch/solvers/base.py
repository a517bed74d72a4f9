"""The protocol every solver module follows, and the records it reads and returns.

A solver is a module of `rheobatch.solvers` with three names:

    NAME: str
        Its name in `runner.SOLVERS` (and in integrator.solver for the time-stepping ones:
        "modal", "sparse").  The result's `solver` field says NAME unless run_set returns a
        more precise label (SetStats.label: "sparse (ldl)", "solve_ivp Radau rtol=1e-08").

    applies(plan, materials: list[Material]) -> str | None
        None when this solver can run `plan` for every material of the list, else one line
        saying why not, which the user sees when integrator.solver asks for this solver
        ("'modal' " + reason + "; use 'sparse' or 'auto'").  Cheap: it builds no basis and
        factors nothing.  A solver that cannot honour an effect or a body the plan asks for
        says so here (the runner never runs a solver whose applies() gave a reason).

    run_set(plan, material: Material, out: SetOutput) -> SetStats
        One material from t = 0 to the plan's end.  Fills out.forces and out.disp (zeroed) at
        every record time of plan.times (the support reactions at plan.record_dofs; the
        displacements of the records whose out.rows entry is >= 0), and returns what it did.
        Raises SimulationError for a run that cannot proceed (singular system, step limit);
        a run that went unstable just leaves non-finite values: the runner checks every set
        for finite results and inverted elements, whichever solver ran it.
        Called for several materials at once, one per thread (the batch's `threads`), with
        BLAS pinned to one thread: shared state is read-only or in the mesh's caches
        (mesh.cached), and a set's numbers must not depend on the other sets.

A solver may also set DEFERS_HISTORY = True: asked for the displacement history with
out.defer_history, it stores the phase ends in out.disp as always and returns what forms the
rest (SetStats.history), so a run whose history is never read does not project it (modal).

`runner.SOLVERS` maps each integrator method to its solvers in order of preference; the first
whose applies() returns None runs, and integrator.solver narrows the list to one.  A new
solver is one more module with these names and one more entry in that table.

Time-stepping solvers take their step plan from `rheobatch.steps` (common.run_stepped runs the
step-doubling check of dt = "auto" around a solver's own loop), so none of them decides how a
run steps.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class SetOutput:
    """Where run_set writes one material's results (views into the batch's arrays), and the
    options of the call."""

    forces: np.ndarray  # (nt, n_rec) [N] support reactions at plan.times, columns as plan.record_dofs
    disp: np.ndarray  # (n_u, ndof) [m] displacements: row rows[i] holds record i where rows[i] >= 0
    rows: np.ndarray  # (nt,) int64: every record, or at least the phase ends (the inversion check)
    extrapolate: bool = True  # time-stepping solvers: record rates extrapolated to the record time
    loop: str = "numba"  # the modal time loop: "numba", "numpy" or "auto" (modal_numpy.choose)
    defer_history: bool = False  # rows hold the phase ends only; a solver with DEFERS_HISTORY returns the
    # rest of the history as SetStats.history (formed when the result's displacements are read)

    @classmethod
    def for_plan(cls, plan, store_u: bool = False, **options) -> SetOutput:
        """Zeroed arrays for one material of plan (store_u: every record's displacements, else
        the phase ends only)."""
        from .common import u_rows
        rows = u_rows(plan, store_u)
        return cls(np.zeros((len(plan.times), len(plan.record_dofs))), np.zeros((int(rows.max()) + 1, plan.mesh.n_dof)),
                   rows, **options)


@dataclass(eq=False)
class SetStats:
    """What run_set did for one material."""

    steps: int = 0  # time steps taken (reference: right-hand-side evaluations)
    dt: list = field(default_factory=list)  # the main step of each phase [s] (None: no steps there)
    label: str | None = None  # the result's `solver` field, when more precise than the module's NAME
    extra: dict = field(default_factory=dict)  # JSON-able record of the run (result.extra, run.json)
    history: object | None = None  # out.defer_history: into(u) writes every record's displacements
    # into u (nt, ndof) (result.Deferred), and finite() says whether they are all finite
