"""``ins-gnss-fusion convert`` and ``replay`` end to end: the bundled 90 s sample bag through
the live graph (player, outage injector, fusion node, recorder as separate processes)."""
import json
import os

import numpy as np
import pytest

from ins_gnss_fusion import cli
from ins_gnss_fusion.analysis.solution_io import read_solution
from ins_gnss_fusion.data.bag_read import read_bag_arrays, read_custom_data

pytestmark = pytest.mark.graph

SAMPLE = "bags/turin_sample"


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "sample"
    # an outage inside the sample: 30 s to 50 s after the first IMU sample
    sched = out.parent / "outage.yaml"
    sched.write_text("time_reference: first_imu\noutages:\n  - {start: 30.0, duration: 20.0}\n")
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    code = cli.main(["replay", SAMPLE, "--outages", str(sched), "--out", str(out)])
    assert code == 0
    return out


def test_lossless_counts_in_equal_counts_out(replayed):
    meta = json.loads((replayed / "solution.meta.json").read_text())
    c = meta["counts"]
    assert c["imu_in"] == 18000 and c["imu_node"] == c["imu_in"]
    # the injector withheld 20 s of 5 Hz fixes, the node got all the others
    assert c["fix_node"] == c["fix_in"] - 100 == c["fix_relayed"]
    # one output every 0.1 s of the 90 s
    assert c["odometry_out"] == 900
    assert (replayed / "output_bag" / "metadata.yaml").is_file()
    # the CPU each process spent while the bag played, and the graph's share in the report
    cpu = meta["graph_cpu_s"]
    assert set(cpu) == {"player", "injector", "fusion_node", "recorder"}
    assert 0.0 < cpu["fusion_node"] <= (os.cpu_count() or 1) * meta["graph_time_s"]
    # the node was told to finish (sort_window:=0), not left to its idle flush
    assert meta["graph_finished_by_parameter"] is True
    assert "in the ROS 2 graph" in (replayed / "report.md").read_text()


def test_the_replay_gives_the_offline_numbers(replayed):
    cmp_ = json.loads((replayed / "solution.meta.json").read_text())["replay_vs_offline"]
    assert cmp_["rows_compared"] >= 895
    assert cmp_["max_position_diff_m"] < 1e-6
    assert cmp_["max_attitude_diff_rad"] < 1e-9


def test_the_replay_is_evaluated_like_a_run(replayed):
    sol = read_solution(replayed / "solution.csv")
    t = sol["t"] - sol["t"][0]
    off = (sol["gnss_on"] == 0) & (t > 0.5)    # the first row comes before the first fix
    assert np.all((t[off] >= 29.9) & (t[off] < 50.1))
    assert np.count_nonzero(off) >= 199
    metrics = json.loads((replayed / "metrics.json").read_text())
    assert metrics["accuracy"]["gnss_on"]["horizontal_rms_m"] < 2.0
    assert (replayed / "fig8_exyz_outages.png").stat().st_size > 10_000


def test_convert_writes_a_bag_that_reads_back(tmp_path):
    out = tmp_path / "bag"
    assert cli.main(["convert", "--duration", "5", "--out", str(out)]) == 0
    arrays = read_bag_arrays(out)
    assert len(arrays["imu"]["t"]) == 1000 and len(arrays["gnss"]["t"]) == 25
    custom = read_custom_data(out)
    assert custom["ins_gnss_fusion.imu_synthesized"] == "true"
    assert cli.main(["convert", "--duration", "5", "--out", str(out)]) == 2   # no --force


def test_ros_env_keeps_dds_local_and_brings_the_fast_dds_profile():
    from ins_gnss_fusion.ros.graph import FASTDDS_PROFILE, PROFILE_VARIABLES, ros_env
    assert FASTDDS_PROFILE.is_file()
    env = ros_env({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_DOMAIN_ID": "7"})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["ROS_DOMAIN_ID"] == "7"
    assert all(env[k] == str(FASTDDS_PROFILE) for k in PROFILE_VARIABLES)
    # an empty variable is no choice; a profile of the caller's own is left alone
    assert ros_env({"FASTRTPS_DEFAULT_PROFILES_FILE": ""})["FASTDDS_DEFAULT_PROFILES_FILE"] \
        == str(FASTDDS_PROFILE)
    mine = ros_env({"FASTDDS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"})
    assert mine["FASTDDS_DEFAULT_PROFILES_FILE"] == "/etc/mine.xml"
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in mine
    # the profile sets the heartbeat period of every data writer (20 ms)
    import xml.etree.ElementTree as ET
    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    w = ET.parse(FASTDDS_PROFILE).getroot().find("p:data_writer", ns)
    assert w.get("is_default_profile") == "true"
    hb = w.find("p:times/p:heartbeatPeriod", ns)
    assert (int(hb.find("p:sec", ns).text), int(hb.find("p:nanosec", ns).text)) == (0, 20_000_000)
