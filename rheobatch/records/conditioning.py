"""Conditioning a record in SI: sampling, phases, signs, contact and tare (docs/records.md).

Every function takes and returns plain arrays or small dataclasses; the rules are:

Sampling.  Never refused for jitter.  The statistics (median interval, spread (max - min) /
  median, sd / median, repeated times) go into the notes; `uniform` interpolates onto a grid
  with the linear-interpolation error bound max_i h_i^2 / 8 |y''_i| (h_i the local interval,
  y'' the second divided difference), which on a noisy channel is of the order of its noise.
Phases.  From the plate's displacement (compression positive): velocity by central differences
  over +-2 samples; a sample advances / retracts where |v| exceeds max(5 % of the peak speed,
  5 x the velocity noise implied by the displacement noise), else it is held; runs shorter
  than 3 samples join their neighbour.  Phase ends are found to within 2 samples.
Contact.  Baseline b and noise sigma of the force before contact (median and 1.4826 x MAD, so a
  meniscus dip does not set them; with >= 50 pre-contact readings b is a line, a Theil-Sen fit
  (median of pairwise slopes) that follows a drifting load cell and that a dip just before
  contact does not tilt).  Contact is the first run of `sustain` samples above b + k sigma,
  walked back to the last sample at or below b + sigma (a threshold crossing lags contact by
  k sigma / stiffness; after the walk-back about sigma / stiffness is left), but not before the
  advancing phase it lies in.  The force dips below b at a meniscus: a one-sided threshold
  ignores that.  Baseline and noise come from the record's first samples, then again (up to
  three times) from all the samples before the contact estimate, clipped at 4 sigma (the dip).
Why k = 5: one Gaussian sample exceeds 5 sigma with p = 2.9e-7.  Even if the noise were so
  correlated that each run of 5 samples acted as one sample, a 38,000-sample record holds 7,600
  such runs: a false start with probability 0.2 %.  With k = 3 (p = 1.35e-3) the same record
  would give about 10 false starts.  The cost of a high k, the lag, is what the walk-back removes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

K_CONTACT = 5.0
SUSTAIN = 5
H_VEL = 2  # +- samples of the central velocity difference
SPEED_FRACTION = 0.05
MIN_RUN = 3
PHASE_KINDS = ("advancing", "held", "retracting")


@dataclass(frozen=True)
class Sampling:
    n: int
    dt_median: float
    dt_min: float
    dt_max: float
    spread: float  # (max - min) / median interval
    sd: float  # sd / median interval
    repeated: int  # intervals of zero length

    def text(self) -> str:
        rate = 1.0 / self.dt_median if self.dt_median > 0 else float("inf")
        s = (f"sampling: {self.n} samples, median interval {self.dt_median:.6g} s ({rate:.4g} Hz), intervals "
             f"{self.dt_min:.6g}..{self.dt_max:.6g} s (spread {100 * self.spread:.3g} % of the median, sd "
             f"{100 * self.sd:.3g} %)")
        if self.repeated:
            s += f", {self.repeated} repeated time(s)"
        if self.spread > 0.01:
            s += ("; uneven: the forward model reports at the record's own times, or use Record.uniform() "
                  "for a uniform grid with its interpolation error")
        return s


@dataclass(frozen=True)
class Phase:
    kind: str  # advancing, held, retracting
    i0: int  # first and last sample (inclusive)
    i1: int
    t0: float
    t1: float
    d0: float
    d1: float

    @property
    def speed(self) -> float:
        return (self.d1 - self.d0) / (self.t1 - self.t0) if self.t1 > self.t0 else 0.0

    def shifted(self, i: int, t: float, d: float) -> "Phase":
        return Phase(self.kind, self.i0 - i, self.i1 - i, self.t0 - t, self.t1 - t, self.d0 - d, self.d1 - d)


def sampling(t: np.ndarray) -> Sampling:
    dt = np.diff(t)
    if dt.size == 0:
        return Sampling(len(t), 0.0, 0.0, 0.0, 0.0, 0.0, 0)
    med = float(np.median(dt))
    pos = dt[dt > 0]
    lo = float(pos.min()) if pos.size else 0.0
    scale = med if med > 0 else 1.0
    return Sampling(len(t), med, lo, float(dt.max()), (float(dt.max()) - lo) / scale, float(np.std(dt)) / scale,
                    int(np.sum(dt == 0)))


def velocity(t: np.ndarray, d: np.ndarray, h: int = H_VEL) -> np.ndarray:
    n = len(t)
    i = np.arange(n)
    lo, hi = np.maximum(i - h, 0), np.minimum(i + h, n - 1)
    span = t[hi] - t[lo]
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(span > 0, (d[hi] - d[lo]) / span, 0.0)
    return v


def noise_of_second_difference(y: np.ndarray) -> float:
    """White-noise sd of y from its second differences (insensitive to ramps)."""
    if len(y) < 3:
        return 0.0
    d2 = y[2:] - 2 * y[1:-1] + y[:-2]
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / np.sqrt(6.0))


def phases(t: np.ndarray, d: np.ndarray, dt: float | None = None) -> tuple[list[Phase], float]:
    """(phases, speed threshold [m/s]) of a displacement trace d(t), compression positive
    (dt: the median sample interval [s], if known)."""
    v = velocity(t, d)
    if dt is None:
        dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    v_noise = noise_of_second_difference(d) * np.sqrt(2.0) / (2 * H_VEL * dt) if dt > 0 else 0.0
    peak = float(np.max(np.abs(v))) if len(v) else 0.0
    thr = max(SPEED_FRACTION * peak, 5.0 * v_noise)
    lab = np.zeros(len(t), dtype=np.int8)
    if peak > 0:
        lab[v > thr] = 1
        lab[v < -thr] = -1
    return _phases_of(lab, t, d), thr


def flipped(phases_: list[Phase]) -> list[Phase]:
    """The phases of -d: the same runs, advancing and retracting swapped (the rule is symmetric)."""
    swap = {"advancing": "retracting", "retracting": "advancing", "held": "held"}
    return [Phase(swap[p.kind], p.i0, p.i1, p.t0, p.t1, -p.d0, -p.d1) for p in phases_]


def _phases_of(lab, t, d) -> list[Phase]:
    runs = _runs(lab)
    changed = True
    while changed and len(runs) > 1:
        changed = False
        for k, (val, a, b) in enumerate(runs):
            if b - a + 1 < MIN_RUN:
                j = k - 1 if k > 0 else k + 1
                runs[j] = (runs[j][0], min(a, runs[j][1]), max(b, runs[j][2]))
                del runs[k]
                runs = _merge(runs)
                changed = True
                break
    kinds = {1: "advancing", 0: "held", -1: "retracting"}
    return [Phase(kinds[val], a, b, float(t[a]), float(t[b]), float(d[a]), float(d[b])) for val, a, b in runs]


def _runs(lab):
    if len(lab) == 0:
        return []
    cut = np.flatnonzero(np.diff(lab)) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut - 1, [len(lab) - 1]])
    return [(int(lab[a]), int(a), int(b)) for a, b in zip(starts, ends)]


def _merge(runs):
    out = [runs[0]]
    for val, a, b in runs[1:]:
        if val == out[-1][0]:
            out[-1] = (val, out[-1][1], b)
        else:
            out.append((val, a, b))
    return out


def level(y: np.ndarray) -> tuple[float, float]:
    """(median, 1.4826 x MAD) of y: a baseline and noise that a dip or spike does not move."""
    b = float(np.median(y))
    return b, float(1.4826 * np.median(np.abs(y - b)))


def _floor_noise(sigma: float, F: np.ndarray) -> float:
    """A noise estimate > 0: a quantised, steady reading has MAD 0; use its resolution."""
    if sigma > 0:
        return sigma
    steps = np.abs(np.diff(F))
    steps = steps[steps > 0]
    res = float(steps.min()) if steps.size else 0.0
    return max(res, 1e-12 * max(float(np.max(np.abs(F))), 1e-300))


@dataclass(frozen=True)
class Contact:
    index: int  # first sample in contact
    threshold_index: int  # first sample of the sustained run above the threshold
    baseline: float  # N, the pre-contact level at contact (its line b0 + slope t, there)
    slope: float  # N/s, the pre-contact level's drift (0 where fewer than LINE_MIN readings)
    noise: float  # N, pre-contact sd
    k: float
    sustain: int
    n_pre: int  # pre-contact samples the baseline rests on (after clipping)
    dip: tuple | None  # (depth [N] below the baseline, time [s], (first, end) samples) of a dip before contact


LINE_MIN = 50  # pre-contact readings from which the baseline is a line (drift), not a constant


def first_window(F: np.ndarray) -> int:
    """Samples of the record's first stretch that are surely before contact: a quarter of those
    before the force first reaches half its largest excursion, 10..200."""
    dev = np.abs(F - F[0])
    half = np.flatnonzero(dev >= 0.5 * dev.max()) if dev.max() > 0 else np.array([len(F)])
    return int(min(max(10, half[0] // 4), 200, len(F)))


def find_contact(t, F, phases_, k=K_CONTACT, sustain=SUSTAIN, file="the record") -> Contact:
    """Contact on a force with compression positive (module docstring).  The pre-contact
    level is a line fitted to the readings before contact (clipped at 4 sigma, so a meniscus
    dip does not pull it), so that a drifting load cell does not move the walk-back."""
    n0 = first_window(F)
    b, s = level(F[:n0])
    line = (b, 0.0)
    s = _floor_noise(s, F[:n0])
    i_thr, i_c = _crossing(t, F, line, s, k, sustain, phases_, file)
    n_keep = n0
    span = None
    for _ in range(3):  # re-estimate from all the samples before contact, until contact stays put
        if i_c < 10:
            break
        i_was = i_c
        tp, pre = t[:i_c], F[:i_c]
        r = pre - (line[0] + line[1] * tp)
        keep = np.abs(r - np.median(r)) <= 4 * s
        span = dip_span(r, s)
        if span:
            keep[span[0]:span[1]] = False
        if np.sum(keep) < 10:
            break
        if np.sum(keep) >= LINE_MIN:
            line = theil_sen(tp[keep], pre[keep])
        else:
            line = (float(np.median(pre[keep])), 0.0)
        s = _floor_noise(level(pre[keep] - line[0] - line[1] * tp[keep])[1], pre[keep])
        n_keep = int(np.sum(keep))
        i_thr, i_c = _crossing(t, F, line, s, k, sustain, phases_, file)
        if i_c == i_was:
            break
    base = line[0] + line[1] * t[:i_c]
    span = dip_span(F[:i_c] - base, s) if i_c >= 10 else None
    dip = None
    if span:
        j = span[0] + int(np.argmin(F[span[0]:span[1]] - base[span[0]:span[1]]))
        dip = (float(base[j] - F[j]), float(t[j]), span)
    return Contact(i_c, i_thr, float(line[0] + line[1] * t[i_c]), line[1], s, k, sustain, n_keep, dip)


def dip_span(r: np.ndarray, s: float, w: int = 5):
    """(first, end) samples of a dip in the pre-contact residual r: the stretch around its
    deepest point where the w-sample running mean stays below -sigma, if that point is below
    -4 sigma (a meniscus); None where there is none."""
    if len(r) < w or s <= 0:
        return None
    j = int(np.argmin(r))
    if r[j] >= -4 * s:
        return None
    avg = np.convolve(r, np.ones(w) / w, mode="same")
    a = b = j
    while a > 0 and avg[a - 1] < -s:
        a -= 1
    while b < len(r) - 1 and avg[b + 1] < -s:
        b += 1
    return a, b + 1


def _crossing(t, F, line, s, k, sustain, phases_, file):
    m = min(max(1, int(sustain)), len(F))
    hits, n = np.array([], int), 0
    while hits.size == 0 and n < len(F):  # in growing blocks: contact is usually early in a record
        n = min(len(F), max(4 * n, 4096))
        above = F[:n] > line[0] + line[1] * t[:n] + k * s
        run = np.convolve(above.astype(np.int32), np.ones(m, dtype=np.int32), mode="valid")
        hits = np.flatnonzero(run == m)
    if hits.size == 0:
        raise InputError("record.contact", f"the force in {file} never rises above the contact threshold "
                                           f"{line[0] + k * s:.4g} N (the pre-contact level {line[0]:.4g} N + k = "
                                           f"{k:g} x its noise {s:.3g} N, for {m} samples in a row); give the "
                                           "contact time, or check the force column and compression sign")
    i_thr = int(hits[0])
    lo = 0
    for p in phases_:
        if p.i0 <= i_thr <= p.i1:
            lo = p.i0 if p.kind == "advancing" else i_thr
            break
    i = i_thr
    base = line[0] + line[1] * t[:i_thr + 1]
    while i > lo and F[i - 1] > base[i - 1] + s:
        i -= 1
    if i > lo:
        i -= 1  # the last sample within one sd of the pre-contact level: contact is there
    return i_thr, i


def theil_sen(x, y, n_max=150) -> tuple[float, float]:
    """(intercept, slope): the median of the pairwise slopes (on <= n_max evenly spread points),
    robust to a dip that covers up to a quarter of the readings, unlike least squares."""
    if len(x) > n_max:
        pick = np.linspace(0, len(x) - 1, n_max).astype(int)
        x, y = x[pick], y[pick]
    i, j = np.triu_indices(len(x), 1)
    dx = x[j] - x[i]
    ok = dx > 0
    slope = float(np.median((y[j] - y[i])[ok] / dx[ok])) if np.any(ok) else 0.0
    return float(np.median(y - slope * x)), slope


def end_of_hold(phases_, i_after: int) -> Phase | None:
    """The hold the end-of-hold tare reads: the last held phase after contact and before the
    first retraction (or the record's end)."""
    best = None
    for p in phases_:
        if p.i1 <= i_after:
            continue
        if p.kind == "retracting":
            break
        if p.kind == "held":
            best = p
    return best


def hold_tail(p: Phase) -> tuple[int, int]:
    """The samples of a hold's end-of-hold reading: its last 5 % (at least 10 samples)."""
    n = p.i1 - p.i0 + 1
    m = min(n, max(10, n // 20))
    return p.i1 - m + 1, p.i1 + 1


def interpolation_bound(t: np.ndarray, y: np.ndarray) -> float:
    """max_i h_i^2 / 8 |y''_i|: the error of linear interpolation between the samples."""
    if len(t) < 3:
        return 0.0
    dt = np.diff(t)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(dt > 0, np.diff(y) / np.where(dt > 0, dt, 1.0), 0.0)
        span = t[2:] - t[:-2]
        y2 = np.where(span > 0, 2 * np.diff(slope) / np.where(span > 0, span, 1.0), 0.0)
    h = np.maximum(dt[1:], dt[:-1])
    return float(np.max(h * h / 8 * np.abs(y2)))


def direction(phases_) -> int:
    """+1 if the plate's displacement grows as it first moves (toward the specimen), else -1."""
    for p in phases_:
        if p.kind != "held":
            return 1 if p.kind == "advancing" else -1
    return 0


def force_sign(F, phases_, k=K_CONTACT, file="the record") -> tuple[int, float, int]:
    """(sign, excursion [N], sample index): the sign of the force's largest excursion from its first
    level while the plate advances (phases_ of the compression-positive displacement)."""
    n0 = first_window(F)
    b, s = level(F[:n0])
    s = _floor_noise(s, F[:n0])
    best, at = 0.0, -1
    for p in phases_:
        if p.kind != "advancing":
            continue
        seg = F[p.i0:p.i1 + 1] - b
        j = int(np.argmax(np.abs(seg)))
        if abs(seg[j]) > abs(best):
            best, at = float(seg[j]), p.i0 + j
    if abs(best) <= k * s:
        raise InputError("record.contact", f"the force in {file} never rises above the contact threshold "
                                           f"(k = {k:g} x the pre-contact noise {s:.3g} N) while the plate advances; "
                                           "give the contact time and the compression sign, or check the force "
                                           "column")
    return (1 if best > 0 else -1), best, at
