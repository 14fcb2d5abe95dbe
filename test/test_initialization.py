"""Initialization (``ins_gnss_fusion.core.initialization``), no ROS: the state machine's
steps and status, the covariance it builds, and the rest-then-drive run: auto-initialized
from the IMU at rest and the GNSS course, the filter's heading is within 1 deg of the truth
30 s after the vehicle starts to move."""
import math

import numpy as np
import pytest

from ins_gnss_fusion import config
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.attitude import dcm_from_euler, wrap_angle
from ins_gnss_fusion.core.attitude import euler_rate_matrix
from ins_gnss_fusion.core.estimator import initial_covariance
from ins_gnss_fusion.core.initialization import (LEVEL_ASSUMED_STD, GnssEpoch,
                                                 from_parameters)
from ins_gnss_fusion.core.initialization import auto_initializer as _auto_initializer
from ins_gnss_fusion.core.measurements import GnssPosition, GnssVelocity, antenna_llh
from ins_gnss_fusion.profiles.turin import turin_parameters
from ins_gnss_fusion.fusion import new_filter
from ins_gnss_fusion.core.state import ATT, POS, VEL
from synthetic_drive import LEVER_ARM, POS_STD, VEL_STD, make_drive

# the course's mechanics (the motion's heading and the choice between them: test_alignment.py)
PARAMS = config.validate({**turin_parameters(), "gnss.lever_arm": LEVER_ARM.tolist(),
                          "init.heading_source": "course"})


def auto_initializer(params):
    return _auto_initializer(params.init, params.imu, params.gnss.lever_arm_b,
                             keep=params.filter.ordering.history)
COV_P = np.diag(np.square(POS_STD))
COV_V = np.diag(np.square(VEL_STD))
LLH = np.array([math.radians(45.0), math.radians(7.6), 250.0])


def _still_imu(roll, pitch, n=400, t0=100.0, rate=200.0, noise=0.0, seed=0):
    """Raw samples of a body at rest with the given roll and pitch (yaw 0), prior biases in."""
    rng = np.random.default_rng(seed)
    g = earth.gravity(LLH[0], LLH[2])
    c = dcm_from_euler([roll, pitch, 0.0])            # C_n^b
    f = -c @ np.array([0.0, 0.0, g]) + np.array(PARAMS["imu.accel_bias"])
    w = np.array(PARAMS["imu.gyro_bias"])
    out = []
    for k in range(n):
        out.append((t0 + k / rate, tuple(w + 1e-4 * rng.standard_normal(3) * (noise > 0)),
                    tuple(f + noise * rng.standard_normal(3))))
    return out


def _fix(t, vel_n=None, llh=LLH):
    return GnssEpoch(t, llh, COV_P, None if vel_n is None else np.asarray(vel_n, dtype=float),
                     None if vel_n is None else COV_V)


def test_from_parameters_degrees_and_covariance():
    p = config.validate({"initial_state.mode": "parameters", "initial_state.lat": 45.0,
                         "initial_state.lon": -7.5, "initial_state.h": 120.0,
                         "initial_state.rpy": [0.01, -0.02, 2.0],
                         "initial_state.vel_ned": [1.0, 2.0, 0.1]})
    t0, nav, P0 = from_parameters(p.init, p.imu)
    assert t0 is None
    assert nav.llh[0] == math.radians(45.0) and nav.llh[1] == math.radians(-7.5)
    assert nav.llh[2] == 120.0
    assert np.allclose(nav.euler, [0.01, -0.02, 2.0], rtol=0, atol=1e-12)
    assert np.array_equal(nav.vel_n, [1.0, 2.0, 0.1])
    assert np.array_equal(nav.gyro_bias, p["imu.gyro_bias"])
    assert np.array_equal(nav.accel_bias, p["imu.accel_bias"])
    expected = initial_covariance(np.array([0.01, -0.02, 2.0]),
                                  np.array(p["initial_state.att_std"]),
                                  np.array(p["initial_state.pos_std"]),
                                  np.array(p["initial_state.vel_std"]), p.imu)
    assert np.array_equal(P0, expected)
    p = config.validate({"initial_state.t": 5.5})
    t0, _, _ = from_parameters(p.init, p.imu)
    assert t0 == 5.5


def test_status_levelling_then_heading():
    init = auto_initializer(PARAMS)
    assert "waiting for a fix" in init.status and "waiting for IMU" in init.status
    samples = _still_imu(0.02, -0.03, n=500)
    # the standstill detector decides on a full window (1 s of 0.2 s blocks) first
    for s in samples[:281]:
        init.push_imu(*s)
    assert "levelling: 0.4/1.0 s still" in init.status
    init.push_gnss(_fix(samples[300][0], [0.05, 0.0, 0.0]))
    for s in samples[281:]:
        init.push_imu(*s)
    st = init.status
    assert "waiting for a fix" not in st and "levelling" not in st
    assert "waiting for speed > 3 m/s for heading" in st
    assert init.result() is None


def test_level_heading_position_velocity_and_covariance():
    roll, pitch = 0.02, -0.03
    init = auto_initializer(PARAMS)
    samples = _still_imu(roll, pitch, n=800, noise=0.02)   # 4 s still
    for s in samples:
        init.push_imu(*s)
    assert init.levelled is False      # a still run is committed when it ends
    t_fix = samples[-1][0] + 0.5
    vel = np.array([3.0, 4.0, 0.1])    # course atan2(4, 3)
    init.push_gnss(_fix(t_fix, vel))   # moving: ends the still run, keeps its part older
    assert init.levelled               # than 2 s before the fix (1.5 s of the 4 s)
    assert init.result() is None       # the IMU has not reached the fix yet
    # the next IMU sample passes the fix: ready at the fix's stamp
    last = samples[-1]
    init.push_imu(t_fix + 0.002, last[1], last[2])
    t0, nav, P0 = init.result()
    assert t0 == t_fix and init.status == "ready (heading from the course)"
    e = nav.euler
    assert abs(e[0] - roll) < 2e-3 and abs(e[1] - pitch) < 2e-3
    assert e[2] == pytest.approx(math.atan2(4.0, 3.0), abs=1e-12)
    # the fix is the antenna: the IMU is the lever arm below it
    assert np.allclose(antenna_llh(nav.llh, nav.mat_nb, LEVER_ARM), LLH, rtol=0, atol=1e-12)
    assert np.allclose(nav.vel_n, vel, rtol=0, atol=1e-4)   # rate noise 1e-4 x 0.22 m lever
    assert np.array_equal(nav.gyro_bias, PARAMS["imu.gyro_bias"])
    assert np.array_equal(P0[POS, POS], COV_P) and np.array_equal(P0[VEL, VEL], COV_V)
    E = euler_rate_matrix(e)
    eul_cov = 4.0 * E @ P0[ATT, ATT] @ E.T
    assert math.sqrt(eul_cov[2, 2]) == pytest.approx(PARAMS["init.heading_std"], rel=1e-12)
    rp_std = math.sqrt(eul_cov[0, 0])
    # accelerometer bias uncertainty over g dominates: 5e-3 / 9.8 = 5e-4 rad
    assert 4e-4 < rp_std < 1e-3
    np.linalg.cholesky(P0)
    assert init.samples_after(t0) == [(t_fix + 0.002, last[1], last[2])]


def test_late_fix_uses_the_attitude_at_its_stamp_and_keeps_the_later_samples():
    init = auto_initializer(PARAMS)
    samples = _still_imu(0.0, 0.0, n=600)
    for s in samples:
        init.push_imu(*s)
    t_fix = samples[500][0]            # a fix older than the newest IMU sample
    init.push_gnss(_fix(t_fix - 0.2, [0.0, 0.0, 0.0]))
    init.push_gnss(_fix(t_fix, [0.0, 5.0, 0.0]))
    t0, nav, _ = init.result()
    assert t0 == t_fix
    assert nav.euler[2] == pytest.approx(math.pi / 2, abs=1e-12)
    after = init.samples_after(t0)
    assert [s[0] for s in after] == [s[0] for s in samples[501:]]


def test_never_still_assumes_level_with_a_large_sigma():
    init = auto_initializer(PARAMS)
    rng = np.random.default_rng(3)
    t = 50.0
    for k in range(300):               # turning all the time: never still
        t = 50.0 + k / 200.0
        init.push_imu(t, tuple(np.array([0.0, 0.0, 0.2]) + 1e-3 * rng.standard_normal(3)),
                      (0.0, 0.0, -9.8))
    assert "levelling: 0.0/1.0 s still" in init.status
    init.push_gnss(_fix(t, [0.0, -6.0, 0.0]))
    t0, nav, P0 = init.result()
    assert "level assumed" in init.status
    E = euler_rate_matrix(nav.euler)
    sig = np.sqrt(np.diag(4.0 * E @ P0[ATT, ATT] @ E.T))
    # plus the gyro bias uncertainty over the 1.5 s the gyros carried the level
    assert sig[0] == pytest.approx(LEVEL_ASSUMED_STD, rel=1e-6)
    assert sig[1] == pytest.approx(LEVEL_ASSUMED_STD, rel=1e-6)
    assert nav.euler[2] == pytest.approx(-math.pi / 2, abs=1e-12)


def test_fix_without_velocity_gets_it_from_a_position_difference():
    init = auto_initializer(PARAMS)
    for s in _still_imu(0.0, 0.0, n=2000, t0=10.0):
        init.push_imu(*s)
    m, n = earth.radii(LLH[0])
    # 8 m/s north-east over 1.2 s of fixes at 5 Hz
    for k in range(7):
        t = 14.0 + 0.2 * k
        d = 8.0 / math.sqrt(2) * (t - 14.0)
        llh = LLH + np.array([d / (m + LLH[2]), d / ((n + LLH[2]) * math.cos(LLH[0])), 0.0])
        init.push_gnss(_fix(t, None, llh))
    t0, nav, P0 = init.result()
    assert t0 == pytest.approx(15.0)
    assert nav.euler[2] == pytest.approx(math.pi / 4, abs=1e-6)
    assert np.allclose(nav.vel_n[:2], [8 / math.sqrt(2)] * 2, rtol=0, atol=1e-6)
    assert np.allclose(P0[VEL, VEL], 2 * COV_P / 1.0 ** 2, rtol=1e-9)


def test_bad_samples_are_refused():
    init = auto_initializer(PARAMS)
    assert init.push_imu(1.0, (0.0, 0.0, 0.0), (0.0, 0.0, -9.8)) == ""
    assert init.push_imu(1.0, (0.0, 0.0, 0.0), (0.0, 0.0, -9.8)) == "duplicate stamp"
    assert init.push_imu(0.5, (0.0, 0.0, 0.0), (0.0, 0.0, -9.8)) == "stamp went backwards"
    assert init.push_imu(2.0, (math.nan, 0.0, 0.0), (0.0, 0.0, -9.8)) == "non-finite value"
    init.push_gnss(GnssEpoch(2.0, np.array([math.nan, 0.0, 0.0]), COV_P))
    assert "waiting for a fix" in init.status


@pytest.fixture(scope="module")
def rest_then_drive():
    return make_drive(duration=50.0, rest=10.0, seed=4)


def test_rest_then_drive_heading_within_1_deg_30_s_after_moving(rest_then_drive):
    d = rest_then_drive
    init = auto_initializer(PARAMS)
    gnss = {int(k): j for j, k in enumerate(d.gnss_idx)}
    filt = None
    heading_err = {}
    for k in range(d.t.size):
        t = float(d.t[k])
        if k in gnss:
            j = gnss[k]
            epoch = (GnssPosition(t, d.gnss_llh[j], COV_P, LEVER_ARM),
                     GnssVelocity(t, d.gnss_vel[j], COV_V, LEVER_ARM))
            for m in epoch:
                (init if filt is None else filt).push(m)
        g, a = tuple(d.gyro[k]), tuple(d.accel[k])
        if filt is None:
            init.push_imu(t, g, a)
            if init.result() is not None:
                t0, nav, P0 = init.result()
                k0 = k
                init_err = wrap_angle(nav.euler - d.truth.euler[np.searchsorted(d.t, t0)])
                filt = new_filter(PARAMS, t0, nav, P0)
                for s in init.samples_after(t0):
                    filt.push_imu(*s)
        else:
            filt.push_imu(t, g, a)
            if k % 20 == 0:
                heading_err[t - d.move_t] = math.degrees(
                    float(wrap_angle(filt.nav.euler[2] - d.truth.euler[k, 2])))
    assert init.status == "ready (heading from the course)"
    t_init = d.t[k0] - d.move_t
    print(f"\ninitialized {t_init:.2f} s after moving; errors at init (deg) "
          f"roll {math.degrees(init_err[0]):.3f} pitch {math.degrees(init_err[1]):.3f} "
          f"yaw {math.degrees(init_err[2]):.3f}")
    late = {s: e for s, e in heading_err.items() if s >= 30.0}
    e30 = heading_err[min(late)]
    print(f"heading error 30 s after moving: {e30:.3f} deg; max after: "
          f"{max(abs(e) for e in late.values()):.3f} deg")
    assert t_init < 5.0                       # 3 m/s reached 3 s after the start
    assert abs(math.degrees(init_err[0])) < 0.2 and abs(math.degrees(init_err[1])) < 0.2
    assert all(abs(e) < 1.0 for e in late.values())
    assert filt.stats.applied["gnss_pos"] > 150


@pytest.mark.parametrize("order", ["velocity first", "position first", "velocity 0.125 s early"])
def test_position_and_velocity_measurements_pair_whichever_comes_first(order):
    # the same epoch as one GnssEpoch, or as two measurements in any order
    results = []
    for how in ("epoch", order):
        init = auto_initializer(PARAMS)
        for s in _still_imu(0.0, 0.0, n=400, t0=10.0):
            init.push_imu(*s)
        vel = np.array([0.0, 5.0, 0.0])
        if how == "epoch":
            init.push_gnss(_fix(12.0, vel))
        else:
            pos = GnssPosition(12.0, LLH, COV_P)
            v = GnssVelocity(11.875 if "early" in how else 12.0, vel, COV_V)
            for m in ((v, pos) if how != "position first" else (pos, v)):
                init.push(m)
        for s in _still_imu(0.0, 0.0, n=10, t0=12.0 + 1 / 200.0):
            init.push_imu(*s)
        t0, nav, P0 = init.result()
        results.append((t0, nav.euler, nav.vel_n))
    (ta, ea, va), (tb, eb, vb) = results
    assert ta == tb == 12.0
    assert ea[2] == pytest.approx(math.pi / 2, abs=1e-12)
    np.testing.assert_allclose(eb, ea, rtol=0, atol=1e-12)
    np.testing.assert_allclose(vb, va, rtol=0, atol=1e-12)


def test_levelling_under_engine_vibration():
    """A car idling: a 30 Hz line of 0.7 deg/s and 0.6 m/s^2 on every axis over the white
    noise. Per sample its specific force strays 1 m/s^2 from the mean; the standstill
    detector's 0.2 s block means do not, so the still period levels (to the accelerometer
    bias's 0.3-0.5 deg, the one thing a level at rest cannot tell from a tilt)."""
    from synthetic_imu import synthetic_imu
    imu = synthetic_imu(seed=4, still=(15.0, 5.0), moving=10.0)
    init = auto_initializer(PARAMS)
    for t, g, a in zip(imu.t, imu.gyro, imu.accel):
        assert init.push_imu(t, tuple(g), tuple(a)) == ""
    assert init.levelled
    roll, pitch = init._level[0], init._level[1]
    assert abs(math.degrees(roll) - 2.0) < 0.8 and abs(math.degrees(pitch) + 1.0) < 0.8


def test_a_fix_takes_the_nearest_velocity_whatever_the_order_of_arrival():
    """GNSS position and velocity of one epoch come on two topics: whichever arrives first,
    the fix is paired with its own velocity, not with the previous epoch's (0.25 s before,
    within VELOCITY_MATCH at 4 Hz), and the initial state is the same."""
    from ins_gnss_fusion.core.measurements import GnssPosition, GnssVelocity
    samples = _still_imu(0.02, -0.03, n=800, noise=0.02)

    def run(order):
        init = auto_initializer(PARAMS)
        for s in samples:
            init.push_imu(*s)
        t = samples[-1][0]
        for k in range(12):
            tk = t + 0.25 * (k + 1)
            v = np.array([1.0 + k, 0.5, 0.0])     # above 3 m/s from the 4th epoch
            fix = _fix(tk, v)
            ms = [GnssPosition(tk, fix.llh, fix.cov_pos_ned),
                  GnssVelocity(tk, v, np.eye(3) * 0.01)]
            for m in (ms if order == "pos first" else ms[::-1]):
                init.push(m)
            init.push_imu(tk, (0.0, 0.0, 0.0), samples[-1][2])
        return init.result()
    a, b = run("pos first"), run("vel first")
    assert a is not None and b is not None and a[0] == b[0]
    assert np.allclose(a[1].vel_n, b[1].vel_n, atol=1e-12)
