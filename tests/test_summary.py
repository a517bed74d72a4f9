"""`rheobatch summary DIR`: a sweep's state, from a real small sweep and from hand-made chunks."""
import json
import shutil
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from rheobatch.errors import InputError
from rheobatch.summary import format_summary, summarize
from rheobatch.sweep import load_spec, read_results, run_sweep

from . import scenes
from .cli_helpers import run_cli

# 2 x 2 points, one per chunk; poisson 0.6 fails at the scene check, so statuses are known exactly
SMALL = scenes.sweep("small", seed=5, chunk=1, axes={"E": [200.0, 400.0], "poisson": [0.3, 0.6]}, replicates=1)

HEADER = ("force_rel force_abs[N] disp_abs[m] every  param         n        p05     median        p95   max|err|")


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory):
    base = tmp_path_factory.mktemp("summary")
    spec = base / "small.toml"
    spec.write_text(SMALL)
    out = base / "out"
    run_sweep(load_spec(spec), out)
    return out


def test_summary_of_a_finished_sweep(small_sweep, capsys):
    code, out, err = run_cli(capsys, "summary", small_sweep)
    assert (code, err) == (0, "")
    lines = out.splitlines()
    assert lines[:7] == [
        "sweep small: 4 of 4 chunks done (4 of 4 points), 8 rows; complete",
        "closed-form: 4 ok (50.0%), 4 failed (50.0%)",
        "",
        "closed-form failure reasons (4 rows, 1 distinct):",
        "      4  failed: material.poisson: must be in (-1, 0.5) (got 0.6)",
        "",
        "closed-form relative errors (fractions) of the ok rows, by noise level:",
    ]
    assert lines[7] == HEADER
    table = [ln.split() for ln in lines[8:]]
    # two noise levels x four parameters, two ok rows (E = 200, 400 at poisson 0.3) each
    assert [r[:6] for r in table] == [[rel, "0", "0", "1", p, "2"] for rel in ("0", "0.01")
                                      for p in ("E", "c1", "c2", "gamma")]
    df = read_results(small_sweep)
    ok = df[(df.status == "ok") & (df.noise_force_rel == 0.01)]
    row = table[4]  # 0.01, E
    assert float(row[7]) == pytest.approx(ok.err_E.median(), rel=1e-2)
    assert float(row[9]) == pytest.approx(ok.err_E.abs().max(), rel=1e-2)


def test_json_matches_the_rows(small_sweep, capsys):
    code, out, _ = run_cli(capsys, "summary", small_sweep, "--json")
    assert code == 0
    s = json.loads(out)
    assert s == json.loads(json.dumps(summarize(small_sweep)))
    assert (s["chunks_done"], s["chunks_total"], s["rows"], s["complete"]) == (4, 4, 8, True)
    cf = s["methods"]["closed-form"]
    assert cf["status"] == {"ok": 4, "failed": 4}
    df = read_results(small_sweep)
    ok = df[df.status == "ok"]
    for r in cf["errors"]:
        v = ok[(ok.noise_force_rel == r["noise_force_rel"])][f"err_{r['parameter']}"].to_numpy()
        assert r["n"] == len(v)
        assert r["median"] == pytest.approx(float(np.median(v)), rel=1e-12, abs=1e-300)
        assert r["p95"] == pytest.approx(float(np.quantile(v, 0.95)), rel=1e-12, abs=1e-300)
        assert r["max_abs"] == pytest.approx(float(np.max(np.abs(v))), rel=1e-12, abs=1e-300)


def test_partially_run_sweep_counts_only_finished_chunks(small_sweep, tmp_path, capsys):
    part = tmp_path / "part"
    shutil.copytree(small_sweep, part)
    (part / "results" / "chunk-00001.parquet").unlink()  # point 1: E 200, poisson 0.6
    # a chunk being written (the sweep's temp file name) must not be read
    (part / "results" / ".chunk-00001.parquet.0123abcd.tmp").write_bytes(b"PAR1 half a file")
    code, out, _ = run_cli(capsys, "summary", part)
    assert code == 0
    assert out.splitlines()[:2] == [
        ("sweep small: 3 of 4 chunks done (3 of 4 points), 6 rows; incomplete (running, or interrupted: "
        "rerun the sweep to resume)"),
        "closed-form: 4 ok (66.7%), 2 failed (33.3%)",
    ]
    for f in (part / "results").glob("chunk-*.parquet"):
        f.unlink()
    code, out, _ = run_cli(capsys, "summary", part)
    assert code == 0
    assert out.splitlines() == [
        ("sweep small: 0 of 4 chunks done (0 of 4 points), 0 rows; incomplete (running, or interrupted: "
        "rerun the sweep to resume)"),
        "closed-form: no rows",
    ]


# ------------------------------------------------------------------ hand-made chunks
def _row(point, rel, status, error="", **cols):
    base = dict(point=point, noise_force_rel=rel, noise_force_abs=0.0, noise_disp_abs=0.0, sample_every=1,
                status=status, error=error, err_E=np.nan, err_c1=np.nan, err_c2=np.nan, err_gamma=np.nan,
                fit_status="", fit_error="", fit_err_E=np.nan, fit_err_c1=np.nan)
    return {**base, **cols}


LONG = "identify: " + "the keep window holds too few samples " * 6


def _fake_sweep(folder, n_points=5, chunk=2, kind="sweep"):
    """A sweep folder with chunks 0 and 2 of 3 written: every status and reason is chosen here."""
    (folder / "results").mkdir(parents=True)
    (folder / "spec.json").write_text(json.dumps({
        "rheobatch": {"kind": kind, "version": "0"}, "name": "fake", "digest": "d", "n_points": n_points,
        "chunk": chunk, "spec": {"identify": {"methods": ["closed-form", "fit"]}}}))
    c0 = [
        _row(0, 0.0, "ok", err_E=-0.02, err_c1=0.001, err_c2=0.0, fit_status="ok", fit_err_E=1e-9, fit_err_c1=2e-9),
        _row(0, 0.01, "ok", err_E=0.01, err_c1=0.002, err_c2=0.1, fit_status="not identifiable",
             fit_error="c1 and c2 move together (cond 1.2e+09)"),
        _row(1, 0.0, "failed", "material.poisson: must be in (-1, 0.5) (got 0.6)"),
        _row(1, 0.01, "failed", "material.poisson: must be in (-1, 0.5) (got 0.6)"),
        _row(1, 0.01, "ok", err_E=0.0, err_c1=0.003, err_c2=0.2, fit_status="ok", fit_err_E=3e-3, fit_err_c1=-1e-3),
    ]
    c2 = [
        _row(4, 0.0, "failed", "material.poisson: must be in (-1, 0.5) (got 0.7)"),
        _row(4, 0.0, "implausible", "identify: E = -3.5 Pa must be > 0", fit_status="failed",
             fit_error="fit: no convergence\n  after 40 iterations"),
        _row(4, 0.0, "ok", err_E=0.01, err_c1=-0.001, err_c2=0.05, fit_status="ok", fit_err_E=-1e-9, fit_err_c1=0.0),
        _row(4, 0.01, "failed", LONG),
        _row(4, 0.01, "ok", err_E=0.02, err_c1=0.004, err_c2=0.3, fit_status="not identifiable",
             fit_error="c1 and c2 move together (cond 3.4e+10)"),
    ]
    pd.DataFrame(c0).to_parquet(folder / "results" / "chunk-00000.parquet", index=False)
    pd.DataFrame(c2).to_parquet(folder / "results" / "chunk-00002.parquet", index=False)
    return folder


@pytest.mark.e2e
def test_exact_output_of_hand_made_chunks(tmp_path, capsys):
    d = _fake_sweep(tmp_path / "fake")
    code, out, _ = run_cli(capsys, "summary", d)
    assert code == 0
    assert out.splitlines() == [
        ("sweep fake: 2 of 3 chunks done (3 of 5 points), 10 rows; incomplete (running, or interrupted: "
        "rerun the sweep to resume)"),
        "closed-form: 5 ok (50.0%), 1 implausible (10.0%), 4 failed (40.0%)",
        "fit: 3 ok (30.0%), 2 not identifiable (20.0%), 5 failed (50.0%)",
        "",
        "closed-form failure reasons (5 rows, 3 distinct):",
        # reasons that differ only in a number are one reason, the varying number shown as #
        "      3  failed: material.poisson: must be in (-1, 0.5) (got #)",
        "      1  failed: identify: the keep window holds too few samples the keep window holds too few sa...",
        "      1  implausible: identify: E = -3.5 Pa must be > 0",
        "",
        "fit failure reasons (7 rows, 4 distinct):",
        # a row whose simulation failed has no fit: failed, with the simulation's reason
        "      3  failed: material.poisson: must be in (-1, 0.5) (got #)",
        "      2  not identifiable: c1 and c2 move together (cond #)",
        "      1  failed: fit: no convergence after 40 iterations",
        "      1  failed: identify: the keep window holds too few samples the keep window holds too few sa...",
        "",
        "closed-form relative errors (fractions) of the ok rows, by noise level:",
        HEADER,
        "        0            0           0     1  E             2  -1.85e-02  -5.00e-03   8.50e-03   2.00e-02",
        "        0            0           0     1  c1            2  -9.00e-04   0.00e+00   9.00e-04   1.00e-03",
        "        0            0           0     1  c2            2   2.50e-03   2.50e-02   4.75e-02   5.00e-02",
        "        0            0           0     1  gamma         0          -          -          -          -",
        "     0.01            0           0     1  E             3   1.00e-03   1.00e-02   1.90e-02   2.00e-02",
        "     0.01            0           0     1  c1            3   2.10e-03   3.00e-03   3.90e-03   4.00e-03",
        "     0.01            0           0     1  c2            3   1.10e-01   2.00e-01   2.90e-01   3.00e-01",
        "     0.01            0           0     1  gamma         0          -          -          -          -",
        "",
        "fit relative errors (fractions) of the ok rows, by noise level:",
        HEADER,
        "        0            0           0     1  E             2  -9.00e-10   0.00e+00   9.00e-10   1.00e-09",
        "        0            0           0     1  c1            2   1.00e-10   1.00e-09   1.90e-09   2.00e-09",
        "     0.01            0           0     1  E             1   3.00e-03   3.00e-03   3.00e-03   3.00e-03",
        "     0.01            0           0     1  c1            1  -1.00e-03  -1.00e-03  -1.00e-03   1.00e-03",
    ]


def test_reasons_are_cut_to_the_width():
    lines = format_summary({"name": "w", "chunks_done": 1, "chunks_total": 1, "points_done": 1, "points_total": 1,
                            "rows": 1, "complete": True, "staging": None, "methods": {"closed-form": {
                                "rows": 1, "status": {"failed": 1}, "n_reasons": 1, "errors": [],
                                "reasons": [{"status": "failed", "reason": "x" * 300, "count": 1}]}}}, width=60)
    assert lines[-1] == "      1  failed: " + "x" * 40 + "..." and len(lines[-1]) == 60


@pytest.mark.e2e
def test_more_reasons_than_shown_are_counted(tmp_path):
    d = tmp_path / "many"
    (d / "results").mkdir(parents=True)
    (d / "spec.json").write_text(json.dumps({"rheobatch": {"kind": "sweep"}, "name": "many", "n_points": 1,
                                             "chunk": 1}))
    words = ["alpha", "beta", "gamma", "delta", "epsilon", "zeta", "eta"]
    rows = [_row(0, 0.0, "failed", f"{w} broke") for i, w in enumerate(words) for _ in range(len(words) - i)]
    pd.DataFrame(rows).drop(columns=[c for c in rows[0] if c.startswith("fit_")]) \
        .to_parquet(d / "results" / "chunk-00000.parquet", index=False)
    lines = format_summary(summarize(d))
    assert lines[3] == "closed-form failure reasons (28 rows, 7 distinct):"
    assert lines[4:10] == ["      7  failed: alpha broke", "      6  failed: beta broke",
                           "      5  failed: gamma broke", "      4  failed: delta broke",
                           "      3  failed: epsilon broke", "         ... and 2 more reasons (3 rows)"]
    assert "fit" not in summarize(d)["methods"]


@pytest.mark.e2e
def test_replacement_in_progress_is_reported(tmp_path, capsys):
    d = _fake_sweep(tmp_path / "fake")
    stage = _fake_sweep(tmp_path / ".fake.overwrite-d")
    (stage / "results" / "chunk-00002.parquet").unlink()
    code, out, _ = run_cli(capsys, "summary", d)
    assert code == 0
    assert out.splitlines()[1] == (f"replacement (sweep --overwrite, this spec) in {stage}: 1 of 3 chunks done; "
                                   "it replaces this folder when complete")


@pytest.mark.parametrize("make, message", [
    (lambda p: None, "{p} does not exist (give a folder written by rheobatch sweep)"),
    (lambda p: p.mkdir(), "{p} is not a sweep folder (no spec.json from rheobatch sweep)"),
    (lambda p: p.write_text("x"), "{p} is a file, not a sweep folder"),
    (lambda p: (p.mkdir(), (p / "run.json").write_text("{}")),
     "{p} is a simulate folder, not a sweep folder (need spec.json from rheobatch sweep)"),
    (lambda p: (p.mkdir(), (p / "spec.json").write_text('{"rheobatch": {"kind": "accuracy"}}')),
     "{p} is an accuracy study, not a sweep (see rheobatch report {p})"),
    (lambda p: (p.mkdir(), (p / "spec.json").write_text('{"name": "x"}')),
     "{p} is not a sweep folder (spec.json has no rheobatch sweep signature)"),
    (lambda p: (p.mkdir(), (p / "spec.json").write_text("{not json")),
     "{p}/spec.json cannot be read (JSONDecodeError)"),
    (lambda p: (p.mkdir(), (p / "spec.json").write_text('{"rheobatch": {"kind": "sweep"}, "chunk": 2}')),
     "{p}/spec.json: n_points must be an integer (got None)"),
])
def test_not_a_sweep_folder_is_one_line_exit_2(tmp_path, capsys, make, message):
    p = tmp_path / "d"
    make(p)
    code, out, err = run_cli(capsys, "summary", p)
    assert (code, out, err) == (2, "", f"Error: DIR: {message.format(p=p)}\n")


def test_a_damaged_chunk_is_one_line(tmp_path):
    d = _fake_sweep(tmp_path / "fake")
    (d / "results" / "chunk-00001.parquet").write_bytes(b"not parquet")
    with pytest.raises(InputError, match=r"^DIR: .*chunk-00001.parquet cannot be read"):
        summarize(d)


@pytest.mark.procs
def test_the_command_module_is_import_light():
    # `rheobatch --help` imports every command module: this one must not bring pandas or the library
    code = ("import sys, rheobatch.cli.summary; "
            "print(sorted(m for m in ('pandas', 'pyarrow', 'numpy', 'rheobatch.summary') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]"
