"""The outage injector over a real rclpy graph: GNSS withheld exactly on the schedule by
stamp (boundaries to the nanosecond), bytes passed through unchanged, the transient-local
``gnss/outage`` state, the manual gate, the time references, the schedule file, and the
parameter checks (start-up and run time). Spin-until-condition with deadlines, no sleeps."""
import itertools
import os
import subprocess
import sys

import pytest
import yaml

from graph_helpers import NodeGraph
from ins_gnss_fusion.app import param_files
from ins_gnss_fusion.data.outages import load_outages
from tolerance import text_close

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
T0 = 388800.0
_ns = itertools.count()


class Harness(NodeGraph):
    """An OutageInjector and a tester node in one executor, under a namespace of their
    own."""

    def __init__(self, overrides, twist=False):
        from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
        from rclpy.parameter import Parameter
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Imu, NavSatFix
        from std_msgs.msg import Bool

        from ins_gnss_fusion.ros.outage_injector import OutageInjector

        self.ns = f"/oi{os.getpid()}_{next(_ns)}"
        super().__init__(OutageInjector(namespace=self.ns, parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()]))
        q = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE)
        self.state_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                                    reliability=ReliabilityPolicy.RELIABLE,
                                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.vel_type = TwistStamped if twist else TwistWithCovarianceStamped
        tn = self.tester
        self.pub = {"fix": tn.create_publisher(NavSatFix, "gnss/fix_raw", q),
                    "vel": tn.create_publisher(self.vel_type, "gnss/vel_raw", q),
                    "imu": tn.create_publisher(Imu, "imu/data", q),
                    "cmd": tn.create_publisher(Bool, "gnss/outage_cmd", q)}
        self.got = {"fix": [], "vel": [], "state": [], "fix_raw": [], "vel_raw": []}
        self.subs = [
            tn.create_subscription(NavSatFix, "gnss/fix_raw", self.got["fix_raw"].append, q,
                                   raw=True),
            tn.create_subscription(self.vel_type, "gnss/vel_raw", self.got["vel_raw"].append, q,
                                   raw=True),
            tn.create_subscription(NavSatFix, "gnss/fix", self.got["fix"].append, q, raw=True),
            tn.create_subscription(self.vel_type, "gnss/vel", self.got["vel"].append, q,
                                   raw=True),
            tn.create_subscription(Bool, "gnss/outage", lambda m: self.got["state"].append(m.data),
                                   self.state_qos)]
        # the injector reads imu/data only for a first_imu schedule
        needed = [p for k, p in self.pub.items()
                  if k != "imu" or self.node.schedule.time_reference == "first_imu"]
        assert self.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in needed)
                               and all(s.get_publisher_count() >= 1 for s in self.subs))
        assert self.spin_until(lambda: self.got["state"] == [False])   # once at start

    def seen(self):
        c = self.node.counts
        return c["fix passed"] + c["fix dropped"], c["vel passed"] + c["vel dropped"]

    def send_gnss(self, stamps):
        """Publish a fix and a velocity at each stamp; wait until the injector took them."""
        from geometry_msgs.msg import TwistStamped
        from sensor_msgs.msg import NavSatFix

        from ins_gnss_fusion.ros import conversions as cv
        n_fix, n_vel = self.seen()
        sent = []
        for i, t in enumerate(stamps):
            f = NavSatFix()
            cv.sec_to_stamp(t, f.header.stamp)
            f.header.frame_id = "gnss"
            f.latitude, f.longitude, f.altitude = 45.0 + i * 1e-6, 7.6, 250.0 + i
            v = self.vel_type()
            cv.sec_to_stamp(t, v.header.stamp)
            (v.twist.linear if self.vel_type is TwistStamped else v.twist.twist.linear).x = float(i)
            self.pub["fix"].publish(f)
            self.pub["vel"].publish(v)
            sent.append((f, v))
        n = len(stamps)
        m = len(self.got["fix_raw"])
        assert self.spin_until(lambda: self.seen() == (n_fix + n, n_vel + n)
                               and len(self.got["fix_raw"]) == len(self.got["vel_raw"]) == m + n)
        return sent

    def send_imu(self, t):
        from sensor_msgs.msg import Imu

        from ins_gnss_fusion.ros import conversions as cv
        m = Imu()
        cv.sec_to_stamp(t, m.header.stamp)
        n = self.node.counts["imu"]
        self.pub["imu"].publish(m)
        assert self.spin_until(lambda: self.node.counts["imu"] == n + 1)

    def settle(self):
        c = self.node.counts
        assert self.spin_until(lambda: len(self.got["fix"]) == c["fix passed"]
                               and len(self.got["vel"]) == c["vel passed"])


def _stamps_of(raw_list, msg_type):
    from rclpy.serialization import deserialize_message
    out = []
    for b in raw_list:
        st = deserialize_message(b, msg_type).header.stamp
        out.append((st.sec, st.nanosec))
    return out


def _sn(t):
    from ins_gnss_fusion.ros import conversions as cv
    return cv.sec_to_sec_nsec(t)


@pytest.mark.parametrize("twist", [False, True])
def test_gating_exactly_on_the_schedule_by_stamp(ros, twist):
    from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import NavSatFix
    start, dur = T0 + 2.0, 1.0
    h = Harness({"outage_starts": [start], "outage_durations": [dur],
                 "time_reference": "absolute",
                 "gnss_vel_type": "twist" if twist else "twist_with_covariance"}, twist=twist)
    try:
        stamps = [T0 + 0.2 * k for k in range(25)]
        stamps += [start - 1e-9, start, start + dur - 1e-9, start + dur]   # the boundaries
        stamps.sort()
        sent = h.send_gnss(stamps)
        h.settle()
        expected = [_sn(t) for t in stamps if not (start <= t < start + dur)]
        vel_type = TwistStamped if twist else TwistWithCovarianceStamped
        assert _stamps_of(h.got["fix"], NavSatFix) == expected
        assert _stamps_of(h.got["vel"], vel_type) == expected
        assert (start - 1e-9) in stamps and _sn(start) not in expected
        assert _sn(start - 1e-9) in expected and _sn(start + dur) in expected
        assert h.node.counts["fix dropped"] == len(stamps) - len(expected) == 7
        # passed through byte for byte: what went in on *_raw comes out (CDR padding and all)
        inside = [start <= t < start + dur for t in stamps]
        assert h.got["fix"] == [b for b, x in zip(h.got["fix_raw"], inside) if not x]
        assert h.got["vel"] == [b for b, x in zip(h.got["vel_raw"], inside) if not x]
        kept = [(f, v) for (f, v), x in zip(sent, inside) if not x]
        assert [deserialize_message(b, NavSatFix) for b in h.got["fix"]] == [f for f, _ in kept]
        assert [deserialize_message(b, vel_type) for b in h.got["vel"]] == [v for _, v in kept]
        # the state followed the stamps: off, on at the start, off at the end
        assert h.got["state"] == [False, True, False]
    finally:
        h.close()


def test_first_imu_reference_and_source_restart(ros):
    h = Harness({"outage_starts": [1.0], "outage_durations": [0.5]})
    try:
        h.send_imu(T0 + 10.0)                 # the first IMU stamp: the schedule's zero
        assert h.node._t_ref == T0 + 10.0
        h.send_imu(T0 + 9.5)                  # a small step back: not a restart
        assert h.node._t_ref == T0 + 10.0
        stamps = [T0 + 10.0 + 0.1 * k for k in range(20)]
        h.send_gnss(stamps)
        h.settle()
        expected = [_sn(t) for t in stamps if not (T0 + 11.0 <= t < T0 + 11.5)]
        from sensor_msgs.msg import NavSatFix
        assert _stamps_of(h.got["fix"], NavSatFix) == expected
        # one stray old stamp (a zero stamp, say) while the old timeline goes on: no restart
        h.send_imu(0.0)
        assert h.node._t_ref == T0 + 10.0
        h.send_imu(T0 + 10.5)
        assert h.node._t_ref == T0 + 10.0 and h.node.counts["imu stray stamps"] == 1
        # the source restarts (a bag loop): confirmed by five stamps going on from the new
        # first one, which is the reference
        for k in range(5):
            assert h.node._t_ref == T0 + 10.0
            h.send_imu(T0 + 5.0 + 0.005 * k)
        assert h.node._t_ref == T0 + 5.0
        n = len(h.got["fix"])
        h.send_gnss([T0 + 6.2, T0 + 6.6])     # inside [6.0, 6.5) of the new reference
        h.settle()
        assert _stamps_of(h.got["fix"][n:], NavSatFix) == [_sn(T0 + 6.6)]
    finally:
        h.close()


def test_first_gnss_stamp_is_the_reference_without_imu(ros):
    from sensor_msgs.msg import NavSatFix
    h = Harness({"outage_starts": [0.5], "outage_durations": [0.5]})
    try:
        stamps = [T0 + 0.25 * k for k in range(8)]
        h.send_gnss(stamps)
        h.settle()
        assert h.node._t_ref == T0
        assert _stamps_of(h.got["fix"], NavSatFix) == [_sn(t) for t in stamps
                                                       if not (T0 + 0.5 <= t < T0 + 1.0)]
    finally:
        h.close()


def test_outage_state_is_transient_local(ros):
    from std_msgs.msg import Bool
    h = Harness({"outage_starts": [T0 + 1.0], "outage_durations": [5.0],
                 "time_reference": "absolute"})
    try:
        h.send_gnss([T0 + 0.5, T0 + 1.5])
        assert h.spin_until(lambda: h.got["state"] == [False, True])
        late = []
        sub = h.tester.create_subscription(Bool, "gnss/outage", lambda m: late.append(m.data),
                                           h.state_qos)
        assert h.spin_until(lambda: late == [True]), late     # the last state, once
        h.tester.destroy_subscription(sub)
    finally:
        h.close()


def test_manual_gate(ros):
    from sensor_msgs.msg import NavSatFix
    from std_msgs.msg import Bool
    h = Harness({})                           # no schedule: everything passes
    try:
        h.send_gnss([T0 + 0.0, T0 + 0.2])
        h.pub["cmd"].publish(Bool(data=True))
        assert h.spin_until(lambda: h.node.outage)
        h.send_gnss([T0 + 0.4, T0 + 0.6])     # withheld
        h.pub["cmd"].publish(Bool(data=False))
        assert h.spin_until(lambda: not h.node.outage)
        h.send_gnss([T0 + 0.8])
        h.settle()
        assert _stamps_of(h.got["fix"], NavSatFix) == [_sn(T0), _sn(T0 + 0.2), _sn(T0 + 0.8)]
        assert h.node.counts["fix dropped"] == 2 and h.node.counts["vel dropped"] == 2
        assert h.spin_until(lambda: h.got["state"] == [False, True, False])
    finally:
        h.close()


def test_outage_file_gives_the_paper_schedule(ros):
    path = os.path.join(REPO, "config", "outages_paper.yaml")
    h = Harness({"outage_file": path})
    try:
        ref = load_outages(path)
        assert list(h.node.schedule.starts) == list(ref.starts)
        assert list(h.node.schedule.durations) == [60.0] * 7
        assert h.node.schedule.time_reference == "first_imu"
    finally:
        h.close()


def test_invalid_schedule_at_run_time_is_refused(ros):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    h = Harness({"outage_starts": [10.0], "outage_durations": [5.0]})
    try:
        cli = h.tester.create_client(SetParameters, f"{h.ns}/outage_injector/set_parameters")
        assert h.spin_until(cli.service_is_ready)

        def set_(*pairs):
            req = SetParameters.Request()
            req.parameters = [Parameter(n, value=v).to_parameter_msg() for n, v in pairs]
            fut = cli.call_async(req)
            assert h.spin_until(fut.done)
            return fut.result().results

        r = set_(("outage_durations", [5.0, 5.0]))[0]
        assert not r.successful and "pair up" in r.reason
        r = set_(("time_reference", "gps"))[0]
        assert not r.successful and "time_reference" in r.reason
        r = set_(("outage_starts", [10.0, 12.0]))[0]
        assert not r.successful
        assert list(h.node.schedule.starts) == [10.0]
        r = set_(("outage_starts", [20.0]))[0]
        assert r.successful and list(h.node.schedule.starts) == [20.0]
    finally:
        h.close()


@pytest.mark.graph
@pytest.mark.parametrize("args, words", [
    (["-p", "outage_starts:=[0.0, 10.0]", "-p", "outage_durations:=[20.0, 5.0]"],
     ["outages overlap"]),
    (["-p", "outage_file:=/nonexistent/outages.yaml"], ["outage file not found"]),
])
def test_invalid_schedule_at_start_up_exits_with_one_clear_line(args, words):
    env = dict(os.environ)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["ROS_DOMAIN_ID"]
    r = subprocess.run([sys.executable, "-m", "ins_gnss_fusion.ros.outage_injector",
                        "--ros-args", *args], cwd=REPO, env=env, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 1, r.stderr
    # the node's own lines (Fast DDS may add a shared-memory port notice of its own)
    lines = [line for line in (r.stderr + r.stdout).splitlines() if "[outage_injector]" in line]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert all(w in lines[0] for w in words), lines[0]


def test_injector_yaml_is_the_generated_one():
    path = param_files.CONFIG_DIR / "outage_injector.yaml"
    assert text_close(path.read_text(encoding="utf-8"), param_files.injector_yaml()), (
        "config/outage_injector.yaml is stale: python -m ins_gnss_fusion.app.param_files --yaml "
        "outage_injector > config/outage_injector.yaml")
    from ins_gnss_fusion.data.outages import INJECTOR_PARAMETERS as PARAMETERS
    from ins_gnss_fusion.data.outages import validate_injector as validate
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))["/**/outage_injector"][
        "ros__parameters"]
    assert set(doc) == {p.name for p in PARAMETERS}
    sched = validate(doc)["schedule"]
    paper = load_outages(os.path.join(REPO, "config", "outages_paper.yaml"))
    assert list(sched.starts) == list(paper.starts)
    assert list(sched.durations) == list(paper.durations)


def test_an_injector_restarted_mid_drive_keeps_an_absolute_schedule(ros):
    """The injector killed and started again (fault matrix): with time_reference absolute
    the schedule is in the messages' own time, so the new one gates exactly as the old one
    would have; nothing it is given is lost (every message passed or dropped by schedule).
    (A first_imu schedule counts from the first IMU stamp each instance sees.)"""
    from sensor_msgs.msg import NavSatFix
    params = {"outage_starts": [T0 + 1.0], "outage_durations": [0.5],
              "time_reference": "absolute"}
    stamps = [T0 + 0.1 * k for k in range(20)]
    got = []
    for part in (stamps[:12], stamps[12:]):            # killed after the stamp T0 + 1.1
        h = Harness(params)
        try:
            h.send_gnss(part)
            h.settle()
            c = h.node.counts
            assert c["fix passed"] + c["fix dropped"] == len(part)
            got += _stamps_of(h.got["fix"], NavSatFix)
        finally:
            h.close()
    assert got == [_sn(t) for t in stamps if not (T0 + 1.0 <= t < T0 + 1.5)]
