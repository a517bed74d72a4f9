"""Measured protocols (issue 21, section 2): the plate follows a table of displacements or
forces, from a scene, a CSV file or a test record (docs/protocols.md).

  table    Table: the protocol as linear pieces (displacement- or force-controlled), read and checked
  path     from the scene's keys to a Table: a record's path simplified within its noise, phases named
  phases   the Table's pieces as the run plan's phases (plan.prepare)
  closed   closed forms of a uniform quasi-static body: any displacement history (superposition),
           creep under a force history, and a unilateral plate that loses and regains contact
  rigid    the sparse solver's step with a rigid plate: force control and the unilateral plate
  reference  the reference integrator (solve_ivp) with a rigid plate

What each solver runs: `unsupported(plan, solver)` is the one place that says which solver can
run which protocol (each solver's applies() asks it).
"""
from __future__ import annotations

# the solvers that run a rigid plate (force control, or a unilateral plate that can lift off)
RIGID_SOLVERS = ("sparse", "closed-form", "reference")


def table_of(plan_or_scene):
    """The scene's Table, or None (push / keep / release)."""
    scene = getattr(plan_or_scene, "scene", plan_or_scene)
    return getattr(scene.protocol, "table", None)


def needs_rigid(plan_or_scene) -> bool:
    """Whether the run needs a rigid plate: a force-controlled piece, or a unilateral plate on
    a path that retracts (where contact can be lost)."""
    tab = table_of(plan_or_scene)
    return tab is not None and (tab.has_force or (tab.contact == "unilateral" and tab.retracts))


def unsupported(plan, solver: str) -> str | None:
    """None if `solver` can run the plan's protocol, else why not (one line, for applies())."""
    tab = table_of(plan)
    if tab is None or not needs_rigid(plan) or solver in RIGID_SOLVERS:
        return None
    if tab.has_force:
        return "cannot prescribe the plate's force (protocol.force)"
    return ("cannot model a unilateral plate on a path that retracts (protocol.contact = 'unilateral'; "
            "'bilateral' keeps the plate on the body)")
