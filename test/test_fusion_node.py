"""The fusion node over a real rclpy graph (Fast DDS, one process, SingleThreadedExecutor;
the node's own process spins the EventsExecutor by default, tested at the end).

* The node is the core: a seeded synthetic drive published message by message (mode
  parameters, sort_window > 0, every batch consumed before the next) gives the offline
  ``app.offline.run_offline`` solution on the same stamps: position to 1e-6 m, attitude to 1e-9
  rad; frames, stamps, covariances (against the offline P) and the bias topics.
* Auto-initialization through the node on the rest-then-drive run: nothing published
  before, WARN diagnostics with the initializer's status, heading within 1 deg 30 s after
  the vehicle starts to move.
* Bad input on every topic, one case each: refused or handled, counted in the diagnostics,
  no crash, no NaN in any output.
* Parameter validation at start-up (a subprocess exits with status 1 and one clear line)
  and at run time (the set_parameters service refuses).

No sleeps as synchronisation: the executor spins until a condition holds, with a deadline.
"""
import itertools
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest

from ins_gnss_fusion import config, frames
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.attitude import euler_from_quat, wrap_angle
from ins_gnss_fusion.core.initialization import from_parameters
from ins_gnss_fusion.profiles.turin import turin_parameters
from ins_gnss_fusion.app.offline import OfflineInputs, run_offline
from graph_helpers import NodeGraph
from synthetic_drive import LEVER_ARM, make_drive, messages, offline_inputs, truth_parameters

pytestmark = pytest.mark.graph

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_ns = itertools.count()


# ---------------------------------------------------------------------------------- harness
class Harness(NodeGraph):
    """A FusionNode and a tester node (publishers of the inputs, recorders of the outputs)
    in one executor, under a namespace of their own."""

    def __init__(self, overrides, vel_type=None):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import TwistWithCovarianceStamped, Vector3Stamped
        from nav_msgs.msg import Odometry
        from rclpy.parameter import Parameter
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Imu, NavSatFix

        from ins_gnss_fusion.ros.fusion_node import FusionNode

        self.ns = f"/fn{os.getpid()}_{next(_ns)}"
        # the drives are synthesized with the Ekinox errors: the filter is told so
        overrides = {**turin_parameters(), **overrides}
        super().__init__(FusionNode(namespace=self.ns, parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()]))
        q_in = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                          reliability=ReliabilityPolicy.RELIABLE)
        q_out = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100000,
                           reliability=ReliabilityPolicy.RELIABLE)
        tn = self.tester
        self.pub_imu = tn.create_publisher(Imu, "imu/data", q_in)
        self.pub_fix = tn.create_publisher(NavSatFix, "gnss/fix", q_in)
        self.pub_vel = tn.create_publisher(vel_type or TwistWithCovarianceStamped, "gnss/vel",
                                           q_in)
        self.out = {"odom": [], "fix": [], "bg": [], "ba": [], "diag": []}
        subs = [(Odometry, "odometry/filtered", "odom"), (NavSatFix, "fix/filtered", "fix"),
                (Vector3Stamped, "imu/bias/gyro", "bg"), (Vector3Stamped, "imu/bias/accel", "ba"),
                (DiagnosticArray, "diagnostics", "diag")]
        self.subs = [tn.create_subscription(cls, topic, self.out[key].append, q_out)
                     for cls, topic, key in subs]
        self.sent = {"imu": 0, "fix": 0, "vel": 0}
        assert self.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in
                                           (self.pub_imu, self.pub_fix, self.pub_vel))
                               and all(s.get_publisher_count() >= 1 for s in self.subs), 10.0), \
            "the tester and the node did not discover each other"

    def consumed(self):
        r = self.node.received
        return r["imu"] == self.sent["imu"] and r["fix"] == self.sent["fix"] \
            and r["vel"] == self.sent["vel"]

    def publish(self, kind, msg):
        {"imu": self.pub_imu, "fix": self.pub_fix, "vel": self.pub_vel}[kind].publish(msg)
        self.sent[kind] += 1

    def feed(self, imu_msgs, gnss, batch=100):
        """Publish the IMU messages and, before the IMU message of their index, the GNSS
        (index, fix, vel) triples; wait until the node took each batch."""
        by_k = {}
        for k, f, v in gnss:
            by_k.setdefault(k, []).append((f, v))
        for k, m in enumerate(imu_msgs):
            for f, v in by_k.get(k, ()):
                if f is not None:
                    self.publish("fix", f)
                if v is not None:
                    self.publish("vel", v)
            self.publish("imu", m)
            if (k + 1) % batch == 0:
                assert self.spin_until(self.consumed, 10.0), (self.node.received, self.sent)
        assert self.spin_until(self.consumed, 10.0), (self.node.received, self.sent)

    def settle(self):
        """Spin until every output published so far has reached the tester."""
        n = self.node.counts.get("outputs published", 0)
        assert self.spin_until(lambda: len(self.out["odom"]) == n and len(self.out["fix"]) == n
                               and len(self.out["bg"]) == n and len(self.out["ba"]) == n, 10.0), \
            (n, {k: len(v) for k, v in self.out.items()})

    def diagnostics(self):
        """Publish a diagnostics report now and return it as (status, {key: value})."""
        n = len(self.out["diag"])
        self.node.publish_diagnostics()
        assert self.spin_until(lambda: len(self.out["diag"]) > n, 10.0)
        st = self.out["diag"][-1].status[0]
        return st, {kv.key: kv.value for kv in st.values}


class EventsHarness(Harness):
    """A :class:`Harness` under the EventsExecutor (:attr:`NodeGraph.EVENTS`), as the node
    runs live: for the fault matrix and the tests of behaviour. Not for those of equality
    with the offline run: it takes each topic's messages as they come, and the first fix
    of a burst sometimes comes after 0.3 s of IMU, beyond the sort window. The rows already
    published then differ (up to 1.6 m at 0.2-0.38 s), the rest equal to 7e-10 m."""

    EVENTS = True


def _finite_outputs(h):
    for m in h.out["odom"]:
        p, o = m.pose.pose.position, m.pose.pose.orientation
        t = m.twist.twist
        vals = [p.x, p.y, p.z, o.x, o.y, o.z, o.w, t.linear.x, t.linear.y, t.linear.z,
                t.angular.x, t.angular.y, t.angular.z]
        if not (all(math.isfinite(v) for v in vals) and np.all(np.isfinite(m.pose.covariance))
                and np.all(np.isfinite(m.twist.covariance))):
            return False
    for m in h.out["fix"]:
        if not (math.isfinite(m.latitude + m.longitude + m.altitude)
                and np.all(np.isfinite(m.position_covariance))):
            return False
    for m in h.out["bg"] + h.out["ba"]:
        if not math.isfinite(m.vector.x + m.vector.y + m.vector.z):
            return False
    return True


def _stamp(m):
    return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9


_param_init = truth_parameters


# ---------------------------------------------------------------------------------- node = core
@pytest.fixture(scope="module")
def drive():
    return make_drive(duration=40.0, rest=8.0, seed=11)


@pytest.fixture(scope="module")
def same_input(ros, drive):
    """The drive through the node and through the offline run (same params and state)."""
    imu, gnss = messages(drive)
    # one diagnostics report, the one asked for at the end: its rates cover the whole drive
    overrides = dict(_param_init(drive), sort_window=0.1, output_rate=50.0,
                     diagnostics_rate=0.01)
    params = config.validate({**turin_parameters(), **overrides})
    h = Harness(overrides)
    try:
        start = time.perf_counter()
        h.feed(imu, gnss)
        h.node.flush()
        h.settle()
        st, kv = h.diagnostics()
        wall = time.perf_counter() - start
        _, kv_again = h.diagnostics()       # nothing arrived since the previous report
        node_counts = dict(h.node.counts)
        received = dict(h.node.received)
        out = {k: list(v) for k, v in h.out.items()}
    finally:
        h.close()
    t, gyro, accel, fixes = offline_inputs(imu, gnss, params)
    _, nav0, P0 = from_parameters(params.init, params.imu)
    res = run_offline(OfflineInputs(params, t, gyro, accel, fixes, (t[0], nav0, P0)), 50.0)
    print(f"\nnode: {len(imu)} IMU + {len(gnss)} GNSS epochs in {wall:.2f} s wall; "
          f"{len(out['odom'])} outputs")
    return dict(out=out, res=res, diag=(st, kv), diag_again=kv_again, counts=node_counts,
                received=received,
                imu=imu, gnss=gnss, fixes=fixes, params=params)


def test_nothing_lost_and_the_same_stamps(same_input):
    s = same_input
    assert s["received"] == {"imu": len(s["imu"]), "fix": len(s["gnss"]),
                             "vel": len(s["gnss"])}
    t_off = s["res"].solution["t"]
    for key in ("odom", "fix", "bg", "ba"):
        t_node = np.array([_stamp(m) for m in s["out"][key]])
        assert np.array_equal(t_node, t_off), key
    assert len(t_off) == 40 * 50 + 1
    # stamped with the IMU message's own stamp
    imu_stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in s["imu"]}
    assert all((m.header.stamp.sec, m.header.stamp.nanosec) in imu_stamps
               for m in s["out"]["odom"])


def test_node_solution_equals_the_offline_run(same_input):
    from ins_gnss_fusion.ros import conversions as cv
    s = same_input
    sol = s["res"].solution
    llh_off = np.column_stack([sol["lat"], sol["lon"], sol["h"]])
    fixes = s["out"]["fix"]
    llh_node = np.column_stack([np.radians([m.latitude for m in fixes]),
                                np.radians([m.longitude for m in fixes]),
                                [m.altitude for m in fixes]])
    d_fix = np.abs(earth.llh_delta_to_ned(llh_node, llh_off)).max()
    # mode parameters with an output due at t0, before any fix: the datum is the initial
    # position (with a fix first, or in mode auto, it is the first valid fix)
    datum = llh_off[0]
    enu_off = earth.llh_to_enu(llh_off, datum)
    odom = s["out"]["odom"]
    enu_node = np.array([[m.pose.pose.position.x, m.pose.pose.position.y,
                          m.pose.pose.position.z] for m in odom])
    d_pose = np.abs(enu_node - enu_off).max()
    att = []
    for m, llh in zip(odom, llh_off):
        o = m.pose.pose.orientation
        h_map, _ = frames.map_rotation(llh, datum)
        att.append(euler_from_quat(frames.quat_from_map_orientation((o.x, o.y, o.z, o.w), h_map)))
    eul_off = np.column_stack([sol["roll"], sol["pitch"], sol["yaw"]])
    d_att = np.abs(wrap_angle(np.array(att) - eul_off)).max()
    print(f"\nnode vs offline over {len(odom)} rows: position {max(d_fix, d_pose):.2e} m "
          f"(fix {d_fix:.2e}, pose {d_pose:.2e}), attitude {d_att:.2e} rad")
    assert d_fix < 1e-6 and d_pose < 1e-6
    assert d_att < 1e-9
    # the run was not trivial: GNSS applied, vehicle moved ~300 m, heading changed
    assert s["res"].stats.applied == {"gnss_pos": len(s["gnss"]), "gnss_vel": len(s["gnss"])}
    assert np.ptp(enu_off[:, 0]) > 100 and np.ptp(eul_off[:, 2]) > 1.0


def test_bias_topics_in_the_imu_frame_and_convention(same_input):
    s = same_input
    sol = s["res"].solution
    bg = np.array([[m.vector.x, -m.vector.y, -m.vector.z] for m in s["out"]["bg"]])  # FLU->FRD
    ba = np.array([[m.vector.x, -m.vector.y, -m.vector.z] for m in s["out"]["ba"]])
    assert np.allclose(bg, np.column_stack([sol["bgx"], sol["bgy"], sol["bgz"]]), rtol=0,
                       atol=1e-15)
    assert np.allclose(ba, np.column_stack([sol["bax"], sol["bay"], sol["baz"]]), rtol=0,
                       atol=1e-15)
    assert all(m.header.frame_id == "imu_link" for m in s["out"]["bg"] + s["out"]["ba"])


def test_frames_and_covariances_consistent_with_the_filter(same_input):
    from sensor_msgs.msg import NavSatFix, NavSatStatus

    from ins_gnss_fusion.ros import conversions as cv
    s = same_input
    sol = s["res"].solution
    blocks = s["res"].cov_blocks               # offline P[0:9, 0:9] at each row
    datum = np.array([sol["lat"][0], sol["lon"][0], sol["h"][0]])
    T = earth.NED_ENU
    for i in range(0, len(blocks), 97):
        m, f = s["out"]["odom"][i], s["out"]["fix"][i]
        assert m.header.frame_id == "map" and m.child_frame_id == "base_link"
        assert f.header.frame_id == "base_link"
        assert f.position_covariance_type == NavSatFix.COVARIANCE_TYPE_KNOWN
        # a fix while GNSS aids the solution, none while dead-reckoning
        assert f.status.status == (NavSatStatus.STATUS_FIX if sol["gnss_on"][i]
                                   else NavSatStatus.STATUS_NO_FIX)
        llh = (sol["lat"][i], sol["lon"][i], sol["h"][i])
        o = m.pose.pose.orientation
        quat = frames.quat_from_map_orientation((o.x, o.y, o.z, o.w),
                                                frames.map_rotation(llh, datum)[0])
        pose_cov = np.array(m.pose.covariance).reshape(6, 6)
        expected = frames.pose_covariance(blocks[i], quat, frames.map_rotation(llh, datum)[1])
        assert np.allclose(pose_cov, expected, rtol=1e-9, atol=1e-18)
        assert np.array_equal(pose_cov, pose_cov.T)
        assert np.all(np.linalg.eigvalsh(pose_cov) > 0)
        # the position variances are the filter's, rotated to ENU (datum axes: ~1e-4 rad off)
        assert np.allclose(np.diag(pose_cov)[0:3], np.diag(T @ blocks[i][3:6, 3:6] @ T.T),
                           rtol=1e-3)
        fix_cov = np.array(f.position_covariance).reshape(3, 3)
        assert np.allclose(fix_cov, T @ blocks[i][3:6, 3:6] @ T.T, rtol=1e-12, atol=1e-20)
        twist_cov = np.array(m.twist.covariance).reshape(6, 6)
        assert np.array_equal(twist_cov, twist_cov.T)
        assert np.all(np.linalg.eigvalsh(twist_cov) > 0)
        p21 = np.zeros((21, 21))
        p21[0:9, 0:9] = blocks[i]
        vel_n = np.array([sol["vn"][i], sol["ve"][i], sol["vd"][i]])
        from ins_gnss_fusion.core.attitude import dcm_from_quat
        lin = frames.twist_covariance(p21, quat, dcm_from_quat(quat) @ vel_n, [0.0] * 3, 0.0)
        assert np.allclose(twist_cov[0:3, 0:3], lin[0:3, 0:3], rtol=1e-9, atol=1e-18)
        # the angular block: bias variance + arw^2 * output_rate (50 Hz)
        arw = np.array(s["params"]["imu.gyro_arw"])
        assert np.all(np.diag(twist_cov)[3:6] > arw ** 2 * 50.0)


def test_twist_is_the_body_velocity_and_rate(same_input, drive):
    s = same_input
    k_of = {round(t, 6): k for k, t in enumerate(drive.t)}
    for m in s["out"]["odom"][::50]:
        k = k_of[round(_stamp(m), 6)]
        from ins_gnss_fusion.core.attitude import dcm_from_quat
        v_b = dcm_from_quat(drive.truth.quat[k]) @ drive.truth.vel_n[k]
        lin = m.twist.twist.linear
        assert np.allclose([lin.x, -lin.y, -lin.z], v_b, atol=0.15)
        ang = m.twist.twist.angular
        assert abs(-ang.z - drive.gyro[k][2]) < 0.02       # yaw rate, FLU z = -FRD z


def test_diagnostics_content_when_running(same_input):
    from diagnostic_msgs.msg import DiagnosticStatus
    st, kv = same_input["diag"]
    n_imu, n_gnss = len(same_input["imu"]), len(same_input["gnss"])
    assert st.name == "ins_gnss_fusion: filter"
    assert st.level == DiagnosticStatus.OK and st.message == "running"
    assert kv["state"] == "running"
    assert float(kv["imu rate [Hz]"]) == pytest.approx(200.0, rel=1e-6)
    assert float(kv["gnss rate [Hz]"]) == pytest.approx(5.0, rel=1e-6)
    again = same_input["diag_again"]        # a dead input reads 0 Hz, not the old rate
    assert float(again["imu rate [Hz]"]) == 0.0 and float(again["gnss rate [Hz]"]) == 0.0
    assert int(kv["imu received"]) == n_imu
    assert int(kv["imu accepted"]) == n_imu - 1        # the first only fixes t0
    assert int(kv["imu rejected"]) == 0 and int(kv["gnss_pos rejected"]) == 0
    assert int(kv["gnss_vel rejected"]) == 0
    assert int(kv["gnss_pos applied"]) == int(kv["gnss_vel applied"]) == n_gnss
    assert int(kv["gnss_pos late"]) == 0 and int(kv["gnss_pos gated"]) == 0
    assert int(kv["outputs published"]) == 40 * 50 + 1
    assert 0.0 <= float(kv["time since last gnss update [s]"]) <= 0.2
    assert 0.0 < float(kv["position sigma horizontal [m]"]) < 1.0
    assert 0.0 < float(kv["position sigma vertical [m]"]) < 1.0
    assert math.isfinite(float(kv["gnss_pos last nis"]))
    assert math.isfinite(float(kv["gnss_vel last nis"]))


def test_frd_imu_twist_stamped_and_datum_parameter(ros, short_drive):
    """imu_convention frd, gnss_vel_type twist and a datum parameter: the offline numbers
    again (through the same conversions), biases published in FRD, pose from that datum."""
    from geometry_msgs.msg import TwistStamped
    from sensor_msgs.msg import Imu

    from ins_gnss_fusion.ros import conversions as cv
    d, imu_flu, gnss = short_drive
    imu = []
    for m in imu_flu:                              # the same samples, FRD axes
        f = Imu()
        f.header = m.header
        w, a = m.angular_velocity, m.linear_acceleration
        f.angular_velocity.x, f.angular_velocity.y, f.angular_velocity.z = w.x, -w.y, -w.z
        f.linear_acceleration.x, f.linear_acceleration.y, f.linear_acceleration.z = (
            a.x, -a.y, -a.z)
        imu.append(f)
    twist = []
    for k, fm, vm in gnss:
        ts = TwistStamped()
        ts.header = vm.header
        ts.twist = vm.twist.twist
        twist.append((k, fm, ts))
    datum_deg = [45.06, 7.66, 200.0]
    overrides = dict(_param_init(d), imu_convention="frd", gnss_vel_type="twist",
                     datum=datum_deg, sort_window=0.05, output_rate=10.0)
    params = config.validate({**turin_parameters(), **overrides})
    h = Harness(overrides, vel_type=TwistStamped)
    try:
        h.feed(imu, twist)
        h.node.flush()
        h.settle()
        out = {k: list(v) for k, v in h.out.items()}
    finally:
        h.close()
    t, gyro, accel, fixes = offline_inputs(imu, twist, params)
    assert np.array_equal(gyro, offline_inputs(imu_flu, gnss, config.validate())[1])
    _, nav0, P0 = from_parameters(params.init, params.imu)
    res = run_offline(OfflineInputs(params, t, gyro, accel, fixes, (t[0], nav0, P0)), 10.0)
    sol = res.solution
    assert res.stats.applied["gnss_pos"] == len(gnss)
    llh_off = np.column_stack([sol["lat"], sol["lon"], sol["h"]])
    datum = cv.llh_from_degrees(*datum_deg)
    enu = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
                    for m in out["odom"]])
    assert enu.shape == (len(sol["t"]), 3)
    assert np.abs(enu - earth.llh_to_enu(llh_off, datum)).max() < 1e-6
    assert np.linalg.norm(enu[0]) > 300.0           # the datum is not the start
    bg = np.array([[m.vector.x, m.vector.y, m.vector.z] for m in out["bg"]])
    assert np.allclose(bg, np.column_stack([sol["bgx"], sol["bgy"], sol["bgz"]]), rtol=0,
                       atol=1e-15)                   # FRD as the IMU, no axis flip


# ---------------------------------------------------------------------------------- auto-init
def test_an_input_with_no_publisher_is_named_in_the_diagnostics(ros, monkeypatch):
    """A velocity topic nobody publishes (a remap to a wrong name): after SILENT_AFTER s the
    diagnostics WARN with its resolved name, and the TF that cannot be published is said
    once at start (the pip wheels have no tf2_ros)."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from ins_gnss_fusion.ros import fusion_node
    monkeypatch.setattr(fusion_node, "SILENT_AFTER", 0.5)
    h = Harness({})
    try:
        h.tester.destroy_publisher(h.pub_vel)
        vel = h.node._inputs["vel"]
        assert h.spin_until(lambda: vel.get_publisher_count() == 0, 10.0)
        h.spin_until(lambda: False, 0.6)
        st, kv = h.diagnostics()
        assert kv["inputs without a publisher"] == f"{h.ns}/gnss/vel"
        assert st.level == DiagnosticStatus.WARN
        assert st.message.startswith(f"no publisher on {h.ns}/gnss/vel (a remap")
        # the IMU and the fix have a publisher: waited for, not missing
        assert "imu/data" not in st.message and "waiting for" in st.message
    finally:
        h.close()


def test_auto_initialization_through_the_node(ros):
    from diagnostic_msgs.msg import DiagnosticStatus

    from ins_gnss_fusion.ros import conversions as cv
    d = make_drive(duration=45.0, rest=10.0, seed=12)
    imu, gnss = messages(d)
    h = Harness({"gnss.lever_arm": LEVER_ARM.tolist(), "output_rate": 10.0})
    try:
        k_still = 400                                   # 2 s: at rest, levelled
        h.feed(imu[:k_still], [g for g in gnss if g[0] < k_still])
        st, kv = h.diagnostics()
        assert st.level == DiagnosticStatus.WARN
        assert kv["state"].startswith("initializing: ")
        assert "waiting for speed > 3 m/s for heading" in kv["state"]
        assert h.node.counts.get("outputs published", 0) == 0
        h.feed(imu[k_still:], [(k - k_still, f, v) for k, f, v in gnss if k >= k_still])
        h.settle()
        st, kv = h.diagnostics()
        assert kv["state"] == "running" and st.level == DiagnosticStatus.OK
        odom = h.out["odom"]
        t_first = _stamp(odom[0])
        assert d.move_t < t_first < d.move_t + 5.0      # nothing before the initialization
        # heading from the odometry orientation (the map axes are the local ENU to 1e-4 rad)
        late = []
        for m in odom:
            t = _stamp(m)
            k = int(round((t - d.t[0]) * 200))
            o = m.pose.pose.orientation
            q = frames.quat_from_map_orientation((o.x, o.y, o.z, o.w))
            e = math.degrees(float(wrap_angle(euler_from_quat(q)[2] - d.truth.euler[k, 2])))
            if t - d.move_t >= 30.0:
                late.append(e)
        print(f"\nauto-init through the node: first output {t_first - d.move_t:.2f} s after "
              f"moving; heading error 30 s after moving {late[0]:.3f} deg, max after "
              f"{max(abs(e) for e in late):.3f} deg")
        assert all(abs(e) < 1.0 for e in late)
        assert _finite_outputs(h)
    finally:
        h.close()


# ---------------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def short_drive():
    d = make_drive(duration=6.0, rest=10.0, seed=13)     # at rest all along
    imu, gnss = messages(d)
    return d, imu, gnss


def _with_stamp(m, t):
    """A copy of message ``m`` stamped ``t`` (s)."""
    from ins_gnss_fusion.ros import conversions as cv
    m = _copy(m)
    cv.sec_to_stamp(t, m.header.stamp)
    return m


def _copy(msg):
    from rclpy.serialization import deserialize_message, serialize_message
    return deserialize_message(serialize_message(msg), type(msg))


def _bad_cases():
    """name -> (mutate(imu, gnss) -> (imu, gnss), {diagnostics key: expected value}, extra)."""
    from sensor_msgs.msg import NavSatFix

    def imu_field(name, value):
        def f(imu, gnss):
            m = _copy(imu[500])                       # stamped 1 ms after imu[499]
            from ins_gnss_fusion.ros import conversions as cv
            cv.sec_to_stamp(_stamp(imu[499]) + 0.001, m.header.stamp)
            setattr(m.angular_velocity if name == "gyro" else m.linear_acceleration, "y", value)
            return (list(imu[:500]) + [m] + list(imu[500:]),
                    [(k + (k >= 500), f_, v) for k, f_, v in gnss])
        return f

    def imu_stamp(delta):
        def f(imu, gnss):
            m = _copy(imu[500])                       # after imu[500], stamped delta from it
            from ins_gnss_fusion.ros import conversions as cv
            cv.sec_to_stamp(_stamp(m) + delta, m.header.stamp)
            return (list(imu[:501]) + [m] + list(imu[501:]),
                    [(k + (k > 500), f_, v) for k, f_, v in gnss])
        return f

    def gap(imu, gnss):
        # 1.2 s without IMU (GNSS goes on)
        drop = set(range(500, 740))
        keep = [k for k in range(len(imu)) if k not in drop]
        new = {k: i for i, k in enumerate(keep)}
        out = []
        for k, f_, v in gnss:
            out.append((new.get(k, new[740]), f_, v))
        return [imu[k] for k in keep], out

    def restart(imu, gnss):
        # the source restarts from its beginning (a bag loop) after 4 s; the new loop's
        # first fix comes before its first IMU sample (it must not be lost)
        n = 800
        k0, f0, v0 = gnss[0]
        return (list(imu[:n]) + list(imu),
                [g for g in gnss if g[0] < n] + [(n, _copy(f0), _copy(v0))]
                + [(k + n, f_, v) for k, f_, v in gnss[1:]])

    def fix_mut(mutate, index=10):
        def f(imu, gnss):
            gnss = list(gnss)
            k, f_, v = gnss[index]
            f_ = _copy(f_)
            mutate(f_)
            gnss[index] = (k, f_, v)
            return imu, gnss
        return f

    def vel_mut(mutate, index=10):
        def f(imu, gnss):
            gnss = list(gnss)
            k, f_, v = gnss[index]
            v = _copy(v)
            mutate(v)
            gnss[index] = (k, f_, v)
            return imu, gnss
        return f

    def dup_fix(imu, gnss):
        gnss = list(gnss)
        k, f_, v = gnss[10]
        gnss.insert(11, (k + 5, _copy(f_), None))
        return imu, gnss

    def old_fix(imu, gnss):
        gnss = list(gnss)
        k, f_, v = gnss[5]
        # 4 s late, older than the history; published with the fixes at 5.2 s (an IMU
        # sample after it decides that it is too old and not the start of a new loop)
        gnss.insert(-2, (gnss[-3][0], _copy(f_), None))
        return imu, gnss

    def gnss_gap(imu, gnss):
        # GNSS stops after 2.8 s (the run lasts 6 s)
        return imu, [g for g in gnss if g[0] < 600]

    def dup_vel(imu, gnss):
        gnss = list(gnss)
        k, f_, v = gnss[10]
        gnss.insert(11, (k + 5, None, _copy(v)))
        return imu, gnss

    def nan_burst(imu, gnss):
        imu = list(imu)
        bad = []
        for i in range(20):
            m = _copy(imu[500])
            m.angular_velocity.x = math.nan
            bad.append(m)
        return imu[:500] + bad + imu[500:], [(k + 20 * (k >= 500), f_, v) for k, f_, v in gnss]

    def set_lat_nan(m):
        m.latitude = math.nan

    def set_alt_inf(m):
        m.altitude = math.inf

    def set_no_fix(m):
        m.status.status = -1

    def set_invalid_status(m):
        m.status.status = -3            # no status of NavSatStatus

    def set_jump(m):
        m.latitude += 200.0 / 111_000.0     # 200 m north for one fix: refused by the gate

    def set_status_unknown(m):
        m.status.status = -2            # Jazzy's default, left by a driver: still a fix

    def set_zero_cov(m):
        m.position_covariance = np.zeros(9)
        m.position_covariance_type = NavSatFix.COVARIANCE_TYPE_KNOWN

    def set_neg_cov(m):
        m.position_covariance = np.diag([0.25, -0.25, 1.0]).ravel()
        m.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN

    def set_vel_nan(m):
        m.twist.twist.linear.x = math.nan

    def set_vel_neg(m):
        c = np.zeros((6, 6))
        c[0:3, 0:3] = np.diag([-0.01, 0.0025, 0.0025])
        m.twist.covariance = c.ravel()

    return {
        "imu_nan": (imu_field("gyro", math.nan), {"imu rejected: non-finite value": 1}),
        "imu_inf": (imu_field("accel", math.inf), {"imu rejected: non-finite value": 1}),
        "imu_backwards": (imu_stamp(-0.5), {"imu rejected: stamp went backwards": 1,
                                            "source restarts": 0}),
        "imu_duplicate": (imu_stamp(0.0), {"imu rejected: duplicate stamp": 1}),
        "imu_gap": (gap, {"imu gaps": 1, "imu rejected": 0}),
        "imu_restart": (restart, {"source restarts": 1, "gnss_pos rejected": 0,
                                  "gnss_vel rejected": 0}),
        "imu_nan_burst": (nan_burst, {"imu rejected: non-finite value": 20}),
        "fix_nan": (fix_mut(set_lat_nan), {"gnss_pos rejected: non-finite position": 1,
                                           "gnss_vel rejected": 0}),
        "fix_inf": (fix_mut(set_alt_inf), {"gnss_pos rejected: non-finite position": 1}),
        "fix_no_fix": (fix_mut(set_no_fix), {"gnss_pos rejected: no fix (STATUS_NO_FIX)": 1}),
        "fix_invalid_status": (fix_mut(set_invalid_status), {
            "gnss_pos rejected: invalid status -3": 1}),
        "fix_jump": (fix_mut(set_jump), {"gnss_pos gated": 1, "gnss_pos forced": 0}),
        "fix_status_unknown": (fix_mut(set_status_unknown), {
            "gnss_pos status unknown (used)": 1, "gnss_pos rejected": 0}),
        "fix_zero_cov": (fix_mut(set_zero_cov), {"bad covariance replaced": 1,
                                                 "gnss_pos rejected": 0}),
        "fix_negative_cov": (fix_mut(set_neg_cov), {"bad covariance replaced": 1,
                                                    "gnss_pos rejected": 0}),
        "fix_duplicate": (dup_fix, {"gnss_pos rejected: duplicate stamp": 1}),
        "fix_too_old": (old_fix, {"gnss_pos rejected: older than the kept IMU history": 1}),
        "gnss_gap": (gnss_gap, {"gnss_pos rejected": 0}),
        "vel_duplicate": (dup_vel, {"gnss_vel rejected: duplicate stamp": 1,
                                    "gnss_pos rejected": 0}),
        "vel_nan": (vel_mut(set_vel_nan), {"gnss_vel rejected: non-finite velocity": 1,
                                           "gnss_pos rejected": 0}),
        "vel_negative_cov": (vel_mut(set_vel_neg), {"bad velocity covariance replaced": 1,
                                                    "gnss_pos rejected": 0}),
    }


@pytest.mark.parametrize("case", sorted(_bad_cases()))
def test_bad_input_is_refused_or_handled_and_counted(ros, short_drive, case):
    from diagnostic_msgs.msg import DiagnosticStatus
    d, imu, gnss = short_drive
    mutate, expected = _bad_cases()[case]
    imu2, gnss2 = mutate(imu, gnss)
    # one diagnostics report, the one asked for at the end: it covers the whole run
    h = Harness(dict(_param_init(d), output_rate=20.0, diagnostics_rate=0.01))
    try:
        h.feed(imu2, gnss2)
        h.settle()
        st, kv = h.diagnostics()
        for key, val in expected.items():
            assert int(kv.get(key, 0)) == val, (key, kv)
        assert _finite_outputs(h)
        # the node went on: outputs up to the last IMU stamp
        assert abs(_stamp(h.out["odom"][-1]) - _stamp(imu2[-1])) < 0.06
        assert h.node.counts.get("non-finite outputs suppressed", 0) == 0
        if case == "imu_nan_burst":
            assert st.level == DiagnosticStatus.ERROR
        elif case == "gnss_gap":
            # the last fix is at 2.8 s, the last IMU sample at 6.0 s: dead-reckoning, at OK
            # within diagnostics_gnss_timeout (10 s), and said
            assert st.level == DiagnosticStatus.OK, st.message
            assert "dead-reckoning: no GNSS update for 3.2 s" in st.message
            assert float(kv["time since last gnss update [s]"]) == pytest.approx(3.2, abs=1e-6)
            # fix/filtered says it is dead-reckoning: a fix while aided, none after
            from sensor_msgs.msg import NavSatStatus
            status = [m.status.status for m in sorted(h.out["fix"], key=_stamp)]
            assert NavSatStatus.STATUS_FIX in status[:len(status) // 2]
            assert status[-1] == NavSatStatus.STATUS_NO_FIX
        elif case in ("imu_gap", "fix_jump"):
            # a degraded solution is not OK: the report after the gap or the refusal says so
            assert st.level == DiagnosticStatus.WARN and "degraded" in st.message, st.message
            assert ("IMU gap" if case == "imu_gap" else "refused by the gate") in st.message
        else:
            assert st.level == DiagnosticStatus.OK, (st.message, kv)
        if case == "imu_restart":
            # re-initialized at the first stamp of the new loop, outputs start again there
            t = [_stamp(m) for m in h.out["odom"]]
            back = [i for i in range(1, len(t)) if t[i] < t[i - 1]]
            assert len(back) == 1 and t[back[0]] == _stamp(imu[0])
            # the rate counts from the restart, not from the first message of the run
            assert float(kv["imu rate [Hz]"]) == pytest.approx(200.0, rel=0.01)
    finally:
        h.close()


# ---------------------------------------------------------------------------------- parameters
def _run_node(*ros_args):
    env = dict(os.environ)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["ROS_DOMAIN_ID"]
    return subprocess.run([sys.executable, "-m", "ins_gnss_fusion.ros.fusion_node",
                           "--ros-args", *ros_args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=60)


@pytest.mark.parametrize("arg, words", [
    ("output_rate:=-5.0", ["output_rate", "must be positive"]),
    ("imu_convention:=nwu", ["imu_convention", "flu, frd"]),
])
def test_invalid_parameter_at_start_up_exits_with_one_clear_line(arg, words):
    r = _run_node("-p", arg)
    assert r.returncode == 1, (r.returncode, r.stderr)
    # the node's own lines (Fast DDS may add a shared-memory port notice of its own)
    err = [line for line in (r.stderr + r.stdout).splitlines() if "[ins_gnss_fusion]" in line]
    assert len(err) == 1, r.stderr
    assert "Traceback" not in r.stderr and "[ERROR]" in err[0]
    assert all(w in err[0] for w in words), err[0]


@pytest.mark.parametrize("content", [None, "ins_gnss_fusion: [1, 2\n"])
def test_a_missing_or_malformed_parameters_file_is_one_line(tmp_path, content):
    path = tmp_path / "params.yaml"
    if content is not None:
        path.write_text(content)
    r = _run_node("--params-file", str(path))
    assert r.returncode == 1, (r.returncode, r.stderr)
    err = [line for line in (r.stderr + r.stdout).splitlines() if "[ins_gnss_fusion]" in line]
    assert len(err) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "cannot start" in err[0] and "params file" in err[0] and str(path) in err[0]


def test_a_parameters_file_for_another_node_name_is_refused(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text("fusion_node:\n  ros__parameters:\n    output_rate: 20.0\n")
    r = _run_node("--params-file", str(path))
    assert r.returncode == 1, (r.returncode, r.stderr)
    err = [line for line in (r.stderr + r.stdout).splitlines() if "[ins_gnss_fusion]" in line]
    assert len(err) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "no section for the node '/ins_gnss_fusion'" in err[0] and "fusion_node" in err[0]
    from ins_gnss_fusion.ros.runner import params_file_problem
    for key in ("ins_gnss_fusion", "/**", "/**/ins_gnss_fusion"):
        path.write_text(f"{key}:\n  ros__parameters:\n    output_rate: 20.0\n")
        assert params_file_problem(["x", "--ros-args", "--params-file", str(path)],
                                   "ins_gnss_fusion") == ""
    # the node renamed: its new name is the one the file must hold
    path.write_text("fusion_node:\n  ros__parameters:\n    output_rate: 20.0\n")
    assert params_file_problem(["x", "--ros-args", "-r", "__node:=fusion_node",
                                "--params-file", str(path)], "ins_gnss_fusion") == ""


def test_a_file_keyed_by_the_bare_name_is_refused_in_a_namespace_and_ours_applies(tmp_path):
    """rcl gives a section keyed ``ins_gnss_fusion:`` only to /ins_gnss_fusion: the node
    started in a namespace (a launch file's ``namespace``) ran on the defaults without a
    word. The node refuses to start so, naming the key to use; the files the package writes
    (``/**/ins_gnss_fusion:``) apply in any namespace, as the node reads them back."""
    path = tmp_path / "params.yaml"
    path.write_text("ins_gnss_fusion:\n  ros__parameters:\n    output_rate: 20.0\n")
    r = _run_node("--params-file", str(path), "-r", "__ns:=/robot")
    assert r.returncode == 1, (r.returncode, r.stderr)
    err = [line for line in (r.stderr + r.stdout).splitlines() if "[ins_gnss_fusion]" in line]
    assert len(err) == 1 and "/robot/ins_gnss_fusion" in err[0], r.stderr
    assert "'/**/ins_gnss_fusion:'" in err[0]
    # the package's own files: the node in /robot takes them
    from ins_gnss_fusion import config
    from ins_gnss_fusion.ros.runner import params_file_problem
    config.write_params_file(path, {"output_rate": 20.0})
    for ns in ([], ["-r", "__ns:=/robot"], ["-r", "ins_gnss_fusion:__ns:=/a/b"]):
        assert params_file_problem(["x", "--ros-args", "--params-file", str(path), *ns],
                                   "ins_gnss_fusion") == "", ns
    assert config.load_params_file(path) == {"output_rate": 20.0}


@pytest.mark.parametrize("key", ["ins_gnss_fusion", "/ins_gnss_fusion", "/**",
                                 "/**/ins_gnss_fusion", "/robot/ins_gnss_fusion",
                                 "/*/ins_gnss_fusion", "/robot/**", "other"])
def test_the_section_rule_is_rcls(key):
    """section_applies against what rcl itself applies, for nodes in three namespaces."""
    from ins_gnss_fusion.param_yaml import section_applies
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "p.yaml")
        with open(path, "w") as f:
            f.write(f"{key}:\n  ros__parameters:\n    probe: 7\n")
        for ns in ("/", "/robot", "/robot/front"):
            applied, fqn = _rcl_applies(["--ros-args", "--params-file", path], ns)
            assert section_applies(key, fqn) == applied, (key, fqn, applied)


def _rcl_applies(argv, namespace=None):
    """(whether rcl gave the node ``ins_gnss_fusion`` the file's ``probe``, its name) for
    the process arguments ``argv``, the node made in ``namespace`` (default: the root)."""
    import rclpy
    from rclpy.node import Node
    ctx = rclpy.Context()
    rclpy.init(args=argv, context=ctx)
    try:
        node = Node("ins_gnss_fusion", namespace=namespace, context=ctx,
                    automatically_declare_parameters_from_overrides=True)
        applied, fqn = node.has_parameter("probe"), node.get_fully_qualified_name()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return applied, fqn


@pytest.mark.parametrize("remaps, text", [
    ([], "ins_gnss_fusion:\n  ros__parameters:\n    probe: 1\n"),
    (["-r", "__ns:=/robot"], "ins_gnss_fusion:\n  ros__parameters:\n    probe: 1\n"),
    (["-r", "__ns:=/robot"], "robot:\n  ins_gnss_fusion:\n    ros__parameters:\n      probe: 1\n"),
    (["-r", "__ns:=/a", "-r", "__ns:=/robot"], "/robot/ins_gnss_fusion:\n  ros__parameters:\n"
     "    probe: 1\n"),
    (["-r", "ins_gnss_fusion:__ns:=/robot", "-r", "__ns:=/a"],
     "/robot/ins_gnss_fusion:\n  ros__parameters:\n    probe: 1\n"),
    (["-r", "__node:=fus", "-r", "fus:__ns:=/robot"], "/robot/fus:\n  ros__parameters:\n"
     "    probe: 1\n"),
    (["-r", "__node:=fus", "-r", "fus:__ns:=/robot"], "ins_gnss_fusion:\n  ros__parameters:\n"
     "    probe: 1\n"),
    ([], "/**:\n  outage_injector:\n    ros__parameters:\n      probe: 1\n"),
    (["-r", "__ns:=/robot"], "/robot/*:\n  ros__parameters:\n    probe: 1\n"),
])
def test_the_start_up_check_refuses_exactly_the_files_rcl_applies_nothing_of(remaps, text):
    """params_file_problem against rcl itself: the remaps of the node's name and namespace
    (the first rule that applies, the name before the namespace), nested namespaces."""
    from ins_gnss_fusion.ros.runner import params_file_problem
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "p.yaml")
        with open(path, "w") as f:
            f.write(text)
        argv = ["x", "--ros-args", *remaps, "--params-file", path]
        applied, fqn = _rcl_applies(argv)
        problem = params_file_problem(argv, "ins_gnss_fusion")
        assert (problem == "") == applied, (fqn, applied, problem)
        if problem:
            assert f"'{fqn}'" in problem


def test_a_repeated_warning_is_logged_once_a_period_per_key(monkeypatch):
    """The nodes' own throttle (rclpy's looks its caller up on every call, 1 ms): each key
    once per period, the keys apart."""
    from ins_gnss_fusion.ros import runner

    class Logger:
        def __init__(self):
            self.lines = []

        def warning(self, text):
            self.lines.append(text)
    now = [100.0]
    monkeypatch.setattr(runner.time, "monotonic", lambda: now[0])
    log = Logger()
    throttle = runner.LogThrottle(log, period=10.0)
    for k in range(300):                 # 37.5 s of an 8 Hz warning, and another key once
        now[0] = 100.0 + 0.125 * k
        throttle.warning("frame", f"frame {k}")
        if k == 5:
            throttle.warning("odom", "odom refused")
    assert log.lines == ["frame 0", "odom refused", "frame 80", "frame 160", "frame 240"]


@pytest.mark.parametrize("executor, sig", [("events", "SIGTERM"), ("single", "SIGINT")])
def test_the_node_process_stops_on_a_signal_under_either_executor(executor, sig, tmp_path):
    """The node as its own process (the default EventsExecutor, or the SingleThreadedExecutor
    by INS_GNSS_FUSION_EXECUTOR) comes up and exits 0 within seconds of SIGTERM or SIGINT,
    as a launch system stops it (the EventsExecutor's own spin() never returned)."""
    import signal
    env = dict(os.environ, INS_GNSS_FUSION_EXECUTOR=executor)
    log = tmp_path / "node.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "ins_gnss_fusion.ros.fusion_node",
                                 "--ros-args", "-p", "diagnostics_rate:=20.0"], cwd=REPO,
                                env=env, stdout=out, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 30.0
            while "diagnostics:" not in log.read_text() and time.monotonic() < deadline:
                time.sleep(0.1)
            assert "diagnostics:" in log.read_text(), log.read_text()     # spinning: timers
            proc.send_signal(getattr(signal, sig))
            assert proc.wait(timeout=10.0) == 0, log.read_text()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    # a value that is neither is refused before anything starts
    r = subprocess.run([sys.executable, "-m", "ins_gnss_fusion.ros.fusion_node"], cwd=REPO,
                       env=dict(env, INS_GNSS_FUSION_EXECUTOR="multi"), capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 1 and "INS_GNSS_FUSION_EXECUTOR='multi'" in r.stderr, r.stderr


FLUSH_SCRIPT = """
import os, signal, sys, threading
sys.path.insert(0, {here!r})
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from synthetic_drive import make_drive, messages
from test_fusion_node import _param_init
from ins_gnss_fusion.profiles.turin import turin_parameters
from ins_gnss_fusion.ros.fusion_node import NODE_NAME, FusionNode
from ins_gnss_fusion.ros.runner import run_node
d = make_drive(duration=12.0, rest=8.0, seed=3)
imu, gnss = messages(d)
values = dict(turin_parameters(), **_param_init(d), sort_window=5.0, output_rate=10.0)

class Probe(FusionNode):
    def destroy_node(self):
        before = self.counts.get("outputs published", 0)
        out = super().destroy_node()
        print("outputs", before, self.counts.get("outputs published", 0), flush=True)
        return out

def make():
    node = Probe(parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
    fixes = dict((k, (f, v)) for k, f, v in gnss)
    for k, m in enumerate(imu[:800]):          # 4 s: all of it held in the 5 s window
        if k in fixes:
            node._on_fix(fixes[k][0])
            node._on_vel(fixes[k][1])
        node._on_imu(serialize_message(m))
    threading.Timer(1.0, lambda: os.kill(os.getpid(), signal.{sig})).start()
    return node

sys.exit(run_node(make, NODE_NAME, ["probe"]))
"""


@pytest.mark.parametrize("executor, sig", [("events", "SIGINT"), ("single", "SIGTERM")])
def test_a_signal_flushes_the_sort_window_before_the_node_goes(executor, sig, tmp_path):
    """What the sort window holds at SIGINT or SIGTERM is processed and published while the
    context is still up (rclpy's own handlers shut it down first: nothing was)."""
    script = tmp_path / "flush.py"
    script.write_text(FLUSH_SCRIPT.format(here=os.path.join(REPO, "test"), sig=sig))
    r = subprocess.run([sys.executable, str(script)], cwd=REPO, capture_output=True, text=True,
                       timeout=120, env=dict(os.environ, INS_GNSS_FUSION_EXECUTOR=executor))
    assert r.returncode == 0, r.stderr
    before, after = map(int, r.stdout.split("outputs")[-1].split())
    assert before == 0 and after >= 30, (before, after, r.stderr[-2000:])


def test_help_prints_the_usage_and_starts_nothing():
    env = dict(os.environ)
    r = subprocess.run([sys.executable, "-m", "ins_gnss_fusion.ros.fusion_node", "--help"],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ins_gnss_fusion: ") and "--params-file" in r.stdout
    assert "[INFO]" not in r.stdout + r.stderr          # no node came up


def test_invalid_parameter_at_run_time_is_refused(ros, drive):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    h = Harness(dict(_param_init(drive), output_rate=20.0))
    try:
        cli = h.tester.create_client(SetParameters, f"{h.ns}/ins_gnss_fusion/set_parameters")
        assert h.spin_until(cli.service_is_ready, 10.0)

        def set_(name, value):
            req = SetParameters.Request()
            req.parameters = [Parameter(name, value=value).to_parameter_msg()]
            fut = cli.call_async(req)
            assert h.spin_until(fut.done, 10.0)
            return fut.result().results[0]

        r = set_("output_rate", -1.0)
        assert not r.successful and "output_rate" in r.reason and "positive" in r.reason
        r = set_("filter.gate_probability", 1.5)
        assert not r.successful and "gate_probability" in r.reason
        r = set_("initial_state.rpy", [0.0, 0.0])
        assert not r.successful and "expected 3 numbers" in r.reason
        assert h.node.get_parameter("output_rate").value == 20.0
        r = set_("output_rate", 10)                  # an integer is a valid rate
        assert r.successful
        assert h.node.params["output_rate"] == 10.0 and h.node.engine._output_rate == 10.0
        # ... and the parameter stays a double (its kind is kept)
        assert h.node.get_parameter("output_rate").type_ == Parameter.Type.DOUBLE
        # a parameter used only at start-up cannot be changed: said, not pretended
        r = set_("queue_time", 2.0)
        assert not r.successful and "queue_time" in r.reason and "start-up" in r.reason
        assert h.node.get_parameter("queue_time").value != 2.0
    finally:
        h.close()


def test_a_parameter_of_the_next_initialization_says_so_when_set(ros, short_drive):
    """imu.* set while the filter runs: accepted (it will hold at the next initialization)
    and said in the log, naming it."""
    from rclpy.parameter import Parameter
    from ins_gnss_fusion.ros import params as rosparams
    assert rosparams.at_reinitialization(["imu.gyro_arw", "output_rate", "imu.time_offset",
                                          "filter.gate_probability"]) == \
        ["filter.gate_probability", "imu.gyro_arw"]
    d, imu, gnss = short_drive
    h = Harness(dict(_param_init(d), output_rate=20.0))
    try:
        h.feed(imu[:200], [g for g in gnss if g[0] < 200])
        h.settle()
        assert h.node.engine.filter is not None          # started from the parameters
        said = []
        logger = h.node.get_logger()
        real = logger.warning
        logger.warning = lambda msg, **kw: said.append(msg) or real(msg, **kw)
        res = h.node.set_parameters([Parameter("imu.gyro_arw", value=[1e-4, 1e-4, 1e-4])])
        assert res[0].successful
        assert any(m.startswith("imu.gyro_arw: applied at the next (re-)initialization")
                   for m in said), said
    finally:
        h.close()


def test_gnss_arriving_100_ms_late_is_applied_at_its_own_stamps(ros, short_drive):
    """A receiver's latency: each GNSS epoch is published 20 IMU samples (100 ms) after
    its stamp, the velocity before or after its fix. Every position and every velocity is
    applied at its own stamp by the filter's rewind (one stacked update per stamp)."""
    d, imu, gnss = short_drive
    h = Harness(dict(_param_init(d), sort_window=0.0))
    try:
        late = [(k + 20, f, v) if i % 2 else (k + 20, None, v) for i, (k, f, v) in enumerate(gnss)]
        late += [(k + 20, f, None) for i, (k, f, v) in enumerate(gnss) if not i % 2]
        late = [x for x in late if x[0] < len(imu)]
        h.feed(imu, late)
        h.node.flush()
        _, kv = h.diagnostics()
    finally:
        h.close()
    n_fix = sum(1 for _, f, _ in late if f is not None)
    n_vel = sum(1 for _, _, v in late if v is not None)
    assert int(kv["gnss_pos applied"]) == n_fix and int(kv["gnss_vel applied"]) == n_vel, kv
    assert int(kv["gnss_pos late"]) > 0 and int(kv["gnss_pos rejected"]) == 0, kv


def test_one_executor_wake_takes_a_batch_of_waiting_messages(ros, short_drive):
    """The node's callbacks take the messages waiting in their queue (up to DRAIN_BATCH
    after the one handed over): a backlog of N messages costs about N / (DRAIN_BATCH + 1)
    executor wakes instead of N, and every message is processed once, in order."""
    from ins_gnss_fusion.ros.fusion_node import DRAIN_BATCH
    drive, imu, _ = short_drive
    n = 150          # within the default input queue (queue_time 1 s: 1000 messages)
    h = Harness(dict(_param_init(drive), output_rate=50.0))
    try:
        for m in imu[:n]:
            h.publish("imu", m)
        batches = []            # IMU messages taken per executor wake that took any
        deadline = time.monotonic() + 10.0
        while not h.consumed() and time.monotonic() < deadline:
            before = h.node.received["imu"]
            h.ex.spin_once(timeout_sec=0.01)
            if h.node.received["imu"] > before:
                batches.append(h.node.received["imu"] - before)
        assert h.consumed(), (h.node.received, h.sent)
        st = h.node.engine.filter.stats
        assert st.imu_accepted == n - 1 and not st.imu_rejected
        assert h.node.engine.filter.t == pytest.approx(_stamp(imu[n - 1]), abs=1e-9)
    finally:
        h.close()
    assert max(batches) == DRAIN_BATCH + 1, batches
    assert len(batches) <= -(-n // (DRAIN_BATCH + 1)) + 2, batches


def test_shrinking_the_sort_window_to_zero_processes_all_it_holds(ros, short_drive):
    """Setting ``sort_window`` to 0 at run time (as ``replay`` does at the end of the bag)
    processes everything held, the newest stamp included, so that the input that follows
    goes to the filter after it: no sample refused as going backwards, no fix lost."""
    from rclpy.parameter import Parameter
    d, imu, gnss = short_drive
    half = len(imu) // 2
    h = Harness(dict(_param_init(d), sort_window=5.0, output_rate=20.0))
    try:
        h.feed(imu[:half], [g for g in gnss if g[0] < half])
        assert h.node.engine.held > 100            # 5 s of the 3 s fed: all of it held
        res = h.node.set_parameters([Parameter("sort_window", value=0.0)])
        assert res[0].successful
        assert not h.node.engine.held
        h.feed(imu[half:], [(k - half, f, v) for k, f, v in gnss if k >= half])
        h.node.flush()
        h.settle()
        _, kv = h.diagnostics()
    finally:
        h.close()
    assert int(kv["imu rejected"]) == 0, kv
    assert int(kv["imu accepted"]) == len(imu) - 1
    assert int(kv["gnss_pos applied"]) == sum(1 for _, f, _ in gnss if f is not None)
    assert int(kv["sort buffer"]) == 0


def test_the_idle_flush_settles_the_last_gap_and_a_held_back_fix(ros, short_drive):
    """With the default ``sort_window`` 0 the sort window is always empty, yet a flush still
    has work: the last gap in the IMU stamps is counted only when a later step shows it was
    not a new rate, and a fix older than the IMU timeline is held until the next sample
    decides whether the source restarted. When the input goes quiet the node settles both
    (its idle flush) and reports them, instead of leaving them unsaid for ever."""
    from ins_gnss_fusion.fusion import MISSING_KEY
    d, imu, gnss = short_drive
    n = 400
    h = Harness(_param_init(d))
    try:
        h.feed(imu[:n] + [imu[n + 3]], [g for g in gnss if g[0] < n])  # 3 lost at the end
        stale = _with_stamp(gnss[1][1], _stamp(imu[n + 3]) - 10.0)
        h.publish("fix", stale)
        assert h.spin_until(h.consumed, 10.0), (h.node.received, h.sent)
        engine = h.node.engine
        assert engine.held == 0 and engine.unsettled
        assert h.spin_until(lambda: not engine.unsettled, 5.0), h.node.counts
        _, kv = h.diagnostics()
    finally:
        h.close()
    assert int(kv[MISSING_KEY]) == 3, kv
    assert int(kv["gnss_pos rejected: older than the kept IMU history"]) == 1, kv


def test_a_static_transform_sets_the_mount_through_the_parameter(ros):
    """What the node does with a /tf_static message (the subscription itself needs tf2_msgs,
    not on the pip wheels): base_link -> the IMU's frame becomes imu.mount_rpy, through the
    node's own parameter (so later parameter changes keep it); a mount the parameters state
    is not overridden."""
    from scipy.spatial.transform import Rotation
    from ins_gnss_fusion.core.attitude import mount_matrix
    rpy = [0.01, -0.1, 0.2]
    R = Rotation.from_euler("xyz", rpy).as_matrix()       # REP-103: Rz Ry Rx
    h = Harness({})
    try:
        node = h.node
        node._imu_frame = "imu_link"
        node._static_tf = {("base_link", "imu_link"): R}
        node._mount_from_tf()
        assert np.allclose(node.get_parameter("imu.mount_rpy").value, rpy)
        assert np.allclose(node.engine.params.mount, mount_matrix(rpy, "flu"))
        assert node.counts["mount from /tf_static"] == 1
        from rclpy.parameter import Parameter
        node.set_parameters([Parameter("output_rate", value=20.0)])    # kept by a change
        assert np.allclose(node.engine.params["imu.mount_rpy"], rpy)
    finally:
        h.close()
    h = Harness({"imu.mount_rpy": [0.0, 0.0, 0.5]})
    try:
        h.node._imu_frame = "imu_link"
        h.node._static_tf = {("base_link", "imu_link"): R}
        h.node._mount_from_tf()
        assert list(h.node.get_parameter("imu.mount_rpy").value) == [0.0, 0.0, 0.5]
        assert "mount from /tf_static" not in h.node.counts
    finally:
        h.close()
