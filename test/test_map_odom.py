"""REP-105's map -> odom through the fusion node (``publish_tf: map_to_odom``).

* Over a real rclpy graph: the synthetic drive's IMU and GNSS drivers beside a wheel
  odometry (nav_msgs/Odometry odom -> base_link at 50 Hz, drifting from the truth by a
  slowly growing offset and heading error): the published ``map_to_odom`` composed with the
  odometry's pose at the same stamp is the node's own ``odometry/filtered`` pose to 1 mm and
  0.01 deg, its stamp is the solution's plus ``transform_time_offset``, it is the odometry's
  drift to the filter's accuracy, and bad odom messages (wrong frames, NaN, stamps going
  back) are refused and counted without changing it.
* No odom publisher: no map -> odom, and the diagnostics WARN naming the resolved topic.
* ``publish_tf``'s old booleans and the refusal of anything else; ``config/nav2_style.yaml``
  loads into the node and into the offline parameters.
"""
import math

import numpy as np
import pytest

from ins_gnss_fusion import config, frames, transforms
from ins_gnss_fusion.app import param_files
from ins_gnss_fusion.core import earth
from synthetic_drive import LLH0, make_drive, messages
from test_fusion_node import EventsHarness as Harness, _param_init

NAV2_FILE = param_files.CONFIG_DIR / "nav2_style.yaml"
#: the odometry's drift from the truth: map -> odom offset (m) and its growth (m/s, rad/s)
DRIFT0 = np.array([5.0, -3.0, 0.0])
DRIFT_RATE = np.array([0.02, 0.01, 0.0])
DRIFT_YAW_RATE = math.radians(0.2)
OFFSET = 0.05            # transform_time_offset (s)


def _ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _drift(tau):
    """The odometry's error as the map -> odom it implies, ``tau`` s after the start."""
    tau = np.asarray(tau, dtype=float)
    return transforms.Transform(DRIFT0 + DRIFT_RATE * tau[..., None],
                                _yaw_quat(DRIFT_YAW_RATE * tau))


def _yaw_quat(angle):
    half = 0.5 * np.asarray(angle, dtype=float)
    zero = np.zeros_like(half)
    return np.stack([zero, zero, np.sin(half), np.cos(half)], axis=-1)


def _odom_poses(drive):
    """odom -> base_link at every IMU stamp: the true map pose seen from the drifting odom."""
    tr = drive.truth
    datum = LLH0
    pos = earth.llh_to_enu(tr.llh, datum)
    quat = frames.enu_flu_quaternion(tr.quat, tr.llh, datum)
    truth = transforms.Transform(pos, quat)
    drift = _drift(drive.t - drive.t[0])
    return transforms.compose(transforms.invert(drift), truth)


def _odom_msg(t, pose, frame="odom", child="base_link"):
    from nav_msgs.msg import Odometry
    from ins_gnss_fusion.ros.conversions import sec_to_stamp
    m = Odometry()
    m.header.stamp = sec_to_stamp(t)
    m.header.frame_id = frame
    m.child_frame_id = child
    p, o = m.pose.pose.position, m.pose.pose.orientation
    p.x, p.y, p.z = (float(v) for v in pose.pos)
    o.x, o.y, o.z, o.w = (float(v) for v in pose.quat)
    return m


def _attach(h):
    """An odom publisher and a map_to_odom recorder on the harness's tester node."""
    from geometry_msgs.msg import TransformStamped
    from nav_msgs.msg import Odometry
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    q = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100000,
                   reliability=ReliabilityPolicy.RELIABLE)
    h.pub_odom = h.tester.create_publisher(Odometry, "odom", q)
    h.out["map_odom"] = []
    h.sub_map_odom = h.tester.create_subscription(TransformStamped, "map_to_odom",
                                                  h.out["map_odom"].append, q)
    assert h.spin_until(lambda: h.pub_odom.get_subscription_count() >= 1
                        and h.sub_map_odom.get_publisher_count() >= 1, 10.0)


@pytest.fixture(scope="module")
def drive():
    return make_drive(duration=30.0, rest=6.0, seed=21)


@pytest.fixture(scope="module")
def map_odom_run(ros, drive):
    imu, gnss = messages(drive)
    odom = _odom_poses(drive)
    overrides = dict(_param_init(drive), publish_tf="map_to_odom", sort_window=0.1,
                     output_rate=10.0, diagnostics_rate=0.01, transform_time_offset=OFFSET,
                     datum=[math.degrees(LLH0[0]), math.degrees(LLH0[1]), float(LLH0[2])])
    h = Harness(overrides)
    try:
        _attach(h)
        by_k = {}
        for k, f, v in gnss:
            by_k.setdefault(k, []).append((f, v))
        sent_odom, last_odom_k = 0, 0
        # 50 Hz, 5 ms off the IMU stamps of the 10 Hz outputs: every epoch is interpolated
        bad_at = {800: [_odom_msg(drive.t[800], _row(odom, 800), frame="wrong_odom"),
                        _odom_msg(drive.t[800], _row(odom, 800), child="base_footprint"),
                        _odom_msg(drive.t[800], transforms.Transform(
                            np.array([np.nan, 0.0, 0.0]), _row(odom, 800).quat))],
                  2001: [_odom_msg(drive.t[1961], _row(odom, 1961)),      # back in time
                         _odom_msg(drive.t[2001], _row(odom, 2001))]}     # a duplicate
        batch = 100
        for start in range(0, len(imu), batch):
            stop = min(start + batch, len(imu))
            # the odometry leads: its poses up to the batch's end reach the node first
            for k in range(start, stop):
                if k % 4 == 1:
                    h.pub_odom.publish(_odom_msg(drive.t[k], _row(odom, k)))
                    sent_odom, last_odom_k = sent_odom + 1, k
                for m in bad_at.get(k, ()):
                    h.pub_odom.publish(m)
                    sent_odom += 1
            assert h.spin_until(lambda: h.node.received["odom"] == sent_odom, 10.0)
            for k in range(start, stop):
                for f, v in by_k.get(k, ()):
                    h.publish("fix", f)
                    h.publish("vel", v)
                h.publish("imu", imu[k])
            assert h.spin_until(h.consumed, 10.0), (h.node.received, h.sent)
        h.node.flush()
        h.settle()
        n = h.node.counts.get("map -> odom published", 0)
        assert h.spin_until(lambda: len(h.out["map_odom"]) == n, 10.0)
        st, kv = h.diagnostics()
        out = {k: list(v) for k, v in h.out.items()}
        counts = dict(h.node.counts)
    finally:
        h.close()
    return dict(out=out, counts=counts, diag=(st, kv), odom=odom, drive=drive,
                sent_odom=sent_odom, last_odom_k=last_odom_k)


def _row(t, k):
    return transforms.Transform(t.pos[k], t.quat[k])


@pytest.mark.graph
def test_map_to_odom_composed_with_odom_is_the_fused_pose(map_odom_run):
    r = map_odom_run
    d, odom = r["drive"], r["odom"]
    fused = {_ns(m.header.stamp): m for m in r["out"]["odom"]}
    # all but the first epoch, at the first IMU stamp, 5 ms before the first odom pose
    assert len(r["out"]["map_odom"]) == len(fused) - 1 > 200
    assert r["counts"]["map -> odom not published"] == 1
    err_m, err_deg, drift_m, drift_deg = [], [], [], []
    n_held = 0
    for m in r["out"]["map_odom"]:
        assert (m.header.frame_id, m.child_frame_id) == ("map", "odom")
        stamp = _ns(m.header.stamp) - round(OFFSET * 1e9)    # transform_time_offset
        fo = fused[stamp]
        t = stamp * 1e-9
        k = int(round((t - d.t[0]) * 200.0))
        assert abs(d.t[k] - t) < 1e-6
        tl, rot = m.transform.translation, m.transform.rotation
        map_odom = transforms.Transform(np.array([tl.x, tl.y, tl.z]),
                                        np.array([rot.x, rot.y, rot.z, rot.w]))
        # the odometry at that stamp; after its last pose (k = 5997), that pose held
        held = k > r["last_odom_k"]
        back = transforms.compose(map_odom, _row(odom, min(k, r["last_odom_k"])))
        n_held += held
        p, o = fo.pose.pose.position, fo.pose.pose.orientation
        err_m.append(np.linalg.norm(back.pos - [p.x, p.y, p.z]))
        err_deg.append(math.degrees(transforms.rotation_angle(back.quat,
                                                              [o.x, o.y, o.z, o.w])))
        # and it is the odometry's drift, to the filter's own accuracy
        drift = _drift(t - d.t[0])
        drift_m.append(np.linalg.norm(map_odom.pos - drift.pos))
        drift_deg.append(math.degrees(transforms.rotation_angle(map_odom.quat, drift.quat)))
    print(f"\nmap -> odom (x) odom -> base_link vs odometry/filtered over "
          f"{len(err_m)} epochs: max {max(err_m) * 1e3:.4f} mm, {max(err_deg):.2e} deg; "
          f"map -> odom vs the odometry's drift: max {max(drift_m):.3f} m, "
          f"{max(drift_deg):.3f} deg")
    assert max(err_m) < 1e-3 and max(err_deg) < 0.01
    # (the fused heading error times the distance from the odom origin: metres; taken the
    # wrong way round, map -> odom would be 12 m off at the start and far more later)
    assert max(drift_m) < 4.0 and max(drift_deg) < 0.5
    # the odometry led the IMU: every epoch interpolated but the last (at the last IMU
    # stamp, 15 ms after the last odom pose: held, as robot_localization would)
    assert n_held == 1 and r["counts"]["map -> odom with the latest odom pose held"] == 1


@pytest.mark.graph
def test_bad_odom_messages_are_refused_and_counted(map_odom_run):
    from diagnostic_msgs.msg import DiagnosticStatus
    c = map_odom_run["counts"]
    assert c["odom refused: frame_id 'wrong_odom' is not odom_frame 'odom'"] == 1
    assert c["odom refused: child_frame_id 'base_footprint' is not base_frame 'base_link'"] == 1
    assert c["odom refused: non-finite pose"] == 1
    assert c["odom refused: stamp went backwards"] == 1
    assert c["odom refused: duplicate stamp"] == 1
    assert c["odom refused"] == 5
    st, kv = map_odom_run["diag"]
    assert kv["odom refused"] == "5" and kv["map -> odom"] == "published"
    assert int(kv["odom received"]) == map_odom_run["sent_odom"]
    # the one report covers the whole run: the refusals grew since the start
    assert st.level == DiagnosticStatus.WARN
    assert "5 odom message refused" in st.message


@pytest.mark.graph
def test_no_odom_publisher_no_map_to_odom_and_a_warn(ros, drive, monkeypatch):
    from diagnostic_msgs.msg import DiagnosticStatus
    from ins_gnss_fusion.ros import fusion_node
    monkeypatch.setattr(fusion_node, "SILENT_AFTER", 0.5)
    imu, gnss = messages(drive)
    from rclpy.parameter import Parameter
    h = Harness(dict(_param_init(drive), output_rate=10.0, diagnostics_rate=0.01))
    try:
        # map_to_base_link (the default): no odom input; set at run time, it is made
        assert "odom" not in h.node._inputs
        assert h.node.set_parameters([Parameter("publish_tf", value="map_to_odom")])[0] \
            .successful
        assert "odom" in h.node._inputs and h.node.params.node.publish_tf == "map_to_odom"
        from geometry_msgs.msg import TransformStamped
        got = []
        h.tester.create_subscription(TransformStamped, "map_to_odom", got.append, 10)
        h.feed(imu[:600], [g for g in gnss if g[0] < 600])
        h.settle()
        h.spin_until(lambda: False, 0.6)
        st, kv = h.diagnostics()
        assert h.node.counts["outputs published"] > 10
        assert h.node.counts["map -> odom not published"] == h.node.counts["outputs published"]
        assert got == [] and "map -> odom published" not in h.node.counts
        assert kv["inputs without a publisher"] == f"{h.ns}/odom"
        assert kv["map -> odom"] == f"no odom pose on {h.ns}/odom yet"
        assert st.level == DiagnosticStatus.WARN
        assert st.message.startswith(f"no publisher on {h.ns}/odom")
    finally:
        h.close()


# ---------------------------------------------------------------------------------- parameters
def test_publish_tf_takes_the_old_booleans_and_refuses_anything_else():
    assert config.validate({"publish_tf": True}).node.publish_tf == "map_to_base_link"
    assert config.validate({"publish_tf": False}).node.publish_tf == "none"
    assert config.validate().node.publish_tf == "map_to_base_link"
    for mode in config.TF_MODES:
        assert config.validate({"publish_tf": mode}).node.publish_tf == mode
    for bad in ("yes", "map->odom", 1, None):
        with pytest.raises(ValueError, match=r"publish_tf: invalid value .*expected one of "
                                             r"map_to_odom, map_to_base_link, none"):
            config.validate({"publish_tf": bad})
    with pytest.raises(ValueError, match="odom_frame: 'map' must differ"):
        config.validate({"publish_tf": "map_to_odom", "odom_frame": "map"})


def test_the_nav2_style_file_reads_as_the_node_parameters():
    values = config.load_params_file(NAV2_FILE)
    values.pop("use_sim_time")
    p = config.validate(values)
    assert p.node.publish_tf == "map_to_odom"
    assert (p.node.map_frame, p.node.odom_frame, p.node.base_frame) == ("map", "odom",
                                                                        "base_link")
    # every key is commented: the line before each key is a comment
    lines = NAV2_FILE.read_text(encoding="utf-8").splitlines()
    for i, line in enumerate(lines):
        stripped = line.strip()
        if ":" in stripped and not stripped.startswith("#") and not stripped.endswith(":"):
            assert lines[i - 1].strip().startswith("#") or lines[i - 2].strip().startswith("#"), \
                line


@pytest.mark.graph
def test_the_node_loads_the_nav2_style_file(ros):
    """The file through rcl's own parser, as ``--params-file`` gives it to the node."""
    import rclpy
    from rclpy.parameter import Parameter
    from ins_gnss_fusion.ros.fusion_node import FusionNode
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["--ros-args", "--params-file", str(NAV2_FILE),
                                  "-r", "odom:=/wheel/odometry"])
    try:
        node = FusionNode(context=ctx)
        try:
            n = node.params.node
            assert (n.publish_tf, n.odom_frame, n.transform_time_offset, n.odom_max_age,
                    n.output_rate) == ("map_to_odom", "odom", 0.1, 0.5, 30.0)
            assert node.params["aids.nhc"] is True
            assert node.params["gnss.lever_arm"] == [0.0, 0.0, -0.3]
            # the odom input, remapped as a launch file would
            assert node._inputs["odom"].topic_name == "/wheel/odometry"
            # the old boolean at run time, and a refusal
            res = node.set_parameters([Parameter("publish_tf", value="yes")])[0]
            assert not res.successful and "publish_tf: invalid value 'yes'" in res.reason
            assert node.set_parameters([Parameter("publish_tf", value=True)])[0].successful
            assert node.params.node.publish_tf == "map_to_base_link"
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_odom_messages_are_checked_at_the_edge():
    from ins_gnss_fusion.ros.conversions import odometry_pose
    pose = transforms.Transform(np.array([1.0, 2.0, 0.5]), _yaw_quat(0.3))
    m = _odom_msg(12.5, pose, frame="/odom", child="/base_link")     # tf2 drops the '/'
    t, got, reason = odometry_pose(m, "odom", "base_link")
    assert (t, reason) == (12.5, "") and np.allclose(got.pos, pose.pos)
    m = _odom_msg(12.5, transforms.Transform(pose.pos, 1.005 * pose.quat))
    _, got, reason = odometry_pose(m, "odom", "base_link")
    assert reason == "" and abs(np.linalg.norm(got.quat) - 1.0) < 1e-15    # normalized
    for q, words in ((np.zeros(4), "orientation not a unit quaternion (norm 0)"),
                     (1.1 * pose.quat, "orientation not a unit quaternion (norm 1.1)"),
                     (np.array([0.0, 0.0, np.inf, 1.0]), "non-finite pose")):
        _, got, reason = odometry_pose(_odom_msg(1.0, transforms.Transform(pose.pos, q)),
                                       "odom", "base_link")
        assert got is None and reason == words
    _, got, reason = odometry_pose(_odom_msg(1.0, pose, child="base_footprint"), "odom",
                                   "base_link")
    assert got is None and reason == ("child_frame_id 'base_footprint' is not base_frame "
                                      "'base_link'")
