"""Mesh the gel cylinder of the example with gmsh (pip install gmsh, or rheobatch's `mesh` extra).

A cylinder 20 mm in diameter and 20 mm high, its axis along y (rheobatch's push axis), the
bottom disk at y = 0 and the top disk at y = 20 mm.  Lengths are in mm: the scene reads the
file with scale = 0.001.  Physical groups: surfaces "bottom", "top", "side" and the volume
"gel" (gmsh then saves only these elements, which is all rheobatch needs).

    python make_mesh.py                     # cylinder.msh, the shipped default (size 2 mm)
    python make_mesh.py --size 5 -o coarse.msh
    python make_mesh.py --size 1 -o fine.msh
"""
from __future__ import annotations

import argparse
import sys

DIAMETER = 20.0  # mm
HEIGHT = 20.0  # mm


def make(size: float, out: str, binary: bool = False, seed: int = 1, verbose: bool = False) -> None:
    import gmsh

    gmsh.initialize(["-noenv"] if not verbose else [])
    try:
        gmsh.option.setNumber("General.Terminal", 1 if verbose else 0)
        gmsh.model.add("gel-cylinder")
        vol = gmsh.model.occ.addCylinder(0, 0, 0, 0, HEIGHT, 0, DIAMETER / 2)
        gmsh.model.occ.synchronize()

        faces = {}
        for dim, tag in gmsh.model.getBoundary([(3, vol)], oriented=False):
            y = gmsh.model.occ.getCenterOfMass(dim, tag)[1]
            name = "bottom" if abs(y) < 1e-9 else "top" if abs(y - HEIGHT) < 1e-9 else "side"
            faces.setdefault(name, []).append(tag)
        if sorted(faces) != ["bottom", "side", "top"]:
            raise RuntimeError(f"unexpected cylinder faces: {faces}")
        for name in ("bottom", "top", "side"):
            gmsh.model.addPhysicalGroup(2, faces[name], name=name)
        gmsh.model.addPhysicalGroup(3, [vol], name="gel")

        gmsh.option.setNumber("Mesh.MeshSizeMin", size)
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        # curvature-driven refinement would tie the size on the rim to the circle instead of --size
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 1)
        gmsh.option.setNumber("Mesh.RandomSeed", seed)
        gmsh.option.setNumber("Mesh.ElementOrder", 1)
        gmsh.option.setNumber("Mesh.Optimize", 1)
        gmsh.option.setNumber("Mesh.OptimizeNetgen", 1)  # removes the worst slivers Delaunay leaves
        gmsh.model.mesh.generate(3)

        gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
        gmsh.option.setNumber("Mesh.Binary", 1 if binary else 0)
        gmsh.write(out)
    finally:
        gmsh.finalize()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=float, default=2.0, help="target element size [mm] (default 2)")
    p.add_argument("-o", "--out", default="cylinder.msh", help="output .msh (gmsh 4.1; default cylinder.msh)")
    p.add_argument("--binary", action="store_true", help="binary .msh (smaller) instead of ASCII")
    p.add_argument("--seed", type=int, default=1, help="gmsh's random seed (reproducible meshes)")
    p.add_argument("--check", action="store_true", help="read the file back with rheobatch and print its statistics")
    p.add_argument("-v", "--verbose", action="store_true", help="show gmsh's log")
    a = p.parse_args(argv)
    if not a.size > 0:
        p.error("--size must be > 0 (mm)")
    try:
        import gmsh  # noqa: F401
    except ImportError:
        print("make_mesh.py needs gmsh: pip install gmsh (or rheobatch[mesh])", file=sys.stderr)
        return 2
    make(a.size, a.out, a.binary, a.seed, a.verbose)
    if a.check:
        import os

        from rheobatch.mesh.read import read_mesh
        r = read_mesh(a.out, scale=0.001)
        m, s = r.mesh, r.stats
        print(f"{a.out}: {m.n_nodes} nodes, {m.n_elem} tetrahedra, quality min {s['quality_min']:.3f} "
              f"mean {s['quality_mean']:.3f}, {os.path.getsize(a.out) / 1024:.0f} kB; "
              f"sets {sorted(m.node_sets)} / {sorted(m.cell_sets)}")
        for w in r.warnings:
            print("warning:", w)
    return 0


if __name__ == "__main__":
    sys.exit(main())
