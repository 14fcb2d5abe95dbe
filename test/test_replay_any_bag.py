"""A user's recording end to end, as the README gives it: the walk's RTKLIB .pos and IMU CSV
imported into a bag (`convert`), a parameters file from its standstills (`calibrate`), then
`replay` through the live graph with no ground truth (`--init auto`), scored against the
bag's own GNSS, and equal to the offline run on the same data."""
import json
from pathlib import Path

import pytest

from ins_gnss_fusion import cli, config
from tolerance import differences

pytestmark = pytest.mark.graph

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
    # the heading speed too: a walk never reaches the default 3 m/s (calibrate sets it)
    assert profile["init.heading_speed"] == written["init.heading_speed"] == 0.8
    # the figures to 1e-9 relative: another CPU's BLAS changes their last digits
    assert not differences(written, profile)
    config.validate(written)


def test_replay_without_truth_is_scored_against_the_gnss(walk):
    _, _, _, out = walk
    m = json.loads((out / "metrics.json").read_text())
    meta = m["meta"]
    assert meta["init"] == "auto"
    assert meta["replay_vs_offline"]["max_position_diff_m"] < 1e-6
    res = m["position_residuals"]
    # 0.027 m measured; 0.054 m before calibrate found the velocity's validity time
    assert res["n_used"] > 350 and res["horizontal_rms_m"] < 0.04
    drift = m["outage_drift"]["outages"][0]
    assert drift["n_fixes"] == 60 and 0.2 < drift["last_horizontal_m"] < 10.0
    # the 15 s outage's table reaches its 15 s column: its last withheld fix (14.75 s)
    at = dict(zip(m["outage_drift"]["drift_times_s"], drift["horizontal_at_m"]))
    assert at[15.0] == pytest.approx(drift["last_horizontal_m"])
    # the timing it used (the walk's velocity valid 0.13 s early) and the clock's estimate
    timing = meta["timing"]
    assert -0.15 < timing["gnss_vel_time_offset"] < -0.11 and timing["clock_states"]
    assert abs(timing["estimated"]["offset_last_s"]) < 0.5
    text = (out / "report.md").read_text()
    assert "timing used: imu.time_offset" in text and "estimated by the clock states" in text
    # the innovations of the offline run that the replay reproduces, with the gate's share
    nis = m["nis"]
    assert nis["gnss_pos"]["refused_share"] < 0.01 and nis["gnss_vel"]["refused_share"] < 0.01
    assert 0.2 < nis["gnss_pos"]["mean_over_dof"] < 3.0
    assert "refused by the gate" in text
    assert int(meta["counts"]["node_diagnostics"]["gnss_pos gated"]) == 0
    assert (out / "report.md").is_file() and len(list(out.glob("*.png"))) >= 5
    kv = meta["counts"]["node_diagnostics"]
    assert int(kv["zupt applied"]) > 0 and int(kv["zaru applied"]) > 0


def test_replay_refuses_init_truth_without_a_truth_topic(walk, tmp_path, capsys):
    _, bag, _, _ = walk
    assert cli.main(["replay", str(bag), "--init", "truth", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no usable ground-truth topic" in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, words", [
    (["replay", "{bag}", "--output-rate", "0", "--out", "{out}"], "--output-rate"),
    (["replay", "{bag}", "--params", "{bad}", "--out", "{out}"], "must not be negative"),
    (["calibrate", "{bag}", "--min-standstill", "100", "--out", "{out}"],
     "nothing to calibrate: no standstill of 100 s"),
    (["calibrate", "{bag}", "--min-standstill", "-1", "--out", "{out}"], "--min-standstill"),
    (["calibrate", "{bag}", "--fix-topic", "/gnss/fix", "--out", "{out}"],
     "its fix topics: /gnss/fix_raw"),
    (["calibrate", "{bag}", "--imu-topic", "/gnss/fix_raw", "--out", "{out}"],
     "given as both the IMU and the fix topic"),
    (["gnss-drift", "{bag}", "--vel-topic", "/gnss/vel", "--out", "{out}"],
     "its velocity topics: /gnss/vel_raw"),
    (["nhc-frame", "{solution}", "--min-speed", "-1", "--out", "{out}"], "--min-speed"),
    (["batch", "{bag}", "--params", "{bad}", "--out", "{out}"], "must not be negative"),
    (["batch", "{bag}", "--imu-topic", "/imu", "--out", "{out}"], "its IMU topics: /imu/data"),
    (["batch", "{bag}", "--imu-topic", "/gnss/fix_raw", "--out", "{out}"],
     "/gnss/fix_raw is given as both the IMU and the fix topic"),
    (["replay", "{bag}", "--init", "truth", "--params", "{good}", "--out", "{out}"],
     "{bag}: --init truth"),
])
def test_a_users_mistakes_give_one_line_and_status_2_and_write_nothing(walk, tmp_path,
                                                                        capsys, argv, words):
    _, bag, _, replay = walk
    bad = tmp_path / "bad.yaml"
    bad.write_text("ins_gnss_fusion:\n  ros__parameters:\n    imu:\n"
                   "      gyro_arw: [-1.0, 0.0, 0.0]\n")
    out = tmp_path / "out"
    argv = [a.format(bag=bag, out=out, bad=bad, solution=replay / "solution.csv",
                     good=CONFIG / "walk_0827.yaml") for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    words = words.format(bag=bag)
    assert len(err) == 1 and words in err[0], err
    assert not out.exists()


def test_an_outage_outside_the_bag_is_a_warning_not_a_crash(walk, tmp_path, capsys):
    _, bag, _, out = walk
    far = tmp_path / "far.yaml"
    far.write_text("time_reference: first_imu\noutages:\n  - {start: 5000, duration: 60}\n")
    ev = tmp_path / "ev"
    assert cli.main(["evaluate", "--solution", str(out / "solution.csv"), "--bag", str(bag),
                     "--outages", str(far), "--out", str(ev)]) == 0
    text = capsys.readouterr()
    assert "outage 1 (60 s) withheld no fix" in text.err and "Traceback" not in text.err
    # evaluate writes no solution.csv, and says only what it wrote
    assert f"wrote {ev}/report.md, metrics.json" in text.out and "solution.csv" not in text.out
    assert not (ev / "solution.csv").exists() and (ev / "report.md").is_file()


def test_an_engine_that_never_initializes_says_what_it_waits_for(walk):
    from ins_gnss_fusion.data.bag_read import read_bag_arrays
    from ins_gnss_fusion.data.outages import OutageSchedule
    from ins_gnss_fusion.app.bag_run import rebuild, replay_values
    _, bag, params, _ = walk
    arrays = read_bag_arrays(bag)
    values = replay_values(arrays, params, "auto", 10.0)
    values["init.heading_speed"] = 3.0          # the default, which a walk never reaches
    result = rebuild(arrays, values, OutageSchedule.none(), float(arrays["imu"]["t"][0]), 10.0)
    assert len(result.solution["t"]) == 0
    assert result.extras["engine_state"].startswith("initializing: waiting for speed > 3 m/s")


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
    # --no-figures: the same metrics, no PNG
    bare = tmp_path / "bare"
    assert cli.main(["evaluate", "--solution", str(out / "solution.csv"), "--bag", str(bag),
                     "--params", str(CONFIG / "walk_0827.yaml"), "--no-figures",
                     "--outages", str(CONFIG / "outages_walk.yaml"), "--out", str(bare)]) == 0
    assert list(ev.glob("*.png")) and not list(bare.glob("*.png"))
    c = json.loads((bare / "metrics.json").read_text())
    assert c["position_residuals"] == pytest.approx(a["position_residuals"], rel=1e-12)


def test_evaluate_of_a_bags_solution_without_the_bag_is_one_line(walk, tmp_path, capsys):
    """Without --bag, evaluate scores against the Turin reference: a solution of the walk
    has no row there. One line that says so and names --bag, status 2, nothing written."""
    _, _, _, out = walk
    ev = tmp_path / "ev"
    assert cli.main(["evaluate", "--solution", str(out / "solution.csv"), "--no-figures",
                     "--out", str(ev)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not within the reference" in err[0] and "--bag" in err[0], err
    assert not ev.exists()
