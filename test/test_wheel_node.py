"""The fusion node's wheel odometry input (``wheel/odometry``, nav_msgs/Odometry) over a real
rclpy graph.

The synthetic drive's IMU and GNSS drivers beside a simulated 50 Hz odometer
(``data/wheel_sim.py``: 1 % scale error, 2 cm/s noise, 1 cm/s quantization, at the rear
axle) published as nav_msgs/Odometry, with a GNSS outage of OUTAGE s in the middle: the
node's horizontal error at the outage's end is several times smaller with the wheel speed
than without, its scale factor estimate is near the simulated one, the wheel diagnostics
count what was sent, and one bad message of each kind (NaN speed, a repeated stamp, a stamp
going back, another child frame) is refused and counted. No publisher on the input: the
diagnostics WARN naming its resolved topic.
"""
import math

import numpy as np
import pytest

from ins_gnss_fusion.core import earth
from ins_gnss_fusion.data.wheel_sim import CAR_WHEEL, simulate_wheel
from synthetic_drive import LLH0, make_drive, messages
from test_fusion_node import EventsHarness as Harness, _param_init

#: the GNSS outage: from this many s after the first IMU stamp, for OUTAGE s
OUTAGE_START, OUTAGE = 40.0, 20.0
WHEEL = {"wheel.enabled": True, "wheel.lever": list(CAR_WHEEL.lever_m),
         "wheel.speed_std": 0.03}
FRAME_REASON = "child_frame_id 'base_footprint' is not base_frame 'base_link'"


def wheel_msg(t, speed, yaw_rate_frd, child="base_link"):
    """A wheel odometer's nav_msgs/Odometry: its speed, the yaw rate in FLU, no covariance."""
    from nav_msgs.msg import Odometry
    from ins_gnss_fusion.ros.conversions import sec_to_stamp
    m = Odometry()
    m.header.stamp = sec_to_stamp(t)
    m.header.frame_id = "odom"
    m.child_frame_id = child
    m.twist.twist.linear.x = float(speed)
    m.twist.twist.angular.z = -float(yaw_rate_frd)
    return m


@pytest.fixture(scope="module")
def drive():
    return make_drive(duration=70.0, rest=6.0, seed=29)


def _run(drive, wheel):
    """The drive through a node, with the odometer (``wheel``) or without; the outputs."""
    imu, gnss = messages(drive)
    t0 = drive.t[0]
    gnss = [g for g in gnss if not (OUTAGE_START <= drive.t[g[0]] - t0
                                    < OUTAGE_START + OUTAGE)]
    overrides = dict(_param_init(drive), sort_window=0.1, output_rate=10.0,
                     diagnostics_rate=0.01,
                     datum=[math.degrees(LLH0[0]), math.degrees(LLH0[1]), float(LLH0[2])])
    if wheel is not None:
        overrides.update(WHEEL)
    h = Harness(overrides)
    try:
        sent = 0
        if wheel is not None:
            from nav_msgs.msg import Odometry
            from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
            q = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                           reliability=ReliabilityPolicy.RELIABLE)
            pub = h.tester.create_publisher(Odometry, "wheel/odometry", q)
            assert h.spin_until(lambda: pub.get_subscription_count() >= 1, 10.0)
            msgs = [wheel_msg(t, v, r) for t, v, r in zip(wheel.t, wheel.speed,
                                                          wheel.yaw_rate)]
            bad = _bad_messages(wheel, drive)
        else:
            assert "wheel" not in h.node._inputs
            msgs, bad = [], {}
        by_k = {}
        for k, f, v in gnss:
            by_k.setdefault(k, []).append((f, v))
        j, batch = 0, 100
        for start in range(0, len(imu), batch):
            stop = min(start + batch, len(imu))
            for k in range(start, stop):
                while j < len(msgs) and msgs[j].header.stamp.sec + \
                        msgs[j].header.stamp.nanosec * 1e-9 <= drive.t[k]:
                    pub.publish(msgs[j])
                    sent += 1
                    for m in bad.pop(j, ()):
                        pub.publish(m)
                        sent += 1
                    j += 1
                for f, v in by_k.get(k, ()):
                    h.publish("fix", f)
                    h.publish("vel", v)
                h.publish("imu", imu[k])
            assert h.spin_until(lambda: h.consumed() and h.node.received.get("wheel", 0)
                                == sent, 10.0), (h.node.received, h.sent, sent)
        h.node.flush()
        h.settle()
        st, kv = h.diagnostics()
        scale = h.node.engine.filter.estimator.wheel_scale
        return dict(odom=list(h.out["odom"]), diag=(st, kv), sent=sent, scale=scale,
                    counts=dict(h.node.counts))
    finally:
        h.close()


def _bad_messages(wheel, drive):
    """Message index -> the bad messages published right after it (GNSS on, moving)."""
    i = int(np.searchsorted(wheel.t, drive.t[0] + 25.0))
    t, v, r = wheel.t[i], wheel.speed[i], wheel.yaw_rate[i]
    return {i: [wheel_msg(t, v, r)],                                  # a duplicate stamp
            i + 5: [wheel_msg(wheel.t[i + 2], v, r)],                 # back in time
            i + 10: [wheel_msg(wheel.t[i + 10] + 0.005, math.nan, r)],  # NaN speed
            i + 15: [wheel_msg(wheel.t[i + 15] + 0.005, v, r, child="base_footprint")]}


def _horizontal_error(run, drive, t):
    """The horizontal error (m, ENU) of the node's output at the IMU stamp nearest ``t``."""
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                       for m in run["odom"]])
    i = int(np.argmin(np.abs(stamps - t)))
    assert abs(stamps[i] - t) < 0.11
    k = int(np.argmin(np.abs(drive.t - stamps[i])))
    truth = earth.llh_to_enu(drive.truth.llh[k], LLH0)
    p = run["odom"][i].pose.pose.position
    return np.array([p.x - truth[0], p.y - truth[1]])


@pytest.fixture(scope="module")
def runs(ros, drive):
    wheel = simulate_wheel(drive.truth, CAR_WHEEL, seed=3)
    return {"with": _run(drive, wheel), "without": _run(drive, None), "wheel": wheel}


@pytest.mark.graph
def test_the_wheel_speed_cuts_the_outage_drift_and_finds_the_scale(runs, drive):
    t_start = drive.t[0] + OUTAGE_START - 0.1            # the last output with GNSS
    t_end = t_start + OUTAGE                             # the last one before it is back
    k0, k1 = (int(np.searchsorted(drive.t, t)) for t in (t_start, t_end))
    ve, vn = drive.truth.vel_n[k1, 1], drive.truth.vel_n[k1, 0]
    along = np.array([ve, vn]) / math.hypot(ve, vn)    # the direction of travel at the end
    err, drift, drift_along = {}, {}, {}
    for k in ("with", "without"):
        e0, e1 = (_horizontal_error(runs[k], drive, t) for t in (t_start, t_end))
        err[k], drift[k] = float(np.hypot(*e1)), float(np.hypot(*(e1 - e0)))
        drift_along[k] = abs(float(along @ (e1 - e0)))
    d = np.diff(earth.llh_to_enu(drive.truth.llh[k0:k1 + 1], LLH0)[:, :2], axis=0)
    dist = float(np.hypot(d[:, 0], d[:, 1]).sum())
    scale = runs["with"]["scale"]
    print(f"\n{OUTAGE:.0f} s outage, {dist:.0f} m driven; without / with the wheel speed: "
          f"horizontal error at its end {err['without']:.3f} / {err['with']:.3f} m; drift "
          f"in it {drift['without']:.3f} / {drift['with']:.3f} m (ratio "
          f"{drift['without'] / drift['with']:.1f}, {100 * drift['with'] / dist:.3f} % of "
          f"the distance), along the track {drift_along['without']:.3f} / "
          f"{drift_along['with']:.3f} m (ratio "
          f"{drift_along['without'] / drift_along['with']:.1f}); scale {scale:.5f} "
          f"(simulated {CAR_WHEEL.scale_error}, prior 0)")
    assert err["without"] > 3.0 * err["with"], err
    assert drift["without"] > 2.0 * drift["with"], drift
    assert drift_along["without"] > 5.0 * drift_along["with"], drift_along
    assert abs(scale - CAR_WHEEL.scale_error) < 1e-3


@pytest.mark.graph
def test_the_wheel_diagnostics_count_what_was_sent_and_each_refusal(runs):
    from diagnostic_msgs.msg import DiagnosticStatus
    r = runs["with"]
    st, kv = r["diag"]
    # every odometer sample up to the last IMU stamp, and the four bad ones
    assert int(kv["wheel received"]) == r["sent"] >= len(runs["wheel"].t) - 1 + 4
    for reason in ("duplicate stamp", "stamp went backwards", "non-finite speed",
                   FRAME_REASON):
        assert kv[f"wheel_speed rejected: {reason}"] == "1", reason
    rejected = int(kv["wheel_speed rejected"])
    applied = int(kv["wheel_speed applied"])
    print(f"\nwheel: {kv['wheel received']} received, {applied} applied, {rejected} "
          f"rejected, last NIS {kv['wheel_speed last nis']}, window updates "
          f"{kv['wheel_speed window updates']}, innovation / sigma "
          f"{kv['wheel_speed window innovation / sigma']}, refused share "
          f"{kv['wheel_speed window refused share']}; "
          + ", ".join(f"{k[len('wheel_speed rejected: '):]} {v}" for k, v in kv.items()
                      if k.startswith("wheel_speed rejected: ")))
    assert applied + rejected == r["sent"]
    assert rejected - 4 <= 0.01 * r["sent"]         # the gate refuses few of the good ones
    assert math.isfinite(float(kv["wheel_speed last nis"]))
    assert int(kv["wheel_speed window updates"]) > 0.9 * 50 * 20
    assert 0.5 < float(kv["wheel_speed window innovation / sigma"]) < 2.0
    assert kv["wheel restarts"] == "0" and kv["inputs without a publisher"] == ""
    assert st.level != DiagnosticStatus.ERROR
    # without the input: no wheel keys, nothing applied
    _, kv0 = runs["without"]["diag"]
    assert "wheel received" not in kv0 and kv0["wheel_speed applied"] == "0"


@pytest.mark.graph
def test_no_wheel_publisher_is_a_warn_naming_the_topic(ros, drive, monkeypatch):
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.parameter import Parameter
    from ins_gnss_fusion.ros import fusion_node
    monkeypatch.setattr(fusion_node, "SILENT_AFTER", 0.5)
    imu, gnss = messages(drive)
    h = Harness(dict(_param_init(drive), output_rate=10.0, diagnostics_rate=0.01))
    try:
        # not enabled: no input; enabled at run time, it is made then
        assert "wheel" not in h.node._inputs
        assert h.node.set_parameters([Parameter("wheel.enabled", value=True)])[0].successful
        assert h.node._inputs["wheel"].topic_name == f"{h.ns}/wheel/odometry"
        h.feed(imu[:600], [g for g in gnss if g[0] < 600])
        h.settle()
        h.spin_until(lambda: False, 0.6)
        st, kv = h.diagnostics()
        assert kv["inputs without a publisher"] == f"{h.ns}/wheel/odometry"
        assert kv["wheel received"] == "0"
        assert st.level == DiagnosticStatus.WARN
        assert st.message.startswith(f"no publisher on {h.ns}/wheel/odometry")
        # disabled again: not a silent input any more
        assert h.node.set_parameters([Parameter("wheel.enabled", value=False)])[0].successful
        assert h.diagnostics()[1]["inputs without a publisher"] == ""
    finally:
        h.close()
