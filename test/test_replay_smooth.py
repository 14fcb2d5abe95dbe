"""``replay --smooth``: the RTS smoother over the replay's offline rebuild (post-processing).

The bag is the first 35 s of the Turin sample bag without its custom data: a user's bag with
a ground truth, scored against its own GNSS. With a 12 s outage: the recorded offline rebuild
and its smoothed solution (same rows, never larger sigmas), then ``replay --smooth`` through
the live graph with the sigma-point filter (the smoothed files and figures beside the
forward ones, the node's filter in the metadata), and a replay whose filter never starts,
which ends in one line."""
import contextlib
import io
import json
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from ins_gnss_fusion import cli
from ins_gnss_fusion.app import bag_run, smoothing
from ins_gnss_fusion.app.run import smooth_result
from ins_gnss_fusion.analysis.solution_io import COLUMNS, read_solution
from ins_gnss_fusion.data.bag_read import read_bag_arrays
from ins_gnss_fusion.data.outages import OutageSchedule, load_outages
from short_bags import cut_bag

pytestmark = pytest.mark.graph

SAMPLE = Path(__file__).resolve().parent.parent / "bags" / "turin_sample"
SPAN = 35.0
#: the outage: start and duration, s after the first IMU sample
OUTAGE = (15.0, 12.0)
#: the node's parameters of the graph's replay: the sigma-point filter, the bag's lever arm
UKF_PARAMS = "filter:\n  type: ukf\ngnss:\n  lever_arm: [0.0, 0.0, -0.219]\n"
SECTION = f"## Smoothed solution ({smoothing.POST}) beside the forward filter"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("smooth")
    cut_bag(SAMPLE, d / "bag", 0.0, SPAN, custom=False)
    (d / "outages.yaml").write_text("time_reference: first_imu\noutages:\n"
                                    f"  - {{start: {OUTAGE[0]}, duration: {OUTAGE[1]}}}\n")
    (d / "ukf.yaml").write_text(UKF_PARAMS)
    return d


def test_the_smoothed_rebuild_has_the_forward_rows_and_never_larger_sigmas(inputs):
    arrays = read_bag_arrays(inputs / "bag")
    assert not bag_run.is_turin_bag(arrays) and arrays["truth"]
    values = bag_run.replay_values(arrays, None, "truth", 10.0)
    schedule = load_outages(inputs / "outages.yaml")
    t_first = float(arrays["imu"]["t"][0])
    fwd = bag_run.rebuild(arrays, values, schedule, t_first, 10.0, record=True)
    records = fwd.extras.pop("record")
    assert len(records) > 600                 # a step every 0.05 s, and one at each update
    # recording changes nothing: the solution is still the one the replay must give
    plain = bag_run.rebuild(arrays, values, schedule, t_first, 10.0).solution
    for c in COLUMNS:
        np.testing.assert_array_equal(fwd.solution[c], plain[c], err_msg=c)
    sm = smoothing.smooth_run(fwd, records).solution
    assert tuple(sm) == tuple(fwd.solution) == COLUMNS
    np.testing.assert_array_equal(sm["t"], fwd.solution["t"])
    np.testing.assert_array_equal(sm["gnss_on"], fwd.solution["gnss_on"])
    assert np.abs(sm["lat"] - fwd.solution["lat"]).max() > 0.0
    for c in ("lat_std", "lon_std", "h_std"):
        assert np.all(sm[c] <= fwd.solution[c] * (1.0 + 1e-9)), c
    # mid-outage the fixes after it tell far more than the forward filter knew
    mid = np.argmin(np.abs(fwd.solution["t"] - t_first - (OUTAGE[0] + OUTAGE[1] / 2)))
    for c in ("lat_std", "lon_std"):
        assert sm[c][mid] < 0.5 * fwd.solution[c][mid], c


def test_smoothing_a_rebuild_without_a_filter_is_one_warning_line(inputs, capsys):
    # no GNSS: the auto-initialization never starts the filter, nothing is recorded
    arrays = dict(read_bag_arrays(inputs / "bag"), gnss={})
    values = bag_run.replay_values(arrays, None, "auto", 10.0)
    result = bag_run.rebuild(arrays, values, OutageSchedule.none(),
                             float(arrays["imu"]["t"][0]), 10.0, record=True)
    assert result.extras["record"] == [] and not len(result.solution["t"])
    assert smooth_result(result, "replay") is None
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "warning: --smooth" in err[0] and "no step record" in err[0]


@pytest.fixture(scope="module")
def replayed(inputs):
    out = inputs / "replay"
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = cli.main(["replay", str(inputs / "bag"), "--outages",
                         str(inputs / "outages.yaml"), "--params", str(inputs / "ukf.yaml"),
                         "--smooth", "--out", str(out)])
    assert code == 0
    return out, stdout.getvalue()


def test_replay_smooth_writes_the_smoothed_solution_of_the_graphs_rows(replayed, inputs):
    out, _ = replayed
    fwd = read_solution(out / "solution.csv")
    sm = read_solution(out / smoothing.SMOOTHED_FILE)
    assert tuple(sm) == tuple(fwd) == COLUMNS
    np.testing.assert_allclose(sm["t"], fwd["t"], rtol=0.0, atol=1e-6)
    np.testing.assert_array_equal(sm["gnss_on"], fwd["gnss_on"])
    inside = load_outages(inputs / "outages.yaml").in_outage(sm["t"], sm["t"][0])
    assert np.count_nonzero(inside) >= 119 and not sm["gnss_on"][inside].any()
    meta = json.loads((out / "solution.meta.json").read_text())
    # the graph gave the offline rebuild's rows, which were smoothed
    assert meta["replay_vs_offline"]["max_position_diff_m"] < 1e-6
    # the node ran the filter of the parameters file, and the metadata says so
    node = yaml.safe_load((out / "fusion_node.params.yaml").read_text())
    assert node["/**/ins_gnss_fusion"]["ros__parameters"]["filter"]["type"] == "ukf"
    assert meta["filter"] == "ukf"


def test_replay_smooth_puts_the_smoothed_figures_beside_the_forward_ones(replayed):
    out, stdout = replayed
    m = json.loads((out / "metrics.json").read_text())
    s = m["smoothed"]
    assert smoothing.POST in s["what"] and s["file"] == smoothing.SMOOTHED_FILE
    # in the outage the smoothed solution stays far closer to the fixes it was not given
    d_f, d_s = m["outage_drift"]["outages"][0], s["outage_drift"]["outages"][0]
    assert d_s["n_fixes"] == d_f["n_fixes"] == 60
    assert d_s["last_horizontal_m"] < 0.5 * d_f["last_horizontal_m"]
    assert d_s["max_horizontal_m"] < d_f["max_horizontal_m"]
    assert s["position_residuals"]["n_used"] == m["position_residuals"]["n_used"]
    # the bag's truth scores both
    assert s["truth"]["gnss_on"]["n_samples"] == m["truth"]["gnss_on"]["n_samples"] > 0
    assert "E_XYZ" in s["truth"]["outages"]["a"]
    report = (out / "report.md").read_text()
    section = report[report.index(SECTION):]
    assert "## Against the bag's ground truth" in report[:report.index(SECTION)]
    # every paragraph and table of it says it is post-processing
    blocks = [b for b in section.split("\n\n") if b.strip()]
    assert len(blocks) >= 7
    assert all(smoothing.POST in b for b in blocks), [b for b in blocks
                                                      if smoothing.POST not in b]
    assert "GNSS-on residuals (solution - fix), forward / smoothed" in section
    assert "| 1 | " in section and "| E_XYZ, m |" in section
    assert f"{smoothing.SMOOTHED_FILE} ({smoothing.POST}" in stdout
    assert f"forward/smoothed ({smoothing.POST})" in stdout


def test_a_replay_whose_filter_never_starts_ends_in_one_line(inputs, tmp_path, capsys):
    # every fix withheld: the node never initializes itself, and publishes nothing
    cut_bag(SAMPLE, tmp_path / "bag", 0.0, 6.0, custom=False)
    (tmp_path / "all.yaml").write_text("time_reference: first_imu\noutages:\n"
                                       "  - {start: 0.0, duration: 100.0}\n")
    out = tmp_path / "out"
    assert cli.main(["replay", str(tmp_path / "bag"), "--init", "auto", "--outages",
                     str(tmp_path / "all.yaml"), "--smooth", "--out", str(out)]) == 1
    err = [line for line in capsys.readouterr().err.splitlines()
           if not line.startswith("replay: ")]           # (the player's progress)
    assert len(err) == 1 and "error: the fusion node gave 0 solution rows" in err[0], err
    assert not (out / smoothing.SMOOTHED_FILE).exists()
