"""The heading from the motion (``core.alignment``) and the initializer's choice between it
and the GNSS course (``init.heading_source``): the fit closed-form; a drive whose IMU is
turned by any yaw, with no mount given, initialized within a few degrees of the IMU's own
heading (the course alone is off by the turn); a start without accelerations waits for
them, then takes the course and says it is unchecked; and the walk of ``bags/walk_0827``
with its IMU turned by 0, 90, 180, 270 deg tracks its fixes the same through the product's
own offline run."""
import copy
import math
from pathlib import Path

import numpy as np
import pytest

from ins_gnss_fusion import config
from ins_gnss_fusion.core import alignment
from ins_gnss_fusion.core.attitude import dcm_from_euler, wrap_angle
from ins_gnss_fusion.core.initialization import ALIGN_WAIT, auto_initializer
from ins_gnss_fusion.core.measurements import GnssPosition, GnssVelocity
from ins_gnss_fusion.profiles.turin import turin_parameters
from synthetic_drive import POS_STD, VEL_STD, make_drive

REPO = Path(__file__).resolve().parent.parent


def _rot2(psi):
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def _fed(pairs_u, pairs_w, c_b0_b=np.eye(3)):
    """A MotionHeading fed with velocity changes ``w`` and specific-force integrals ``u``
    (one IMU sample of 1 s per pair, the rotation ``c_b0_b`` held)."""
    mh = alignment.MotionHeading()
    v = np.zeros(3)
    mh.push_imu(0.0, c_b0_b, np.zeros(3))
    mh.push_velocity(0.0, v)
    for k, (u, w) in enumerate(zip(pairs_u, pairs_w)):
        t = 0.5 * (k + 1)
        mh.push_imu(t, c_b0_b, 2.0 * (c_b0_b @ np.array([u[0], u[1], 0.0])))  # f dt = u
        v = v + np.array([w[0], w[1], 0.0])
        mh.push_velocity(t, v)
    return mh


def test_the_fit_is_the_rotation_between_the_increments():
    rng = np.random.default_rng(1)
    u = rng.normal(0.0, 0.5, (40, 2))
    psi = math.radians(123.0)
    fit = _fed(u, u @ _rot2(psi).T).fit(np.eye(3))
    assert fit.psi == pytest.approx(psi, abs=1e-12) and fit.std < 1e-12 and fit.pairs == 40
    # with noise: the sigma is the residual over the excitation, and it covers the error
    errs, stds = [], []
    for seed in range(200):
        rng = np.random.default_rng(seed)
        u = rng.normal(0.0, 0.5, (30, 2))
        w = u @ _rot2(psi).T + rng.normal(0.0, 0.05, (30, 2))
        fit = _fed(u, w).fit(np.eye(3))
        errs.append(wrap_angle(fit.psi - psi))
        stds.append(fit.std)
        assert fit.excitation == pytest.approx(math.sqrt(np.sum(u * u)), rel=1e-9)
    assert np.std(errs) == pytest.approx(np.mean(stds), rel=0.2)
    assert np.mean(stds) == pytest.approx(0.05 / math.sqrt(30 * 2 * 0.25), rel=0.2)


def test_the_fit_takes_the_level_frame_and_drops_long_gaps():
    # the first sample's body is turned 90 deg about down (and tilted) against the level
    # frame: the increments are rotated into that frame before the fit
    c_b0_l = dcm_from_euler(np.array([0.05, -0.02, math.radians(90.0)]))
    rng = np.random.default_rng(2)
    u_l = rng.normal(0.0, 0.5, (20, 2))
    u_b0 = [c_b0_l.T @ np.array([u[0], u[1], 0.0]) for u in u_l]
    w = u_l @ _rot2(0.3).T
    mh = alignment.MotionHeading()
    mh.push_imu(0.0, np.eye(3), np.zeros(3))
    mh.push_velocity(0.0, np.zeros(3))
    v = np.zeros(3)
    for k, (u, wk) in enumerate(zip(u_b0, w)):
        t = 0.5 * (k + 1)
        mh.push_imu(t, np.eye(3), 2.0 * u)
        v = v + np.array([wk[0], wk[1], 0.0])
        mh.push_velocity(t, v)
    assert mh.fit(c_b0_l).psi == pytest.approx(0.3, abs=1e-12)
    assert abs(mh.fit(np.eye(3)).psi - 0.3) > 0.5           # unrotated, it is not
    # a velocity 5 s after the last one starts a new chain: no pair across the gap
    mh.push_imu(15.5, np.eye(3), np.zeros(3))
    mh.push_velocity(15.5, v + 100.0)
    assert mh.fit(c_b0_l).pairs == 20


def _init_on(d, deg, source, lever=np.zeros(3)):
    """Auto-initialize on drive ``d`` with its IMU turned ``deg`` about z, no mount given."""
    params = config.validate({**turin_parameters(), "gnss.lever_arm": lever.tolist(),
                              "init.heading_source": source})
    rot = dcm_from_euler(np.array([0.0, 0.0, math.radians(deg)]))     # C_body^imu
    init = auto_initializer(params.init, params.imu, lever, keep=3.0)
    cov_p, cov_v = np.diag(np.square(POS_STD)), np.diag(np.square(VEL_STD))
    gnss = {int(k): j for j, k in enumerate(d.gnss_idx)}
    for k in range(d.t.size):
        t = float(d.t[k])
        if k in gnss:
            init.push(GnssPosition(t, d.gnss_llh[gnss[k]], cov_p, lever))
            init.push(GnssVelocity(t, d.gnss_vel[gnss[k]], cov_v, lever))
        init.push_imu(t, tuple(rot @ d.gyro[k]), tuple(rot @ d.accel[k]))
        if init.result() is not None:
            t0, nav, P0 = init.result()
            truth = d.truth.euler[np.searchsorted(d.t, t0), 2] + math.radians(deg)
            return init, t0, wrap_angle(nav.euler[2] - truth), P0
    return init, None, None, None


@pytest.fixture(scope="module")
def drive():
    return make_drive(duration=50.0, rest=10.0, seed=4)


@pytest.mark.parametrize("deg", [0.0, 90.0, 180.0, 270.0, 37.0])
def test_any_mount_yaw_is_initialized_from_the_motion(drive, deg):
    init, t0, err, P0 = _init_on(drive, deg, "auto")
    assert t0 is not None and t0 - drive.move_t < 10.0, init.status
    assert abs(math.degrees(err)) < 2.0
    # the sigma it states covers the error (P0's yaw block is the quaternion half-angle's)
    assert abs(err) < 3.0 * 2.0 * math.sqrt(P0[2, 2])
    assert init.heading_from == ("course" if deg == 0.0 else "motion"), init.status
    assert "heading from the" in init.status


@pytest.mark.parametrize("deg", [90.0, 180.0])
def test_the_course_alone_is_off_by_the_mount(drive, deg):
    _, _, err, _ = _init_on(drive, deg, "course")
    assert abs(abs(math.degrees(err)) - deg) < 5.0


def test_the_motion_source_needs_no_speed(drive):
    init, t0, err, _ = _init_on(drive, 90.0, "motion")
    assert init.heading_from == "motion" and abs(math.degrees(err)) < 2.0
    # (the course becomes ready at 3 m/s; the motion's heading is sure before that)
    i = np.searchsorted(drive.t, t0)
    assert np.hypot(*drive.truth.vel_n[i, :2]) < 12.0


def test_no_acceleration_waits_then_takes_the_course_unchecked():
    """Moving at a steady 10 m/s north from the first fix (an initializer started while
    driving straight): the motion cannot tell the heading; the course is used after
    ALIGN_WAIT s and the status says it is unchecked."""
    params = config.validate({**turin_parameters(), "init.heading_source": "auto"})
    init = auto_initializer(params.init, params.imu, np.zeros(3), keep=3.0)
    f_rest = (0.0, 0.0, -9.80665)
    llh0 = np.array([math.radians(45.0), math.radians(7.6), 250.0])
    t = 100.0
    for _ in range(800):                                      # 4 s still: the level
        t += 0.005
        init.push_imu(t, params["imu.gyro_bias"], np.add(f_rest, params["imu.accel_bias"]))
    ready_at = None
    for k in range(int((ALIGN_WAIT + 5.0) * 4)):
        tk = t + 0.25
        while t < tk - 1e-9:
            t += 0.005
            init.push_imu(t, params["imu.gyro_bias"], np.add(f_rest, params["imu.accel_bias"]))
        llh = llh0 + np.array([10.0 * 0.25 * k / 6.37e6, 0.0, 0.0])
        init.push(GnssPosition(t, llh, np.eye(3) * 0.01))
        init.push(GnssVelocity(t, np.array([10.0, 0.0, 0.0]), np.eye(3) * 0.01))
        init.push_imu(t + 0.001, params["imu.gyro_bias"], np.add(f_rest,
                                                                  params["imu.accel_bias"]))
        t += 0.001
        if init.result() is None:
            assert "waiting for accelerations to align the heading" in init.status
        elif ready_at is None:
            ready_at = k * 0.25
    assert ready_at is not None and ALIGN_WAIT - 1.0 <= ready_at <= ALIGN_WAIT + 1.0
    assert init.heading_from == "course (unchecked)"
    assert init.result()[1].euler[2] == pytest.approx(0.0, abs=1e-9)


# ------------------------------------------------------------------------------- the walk
def _walk_run(bag, deg, **extra):
    from ins_gnss_fusion.app.bag_run import bag_metrics, rebuild, replay_values
    from ins_gnss_fusion.data.bag_read import read_bag_arrays
    from ins_gnss_fusion.data.outages import load_outages
    arrays = read_bag_arrays(bag)
    a = math.radians(deg)
    rot = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0],
                    [0.0, 0.0, 1.0]])
    arrays = copy.deepcopy(arrays)
    for k in ("gyro", "accel"):
        arrays["imu"][k] = arrays["imu"][k] @ rot.T
    values = replay_values(arrays, REPO / "config" / "walk_0827.yaml", "auto", 10.0, None)
    # the profile's biases are the unturned IMU's (FLU about z: the same turn)
    values["imu.gyro_bias"] = (rot @ np.array(values["imu.gyro_bias"])).tolist()
    values.update(extra)
    schedule = load_outages(REPO / "config" / "outages_walk.yaml")
    t_first = float(arrays["imu"]["t"][0])
    sol = rebuild(arrays, values, schedule, t_first, 10.0).solution
    m = bag_metrics(sol, arrays, schedule, t_first, config.validate(values).gnss.lever_arm_b)
    return sol, m


@pytest.mark.slow
@pytest.mark.parametrize("deg", [90.0, 180.0, 270.0])
def test_the_walk_turned_by_any_yaw_tracks_as_it_does_unturned(walk_bag, deg):
    _, m = _walk_run(walk_bag, deg)
    o = m["outage_drift"]["outages"][0]
    # unturned: 0.023 m and 1.0 m (the course alone, turned 90 or 180 deg: 0.4 m and 40 m)
    assert m["position_residuals"]["horizontal_rms_m"] < 0.05
    assert o["last_horizontal_m"] < 2.0
    assert o["last_horizontal_m"] < 3.0 * o["sol_sigma_horizontal_last_m"]


@pytest.mark.slow
def test_the_walk_with_fixes_1_ms_later_is_the_same_walk(walk_bag):
    a, _ = _walk_run(walk_bag, 0.0)
    b, _ = _walk_run(walk_bag, 0.0, **{"gnss.time_offset": 0.001})
    from ins_gnss_fusion.core import earth
    n = min(len(a["t"]), len(b["t"]))
    assert a["t"][0] == b["t"][0]
    d = [np.linalg.norm(earth.llh_delta_to_ned(
        np.array([a["lat"][k], a["lon"][k], a["h"][k]]),
        np.array([b["lat"][k], b["lon"][k], b["h"][k]]))[:2]) for k in range(0, n, 5)]
    assert max(d) < 0.1


def _walk_through_the_node(bag, fix_shift, **extra):
    """The walk's own messages through the fusion node over a real rclpy graph (in this
    process), the IMU turned 180 deg about z with no mount given, its fixes and velocities
    stamped ``fix_shift`` s later, with the parameters ``extra``. The node's fix/filtered
    outputs as {stamp: (lat, lon) rad}, and the fixes as {stamp: (lat, lon) rad}."""
    from geometry_msgs.msg import TwistWithCovarianceStamped
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Imu, NavSatFix

    from ins_gnss_fusion.app.bag_run import replay_values
    from ins_gnss_fusion.data.bag_read import iter_bag, read_bag_arrays
    from test_fusion_node import Harness, _stamp

    types = {"/imu/data": Imu, "/gnss/fix_raw": NavSatFix,
             "/gnss/vel_raw": TwistWithCovarianceStamped}
    imu, gnss, fix, fixes = [], [], None, {}
    for topic, _, _, data in iter_bag(bag, topics=list(types)):
        msg = deserialize_message(data, types[topic])
        if topic == "/imu/data":
            for v in (msg.angular_velocity, msg.linear_acceleration):
                v.x, v.y = -v.x, -v.y
            imu.append(msg)
            continue
        ns = msg.header.stamp.nanosec + round(fix_shift * 1e9)
        msg.header.stamp.sec += ns // 1_000_000_000
        msg.header.stamp.nanosec = ns % 1_000_000_000
        if topic == "/gnss/fix_raw":
            fix = msg
            fixes[round(_stamp(msg) - fix_shift, 6)] = (math.radians(msg.latitude),
                                                        math.radians(msg.longitude))
        else:                          # a fix and its velocity, before the next IMU sample
            gnss.append((len(imu), fix, msg))
    values = replay_values(read_bag_arrays(bag), REPO / "config" / "walk_0827.yaml", "auto",
                           10.0, None)
    # the profile's biases are the unturned IMU's
    values["imu.gyro_bias"] = [-values["imu.gyro_bias"][0], -values["imu.gyro_bias"][1],
                               values["imu.gyro_bias"][2]]
    # every parameter: the harness starts from the Turin profile's
    values = {**{p.name: p.default for p in config.PARAMETERS}, **values, **extra}
    h = Harness({k: v for k, v in values.items() if v is not None and v != []})
    try:
        h.feed(imu, gnss)
        h.node.flush()
        h.settle()
        return ({round(_stamp(m), 6): (math.radians(m.latitude), math.radians(m.longitude))
                 for m in h.out["fix"]}, fixes)
    finally:
        h.close()


def _paired(a, b):
    """The horizontal distances (m) of ``a``'s and ``b``'s positions ({t: (lat, lon) rad})
    paired within one IMU interval (an output grid may start a sample later)."""
    tb = np.array(sorted(b))
    out = []
    for t in sorted(a):
        j = int(np.argmin(np.abs(tb - t)))
        if abs(tb[j] - t) < 0.006:
            pa, pb = a[t], b[float(tb[j])]
            out.append(6378137.0 * math.hypot(pa[0] - pb[0], (pa[1] - pb[1]) * math.cos(pa[0])))
    return np.array(out)


@pytest.mark.slow
@pytest.mark.graph
def test_the_walk_through_the_node_with_fixes_1_ms_later_is_the_same_walk(ros, walk_bag):
    """The coin flip of the live node (its heading taken from the course, the mount yaw
    unknown: runs with fixes a millisecond apart 0.06 or 3-4 m off) on the node itself: the
    walk's messages, the IMU turned 180 deg and no mount given, follow the fixes, and two
    runs whose fixes are stamped 1 ms apart give the same solution to 0.1 m."""
    a, fixes = _walk_through_the_node(walk_bag, 0.0)
    b, _ = _walk_through_the_node(walk_bag, 0.001)
    d = _paired(a, b)
    assert len(d) > 0.95 * max(len(a), len(b)) and len(d) > 1000
    # the outputs (10 Hz) interpolated to the fixes' stamps (4 Hz; base_link, the antenna
    # 0.1 m away or less)
    ta, tf = np.array(sorted(a)), np.array(sorted(fixes))
    tf = tf[(tf > ta[0]) & (tf < ta[-1])]
    lat = np.interp(tf, ta, [a[t][0] for t in ta]) - [fixes[t][0] for t in tf]
    lon = np.interp(tf, ta, [a[t][1] for t in ta]) - [fixes[t][1] for t in tf]
    near = 6378137.0 * np.hypot(lat, lon * np.cos([fixes[t][0] for t in tf]))
    rms = float(np.sqrt(np.mean(near ** 2)))
    print(f"\nthe walk turned 180 deg through the node: {rms:.3f} m RMS from the fixes; "
          f"fixes 1 ms later: {d.max():.4f} m apart at most")
    assert len(near) > 400 and rms < 0.15, rms
    assert d.max() < 0.1, d.max()
