"""Reading instrument records: rheobatch.records against pandas.read_csv of the same file.

Run:  python benchmarks/bench_records.py [-n 9] [--out benchmarks/results/records.txt]

Two synthetic records the size of issue 21's real ones, written once into a temporary folder:
  MTS   38,000 rows: a TestSuite DAQ export (BOM, tab-separated, description lines, units row),
        10 Hz with 13 % clock jitter, a 26.8 s approach with a meniscus dip, 1.3 mm at
        0.033 mm/s, an hour's hold, negative compression, tare offset and drift;
  Bose   6,001 rows: a WinTest export (NUL-terminated name line, preamble, quoted header and
        units row, trailing commas), 100 Hz, grams-force, negative compression.
For each, in the same process, the best of N runs (the least disturbed by other load) of
  pandas   pandas.read_csv with the layout given by hand (skiprows, sep, encoding): the floor of
           any reader that turns this text into numbers;
  table    rheobatch.records.parse.read_table: sniffing separator, decimal, preamble, header and
           units row, and the numbers (one pandas pass);
  record   rheobatch.records.read_record: the table, units, signs, contact, tare, sampling and
           phases: what `fit --record` will pay.
and the ratios table / pandas and record / pandas.
"""
from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from rheobatch.records import read_record, synthetic as syn
from rheobatch.records.parse import read_table


def best(f, n):
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return min(ts), float(np.median(ts))


def files(d: Path):
    mts = syn.make(rate=10.0, t_pre=26.8, depth=1.3e-3, t_ramp=1.3 / 0.033, t_hold=3799.9 - 26.8 - 1.3 / 0.033,
                   approach=True, K_inf=50.0, K1=80.0, tau=200.0, noise_F=2e-4, jitter=0.13, dip=2e-3, dip_width=0.5,
                   offset=-5e-3, drift=5e-7, seed=1)
    bose = syn.make(rate=100.0, t_pre=0.5, t_ramp=2.0, t_hold=57.5, noise_F=1e-4, offset=2e-3, seed=2)
    m = syn.write_mts(d / "DAQ- Crosshead, Load, Time - (Timed).txt", mts)[0]
    b = syn.write_bose(d / "gel disc.csv", bose)[0]
    pandas_m = lambda: pd.read_csv(m, sep="\t", skiprows=[0, 1, 2, 3, 4, 5, 7], encoding="utf-8-sig")  # noqa: E731
    pandas_b = lambda: pd.read_csv(b, skiprows=list(range(8)) + [9], encoding="cp1252", index_col=False)  # noqa: E731
    return [("MTS", m, pandas_m, mts), ("Bose", b, pandas_b, bose)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("-n", type=int, default=9)
    ap.add_argument("--out", default="benchmarks/results/records.txt")
    a = ap.parse_args()
    lines = [f"# bench_records: best of {a.n} runs (median in brackets), {platform.python_version()}, "
             f"pandas {pd.__version__}, {platform.machine()}; the machine may be loaded (shared)"]
    with tempfile.TemporaryDirectory() as tmp:
        for name, path, baseline, s in files(Path(tmp)):
            df = baseline()
            r = read_record(path)
            assert len(df) == len(r.t_record) == len(s.t), (len(df), len(r.t_record), len(s.t))
            assert abs(r.contact_index - s.i_contact) <= 5
            pb, pm = best(baseline, a.n)
            tb, tm = best(lambda: read_table(path), a.n)
            rb, rm = best(lambda: read_record(path), a.n)
            lines.append(f"{name:4s} {len(s.t):6d} rows, {path.stat().st_size / 1e6:.2f} MB: pandas.read_csv "
                         f"{1e3 * pb:.1f} ms [{1e3 * pm:.1f}], read_table {1e3 * tb:.1f} ms [{1e3 * tm:.1f}] "
                         f"({tb / pb:.2f} x pandas), read_record {1e3 * rb:.1f} ms [{1e3 * rm:.1f}] "
                         f"({rb / pb:.2f} x pandas)")
    text = "\n".join(lines)
    print(text)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
