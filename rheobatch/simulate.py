"""simulate(scene) -> SimResult: prepare the run plan and run it (a batch of one).

Method "auto": the closed form for uniform quasi-static scenes with exact constraints, the
semi-implicit integrator otherwise.  "quasi-static" and "closed-form" are inertia-free by
definition: asking for them drops the inertia effect, and the result says so.

This module imports nothing heavy at import time: `rheobatch.simulate` is bound to the
function below by the package, so the command line's start-up stays instant.
"""
from __future__ import annotations

LOOPS = ("auto", "numba", "numpy")


def simulate(scene, method: str | None = None, dt: float | None = None, loop: str = "numba", plan=None):
    """One forward run -> SimResult (method and dt [s] override the scene's integrator).

    loop: the modal solver's time loop.  "numba" (the default) gives the bits of
    simulate_batch in every process, whatever it imported before; "auto" steps a small run in
    numpy (config.NUMPY_LOOP_MAX_WORK), which ends before numba would have started (the
    command line's single run asks for it; the loops agree to rounding, about 1e-14 of the
    peak force); "numpy" always steps in numpy.  The result's extra["time_loop"] says which
    ran.  plan: the scene's plan when the caller prepared it already (the command line, to
    estimate the run's time: rheobatch.progress); else the scene's plan is prepared once and
    kept for its next run (plan.plan_for)."""
    from .errors import InputError
    from .plan import plan_for
    from .runner import run
    if loop not in LOOPS:
        raise InputError("loop", f"must be one of {', '.join(LOOPS)} (got {loop!r})")
    res = run(plan if plan is not None else plan_for(scene, method, dt), loop=loop)
    out = res.single(0)
    out.dt_crit = out.extra.get("dt_crit")
    return out
