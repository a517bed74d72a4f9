"""From a test record and a specimen scene to what a fit needs (issue 21, section 1 wiring).

  record_of(section, base_dir) -> Record | None   the scene's [record] table read (rheobatch.records),
                                                   cached by file, size and modification time
  load(scene, record=None, base_dir=None) -> Experiment
      the specimen scene (mesh, boundary, start material) with its protocol the record's: the
      plate follows the record's displacement channel (protocol.displacement = "record"), and
      the load cell's force is the fit's data at the record's own sample times
      (rheobatch.updating.Data: times, forces (n, 1), total); record: the [record] keys, which
      override the scene's (the command line's --record, --format, ...)

Defaults a record changes, each said in Experiment.notes: the body is quasi-static
(effects.inertia = false, unless the scene sets it: a compression test at 0.1 mm/s is far
slower than any elastic wave); output.dt is the record's median sample interval (the stepping
solvers' grid; the closed form evaluates at the record's own times); a quarter model's forces
are compared with the record's divided by whole_specimen_factor (4).
"""
from __future__ import annotations

import copy
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._cache import LRU
from .errors import InputError

_RECORDS = LRU(4)
READ_KEYS = ("format", "columns", "units", "compression", "tare", "contact")


def record_files(section: dict, base_dir) -> list[Path]:
    files = section.get("files")
    if files is None:
        return []
    files = [files] if isinstance(files, str) else list(files)
    if not files or not all(isinstance(f, str) for f in files):
        raise InputError("record.files", f"must be a file name or a list of file names (got {files!r})")
    out = []
    for f in files:
        p = Path(f).expanduser()
        out.append(p if p.is_absolute() else Path(base_dir or ".") / p)
    return out


def record_of(section: dict, base_dir=None):
    """The Record of a resolved [record] table (None without files); the files' paths become
    absolute in the section (the scene's record re-reads them)."""
    paths = record_files(section, base_dir)
    if not paths:
        for k in ("tare_drift",):
            if section.get(k):
                raise InputError(f"record.{k}", "needs record.files")
        return None
    stamp = []
    for p in paths:
        try:
            st = p.stat()
        except OSError:
            raise InputError("record", f"{p} not found") from None
        stamp.append([str(p.resolve()), st.st_size, st.st_mtime_ns])
    opts = {k: section.get(k) for k in READ_KEYS if section.get(k) is not None}
    kw = dict(contact_k=float(section.get("contact_k", 5.0)), tare_drift=bool(section.get("tare_drift", False)))
    key = repr((stamp, sorted(opts.items(), key=str), sorted(kw.items())))

    def read():
        from .records import read_record
        return read_record([str(p) for p in paths], **opts, **kw)
    from .records.refine import refined
    rec = _RECORDS.get(key, lambda: refined(read()) if opts.get("contact", "auto") == "auto" else read())
    section["files"] = [s[0] for s in stamp]
    return rec


@dataclass
class Experiment:
    """A record and its specimen: the scene to fit (protocol from the record), the fit's data,
    the record, and what was chosen, one line each."""

    scene: object
    data: object  # rheobatch.updating.Data
    record: object  # rheobatch.records.Record
    factor: float = 1.0  # whole specimen / model (4 for a quarter model)
    notes: list = field(default_factory=list)

    def summary(self) -> str:
        return "\n".join(self.notes)


def scene_dict(scene, base_dir=None) -> tuple[dict, object]:
    """(the scene's dict, its folder) of a path, a dict or a Scene."""
    if scene is None:
        return {}, base_dir
    if isinstance(scene, (str, os.PathLike)):
        from .scene import read_toml
        p = Path(scene)
        return read_toml(p), base_dir or p.parent
    if isinstance(scene, dict):
        return copy.deepcopy(scene), base_dir
    return scene.to_dict(), base_dir


def load(scene=None, record: dict | None = None, base_dir=None) -> Experiment:
    """The Experiment of a specimen scene (a TOML path, a dict or a Scene) and a record (the
    [record] keys: files, format, columns, units, compression, tare, tare_drift, contact,
    contact_k; they override the scene's [record] table)."""
    from . import scene as S
    from .updating import Data
    d, base_dir = scene_dict(scene, base_dir)
    sec = d.setdefault("record", {})
    sec.update({k: v for k, v in (record or {}).items() if v is not None})
    if not sec.get("files"):
        raise InputError("--record", "no record file given (--record FILE, or files in the scene's [record] table)")
    notes = []
    prot = d.setdefault("protocol", {})
    for k in ("depth", "t_push", "t_keep", "t_release"):
        if prot.get(k) is not None:
            raise InputError(f"protocol.{k}", "describes push / keep / release; with a record the plate follows the "
                             "record's displacement (leave the scene's protocol out)")
    prot.setdefault("displacement", "record")
    eff = d.setdefault("effects", {})
    if "inertia" not in eff:
        eff["inertia"] = False
        notes.append("quasi-static: effects.inertia = false (the scene does not set it)")
    eff.setdefault("release", False)
    rec = record_of(S.schema.resolve(d)["record"], base_dir)
    out = d.setdefault("output", {})
    if "dt" not in out:
        out["dt"] = float(rec.sampling.dt_median)
    out.setdefault("displacements", False)
    sc = S.from_dict(d, base_dir=base_dir)
    from .mesh.specimens import whole_specimen_factor
    factor = float(whole_specimen_factor(sc.raw["mesh"]))
    F = rec.F_raw if rec.tare == "fit" else rec.F
    data = Data(times=rec.t.copy(), forces=(F / factor)[:, None], nodes=None)
    notes = [*rec.notes, sc.protocol.table.summary(), *sc.protocol.table.notes, *notes]
    if factor != 1.0:
        notes.append(f"a quarter model: its force is compared with the record's / {factor:g}")
    if rec.tare == "fit":
        notes.append("tare: fitted (the load cell's offset" + (" and drift" if rec.tare_drift else "") +
                     " are nuisance parameters of the fit, started from the pre-contact level)")
    return Experiment(scene=sc, data=data, record=rec, factor=factor, notes=notes)


def sample_error(res, i: int, fm) -> float:
    """A bound on the model's interpolation onto the record's times [N] (0 where the plan
    records at them; protocols.sampling.bound)."""
    from .protocols.sampling import bound
    w = fm.interp.get("forces")
    if w is None:
        return 0.0
    return bound(fm.plan.times, res.normal[i].sum(axis=1), fm.plan.phase_of_times(), w)


# ------------------------------------------------------------------ the load cell's fitted zero
class Tare:
    """tare = "fit": the load cell's offset b [N] (and drift s [N/s]) as nuisance parameters.

    They enter the force linearly, F_read = F_model + b + s t, so for any material the best
    (b, s) is a linear least-squares fit to the residual: the fit minimises over the material
    only, with the model's prediction F_model + P (y - F_model) (P the projection onto the
    columns 1 and t), and its residuals are (I - P)(F_model - y): variable projection.  The
    material's standard errors from that Jacobian are those of the full problem with (b, s)
    free (the Gauss-Newton covariance's material block); b, s and theirs follow from the full
    Jacobian at the solution (tare_report).  The projection is the unweighted one: exact for an
    absolute force noise (the default); with --sigma-force-rel the weights vary and (b, s) are
    then a consistent, not an optimal, estimate."""

    def __init__(self, t: np.ndarray, y: np.ndarray, drift: bool):
        self.t = np.asarray(t, float)
        self.y = np.asarray(y, float).reshape(-1, 1)
        self.drift = drift
        cols = [np.ones_like(self.t)] + ([self.t] if drift else [])
        self.N = np.stack(cols, axis=1)
        self.Q, self.R = np.linalg.qr(self.N)

    def apply(self, pred: np.ndarray) -> np.ndarray:
        """The prediction with the best offset (and drift) added (pred (n, 1))."""
        return pred + self.Q @ (self.Q.T @ (self.y - pred))

    def coefficients(self, pred: np.ndarray) -> np.ndarray:
        """(b [N], s [N/s]) that apply() added to pred."""
        return np.linalg.solve(self.R, self.Q.T @ (self.y - pred)).ravel()


def tare_for(scene, times: np.ndarray):
    """The Tare of a scene whose [record] says tare = "fit", for the fit's sample times (the
    record's own), else None."""
    tab = getattr(scene.protocol, "table", None)
    rec = getattr(tab, "record", None)
    if rec is None or rec.tare != "fit":
        return None
    times = np.asarray(times, float)
    if len(times) != len(rec.t) or not np.allclose(times, rec.t, rtol=0, atol=1e-9 * max(1.0, float(rec.t[-1]))):
        raise InputError("record.tare", "'fit' fits the record's own force samples; the data given are others")
    from .mesh.specimens import whole_specimen_factor
    return Tare(rec.t, rec.F_raw / whole_specimen_factor(scene.raw["mesh"]), rec.tare_drift)


def _jacobian(scene, data, res, names: list[str]):
    """(F_model (n, 1) at the fit's values, J (n, p): dF/dx with x the log of a modulus or
    viscosity, the Poisson ratio itself) from p + 1 forward runs (the fit's own map, without
    the tare)."""
    from .forward import ForwardModel, Observed
    fm = ForwardModel(scene, Observed(forces="total", disp="none"), template=scene.material, tare=False)
    fm.observed = Observed(forces="total", disp="none", t_index=fm.record_index(np.asarray(data.times, float),
                                                                                 "forces"))
    base = dict(res.values)
    fm.plan = fm._freeze(fm.material(base))
    sets = [base]
    steps = []
    for n in names:
        p = fm.parameter(n)
        h = 1e-6 if p.positive else 1e-6
        v = dict(base)
        v[n] = base[n] * np.exp(h) if p.positive else base[n] + h
        sets.append(v)
        steps.append(h)
    out = fm.simulate(sets)
    preds = [fm.observables(out, i)["forces"] for i in range(len(sets))]
    J = np.stack([(preds[k + 1] - preds[0]).ravel() / steps[k] for k in range(len(names))], axis=1)
    return preds[0], J, fm, out


def tare_numbers(ex: Experiment, res, scene=None) -> dict:
    """The tare's numbers (whole-specimen forces [N]), from one Jacobian of the fit's map at its
    values (p + 1 runs): interp_error [N] (the model's interpolation onto the record's times, 0
    where none); with tare = "fit" offset, offset_se [N] (drift, drift_se [N/s]) from the full
    Gauss-Newton covariance with the material's parameters, and moves {name: change of the
    estimate} if the offset were the pre-contact level instead; with "pre" / "end" the level's
    own standard error level_se [N] (noise / sqrt(readings)), tare_se {name: the standard error
    it adds to each estimate}, and moves {name: change} if the other level were taken.
    scene: the scene fitted (ex.scene with another model's material, for --model)."""
    rec = ex.record
    names = [n for n in res.names if n in res.values and n not in res.held]
    F0, J, fm, out = _jacobian(scene or ex.scene, ex.data, res, names)
    y = np.asarray(ex.data.forces, float)
    sigma = float(res.sigma.get("forces") or 1.0)
    f = ex.factor
    num = dict(names=names, interp_error=sample_error(out, 0, fm) * f, tare=rec.tare, moves={}, tare_se={})

    N = Tare(rec.t, y[:, 0], rec.tare_drift).N if rec.tare == "fit" else np.zeros((len(y), 0))

    def moves(dy, nuisance=False):
        """The estimates' change when the data move by dy; nuisance: with the tare's offset
        (and drift) free as well (also returned, whole specimen)."""
        A = np.hstack([J, N]) if nuisance else J
        dx = np.linalg.lstsq(A, np.broadcast_to(dy, (len(y),)).ravel(), rcond=None)[0]
        m = {n: (res.values[n] * np.expm1(d) if not n.endswith("gamma") else float(d)) for n, d in zip(names, dx)}
        return (m, -dx[len(names):] * f) if nuisance else m

    if rec.tare == "fit":
        tare = Tare(rec.t, y[:, 0], rec.tare_drift)
        c = tare.coefficients(F0)
        Jf = np.hstack([J, tare.N]) / sigma
        cov = np.linalg.pinv(Jf.T @ Jf)
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
        p = len(names)
        num.update(offset=c[0] * f, offset_se=se[p] * f, material_se=dict(zip(names, _se_of(res, names, se))))
        if rec.tare_drift:
            num.update(drift=c[1] * f, drift_se=se[p + 1] * f)
        if rec.tare_pre is not None:
            dc = np.zeros(tare.N.shape[1])
            dc[0] = rec.tare_pre / f - c[0]
            if rec.tare_drift:
                dc[1] = -c[1]
            num["moves"] = moves(-(tare.N @ dc))
    se_c = getattr(rec, "_contact_se", None)
    if se_c:  # the refined contact's own error, through the model (one more run)
        from .records.refine import refined
        shifted = refined(rec._unrefined, rec.t_contact + se_c, se_c)
        from dataclasses import replace as _replace

        from .protocols.path import from_protocol
        from .scene import Protocol
        sc0 = scene or ex.scene
        pr = dict(sc0.raw["protocol"])
        tab = from_protocol(pr, {}, None, shifted)
        sc1 = _replace(sc0, protocol=Protocol(tab.depth, np.nan, np.nan, np.nan, tab))
        tau = np.maximum(rec.t + rec.t_contact - shifted.t_contact, 0.0)
        F1 = _model_at(sc1, tau, res.values)
        num["contact_se"] = se_c
        m, dn = moves((F1 - F0).ravel(), nuisance=True)  # a fitted tare moves with the contact too
        num["contact_moves"] = {n: abs(v) for n, v in m.items()}
        if len(dn):
            num["contact_offset"] = float(abs(dn[0]))
    if rec.tare in ("pre", "end"):
        n_level = _level_readings(rec)
        if n_level:
            num["level_se"] = rec.noise_F / np.sqrt(n_level)
            one = moves(np.full(len(y), num["level_se"] / f))  # the level off by its standard error
            num["tare_se"] = {n: abs(v) for n, v in one.items()}
        if rec.tare_pre is not None and rec.tare_end is not None:
            shift = (rec.tare_end - rec.tare_pre) if rec.tare == "pre" else (rec.tare_pre - rec.tare_end)
            num["other_shift"] = shift
            num["moves"] = moves(np.full(len(y), -shift / f))  # the other level subtracts `shift` more
    return num


def _model_at(scene, times, values) -> np.ndarray:
    """The model's total support force (n, 1) [N] at times [s] for parameter values."""
    from .forward import ForwardModel, Observed
    fm = ForwardModel(scene, Observed(forces="total", disp="none"), tare=False)
    fm.observed = Observed(forces="total", disp="none", t_index=fm.record_index(np.asarray(times, float), "forces"))
    fm.plan = fm._freeze(fm.material(values))
    return fm.observables(fm.simulate([values]), 0)["forces"]


def _se_of(res, names, se_x):
    return [res.values[n] * s if not n.endswith("gamma") else s for n, s in zip(names, se_x)]


def _level_readings(rec) -> int:
    """How many readings the tare level averaged."""
    if rec.tare == "pre":
        return int(rec.contact.n_pre) if rec.contact is not None else 0
    from .records.conditioning import end_of_hold, hold_tail
    try:
        hold = end_of_hold(rec.phases, 0)
    except Exception:  # pragma: no cover - read_record found one
        return 0
    if hold is None:
        return 0
    a, b = hold_tail(hold)
    return b - a


def tare_report(ex: Experiment, res, scene=None) -> list[str]:
    """tare_numbers as lines."""
    rec = ex.record
    num = tare_numbers(ex, res, scene)
    lines = []
    sig = float(res.sigma.get("forces") or 0.0) * ex.factor
    if num["interp_error"] > 0:
        lines.append(f"the model was interpolated onto the record's {len(ex.data.times):,} sample times (the solver "
                     f"records every output.dt = {ex.scene.output.dt:g} s): error at most {num['interp_error']:.3g} N"
                     + (f" ({num['interp_error'] / sig:.2g} x the force noise)" if sig > 0 else ""))
    if rec.tare == "fit":
        text = f"tare: fitted offset {1e3 * num['offset']:.4g} +- {1e3 * num['offset_se']:.2g} mN"
        if rec.tare_drift:
            text += f", drift {1e3 * num['drift']:.4g} +- {1e3 * num['drift_se']:.2g} mN/s"
        if rec.tare_pre is not None:
            text += f"; the pre-contact level was {1e3 * rec.tare_pre:.4g} mN"
        lines.append(text + " (whole specimen)")
        if num["moves"]:
            lines.append("tare: taring at the pre-contact level instead would move " + _moves(num["moves"], res))
    if "contact_se" in num:
        lines.append(f"contact: its own standard error +- {num['contact_se']:.2g} s adds " +
                     ", ".join(f"+- {_amount(n, v, res)}" for n, v in num["contact_moves"].items()) +
                     (f", +- {1e3 * num['contact_offset']:.2g} mN on the fitted offset" if "contact_offset" in num
                      else "") + " (not in the table's standard errors)")
    if rec.tare in ("pre", "end"):
        text = f"tare: {rec.tare} ({1e3 * rec.tare_offset:.4g} mN)"
        if "level_se" in num:
            text += (f"; the level's own standard error +- {1e3 * num['level_se']:.2g} mN adds " +
                     ", ".join(f"+- {_amount(n, v, res)}" for n, v in num["tare_se"].items()) +
                     " (not in the table's standard errors)")
        lines.append(text)
        if "other_shift" in num:
            other = "end" if rec.tare == "pre" else "pre"
            lines.append(f"tare: the {other} level differs by {1e3 * num['other_shift']:+.4g} mN: taring there would "
                         "move " + _moves(num["moves"], res))
    return lines


def _amount(n, v, res) -> str:
    return f"{100 * v / res.values[n]:.2g} % on {n}" if not n.endswith("gamma") else f"{v:.2g} on {n}"


def _moves(moves: dict, res) -> str:
    """{name: change} as text, in % and in standard errors."""
    parts = []
    for n, dv in moves.items():
        v = res.values[n]
        se = res.stderr.get(n, np.nan)
        rel = f"{100 * dv / v:+.3g} %" if not n.endswith("gamma") else f"{dv:+.3g}"
        parts.append(f"{n} by {rel} ({abs(dv) / se:.2g} standard errors)" if np.isfinite(se) and se > 0
                     else f"{n} by {rel}")
    return ", ".join(parts) + " (linearised)"


def mesh_check(ex: Experiment, res, fit, opts, scene=None, ratio: float = 2.0) -> list[str]:
    """The fit again on the next finer mesh of the built-in specimen (mesh.specimens.finer):
    how far each estimate moved, in % and in standard errors."""
    scene = scene or ex.scene
    if scene.raw["mesh"].get("file") is not None:
        raise InputError("--mesh-check", "needs a built-in specimen (mesh.shape = 'cylinder' or the box); a mesh "
                         "file cannot be refined here: fit it again on a finer file")
    from .mesh.specimens import finer
    fine = finer(scene, ratio)
    from dataclasses import replace
    res2 = fit(fine, ex.data, replace(opts, start={k: v for k, v in res.values.items() if k not in opts.fix}))
    m1, m2 = scene.mesh, fine.mesh
    parts = []
    for n in res.names:
        v1, v2 = res.values[n], res2.values[n]
        se = res.stderr.get(n, np.nan)
        d = v2 - v1
        rel = f"{100 * d / v1:+.3g} %" if not n.endswith("gamma") else f"{d:+.3g}"
        parts.append(f"{n} {rel} ({abs(d) / se:.2g} standard errors)" if np.isfinite(se) and se > 0 else f"{n} {rel}")
    worst = max((abs(res2.values[n] - res.values[n]) / res.stderr[n] for n in res.names
                 if np.isfinite(res.stderr.get(n, np.nan)) and res.stderr[n] > 0), default=0.0)
    verdict = ("fine enough: every estimate moved by less than its standard error" if worst < 1 else
               "not converged: an estimate moved by more than its standard error; refine the mesh")
    return [f"mesh check: {m1.n_elem:,} -> {m2.n_elem:,} elements: " + ", ".join(parts) + f"; {verdict}"]
