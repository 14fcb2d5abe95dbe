"""``ins-gnss-fusion convert``, and the environment ``replay`` gives the graph's processes.

The replay through the live graph itself is tested on the demo's run (test_demo.py: lossless
counts, the offline numbers), the walk (test_replay_any_bag.py) and the smoother's
(test_replay_smooth.py)."""
from ins_gnss_fusion import cli
from ins_gnss_fusion.data.bag_read import read_bag_arrays, read_custom_data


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
