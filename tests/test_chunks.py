"""sweep.chunks: every chunk records what it is and the manifest vouches for it; a resume
checks before it trusts and moves a failure aside; readers read only vouched chunks
(issue 20 §2)."""
import json
import shutil

import pandas as pd
import pyarrow.parquet as pq
import pytest

from rheobatch import io
from rheobatch.errors import InputError
from rheobatch.summary import format_summary, summarize
from rheobatch.sweep import read_results, run_sweep, spec_from_dict

from . import scenes

SPEC = {"study": {"name": "chunks", "seed": 2, "chunk": 1},
        "base": {"mesh": scenes.BODY_MESH,
                 "protocol": {"depth": 0.01, "t_push": 8.0, "t_keep": 6.0},
                 "effects": {"inertia": False}, "output": {"dt": 0.5, "displacements": False}},
        "grid": {"axes": {"E": [200.0, 300.0, 400.0, 500.0]}}}


def norm(df):
    return df.drop(columns=["wall_time_s"]).sort_values("point").reset_index(drop=True)


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A finished sweep of SPEC (copied by each test that changes it)."""
    out = tmp_path_factory.mktemp("chunks") / "s"
    run_sweep(spec_from_dict(SPEC), out)
    return out


@pytest.fixture
def sweep(done, tmp_path):
    shutil.copytree(done, tmp_path / "s")
    return tmp_path / "s"


def chunk(folder, k):
    return folder / "results" / f"chunk-{k:05d}.parquet"


def test_each_chunk_records_what_it_is(done):
    spec = spec_from_dict(SPEC)
    manifest = io.read_manifest(done)
    assert sorted(manifest) == [0, 1, 2, 3]
    for k, rec in manifest.items():
        info = json.loads(pq.read_schema(chunk(done, k)).metadata[b"rheobatch_chunk"])
        assert info == {"index": k, "digest": spec.digest, "points": [k, k + 1], "rows": 1}
        assert rec["sha256"] == io.sha256_of(chunk(done, k)) and rec["bytes"] == chunk(done, k).stat().st_size
    meta = json.loads((done / "spec.json").read_text())
    assert meta["digest"] == spec.digest and meta["resolved"]["grid"]["n_points"] == 4


def test_a_resume_checks_every_chunk_and_reruns_the_ones_that_fail(sweep, done):
    """These all passed as finished data: a truncated chunk (a pyarrow traceback), one with a
    flipped bit (a value silently changed), a chunk copied over another (duplicate and missing
    rows), a stray extra chunk (more rows in the sweep's count than in summary's)."""
    data = chunk(sweep, 0).read_bytes()
    chunk(sweep, 0).write_bytes(data[: len(data) // 2])  # cut short
    b = bytearray(chunk(sweep, 1).read_bytes())
    b[len(b) // 3] ^= 0x01  # one flipped bit, same size
    chunk(sweep, 1).write_bytes(bytes(b))
    shutil.copy(chunk(sweep, 2), chunk(sweep, 3))  # copied over another
    shutil.copy(chunk(sweep, 2), chunk(sweep, 9))  # a chunk the spec does not have
    stats = run_sweep(spec_from_dict(SPEC), sweep)
    assert (stats["chunks_skipped"], stats["chunks_run"]) == (1, 3)
    rejected = sweep / "results" / "rejected"
    assert sorted(p.name for p in rejected.iterdir()) == [f"chunk-{k:05d}.parquet" for k in (0, 1, 3, 9)]
    notes = "\n".join(stats["notes"])
    for k, why in ((0, "it has 1"), (1, "its sha256 differs from the manifest's"), (3, "its sha256 differs"),
                   (9, "the spec has no such chunk")):
        assert f"{chunk(sweep, k)} failed its check ({why}" in notes, notes
    assert notes.count("moved to results/rejected/") == 4 and notes.count("and run again") == 3
    pd.testing.assert_frame_equal(norm(read_results(sweep)), norm(read_results(done)), check_exact=True)
    s = summarize(sweep)
    assert s["complete"] and s["rows"] == 4 and s["skipped"] == 0


def test_overwrite_names_the_chunks_a_resume_set_aside(sweep):
    """After a resume moved a damaged chunk to results/rejected/, --overwrite refused the sweep
    "holds results/rejected/, which rheobatch did not write"; it names what they are, and an
    empty rejected/ is no obstacle."""
    b = bytearray(chunk(sweep, 1).read_bytes())
    b[len(b) // 3] ^= 0x01
    chunk(sweep, 1).write_bytes(bytes(b))
    run_sweep(spec_from_dict(SPEC), sweep)
    with pytest.raises(InputError, match=r"^--out: .*/s holds results/rejected/ \(1 chunk file a resume set aside "
                       r"because it failed the check; rheobatch never deletes them\); refusing to replace it: move "
                       r"results/rejected/ out of it \(or delete it\) first, or choose another folder$"):
        run_sweep(spec_from_dict(SPEC), sweep, overwrite=True)
    (sweep / "results" / "rejected" / "chunk-00001.parquet").unlink()
    run_sweep(spec_from_dict(SPEC), sweep, overwrite=True)
    assert sorted(p.name for p in (sweep / "results").iterdir()) == [f"chunk-{k:05d}.parquet" for k in range(4)]


def test_a_manifest_line_cut_by_a_crash_costs_one_chunk(sweep, done):
    """A kill in the middle of an append: that chunk is not trusted, and the next line is whole."""
    text = (sweep / io.MANIFEST).read_text().splitlines()
    (sweep / io.MANIFEST).write_text("\n".join(text[:-1]) + "\n" + text[-1][:20])
    last = json.loads(text[-1])["chunk"]
    stats = run_sweep(spec_from_dict(SPEC), sweep)
    assert stats["chunks_run"] == 1
    assert f"{chunk(sweep, last)} failed its check (the manifest does not list it)" in stats["notes"][0]
    assert sorted(io.read_manifest(sweep)) == [0, 1, 2, 3]
    pd.testing.assert_frame_equal(norm(read_results(sweep)), norm(read_results(done)), check_exact=True)


def test_readers_read_only_the_chunks_the_manifest_vouches_for(sweep, capsys):
    shutil.copy(chunk(sweep, 0), sweep / "results" / "chunk-mine.parquet")
    shutil.copy(chunk(sweep, 0), chunk(sweep, 7))
    shutil.copy(chunk(sweep, 1), chunk(sweep, 2))  # same size? then its sha256 or its metadata tells
    df = read_results(sweep)
    assert len(df) == 3 and df.attrs["skipped"] == 3 and sorted(df.point) == [0, 1, 3]
    s = summarize(sweep)
    assert (s["rows"], s["skipped"], s["chunks_done"]) == (3, 3, 3)
    assert "3 entries in results/ not read: not a chunk this sweep's manifest vouches for (a stray, damaged or " \
           "replaced file)" in format_summary(s)


def test_summary_refuses_a_spec_json_edited_by_hand(sweep):
    meta = json.loads((sweep / "spec.json").read_text())
    meta["n_points"] = 2
    (sweep / "spec.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match=r"^DIR: .*/spec\.json does not match its digest \(n_points, chunk or the "
                                         r"spec were edited by hand\); rheobatch reads only what it wrote"):
        summarize(sweep)
