"""Force and displacement histories of this tree against a base commit's, on the sparse path's
scenes (issue 24's rule: within 1e-12 of today's at the same steps, bit-identical where
possible).  Each tree runs in a fresh interpreter (benchmarks/_compare.py); the report gives,
per scene, whether the record times are equal, the largest force and displacement difference
relative to the largest value, and whether the bits are equal.

    python benchmarks/compare_histories.py [--base b4700c2] [--scenes cube9 cube13 ...]
        [--set UNIFORM_START_MIN_FREE=2**62 ...]   (rheobatch.config values in this tree's runs)
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

# name -> (cube nodes per edge or None for the paper cube, dt, forced backend or None, branches)
SCENES = {
    "cube9": (9, 0.5, None, 1),
    "cube9-auto": (9, "auto", None, 1),
    "cube13": (13, 0.5, None, 1),
    "paper-pardiso": (None, 0.5, "pardiso", 1),
    "paper-pardiso-2br": (None, 0.5, "pardiso", 2),
    "paper-superlu": (None, 0.5, "superlu", 1),
    "paper-ldl": (None, 0.5, "ldl", 1),
}


def child(spec: dict) -> dict:
    """Runs in the tree under test: the scenes' histories into spec["out"] (npz)."""
    import rheobatch as rb
    from rheobatch import config
    from rheobatch.solvers import pardiso
    for k, v in spec.get("config", {}).items():
        setattr(config, k, v)
    out = {}
    for name in spec["scenes"]:
        n, dt, backend, branches = SCENES[name]
        d = rb.scene.preset_dict("paper-case-1")
        d["integrator"] = {"dt": dt, "solver": "sparse"}
        if n is not None:
            d["mesh"] = {"nodes": [n] * 3, "spacing": [0.04 / (n - 1)] * 3}
        if branches == 2:
            m = d["material"]
            m["branches"] = [dict(kind="three-element", E=m.pop("E"), c1=m.pop("c1"), c2=m.pop("c2")),
                             dict(kind="maxwell", E=2.0, c=3.0)]
        saved = (config.LDL_MAX_FREE, config.LDL_MAX_FREE_WITHOUT_PARDISO, pardiso.available)
        if backend == "pardiso":
            config.LDL_MAX_FREE = -1
        elif backend == "superlu":
            config.LDL_MAX_FREE = config.LDL_MAX_FREE_WITHOUT_PARDISO = -1
            pardiso.available = lambda: False
        elif backend == "ldl":
            config.LDL_MAX_FREE = 10**12
        try:
            r = rb.simulate(rb.from_dict(d))
        finally:
            config.LDL_MAX_FREE, config.LDL_MAX_FREE_WITHOUT_PARDISO, pardiso.available = saved
        out[f"{name}/t"], out[f"{name}/f"] = r.times, r.forces
        out[f"{name}/u"] = r.displacements if r.displacements is not None else r.u_final
        out[f"{name}/solver"] = np.array(r.solver)
    np.savez(spec["out"], **out)
    return {"ok": True}


def main(argv=None) -> None:
    from _compare import base_tree
    from _compare import child as run_child
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", default="b4700c2")
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    ap.add_argument("--set", nargs="*", default=[], help="NAME=VALUE: a config value in this tree's runs")
    a = ap.parse_args(argv)
    conf = {k: eval(v, {}) for k, v in (x.split("=", 1) for x in a.set)}
    tmp = Path(tempfile.mkdtemp())
    res = {}
    for tag, tree in (("base", base_tree(a.base)), ("this", HERE.parent)):
        out = tmp / f"{tag}.npz"
        run_child(tree, "compare_histories:child", {"scenes": a.scenes, "out": str(out),
                                                   "config": conf if tag == "this" else {}})
        res[tag] = np.load(out)
    print(f"this tree's config: {conf}")
    print("| scene | solver (base / this) | times equal | force diff / max | displacement diff / max | bits |")
    print("|---|---|---|---|---|---|")
    b, t = res["base"], res["this"]
    for name in a.scenes:
        same_t = b[f"{name}/t"].shape == t[f"{name}/t"].shape and np.array_equal(b[f"{name}/t"], t[f"{name}/t"])
        row = [name, f"{b[name + '/solver']} / {t[name + '/solver']}", str(same_t)]
        for k in ("f", "u"):
            x, y = b[f"{name}/{k}"], t[f"{name}/{k}"]
            row.append(f"{np.abs(x - y).max() / np.abs(x).max():.1e}" if x.shape == y.shape else "shapes differ")
        bits = all(np.array_equal(b[f"{name}/{k}"], t[f"{name}/{k}"]) for k in ("f", "u"))
        row.append("identical" if bits else "differ")
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
