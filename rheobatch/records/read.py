"""read_record: one call from instrument file(s) to a conditioned Record (docs/records.md)."""
from __future__ import annotations

from numbers import Real
from pathlib import Path

import numpy as np

from ..errors import InputError
from . import conditioning as cond
from .formats import FORMAT_NAMES, detect, resolve
from .parse import SEP_NAME, read_table
from .record import Record, _phase_text
from .units import ROLES, canonical, check_role, factor, split_header

COMPRESSION = ("auto", "negative", "positive")
TARE = ("pre", "end", "fit", "none")
NAN = ("error", "drop")
JOINT = ("auto", "continue", "restart")
MIN_PRE = 10  # pre-contact samples a "pre" tare needs


def read_record(paths, format="auto", columns=None, units=None, compression="auto", tare="pre", contact="auto",
                *, advance="auto", contact_k=cond.K_CONTACT, contact_sustain=cond.SUSTAIN, tare_drift=False,
                nan="error", joint="auto") -> Record:
    """Read a test record (one file, or the files of a split record in time order) into a Record.

    format      auto | bose-wintest | mts-testsuite | csv
    columns     {role: header name or 0-based number}, role time | displacement | force
    units       {role: unit} (overrides the file's units row and header)
    compression auto | negative | positive: the force's sign in compression in the file (auto: the
                sign of its largest excursion while the plate advances)
    advance     auto | negative | positive: the displacement's sign as the plate advances (auto: its
                first movement)
    tare        pre (mean of the pre-contact readings) | end (the end-of-hold reading) | fit (no offset
                applied; the fit makes it a nuisance parameter, with tare_drift a linear drift too) |
                none (the file's zero)
    contact     auto | start (the first sample) | a time [s] on the record's clock
    contact_k, contact_sustain  the contact threshold (k x the pre-contact noise) and the samples in a
                row it needs
    nan         error | drop: rows without a number in a used column
    joint       auto | continue | restart: the clock of a split record's later files (auto detects)
    """
    _choice("record.format", format, FORMAT_NAMES)
    _choice("record.compression", compression, COMPRESSION)
    _choice("record.advance", advance, COMPRESSION)
    _choice("record.tare", tare, TARE)
    _choice("record.nan", nan, NAN)
    _choice("record.joint", joint, JOINT)
    if isinstance(contact, str):
        _choice("record.contact", contact, ("auto", "start"))
    elif isinstance(contact, bool) or not isinstance(contact, Real) or not np.isfinite(contact):
        raise InputError("record.contact", f"must be 'auto', 'start' or a time in seconds (got {contact!r})")
    if isinstance(contact_k, bool) or not isinstance(contact_k, Real) or not contact_k > 0:
        raise InputError("record.contact_k", f"must be a number > 0 (got {contact_k!r})")
    if isinstance(contact_sustain, bool) or not isinstance(contact_sustain, int) or contact_sustain < 1:
        raise InputError("record.contact_sustain", f"must be an integer >= 1 (got {contact_sustain!r})")
    if tare_drift and tare != "fit":
        raise InputError("record.tare_drift", f"a fitted drift needs tare = 'fit' (got tare = {tare!r})")
    for name, d in (("columns", columns), ("units", units)):
        if d is not None and not isinstance(d, dict):
            raise InputError(f"record.{name}", f"must be a table {{role = value}} (got {type(d).__name__})")
    for role, u in (units or {}).items():
        check_role(role, f"record.units.{role}")
        if not isinstance(u, str):
            raise InputError(f"record.units.{role}", f"must be a unit name (got {u!r})")
    plist = [paths] if isinstance(paths, (str, Path)) else list(paths)
    if not plist:
        raise InputError("record", "no record file given")
    notes: list[str] = []
    pieces, raw, raw_units, fmt_name, col_names, unit_names = _load(plist, format, columns, units or {}, nan, notes)
    t, d, F = _join(pieces, joint, notes)
    return _condition(t, d, F, raw, raw_units, plist, fmt_name, col_names, unit_names, compression, advance, tare,
                      tare_drift, contact, float(contact_k), contact_sustain, notes)


def _choice(field, value, allowed):
    if not isinstance(value, str) or value not in allowed:
        raise InputError(field, f"must be one of {', '.join(allowed)} (got {value!r})")


def _load(plist, format, columns, units, nan, notes):
    pieces, raws, first_names = [], [], None
    fmt_seen, col_names, unit_names = None, {}, {}
    for p in plist:
        tab = read_table(p)
        if first_names is not None and [x.lower() for x in tab.names] != [x.lower() for x in first_names]:
            raise InputError("record", f"{tab.name} has other columns ({', '.join(tab.names)}) than "
                                       f"{Path(plist[0]).name} ({', '.join(first_names)}); the files of a split "
                                       "record must share their header")
        first_names = first_names or tab.names
        fmt = detect(tab.names, format, tab.name)
        idx = resolve(tab.names, fmt, columns, tab.name)
        how = "as asked" if format != "auto" else ("matched by its header" if fmt.name != "csv" else
                                                     "no named format matched the header")
        if fmt_seen is None:
            notes.append(f"format: {fmt.label} ({how})")
        elif fmt.name != fmt_seen:
            notes.append(f"format: {tab.name} reads as {fmt.label}")
        fmt_seen = fmt_seen or fmt.name
        notes.append(_file_note(tab))
        notes.extend(tab.notes)
        cols, unit_note = {}, []
        for role in ROLES:
            k = idx[role]
            cu, f, src = _unit(tab, k, role, units)
            cols[role] = tab.data[:, k] * f
            col_names[role] = tab.names[k]
            unit_names[role] = cu
            unit_note.append(f"{role} = {tab.names[k]!r} [{cu}, {src}]")
        notes.append(f"{tab.name}: columns " + "; ".join(unit_note))
        bad = np.flatnonzero(np.isnan(cols["time"]) | np.isnan(cols["displacement"]) | np.isnan(cols["force"]))
        keep = np.ones(len(tab.data), bool)
        if bad.size:
            r = int(bad[0])
            if nan == "error":
                role = next(x for x in ROLES if np.isnan(cols[x][r]))
                raise InputError("record", f"{tab.name} line {tab.line_of_row(r)} has no number for the {role} "
                                           f"(column {tab.names[idx[role]]!r}); remove the row, or read with "
                                           "nan = 'drop'")
            keep[bad] = False
            notes.append(f"{tab.name}: {bad.size} row(s) without a number in a used column dropped (the first at "
                         f"line {tab.line_of_row(r)})")
        segs = list(tab.segments) + [len(tab.data)]
        for a, b in zip(segs[:-1], segs[1:]):
            m = keep[a:b]
            rows = np.arange(a, b)[m]
            label = tab.name if len(segs) == 2 else f"{tab.name} segment {segs.index(a) + 1}"
            pieces.append((label, tab, rows, cols["time"][a:b][m], cols["displacement"][a:b][m],
                           cols["force"][a:b][m]))
        raws.append(tab.data[keep])
    raw = {n: c for n, c in zip(first_names, np.vstack(raws).T)}
    raw_units = {}
    for k, n in enumerate(first_names):
        ru = tab.row_units[k] if tab.row_units else ""
        raw_units[n] = ru or (split_header(n)[1] or "")
    return pieces, raw, raw_units, fmt_seen, col_names, unit_names


def _file_note(tab) -> str:
    dec = "decimal comma" if tab.decimal == "," else "'.' decimals"
    s = f"{tab.name}: {tab.encoding}, {SEP_NAME[tab.sep]}-separated, {dec}, {len(tab.data)} rows"
    if tab.preamble:
        s += f"; a preamble of {len(tab.preamble)} line(s) (first: {tab.preamble[0][:50]!r})"
    if tab.row_units is not None:
        s += "; a units row under the header"
    return s


def _unit(tab, k, role, units):
    """(canonical unit, factor to SI, where it came from) of column k in quantity `role`."""
    name = tab.names[k]
    head = split_header(name)[1]
    row = tab.row_units[k] if tab.row_units else ""
    if role in units:
        cu, f = factor(units[role], role, name, "given")
        return cu, f, "given"
    if row:
        cu, f = factor(row, role, name, f"units row of {tab.name}")
        src = "units row"
        if head and canonical(head, role) not in (None, cu):
            src += f"; the header's {head!r} disagrees, the units row is the instrument's scale"
        return cu, f, src
    if head:
        cu, f = factor(head, role, name, f"header of {tab.name}")
        return cu, f, "header"
    raise InputError(f"record.units.{role}", f"column {name!r} of {tab.name} names no unit (none in the header, "
                                             f"no units row); give one, e.g. units = {{{role} = \"...\"}}")


def _join(pieces, joint, notes):
    ts, ds, Fs = [], [], []
    end = start = None
    for label, tab, rows, t, d, F in pieces:
        back = np.flatnonzero(np.diff(t) < 0)
        if back.size:
            r = int(back[0]) + 1
            raise InputError("record.time", f"time goes backwards at line {tab.line_of_row(int(rows[r]))} of "
                                            f"{tab.name} ({t[r]:.6g} s after {t[r - 1]:.6g} s); a record's time "
                                            "must not decrease (the files of a split record go in time order)")
        if end is not None and len(t):
            dt = float(np.median(np.diff(t))) if len(t) > 1 else float(np.median(np.diff(ts[-1])))
            t0 = float(t[0])
            restart = joint == "restart" or (joint == "auto" and t0 <= end and abs(t0) <= 2 * dt)
            if restart and joint == "auto" and abs(start) > 2 * dt:
                raise InputError("record.time", f"{label} starts at {t0:.6g} s, before the record so far "
                                                f"({start:.6g}..{end:.6g} s, which does not start at zero): the "
                                                "files are out of order, or the clock restarts; give them in time "
                                                "order, or joint = 'restart'")
            if restart:
                shift = end + dt - t0
                t = t + shift
                notes.append(f"joint: {label}'s clock restarts (its first time {t0:.6g} s, the record so far ends "
                             f"at {end:.6g} s): shifted by {shift:.6g} s, assuming one sample interval "
                             f"({dt:.6g} s) between them")
            elif t0 < end:
                raise InputError("record.time", f"{label} starts at {t0:.6g} s, before the record so far ends "
                                                f"({end:.6g} s), and its clock does not restart from zero; give "
                                                "the files in time order (or joint = 'restart')")
            else:
                gap = t0 - end
                notes.append(f"joint: {label} continues the clock (a gap of {gap:.6g} s at the joint)")
        ts.append(t), ds.append(d), Fs.append(F)
        start = float(ts[0][0]) if start is None and len(ts[0]) else start
        end = float(t[-1]) if len(t) else end
    t, d, F = np.concatenate(ts), np.concatenate(ds), np.concatenate(Fs)
    if len(t) < 2 * MIN_PRE:
        raise InputError("record", f"{pieces[0][1].name} has {len(t)} data rows; a record needs at least "
                                   f"{2 * MIN_PRE}")
    return t, d, F


def _condition(t, d, F, raw, raw_units, plist, fmt, col_names, unit_names, compression, advance, tare, tare_drift,
               contact, k, sustain, notes) -> Record:
    file = Path(plist[0]).name if len(plist) == 1 else f"{Path(plist[0]).name} (+{len(plist) - 1})"
    samp = cond.sampling(t)
    notes.append(samp.text())
    ph0, _ = cond.phases(t, d, samp.dt_median)
    if advance == "auto":
        adv = cond.direction(ph0)
        if adv == 0:
            raise InputError("record.columns.displacement", f"the displacement of {file} "
                                                            f"({col_names['displacement']!r}) never moves; a "
                                                            "compression record needs the plate's movement")
        how = "auto: the plate's first movement"
    else:
        adv, how = (1 if advance == "positive" else -1), "given"
    notes.append(f"displacement: the plate advances as {col_names['displacement']!r} "
                 f"{'grows' if adv > 0 else 'falls'} ({how})")
    dc = adv * d
    ph = ph0 if adv > 0 else cond.flipped(ph0)
    if compression == "auto":
        sgn, exc, at = cond.force_sign(F, ph, k, file)
        notes.append(f"compression: {'positive' if sgn > 0 else 'negative'} in the file (auto: the force's largest "
                     f"excursion while the plate advances is {exc:+.4g} N, at {t[at]:.4g} s)")
    else:
        sgn = 1 if compression == "positive" else -1
        notes.append(f"compression: {compression} in the file (given)")
    Fc = sgn * F
    cinfo = None
    if contact == "auto":
        cinfo = cond.find_contact(t, Fc, ph, k, sustain, file)
        ic = cinfo.index
        notes.append(f"contact: at {t[ic]:.6g} s on the record's clock (sample {ic}): the force first stays above "
                     f"{cinfo.baseline + k * cinfo.noise:.4g} N (the pre-contact level {cinfo.baseline:.4g} N + k = "
                     f"{k:g} x its noise {cinfo.noise:.3g} N, {sustain} samples in a row) at "
                     f"{t[cinfo.threshold_index]:.6g} s, walked back to the last sample within one sd of the "
                     "pre-contact level")
        drift = cinfo.slope * t[ic]
        if cinfo.n_pre >= cond.LINE_MIN and abs(drift) > cinfo.noise:
            notes.append(f"contact: the pre-contact readings drift by {cinfo.slope:+.3g} N/s ({drift:+.3g} N over "
                         f"the {t[ic] - t[0]:.4g} s before contact, {abs(drift) / cinfo.noise:.2g} x their noise); "
                         "the contact threshold follows the drift")
        if cinfo.dip:
            a, b = cinfo.dip[2]
            notes.append(f"contact: a dip {cinfo.dip[0]:.3g} N below the pre-contact level at {cinfo.dip[1]:.6g} s "
                         f"({t[a]:.6g}..{t[b - 1]:.6g} s, {b - a} samples), as a meniscus makes: not contact, and "
                         "left out of the baseline and the tare")
    elif contact == "start":
        ic = 0
        notes.append("contact: the first sample (given)")
    else:
        if not t[0] <= contact <= t[-1]:
            raise InputError("record.contact", f"{contact:g} s is outside the record's time {t[0]:.6g}..{t[-1]:.6g} s")
        ic = int(np.searchsorted(t, contact))
        notes.append(f"contact: at {t[ic]:.6g} s (given {contact:g} s; sample {ic})")
    pre_level, n_pre, noise = _pre_level(t, Fc, ic, cinfo)
    hold = cond.end_of_hold(ph, ic)
    end_level = None
    if hold is not None:
        a, b = cond.hold_tail(hold)
        end_level = float(np.mean(Fc[a:b]))
    offset = _tare(tare, pre_level, n_pre, end_level, ic, hold, t, file, notes, tare_drift)
    if pre_level is not None and end_level is not None:
        peak = float(np.max(Fc[ic:]) - (pre_level if tare != "end" else end_level))
        diff = end_level - pre_level
        notes.append(f"tare: the end-of-hold level differs from the pre-contact level by {diff:+.4g} N "
                     f"({100 * diff / peak:+.3g} % of the peak force): load-cell drift, or a residual force in "
                     "the body" if peak > 0 else f"tare: the end-of-hold level differs by {diff:+.4g} N")
    phases_c = [p.shifted(ic, float(t[ic]), float(dc[ic])) for p in ph]
    notes.append("phases: " + "; ".join(_phase_text(p) for p in phases_c))
    if ic:
        notes.append(f"time shifted by {-t[ic]:+.6g} s and displacement by {-dc[ic]:+.6g} m to start at contact; "
                     f"the {ic} samples before contact stay in t_record and raw")
    Fr = Fc[ic:]
    return Record(t=t[ic:] - t[ic], d=dc[ic:] - dc[ic], F=Fr - offset, F_raw=Fr.copy(), t_record=t, raw=raw,
                  raw_units=raw_units, files=[str(p) for p in plist], format=fmt, columns=col_names,
                  units=unit_names, compression=sgn, advance=adv, tare=tare, tare_offset=offset, tare_pre=pre_level,
                  tare_end=end_level, tare_drift=bool(tare_drift), contact=cinfo, contact_index=ic,
                  t_contact=float(t[ic]), d_contact=float(dc[ic]), noise_F=noise, sampling=samp, phases=phases_c,
                  notes=notes, d_record=dc, F_record=Fc)


def _pre_level(t, Fc, ic, cinfo):
    """(mean of the pre-contact readings within 4 sigma of their level line, readings used,
    noise) or (None, 0, 0) where there are fewer than MIN_PRE."""
    if ic < MIN_PRE:
        return None, 0, 0.0
    pre = Fc[:ic]
    if cinfo:
        base = cinfo.baseline + cinfo.slope * (t[:ic] - t[cinfo.index])
        s = cinfo.noise
    else:
        b, s = cond.level(pre)
        base = np.full(ic, b)
    mask = np.abs(pre - base) <= 4 * s if s > 0 else np.ones(ic, bool)
    if cinfo and cinfo.dip:
        mask[cinfo.dip[2][0]:cinfo.dip[2][1]] = False
    keep = pre[mask]
    if len(keep) < MIN_PRE:
        keep = pre
    return float(np.mean(keep)), len(keep), float(s if cinfo else cond.level(keep)[1])


def _tare(tare, pre_level, n_pre, end_level, ic, hold, t, file, notes, drift):
    if tare == "pre":
        if pre_level is None:
            raise InputError("record.tare", f"'pre' needs at least {MIN_PRE} readings before contact ({file} has "
                                            f"{ic}); use tare = 'end', 'fit' or 'none'")
        which = f"{n_pre} of the {ic}" if n_pre < ic else f"the {ic}"
        notes.append(f"tare: pre, the mean of {which} readings before contact ({pre_level:+.4g} N), subtracted"
                     + (f" (the {ic - n_pre} in a dip or more than 4 sigma off their level left out)"
                        if n_pre < ic else ""))
        return pre_level
    if tare == "end":
        if end_level is None:
            raise InputError("record.tare", f"'end' needs a hold after contact; the displacement of {file} is "
                                            "never held there; use tare = 'pre', 'fit' or 'none'")
        a, b = cond.hold_tail(hold)
        notes.append(f"tare: end, the mean of the last {b - a} readings of the hold ({t[a]:.6g}..{t[b - 1]:.6g} s "
                     f"on the record's clock, {end_level:+.4g} N), subtracted: this assumes the body relaxes fully")
        return end_level
    if tare == "fit":
        start = f"{pre_level:+.4g} N (the pre-contact level)" if pre_level is not None else "0 N"
        what = "the offset and a linear drift" if drift else "the offset"
        notes.append(f"tare: fit, no offset subtracted; the fit makes {what} nuisance parameter(s), starting from "
                     f"{start}")
        return 0.0
    notes.append("tare: none, the file's zero is kept")
    return 0.0
