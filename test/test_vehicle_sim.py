"""The consumer-car profile (data/vehicle_sim.py): a seeded 60 s of the Turin drive has
the statistics of its profile, and its bag round-trips with the mounting on /tf_static."""
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import welch

from ins_gnss_fusion import config, frames
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.attitude import dcm_from_quat
from ins_gnss_fusion.core.measurements import antenna_llh, antenna_velocity
from ins_gnss_fusion.data import bag_read
from ins_gnss_fusion.data import vehicle_bag, vehicle_sim
from ins_gnss_fusion.data.cdr import typestore
from ins_gnss_fusion.data.turin import TURIN_LEVER_ARM, load_dataset
from ins_gnss_fusion.profiles.consumer_car import profile_parameters

DATASET = Path(__file__).resolve().parents[1] / "bags" / "turin"
SPAN = 60.0
DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def dataset():
    return load_dataset(DATASET)


@pytest.fixture(scope="module")
def rec(dataset):
    return vehicle_sim.consumer_car(dataset, seed=3, duration=SPAN)


@pytest.fixture(scope="module")
def bag(rec, tmp_path_factory):
    out = tmp_path_factory.mktemp("profile") / "bag"
    result = vehicle_bag.write_profile_bag(rec, out, parameters=profile_parameters(rec))
    return out, result


def _fresh(rec):
    """Indices of the samples that are not sample-and-hold repeats."""
    return np.flatnonzero(~rec.repeated)


def _remove_line(x, t, freq):
    """``x`` (n, 3) minus a least-squares sinusoid at ``freq`` and a straight line; and the
    amplitudes of the sinusoid per axis."""
    tau = t - t[0]
    basis = np.column_stack([np.sin(2 * np.pi * freq * tau), np.cos(2 * np.pi * freq * tau),
                             np.ones_like(tau), tau])
    coef, *_ = np.linalg.lstsq(basis, x, rcond=None)
    return x - basis @ coef, np.hypot(coef[0], coef[1])


# ---------------------------------------------------------------------------- the profile
def test_the_profile_states_the_figures_with_units():
    p = vehicle_sim.CONSUMER_CAR
    assert p.imu_rate_hz == 100.0 and p.gnss_rate_hz == 4.0
    assert p.gyro_arw_dps_rthz == (0.04, 0.04, 0.007)
    assert all(300.0 <= v <= 750.0 for v in p.accel_vrw_ug_rthz)
    assert p.gyro_bias_max_dps == (0.17,) * 3 and p.accel_bias_max_mg == (14.0,) * 3
    assert (p.vibration_hz, p.vibration_gyro_dps, p.vibration_accel_ms2) == (30.0, 0.7, 0.6)
    assert p.mount_rpy_deg == (-0.5, -6.4, 5.6) and p.imu_delay_s == 0.25
    assert p.gnss_pos_std_m == (0.01, 0.01, 0.02) and p.gnss_vel_lead_s == 0.125
    assert p.lever_arm_m == tuple(TURIN_LEVER_ARM)
    np.testing.assert_allclose(p.gyro_arw, np.radians([0.04, 0.04, 0.007]))
    np.testing.assert_allclose(p.accel_vrw, np.array([300, 450, 750]) * 1e-6 * 9.80665)
    with pytest.raises(Exception):
        p.imu_rate_hz = 200.0                       # frozen
    with pytest.raises(ValueError, match="repeat_fraction"):
        p.replace(repeat_fraction=1.5)


def test_seeded_and_reproducible(dataset, rec):
    again = vehicle_sim.consumer_car(dataset, seed=3, duration=SPAN)
    for name in ("t", "gyro", "accel", "fix_llh", "vel_ned", "repeated", "gyro_bias"):
        assert np.array_equal(getattr(rec, name), getattr(again, name)), name
    other = vehicle_sim.consumer_car(dataset, seed=4, duration=SPAN)
    assert not np.array_equal(rec.gyro, other.gyro)
    assert not np.array_equal(rec.fix_llh, other.fix_llh)
    # the truth does not depend on the seed or on the span
    assert np.array_equal(rec.truth.llh, other.truth.llh)
    later = vehicle_sim.consumer_car(dataset, seed=3, start=10.0, duration=5.0)
    k = int(round((later.t_true[0] - rec.t_true[0]) * 100))
    np.testing.assert_array_equal(later.truth.llh, rec.truth.llh[k:k + len(later)])
    np.testing.assert_allclose(later.gyro_true_base, rec.gyro_true_base[k:k + len(later)],
                               atol=1e-12)


# ---------------------------------------------------------------------------- the IMU
def test_rate_and_repeated_samples(rec):
    assert len(rec) == int(SPAN * 100) + 1
    np.testing.assert_allclose(np.diff(rec.t), 0.01, atol=1e-9)
    same = np.all(rec.gyro[1:] == rec.gyro[:-1], axis=1) & np.all(rec.accel[1:] == rec.accel[:-1],
                                                                  axis=1)
    assert np.array_equal(same, rec.repeated[1:])
    frac = same.mean()
    assert 0.013 < frac < 0.027, frac                 # 2 % of 6000: sigma 0.18 %
    # a repeat holds the last fresh sample's values, with its own new stamp
    k = np.flatnonzero(rec.repeated)[0]
    assert np.array_equal(rec.gyro[k], rec.gyro[k - 1]) and rec.t[k] > rec.t[k - 1]


def test_stamps_are_a_quarter_second_late(rec):
    # the stamp at which the record matches the truth best, found from the data
    fresh = _fresh(rec)
    true_of = lambda t: np.column_stack([np.interp(t, rec.t_true, rec.gyro_true_imu[:, j])
                                         for j in range(3)])
    offsets = np.arange(0.0, 0.5001, 0.01)
    cost = []
    for d in offsets:
        r = rec.gyro[fresh] - true_of(rec.t[fresh] - d)
        cost.append(np.sum((r - r.mean(axis=0)) ** 2))
    best = offsets[int(np.argmin(cost))]
    assert best == pytest.approx(0.25, abs=1e-9)
    assert rec.imu_time_offset == -0.25
    np.testing.assert_allclose(rec.t - rec.t_true, 0.25, atol=1e-9)


def test_white_noise_density_matches_the_profile(rec):
    fresh = _fresh(rec)
    t = rec.t_true[fresh]
    for meas, true, density in ((rec.gyro, rec.gyro_true_imu, rec.profile.gyro_arw),
                                (rec.accel, rec.accel_true_imu, rec.profile.accel_vrw)):
        resid, _ = _remove_line(meas[fresh] - true[fresh], t, 30.0)
        got = resid.std(axis=0) / math.sqrt(rec.rate)        # sigma = N sqrt(rate)
        np.testing.assert_allclose(got, density, rtol=0.05)
    # the gyro figures in deg/s/sqrt(Hz)
    resid, _ = _remove_line(rec.gyro[fresh] - rec.gyro_true_imu[fresh], t, 30.0)
    np.testing.assert_allclose(np.degrees(resid.std(axis=0) / 10.0), [0.04, 0.04, 0.007],
                               rtol=0.05)


def test_the_vibration_line_at_30_hz(rec):
    # the spectrum of the whole record (uniform stamps) less the truth in the sensor axes
    everything = rec.gyro - rec.gyro_true_imu
    f, psd = welch(everything - everything.mean(axis=0), fs=100.0, nperseg=1000, axis=0)
    for j in range(3):
        assert f[np.argmax(psd[:, j])] == pytest.approx(30.0, abs=0.1)
        line = psd[np.argmin(np.abs(f - 30.0)), j]
        floor = np.median(psd[(f > 2) & (np.abs(f - 30) > 2), j])
        assert line > 100 * floor
    # amplitude: the 10 ms mean of a 0.7 deg/s sinusoid, 0.7 sinc(30 Hz * 10 ms)
    fresh = _fresh(rec)
    resid = rec.gyro[fresh] - rec.gyro_true_imu[fresh]
    sinc = math.sin(math.pi * 0.3) / (math.pi * 0.3)
    _, amp = _remove_line(resid, rec.t_true[fresh], 30.0)
    np.testing.assert_allclose(amp, 0.7 * DEG * sinc, rtol=0.05)
    _, amp = _remove_line(rec.accel[fresh] - rec.accel_true_imu[fresh], rec.t_true[fresh], 30.0)
    np.testing.assert_allclose(amp, 0.6 * sinc, rtol=0.05)


def test_biases_are_drawn_within_the_limits(rec):
    assert np.all(np.abs(rec.gyro_bias) <= 0.17 * DEG)
    assert np.all(np.abs(rec.accel_bias) <= 14e-3 * 9.80665)
    fresh = _fresh(rec)
    e = rec.imu_errors
    n = len(fresh)
    # the mean of the data less the truth and the vibration is the bias, to 5 sigma of the
    # white noise's mean
    got = (rec.gyro - rec.gyro_true_imu - rec.gyro_vibration)[fresh].mean(axis=0)
    np.testing.assert_allclose(got, e.total_gyro_bias()[fresh].mean(axis=0),
                               atol=5 * rec.profile.gyro_arw.max() * 10.0 / math.sqrt(n))
    np.testing.assert_allclose(e.gyro_const[0], rec.gyro_bias)
    got = (rec.accel - rec.accel_true_imu - rec.accel_vibration)[fresh].mean(axis=0)
    np.testing.assert_allclose(got, e.total_accel_bias()[fresh].mean(axis=0),
                               atol=5 * rec.profile.accel_vrw.max() * 10.0 / math.sqrt(n))
    np.testing.assert_allclose(e.accel_const[0], rec.accel_bias)
    # the stochastic part is small next to the constant
    assert np.abs(e.gyro_gm + e.gyro_rw).max() < 0.05 * DEG


def test_the_truth_rotated_by_the_mount_gives_the_sensor_data(rec):
    fresh = _fresh(rec)
    mount = frames.mount_matrix(np.radians([-0.5, -6.4, 5.6]), "flu")
    np.testing.assert_allclose(rec.mount, mount)
    np.testing.assert_allclose(frames.mount_rpy(rec.mount, "flu"), np.radians([-0.5, -6.4, 5.6]))
    e = rec.imu_errors
    known = e.total_accel_bias()[fresh] + rec.accel_vibration[fresh]
    corrected = rec.accel[fresh] - known                  # sensor axes, white noise left
    predicted = rec.accel_true_base[fresh] @ mount        # u = M^T v
    resid = corrected - predicted
    np.testing.assert_allclose(resid.std(axis=0), rec.profile.accel_vrw * 10.0, rtol=0.05)
    assert np.abs(resid.mean(axis=0)).max() < 3e-3
    # without the mount the sensor data are far off (pitch 6.4 deg: ~1.1 m/s^2 on x)
    assert np.abs((corrected - rec.accel_true_base[fresh]).mean(axis=0)).max() > 0.8
    # and the mount is recovered from the data (Wahba / Kabsch on accel and gyro)
    gyro = rec.gyro[fresh] - e.total_gyro_bias()[fresh] - rec.gyro_vibration[fresh]
    a = np.vstack([corrected, 10.0 * gyro])               # sensor
    b = np.vstack([rec.accel_true_base[fresh], 10.0 * rec.gyro_true_base[fresh]])   # base
    u, _, vt = np.linalg.svd(b.T @ a)                     # b ~ M a
    est = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
    np.testing.assert_allclose(np.degrees(frames.mount_rpy(est, "flu")), [-0.5, -6.4, 5.6],
                               atol=0.1)


# ---------------------------------------------------------------------------- the GNSS
def test_gnss_fixes_and_velocities(rec):
    np.testing.assert_allclose(np.diff(rec.fix_t), 0.25, atol=1e-9)
    np.testing.assert_allclose(rec.fix_t * 4.0, np.round(rec.fix_t * 4.0), atol=1e-6)
    np.testing.assert_allclose(rec.fix_t - rec.vel_t, 0.125, atol=1e-9)
    assert rec.vel_t[0] >= rec.t_true[0] and rec.fix_t[-1] <= rec.t_true[-1]
    lever = np.asarray(TURIN_LEVER_ARM)
    np.testing.assert_array_equal(rec.lever_arm_b, lever)
    tr = rec.truth

    def antenna(t):
        """True antenna position and velocity at t (between two truth samples)."""
        k = int(np.searchsorted(tr.t, t - 1e-9))
        pos, vel = [], []
        for i in (k - 1, k) if tr.t[k] - t > 1e-9 else (k, k):
            mat_nb = dcm_from_quat(tr.quat[i]).T
            w_in = earth.rate_ie_n(tr.llh[i, 0]) + earth.rate_en_n(tr.llh[i, 0], tr.llh[i, 2],
                                                                  tr.vel_n[i])
            w_ib = 0.5 * (rec.gyro_true_base[i] + rec.gyro_true_base[min(i + 1, len(tr) - 1)])
            pos.append(antenna_llh(tr.llh[i], mat_nb, lever))
            vel.append(antenna_velocity(tr.vel_n[i], mat_nb, w_ib - mat_nb.T @ w_in, lever))
        w = 0.0 if len({*map(tuple, pos)}) == 1 else (t - tr.t[k - 1]) / (tr.t[k] - tr.t[k - 1])
        return pos[0] * (1 - w) + pos[-1] * w, vel[0] * (1 - w) + vel[-1] * w

    pos_err = np.array([earth.llh_delta_to_ned(rec.fix_llh[i], antenna(t)[0])
                        for i, t in enumerate(rec.fix_t)])
    np.testing.assert_allclose(pos_err, rec.fix_error_ned, atol=1e-4)
    assert np.all(np.abs(pos_err) < 5 * rec.fix_std_ned)
    # time-correlated: fix-to-fix changes are small (white errors of the stated sigma would
    # give sqrt(mean(diff^2) / 2) = sigma; 0.8 sigma Gauss-Markov, tau 20 s: 0.61 sigma)
    step = np.sqrt(np.mean(np.diff(pos_err, axis=0) ** 2, axis=0) / 2)
    assert np.all(step > 0.45 * rec.fix_std_ned) and np.all(step < 0.8 * rec.fix_std_ned), step
    # the velocity is true at its own stamp, 0.125 s before the fix
    vel_err = np.array([rec.vel_ned[i] - antenna(t)[1] for i, t in enumerate(rec.vel_t)])
    np.testing.assert_allclose(np.sqrt(np.mean(vel_err ** 2, axis=0)), rec.vel_std_ned,
                               rtol=0.2)
    at_fix = np.array([rec.vel_ned[i] - antenna(t)[1] for i, t in enumerate(rec.fix_t)])
    assert np.sqrt(np.mean(at_fix[:, :2] ** 2)) > 2 * np.sqrt(np.mean(vel_err[:, :2] ** 2))


def test_gnss_errors_over_the_whole_drive_match_the_stated_sigma(dataset):
    # 1259 s: 63 correlation times of the 20 s Gauss-Markov part
    full = vehicle_sim.consumer_car(dataset, seed=5)
    assert len(full.fix_t) > 5000
    rms = np.sqrt(np.mean(full.fix_error_ned ** 2, axis=0))
    np.testing.assert_allclose(rms, full.fix_std_ned, rtol=0.25)
    rms = np.sqrt(np.mean(full.vel_error_ned ** 2, axis=0))
    np.testing.assert_allclose(rms, full.vel_std_ned, rtol=0.05)
    # and the errors the fixes carry are those: stated covariance diag(sigma^2)
    z = full.fix_error_ned / full.fix_std_ned
    assert abs(np.mean(z ** 2) - 1.0) < 0.25


# ---------------------------------------------------------------------------- parameters
def test_profile_parameters(rec):
    params = profile_parameters(rec)
    assert params["imu.time_offset"] == -0.25
    np.testing.assert_allclose(params["imu.mount_rpy"], np.radians([-0.5, -6.4, 5.6]))
    np.testing.assert_allclose(params["gnss.lever_arm"], TURIN_LEVER_ARM)
    sensor = profile_parameters(rec, axes="sensor")
    np.testing.assert_allclose(sensor["imu.gyro_arw"], np.radians([0.04, 0.04, 0.007]))
    np.testing.assert_allclose(sensor["imu.gyro_turn_on_std"],
                               np.radians([0.17] * 3) / math.sqrt(3))
    # base_link axes: the same white noise, variances rotated by the mount
    cov_sensor = np.diag(np.square(sensor["imu.gyro_arw"]))
    cov_base = rec.mount @ cov_sensor @ rec.mount.T
    np.testing.assert_allclose(params["imu.gyro_arw"], np.sqrt(np.diag(cov_base)))
    # every name is the config's (mount_rpy / time_offset once config.py has them)
    known = {k: v for k, v in params.items() if k in config.BY_NAME}
    assert set(params) - set(known) <= {"imu.mount_rpy", "imu.time_offset"}
    config.validate(known)
    if {"imu.mount_rpy", "imu.time_offset"} <= set(config.BY_NAME):
        config.validate(params)


# ---------------------------------------------------------------------------- the bag
def test_the_bag_round_trips(rec, bag):
    out, result = bag
    back = bag_read.read_bag_arrays(out)
    assert back["topics"]["/tf_static"] == ("tf2_msgs/msg/TFMessage", 1)
    assert result.counts["/imu/data"] == len(rec) and result.counts["/tf_static"] == 1
    np.testing.assert_allclose(back["imu"]["t"], rec.t, atol=1e-9)
    np.testing.assert_array_equal(back["imu"]["gyro"], rec.gyro)      # sensor axes, FRD
    np.testing.assert_array_equal(back["imu"]["accel"], rec.accel)
    np.testing.assert_allclose(np.sqrt(np.diagonal(back["imu"]["gyro_cov"][0])),
                               rec.profile.gyro_arw * 10.0)
    np.testing.assert_allclose(back["gnss"]["t"], rec.fix_t, atol=1e-9)
    np.testing.assert_allclose(back["gnss"]["vel_t"], rec.vel_t, atol=1e-9)
    np.testing.assert_allclose(back["gnss"]["llh"], rec.fix_llh, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back["gnss"]["vel_n"], rec.vel_ned, atol=1e-12)
    np.testing.assert_allclose(back["gnss"]["std_pos_ned"][0], [0.01, 0.01, 0.02])
    np.testing.assert_allclose(back["truth"]["t"], rec.t_true, atol=1e-9)
    np.testing.assert_allclose(back["truth"]["llh"], rec.truth.llh, atol=1e-12)
    custom = back["custom"]
    assert custom["ins_gnss_fusion.imu_time_offset"] == "-0.25"
    assert custom["ins_gnss_fusion.vehicle_profile"]["mount_rpy_deg"] == [-0.5, -6.4, 5.6]
    params = profile_parameters(rec)
    assert set(custom["ins_gnss_fusion.parameters"]) == set(params)
    for key, value in custom["ins_gnss_fusion.parameters"].items():
        assert value == params[key], key
    assert set(custom) >= set(vehicle_bag.PROFILE_KEYS)
    # the IMU's frame and the mount on /tf_static
    store = typestore()
    first = {}
    for topic, msgtype, _, data in bag_read.iter_bag(out, {"/imu/data", "/tf_static"}):
        first.setdefault(topic, store.deserialize_cdr(data, msgtype))
    assert first["/imu/data"].header.frame_id == "imu_link"
    (tf,) = first["/tf_static"].transforms
    assert (tf.header.frame_id, tf.child_frame_id) == ("base_link", "imu_link")
    q = tf.transform.rotation
    rot = frames.hamilton_matrix((q.x, q.y, q.z, q.w))
    # v_base = R v_imu in FLU, so the FRD mount is D R D
    np.testing.assert_allclose(frames.FLU_FRD @ rot @ frames.FLU_FRD, rec.mount, atol=1e-12)
    stamp = tf.header.stamp.sec + 1e-9 * tf.header.stamp.nanosec
    assert stamp == pytest.approx(min(rec.t_true[0], rec.fix_t[0]), abs=1e-9)
    reader = bag_read.open_reader(out)
    try:
        (conn,) = [c for c in reader.connections if c.topic == "/tf_static"]
        (qos,) = conn.ext.offered_qos_profiles
        assert qos.durability.name == "TRANSIENT_LOCAL" and qos.reliability.name == "RELIABLE"
        assert qos.depth == 1
    finally:
        reader.close()


def test_the_bag_without_tf_static(dataset, tmp_path):
    short = vehicle_sim.consumer_car(dataset, seed=1, start=100.0, duration=3.0)
    out = tmp_path / "bag"
    result = vehicle_bag.write_profile_bag(short, out, storage="sqlite3", tf_static=False,
                                           truth_rate=10.0)
    back = bag_read.read_bag_arrays(out)
    assert "/tf_static" not in back["topics"] and "/tf_static" not in result.counts
    assert result.counts["/ground_truth/odometry"] == 31
    np.testing.assert_array_equal(back["imu"]["gyro"], short.gyro)
    with pytest.raises(Exception, match="refusing to overwrite"):
        vehicle_bag.write_profile_bag(short, out)
    vehicle_bag.write_profile_bag(short, out, force=True)
