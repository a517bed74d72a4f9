"""Synthetic test records with a known truth, written in the instrument formats (issue 21, section 6).

The truth is a compression test: the plate approaches (at rest or moving), touches the
specimen at t_contact, ramps to `depth` at a constant speed, holds, and optionally retracts.
Its force is a closed form: a standard linear solid (spring K_inf in parallel with a Maxwell
branch K1, tau), F(t) = K_inf d(t) + K1 int_0^t exp(-(t - s) / tau) d'(s) ds, exact for the
piecewise-linear d (the superposition of ramps); here the reader is tested, not the mechanics.

Faults, each optional: a preamble, grams-force, negative compression (and a displacement that
falls as the plate advances), tare offset and drift, a pre-contact segment with a meniscus dip,
clock jitter, any sampling rate, noise, and a record split into a ramp file and a hold file
(whose clock restarts from zero or continues).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .units import _TABLES


@dataclass
class Synthetic:
    """Truth and readings of one synthetic test, all SI and compression positive."""
    t: np.ndarray  # s, sample times on the record's clock (jittered if asked)
    d: np.ndarray  # m, true plate displacement from contact (negative before contact: approach)
    F: np.ndarray  # N, true force (0 before contact, the meniscus dip excluded)
    F_read: np.ndarray  # N, what the load cell reads: F + dip + noise + offset + drift t
    d_read: np.ndarray  # m, what the displacement channel reads: d + noise
    t_contact: float
    t_ramp_end: float
    offset: float
    drift: float  # N/s
    noise_F: float
    dip: float  # N, depth of the meniscus dip (0: none)
    F_dip: np.ndarray  # N, the dip's force (in F_read, not in F)
    knots: tuple = ()  # ((t [s], d [m]) ...): the true plate path from contact, the truth's protocol table

    @property
    def i_contact(self) -> int:
        return int(np.searchsorted(self.t, self.t_contact))


def sls_force(t, knots_t, knots_d, K_inf, K1, tau):
    """F(t) of the standard linear solid for the piecewise-linear displacement through the
    knots (d = knots_d[0] before the first knot and knots_d[-1] after the last)."""
    t = np.asarray(t, float)
    d = np.interp(t, knots_t, knots_d)
    F = K_inf * (d - knots_d[0])
    for a, b, da, db in zip(knots_t[:-1], knots_t[1:], knots_d[:-1], knots_d[1:]):
        if b <= a:
            continue
        v = (db - da) / (b - a)
        on = t > a
        top = np.minimum(t[on], b)
        F[on] += K1 * v * tau * (np.exp(-(t[on] - top) / tau) - np.exp(-(t[on] - a) / tau))
    return F


def make(rate=100.0, t_pre=1.0, depth=0.195e-3, t_ramp=2.0, t_hold=10.0, t_retract=0.0, approach=False,
         K_inf=40.0, K1=60.0, tau=5.0, noise_F=1e-4, noise_d=2e-8, offset=0.0, drift=0.0, dip=0.0,
         dip_width=None, jitter=0.0, seed=0) -> Synthetic:
    """A synthetic test.  approach: the plate moves at the ramp speed before contact (else at
    rest); jitter: the spread (max - min) / median of the sample intervals (0.13 = the MTS file);
    dip [N]: a meniscus dip centred 3 widths before contact (width: 10 samples by default)."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate
    t_end = t_pre + t_ramp + t_hold + t_retract
    n = int(round(t_end / dt)) + 1
    t = np.arange(n) * dt
    if jitter:
        t = t + rng.uniform(-jitter / 4, jitter / 4, n) * dt
        t[0] = 0.0
    v = depth / t_ramp
    tc, tr = t_pre, t_pre + t_ramp
    kt = [0.0, tc, tr, tr + t_hold]
    kd = [-v * t_pre if approach else 0.0, 0.0, depth, depth]
    if t_retract:
        kt.append(t_end)
        kd.append(depth - v * t_retract)
    d = np.interp(t, kt, kd)
    # the force: zero until contact, then the closed form from the contact knot on (a retraction
    # that outruns the body would lose contact; the synthetic tests keep it pressed)
    F = np.where(t > tc, sls_force(t, kt[1:], kd[1:], K_inf, K1, tau), 0.0)
    w = dip_width if dip_width is not None else 10 * dt
    dip_f = -dip * np.exp(-(((t - (tc - 3 * w)) / w) ** 2)) if dip else np.zeros(n)
    F_read = F + dip_f + noise_F * rng.standard_normal(n) + offset + drift * t
    d_read = d + noise_d * rng.standard_normal(n)
    knots = {}
    for a, b in zip(kt, kd):
        if a >= tc:
            knots[float(a - tc)] = float(b)  # t_pre = 0: the contact knot once
    knots = tuple(knots.items())
    return Synthetic(t, d, F, F_read, d_read, tc, tr, offset, drift, noise_F, dip, dip_f, knots)


def with_model_force(s: Synthetic, scene: dict, factor: float | None = None) -> Synthetic:
    """The same test with its force from the rheobatch closed form of a uniform specimen (the
    scene dict: mesh, boundary, material; quasi-static) along the true plate path, at the
    record's own (jittered) sample times; its readings keep the same noise, offset, drift
    and dip.  factor: whole specimen / model (default: 4 for a quarter model)."""
    from dataclasses import replace

    from .. import scene as S
    from ..mesh.specimens import whole_specimen_factor
    from ..plan import prepare
    from ..protocols import closed
    from ..solvers.closed_form import branch_scalars, unit_pattern
    d = {k: v for k, v in scene.items() if k not in ("protocol", "record")}
    d["protocol"] = {"displacement": [list(k) for k in s.knots], "contact": "bilateral"}
    d["effects"] = {**d.get("effects", {}), "inertia": False, "release": False}
    sc = S.from_dict(d)
    plan = prepare(sc, "closed-form")
    _, K1phi = unit_pattern(plan, sc.material.poisson())
    after = s.t > s.t_contact
    sigma, _, _ = closed.history(closed.Body(branch_scalars(sc.material, plan.effects)), sc.protocol.table,
                                 s.t[after] - s.t_contact, closed.plate_stiffness(K1phi, plan))
    f = whole_specimen_factor(sc.raw["mesh"]) if factor is None else factor
    F = np.zeros(len(s.t))
    F[after] = sigma * closed.plate_stiffness(K1phi, plan) * f
    return replace(s, F=F, F_read=s.F_read - s.F + F)


def _scale(unit, role):
    from .units import canonical
    return 1.0 / _TABLES[role][canonical(unit, role)]


def _pieces(s: Synthetic, split: bool, restart: bool):
    """[(rows, time offset)]: one piece, or a ramp file and a hold file split at the ramp's end."""
    if not split:
        return [(np.arange(len(s.t)), 0.0)]
    k = int(np.searchsorted(s.t, s.t_ramp_end))
    second = np.arange(k, len(s.t))
    return [(np.arange(k), 0.0), (second, float(s.t[k]) if restart else 0.0)]


def _paths(path, n):
    p = Path(path)
    return [p] if n == 1 else [p.with_name(f"{p.stem}_{tag}{p.suffix}") for tag in ("ramp", "hold")]


def write_bose(path, s: Synthetic, force_unit="g", disp_unit="mm", compression=-1, advance=-1, preamble=True,
               split=False, restart=True, load_name="Load N", position=-1.234e-3) -> list[Path]:
    """A Bose ElectroForce WinTest export: a NUL-terminated file-name line, a preamble, a quoted
    header and units row, every line ending in a comma (the layout of docs/records.md).
    position: the actuator's reading at the start [m] (its zero is arbitrary)."""
    fF, fd = _scale(force_unit, "force"), _scale(disp_unit, "displacement")
    out = []
    for (rows, t0), p in zip(_pieces(s, split, restart), _paths(path, 2 if split else 1)):
        disp = (position + advance * (s.d_read[rows] - s.d_read[0])) * fd
        net = disp - disp[0]
        load = compression * s.F_read[rows] * fF
        tt = s.t[rows] - t0
        head = [f"{p.name}\x00"]
        if preamble:
            head += ['"Bose ElectroForce Systems Group - WinTest Data Export",', '"Test","gel disc relaxation",',
                     '"Specimen","10 mm disc, 1 mm thick",', '"Sample Rate","100 Hz",', '',
                     '"Scan","1",', '']
        head += [f'"Points","Elapsed Time","Scan Time","Disp","{load_name}","NetDisp",',
                 f'"","Sec","Sec","{disp_unit}","{force_unit}","{disp_unit}",']
        body = [f"{i + 1},{a:.5f},{a:.5f},{b:.7f},{c:.7f},{e:.7f},"
                for i, (a, b, c, e) in enumerate(zip(tt, disp, load, net))]
        p.write_bytes(("\r\n".join(head + body) + "\r\n").encode("cp1252"))
        out.append(p)
    return out


def write_mts(path, s: Synthetic, force_unit="N", disp_unit="mm", time_unit="sec", compression=-1, advance=-1,
              preamble=True, split=False, restart=True, position=12.5e-3) -> list[Path]:
    """An MTS TestSuite DAQ export: UTF-8 with a byte-order mark, CRLF, tab-separated, four
    description lines and two blank ones, a header with trailing blanks, a units row."""
    fF, fd = _scale(force_unit, "force"), _scale(disp_unit, "displacement")
    ft = _scale(time_unit, "time")
    out = []
    for (rows, t0), p in zip(_pieces(s, split, restart), _paths(path, 2 if split else 1)):
        cross = (position + advance * (s.d_read[rows] - s.d_read[0])) * fd
        load = compression * s.F_read[rows] * fF
        tt = (s.t[rows] - t0) * ft
        head = [f"File Path: C:\\MTS TestSuite\\Projects\\Alginate\\Tests\\Relaxation\\{p.name}",
                "Test: Alginate relaxation", "Test Run: Test Run 3", "Date: 3/14/2024 10:21:07 AM", "", ""]
        head = (head if preamble else []) + ["Crosshead \tLoad \tTime ", f"{disp_unit} \t{force_unit} \t{time_unit} "]
        body = [f"{a:.6f}\t{b:.7f}\t{c:.4f}" for a, b, c in zip(cross, load, tt)]
        p.write_bytes(b"\xef\xbb\xbf" + ("\r\n".join(head + body) + "\r\n").encode("utf-8"))
        out.append(p)
    return out


def write_csv(path, s: Synthetic, sep=";", decimal=",", names=("Zeit [s]", "Weg [mm]", "Kraft [N]"),
              units=None, compression=1, advance=1, preamble=()) -> Path:
    """A generic CSV: any separator and decimal mark; units in the header names, or in a units
    row when `units` is given (then the names carry none)."""
    p = Path(path)
    cols = [s.t, advance * s.d_read * 1e3, compression * s.F_read]
    lines = list(preamble) + [sep.join(names)]
    if units:
        lines.append(sep.join(units))
    fmt = ("{:.5f}", "{:.7f}", "{:.7f}")
    for row in zip(*cols):
        cells = [f.format(x) for f, x in zip(fmt, row)]
        lines.append(sep.join(c.replace(".", decimal) for c in cells))
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return p
