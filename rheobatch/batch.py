"""Many forward runs of one scene with different materials: the run plan is prepared once and
every material runs through it (rheobatch.run.run).  Each set runs on one thread from start
to end (a large modal batch on threads >= 2: in forked processes, rheobatch.forked), so the
numbers do not depend on the thread count, and they equal single runs bit for bit."""
from __future__ import annotations

from .errors import InputError
from .models import Material
from .plan import plan_for
from .runner import run
from .scene import MATERIAL_KEYS  # noqa: F401


def simulate_batch(scene, params: list, threads: int | None = 1, store_u: bool = False):
    """Run `scene` once per parameter set: a dict of base material values (E [Pa], c1 [Pa*s],
    c2 [Pa*s], poisson, density [kg/m^3]; layers and regions inherit what they do not set) or a
    models.Material -> BatchResult (times [s], forces [N], u_final [m]).  Failed sets
    (unstable, inverted element) are marked in the result's ok / errors.  threads: how many
    sets run at once (threads, or forked processes for a large modal batch)."""
    if not params:
        raise InputError("params", "need at least one parameter set")
    mats = [p if isinstance(p, Material) else scene.material_with(p) for p in params]
    plan = plan_for(scene)
    return run(plan, mats, threads=threads or 1, store_u=store_u, fail="record")
