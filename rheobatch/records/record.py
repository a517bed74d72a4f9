"""The Record: a test record as clean SI arrays from contact on, and every choice made reading it."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .conditioning import Contact, Phase, Sampling, interpolation_bound


@dataclass(frozen=True)
class Uniform:
    """The record interpolated (linearly) onto a uniform grid, with the interpolation error."""
    t: np.ndarray  # s
    d: np.ndarray  # m
    F: np.ndarray  # N
    dt: float  # s
    err_d: float  # m, bound on |interpolated - true| between samples (module conditioning)
    err_F: float  # N

    def text(self) -> str:
        return (f"uniform grid: dt = {self.dt:.6g} s, {len(self.t)} points; linear-interpolation error bound "
                f"{self.err_d:.3g} m in displacement, {self.err_F:.3g} N in force (h^2/8 |y''| from the samples, "
                "so it includes their noise)")


@dataclass
class Record:
    """A compression test record in SI from contact on: t[0] = 0, d[0] = 0.

    t  [s]  the record's own sample times (uneven where the logger jitters)
    d  [m]  the plate's displacement into the specimen, compression positive
    F  [N]  the force on the plate, compression positive, tared as `tare` says
    F_raw [N]  the same force before the tare (what tare = "fit" fits an offset to)
    t_record [s]  every sample's time on the record's clock (files joined), before contact too
    raw  every column of the file(s) as written (file units), before contact too
    notes  every choice made, one sentence each
    """
    t: np.ndarray
    d: np.ndarray
    F: np.ndarray
    F_raw: np.ndarray
    t_record: np.ndarray
    raw: dict
    raw_units: dict
    files: list
    format: str
    columns: dict  # role -> column name
    units: dict  # role -> canonical unit
    compression: int  # the file's force sign that means compression (+1 / -1)
    advance: int  # the file's displacement sign that means advancing (+1 / -1)
    tare: str  # pre | end | fit | none
    tare_offset: float  # N, subtracted from F_raw to give F
    tare_pre: float | None  # N, the pre-contact level (compression positive), if there is one
    tare_end: float | None  # N, the end-of-hold level, if there is a hold
    tare_drift: bool  # tare = "fit" with a linear drift as well
    contact: Contact | None
    contact_index: int  # the sample of t_record / raw that is t = 0
    t_contact: float  # s on the record's clock
    d_contact: float  # m, the (sign-corrected) displacement reading at contact
    noise_F: float  # N, pre-contact force noise sd (0 if there is no pre-contact segment)
    sampling: Sampling
    phases: list  # [Phase], times from contact
    notes: list = field(default_factory=list)
    d_record: np.ndarray | None = field(default=None, repr=False)  # m, every sample (as t_record), advancing > 0
    F_record: np.ndarray | None = field(default=None, repr=False)  # N, every sample, compression > 0, not tared

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.t, self.d, self.F

    @property
    def peak_force(self) -> float:
        return float(np.max(self.F)) if len(self.F) else 0.0

    def uniform(self, dt: float | None = None) -> Uniform:
        """The record on a uniform grid 0, dt, 2 dt, ... <= t[-1] (dt: the median interval)."""
        if dt is None:
            dt = self.sampling.dt_median
        if not dt > 0:
            from ..errors import InputError
            raise InputError("record.dt", f"must be > 0 (got {dt})")
        n = int(np.floor(self.t[-1] / dt + 1e-9)) + 1
        tu = np.arange(n) * dt
        return Uniform(tu, np.interp(tu, self.t, self.d), np.interp(tu, self.t, self.F), float(dt),
                       interpolation_bound(self.t, self.d), interpolation_bound(self.t, self.F))

    def phase_list(self) -> list[tuple[str, float, float]]:
        return [(p.kind, p.t0, p.t1) for p in self.phases]

    def summary(self) -> str:
        return "\n".join(self.notes)


def as_arrays(rec: Record) -> dict:
    """What `fit --record` and `protocol.displacement` need, as plain values (docs/records.md):

    t, d, F      float arrays [s], [m], [N] from contact on (F tared as rec.tare says)
    F_raw        the force before the tare [N] (tare = "fit": offset (+ drift) fitted to this)
    phases       [(kind, t_start, t_end)], kind advancing | held | retracting, times from contact
                 (a phase before contact has negative times; the fit uses t >= 0)
    tare         pre | end | fit | none; tare_offset [N]; tare_pre, tare_end [N] or None; tare_drift
    noise_F      pre-contact force noise sd [N] (the residuals' natural unit)
    dt_median    the median sample interval [s]; jitter: (max - min) / median interval
    t_contact    [s] on the record's clock; notes: the reading's notes"""
    s = rec.sampling
    return {"t": rec.t.copy(), "d": rec.d.copy(), "F": rec.F.copy(), "F_raw": rec.F_raw.copy(),
            "phases": rec.phase_list(), "tare": rec.tare, "tare_offset": rec.tare_offset, "tare_pre": rec.tare_pre,
            "tare_end": rec.tare_end, "tare_drift": rec.tare_drift, "noise_F": rec.noise_F,
            "dt_median": s.dt_median, "jitter": s.spread, "t_contact": rec.t_contact, "notes": list(rec.notes)}


def _phase_text(p: Phase) -> str:
    return f"{p.kind} {p.t0:.4g}..{p.t1:.4g} s ({1e3 * p.d0:.4g} -> {1e3 * p.d1:.4g} mm)"
