"""``make demo``'s command on a machine that has no converted bag yet: it converts the
dataset, then replays it through the live graph and writes the report (a fresh clone's
first minute: this branch once crashed while every tree that already held a bag passed),
and the replay it runs: lossless, the offline run's numbers, evaluated like a run."""
import contextlib
import io
import json
import os

import numpy as np
import pytest

from ins_gnss_fusion import cli
from ins_gnss_fusion.analysis.solution_io import read_solution
from ins_gnss_fusion.app.demo import demo_bag_matches
from ins_gnss_fusion.data.bag_read import read_custom_data

pytestmark = pytest.mark.graph


#: the demo's drive (s) and its outage (start, duration; s after the first IMU sample)
DURATION, OUTAGE = 40.0, (15.0, 15.0)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """``demo`` from no bag: it converts 40 s of the drive, then replays it through the graph
    (player, outage injector, fusion node, recorder as separate processes)."""
    d = tmp_path_factory.mktemp("demo")
    bag, out = d / "turin_bag", d / "results"
    schedule = d / "outage.yaml"
    schedule.write_text("time_reference: first_imu\noutages:\n"
                        f"  - {{start: {OUTAGE[0]}, duration: {OUTAGE[1]}}}\n",
                        encoding="utf-8")
    assert not bag.exists()
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    with contextlib.redirect_stderr(io.StringIO()) as err:
        code = cli.main(["demo", "--duration", str(DURATION), "--bag", str(bag), "--outages",
                         str(schedule), "--out", str(out)])
    assert code == 0, err.getvalue()
    return bag, out, err.getvalue()


def test_demo_converts_when_no_bag_is_there_then_replays_and_reports(demo):
    bag, out, err = demo
    assert "== convert" in err and "reusing" not in err
    custom = read_custom_data(bag)
    assert json.loads(custom["ins_gnss_fusion.span"])["duration_limit_s"] == DURATION
    assert custom["ins_gnss_fusion.seed"] == "0"
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "in the ROS 2 graph" in report and "| E_XYZ" in report
    assert (out / "fig8_exyz_outages.png").is_file() and (out / "solution.csv").is_file()


def test_lossless_counts_in_equal_counts_out(demo):
    _, out, _ = demo
    meta = json.loads((out / "solution.meta.json").read_text())
    c = meta["counts"]
    assert c["imu_in"] == 200 * DURATION and c["imu_node"] == c["imu_in"]
    # the injector withheld the outage's 5 Hz fixes, the node got all the others
    assert c["fix_node"] == c["fix_in"] - 5 * OUTAGE[1] == c["fix_relayed"]
    # one output every 0.1 s of the drive
    assert c["odometry_out"] == 10 * DURATION
    assert (out / "output_bag" / "metadata.yaml").is_file()
    # the CPU each process spent while the bag played, and the graph's share in the report
    cpu = meta["graph_cpu_s"]
    assert set(cpu) == {"player", "injector", "fusion_node", "recorder"}
    assert 0.0 < cpu["fusion_node"] <= (os.cpu_count() or 1) * meta["graph_time_s"]
    # the node was told to finish (sort_window:=0), not left to its idle flush
    assert meta["graph_finished_by_parameter"] is True


def test_the_replay_gives_the_offline_numbers(demo):
    _, out, _ = demo
    cmp_ = json.loads((out / "solution.meta.json").read_text())["replay_vs_offline"]
    assert cmp_["rows_compared"] >= 10 * DURATION - 5
    assert cmp_["max_position_diff_m"] < 1e-6
    assert cmp_["max_attitude_diff_rad"] < 1e-9


def test_the_replay_is_evaluated_like_a_run(demo):
    _, out, _ = demo
    sol = read_solution(out / "solution.csv")
    t = sol["t"] - sol["t"][0]
    off = (sol["gnss_on"] == 0) & (t > 0.5)    # the first row comes before the first fix
    start, end = OUTAGE[0], OUTAGE[0] + OUTAGE[1]
    assert np.all((t[off] >= start - 0.1) & (t[off] < end + 0.1))
    assert np.count_nonzero(off) >= 10 * OUTAGE[1] - 1
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["accuracy"]["gnss_on"]["horizontal_rms_m"] < 2.0
    assert (out / "fig8_exyz_outages.png").stat().st_size > 10_000


def test_the_demo_reuses_a_bag_only_of_its_own_seed_and_duration():
    span = json.dumps({"t_start": 0.0, "t_end": 60.0, "duration_limit_s": 60.0})
    custom = {"ins_gnss_fusion.seed": "0", "ins_gnss_fusion.span": span}
    assert demo_bag_matches(custom, 0, 60.0)
    assert not demo_bag_matches(custom, 1, 60.0)
    assert not demo_bag_matches(custom, 0, None)
    whole = dict(custom, **{"ins_gnss_fusion.span": json.dumps({"duration_limit_s": None})})
    assert demo_bag_matches(whole, 0, None) and not demo_bag_matches(whole, 0, 60.0)
