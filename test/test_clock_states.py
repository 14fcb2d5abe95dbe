"""The IMU clock's time offset and drift as filter states (``filter.clock_states``): the
GNSS kinds' columns of them against finite differences in time, and a drive whose IMU stamps
are late and drift, where the filter finds the offset, follows the fixes and stamps its
outputs on GNSS time; without the states the same drive is metres off."""
import math

import numpy as np
import pytest

from ins_gnss_fusion import config
from ins_gnss_fusion.app.offline import OfflineInputs, run_offline
from ins_gnss_fusion.core import earth, measurements
from ins_gnss_fusion.core.estimator import NavState, initial_covariance
from ins_gnss_fusion.core.measurements import GnssPosition, GnssVelocity, Linearization
from ins_gnss_fusion.core.state import N_STATES, TIME_OFFSET, StateLayout
from synthetic_drive import LEVER_ARM, POS_STD, VEL_STD, make_drive

#: the drive's IMU stamps: late by this, and running fast by DRIFT (s/s)
LATE, DRIFT = 0.12, 250e-6


@pytest.fixture(scope="module")
def drive():
    return make_drive(duration=90.0, rest=10.0, seed=11)


def _state(t, a=np.array([0.4, -0.3, 0.05]), v0=np.array([8.0, 3.0, -0.2])):
    """A point moving with constant NED acceleration ``a``: (llh, vel) at ``t``."""
    llh0 = np.array([math.radians(45.0), math.radians(7.0), 300.0])
    return earth.ned_to_llh(v0 * t + 0.5 * a * t * t, llh0), v0 + a * t


def test_the_offset_columns_are_the_innovations_of_a_state_later_than_the_fix():
    # the state at filter time tau is of GNSS time tau + e: a fix of time tau (applied there)
    # sees it e later, z = p(tau) - p(tau + e) ~ -v e, and a velocity -a e
    tau, a = 3.0, np.array([0.4, -0.3, 0.05])
    mat_nb = np.eye(3)
    lever = np.zeros(3)
    cols = {}
    for e in (1e-3, -1e-3):
        llh, vel = _state(tau + e)
        lin = Linearization(mat_nb, llh, vel, np.zeros(3), np.eye(3), np.zeros(3), a)
        llh_fix, vel_fix = _state(tau)
        pos = GnssPosition(tau, llh_fix, np.eye(3), lever)
        velm = GnssVelocity(tau, vel_fix, np.eye(3), lever)
        cols[e] = (pos.matrices(lin)[0] / e, velm.matrices(lin)[0] / e,
                   pos.extra_columns(lin)[TIME_OFFSET], velm.extra_columns(lin)[TIME_OFFSET])
    for e, (dz_pos, dz_vel, col_pos, col_vel) in cols.items():
        np.testing.assert_allclose(dz_pos, col_pos, atol=5e-3)     # second order: a e / 2
        np.testing.assert_allclose(dz_vel, col_vel, atol=1e-9)
    # and the antenna's velocity, with the lever arm, in the position column
    llh, vel = _state(tau)
    omega = np.array([0.0, 0.0, 0.3])
    lin = Linearization(mat_nb, llh, vel, omega, np.eye(3), np.zeros(3), a)
    w_in = earth.rate_ie_n(llh[0]) + earth.rate_en_n(llh[0], llh[2], vel)
    v_ant = measurements.antenna_velocity(vel, mat_nb, omega - w_in, LEVER_ARM)
    col = GnssPosition(tau, llh, np.eye(3), LEVER_ARM).extra_columns(lin)[TIME_OFFSET]
    np.testing.assert_allclose(col, -v_ant, rtol=1e-12)


def test_the_layout_orders_the_optional_states():
    layout = StateLayout(("time_offset", "time_drift"))
    assert layout.size == N_STATES + 2 and layout.index("time_offset") == N_STATES
    assert layout.index("wheel_scale") is None and StateLayout().size == N_STATES
    with pytest.raises(ValueError):
        StateLayout(("time_drift", "time_offset"))


def _gnss(d, keep=None):
    out = []
    for j, k in enumerate(d.gnss_idx):
        if keep is not None and not keep(d.t[k] - d.t[0]):
            continue
        t = float(d.t[k])
        out.append(GnssPosition(t, d.gnss_llh[j], np.diag(POS_STD ** 2), LEVER_ARM))
        out.append(GnssVelocity(t, d.gnss_vel[j], np.diag(VEL_STD ** 2), LEVER_ARM))
    return out


def _late_run(d, clock, corrected=False, **values):
    """The drive with its IMU stamps late and drifting (the GNSS on true time), started
    from the truth at the first sample (at its stamp, or at its true time when the
    parameters ``corrected`` the stamps)."""
    params = config.validate({"gnss.lever_arm": LEVER_ARM.tolist(), "aids.zupt": False,
                              "aids.zaru": False, "filter.clock_states": clock, **values})
    t = d.t + LATE + DRIFT * (d.t - d.t[0])
    tr = d.truth
    nav = NavState(tr.quat[0].copy(), tr.llh[0].copy(), tr.vel_n[0].copy(), np.zeros(3),
                   np.zeros(3))
    P0 = initial_covariance(tr.euler[0], np.full(3, 0.01), POS_STD, VEL_STD, params.imu)
    t0 = float(d.t[0] if corrected else t[0])
    inputs = OfflineInputs(params, t, d.gyro, d.accel, _gnss(d), (t0, nav, P0))
    return run_offline(inputs, 10.0)


def _errors(d, sol):
    """Horizontal error (m) of each row against the truth at the row's own time."""
    tr = d.truth
    llh = np.column_stack([np.interp(sol["t"], tr.t, tr.llh[:, i]) for i in range(3)])
    got = np.column_stack([sol["lat"], sol["lon"], sol["h"]])
    return np.linalg.norm(earth.llh_delta_to_ned(got, llh)[:, :2], axis=1)


def test_late_drifting_imu_stamps_are_found_and_the_outputs_are_on_gnss_time(drive):
    d = drive
    # (no adaptive noise: it would hide the timing error in larger GNSS sigmas)
    with_states = _late_run(d, True, **{"filter.adaptive_window": 0.0})
    without = _late_run(d, False, **{"filter.adaptive_window": 0.0})
    rms = {}
    for name, run in (("with", with_states), ("without", without)):
        sol = run.solution
        moving = (sol["t"] - d.t[0]) > 25.0
        rms[name] = float(np.sqrt(np.mean(_errors(d, sol)[moving] ** 2)))
    # the offset to add to each row's IMU stamps (its filter time), true and estimated
    sol, filt_t = with_states.solution, with_states.extras["filter_t"]
    true = -(LATE + DRIFT * (filt_t - LATE - d.t[0]))
    got = sol["t"] - filt_t
    window = ((sol["t"] - d.t[0]) > 30.0) & ((sol["t"] - d.t[0]) < 85.0)
    miss = np.abs(got - true)[window]
    print(f"\nclock offset {got[window][-1] * 1e3:.1f} ms at 85 s (true "
          f"{true[window][-1] * 1e3:.1f} ms), off by {np.median(miss) * 1e3:.1f} ms (median) "
          f"from 30 to 85 s; horizontal RMS while moving {rms['with']:.2f} m with the clock "
          f"states, {rms['without']:.2f} m without")
    assert np.median(miss) < 0.010 and miss.max() < 0.025
    assert rms["with"] < 0.2 and rms["without"] > 2.0 * rms["with"]
    # the rows are on GNSS time and strictly increasing
    assert np.all(np.diff(sol["t"]) > 0.0)


def test_the_stated_offset_and_drift_put_the_stamps_on_gnss_time(drive):
    # what calibrate writes (imu.time_offset, imu.time_drift at imu.time_epoch) undoes the
    # late, drifting stamps without any clock state
    d = drive
    fixed = _late_run(d, False, True, **{"imu.time_offset": -LATE, "imu.time_drift": -DRIFT,
                                         "imu.time_epoch": float(d.t[0] + LATE)})
    err = _errors(d, fixed.solution)
    moving = (fixed.solution["t"] - d.t[0]) > 25.0
    assert float(np.sqrt(np.mean(err[moving] ** 2))) < 0.6
    # the filter's time is GNSS time: the rows fall on the true IMU sample times
    assert np.allclose(fixed.solution["t"], fixed.extras["filter_t"])


def test_the_sigma_point_filter_finds_the_offset_too(drive):
    d = drive
    run = _late_run(d, True, **{"filter.type": "ukf"})
    sol, filt_t = run.solution, run.extras["filter_t"]
    true = -(LATE + DRIFT * (filt_t - LATE - d.t[0]))
    window = ((sol["t"] - d.t[0]) > 30.0) & ((sol["t"] - d.t[0]) < 85.0)
    assert np.median(np.abs(sol["t"] - filt_t - true)[window]) < 0.010
    moving = (sol["t"] - d.t[0]) > 25.0
    assert float(np.sqrt(np.mean(_errors(d, sol)[moving] ** 2))) < 0.2
