"""A real recording to a bag and back, its calibration as the node's parameters: the walk_0827
files (bags/walk_0827/NOTICE.md) and a synthetic vehicle with a known bias, mounting and delay."""
import math
from pathlib import Path

import numpy as np
import pytest

from ins_gnss_fusion import cli, config
from ins_gnss_fusion.app.calibrate import calibrate_bag, calibration_report, write_params_yaml
from ins_gnss_fusion.core.earth import OMEGA_IE
from ins_gnss_fusion.data.bag_contract import TOPIC_IMU, BagError
from ins_gnss_fusion.data.bag_read import iter_bag, read_bag_arrays
from ins_gnss_fusion.data.bag_write import (FixSeries, ImuSeries, StaticTransform,
                                             VelocitySeries, write_bag)
from ins_gnss_fusion.data.cdr import typestore
from ins_gnss_fusion.data.imu_csv import read_imu_csv
from ins_gnss_fusion.data.recording import import_recording, load_columns
from ins_gnss_fusion.data.rtklib import read_pos
from ins_gnss_fusion.frames import FLU_FRD, mount_matrix
from ins_gnss_fusion.stamps import stamps_from_seconds

ROOT = Path(__file__).resolve().parents[1]
WALK = ROOT / "bags" / "walk_0827"
POS, CSV = WALK / "gnss_1730_sf.pos", WALK / "imu_1730_sf.csv"
COLUMNS = ROOT / "config" / "walk_0827_imu_columns.yaml"
NOTICE_MAP = {"time": {"column": 0}, "gyro": {"columns": [4, 5, 6]},
              "accel": {"columns": [1, 2, 3], "unit": "g"}}
#: NOTICE.md: gyro bias over the standstills, sensor axes, deg/s
NOTICE_GYRO_BIAS = np.array([0.077, -0.140, 0.179])
D = FLU_FRD
G = 9.80665


def rotation_angle_deg(a, b):
    """Angle of the rotation a^T b, deg."""
    return np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1.0) / 2.0, -1.0, 1.0)))


# ------------------------------------------------------------------------------ the walk
@pytest.fixture(scope="module")
def walk_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("walk") / "bag"
    result = import_recording(POS, CSV, COLUMNS, out)
    return out, result


@pytest.fixture(scope="module")
def walk_files():
    return read_pos(POS), read_imu_csv(CSV, NOTICE_MAP)


def test_column_file_is_the_notice_map():
    assert load_columns(COLUMNS) == load_columns(NOTICE_MAP)
    assert load_columns(COLUMNS).accel_unit == "g" and load_columns(COLUMNS).gyro == (4, 5, 6)


def test_walk_import_counts_stamps_and_values(walk_bag, walk_files):
    out, result = walk_bag
    pos, rec = walk_files
    assert result.counts == {"/imu/data": 20455, "/gnss/fix_raw": 536, "/gnss/vel_raw": 536}
    arrays = read_bag_arrays(out)
    assert "/ground_truth/odometry" not in arrays["topics"] and not arrays["truth"]
    imu, gnss = arrays["imu"], arrays["gnss"]
    assert imu["t"].size == 20455 and gnss["t"].size == 536 and gnss["vel_t"].size == 536
    # the bag's arrays are D v_msg (FLU read as FRD): D of them is the sensor's own values
    np.testing.assert_array_equal(imu["gyro"] @ D, rec.gyro)
    np.testing.assert_array_equal(imu["accel"] @ D, rec.accel)
    np.testing.assert_allclose(gnss["llh"], pos.llh, rtol=0, atol=1e-12)
    np.testing.assert_allclose(gnss["vel_n"], pos.vel_ned, rtol=0, atol=1e-12)
    np.testing.assert_allclose(gnss["pos_cov_ned"], pos.cov_ned, rtol=0, atol=1e-15)
    np.testing.assert_allclose(gnss["t"], pos.t, rtol=0, atol=1e-6)
    assert np.all(gnss["status"] == 2)           # Q 1 (fix) and 2 (float): GBAS_FIX


def test_walk_messages_hold_the_sensor_axes_and_the_files_stamps(walk_bag, walk_files):
    out, _ = walk_bag
    _, rec = walk_files
    store = typestore()
    log_ns, first = [], None
    for topic, msgtype, ns, data in iter_bag(out, topics={TOPIC_IMU}):
        log_ns.append(ns)
        if first is None:
            first = store.deserialize_cdr(data, msgtype)
    sec, nanosec = stamps_from_seconds(rec.t)
    np.testing.assert_array_equal(log_ns, sec * 1_000_000_000 + nanosec)
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (sec[0], nanosec[0])
    a, w = first.linear_acceleration, first.angular_velocity
    # CSV row 0: -0.0170050, -0.0070006, 1.0109805 g; 0.0006601, -0.0028012, 0.0027935 rad/s
    assert (a.x, a.y, a.z) == tuple(np.array([-0.0170050, -0.0070006, 1.0109805]) * G)
    assert (w.x, w.y, w.z) == (0.0006601, -0.0028012, 0.0027935)
    assert a.z > 9.8                                   # gravity on +z of the message


def test_walk_custom_data(walk_bag):
    out, _ = walk_bag
    custom = read_bag_arrays(out)["custom"]
    files = custom["ins_gnss_fusion.source_files"]
    assert files["gnss_pos"]["sha256"] == ("5f2e17184047fb9e35c0d8fe8c317524"
                                           "d92bf490cd7fc66c41ae53df027eedf8")
    assert files["imu_csv"]["sha256"] == ("cf6a76f67050161a88c25616b6694ed5"
                                          "cf50d74e79860ef1779ac3012fbc6474")
    assert files["imu_csv"]["bytes"] == 2489957
    assert load_columns(custom["ins_gnss_fusion.imu_columns"]) == load_columns(NOTICE_MAP)
    samples = custom["ins_gnss_fusion.imu_samples"]
    assert samples["samples"] == 20455 and samples["rate_hz"] == pytest.approx(152.3, abs=0.05)
    assert samples["repeated"] == 0 and samples["non_monotonic"] == 0
    assert custom["ins_gnss_fusion.gnss_quality"]["rtklib_q_counts"] == {"fix": 349, "float": 187}
    assert "GPST" in custom["ins_gnss_fusion.time_base"]


def one_line_error(excinfo):
    text = str(excinfo.value)
    assert text and "\n" not in text
    return text


@pytest.mark.parametrize("spec, words", [
    ({"time": {"column": 0}, "gyro": {"columns": [4, 5]}}, "3 columns"),
    ({"gyro": {"columns": [4, 5, 6]}, "accel": {"columns": [1, 2, 3], "unit": "G"}}, "unit"),
    ({"time": 0}, "malformed"),
    ({"gyro": {"columns": ["a", 5, 6]}}, "malformed"),
    ({"colums": {}}, "unknown"),
    ([4, 5, 6], "mapping"),
])
def test_malformed_column_map_is_one_line(spec, words):
    with pytest.raises(ValueError) as excinfo:
        load_columns(spec)
    text = one_line_error(excinfo)
    assert "IMU column map" in text and words in text


def test_malformed_column_file_and_missing_files(tmp_path):
    bad = tmp_path / "cols.yaml"
    bad.write_text("gyro: [4, 5, 6]\n", encoding="utf-8")       # a list, not a mapping
    with pytest.raises(ValueError) as excinfo:
        import_recording(POS, CSV, bad, tmp_path / "bag")
    assert str(bad) in one_line_error(excinfo)
    with pytest.raises(ValueError) as excinfo:
        load_columns(tmp_path / "absent.yaml")
    assert "cannot read" in one_line_error(excinfo)
    for pos, csv, name in ((tmp_path / "none.pos", CSV, "none.pos"),
                           (POS, tmp_path / "none.csv", "none.csv")):
        with pytest.raises(ValueError) as excinfo:
            import_recording(pos, csv, NOTICE_MAP, tmp_path / "bag")
        text = one_line_error(excinfo)
        assert name in text and "not found" in text
    assert not (tmp_path / "bag").exists()             # nothing written


def test_imu_and_gnss_that_never_overlap_are_refused(tmp_path):
    # the column map's time offset given in the wrong base: 1e5 s away from the fixes
    shifted = dict(NOTICE_MAP, time={"column": 0, "unit": "s", "offset": 100000.0})
    with pytest.raises(ValueError) as excinfo:
        import_recording(POS, CSV, shifted, tmp_path / "bag")
    assert "do not overlap in time" in one_line_error(excinfo)
    assert not (tmp_path / "bag").exists()


def test_existing_bag_is_refused_without_force(walk_bag):
    out, _ = walk_bag
    with pytest.raises(BagError, match="refusing to overwrite"):
        import_recording(POS, CSV, NOTICE_MAP, out)


# ------------------------------------------------------------------------------ its calibration
@pytest.fixture(scope="module")
def walk_cal(walk_bag):
    return calibrate_bag(walk_bag[0])


def test_walk_calibration_gyro_bias_and_level(walk_cal, walk_bag):
    c = walk_cal
    values, mat = c.values, mount_matrix(walk_cal.values["imu.mount_rpy"], "flu")
    np.testing.assert_allclose(mat, c.mat_bs, atol=1e-12)            # rpy round trip
    # the NOTICE figure is in the sensor's axes; the node reads u = D v_msg, the vehicle M u
    np.testing.assert_allclose(np.degrees(c.calibration.gyro_bias), D @ NOTICE_GYRO_BIAS,
                               atol=0.005)
    np.testing.assert_allclose(np.degrees(values["imu.gyro_bias"]), mat @ D @ NOTICE_GYRO_BIAS,
                               atol=0.005)
    # M takes the gravity measured at rest (the mean over the standstills, from the bag) to
    # the vehicle's -z (FRD at rest: f = (0, 0, -g)); the first standstill alone (0-3.4 s,
    # the device set down otherwise) within 2 deg
    imu = read_bag_arrays(walk_bag[0])["imu"]
    still = np.any([(imu["t"] >= a) & (imu["t"] <= b) for a, b in c.calibration.standstills], 0)
    f_vehicle = mat @ imu["accel"][still].mean(axis=0)
    np.testing.assert_allclose(f_vehicle / np.linalg.norm(f_vehicle), [0, 0, -1], atol=1e-12)
    f_first = mat @ imu["accel"][imu["t"] < c.t_first + 3.3].mean(axis=0)
    assert np.degrees(np.arccos(-f_first[2] / np.linalg.norm(f_first))) < 2.0
    np.testing.assert_allclose(values["imu.accel_bias"], [0, 0, -0.117], atol=0.01)
    rel = c.calibration.standstills - c.t_first
    np.testing.assert_allclose(rel, [[0.0, 3.4], [3.6, 9.4], [114.6, 134.3]], atol=0.1)


def test_walk_calibration_noise_offset_and_what_is_missing(walk_cal):
    v = walk_cal.values
    np.testing.assert_allclose(np.degrees(v["imu.gyro_arw"]), [0.014, 0.018, 0.0043], rtol=0.1)
    np.testing.assert_allclose(np.asarray(v["imu.accel_vrw"]) / G * 1e6, [190, 270, 260],
                               rtol=0.1)
    # the heading-vs-course estimate (-0.14 s against the positions' course) is not written:
    # the handheld device's yaw does not follow the course (mounting yaw undetermined)
    assert "imu.time_offset" not in v
    reason = dict(walk_cal.not_determined)["imu.time_offset"]
    assert "-0.1" in reason and "not written" in reason
    # the receiver's velocity is valid about half an epoch (0.125 s) before its stamp:
    # measured against its own positions and written
    assert -0.15 < v["gnss.vel_time_offset"] < -0.11
    assert "gnss.vel_time_offset" in walk_cal.determined
    assert v["imu_convention"] == "flu"
    assert abs(np.degrees(v["imu.mount_rpy"][0])) < 3.0           # z up is FLU's own up
    missing = dict(walk_cal.not_determined)
    assert "imu.mount_rpy yaw" in missing and "not move with the course" in \
        missing["imu.mount_rpy yaw"]
    assert "imu.gyro_gm_std" not in v and "imu.gyro_gm_std, imu.gyro_gm_tau" in missing
    assert {"imu.gyro_bias", "imu.mount_rpy"} <= set(walk_cal.determined)
    assert "imu.time_offset" not in walk_cal.determined
    # residual sigmas: a few hundredths of a deg/s (standstills disagree by 0.03 deg/s),
    # the accelerometer's horizontal left at the generic default
    gyro_sigma = np.degrees(v["imu.gyro_turn_on_std"])
    assert np.all((gyro_sigma > 0.005) & (gyro_sigma < 0.06))
    accel_sigma = np.asarray(v["imu.accel_turn_on_std"])
    np.testing.assert_allclose(accel_sigma[:2], config.GENERIC_MEMS["accel_turn_on_std"],
                               rtol=1e-3)
    assert 1e-3 < accel_sigma[2] < 0.03


def test_walk_frd_reading_needs_roll_pi(walk_bag, walk_cal):
    frd = calibrate_bag(walk_bag[0], convention="frd")
    rpy = np.degrees(frd.values["imu.mount_rpy"])
    assert abs(abs(rpy[0]) - 180.0) < 3.0 and abs(rpy[1]) < 3.0
    # the same vehicle vectors either way: M_frd v_msg = M_flu D v_msg
    mat_frd = mount_matrix(frd.values["imu.mount_rpy"], "frd")
    np.testing.assert_allclose(mat_frd, walk_cal.mat_bs @ D, atol=1e-9)
    np.testing.assert_allclose(frd.values["imu.gyro_bias"], walk_cal.values["imu.gyro_bias"],
                               atol=1e-12)


def test_walk_params_file_loads_and_validates(walk_cal, tmp_path):
    path = write_params_yaml(walk_cal, tmp_path / "walk.yaml")
    text = path.read_text(encoding="utf-8")
    header = [line for line in text.splitlines() if line.startswith("#")]
    assert any(line.startswith("# determined:") and "imu.gyro_bias" in line for line in header)
    assert any("imu.mount_rpy yaw" in line for line in header)
    assert text.index("ins_gnss_fusion:") > text.index("# not determined")
    loaded = config.load_params_file(path)
    params = config.validate(loaded)
    assert params["imu_convention"] == loaded["imu_convention"] == "flu"
    for name, value in walk_cal.values.items():
        if name != "imu_convention":
            np.testing.assert_allclose(params[name], value, rtol=0, atol=0)
    mat = mount_matrix(params["imu.mount_rpy"], params["imu_convention"])
    np.testing.assert_allclose(mat, walk_cal.mat_bs, atol=1e-12)


def test_walk_report(walk_cal):
    text = calibration_report(walk_cal)
    assert "deg/s" in text and "ug/sqrt(Hz)" in text and "not determined" in text
    assert "imu.time_offset: estimate -0.1" in text and "imu.mount_rpy yaw" in text
    assert "+z axis" in text                                       # gravity in message axes
    assert len(text.splitlines()) < 30


# ------------------------------------------------------------------------------ synthetic
LAT0, LON0, H0 = np.radians(40.0), np.radians(-105.0), 1600.0


def _drive(t, still):
    """Speed (m/s), heading (rad) and yaw rate (rad/s) of a weaving car: at rest for
    ``still`` s, then a 3 s ramp to 3-7 m/s."""
    tau = np.clip(t - t[0] - still, 0.0, None)
    ramp = np.where(tau < 3.0, 0.5 * (1.0 - np.cos(np.pi * tau / 3.0)), 1.0)
    w1, w2, w3 = 2 * np.pi * 0.05, 2 * np.pi * 0.23, 2 * np.pi * 0.03
    speed = ramp * (5.0 + 2.0 * np.sin(w3 * tau))
    rate = ramp * (0.3 * np.sin(w1 * tau) + 0.15 * np.sin(w2 * tau + 1.0))
    heading = 0.4 + np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1])
                                                     * np.diff(t))])
    return speed, heading, rate


def synthetic_bag(path, mount_flu, gyro_bias_u, late, seed=0, still=20.0, drive=100.0,
                  velocities=True, speed_scale=1.0, tf_rpy=None, fix_sigma=0.02,
                  gyro_factor=1.0):
    """A bag of a car with an IMU mounted ``mount_flu`` (imu.mount_rpy, flu, rad) whose IMU
    FRD axes read ``gyro_bias_u`` (rad/s) too much and whose stamps are ``late`` s late
    (without a GNSS velocity topic unless ``velocities``; the speed times ``speed_scale``;
    with ``tf_rpy`` (rad), the IMU in ``imu_link`` and ``base_link -> imu_link`` of that
    rotation in ``/tf_static``; the fixes exact, stated ``fix_sigma`` m: above 0.1 m they
    are too coarse for a course of their own, and without velocities there is none; the
    gyro's axes read ``gyro_factor`` times what they should)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, still + drive, 0.01)
    speed, heading, rate = _drive(t, still)
    speed = speed * speed_scale
    zeros = np.zeros(t.size)
    f_vehicle = np.stack([np.gradient(speed, t), speed * rate, np.full(t.size, -G)], axis=-1)
    earth = OMEGA_IE * np.stack([np.cos(LAT0) * np.cos(heading), -np.cos(LAT0) * np.sin(heading),
                               np.full(t.size, -np.sin(LAT0))], axis=-1)
    w_vehicle = np.stack([zeros, zeros, rate], axis=-1) + earth
    mat = mount_matrix(mount_flu, "flu")                     # IMU FRD -> vehicle FRD
    gyro_u = (w_vehicle @ mat + gyro_bias_u + rng.normal(0, 0.002, (t.size, 3))) * gyro_factor
    accel_u = f_vehicle @ mat + rng.normal(0, 0.05, (t.size, 3))
    k = np.arange(0, t.size, 25)                             # 4 Hz GNSS
    vel = np.stack([speed * np.cos(heading), speed * np.sin(heading), zeros], axis=-1)
    north_east = np.cumsum(vel[:, :2] * 0.01, axis=0)[k]
    llh = np.column_stack([LAT0 + north_east[:, 0] / 6.37e6,
                           LON0 + north_east[:, 1] / (6.37e6 * np.cos(LAT0)),
                           np.full(k.size, H0)])
    t0 = 1_700_000_000.0
    frame, tfs = {}, None
    if tf_rpy is not None:
        from scipy.spatial.transform import Rotation
        q = Rotation.from_euler("xyz", tf_rpy).as_quat()          # v_base = R v_imu
        frame = {"frame_id": "imu_link"}
        tfs = [StaticTransform("base_link", "imu_link", np.zeros(3), q)]
    write_bag(path, ImuSeries(t=t0 + t + late, gyro=gyro_u, accel=accel_u,
                              gyro_cov=np.zeros((3, 3)), accel_cov=np.zeros((3, 3)), **frame),
              FixSeries(t=t0 + t[k], llh=llh, cov_ned=np.eye(3) * fix_sigma ** 2),
              VelocitySeries(t=t0 + t[k], vel_ned=vel[k] + rng.normal(0, 0.02, (k.size, 3)),
                             cov_ned=np.eye(3) * 0.02 ** 2) if velocities else None,
              static_transforms=tfs)
    return mat


@pytest.mark.parametrize("mount_deg", [(2.0, -3.0, 50.0), (178.0, 1.0, -90.0)])
def test_synthetic_bias_mount_and_delay_recovered(tmp_path, mount_deg):
    mount = np.radians(mount_deg)
    bias_u = np.array([0.004, -0.006, 0.005])                 # rad/s, 0.2-0.35 deg/s
    mat = synthetic_bag(tmp_path / "bag", mount, bias_u, late=0.2)
    cal = calibrate_bag(tmp_path / "bag")
    v = cal.values
    assert cal.calibration.mounting is not None and "imu.mount_rpy" in cal.determined
    # mounting: within 1 deg as a rotation, and rpy within 1 deg of the truth
    est = mount_matrix(v["imu.mount_rpy"], "flu")
    assert rotation_angle_deg(est, mat) < 1.0
    np.testing.assert_allclose(np.degrees(v["imu.mount_rpy"]), mount_deg, atol=1.0)
    # gyro bias in the vehicle frame: 20 s at rest, white 2e-4 rad/s/sqrt(Hz) (mean 4.5e-5)
    # and the horizontal Earth rate (5.6e-5 rad/s) left in: within 2e-4 rad/s (0.011 deg/s)
    np.testing.assert_allclose(v["imu.gyro_bias"], mat @ bias_u, atol=2e-4)
    np.testing.assert_allclose(v["imu.gyro_arw"], 2e-4, rtol=0.15)
    # IMU stamps 0.2 s late -> imu.time_offset -0.2 s (added to the IMU stamps)
    assert v["imu.time_offset"] == pytest.approx(-0.2, abs=0.02)
    params = config.validate(v)
    assert params["imu.time_offset"] == v["imu.time_offset"]


@pytest.mark.parametrize("factor, words", [
    ((1.0, 1.0, -1.0), "the gyro turns the wrong way; check the sign of its axes"),
    (math.pi / 180.0, "check the gyro's unit"),
])
def test_a_gyro_read_wrong_is_refused_in_one_line(tmp_path, factor, words, capsys):
    """A gyro axis of the wrong sign, or a gyro in deg/s given as rad/s: the heading it
    integrates turns against the GNSS course, or 57 times less. calibrate refuses the
    recording (exit 2, one line) instead of writing figures that drift 119 m in a 15 s
    outage of the walk (its gyro z negated)."""
    synthetic_bag(tmp_path / "bag", np.radians([2.0, -3.0, 50.0]), np.zeros(3), late=0.0,
                  gyro_factor=np.asarray(factor))
    with pytest.raises(ValueError, match=words):
        calibrate_bag(tmp_path / "bag")
    out = tmp_path / "cal.yaml"
    assert cli.main(["calibrate", str(tmp_path / "bag"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0] and not out.exists(), err


def test_imu_stamps_on_another_clock_are_refused_naming_the_offset(tmp_path):
    """IMU stamps 18 s late (UTC against GPS time, found by review on the walk): within the
    1 s the time offset fit searches nothing matches, and calibrate wrote noise figures of
    standstills the GNSS speed did not witness. A coarse search finds the heading turning
    with the course 18 s off: refused in one line that names it."""
    synthetic_bag(tmp_path / "bag", np.radians([2.0, -3.0, 50.0]), np.zeros(3), late=18.0)
    with pytest.raises(ValueError, match=r"the IMU's stamps are 18\.0\d s ahead of the "
                                         r"GNSS's .* UTC against GPS time"):
        calibrate_bag(tmp_path / "bag")


def test_precise_fixes_without_velocities_give_the_course_mount_and_delay(tmp_path):
    """An RTK source of positions only (no velocity topic): calibrate makes the course of
    the fixes themselves, so the mount's yaw and the IMU delay are found as with one."""
    mount = np.radians([2.0, -3.0, 50.0])
    mat = synthetic_bag(tmp_path / "bag", mount, np.array([0.004, -0.006, 0.005]), late=0.2,
                        velocities=False)
    cal = calibrate_bag(tmp_path / "bag")
    assert cal.timing.course_source == "positions" and cal.timing.velocity is None
    assert rotation_angle_deg(mount_matrix(cal.values["imu.mount_rpy"], "flu"), mat) < 1.0
    assert cal.values["imu.time_offset"] == pytest.approx(-0.2, abs=0.02)
    assert "gnss.vel_time_offset" not in cal.values


@pytest.mark.parametrize("mount_deg", [(3.0, -2.0, 70.0), (92.0, 1.0, 30.0), (1.0, -88.0, 0.0)])
def test_synthetic_without_gnss_velocity_levels_only(tmp_path, mount_deg):
    # gravity on the IMU's z, y and x axes in turn
    mount = np.radians(mount_deg)
    mat = synthetic_bag(tmp_path / "bag", mount, np.array([0.004, -0.006, 0.005]), late=0.0,
                        drive=10.0, velocities=False, fix_sigma=1.0)
    cal = calibrate_bag(tmp_path / "bag")
    missing = dict(cal.not_determined)
    assert "imu.time_offset" not in cal.values and "imu.time_offset" in missing
    assert "imu.mount_rpy yaw" in missing and "no GNSS velocity" in missing["imu.mount_rpy yaw"]
    # roll and pitch from the level: the vehicle's z is the true one (yaw is left free)
    est = mount_matrix(cal.values["imu.mount_rpy"], "flu")
    np.testing.assert_allclose(est[2], mat[2], atol=2e-3)
    np.testing.assert_allclose(cal.values["imu.gyro_bias"][2],
                               (mat @ np.array([0.004, -0.006, 0.005]))[2], atol=2e-4)
    config.validate(cal.values)


# ------------------------------------------------------------------ what a user gets wrong
def test_a_gnss_topic_named_wrong_is_refused_with_the_bags_own(tmp_path):
    # the bag has its fixes and velocities under the default names: naming others would
    # calibrate without the GNSS (no latitude, no speed witness) and say nothing
    synthetic_bag(tmp_path / "bag", np.radians([0.0, 0.0, 30.0]), np.zeros(3), late=0.0,
                  drive=10.0)
    with pytest.raises(BagError, match=r"no fix topic /gnss/fix \(--fix-topic\); its fix "
                                       r"topics: /gnss/fix_raw"):
        calibrate_bag(tmp_path / "bag", fix_topic="/gnss/fix")
    with pytest.raises(BagError, match=r"no velocity topic /my/vel \(--vel-topic\); its "
                                       r"velocity topics: /gnss/vel_raw"):
        calibrate_bag(tmp_path / "bag", vel_topic="/my/vel")
    with pytest.raises(BagError, match="given as both the IMU and the fix topic"):
        calibrate_bag(tmp_path / "bag", imu_topic="/gnss/fix_raw")
    with pytest.raises(BagError, match=r"no IMU topic /imu \(--imu-topic\); its IMU "
                                       r"topics: /imu/data"):
        calibrate_bag(tmp_path / "bag", imu_topic="/imu")


def test_no_standstill_writes_nothing_and_says_so(tmp_path):
    synthetic_bag(tmp_path / "bag", np.radians([0.0, 0.0, 30.0]), np.zeros(3), late=0.0,
                  still=5.0, drive=10.0, velocities=False, fix_sigma=1.0)
    with pytest.raises(ValueError, match="nothing to calibrate: no standstill of 30 s"):
        calibrate_bag(tmp_path / "bag", min_standstill=30.0)
    with pytest.raises(ValueError, match="min_standstill must be a positive"):
        calibrate_bag(tmp_path / "bag", min_standstill=-1.0)


def test_the_heading_speed_follows_a_slow_platform(tmp_path):
    # a car at 3-7 m/s keeps the default 3 m/s; the same drive at a tenth of the speed
    # (0.3-0.7 m/s, velocity sigma 0.02 m/s) gets 10 sigma = 0.2 m/s, raised to 0.5
    fast = synthetic_bag(tmp_path / "fast", np.radians([0.0, 0.0, 30.0]), np.zeros(3),
                         late=0.0, drive=40.0)
    assert fast is not None
    cal = calibrate_bag(tmp_path / "fast")
    assert "init.heading_speed" not in cal.values
    synthetic_bag(tmp_path / "slow", np.radians([0.0, 0.0, 30.0]), np.zeros(3), late=0.0,
                  drive=40.0, speed_scale=0.1)
    cal = calibrate_bag(tmp_path / "slow")
    assert cal.values["init.heading_speed"] == pytest.approx(0.5)
    assert "init.heading_speed" in cal.determined
    assert config.validate(cal.values)["init.heading_speed"] == pytest.approx(0.5)


def test_walk_calibration_is_the_walks_parameters_file(walk_cal):
    # config/walk_0827.yaml is calibrate's file of the walk, heading speed included
    profile = config.load_params_file(Path(__file__).parents[1] / "config" / "walk_0827.yaml")
    assert walk_cal.values["init.heading_speed"] == pytest.approx(0.8)
    assert set(profile) == set(walk_cal.values)
    for name, value in walk_cal.values.items():
        if name == "imu_convention":
            assert profile[name] == value
        else:
            np.testing.assert_allclose(profile[name], value, rtol=1e-12)


def test_the_bags_tf_static_mount_is_kept_when_the_yaw_is_not_determined(tmp_path):
    # no GNSS velocity: the level gives roll and pitch, not the yaw; the bag's /tf_static
    # states the whole mount, which a replay would take: calibrate keeps it, not yaw 0
    mount = np.radians([2.0, -3.0, 90.0])
    mat = synthetic_bag(tmp_path / "bag", mount, np.array([0.004, -0.006, 0.005]), late=0.0,
                        drive=10.0, velocities=False, tf_rpy=mount,
                        fix_sigma=1.0)
    cal = calibrate_bag(tmp_path / "bag")
    np.testing.assert_allclose(cal.values["imu.mount_rpy"], mount, atol=1e-9)
    assert "imu.mount_rpy yaw" not in dict(cal.not_determined)
    assert any("/tf_static base_link -> imu_link" in n for n in cal.notes)
    # the biases in the vehicle frame of that mount
    np.testing.assert_allclose(cal.values["imu.gyro_bias"],
                               mat @ np.array([0.004, -0.006, 0.005]), atol=2e-4)
    # a mount the GNSS determines stays calibrate's own (here within 1 deg of the truth)
    mat = synthetic_bag(tmp_path / "bag2", mount, np.zeros(3), late=0.0,
                        tf_rpy=np.radians([0.0, 0.0, 80.0]))
    cal = calibrate_bag(tmp_path / "bag2")
    assert rotation_angle_deg(mount_matrix(cal.values["imu.mount_rpy"], "flu"), mat) < 1.0


def test_a_tf_mount_does_not_let_an_unfitted_time_offset_in(walk_bag, tmp_path, monkeypatch):
    # the walk with a placeholder base_link -> imu_link (identity): the tf is taken for the
    # mount (its down axis 1.7 deg from the level), but the heading-increment time offset,
    # which needs the IMU to turn with the course (a fitted mounting yaw), stays out
    import functools
    from ins_gnss_fusion.data import recording
    identity = StaticTransform("base_link", "imu_link", np.zeros(3), np.array([0, 0, 0, 1.0]))
    monkeypatch.setattr(recording, "write_bag", functools.partial(
        write_bag, static_transforms=[identity]))
    import_recording(POS, CSV, NOTICE_MAP, tmp_path / "bag")
    cal = calibrate_bag(tmp_path / "bag")
    np.testing.assert_allclose(cal.values["imu.mount_rpy"], 0.0, atol=1e-12)
    assert "imu.time_offset" not in cal.values
    assert "not written" in dict(cal.not_determined)["imu.time_offset"]
    assert any("/tf_static base_link -> imu_link" in n for n in cal.notes)


def test_a_tf_that_disagrees_with_the_level_is_not_taken(tmp_path):
    # an IMU pitched 88 deg with an identity tf (a placeholder URDF): the level stands
    mount = np.radians([1.0, -88.0, 0.0])
    mat = synthetic_bag(tmp_path / "bag", mount, np.zeros(3), late=0.0, drive=10.0,
                        velocities=False, tf_rpy=np.zeros(3),
                        fix_sigma=1.0)
    cal = calibrate_bag(tmp_path / "bag")
    est = mount_matrix(cal.values["imu.mount_rpy"], "flu")
    np.testing.assert_allclose(est[2], mat[2], atol=2e-3)          # gravity where it is
    reason = dict(cal.not_determined)["imu.mount_rpy from /tf_static"]
    assert "not used" in reason and "from the level at rest" in reason


def test_the_ground_truth_is_not_taken_for_the_gnss_and_none_opts_out(walk_bag, tmp_path):
    from short_bags import copy_bag
    walk = walk_bag[0]
    # its fixes only as a ground truth's topic: not the GNSS, so no refusal (and no latitude)
    copy_bag(walk, tmp_path / "truth_fix", rename={"/gnss/fix_raw": "/ground_truth/fix"})
    cal = calibrate_bag(tmp_path / "truth_fix")
    assert "imu.gyro_bias" in cal.values and "latitude" in dict(cal.not_determined)
    # a velocity-type topic that is not the GNSS's (/cmd_vel): named, with the way out
    copy_bag(walk, tmp_path / "cmd_vel", rename={"/gnss/vel_raw": "/cmd_vel"})
    with pytest.raises(BagError, match=r"its velocity topics: /cmd_vel \(--vel-topic none: "
                                       r"calibrate without\)"):
        calibrate_bag(tmp_path / "cmd_vel")
    cal = calibrate_bag(tmp_path / "cmd_vel", vel_topic="none")
    # without the velocity the course is the fixes' own: the handheld yaw still refused
    assert "imu.mount_rpy yaw" in dict(cal.not_determined)
    assert cal.timing.course_source == "positions" and cal.timing.velocity is None
    assert "gnss.vel_time_offset" not in cal.values and "imu.time_offset" not in cal.values
