"""Reports: report.md plus PNG figures, written into DIR/report (or --out) beside the target and
swapped in when complete.  matplotlib is the optional `report` extra.

- A simulate folder: the paper's Fig. 6 (normal support forces along the push axis, per
  support node and in total), Fig. 5 (displacement of the centre column), Fig. 4 (the final
  deformed shape), and the closed-form estimator's identification table (or why it refuses).
- A simulate or measured-data folder with a fit (`--fit FIT.parquet` from `rheobatch fit
  --out`): the data against the fitted model's curves, residuals per phase, and the fitted
  parameters.
- A sweep folder: bias heat maps (value printed in each cell, the other axes aggregated by
  the maximum, zero-noise rows only) for each estimator the sweep ran, noise box plots and
  the noise table (no coverage at zero noise, where it means nothing).
- An accuracy-study folder: the accuracy-cost plot with the Pareto front per mesh.

Every time axis marks the phase boundaries; every axis has SI units, with a prefix chosen
from the data (µN) rather than an offset text.  The ParaView export is rheobatch.vtu.
"""
from __future__ import annotations

from pathlib import Path

from .. import figures as fg
from ..errors import InputError
from ..vtu import export_vtu  # noqa: F401  (rheobatch.report.export_vtu: the name before the split)
from .doc import _Doc
from .fit import _fit, read_fit_table

__all__ = ["build_report", "export_vtu", "kind_of_folder", "read_fit_table"]


def kind_of_folder(folder: Path) -> str:
    folder = Path(folder)
    if (folder / "run.json").exists() and (folder / "forces.parquet").exists():
        return "simulation"
    if (folder / "results" / "accuracy.parquet").exists():
        return "accuracy"
    if (folder / "results").is_dir() and (folder / "spec.json").exists():
        return "sweep"
    raise InputError("DIR", f"{folder} is not a simulate, sweep or accuracy-study folder")


def build_report(folder: Path, out: Path | None = None, overwrite: bool = False, fit: Path | None = None,
                 scene_path: Path | None = None) -> Path:
    """Write report.md and its PNG figures into `out` (default DIR/report); returns the
    Markdown path.  fit: a `rheobatch fit --out` table of a fit to DIR's data (scene_path: the
    scene of measured data, as given to fit).  The folder is built beside `out` and swapped in
    when complete."""
    from .. import io
    folder = Path(folder)
    read_from = io.identities([folder, *([fit] if fit is not None else [])])  # before the first read
    if fit is None:
        if scene_path is not None:
            raise InputError("--scene", "is for --fit (the scene of measured data)")
        kind = kind_of_folder(folder)
    else:
        row = read_fit_table(Path(fit))
        if not folder.is_dir():
            raise InputError("DIR", f"{folder} is not a folder")
        if kind_of_folder_or_none(folder) in ("sweep", "accuracy"):
            raise InputError("--fit", f"{folder} is a sweep or study folder; give the data folder the fit was run on")
        kind = "fit"
    out = Path(out) if out is not None else folder / "report"
    fg.pyplot()  # a missing extra is an input error before anything is made
    with io.atomic_dir(out, overwrite, inputs=[folder, *([fit] if fit is not None else [])],
                       read_from=read_from) as outdir:
        doc = _Doc(outdir)
        doc.add(f"# rheobatch report: {folder.resolve().name}", "")
        if kind == "simulation":
            from .simulation import _simulation
            _simulation(folder, doc)
        elif kind == "accuracy":
            from .accuracy import _accuracy
            _accuracy(folder, doc)
        elif kind == "sweep":
            from .sweep import _sweep
            _sweep(folder, doc)
        else:
            _fit(folder, Path(fit), row, scene_path, doc)
        (outdir / "report.md").write_text("\n".join(doc.lines).rstrip() + "\n")
        info = dict(source=str(folder.resolve()), figures=[f.name for f in doc.figs])
        if doc.layout:
            info["layout_problems"] = doc.layout
        if fit is not None:
            info["fit"] = str(Path(fit).resolve())
        io.write_marker(outdir, "report", **info)
    return out / "report.md"


def kind_of_folder_or_none(folder: Path) -> str | None:
    try:
        return kind_of_folder(folder)
    except InputError:
        return None
