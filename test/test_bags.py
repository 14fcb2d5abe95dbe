"""Bags: convert and read back, the MCAP and sqlite3 files, the player and recorder over a
real Fast DDS graph, and a recorded output bag back to a solution.

The bags are real (rosbags Writer/Reader, the ``mcap`` reader as a second opinion); the
player and recorder run as subprocesses with the DDS isolation environment of conftest.py
(or in this process, for the pacing cases); no mocks. No sleeps as synchronisation: loops
spin or poll until a condition holds, with a deadline.
"""
import json
import math
import os
import signal
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest

from ins_gnss_fusion import frames
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.attitude import dcm_from_quat, quat_from_euler
from ins_gnss_fusion.core.imu_model import ImuErrorModel
from ins_gnss_fusion.data import bag_contract as contract
from ins_gnss_fusion.data import bag_read, bag_solution, bag_write, turin_bag
from ins_gnss_fusion.data.synth import synthesize_imu
from ins_gnss_fusion.data.turin import load_dataset

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATASET = os.path.join(REPO, "bags", "turin")
SLICE_S = 20.0
ALL_TOPICS = [contract.TOPIC_IMU, contract.TOPIC_FIX, contract.TOPIC_VEL, contract.TOPIC_TRUTH_ODOM,
              contract.TOPIC_TRUTH_FIX]


# ---------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def turin():
    ds = load_dataset(DATASET)
    synth = synthesize_imu(ds.ref, seed=0)
    return ds, synth


@pytest.fixture(scope="module")
def small_bag(turin, tmp_path_factory):
    """The first 20 s of Turin (synthesized IMU, seed 0), MCAP."""
    ds, synth = turin
    out = tmp_path_factory.mktemp("bags") / "turin20"
    result = turin_bag.convert_dataset(ds, synth.imu, synth.truth, out, seed=0, duration=SLICE_S)
    return out, result


def _in_slice(t, t0):
    return np.asarray(t) < t0 + SLICE_S - 1e-9


def _raw_by_topic(path):
    out = {}
    for topic, _, stamp, data in bag_read.iter_bag(path):
        out.setdefault(topic, []).append((stamp, data))
    return out


def _env():
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", os.environ["ROS_DOMAIN_ID"])
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _start(module, params, log):
    argv = [sys.executable, "-m", f"ins_gnss_fusion.ros.{module}", "--ros-args"]
    for key, value in params.items():
        argv += ["-p", f"{key}:={value}"]
    return subprocess.Popen(argv, env=_env(), stdout=log, stderr=subprocess.STDOUT,
                            cwd=REPO)


def _wait(proc, timeout, what):
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(f"{what} did not finish within {timeout} s")


def _poll_until(cond, timeout):
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)       # polling a subprocess's output file, not synchronising DDS
    return True


# ---------------------------------------------------------------------------------- convert
def test_convert_then_read_back_equals_the_source(turin, small_bag):
    ds, synth = turin
    path, result = small_bag
    imu, truth = synth.imu, synth.truth
    t0 = float(min(imu.t[0], ds.gnss.t[0]))
    ki = _in_slice(imu.t, t0)
    kg = _in_slice(ds.gnss.t, t0)
    kt = _in_slice(truth.t, t0)
    assert result.counts == {contract.TOPIC_IMU: ki.sum(), contract.TOPIC_FIX: kg.sum(),
                             contract.TOPIC_VEL: kg.sum(), contract.TOPIC_TRUTH_ODOM: kt.sum(),
                             contract.TOPIC_TRUTH_FIX: kt.sum()}
    assert result.counts[contract.TOPIC_IMU] == 4000 and result.counts[contract.TOPIC_FIX] == 100

    a = bag_read.read_bag_arrays(path)
    # IMU: FRD -> FLU -> FRD is a sign flip, exact; stamps to the nanosecond
    np.testing.assert_array_equal(a["imu"]["gyro"], imu.gyro[ki])
    np.testing.assert_array_equal(a["imu"]["accel"], imu.accel[ki])
    np.testing.assert_allclose(a["imu"]["t"], imu.t[ki], rtol=0, atol=1e-9)
    model = ImuErrorModel.from_navego(ds.params)
    np.testing.assert_allclose(a["imu"]["gyro_cov"][0], np.diag(model.arw ** 2 * 200.0),
                               rtol=1e-15, atol=0)
    np.testing.assert_allclose(a["imu"]["accel_cov"][-1], np.diag(model.vrw ** 2 * 200.0),
                               rtol=1e-15, atol=0)
    # GNSS
    g = a["gnss"]
    np.testing.assert_allclose(g["t"], ds.gnss.t[kg], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.degrees(g["llh"][:, :2]),
                               np.degrees(ds.gnss.llh[kg][:, :2]), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(g["llh"][:, 2], ds.gnss.h[kg])
    np.testing.assert_allclose(g["vel_n"], ds.gnss.vel_n[kg], rtol=0, atol=1e-15)
    np.testing.assert_allclose(g["std_pos_ned"], np.tile(ds.gnss.std_pos_ned, (kg.sum(), 1)),
                               rtol=1e-15)
    np.testing.assert_allclose(g["std_vel_ned"], np.tile(ds.gnss.std_vel_ned, (kg.sum(), 1)),
                               rtol=1e-15)
    np.testing.assert_array_equal(g["pos_cov_ned"][0], np.diag(ds.gnss.std_pos_ned ** 2))
    assert np.all(g["status"] == 0)
    # truth: the 200 Hz synthesized trajectory
    tr = a["truth"]
    np.testing.assert_allclose(tr["t"], truth.t[kt], rtol=0, atol=1e-9)
    np.testing.assert_allclose(tr["llh"][:, :2], truth.llh[kt][:, :2], rtol=0, atol=1e-15)
    np.testing.assert_allclose(tr["llh"][:, 2], truth.llh[kt][:, 2], rtol=0, atol=1e-9)
    q_sign = np.sign(np.sum(tr["quat"] * truth.quat[kt], axis=1))[:, None]
    np.testing.assert_allclose(tr["quat"] * q_sign, truth.quat[kt], rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr["vel_n"], truth.vel_n[kt], rtol=0, atol=1e-12)
    datum = ds.ref.llh[0]
    np.testing.assert_allclose(tr["datum"], datum, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr["pos_enu"], earth.llh_to_enu(truth.llh[kt], datum),
                               rtol=0, atol=1e-6)
    # the rate w.r.t. the map is the true gyro rate minus the Earth rate (the transport
    # rate, 2e-6 rad/s, aside); a gyro sample is the mean over the interval before its
    # stamp, so the rate at a stamp is the mean of two samples
    c_nb = dcm_from_quat(truth.quat[kt])
    w_ie_b = np.einsum("nij,nj->ni", c_nb, earth.rate_ie_n(truth.llh[kt][:, 0]))
    w_eb = synth.gyro_true[kt] - w_ie_b
    np.testing.assert_allclose(tr["rate_b"][1:-1], 0.5 * (w_eb[1:-1] + w_eb[2:]),
                               rtol=0, atol=2e-5)


def test_custom_data_says_how_the_bag_was_made(small_bag, turin):
    path, result = small_bag
    custom = bag_read.read_custom_data(path)
    assert set(custom) == set(bag_write.CUSTOM_KEYS)
    assert all(isinstance(v, str) for v in custom.values())
    assert custom["ins_gnss_fusion.imu_synthesized"] == "true"
    assert "synthesized" in custom["ins_gnss_fusion.imu_source"]
    assert "seed 0" in custom["ins_gnss_fusion.imu_source"]
    assert custom["ins_gnss_fusion.seed"] == "0"
    assert "GPS time of week" in custom["ins_gnss_fusion.time_base"]
    datum = json.loads(custom["ins_gnss_fusion.datum"])
    ds = turin[0]
    assert datum["lat_deg"] == pytest.approx(math.degrees(ds.ref.lat[0]), abs=1e-12)
    lever = json.loads(custom["ins_gnss_fusion.lever_arm"])
    assert lever["body_frd_m"] == [0.0, 0.0, -0.219] and lever["body_flu_m"][2] == 0.219
    assert json.loads(custom["ins_gnss_fusion.gnss_std"])["pos_ned_m"] == [1.0, 1.0, 3.0]
    assert "FLU" in json.loads(custom["ins_gnss_fusion.frames"])[contract.TOPIC_IMU]
    assert json.loads(custom["ins_gnss_fusion.span"])["duration_limit_s"] == SLICE_S


def test_mcap_file_opens_with_the_mcap_reader_and_rosbags(small_bag):
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    path, result = small_bag
    files = list(path.glob("*.mcap"))
    assert len(files) == 1
    with open(files[0], "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary.statistics.message_count == result.message_count
        topics = {ch.topic: summary.schemas[ch.schema_id].name
                  for ch in summary.channels.values()}
        assert topics == {contract.TOPIC_IMU: "sensor_msgs/msg/Imu",
                          contract.TOPIC_FIX: "sensor_msgs/msg/NavSatFix",
                          contract.TOPIC_VEL: "geometry_msgs/msg/TwistWithCovarianceStamped",
                          contract.TOPIC_TRUTH_ODOM: "nav_msgs/msg/Odometry",
                          contract.TOPIC_TRUTH_FIX: "sensor_msgs/msg/NavSatFix"}
        assert all(ch.message_encoding == "cdr" for ch in summary.channels.values())
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        counts = summary.statistics.channel_message_counts
        assert sum(counts.values()) == result.message_count
        # log time = header stamp, in order
        log_times, stamps = [], []
        for _, channel, message in reader.iter_messages(log_time_order=False):
            log_times.append(message.log_time)
            if channel.topic == contract.TOPIC_IMU:
                data = message.data
                stamps.append((message.log_time, int.from_bytes(data[4:8], "little")
                               * 10**9 + int.from_bytes(data[8:12], "little")))
        assert log_times == sorted(log_times)
        assert all(lt == st for lt, st in stamps)
    with Reader(path) as r:
        assert r.message_count == result.message_count
        assert r.start_time == int(round(138001.0 * 1e9))


def test_sqlite3_storage_reads_back_the_same(turin, small_bag, tmp_path):
    ds, synth = turin
    out = tmp_path / "sq"
    res = turin_bag.convert_dataset(ds, synth.imu, synth.truth, out, storage="sqlite3", seed=0,
                               duration=5.0)
    assert list(out.glob("*.db3")) and not list(out.glob("*.mcap"))
    a = bag_read.read_bag_arrays(out)
    b = bag_read.read_bag_arrays(small_bag[0])
    n = res.counts[contract.TOPIC_IMU]
    assert n == 1000
    np.testing.assert_array_equal(a["imu"]["gyro"], b["imu"]["gyro"][:n])
    np.testing.assert_array_equal(a["gnss"]["llh"], b["gnss"]["llh"][:25])
    assert bag_read.read_custom_data(out)["ins_gnss_fusion.seed"] == "0"


def test_existing_bag_is_not_overwritten_without_force(turin, tmp_path):
    ds, synth = turin
    out = tmp_path / "b"
    turin_bag.convert_dataset(ds, synth.imu, synth.truth, out, duration=1.0)
    (out / "README.md").write_text("kept")
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(contract.BagError, match="refusing to overwrite"):
        turin_bag.convert_dataset(ds, synth.imu, synth.truth, out, duration=2.0)
    assert sorted(p.name for p in out.iterdir()) == before
    assert bag_read.read_bag_arrays(out)["imu"]["t"].size == 200
    res = turin_bag.convert_dataset(ds, synth.imu, synth.truth, out, duration=2.0, force=True)
    assert res.counts[contract.TOPIC_IMU] == 400
    assert (out / "README.md").read_text() == "kept"
    assert bag_read.read_bag_arrays(out)["imu"]["t"].size == 400
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no leftovers
    with pytest.raises(contract.BagError, match="storage"):
        turin_bag.convert_dataset(ds, synth.imu, None, tmp_path / "c", storage="rosbag")


def test_reference_truth_and_progress(turin, tmp_path):
    """Without a synthesized truth the ground truth is the 1 Hz reference."""
    ds, synth = turin
    seen = []
    res = turin_bag.convert_dataset(ds, synth.imu, None, tmp_path / "r", duration=10.0,
                               progress=seen.append)
    assert res.counts[contract.TOPIC_TRUTH_ODOM] == 10
    assert seen == sorted(seen) and seen[-1] == 1.0 and 15 <= len(seen) <= 21
    tr = bag_read.read_bag_arrays(tmp_path / "r")["truth"]
    np.testing.assert_allclose(tr["euler"], ds.ref.euler[:10], rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr["vel_n"], ds.ref.vel_n[:10], rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------- output bag
def _write_output_bag(path, rows, datum, outage_log):
    """A bag as the recorder would write the fusion node's outputs, built with the node's own
    conversions and rclpy's serializer; rows: (t, quat, llh, vel_n, bg_frd, ba_frd, P)."""
    from geometry_msgs.msg import Vector3Stamped
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import StoragePlugin, Writer
    from ins_gnss_fusion.data.cdr import typestore
    from sensor_msgs.msg import NavSatFix
    from std_msgs.msg import Bool

    from ins_gnss_fusion.ros import conversions as cv
    ts = typestore()
    arw = np.array([1.6e-4, 1.6e-4, 1.8e-4])
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_odo = w.add_connection("/odometry/filtered", "nav_msgs/msg/Odometry", typestore=ts)
        c_fix = w.add_connection("/fix/filtered", "sensor_msgs/msg/NavSatFix", typestore=ts)
        c_bg = w.add_connection("/imu/bias/gyro", "geometry_msgs/msg/Vector3Stamped",
                                typestore=ts)
        c_ba = w.add_connection("/imu/bias/accel", "geometry_msgs/msg/Vector3Stamped",
                                typestore=ts)
        c_out = w.add_connection("/gnss/outage", "std_msgs/msg/Bool", typestore=ts)
        msgs = []
        for k, (t, quat, llh, vel, bg, ba, P) in enumerate(rows):
            log = 1_000_000_000 * (k + 1)           # receive times, 1 s apart
            sec, nsec = cv.sec_to_sec_nsec(t)
            h_map, mat_map = frames.map_rotation(llh, datum)
            mat_nb = dcm_from_quat(quat)
            od = Odometry()
            od.header.stamp.sec, od.header.stamp.nanosec = sec, nsec
            od.header.frame_id, od.child_frame_id = "map", "base_link"
            e, n, u = earth.llh_to_enu(llh, datum)
            od.pose.pose.position.x, od.pose.pose.position.y, od.pose.pose.position.z = e, n, u
            o = frames.map_orientation(quat, h_map)
            od.pose.pose.orientation.x, od.pose.pose.orientation.y = o[0], o[1]
            od.pose.pose.orientation.z, od.pose.pose.orientation.w = o[2], o[3]
            od.pose.covariance = frames.pose_covariance(P, quat, mat_map, mat_nb).ravel()
            vb = mat_nb @ vel
            od.twist.twist.linear.x, od.twist.twist.linear.y = vb[0], -vb[1]
            od.twist.twist.linear.z = -vb[2]
            od.twist.covariance = frames.twist_covariance(P, quat, vb, arw, 0.1, mat_nb).ravel()
            nf = NavSatFix()
            nf.header.stamp.sec, nf.header.stamp.nanosec = sec, nsec
            nf.latitude, nf.longitude, nf.altitude = cv.degrees_from_llh(llh)
            nf.position_covariance = frames.navsat_covariance(P).ravel()
            nf.position_covariance_type = NavSatFix.COVARIANCE_TYPE_KNOWN
            msgs += [(c_odo, log, serialize_message(od)), (c_fix, log, serialize_message(nf))]
            for conn, b in ((c_bg, bg), (c_ba, ba)):
                v = Vector3Stamped()
                v.header.stamp.sec, v.header.stamp.nanosec = sec, nsec
                v.vector.x, v.vector.y, v.vector.z = frames.flu_frd(b)
                msgs.append((conn, log, serialize_message(v)))
        for log, state in outage_log:
            msgs.append((c_out, log, serialize_message(Bool(data=state))))
        for conn, log, data in sorted(msgs, key=lambda m: m[1]):
            w.write(conn, log, data)


def test_odometry_bag_to_solution_round_trip(tmp_path):
    from ins_gnss_fusion.core.attitude import euler_rate_matrix
    from ins_gnss_fusion.core.state import ATT, POS, VEL
    from ins_gnss_fusion.solution import SOLUTION_COLUMNS

    rng = np.random.default_rng(11)
    datum = np.array([0.7865, 0.1336, 290.0])
    rows, expect = [], []
    for k in range(12):
        t = 138001.0 + 0.1 * k
        euler = rng.uniform([-0.2, -0.2, -3.0], [0.2, 0.2, 3.0])
        quat = quat_from_euler(euler)
        llh = datum + np.array([rng.normal(0, 2e-4), rng.normal(0, 2e-4), rng.normal(0, 5)])
        vel = np.zeros(3) if k % 2 == 0 else rng.normal(0, 5, 3)
        bg, ba = rng.normal(0, 1e-4, 3), rng.normal(0, 1e-2, 3)
        a = rng.normal(size=(21, 21)) * 0.01
        P = a @ a.T + np.diag(rng.uniform(1e-6, 1e-2, 21))
        rows.append((t, quat, llh, vel, bg, ba, P))
        E = euler_rate_matrix(euler)
        expect.append(dict(t=t, euler=euler, llh=llh, vel=vel, bg=bg, ba=ba,
                           pos_std=np.sqrt(np.diag(P[POS, POS])),
                           vel_std=np.sqrt(np.diag(P[VEL, VEL])),
                           eul_std=np.sqrt(np.diag(4.0 * E @ P[ATT, ATT] @ E.T))))
    # outage from the 4th row's receive time to the 8th (an initial 'false' first)
    outages = [(500_000_000, False), (4_000_000_000, True), (8_000_000_000, False)]
    path = tmp_path / "out"
    _write_output_bag(path, rows, datum, outages)
    for kw in ({}, {"datum": datum}):
        sol = bag_solution.odometry_bag_to_solution(path, **kw)
        assert tuple(sol) == SOLUTION_COLUMNS
        assert all(v.shape == (12,) for v in sol.values())
        for k, e in enumerate(expect):
            assert sol["t"][k] == pytest.approx(e["t"], abs=1e-9)
            assert (sol["lat"][k], sol["lon"][k]) == (pytest.approx(e["llh"][0], abs=1e-15),
                                                      pytest.approx(e["llh"][1], abs=1e-15))
            assert sol["h"][k] == pytest.approx(e["llh"][2], abs=1e-9)
            got_e = np.array([sol["roll"][k], sol["pitch"][k], sol["yaw"][k]])
            np.testing.assert_allclose(got_e, e["euler"], rtol=0, atol=1e-9)
            np.testing.assert_allclose([sol["vn"][k], sol["ve"][k], sol["vd"][k]], e["vel"],
                                       rtol=0, atol=1e-9)
            np.testing.assert_allclose([sol[c][k] for c in ("bgx", "bgy", "bgz")], e["bg"],
                                       rtol=0, atol=1e-18)
            np.testing.assert_allclose([sol[c][k] for c in ("bax", "bay", "baz")], e["ba"],
                                       rtol=0, atol=1e-16)
            np.testing.assert_allclose([sol["lat_std"][k], sol["lon_std"][k],
                                        sol["h_std"][k]], e["pos_std"], rtol=1e-12)
            np.testing.assert_allclose([sol["roll_std"][k], sol["pitch_std"][k],
                                        sol["yaw_std"][k]], e["eul_std"], rtol=1e-9)
            vstd = [sol["vn_std"][k], sol["ve_std"][k], sol["vd_std"][k]]
            if k % 2 == 0:      # at rest the body-frame twist covariance is P_vv rotated
                np.testing.assert_allclose(vstd, e["vel_std"], rtol=1e-9)
        # receive times k+1 s: rows 0..2 before the outage, 3..6 in it, 7.. after
        assert sol["gnss_on"].tolist() == [1, 1, 1, 0, 0, 0, 0, 1, 1, 1, 1, 1]


# ---------------------------------------------------------------------------------- live graph
@pytest.mark.graph
def test_player_to_recorder_is_lossless_and_byte_identical(small_bag, tmp_path):
    src, result = small_bag
    out = tmp_path / "recorded"
    topics = ALL_TOPICS + ["/clock"]
    rec_log = open(tmp_path / "recorder.log", "wb")
    recorder = _start("bag_recorder", {"output": str(out), "topics": f"[{','.join(topics)}]"},
                      rec_log)
    try:
        # no need to wait for the recorder: the player waits for its subscriptions
        ply_log = open(tmp_path / "player.log", "wb")
        t0 = time.monotonic()
        player = _start("bag_player", {"bag": str(src), "rate": "max",
                                       "wait_topics": f"[{','.join(topics)}]"}, ply_log)
        assert _wait(player, 60, "bag_player") == 0, (tmp_path / "player.log").read_text()
        wall = time.monotonic() - t0
        recorder.send_signal(signal.SIGINT)
        assert _wait(recorder, 20, "bag_recorder") == 0, (tmp_path / "recorder.log").read_text()
    finally:
        for p in (recorder,):
            if p.poll() is None:
                p.kill()
                p.wait()
        rec_log.close()
    player_log = (tmp_path / "player.log").read_text()
    assert "done: 12200 messages" in player_log, player_log

    a, b = _raw_by_topic(src), _raw_by_topic(out)
    for topic in ALL_TOPICS:
        sent = [d for _, d in a[topic]]
        got = [d for _, d in b.get(topic, [])]
        assert len(got) == len(sent) == result.counts[topic], topic
        assert got == sent, f"{topic}: bytes or order differ"
    # same stamps as the source, read through the arrays
    np.testing.assert_array_equal(bag_read.read_bag_arrays(out)["imu"]["t"],
                                  bag_read.read_bag_arrays(src)["imu"]["t"])
    # /clock: bag time, increasing, from the first to the last stamp
    from ins_gnss_fusion.data.cdr import typestore
    ts = typestore()
    clock = [ts.deserialize_cdr(d, "rosgraph_msgs/msg/Clock").clock for _, d in b["/clock"]]
    ck = np.array([c.sec * 10**9 + c.nanosec for c in clock])
    assert len(ck) >= 100
    assert np.all(np.diff(ck) >= 0)
    assert ck[0] == min(s for msgs in a.values() for s, _ in msgs)
    assert ck[-1] == max(s for msgs in a.values() for s, _ in msgs)
    # the recorder's log times are receive times (wall clock), not the stamps
    log_times = np.array([s for s, _ in b[contract.TOPIC_IMU]])
    assert log_times[0] > 1.5e18 and (log_times[-1] - log_times[0]) / 1e9 < wall
    print(f"lossless replay of {result.message_count} messages in {wall:.2f} s wall "
          f"(including process start-up)")


def test_recorder_closes_the_bag_on_sigterm(tmp_path, ros):
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PointStamped
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Header

    topic = f"/rec_{os.getpid()}_{uuid.uuid4().hex[:6]}"
    out = tmp_path / "rec"
    log_path = tmp_path / "recorder.log"
    log = open(log_path, "wb")
    proc = _start("bag_recorder", {"output": str(out), "topics": f"[{topic}]",
                                   "log_time": "header"}, log)
    node = ros.create_node("sigterm_pub")
    try:
        pub = node.create_publisher(PointStamped, topic, QoSProfile(
            depth=50, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        assert _poll_until(lambda: pub.get_subscription_count() >= 1
                           and b"subscribed" in log_path.read_bytes(), 20.0)
        for k in range(20):
            msg = PointStamped(header=Header(frame_id=f"m{k}", stamp=Time(sec=100 + k)))
            msg.point.x = float(k)
            pub.publish(msg)
        assert pub.wait_for_all_acked(ros.duration.Duration(seconds=10))
        proc.send_signal(signal.SIGTERM)
        assert _wait(proc, 20, "bag_recorder") == 0, log_path.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()
        node.destroy_node()
    got = _raw_by_topic(out)[topic]
    from ins_gnss_fusion.data.cdr import typestore
    ts = typestore()
    msgs = [ts.deserialize_cdr(d, "geometry_msgs/msg/PointStamped") for _, d in got]
    assert [m.header.frame_id for m in msgs] == [f"m{k}" for k in range(20)]
    assert [m.point.x for m in msgs] == list(range(20))
    # log_time header: the log times are the stamps
    assert [s for s, _ in got] == [(100 + k) * 10**9 for k in range(20)]


class _Consumer:
    """A slow consumer with a finite best-effort queue that reports its progress."""

    def __init__(self, ros, topic, progress_topic, depth, work_s, report_until=None):
        from geometry_msgs.msg import Vector3Stamped
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Imu

        self.node = ros.create_node(f"consumer_{uuid.uuid4().hex[:6]}")
        self.stamps = []
        self.work_s = work_s
        self.report_until = report_until       # (ns) no progress after this stamp
        self.progress = self.node.create_publisher(Vector3Stamped, progress_topic, 10)
        self._msg = Vector3Stamped()
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                         reliability=ReliabilityPolicy.BEST_EFFORT)
        self.sub = self.node.create_subscription(Imu, topic, self._on, qos)

    def _on(self, msg):
        end = time.perf_counter() + self.work_s
        while time.perf_counter() < end:      # the consumer's work
            pass
        self.stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
        if len(self.stamps) % 5 == 0 and (self.report_until is None
                                           or self.stamps[-1] <= self.report_until):
            self._msg.header.stamp = msg.header.stamp
            self.progress.publish(self._msg)


def _player(ros, bag, **params):
    from rclpy.parameter import Parameter

    from ins_gnss_fusion.ros.bag_player import BagPlayer
    return BagPlayer(namespace=f"/p{os.getpid()}_{uuid.uuid4().hex[:6]}",
                     parameter_overrides=[Parameter("bag", value=str(bag))]
                     + [Parameter(k, value=v) for k, v in params.items()])


def _play_to_slow_consumer(ros, bag, paced, passes=1, report_until=None, **extra):
    """The first 3 s of ``bag``'s IMU at rate max into a best-effort depth-30 consumer that
    reports its progress (with ``paced``, the player's pace_topic), ``passes`` times over;
    returns the PlayStats of each pass and the stamps the consumer took, by pass (a pass
    begins where the stamps go back). ``report_until`` (ns): the consumer reports no
    progress past it; ``extra``: more player parameters."""
    from rclpy.executors import SingleThreadedExecutor

    params = dict(rate="max", topics=["/imu/data"], duration=3.0, wait_topics=["/imu/data"],
                  publish_clock=False, wait_settle=0.3)
    if paced:
        params.update(pace_topic="progress", pace_type="geometry_msgs/msg/Vector3Stamped",
                      pace_max_lead=0.1)
    params.update(extra)
    player = _player(ros, bag, **params)
    ns = player.get_namespace()
    consumer = _Consumer(ros, "/imu/data", f"{ns}/progress", depth=30, work_s=3e-4,
                         report_until=report_until)
    ex = SingleThreadedExecutor()
    ex.add_node(player)
    ex.add_node(consumer.node)
    try:
        # a loop plays its passes back to back as these calls do (one play() a pass)
        stats = [player.play(ex) for _ in range(passes)]
        deadline = time.monotonic() + 10.0
        last = -1
        while time.monotonic() < deadline and len(consumer.stamps) != last:
            last = len(consumer.stamps)
            for _ in range(50):
                ex.spin_once(timeout_sec=0.01)
    finally:
        ex.shutdown()
        player.close()
        player.destroy_node()
        consumer.node.destroy_node()
    by_pass = [[]]
    for a, b in zip([None] + consumer.stamps, consumer.stamps):
        if a is not None and b < a:
            by_pass.append([])
        by_pass[-1].append(b)
    return stats, by_pass


@pytest.mark.parametrize("paced", [True, False])
def test_pacing_protects_a_consumer_with_a_finite_queue(small_bag, ros, paced):
    """rate max with pace_topic: no loss into a best-effort depth-30 queue; without it the
    same consumer loses messages (so the first case proves something)."""
    (stats,), (stamps,) = _play_to_slow_consumer(ros, small_bag[0], paced)
    assert stats.per_topic["/imu/data"] == 600
    if paced:
        assert len(stamps) == 600
        assert stamps == sorted(stamps)
        assert stats.pace_releases == 0
    else:
        assert len(stamps) < 600


def test_every_pass_of_a_loop_is_paced_on_the_consumer(small_bag, ros):
    """The second pass is paced like the first, though the consumer's newest progress is
    then the first pass's end (3 s of bag time ahead of the second's start)."""
    stats, by_pass = _play_to_slow_consumer(ros, small_bag[0], True, passes=2)
    assert [s.per_topic["/imu/data"] for s in stats] == [600, 600]
    assert [len(p) for p in by_pass] == [600, 600]
    assert by_pass[0] == by_pass[1]
    assert [s.pace_releases for s in stats] == [0, 0]


@pytest.mark.parametrize("input_topic, log_shift_s", [("/imu/data", 100.0), ("", 0.05)])
def test_pace_input_topic_paces_by_its_stamps_and_holds_nothing_else(small_bag, ros,
                                                                     input_topic, log_shift_s):
    """A consumer whose progress follows the IMU's stamps, the IMU ending 0.5 s before the
    fixes (as the fusion node's outputs end at its last IMU sample). With
    ``pace_input_topic`` the IMU is held by its own stamps, though the bag's log times run
    100 s after them, and the fixes after it go out at once: no pace release. Without it,
    with log times 50 ms after the stamps (a recording's receipt times), the fixes after
    the IMU wait ``pace_timeout`` per lead."""
    from short_bags import copy_bag

    from ins_gnss_fusion.data.bag_read import read_bag_arrays
    bag = small_bag[0].parent / f"shifted_{log_shift_s}"
    if not bag.exists():
        t_imu = read_bag_arrays(small_bag[0])["imu"]["t"]
        cut = round((float(t_imu[-1]) - 0.5) * 1e9)
        copy_bag(small_bag[0], bag, log_shift_ns=round(log_shift_s * 1e9),
                 drop=lambda topic, t_ns: topic == "/imu/data" and t_ns > cut)
    arrays = read_bag_arrays(bag)
    t, n_fix = arrays["imu"]["t"], len(arrays["gnss"]["t"])
    extra = {"pace_timeout": 0.3, "topics": ["/imu/data", "/gnss/fix_raw"], "duration": 0.0,
             "pace_input_topic": input_topic}
    (stats,), (stamps,) = _play_to_slow_consumer(ros, bag, True, **extra)
    assert stats.per_topic["/imu/data"] == len(t) and stats.per_topic["/gnss/fix_raw"] == n_fix
    # every IMU message taken, in order: the pacing held each one until the consumer came
    assert stamps == np.round(t * 1e9).astype(np.int64).tolist()
    if input_topic:
        assert stats.pace_releases == 0
    else:
        assert stats.pace_releases >= 1


def test_rate_factor_and_clock_in_process(small_bag, ros):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu

    src, _ = small_bag
    player = _player(ros, src, rate=2.0, topics=["/imu/data"], duration=2.0,
                     wait_topics=["/imu/data", "/clock"], wait_settle=0.3)
    # /clock and /imu/data are absolute names: a node of our own listens
    sub_node = ros.create_node(f"rate_sub_{uuid.uuid4().hex[:6]}")
    got, clocks = [], []
    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    sub_node.create_subscription(Imu, "/imu/data", lambda m: got.append(time.monotonic()), qos)
    sub_node.create_subscription(Clock, "/clock", lambda m: clocks.append(
        m.clock.sec * 10**9 + m.clock.nanosec), qos)
    ex = SingleThreadedExecutor()
    ex.add_node(player)
    ex.add_node(sub_node)
    try:
        stats = player.play(ex)
        deadline = time.monotonic() + 5.0
        while len(got) < 400 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.02)
    finally:
        ex.shutdown()
        player.close()
        player.destroy_node()
        sub_node.destroy_node()
    assert stats.count == 400 and len(got) == 400
    # 2 s of bag time at 2x: about 1 s (loosely: not faster than the rate allows)
    assert 0.9 <= stats.wall_time <= 2.5, stats.wall_time
    assert 0.8 <= got[-1] - got[0] <= 3.0
    assert stats.real_time_factor == pytest.approx(2.0, rel=0.35)
    assert clocks and clocks == sorted(clocks)
    assert clocks[0] == int(round(138001.0 * 1e9)) and clocks[-1] == stats.last_ns


def test_player_refuses_a_missing_bag_and_unknown_topics(small_bag, ros, tmp_path):
    from ins_gnss_fusion.ros.bag_player import PlayerError
    with pytest.raises(PlayerError, match="not found"):
        _player(ros, tmp_path / "nothing")
    with pytest.raises(PlayerError, match="no topic /nope"):
        _player(ros, small_bag[0], topics=["/nope"])
    with pytest.raises(PlayerError, match="rate"):
        _player(ros, small_bag[0], rate="fast")


def test_write_bag_from_plain_arrays(tmp_path):
    """The generic writer: per-fix covariances and status, a full IMU covariance, optional
    topics left out; read back in the core's conventions."""
    from ins_gnss_fusion.data.cdr import typestore
    rng = np.random.default_rng(2)
    n_imu, n_fix = 50, 5
    t_imu = 1000.0 + np.arange(n_imu) * 0.01
    imu = bag_write.ImuSeries(t=t_imu, gyro=rng.normal(size=(n_imu, 3)),
                              accel=rng.normal(size=(n_imu, 3)),
                              gyro_cov=np.diag([1e-6, 2e-6, 3e-6]),
                              accel_cov=np.array([[4.0, 0.5, 0.1], [0.5, 3.0, -0.2],
                                                  [0.1, -0.2, 2.0]]) * 1e-4)
    a = rng.normal(size=(n_fix, 3, 3))
    cov_ned = a @ np.swapaxes(a, 1, 2) + np.eye(3)
    cov_ned[0] = np.diag([1.0, 2.0, 3.0])
    fixes = bag_write.FixSeries(t=1000.0 + np.arange(n_fix) * 0.1,
                                llh=np.array([0.786, 0.1336, 300.0]) + rng.normal(0, 1e-6,
                                                                                 (n_fix, 3)),
                                cov_ned=cov_ned, status=np.array([0, 1, 2, -1, 0]))
    vel = bag_write.VelocitySeries(t=fixes.t[1:], vel_ned=rng.normal(size=(n_fix - 1, 3)),
                                   cov_ned=np.diag([0.01, 0.02, 0.03]))
    out = tmp_path / "plain"
    res = bag_write.write_bag(out, imu, fixes, vel, custom_data={"who": "a test"})
    assert res.counts == {contract.TOPIC_IMU: n_imu, contract.TOPIC_FIX: n_fix,
                          contract.TOPIC_VEL: n_fix - 1}
    back = bag_read.read_bag_arrays(out)
    assert set(back["topics"]) == set(res.counts) and back["truth"] == {}
    assert back["custom"] == {"who": "a test"}
    np.testing.assert_array_equal(back["imu"]["gyro"], imu.gyro)
    np.testing.assert_allclose(back["imu"]["t"], t_imu, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(back["imu"]["accel_cov"][7], imu.accel_cov)
    np.testing.assert_array_equal(back["imu"]["gyro_cov"][0], imu.gyro_cov)
    np.testing.assert_array_equal(back["gnss"]["status"], fixes.status)
    np.testing.assert_array_equal(back["gnss"]["pos_cov_ned"], cov_ned)
    np.testing.assert_allclose(back["gnss"]["llh"], fixes.llh, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(back["gnss"]["vel_n"], vel.vel_ned)
    np.testing.assert_array_equal(back["gnss"]["vel_cov_ned"][-1], vel.cov_ned)
    types = [typestore().deserialize_cdr(data, msgtype).position_covariance_type
             for topic, msgtype, _, data in bag_read.iter_bag(out, [contract.TOPIC_FIX])]
    assert types == [2, 3, 3, 3, 3]           # DIAGONAL_KNOWN, then KNOWN
    with pytest.raises(contract.BagError, match="non-finite"):
        bag_write.write_bag(tmp_path / "nan", imu, bag_write.FixSeries(
            t=np.array([np.nan]), llh=fixes.llh[:1], cov_ned=np.eye(3)))
    assert not (tmp_path / "nan").exists()


def test_a_real_imu_file_is_named_with_its_checksum(turin, tmp_path):
    from ins_gnss_fusion.data.turin import ImuData
    ds, synth = turin
    n = 400
    imu = ImuData(t=synth.imu.t[:n], gyro=synth.imu.gyro[:n], accel=synth.imu.accel[:n],
                  freq=200.0, synthesized=False, source="/data/ekinox_imu.mat",
                  sha256="ab" * 32, original=False)
    turin_bag.convert_dataset(ds, imu, None, tmp_path / "real", duration=2.0)
    custom = bag_read.read_custom_data(tmp_path / "real")
    assert custom["ins_gnss_fusion.imu_synthesized"] == "false"
    assert custom["ins_gnss_fusion.imu_source"] == f"file /data/ekinox_imu.mat (sha256 {'ab' * 32})"
    assert custom["ins_gnss_fusion.imu_sha256"] == "ab" * 32
    assert custom["ins_gnss_fusion.seed"] == ""
    assert "ref.mat" in custom["ins_gnss_fusion.truth"]


def test_conversion_is_deterministic(turin, tmp_path):
    ds, synth = turin
    for name in ("a", "b"):      # same bag name (the MCAP embeds its metadata.yaml)
        turin_bag.convert_dataset(ds, synth.imu, synth.truth, tmp_path / name / "bag", seed=0,
                             duration=3.0)
    assert ((tmp_path / "a" / "bag" / "bag.mcap").read_bytes()
            == (tmp_path / "b" / "bag" / "bag.mcap").read_bytes())
