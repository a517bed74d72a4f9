"""Stable labels for a fitted body's parallel branches of one kind: they are interchangeable, so
a fit's b1 and b2 could swap with the start values.  After the fit they are numbered by
relaxation time (c / E for a Maxwell or Voigt branch, (c1 + c2) / E for a three-element one),
shortest first, so that b1 is always the fastest."""
from __future__ import annotations

from dataclasses import replace

from ..models.parameters import layout

TIMES = {"maxwell": lambda v: v["c"] / v["E"], "voigt": lambda v: v["c"] / v["E"],
         "three-element": lambda v: (v["c1"] + v["c2"]) / v["E"]}


def renaming(material, region_names, values: dict, keep: set) -> dict:
    """{old name: new name} that numbers each region's branches of one kind by relaxation
    time; a group holding a parameter in `keep` (named by the user: fixed or assumed) keeps
    its labels."""
    params = layout(material, region_names)
    by = {(p.region, p.branch, p.key): p.name for p in params}
    out = {}
    for r, reg in enumerate(material.regions):
        for kind, time_of in TIMES.items():
            group = [j for j, b in enumerate(reg.branches) if b.kind == kind]
            if len(group) < 2:
                continue
            names = {j: {p.key: p.name for p in params if p.region == r and p.branch == j} for j in group}
            if any(n in keep for j in group for n in names[j].values()):
                continue
            try:
                order = sorted(group, key=lambda j: time_of({k: values[n] for k, n in names[j].items()}))
            except (KeyError, ZeroDivisionError):
                continue
            for new_j, old_j in zip(group, order):
                for key, old in names[old_j].items():
                    if key != "poisson":
                        out[old] = by[(r, new_j, key)]
            # a per-branch Poisson ratio moves with its branch
            for new_j, old_j in zip(group, order):
                if (r, old_j, "poisson") in by:
                    out[by[(r, old_j, "poisson")]] = by[(r, new_j, "poisson")]
    return {k: v for k, v in out.items() if k != v}


def relabel(res, material, region_names):
    """The FitResult with its branches numbered by relaxation time (see renaming)."""
    keep = set(res.fixed) | set(res.priors)
    ren = renaming(material, region_names, res.values, keep)
    if not ren:
        return res
    order = [p.name for p in layout(material, region_names)]

    def d(x: dict) -> dict:
        moved = {ren.get(k, k): v for k, v in x.items()}
        return {k: moved[k] for k in order if k in moved} | {k: v for k, v in moved.items() if k not in order}

    dirs = [replace(u, params=tuple(ren.get(p, p) for p in u.params), against=tuple(ren.get(p, p) for p in u.against),
                    components={ren.get(k, k): v for k, v in u.components.items()}) for u in res.unidentified]
    return replace(res, values=d(res.values), stderr=d(res.stderr), identifiable=d(res.identifiable),
                   held=d(res.held), start=d(res.start), units=d(res.units), names=[ren.get(n, n) for n in res.names],
                   unidentified=dirs)
