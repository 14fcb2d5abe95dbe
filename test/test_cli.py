"""The ``ins-gnss-fusion`` command end to end on the bundled Turin data (no ROS)."""
import json
from pathlib import Path

import numpy as np
import pytest

import ins_gnss_fusion
from ins_gnss_fusion import cli
from ins_gnss_fusion.app.replay import last_initializing
from ins_gnss_fusion.cli.common import default_dataset
from ins_gnss_fusion.analysis.metrics import PAPER_TABLE
from ins_gnss_fusion.analysis.solution_io import COLUMNS, read_solution

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "turin"
    code = cli.main(["run", "--outages", "config/outages_paper.yaml", "--out", str(out)])
    assert code == 0
    return out


def test_run_writes_the_solution_report_metrics_and_figures(paper_run):
    sol = read_solution(paper_run / "solution.csv")
    assert tuple(sol) == COLUMNS
    t = sol["t"]
    assert np.all(np.diff(t) > 0)
    assert np.median(np.diff(t)) == pytest.approx(0.1, abs=1e-9)      # 10 Hz default
    assert t[0] == pytest.approx(138001.0, abs=0.2) and t[-1] == pytest.approx(139260.0, abs=0.2)
    # seven outages of 60 s: about 7 * 60 * 10 rows without GNSS
    off = np.count_nonzero(sol["gnss_on"] == 0)
    assert 7 * 600 - 20 <= off <= 7 * 600 + 20
    report = (paper_run / "report.md").read_text()
    assert "synthesized" in report.lower() and "24.02" in report
    metrics = json.loads((paper_run / "metrics.json").read_text())
    a = metrics["outages"]["a"]
    assert set(a) >= set(PAPER_TABLE)
    for name in ("fig4_biases", "fig5_heading_specific_force", "fig6_exyz_gnss_on",
                 "fig7_trajectory", "fig8_exyz_outages"):
        png = paper_run / f"{name}.png"
        assert png.stat().st_size > 10_000, name
    meta = json.loads((paper_run / "solution.meta.json").read_text())
    assert meta["imu"]["synthesized"] is True and meta["imu"]["seed"] == 0


def test_the_paper_experiment_is_reproduced_or_beaten_where_the_gnss_allows(paper_run):
    metrics = json.loads((paper_run / "metrics.json").read_text())
    a = {k: np.array(v) for k, v in metrics["outages"]["a"].items()}
    paper = {k: np.array(v) for k, v in PAPER_TABLE.items()}
    # position drift over the outage: from 20 s on below the paper, and well below at 60 s
    assert np.all(a["E_XYZ"][1:] < paper["E_XYZ"][1:])
    assert a["E_XYZ"][-1] < 0.6 * paper["E_XYZ"][-1]
    for name in ("v_N", "v_E", "roll", "pitch", "yaw"):
        assert np.all(a[name] < paper[name]), name
    # with GNSS on, the filter is not worse than the receiver it follows (1.5 m / 2.9 m)
    on = metrics["accuracy"]["gnss_on"]
    gnss = metrics["gnss_vs_ref"]
    assert on["horizontal_rms_m"] < 1.1 * gnss["horizontal_rms_m"]
    assert on["vertical_rms_m"] < gnss["vertical_rms_m"]


def test_evaluate_reproduces_the_metrics_of_the_run(paper_run, tmp_path):
    out = tmp_path / "eval"
    assert cli.main(["evaluate", "--solution", str(paper_run / "solution.csv"),
                     "--out", str(out)]) == 0
    a = json.loads((paper_run / "metrics.json").read_text())["outages"]["a"]
    b = json.loads((out / "metrics.json").read_text())["outages"]["a"]
    for k in a:
        np.testing.assert_allclose(b[k], a[k], rtol=1e-9)
    # --no-figures: the same report and metrics, no PNG
    bare = tmp_path / "bare"
    assert cli.main(["evaluate", "--solution", str(paper_run / "solution.csv"),
                     "--no-figures", "--out", str(bare)]) == 0
    assert list(out.glob("*.png")) and not list(bare.glob("*.png"))
    assert (bare / "report.md").is_file()
    c = json.loads((bare / "metrics.json").read_text())["outages"]["a"]
    for k in a:
        np.testing.assert_allclose(c[k], a[k], rtol=1e-9)


@pytest.fixture(scope="module")
def ins_only(tmp_path_factory):
    """The whole drive INS only with an error-free IMU, with --force into a folder that
    already holds a stale solution and files of the user's own (one run for both tests)."""
    out = tmp_path_factory.mktemp("ins") / "out"
    (out / "sub").mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    (out / "sub" / "data.bin").write_bytes(b"\0\1")
    (out / "solution.csv").write_text("stale")
    assert cli.main(["run", "--ins-only", "--imu-errors", "none", "--force", "--no-figures",
                     "--out", str(out)]) == 0
    return out


def test_ins_only_with_an_error_free_imu_follows_the_truth(ins_only):
    sol = read_solution(ins_only / "solution.csv")
    assert np.all(sol["gnss_on"] == 0)
    metrics = json.loads((ins_only / "metrics.json").read_text())
    # against the 1 Hz reference the whole drive: millimetres, not the kilometres of an
    # INS with errors
    assert metrics["accuracy"]["whole_run"]["e_xyz_max_m"] < 1e-3


@pytest.mark.parametrize("argv, words", [
    (["run", "--dataset", "no/such/dir", "--out", "{out}"], "no/such/dir"),
    (["run", "--outages", "no_such.yaml", "--out", "{out}"], "no_such.yaml"),
    (["run", "--params", "{bad_params}", "--out", "{out}"], "must not be negative"),
    (["run", "--output-rate", "0", "--out", "{out}"], "output-rate"),
    (["evaluate", "--solution", "{bad_csv}", "--out", "{out}"], "bad.csv"),
])
def test_bad_arguments_give_one_line_and_status_2_and_write_nothing(argv, words, tmp_path,
                                                                      capsys):
    bad_params = tmp_path / "params.yaml"
    bad_params.write_text("ins_gnss_fusion:\n  ros__parameters:\n    imu:\n"
                          "      gyro_arw: [-1.0, 0.0, 0.0]\n")
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("t,lat\n1,2\n")
    out = tmp_path / "out"
    argv = [a.format(out=out, bad_params=bad_params, bad_csv=bad_csv) for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    assert not out.exists()


def test_an_existing_output_is_not_overwritten_without_force(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert cli.main(["run", "--ins-only", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "mine"


def test_force_replaces_our_outputs_and_nothing_else(ins_only):
    assert (ins_only / "notes.txt").read_text() == "mine"
    assert (ins_only / "sub" / "data.bin").read_bytes() == b"\0\1"
    assert read_solution(ins_only / "solution.csv")["t"].size > 1000
    # --no-figures: the report and the metrics, no PNG
    assert (ins_only / "report.md").is_file() and (ins_only / "metrics.json").is_file()
    assert not list(ins_only.glob("*.png"))


def test_the_nodes_last_initializing_line_is_the_reason(tmp_path):
    log = tmp_path / "fusion_node.log"
    log.write_text("[INFO] [1.0] [ins_gnss_fusion]: started\n"
                   "[WARN] [2.0] [ins_gnss_fusion]: diagnostics: initializing: waiting for the "
                   "first fix\n"
                   "[WARN] [3.0] [ins_gnss_fusion]: diagnostics: initializing: waiting for "
                   "speed > 3 m/s for heading (now 1.3 m/s)\n[INFO] [4.0] [x]: done\n")
    assert last_initializing(log) == "waiting for speed > 3 m/s for heading (now 1.3 m/s)"
    assert last_initializing(tmp_path / "missing.log") == ""


def test_the_dataset_default_is_found_outside_the_repository(tmp_path, monkeypatch):
    repo_dataset = (Path(ins_gnss_fusion.__file__).resolve().parents[1] / "bags" / "turin")
    monkeypatch.chdir(tmp_path)                      # no bags/turin here
    assert default_dataset() == str(repo_dataset)
    (tmp_path / "bags" / "turin").mkdir(parents=True)
    assert default_dataset() == "bags/turin"    # the working directory's comes first
