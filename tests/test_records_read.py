"""rheobatch.records.read / formats / record: read_record's options, formats, errors and outputs."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from rheobatch.errors import InputError
from rheobatch.records import as_arrays, read_record, synthetic as syn
from rheobatch.records.units import G0


@pytest.fixture(scope="module")
def gel():
    return syn.make(rate=20, t_pre=1.0, t_hold=4.0, seed=3)


@pytest.fixture
def bose(gel, tmp_path):
    return syn.write_bose(tmp_path / "b.csv", gel)[0]


def _err(*a, **k):
    with pytest.raises(InputError) as e:
        read_record(*a, **k)
    assert "\n" not in str(e.value)
    return str(e.value)


def test_generic_csv_with_a_decimal_comma_and_german_names(gel, tmp_path):
    p = syn.write_csv(tmp_path / "g.csv", gel, preamble=["Probe: Gel 3", "Datum: 2024-03-01"])
    r = read_record(p)
    assert r.format == "csv" and r.columns == {"time": "Zeit [s]", "displacement": "Weg [mm]", "force": "Kraft [N]"}
    assert ("g.csv: UTF-8, ';'-separated, decimal comma, 141 rows; a preamble of 2 line(s) (first: 'Probe: Gel 3')"
            in r.notes)
    ic = r.contact_index
    assert_allclose(r.d, gel.d_read[ic:] - gel.d_read[ic], atol=1e-9)


def test_generic_csv_by_mapping_and_units(gel, tmp_path):
    p = syn.write_csv(tmp_path / "g.csv", gel, sep=",", decimal=".", names=("a", "b", "c"))
    assert _err(p) == ("record.columns.time: g.csv has no time column that rheobatch recognises (columns: a, b, c); "
                       "name it, e.g. columns = {time = \"...\"}")
    cols = {"time": "a", "displacement": 1, "force": "C"}
    assert _err(p, columns=cols) == ("record.units.time: column 'a' of g.csv names no unit (none in the header, no "
                                     "units row); give one, e.g. units = {time = \"...\"}")
    r = read_record(p, columns=cols, units={"time": "s", "displacement": "mm", "force": "N"})
    assert r.columns == {"time": "a", "displacement": "b", "force": "c"} and r.units["displacement"] == "mm"
    assert "g.csv: columns time = 'a' [s, given]; displacement = 'b' [mm, given]; force = 'c' [N, given]" in r.notes


def test_the_units_row_wins_over_a_unit_word_in_the_name(bose, gel):
    """WinTest's "Load N" channel with a units row "g": the units row is the scale."""
    r = read_record(bose)
    assert r.units["force"] == "gf"
    assert ("b.csv: columns time = 'Elapsed Time' [s, units row]; displacement = 'Disp' [mm, units row]; force = "
            "'Load N' [gf, units row; the header's 'N' disagrees, the units row is the instrument's scale]") in r.notes
    n = read_record(bose, units={"force": "N"})  # the caller overrides both
    assert_allclose(n.F_raw, r.F_raw / (G0 * 1e-3), rtol=1e-12)


def test_raw_columns_are_kept(bose, gel):
    r = read_record(bose)
    assert list(r.raw) == ["Points", "Elapsed Time", "Scan Time", "Disp", "Load N", "NetDisp"]
    assert r.raw_units == {"Points": "", "Elapsed Time": "Sec", "Scan Time": "Sec", "Disp": "mm", "Load N": "g",
                           "NetDisp": "mm"}
    assert_allclose(r.raw["Elapsed Time"], gel.t, atol=1e-5) and len(r.t_record) == len(gel.t)
    assert r.raw["Points"][0] == 1 and len(r.t) == len(gel.t) - r.contact_index


def test_named_format_checks_the_header(gel, tmp_path, bose):
    m = syn.write_mts(tmp_path / "m.txt", gel)[0]
    assert _err(bose, format="mts-testsuite") == (
        "record.format: b.csv is not an MTS TestSuite DAQ export: its header (Points, Elapsed Time, Scan Time, Disp, "
        "Load N, NetDisp) has no column for time: 'time' or 'running time'; displacement: 'crosshead' or 'axial "
        "displacement'")
    assert _err(m, format="bose-wintest").startswith("record.format: m.txt is not a Bose ElectroForce WinTest export")
    assert read_record(bose, format="csv").columns == {"time": "Elapsed Time", "displacement": "Disp",
                                                        "force": "Load N"}


OPTIONS = [
    ({"format": "xls"}, "record.format: must be one of auto, bose-wintest, mts-testsuite, csv (got 'xls')"),
    ({"compression": "up"}, "record.compression: must be one of auto, negative, positive (got 'up')"),
    ({"advance": 1}, "record.advance: must be one of auto, negative, positive (got 1)"),
    ({"tare": "drift"}, "record.tare: must be one of pre, end, fit, none (got 'drift')"),
    ({"tare_drift": True}, "record.tare_drift: a fitted drift needs tare = 'fit' (got tare = 'pre')"),
    ({"contact": "soon"}, "record.contact: must be one of auto, start (got 'soon')"),
    ({"contact": True}, "record.contact: must be 'auto', 'start' or a time in seconds (got True)"),
    ({"contact": -5.0}, "record.contact: -5 s is outside the record's time 0..7 s"),
    ({"contact_k": 0}, "record.contact_k: must be a number > 0 (got 0)"),
    ({"contact_sustain": 0}, "record.contact_sustain: must be an integer >= 1 (got 0)"),
    ({"nan": "skip"}, "record.nan: must be one of error, drop (got 'skip')"),
    ({"joint": "glue"}, "record.joint: must be one of auto, continue, restart (got 'glue')"),
    ({"columns": ["t"]}, "record.columns: must be a table {role = value} (got list)"),
    ({"columns": {"load": "Load N"}}, "record.columns.load: unknown column role 'load' (allowed: time, displacement, "
                                      "force)"),
    ({"columns": {"force": "Kraft"}}, "record.columns.force: no column 'Kraft' in b.csv (columns: Points, Elapsed "
                                      "Time, Scan Time, Disp, Load N, NetDisp)"),
    ({"columns": {"force": 9}}, "record.columns.force: column number 9 is outside 0..5 (b.csv has 6 columns)"),
    ({"columns": {"force": 1.5}}, "record.columns.force: must be a column name or a 0-based column number (got "
                                  "float 1.5)"),
    ({"units": {"force": 3}}, "record.units.force: must be a unit name (got 3)"),
    ({"contact": "start"}, "record.tare: 'pre' needs at least 10 readings before contact (b.csv has 0); use tare = "
                           "'end', 'fit' or 'none'"),
]


@pytest.mark.parametrize("kw,message", OPTIONS, ids=[f"{m.split(':')[0]}-{i}" for i, (k, m) in enumerate(OPTIONS)])
def test_options_are_checked(bose, kw, message):
    assert _err(bose, **kw) == message


def test_given_contact_signs_and_tare(bose, gel):
    r = read_record(bose, contact=1.5, compression="negative", advance="negative", tare="none")
    assert r.t_contact == pytest.approx(1.5, abs=1e-9) and r.contact is None and r.tare_offset == 0.0
    assert_allclose(r.F, gel.F_read[30:], atol=1e-9)
    assert "contact: at 1.5 s (given 1.5 s; sample 30)" in r.notes
    assert "compression: negative in the file (given)" in r.notes
    s = read_record(bose, contact="start", tare="none")
    assert s.contact_index == 0 and s.tare_pre is None and len(s.t) == len(gel.t)
    wrong = read_record(bose, compression="positive", contact=1.0, tare="none")
    assert_allclose(wrong.F, -gel.F_read[20:], atol=1e-9)  # what was asked, and the notes say so
    assert "compression: positive in the file (given)" in wrong.notes


@pytest.mark.parametrize("compression,advance", [(1, 1), (1, -1), (-1, 1), (-1, -1)])
def test_both_signs_are_found_in_every_combination(gel, tmp_path, compression, advance):
    p = syn.write_mts(tmp_path / "m.txt", gel, compression=compression, advance=advance)[0]
    r = read_record(p)
    assert (r.compression, r.advance) == (compression, advance)
    assert r.peak_force > 0 and r.d.max() == pytest.approx(0.195e-3, rel=0.02)


def test_nan_rows(bose, tmp_path):
    lines = bose.read_text(encoding="cp1252").splitlines()
    lines[40] = "31,,,,,,"
    p = tmp_path / "nan.csv"
    p.write_text("\n".join(lines) + "\n")
    assert _err(p) == ("record: nan.csv line 41 has no number for the time (column 'Elapsed Time'); remove the row, "
                       "or read with nan = 'drop'")
    r = read_record(p, nan="drop")
    assert "nan.csv: 1 row(s) without a number in a used column dropped (the first at line 41)" in r.notes
    assert len(r.t_record) == 140 and len(r.raw["Disp"]) == 140


def test_time_that_goes_backwards(bose, tmp_path):
    lines = bose.read_text(encoding="cp1252").splitlines()
    lines[40], lines[41] = lines[41], lines[40]
    p = tmp_path / "back.csv"
    p.write_text("\n".join(lines) + "\n")
    assert _err(p) == ("record.time: time goes backwards at line 42 of back.csv (1.5 s after 1.55 s); a record's "
                       "time must not decrease (the files of a split record go in time order)")


def test_split_records(gel, tmp_path):
    cont = syn.write_bose(tmp_path / "c.csv", gel, split=True, restart=False)
    rest = syn.write_bose(tmp_path / "r.csv", gel, split=True, restart=True)
    a, b = read_record(cont), read_record(rest)
    assert_allclose(a.t_record, gel.t, atol=1e-5)
    assert_allclose(b.t_record, gel.t, atol=1e-5)
    assert any(n.startswith("joint: c_hold.csv continues the clock (a gap of 0.05 s") for n in a.notes)
    assert ("joint: r_hold.csv's clock restarts (its first time 0 s, the record so far ends at 2.95 s): shifted by "
            "3 s, assuming one sample interval (0.05 s) between them") in b.notes
    assert _err(list(reversed(cont))) == (
        "record.time: c_ramp.csv starts at 0 s, before the record so far (3..7 s, which does not start at zero): the "
        "files are out of order, or the clock restarts; give them in time order, or joint = 'restart'")
    # a forced restart on a clock that continues with one interval at the joint changes nothing
    assert_allclose(read_record(cont, joint="restart").t_record, gel.t, atol=1e-5)
    assert _err(cont[:1] + cont[:1], joint="continue") == (
        "record.time: c_ramp.csv starts at 0 s, before the record so far ends (2.95 s), and its clock does not "
        "restart from zero; give the files in time order (or joint = 'restart')")
    m = syn.write_mts(tmp_path / "m.txt", gel)[0]
    assert _err([cont[0], m]) == (
        "record: m.txt has other columns (Crosshead, Load, Time) than c_ramp.csv (Points, Elapsed Time, Scan Time, "
        "Disp, Load N, NetDisp); the files of a split record must share their header")


def test_segments_inside_one_file_join_like_files(gel, tmp_path):
    a, b = syn.write_bose(tmp_path / "s.csv", gel, split=True, restart=False)
    one = tmp_path / "one.csv"
    one.write_bytes(a.read_bytes() + b"\r\n" + b.read_bytes().split(b"\r\n", 8)[8])  # WinTest's next scan block
    r = read_record(one)
    assert_allclose(r.t_record, gel.t, atol=1e-5)
    assert "one.csv: 2 segments (the header repeats inside the table); joined in time" in r.notes


def test_no_force_column_and_ambiguous_columns(tmp_path):
    p = tmp_path / "nf.csv"
    p.write_text("Time (s),Disp (mm)\n" + "".join(f"{i * 0.1:.1f},{i * 0.01:.2f}\n" for i in range(30)))
    assert _err(p) == ("record.columns.force: nf.csv has no force column that rheobatch recognises (columns: Time "
                       "(s), Disp (mm)); name it, e.g. columns = {force = \"...\"}")
    p = tmp_path / "amb.csv"
    p.write_text("t (s),Load (N),Force (N),d (mm)\n" + "".join(f"{i * 0.1:.1f},{i},{i},{i * 0.01:.2f}\n"
                                                               for i in range(30)))
    assert _err(p) == ("record.columns.force: 2 columns of amb.csv could be the force (Load (N), Force (N)); name "
                       "one, e.g. columns = {force = \"Load (N)\"}")


def test_no_contact(tmp_path):
    p = tmp_path / "nc.csv"
    rng = np.random.default_rng(0)
    p.write_text("t (s),F (N),d (mm)\n" + "".join(f"{i * 0.1:.1f},{1e-4 * rng.standard_normal():.6f},{i * 0.01:.2f}\n"
                                                  for i in range(60)))
    msg = _err(p)
    assert msg.startswith("record.contact: the force in nc.csv never rises above the contact threshold (k = 5 x the "
                          "pre-contact noise ") and msg.endswith(" N) while the plate advances; give the contact time "
                                                                 "and the compression sign, or check the force column")
    msg = _err(p, compression="positive")
    assert msg.startswith("record.contact: the force in nc.csv never rises above the contact threshold ")
    assert "samples in a row); give the contact time, or check the force column and compression sign" in msg


def test_end_tare_needs_a_hold(tmp_path):
    ramp = syn.make(rate=20, t_pre=1.0, t_hold=0.0, seed=3)
    p = syn.write_bose(tmp_path / "ramp.csv", ramp)[0]
    assert _err(p, tare="end") == ("record.tare: 'end' needs a hold after contact; the displacement of ramp.csv is "
                                   "never held there; use tare = 'pre', 'fit' or 'none'")


def test_as_arrays_and_uniform(bose, gel):
    r = read_record(bose)
    a = as_arrays(r)
    assert set(a) == {"t", "d", "F", "F_raw", "phases", "tare", "tare_offset", "tare_pre", "tare_end", "tare_drift",
                      "noise_F", "dt_median", "jitter", "t_contact", "notes"}
    assert [p[0] for p in a["phases"]] == ["held", "advancing", "held"]
    kind, t0, t1 = a["phases"][1]
    assert t0 == pytest.approx(0.0, abs=0.1) and t1 == pytest.approx(2.0, abs=0.1)
    assert a["t"][0] == 0.0 and a["d"][0] == 0.0 and a["F"] is not r.F
    u = r.uniform(0.1)
    assert u.t[1] == pytest.approx(0.1) and u.t[-1] <= r.t[-1] and len(u.F) == len(u.t)
    assert u.err_F > 0 and "uniform grid: dt = 0.1 s" in u.text()
    assert _err_uniform(r) == "record.dt: must be > 0 (got 0.0)"


def _err_uniform(r):
    with pytest.raises(InputError) as e:
        r.uniform(0.0)
    return str(e.value)


def test_large_records_read(tmp_path):
    """A 38,000-row MTS record (10 Hz, an hour's hold) and a 6,000-row Bose record (100 Hz): read
    in full (benchmarks/bench_records.py times them against pandas.read_csv)."""
    mts = syn.make(rate=10.0, t_pre=26.8, depth=1.3e-3, t_ramp=1.3 / 0.033, t_hold=3799.9 - 26.8 - 1.3 / 0.033,
                   approach=True, K_inf=50.0, K1=80.0, tau=200.0, noise_F=2e-4, jitter=0.13, seed=1)
    bose = syn.make(rate=100.0, t_pre=0.5, t_ramp=2.0, t_hold=57.5, noise_F=1e-4, seed=2)
    rm = read_record(syn.write_mts(tmp_path / "m.txt", mts))
    rb = read_record(syn.write_bose(tmp_path / "b.csv", bose))
    assert len(rm.t_record) == 38_000 and len(rb.t_record) == 6_001
    assert abs(rm.contact_index - mts.i_contact) <= 5 and abs(rb.contact_index - bose.i_contact) <= 5
    assert [p.kind for p in rm.phases] == ["advancing", "held"] and [p.kind for p in rb.phases][-2:] == [
        "advancing", "held"]
