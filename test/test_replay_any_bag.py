"""A user's recording end to end, as the README gives it: the walk's RTKLIB .pos and IMU CSV
imported into a bag (`convert`), a parameters file from its standstills (`calibrate`), then
`replay` through the live graph with no ground truth (`--init auto`), scored against the
bag's own GNSS, and equal to the offline run on the same data."""
import json
from pathlib import Path

import pytest

from ins_gnss_fusion import cli, config

WALK = Path(__file__).resolve().parent.parent / "bags" / "walk_0827"
CONFIG = Path(__file__).resolve().parent.parent / "config"


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    d = tmp_path_factory.mktemp("walk")
    bag = d / "bag"
    assert cli.main(["convert", "--pos", str(WALK / "gnss_1730_sf.pos"),
                     "--imu-csv", str(WALK / "imu_1730_sf.csv"),
                     "--imu-columns", str(CONFIG / "walk_0827_imu_columns.yaml"),
                     "--out", str(bag)]) == 0
    params = d / "params.yaml"
    assert cli.main(["calibrate", str(bag), "--out", str(params)]) == 0
    out = d / "replay"
    assert cli.main(["replay", str(bag), "--params", str(CONFIG / "walk_0827.yaml"),
                     "--outages", str(CONFIG / "outages_walk.yaml"), "--out", str(out)]) == 0
    return d, bag, params, out


def test_calibrate_writes_the_committed_walk_profile(walk):
    _, _, params, _ = walk
    written = config.load_params_file(params)
    profile = config.load_params_file(CONFIG / "walk_0827.yaml")
    assert profile.pop("init.heading_speed") == 0.8          # the one line added by hand
    assert written == profile
    config.validate(written)


def test_replay_without_truth_is_scored_against_the_gnss(walk):
    _, _, _, out = walk
    m = json.loads((out / "metrics.json").read_text())
    meta = m["meta"]
    assert meta["init"] == "auto"
    assert meta["replay_vs_offline"]["max_position_diff_m"] < 1e-6
    res = m["position_residuals"]
    assert res["n_used"] > 350 and res["horizontal_rms_m"] < 0.15     # 0.062 m measured
    drift = m["outage_drift"]["outages"][0]
    assert drift["n_fixes"] == 60 and 0.2 < drift["last_horizontal_m"] < 10.0
    assert int(meta["counts"]["node_diagnostics"]["gnss_pos gated"]) == 0
    assert (out / "report.md").is_file() and len(list(out.glob("*.png"))) >= 5
    kv = meta["counts"]["node_diagnostics"]
    assert int(kv["zupt applied"]) > 0 and int(kv["zaru applied"]) > 0


def test_replay_refuses_init_truth_without_a_truth_topic(walk, tmp_path):
    _, bag, _, _ = walk
    assert cli.main(["replay", str(bag), "--init", "truth", "--out", str(tmp_path / "o")]) == 1


def test_replay_names_a_missing_imu_topic(walk, tmp_path):
    _, bag, _, _ = walk
    assert cli.main(["replay", str(bag), "--imu-topic", "/nope", "--out",
                     str(tmp_path / "o")]) == 2


def test_evaluate_scores_a_solution_against_the_bag(walk, tmp_path):
    _, bag, _, out = walk
    ev = tmp_path / "ev"
    assert cli.main(["evaluate", "--solution", str(out / "solution.csv"), "--bag", str(bag),
                     "--params", str(CONFIG / "walk_0827.yaml"),
                     "--outages", str(CONFIG / "outages_walk.yaml"), "--out", str(ev)]) == 0
    a = json.loads((ev / "metrics.json").read_text())
    b = json.loads((out / "metrics.json").read_text())
    # the same figures as the replay's own report
    assert a["position_residuals"]["horizontal_rms_m"] == \
        pytest.approx(b["position_residuals"]["horizontal_rms_m"], rel=1e-9)
    assert a["outage_drift"]["outages"][0]["last_horizontal_m"] == \
        pytest.approx(b["outage_drift"]["outages"][0]["last_horizontal_m"], rel=1e-9)
