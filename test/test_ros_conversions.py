"""The ROS edge conversions (``ins_gnss_fusion.ros.conversions``): stamps and units round
trips, the input validation, and the parameters file (``config/fusion.yaml``) against its
generator. No DDS: messages are built and read in memory. The frame maths they use is
tested in test_frames.py."""
import math

import numpy as np
import pytest

from ins_gnss_fusion import config
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.ros import conversions as cv
from ins_gnss_fusion.app import param_files
from tolerance import differences, text_close

T = earth.NED_ENU


# ---------------------------------------------------------------------------------- stamps
def test_stamp_round_trip_exact_for_week_seconds():
    from builtin_interfaces.msg import Time
    rng = np.random.default_rng(1)
    for sec, ns in zip(rng.integers(0, 604800, 500), rng.integers(0, 10 ** 9, 500)):
        st = Time(sec=int(sec), nanosec=int(ns))
        t = cv.stamp_to_sec(st)
        assert t == sec + ns * 1e-9
        back = cv.sec_to_stamp(t)
        assert (back.sec, back.nanosec) == (sec, ns)


def test_stamp_carry_and_negative_and_epoch():
    st = cv.sec_to_stamp(41.9999999998)      # rounds up to the next second
    assert (st.sec, st.nanosec) == (42, 0)
    st = cv.sec_to_stamp(-1.25)
    assert (st.sec, st.nanosec) == (-2, 750_000_000)
    assert cv.stamp_to_sec(st) == -1.25
    st = cv.sec_to_stamp(10.0)
    assert (st.sec, st.nanosec) == (10, 0)
    # Unix epoch: a float resolves 0.24 us there; the round trip is within that
    from builtin_interfaces.msg import Time
    st = Time(sec=1_700_000_000, nanosec=123_456_789)
    back = cv.sec_to_stamp(cv.stamp_to_sec(st))
    assert back.sec == st.sec and abs(back.nanosec - st.nanosec) <= 240
    with pytest.raises(ValueError):
        cv.sec_to_stamp(float("nan"))


# ---------------------------------------------------------------------------------- units
def test_degrees_round_trip():
    rng = np.random.default_rng(3)
    for lat, lon, h in zip(rng.uniform(-90, 90, 200), rng.uniform(-180, 180, 200),
                           rng.uniform(-100, 5000, 200)):
        llh = cv.llh_from_degrees(lat, lon, h)
        assert abs(llh[0] - lat * math.pi / 180) <= 4.5e-16     # 2 ulp of pi/2
        back = cv.degrees_from_llh(llh)
        assert back[0] == pytest.approx(lat, abs=1e-13) and back[1] == pytest.approx(lon, abs=1e-13)
        assert back[2] == h


# ---------------------------------------------------------------------------------- checks
def test_is_covariance():
    assert cv.is_covariance(np.eye(3))
    assert not cv.is_covariance(np.zeros((3, 3)))
    assert not cv.is_covariance(-np.eye(3))
    assert not cv.is_covariance(np.diag([1.0, 1.0, -1e-3]))
    assert not cv.is_covariance(np.array([[1.0, 2.0, 0], [2.0, 1.0, 0], [0, 0, 1]]))  # indefinite
    assert not cv.is_covariance(np.array([[1.0, 0.5, 0], [0.0, 1.0, 0], [0, 0, 1]]))  # asymmetric
    assert not cv.is_covariance(np.diag([1.0, np.nan, 1.0]))


# ---------------------------------------------------------------------------------- inputs
def _imu(gyro=(0.1, 0.2, 0.3), accel=(0.5, -0.4, 9.8)):
    from sensor_msgs.msg import Imu
    m = Imu()
    m.header.stamp.sec, m.header.stamp.nanosec = 100, 5_000_000
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = gyro
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = accel
    return m


def test_imu_sample_flu_and_frd():
    t, g, a, reason = cv.imu_sample(_imu(), flu=True)
    assert t == 100.005 and reason == ""
    assert g == (0.1, -0.2, -0.3) and a == (0.5, 0.4, -9.8)
    _, g, a, _ = cv.imu_sample(_imu(), flu=False)
    assert g == (0.1, 0.2, 0.3) and a == (0.5, -0.4, 9.8)


def test_imu_sample_refusals():
    assert cv.imu_sample(_imu(gyro=(0.1, math.nan, 0.0)))[3] == "non-finite value"
    assert cv.imu_sample(_imu(accel=(0.0, 0.0, math.inf)))[3] == "non-finite value"
    m = _imu()
    m.angular_velocity_covariance[0] = -1.0
    assert cv.imu_sample(m)[3] == "angular velocity not provided"
    m = _imu()
    m.linear_acceleration_covariance[0] = -1.0
    assert cv.imu_sample(m)[3] == "linear acceleration not provided"
    m = _imu()
    m.orientation_covariance[0] = -1.0        # no orientation: normal for a raw IMU
    assert cv.imu_sample(m)[3] == ""


@pytest.mark.parametrize("frame_id", ["", "a", "imu", "imu_", "imu_link", "imu_link_1"])
def test_the_imu_read_from_its_bytes_is_the_imu_message(frame_id):
    """The node's raw IMU path gives imu_sample's numbers, whatever the frame's padding."""
    from rclpy.serialization import serialize_message
    from ins_gnss_fusion.data.cdr import typestore
    cases = [_imu(), _imu(gyro=(0.1, math.nan, 0.0)), _imu(gyro=(-1e-300, 3.5, -7.25))]
    for field in ("angular_velocity_covariance", "linear_acceleration_covariance",
                  "orientation_covariance"):
        m = _imu()
        getattr(m, field)[0] = -1.0
        cases.append(m)
    store = typestore()
    Imu = store.types["sensor_msgs/msg/Imu"]
    for m in cases:
        m.header.frame_id = frame_id
        for flu in (True, False):
            want = cv.imu_sample(m, flu)
            data = bytes(serialize_message(m))
            got = cv.imu_sample_raw(data, flu)
            np.testing.assert_array_equal(np.array(got[1] + got[2]), np.array(want[1] + want[2]))
            assert got[0] == want[0] and got[3] == want[3]
            assert got[4] == (100, 5_000_000) and got[5] == frame_id
            # the same message big endian, as rosbags writes it
            big = store.serialize_cdr(store.deserialize_cdr(data, Imu.__msgtype__),
                                      Imu.__msgtype__, little_endian=False)
            again = cv.imu_sample_raw(bytes(big), flu)
            np.testing.assert_array_equal(np.array(again[1] + again[2]),
                                          np.array(want[1] + want[2]))
            assert again[3:] == got[3:]


def test_bytes_that_are_not_an_imu_message_are_refused_as_malformed():
    from rclpy.serialization import serialize_message
    data = bytes(serialize_message(_imu()))
    for bad in (b"", data[:20], data[:-8], b"\x01\x02" + data[2:],
                data[:12] + b"\xff\xff\xff\x7f" + data[16:]):
        got = cv.imu_sample_raw(bad)
        assert got[3] == "malformed message" and math.isnan(got[0])


def _fix(cov=None, kind=None, status=0, lat=45.0, lon=7.5, alt=250.0):
    from sensor_msgs.msg import NavSatFix
    m = NavSatFix()
    m.header.stamp.sec, m.header.stamp.nanosec = 100, 200_000_000
    m.status.status = status
    m.latitude, m.longitude, m.altitude = lat, lon, alt
    if cov is not None:
        m.position_covariance = np.asarray(cov, dtype=float).ravel()
    m.position_covariance_type = NavSatFix.COVARIANCE_TYPE_UNKNOWN if kind is None else kind
    return m


DEFAULT_POS = np.diag([1.0, 1.0, 9.0])


def test_navsatfix_to_fix_known_covariance_to_ned():
    from sensor_msgs.msg import NavSatFix
    c_enu = np.array([[4.0, 0.5, 0.1], [0.5, 1.0, 0.2], [0.1, 0.2, 9.0]])
    fx, reason = cv.navsatfix_to_fix(_fix(c_enu, NavSatFix.COVARIANCE_TYPE_KNOWN), DEFAULT_POS)
    assert reason == "" and not fx.cov_replaced
    assert fx.t == 100.2
    assert np.array_equal(fx.llh, [math.radians(45.0), math.radians(7.5), 250.0])
    assert np.array_equal(fx.cov_ned, T @ c_enu @ T.T)
    # diagonal known: the off-diagonal entries are ignored
    fx, _ = cv.navsatfix_to_fix(_fix(c_enu, NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN),
                                DEFAULT_POS)
    assert np.array_equal(fx.cov_ned, np.diag([1.0, 4.0, 9.0]))


def test_navsatfix_to_fix_unknown_and_bad_covariances():
    from sensor_msgs.msg import NavSatFix
    fx, _ = cv.navsatfix_to_fix(_fix(), DEFAULT_POS)
    assert np.array_equal(fx.cov_ned, DEFAULT_POS) and not fx.cov_replaced
    for bad in (np.zeros((3, 3)), -np.eye(3), np.diag([1.0, -1.0, 1.0]), np.diag([1, np.nan, 1])):
        for kind in (NavSatFix.COVARIANCE_TYPE_KNOWN, NavSatFix.COVARIANCE_TYPE_APPROXIMATED):
            fx, reason = cv.navsatfix_to_fix(_fix(bad, kind), DEFAULT_POS)
            assert reason == "" and fx.cov_replaced
            assert np.array_equal(fx.cov_ned, DEFAULT_POS)


def test_navsatfix_to_fix_refusals():
    assert cv.navsatfix_to_fix(_fix(status=-1), DEFAULT_POS) == (None,
                                                                 "no fix (STATUS_NO_FIX)")
    assert cv.navsatfix_to_fix(_fix(status=-3), DEFAULT_POS) == (None, "invalid status -3")
    assert cv.navsatfix_to_fix(_fix(lat=math.nan), DEFAULT_POS)[1] == "non-finite position"
    assert cv.navsatfix_to_fix(_fix(alt=math.inf), DEFAULT_POS)[1] == "non-finite position"
    assert cv.navsatfix_to_fix(_fix(lat=91.0), DEFAULT_POS)[1] == \
        "latitude or longitude out of range"
    fx, reason = cv.navsatfix_to_fix(_fix(status=2), DEFAULT_POS)    # GBAS fix is a fix
    assert reason == "" and fx is not None and not fx.status_unknown


def test_status_unknown_is_a_fix_and_is_flagged():
    """Jazzy's default STATUS_UNKNOWN (-2), left by a driver that never sets it, is used (as
    robot_localization does): only STATUS_NO_FIX refuses a fix."""
    fx, reason = cv.navsatfix_to_fix(_fix(status=-2), DEFAULT_POS)
    assert reason == "" and fx.status_unknown
    assert np.allclose(np.degrees(fx.llh[:2]), [_fix().latitude, _fix().longitude])


def test_the_offline_reading_of_a_bag_keeps_the_fixes_the_node_keeps():
    """One rule for a fix's status on every path: the node's edge (navsatfix_to_fix), the
    offline rebuild of a replay (app.measurements.gnss_measurements) and the GNSS evaluation."""
    from ins_gnss_fusion import frames
    from ins_gnss_fusion.data.outages import OutageSchedule
    from ins_gnss_fusion.app.measurements import gnss_measurements
    statuses = np.array([-3, -2, -1, 0, 1, 2, -5])
    node = [cv.navsatfix_to_fix(_fix(status=int(s)), DEFAULT_POS)[0] is not None
            for s in statuses]
    assert node == [False, True, False, True, True, True, False]
    assert frames.fix_status_usable(statuses).tolist() == node
    m = len(statuses)
    gnss = {"t": 100.0 + np.arange(m), "llh": np.tile(np.radians([45.0, 7.6, 0.0]), (m, 1)),
            "pos_cov_ned": np.tile(np.eye(3), (m, 1, 1)), "status": statuses}
    gnss["llh"][:, 2] = 250.0
    ms = gnss_measurements(gnss, config.validate({"gnss.use_velocity": False}),
                           OutageSchedule.none(), 100.0)
    assert [m.t - 100.0 for m in ms] == [float(i) for i in np.flatnonzero(node)]


def test_twist_to_velocity():
    from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
    default = np.diag([0.01, 0.01, 0.04])
    m = TwistWithCovarianceStamped()
    m.header.stamp.sec = 7
    m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z = 1.0, 2.0, 0.5
    v, reason = cv.twist_to_velocity(m, True, default)
    assert reason == "" and np.array_equal(v.vel_ned, [2.0, 1.0, -0.5]) and v.t == 7.0
    assert np.array_equal(v.cov_ned, default) and not v.cov_replaced   # all-zero: unknown
    c6 = np.zeros((6, 6))
    c6[0:3, 0:3] = np.diag([0.04, 0.01, 0.09])
    m.twist.covariance = c6.ravel()
    v, _ = cv.twist_to_velocity(m, True, default)
    assert np.array_equal(v.cov_ned, np.diag([0.01, 0.04, 0.09])) and not v.cov_replaced
    c6[0, 0] = -0.04
    m.twist.covariance = c6.ravel()
    v, _ = cv.twist_to_velocity(m, True, default)
    assert v.cov_replaced and np.array_equal(v.cov_ned, default)
    m.twist.twist.linear.y = math.nan
    assert cv.twist_to_velocity(m, True, default) == (None, "non-finite velocity")
    s = TwistStamped()
    s.twist.linear.x = 3.0
    v, _ = cv.twist_to_velocity(s, False, default)
    assert np.array_equal(v.vel_ned, [0.0, 3.0, -0.0]) and np.array_equal(v.cov_ned, default)


# ---------------------------------------------------------------------------------- params file
def test_fusion_yaml_is_the_generated_one():
    committed = (param_files.CONFIG_DIR / "fusion.yaml").read_text(encoding="utf-8")
    assert text_close(committed, param_files.fusion_yaml()), (
        "config/fusion.yaml is stale: python -m ins_gnss_fusion.app.param_files --yaml fusion "
        "> config/fusion.yaml")


@pytest.mark.parametrize("name", ["turin", "turin_aids"])
def test_turin_yamls_are_the_generated_ones_and_read_back_as_their_profiles(name):
    from ins_gnss_fusion.profiles import turin
    profile = {"turin": turin.turin_parameters, "turin_aids": turin.turin_aids_parameters}[name]
    path = param_files.CONFIG_DIR / f"{name}.yaml"
    assert text_close(path.read_text(encoding="utf-8"), getattr(param_files, f"{name}_yaml")()), (
        f"config/{name}.yaml is stale: python -m ins_gnss_fusion.app.param_files --yaml {name} "
        f"> config/{name}.yaml")
    values = config.validate(config.load_params_file(path)).values
    assert not differences(values, config.validate(profile()).values)
    # the profiles are not the default one: nothing of the Ekinox leaks into defaults
    defaults = config.validate().values
    assert all(values[k] != defaults[k] for k in turin.turin_parameters()
               if k != "imu.gyro_bias" and not k.startswith("aids."))
    assert values["aids.nhc"] == (name == "turin_aids")
    assert values["aids.nhc_lever"] == (list(turin.TURIN_NHC_LEVER) if name == "turin_aids"
                                        else [0.0, 0.0, 0.0])


def test_fusion_yaml_has_every_key_and_reads_back_as_the_defaults():
    path = param_files.CONFIG_DIR / "fusion.yaml"
    values = config.load_params_file(path)
    assert set(values) == {p.name for p in config.PARAMETERS}
    assert config.validate(values).values == config.validate().values
    # every key has its comment just above: meaning, unit, default
    lines = path.read_text(encoding="utf-8").splitlines()
    where, group = {}, None
    for k, line in enumerate(lines):
        if line.startswith("#") or not line.strip() or line.strip().startswith("#"):
            continue
        indent = len(line) - len(line.lstrip())
        name = line.strip().split(":")[0]
        if indent == 4:
            group = name if line.rstrip().endswith(":") else None
            if group is None:
                where[name] = k
        elif indent == 6:
            where[f"{group}.{name}"] = k
    assert set(where) == {p.name for p in config.PARAMETERS}
    for p in config.PARAMETERS:
        i = where[p.name]
        comment = []
        while lines[i - 1].strip().startswith("#"):
            i -= 1
            comment.insert(0, lines[i].strip().lstrip("#").strip())
        text = " ".join(comment)
        assert text.startswith(p.doc.split()[0]), p.name
        assert f"default {config.yaml_value(p.default)}" in text, p.name
        assert p.unit == "-" or f"[{p.unit}]" in text, p.name


def test_a_text_for_a_number_is_refused_naming_the_parameter():
    for values, words in (({"output_rate": "abc"}, "output_rate: invalid value 'abc' "
                           "(expected a number, unit Hz)"),
                          ({"imu.gyro_arw": ["a", 1, 2]}, "imu.gyro_arw: invalid value"),
                          ({"aids.zupt": "yes"}, "aids.zupt: invalid value 'yes' "
                           "(expected true or false")):
        with pytest.raises(ValueError) as exc:
            config.validate(values)
        assert str(exc.value).startswith(words) and "could not convert" not in str(exc.value)


# ---------------------------------------------------------------------------------- wheel
def _wheel_msg(speed=3.0, yaw_rate=0.2, cov=None, child="base_link", t=7.25):
    from nav_msgs.msg import Odometry
    m = Odometry()
    m.header.stamp = cv.sec_to_stamp(t)
    m.header.frame_id = "odom"
    m.child_frame_id = child
    m.twist.twist.linear.x = speed
    m.twist.twist.angular.z = yaw_rate
    if cov is not None:
        m.twist.covariance = [float(c) for c in cov]
    return m


def test_wheel_odometry_speed_yaw_rate_and_sigmas():
    cov = np.diag([0.04 ** 2, 1e3, 1e3, 1e3, 1e3, 0.003 ** 2]).ravel()
    w, reason = cv.odometry_wheel(_wheel_msg(cov=cov, child="/base_link"), "base_link", True,
                                  0.05, 0.01)
    assert reason == "" and (w.t, w.speed) == (7.25, 3.0)
    assert w.yaw_rate == -0.2                      # FLU about up -> the core's about down
    assert math.isclose(w.speed_std, 0.04) and math.isclose(w.yaw_rate_std, 0.003)
    assert not w.cov_replaced
    # all zero: unknown, the configured sigmas, not flagged; without the yaw rate: None
    w, _ = cv.odometry_wheel(_wheel_msg(), "base_link", False, 0.05, 0.01)
    assert (w.yaw_rate, w.speed_std, w.yaw_rate_std, w.cov_replaced) == (None, 0.05, 0.01,
                                                                         False)
    # a used variance not finite or not positive: the configured one, flagged
    for bad in (-1.0, np.nan, 0.0):
        c = np.diag([bad, 1.0, 1.0, 1.0, 1.0, 1e-4]).ravel()
        w, _ = cv.odometry_wheel(_wheel_msg(cov=c), "base_link", True, 0.05, 0.01)
        assert w.speed_std == 0.05 and math.isclose(w.yaw_rate_std, 0.01) and w.cov_replaced
    # the yaw rate's variance is not looked at when the yaw rate is not used
    c = np.diag([1e-4, 1.0, 1.0, 1.0, 1.0, np.nan]).ravel()
    w, _ = cv.odometry_wheel(_wheel_msg(cov=c), "base_link", False, 0.05, 0.01)
    assert not w.cov_replaced and math.isclose(w.speed_std, 0.01)


def test_wheel_odometry_refusals():
    for msg, words in ((_wheel_msg(speed=np.nan), "non-finite speed"),
                       (_wheel_msg(speed=np.inf), "non-finite speed"),
                       (_wheel_msg(yaw_rate=np.nan), "non-finite yaw rate"),
                       (_wheel_msg(child="base_footprint"),
                        "child_frame_id 'base_footprint' is not base_frame 'base_link'")):
        w, reason = cv.odometry_wheel(msg, "base_link", True, 0.05, 0.01)
        assert w is None and reason == words
    # a NaN yaw rate does not matter when it is not used
    w, reason = cv.odometry_wheel(_wheel_msg(yaw_rate=np.nan), "base_link", False, 0.05, 0.01)
    assert reason == "" and w.speed == 3.0


def test_wheel_input_refuses_stamps_out_of_order_and_takes_a_restart():
    from ins_gnss_fusion.core.odometry import WheelConfig
    from ins_gnss_fusion.ros.wheel_input import RESTART_AFTER, WheelOdometryInput
    wi, cfg = WheelOdometryInput("/wheel/odometry"), WheelConfig(enabled=True)
    assert wi.take(_wheel_msg(t=10.0), "base_link", cfg)[1] == ""
    assert wi.take(_wheel_msg(t=10.0), "base_link", cfg) == (None, "duplicate stamp")
    assert wi.take(_wheel_msg(t=9.9), "base_link", cfg) == (None, "stamp went backwards")
    assert wi.take(_wheel_msg(t=10.02), "base_link", cfg)[1] == ""
    # a source that restarted: RESTART_AFTER stamps back in a row start a new timeline
    got = [wi.take(_wheel_msg(t=1.0 + 0.02 * i), "base_link", cfg)[1]
           for i in range(RESTART_AFTER)]
    assert got == ["stamp went backwards"] * (RESTART_AFTER - 1) + [""] and wi.restarts == 1
    assert wi.take(_wheel_msg(t=1.2), "base_link", cfg)[1] == ""
