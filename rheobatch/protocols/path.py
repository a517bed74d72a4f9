"""From the scene's protocol keys to a Table: the plate path of a table or a record (simplified
where it is noisy), the force table after it, and the phases named.

Simplification.  A record's displacement channel carries sensor noise, and a plate that
followed it sample by sample would move at a noise velocity (at 100 Hz, 1 um of noise is a
velocity of 1.4e-4 m/s, as fast as a typical ramp), which a body with any viscosity turns
into force spikes.  So a noisy path is replaced by few linear pieces with knots at sample
times, within `tolerance` of every sample (top-down: the farthest sample from the least-squares
spline becomes a knot, until none is farther than the tolerance; simplify).
tolerance = "auto": noise_factor(n) x the channel's white-noise level (from its second
differences; about 5 for a thousand samples), none for
a table of fewer than MIN_NOISE_ROWS rows (a designed protocol: every row is a vertex).

Phases.  Named by rheobatch.records.conditioning.phases (advancing, held, retracting), run on
the record's samples or, for a short table, on the path sampled densely; each piece takes the
kind of the phase its midpoint lies in.  Force pieces are loading, creep (constant force) or
unloading.  A kind that occurs more than once is numbered ("advancing 2").
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..records import conditioning as cond
from .table import CONTACT, Table, check_rows, rows_of



def noise_factor(n: int) -> float:
    """The tolerance of "auto" in units of the noise sd: the largest of n Gaussian samples is
    about sqrt(2 ln n) sd from the mean (3.8 for 1,200 samples, 4.6 for 38,000), so a band
    narrower than that breaks at every outlier; 1.5 sd more leaves room for the line itself."""
    return math.sqrt(2 * math.log(max(n, 2))) + 1.5


MIN_NOISE_ROWS = 50  # fewer rows: a designed table, followed exactly
DENSE = 2000  # points the path of a short table is sampled at to name its phases


def from_protocol(pr: dict, given: dict, base_dir=None, record=None) -> Table | None:
    """The Table of a resolved protocol section (None for push / keep / release).  given: the
    keys the scene set (to refuse push / keep / release keys alongside a table); record: the
    scene's Record (rheobatch.records), for displacement = "record"."""
    disp, force = pr.get("displacement"), pr.get("force")
    if disp is None and force is None:
        if pr.get("contact") not in (None, "unilateral") or pr.get("path_tolerance") not in (None, "auto"):
            k = "contact" if pr.get("contact") not in (None, "unilateral") else "path_tolerance"
            raise InputError(f"protocol.{k}", "applies to a protocol.displacement or protocol.force table")
        return None
    for k in ("depth", "t_push", "t_keep", "t_release"):
        if given.get(k) is not None:
            what = "protocol.displacement" if disp is not None else "protocol.force"
            raise InputError(f"protocol.{k}", f"describes push / keep / release; it cannot be combined with {what}")
    contact = pr.get("contact") or "unilateral"
    if contact not in CONTACT:  # pragma: no cover - the schema checks the choice
        raise InputError("protocol.contact", f"must be 'unilateral' or 'bilateral' (got {contact!r})")
    notes: list[str] = []
    pieces: list[tuple] = []  # (t0, t1, control, start, end)
    samples = []
    sources = []
    exact = True
    t_end = 0.0
    if disp is not None:
        t, d, source, samp = _displacement_rows(disp, record, base_dir, notes)
        tol = _tolerance(pr.get("path_tolerance", "auto"), d, "protocol.path_tolerance")
        keep, dv = simplify(t, d, tol, fixed_start=record is not None and record.t[0] > 0)
        if len(keep) < len(t):
            exact = False
            d0 = float(dv[0])
            if d0 != 0.0:
                notes.append(f"contact displacement: the path's least-squares start, {1e6 * d0:+.3g} um from the "
                             "reading at contact (one noisy sample); displacements are from there")
            samp_d = d - d0
            dev = float(np.max(np.abs(np.interp(t, t[keep], dv - d0) - samp_d)))
            notes.append(f"plate path: the {len(t):,} samples of the displacement followed by {len(keep) - 1} linear "
                         f"piece(s) (tolerance {1e6 * tol:.3g} um, {noise_factor(len(t)):.2g} x its noise; the "
                         f"least-squares vertices lie within {1e6 * dev:.3g} um of every sample), so the plate does "
                         "not move at the noise's velocity")
            d = samp_d.copy()
            d[keep] = dv - d0
        for a, b in zip(keep[:-1], keep[1:]):
            pieces.append((t[a], t[b], "d", d[a], d[b]))
        samples.append(samp)
        sources.append(source)
        t_end = float(t[-1])
    if force is not None:
        t, F, source = rows_of(force, "protocol.force", "force", base_dir)
        check_rows(t, F, "protocol.force", "force", t_end)
        tol = _tolerance("auto", F, "protocol.force")
        keep, fv = simplify(t, F, tol)
        if len(keep) < len(t):
            exact = False
            F = F.copy()
            F[keep] = fv
            notes.append(f"force path: {len(t):,} rows followed by {len(keep) - 1} linear piece(s) within {tol:.3g} N "
                         f"({noise_factor(len(t)):.2g} x its noise)")
        if F[0] > 0:
            notes.append(f"force control from t = {t[0]:g} s: a step to {F[0]:g} N there")
        for a, b in zip(keep[:-1], keep[1:]):
            pieces.append((t[a], t[b], "F", F[a], F[b]))
        samples.append(t[1:] if disp is not None else t)
        sources.append(source)
    tt = np.array([p[0] for p in pieces] + [pieces[-1][1]])
    control = tuple(p[2] for p in pieces)
    start = np.array([p[3] for p in pieces])
    end = np.array([p[4] for p in pieces])
    names = _names(tt, control, start, end, disp, samples[0] if disp is not None else None, record)
    tab = Table(t=tt, control=control, start=start, end=end, names=names, samples=np.concatenate(samples),
                contact=contact, source=" + ".join(sources), exact=exact, notes=tuple(notes), record=record)
    return tab


def _displacement_rows(disp, record, base_dir, notes):
    if isinstance(disp, str) and disp == "record":
        if record is None:
            raise InputError("protocol.displacement", "'record' needs a [record] table with the record's files")
        t, d = np.asarray(record.t, float), np.asarray(record.d, float)
        if t[0] > 0:  # the contact refined between samples (experiment.refined): it is t = 0, d = 0
            t, d = np.concatenate([[0.0], t]), np.concatenate([[0.0], d])
        keep = np.concatenate([[True], np.diff(t) > 0])
        if not keep.all():
            notes.append(f"plate path: {int((~keep).sum())} sample(s) at a repeated time left out")
            t, d = t[keep], d[keep]
        check_rows(t, d, "protocol.displacement", "displacement")
        return t, d, "the record's displacement", t
    t, d, source = rows_of(disp, "protocol.displacement", "displacement", base_dir)
    check_rows(t, d, "protocol.displacement", "displacement")
    return t, d, source, t


def _tolerance(value, y: np.ndarray, fld: str) -> float:
    if value == "auto" or value is None:
        if len(y) < MIN_NOISE_ROWS:
            return 0.0
        return noise_factor(len(y)) * cond.noise_of_second_difference(y)
    v = float(value)
    if not (math.isfinite(v) and v >= 0):  # pragma: no cover - the schema checks the bound
        raise InputError(fld, f"must be 'auto' or a number >= 0 (got {value!r})")
    return v


def simplify(t: np.ndarray, y: np.ndarray, tol: float, fixed_start: bool = False) -> tuple:
    """(vertex indices, vertex values) of a linear path through noisy samples: the knots by
    Ramer-Douglas-Peucker (a piece whose chord passes farther than tol from one of its samples
    is split at the farthest: a kink, such as a ramp's end, is the farthest point of the chord
    that spans it, so the knots fall on the kinks, to a sample), the values by least squares
    (refit: a hold's level carries the noise / sqrt(its samples), not the tolerance).  The
    first and last samples are knots; fixed_start: the first value stays y[0]; tol = 0: every
    row, as given."""
    n = len(t)
    if tol <= 0 or n <= 2:
        return np.arange(n), np.asarray(y, float).copy()
    keep = [0, n - 1]
    stack = [(0, n - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        chord = y[a] + (y[b] - y[a]) * (t[a + 1:b] - t[a]) / (t[b] - t[a])
        r = np.abs(y[a + 1:b] - chord)
        j = int(np.argmax(r))
        if r[j] > tol:
            m = a + 1 + j
            keep.append(m)
            stack += [(a, m), (m, b)]
    keep = np.array(sorted(keep))
    return keep, refit(t, y, keep, fixed_start)


def refit(t: np.ndarray, y: np.ndarray, keep: np.ndarray, fixed_start: bool = False) -> np.ndarray:
    """The vertex values of the linear spline with knots t[keep] that fits the samples best
    (least squares): within the noise / sqrt(samples per piece) of the truth.  The first
    vertex is fitted too (the record's displacement at contact is one noisy reading, and the
    path's own start is the better estimate of it), unless fixed_start."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve
    knots = t[keep]
    j = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
    w = (t - knots[j]) / (knots[j + 1] - knots[j])
    n, K = len(t), len(knots)
    rows = np.concatenate([np.arange(n), np.arange(n)])
    A = sp.csr_matrix((np.concatenate([1 - w, w]), (rows, np.concatenate([j, j + 1]))), shape=(n, K))
    if fixed_start:  # a contact placed between samples: its displacement is 0 by construction
        B = A[:, 1:]
        return np.concatenate([[0.0], np.atleast_1d(spsolve((B.T @ B).tocsc(), B.T @ y))])
    return np.atleast_1d(spsolve((A.T @ A).tocsc(), A.T @ y))


def _names(t, control, start, end, disp, samples, record) -> tuple:
    """The phase name of each piece."""
    n = len(control)
    kinds = [""] * n
    d_pieces = [k for k in range(n) if control[k] == "d"]
    if d_pieces:
        if record is not None and isinstance(disp, str) and disp == "record":
            ts, ds = np.asarray(record.t, float), np.asarray(record.d, float)
        elif samples is not None and len(samples) >= MIN_NOISE_ROWS:
            ts = samples
            ds = np.interp(ts, t[: d_pieces[-1] + 2], np.append(start[d_pieces], end[d_pieces[-1]]))
        else:
            ts, ds = _dense(t, start, end, d_pieces)
        phases, _ = cond.phases(ts, ds)
        runs = [(p.kind, p.t0, p.t1) for p in phases]
        ordinal = _ordinals([r[0] for r in runs])
        for k in d_pieces:
            mid = 0.5 * (t[k] + t[k + 1])
            j = next((i for i, r in enumerate(runs) if r[1] <= mid <= r[2]),
                     int(np.argmin([min(abs(mid - r[1]), abs(mid - r[2])) for r in runs])))
            kinds[k] = ordinal[j]
    f_pieces = [k for k in range(n) if control[k] == "F"]
    if f_pieces:
        rates = np.array([(end[k] - start[k]) / (t[k + 1] - t[k]) for k in f_pieces])
        top = max(float(np.max(np.abs(rates))), 1e-300)
        labels = ["creep" if abs(r) <= 1e-9 * top else ("loading" if r > 0 else "unloading") for r in rates]
        runs = [labels[0]]
        for a, b in zip(labels[:-1], labels[1:]):
            if b != a:
                runs.append(b)
        ordinal = _ordinals(runs)
        r = 0
        for i, k in enumerate(f_pieces):
            if i > 0 and labels[i] != labels[i - 1]:
                r += 1
            kinds[k] = ordinal[r]
    return tuple(kinds)


def _ordinals(kinds: list[str]) -> list[str]:
    """Kind names, numbered where a kind occurs more than once."""
    count = {k: kinds.count(k) for k in kinds}
    seen: dict = {}
    out = []
    for k in kinds:
        seen[k] = seen.get(k, 0) + 1
        out.append(k if count[k] == 1 else f"{k} {seen[k]}")
    return out


def _dense(t, start, end, pieces):
    """The displacement path sampled densely (at least 10 points per piece), for naming phases."""
    T = t[pieces[-1] + 1] - t[pieces[0]]
    ts, ds = [], []
    for k in pieces:
        m = max(10, int(math.ceil(DENSE * (t[k + 1] - t[k]) / T)))
        s = np.linspace(t[k], t[k + 1], m, endpoint=False)
        ts.append(s)
        ds.append(start[k] + (end[k] - start[k]) * (s - t[k]) / (t[k + 1] - t[k]))
    k = pieces[-1]
    return np.concatenate(ts + [[t[k + 1]]]), np.concatenate(ds + [[end[k]]])
