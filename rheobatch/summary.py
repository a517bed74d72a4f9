"""The state of a sweep folder: chunks done, rows by status, failure reasons, error quantiles.

`summarize(DIR)` reads DIR/spec.json and the finished chunks DIR/results/chunk-NNNNN.parquet
that the sweep's manifest vouches for (each written atomically and recorded with its size and
sha256; any other file in results/ is counted as skipped, not read).  It therefore works
while the sweep runs, and on an interrupted one.  A spec.json whose counts do not match its
digest (edited by hand) is refused.  `format_summary(s)` renders the result as terminal lines.

Errors are the sweep's relative errors, as fractions: err_E, err_c1, err_c2, err_gamma for
the closed-form estimator (rows with status ok) and fit_err_* for model updating (rows with
fit_status ok), grouped by noise level (noise_force_rel, noise_force_abs [N],
noise_disp_abs [m], sample_every).
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

from .columns import NOISE_COLUMNS, NOISE_DEFAULTS, PARAMS
from .errors import InputError
# statuses in the order a reader expects them; any other status follows, alphabetically
STATUS_ORDER = ("ok", "implausible", "not identifiable", "failed")
QUANTILES = {"p05": 0.05, "median": 0.5, "p95": 0.95}
TOP_REASONS = 5
# numbers inside a reason ("got 0.6", "alpha t_p = 8.57"): reasons that differ only in them are one
# reason.  Digits inside a name (c1, lambda2, chunk-00001) are part of the name, not a number.
_NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?!\w)")


def _spec_of(folder: Path) -> dict:
    """spec.json of a sweep folder, or an InputError that says what the folder is instead."""
    if not folder.exists():
        raise InputError("DIR", f"{folder} does not exist (give a folder written by rheobatch sweep)")
    if not folder.is_dir():
        raise InputError("DIR", f"{folder} is a file, not a sweep folder")
    for marker, kind in (("run.json", "a simulate folder"), ("rheobatch.json", "a report or VTU folder")):
        if (folder / marker).is_file() and not (folder / "spec.json").exists():
            raise InputError("DIR", f"{folder} is {kind}, not a sweep folder (need spec.json from rheobatch sweep)")
    try:
        spec = json.loads((folder / "spec.json").read_text())
    except FileNotFoundError:
        raise InputError("DIR", f"{folder} is not a sweep folder (no spec.json from rheobatch sweep)") from None
    except (OSError, ValueError) as e:
        raise InputError("DIR", f"{folder}/spec.json cannot be read ({type(e).__name__})") from None
    sig = spec.get("rheobatch") if isinstance(spec, dict) else None
    kind = sig.get("kind") if isinstance(sig, dict) else None
    if kind == "accuracy":
        raise InputError("DIR", f"{folder} is an accuracy study, not a sweep (see rheobatch report {folder})")
    if kind != "sweep":
        raise InputError("DIR", f"{folder} is not a sweep folder (spec.json has no rheobatch sweep signature)")
    for key in ("n_points", "chunk"):
        v = spec.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or v < (0 if key == "n_points" else 1):
            raise InputError("DIR", f"{folder}/spec.json: {key} must be an integer (got {v!r})")
    rec = spec.get("resolved")
    if isinstance(rec, dict):  # what the sweep ran: its counts must be the ones its digest vouches for
        from .sweep.spec import _hash
        grid, study = rec.get("grid") or {}, rec.get("study") or {}
        if _hash(rec) != spec.get("digest") or grid.get("n_points") != spec["n_points"] or \
                study.get("chunk") != spec["chunk"]:
            raise InputError("DIR", f"{folder}/spec.json does not match its digest (n_points, chunk or the spec were "
                             "edited by hand); rheobatch reads only what it wrote: rerun the sweep")
    return spec


def _finished_chunks(folder: Path, n_chunks: int, digest: str | None, read: bool = True):
    from .sweep.chunks import trusted_chunks
    return trusted_chunks(folder, n_chunks, digest, read=read)


def _wanted(names: list[str]) -> list[str]:
    keep = {"point", "status", "error", "fit_status", "fit_error", *NOISE_COLUMNS}
    return [c for c in names if c in keep or c.startswith(("err_", "fit_err_"))]


def _read_chunks(chunks: list[tuple[int, bytes]], folder: Path):
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq
    frames = []
    for _, p, data in chunks:  # checked against the manifest (rheobatch 0.2's folders have none)
        try:
            f = pq.ParquetFile(pa.BufferReader(data))
            frames.append(f.read(columns=_wanted(f.schema_arrow.names)).to_pandas())
        except (OSError, ValueError) as e:
            first = str(e).splitlines()[0][:120] if str(e) else ""
            raise InputError("DIR", f"{p} cannot be read ({type(e).__name__}: {first})") from None
    if not frames:
        return pd.DataFrame({c: [] for c in ("point", "status", "error")})
    return pd.concat(frames, ignore_index=True)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _pattern(texts: list[str]) -> str:
    """One text for reasons that differ only in their numbers: numbers that vary become '#'."""
    parts = [_NUMBER.split(t) for t in texts]
    nums = [_NUMBER.findall(t) for t in texts]
    out = parts[0][0]
    for i, piece in enumerate(parts[0][1:]):
        vals = {n[i] for n in nums}
        out += (vals.pop() if len(vals) == 1 else "#") + piece
    return out


def _reasons(status, reason) -> tuple[list[dict], int]:
    """Non-ok rows grouped by (status, reason with its numbers masked), most common first."""
    groups: dict[tuple, list] = {}
    for s, r in zip(status, reason):
        if s == "ok":
            continue
        r = _one_line(r) or "(no reason recorded)"
        groups.setdefault((s, _NUMBER.sub("#", r)), []).append(r)
    out = [{"status": s, "reason": _pattern(sorted(set(rs))), "count": len(rs)} for (s, _), rs in groups.items()]
    out.sort(key=lambda g: (-g["count"], g["status"], g["reason"]))
    return out, len(out)


def _status_counts(status) -> dict:
    counts: dict[str, int] = {}
    for s in status:
        counts[s] = counts.get(s, 0) + 1
    order = [s for s in STATUS_ORDER if s in counts] + sorted(s for s in counts if s not in STATUS_ORDER)
    return {s: counts[s] for s in order}


def _number(v):
    return None if v is None or not math.isfinite(v) else float(v)


def _error_table(df, ok, columns: dict) -> list[dict]:
    """Quantiles of each relative-error column over the ok rows, per noise level."""
    import numpy as np
    table = []
    sel = df[ok]
    if sel.empty or not columns:
        return table
    for level, g in sel.groupby(list(NOISE_COLUMNS), sort=True):
        lv = dict(zip(NOISE_COLUMNS, level))
        for param, col in columns.items():
            v = g[col].to_numpy(dtype=float)
            v = v[np.isfinite(v)]
            row = {**{k: (int(x) if k == "sample_every" else float(x)) for k, x in lv.items()},
                   "parameter": param, "n": int(v.size)}
            for name, q in QUANTILES.items():
                row[name] = _number(float(np.quantile(v, q))) if v.size else None
            row["max_abs"] = _number(float(np.max(np.abs(v)))) if v.size else None
            table.append(row)
    return table


def _method(df, status_col: str, reason_col: str, err_cols: dict) -> dict:
    status = df[status_col].tolist()
    reasons, n_reasons = _reasons(status, df[reason_col].tolist())
    return {"rows": len(df), "status": _status_counts(status), "reasons": reasons, "n_reasons": n_reasons,
            "errors": _error_table(df, df[status_col] == "ok", err_cols)}


def _staging(folder: Path, digest: str | None) -> dict | None:
    """A sweep --overwrite runs in .DIR.overwrite-<digest> beside DIR until it is complete."""
    for p in sorted(folder.parent.glob(f".{folder.name}.overwrite-*")):
        try:
            spec = json.loads((p / "spec.json").read_text())
            n_chunks = math.ceil(spec["n_points"] / spec["chunk"])
        except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError):
            continue
        return {"folder": str(p), "chunks_done": len(_finished_chunks(p, n_chunks, None, read=False)[0]),
                "chunks_total": n_chunks, "same_spec": spec.get("digest") == digest}
    return None


def summarize(folder) -> dict:
    """The state of the sweep in `folder` (also while it runs), as a JSON-ready dict.

    Keys: folder, name, chunks_done, chunks_total, points_done, points_total, rows, complete, skipped,
    methods ({"closed-form": ..., "fit": ...}, each with rows, status counts, grouped failure
    reasons and error quantiles per noise level), staging (a replacement sweep in progress).
    Errors are relative, as fractions (dimensionless); noise levels are noise_force_rel
    (fraction), noise_force_abs [N], noise_disp_abs [m] and sample_every (samples).
    Raises InputError("DIR", ...) when `folder` is not a sweep folder."""
    folder = Path(folder)
    spec = _spec_of(folder)
    n_points, chunk = spec["n_points"], spec["chunk"]
    n_chunks = math.ceil(n_points / chunk)
    try:
        chunks, skipped = _finished_chunks(folder, n_chunks, spec.get("digest"))
    except FileNotFoundError:  # the folder was swapped by a finishing sweep --overwrite
        raise InputError("DIR", f"{folder} changed while it was read; run summary again") from None
    df = _read_chunks(chunks, folder)
    for c, v in NOISE_DEFAULTS.items():
        if c not in df:
            df[c] = v
    for c in ("status", "error"):
        df[c] = df[c].fillna("").astype(str) if c in df else ""
    points_done = sum(min(n_points, (k + 1) * chunk) - k * chunk for k, _, _ in chunks)
    methods_run = (spec.get("spec", {}).get("identify", {}) or {}).get("methods", ["closed-form"])
    methods = {}
    if "closed-form" in methods_run or "fit_status" not in df:
        methods["closed-form"] = _method(df, "status", "error", {p: f"err_{p}" for p in PARAMS if f"err_{p}" in df})
    if "fit_status" in df:
        # a row whose simulation failed has no fit: it counts as failed, with the simulation's reason
        fs = df["fit_status"].fillna("").astype(str)
        no_fit = fs == ""
        df["_fit_status"] = fs.where(~no_fit, "failed")
        df["_fit_reason"] = df["fit_error"].fillna("").astype(str).where(~no_fit, df["error"]) \
            if "fit_error" in df else df["error"]
        err = {c[len("fit_err_"):]: c for c in df.columns if c.startswith("fit_err_")}
        methods["fit"] = _method(df, "_fit_status", "_fit_reason", err)
    return {"folder": str(folder), "name": spec.get("name", ""), "chunks_done": len(chunks),
            "chunks_total": n_chunks, "points_done": points_done, "points_total": n_points, "rows": len(df),
            "complete": len(chunks) == n_chunks, "methods": methods, "staging": _staging(folder, spec.get("digest")),
            "skipped": skipped}


# ------------------------------------------------------------------ terminal lines
def _fit_width(line: str, width: int) -> str:
    return line if len(line) <= width else line[:width - 3] + "..."


def _g(x) -> str:
    return "-" if x is None else f"{x:g}"


def _e(x) -> str:
    return "-" if x is None else f"{x:.2e}"


def format_summary(s: dict, width: int = 100) -> list[str]:
    """The lines `rheobatch summary` prints for a summarize() result; failure reasons are
    cut to `width` characters (one line each)."""
    lines = []
    state = "complete" if s["complete"] else "incomplete (running, or interrupted: rerun the sweep to resume)"
    lines.append(f"sweep {s['name']}: {s['chunks_done']} of {s['chunks_total']} chunks done "
                 f"({s['points_done']} of {s['points_total']} points), "
                 f"{s['rows']} rows; {state}")
    if s.get("skipped"):
        n = s["skipped"]
        lines.append(f"{n} entr{'y' if n == 1 else 'ies'} in results/ not read: not a chunk this sweep's manifest "
                     "vouches for (a stray, damaged or replaced file)")
    st = s.get("staging")
    if st:
        which = "this spec" if st["same_spec"] else "another spec"
        lines.append(f"replacement (sweep --overwrite, {which}) in {st['folder']}: {st['chunks_done']} of "
                     f"{st['chunks_total']} chunks done; it replaces this folder when complete")
    for name, m in s["methods"].items():
        total = m["rows"]
        counts = ", ".join(f"{n} {k} ({100 * n / total:.1f}%)" for k, n in m["status"].items()) if total else "no rows"
        lines.append(f"{name}: {counts}")
    for name, m in s["methods"].items():
        if not m["reasons"]:
            continue
        lines.append("")
        n_bad = sum(g["count"] for g in m["reasons"])
        lines.append(f"{name} failure reasons ({n_bad} rows, {m['n_reasons']} distinct):")
        for g in m["reasons"][:TOP_REASONS]:
            lines.append(_fit_width(f"{g['count']:>7}  {g['status']}: {g['reason']}", width))
        rest = m["reasons"][TOP_REASONS:]
        if rest:
            lines.append(f"{'':>7}  ... and {len(rest)} more reasons ({sum(g['count'] for g in rest)} rows)")
    for name, m in s["methods"].items():
        if not m["errors"]:
            continue
        lines.append("")
        lines.append(f"{name} relative errors (fractions) of the ok rows, by noise level:")
        lines.append(f"{'force_rel':>9} {'force_abs[N]':>12} {'disp_abs[m]':>11} {'every':>5}  {'param':<8}"
                     f"{'n':>7} {'p05':>10} {'median':>10} {'p95':>10} {'max|err|':>10}")
        for r in m["errors"]:
            lines.append(f"{_g(r['noise_force_rel']):>9} {_g(r['noise_force_abs']):>12} {_g(r['noise_disp_abs']):>11} "
                         f"{r['sample_every']:>5}  {r['parameter']:<8}{r['n']:>7} {_e(r['p05']):>10} "
                         f"{_e(r['median']):>10} {_e(r['p95']):>10} {_e(r['max_abs']):>10}")
    return lines
