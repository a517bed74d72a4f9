import xml.etree.ElementTree as ET

import pytest

from rheobatch.studies import load_study, run_accuracy
from rheobatch.sweep import run_sweep, spec_from_dict

from .cli_helpers import run_cli
from .test_studies import SPECS, TINY_BASE

PNG = b"\x89PNG\r\n\x1a\n"


def assert_png(path):
    assert path.exists(), path
    data = path.read_bytes()
    assert data[:8] == PNG and len(data) > 1000
    import matplotlib.image as mpimg
    img = mpimg.imread(path)
    assert img.shape[0] > 100 and img.shape[1] > 100


@pytest.fixture(scope="module")
def sim(case2_dir, tmp_path_factory):
    import shutil
    out = tmp_path_factory.mktemp("r") / "sim"
    shutil.copytree(case2_dir, out)  # the report writes into the folder
    return out


def test_simulation_report(sim, capsys):
    code, out, err = run_cli(capsys, "report", sim)
    assert code == 0, err
    for name in ("fig4_deformed.png", "fig5_displacements.png", "fig6_bottom_forces.png"):
        assert_png(sim / "report" / name)
    md = (sim / "report" / "report.md").read_text()
    assert "fig6_bottom_forces.png" in md and "Peak total bottom force" in md


def test_sweep_and_accuracy_reports(tmp_path, capsys):
    spec = spec_from_dict({"study": {"name": "r", "seed": 1, "chunk": 4}, "base": TINY_BASE,
                           "grid": {"axes": {"E": [200.0, 300.0], "c2": [400.0, 500.0]}},
                           "noise": {"replicates": 3, "force_rel": [0.0, 0.01]}})
    run_sweep(spec, tmp_path / "s")
    assert run_cli(capsys, "report", tmp_path / "s")[0] == 0
    assert_png(tmp_path / "s" / "report" / "bias_heatmap.png")
    assert_png(tmp_path / "s" / "report" / "noise_box.png")
    run_accuracy(load_study(SPECS / "accuracy-tiny.toml"), tmp_path / "a")
    assert run_cli(capsys, "report", tmp_path / "a")[0] == 0
    assert_png(tmp_path / "a" / "report" / "pareto.png")


def test_report_rejects_other_folders(tmp_path, capsys):
    code, _, err = run_cli(capsys, "report", tmp_path)
    assert code == 2 and err == f"Error: DIR: {tmp_path} is not a simulate, sweep or accuracy-study folder\n"


def test_export_vtu(sim, capsys):
    import meshio
    code, out, err = run_cli(capsys, "export-vtu", sim, "--every", "20")
    assert code == 0, err
    pvd = ET.parse(sim / "vtu" / "run.pvd").getroot()
    sets = pvd.findall("./Collection/DataSet")
    assert len(sets) == 21  # 401 output times, every 20th
    m = meshio.read(sim / "vtu" / sets[-1].get("file"))
    assert m.points.shape == (125, 3) and m.cells[0].data.shape == (384, 4)
    assert m.point_data["displacement"][:, 1].min() == pytest.approx(-0.01)
