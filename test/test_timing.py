"""A recording's timing from its own data (analysis/timing.py), on the realistic consumer car
(data/vehicle_sim.REALISTIC_CAR: IMU stamps 0.2 s late on a clock 250 ppm fast, the receiver's
velocity the backward difference of its 4 Hz fixes) and its cleaner siblings: each quantity is
recovered on its own, and a figure that is not there is not invented."""
import math
from pathlib import Path

import numpy as np
import pytest

from ins_gnss_fusion.analysis.calibration import estimate_time_offset
from ins_gnss_fusion.analysis.timing import (imu_clock, measure_timing, position_velocities,
                                             velocity_time_offset)
from ins_gnss_fusion.app.calibrate import TIME_OFFSET_MAX_STD
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.data import vehicle_sim
from ins_gnss_fusion.data.turin import load_dataset

DATASET = Path(__file__).resolve().parents[1] / "bags" / "turin"


@pytest.fixture(scope="module")
def dataset():
    return load_dataset(DATASET)


@pytest.fixture(scope="module")
def realistic(dataset):
    return vehicle_sim.consumer_car(dataset, seed=0, profile=vehicle_sim.REALISTIC_CAR)


@pytest.fixture(scope="module")
def steady(dataset):
    """The realistic car with a clock that keeps time (the delay alone)."""
    return vehicle_sim.consumer_car(
        dataset, seed=1, profile=vehicle_sim.REALISTIC_CAR.replace(imu_clock_drift_ppm=0.0))


def _gnss(rec):
    m = len(rec.fix_t)
    return {"t": rec.fix_t, "llh": rec.fix_llh, "std_pos_ned": np.tile(rec.fix_std_ned, (m, 1)),
            "status": np.zeros(m, dtype=int), "vel_t": rec.vel_t, "vel_n": rec.vel_ned}


# ------------------------------------------------------------------------ the simulation
def test_the_realistic_car_records_as_its_profile_says(realistic):
    rec, p = realistic, vehicle_sim.REALISTIC_CAR
    # stamps: 0.2 s late at the first sample, 250 ppm fast after it
    lateness = rec.t - rec.t_true
    np.testing.assert_allclose(lateness, 0.2 + 250e-6 * (rec.t_true - rec.t_true[0]),
                               atol=1e-9)
    # the parameters that undo it give the true time of every stamp
    corrected = rec.t + rec.imu_time_offset + rec.imu_time_drift * (rec.t - rec.imu_time_epoch)
    np.testing.assert_allclose(corrected, rec.t_true, atol=1e-9)
    # the velocity is the backward difference of the recorded fixes, stamped at the later
    # (each step on the plane tangent at its own fixes: horizontal, and down = -dh)
    step = np.array([earth.llh_to_ned(b[None], a)[0]
                     for a, b in zip(rec.fix_llh[:-1], rec.fix_llh[1:])])
    np.testing.assert_allclose(rec.vel_t, rec.fix_t[1:])
    np.testing.assert_allclose(rec.vel_ned[:, :2], step[:, :2] / 0.25, atol=2e-4)
    np.testing.assert_allclose(rec.vel_ned[:, 2], -np.diff(rec.fix_llh[:, 2]) / 0.25,
                               atol=1e-9)
    np.testing.assert_allclose(rec.vel_valid_t, rec.fix_t[1:] - 0.125)
    # its error is that of two fixes' white parts over the epoch: about the stated sigma
    rms = np.sqrt(np.mean(rec.vel_error_ned ** 2, axis=0))
    np.testing.assert_allclose(rms, p.gnss_vel_std_ms, rtol=0.15)


def test_the_low_pass_takes_the_vibration_line_out(dataset):
    """A 10 Hz zero-phase low-pass of second order (digital, bilinear: 30 Hz at 100 Hz is
    tan(0.3 pi) / tan(0.1 pi) = 4.2 cut-offs) passed forwards and backwards leaves
    1 / (1 + 4.2^4) = 0.3 % of a 30 Hz line; the gyro scale error scales the true rate."""
    quiet = vehicle_sim.REALISTIC_CAR.replace(repeat_fraction=0.0)
    rec = vehicle_sim.consumer_car(dataset, seed=2, profile=quiet, start=0.0, duration=400.0)
    raw = vehicle_sim.consumer_car(dataset, seed=2, profile=quiet.replace(lowpass_hz=0.0),
                                   start=0.0, duration=400.0)
    tau = rec.t_true - rec.t_true[0]
    basis = np.column_stack([np.sin(2 * np.pi * 30.0 * tau), np.cos(2 * np.pi * 30.0 * tau)])

    def line(x):
        coef, *_ = np.linalg.lstsq(basis, x - x.mean(axis=0), rcond=None)
        return np.hypot(coef[0], coef[1])
    ratio = line(rec.accel) / line(raw.accel)
    assert np.all((ratio > 0.002) & (ratio < 0.005)), ratio
    # below the cut-off the record is untouched: the mean rate over the span agrees
    np.testing.assert_allclose(rec.gyro.mean(axis=0), raw.gyro.mean(axis=0), atol=2e-4)
    # the scale error is in the record: +1 % on z of the true rate (a straight line through
    # the turning samples, the bias in its intercept)
    moving = np.abs(raw.gyro_true_imu[:, 2]) > 0.05
    gain, _ = np.polyfit(raw.gyro_true_imu[moving, 2], raw.gyro[moving, 2], 1)
    assert gain == pytest.approx(1.0 + quiet.gyro_scale_error[2], abs=3e-3)


def test_the_default_car_is_unchanged_by_the_new_figures(dataset):
    """CONSUMER_CAR has no drift, scale error, low-pass or differenced velocity: its stamps
    are the true times plus 0.25 s and its velocity is true at its own stamp."""
    rec = vehicle_sim.consumer_car(dataset, seed=3, duration=20.0)
    np.testing.assert_allclose(rec.t - rec.t_true, 0.25, atol=1e-12)
    np.testing.assert_allclose(rec.vel_t, rec.fix_t - 0.125)
    np.testing.assert_allclose(rec.vel_valid_t, rec.vel_t)
    assert rec.imu_time_drift == 0.0


# ------------------------------------------------------------------------ the timing
def test_the_velocity_is_found_half_an_epoch_early(realistic, dataset):
    rec = realistic
    v = velocity_time_offset(rec.fix_t, rec.fix_llh, rec.vel_t, rec.vel_ned)
    assert v.determined and v.offset == pytest.approx(-0.125, abs=0.01)
    assert v.rms_best < 0.5 * v.rms_at_zero
    # a receiver whose velocity is true at its stamp (the default car, stamped 0.125 s before
    # its fix) is found at 0: the offset is the velocity's own, not the stamps' pattern
    clean = vehicle_sim.consumer_car(dataset, seed=4, duration=600.0)
    v0 = velocity_time_offset(clean.fix_t, clean.fix_llh, clean.vel_t, clean.vel_ned)
    assert abs(v0.offset) < 0.01
    # and determined there (a sharp minimum): calibrate writes 0, which a tune then leaves
    assert v0.determined


def test_a_metre_level_receiver_is_not_found_half_an_epoch_off(dataset):
    # 0.5 m positions at 4 Hz, the velocity true at its stamp, the fix's (as a receiver
    # sends both of one epoch): the positions' differences are noise (about 1.4 m/s), and
    # linear between fixes that noise halves midway, which found the velocity valid 0.125 s
    # early and wrote it; smoothed over an epoch it does not
    rec = vehicle_sim.consumer_car(dataset, seed=5, duration=600.0,
                                   profile=vehicle_sim.CONSUMER_CAR.replace(
                                       gnss_pos_std_m=(0.5, 0.5, 1.0), gnss_vel_lead_s=0.0))
    v = velocity_time_offset(rec.fix_t, rec.fix_llh, rec.vel_t, rec.vel_ned)
    assert v.rms_at_zero > 0.5                   # the differences are noise-dominated
    assert not v.determined, (v.offset, v.rms_at_zero, v.rms_best)
    assert abs(v.offset) < 0.05


def test_position_velocities_are_valid_at_the_fixes(realistic):
    rec = realistic
    t, vel = position_velocities(rec.fix_t, rec.fix_llh)
    true = np.column_stack([np.interp(t, rec.t_true, rec.truth.vel_n[:, j]) for j in range(3)])
    # central differences of 1 cm fixes over 0.5 s: about 2-3 cm/s, no lag
    err = np.sqrt(np.mean((vel[:, :2] - true[:, :2]) ** 2))
    assert err < 0.05


def test_the_course_lead_in_turns_is_not_taken_for_a_time_offset(realistic):
    """On the true stamps the heading increments alone put the IMU 0.1 s late (the reference
    car's course leads its heading in turns); with the lead fitted it is within 0.03 s."""
    rec = realistic
    t_p, v_p = position_velocities(rec.fix_t, rec.fix_llh)
    plain = estimate_time_offset(rec.t_true, rec.gyro, rec.accel, t_p, v_p)
    slip = estimate_time_offset(rec.t_true, rec.gyro, rec.accel, t_p, v_p, sideslip=True)
    assert plain.offset < -0.07
    assert abs(slip.offset) < 0.03
    assert 0.2 < slip.slip < 0.6                     # the reference's ~0.35-0.6 m
    assert slip.gain == pytest.approx(1.0, abs=0.03)  # the 1 % scale error, mounted askew


def test_a_time_offset_the_turns_cannot_tell_has_a_large_sigma(realistic):
    """Turns at one speed: the course's lead ``l omega / v`` and a time offset ``L omega`` are
    one regressor, and the sideslip fit traded the lever for 0.29 s (the synthetic drive's
    IMU is on time); its sigma says so, and calibrate does not write it. The realistic
    car's turns, at changing speeds, tell them apart."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from synthetic_drive import make_drive
    drive = make_drive(duration=70.0, rest=6.0, seed=31)
    k = drive.gnss_idx
    slip = estimate_time_offset(drive.t, drive.gyro, drive.accel, drive.t[k], drive.gnss_vel,
                                sideslip=True)
    plain = estimate_time_offset(drive.t, drive.gyro, drive.accel, drive.t[k],
                                 drive.gnss_vel)
    assert slip.std > 0.2 and abs(slip.offset) > 3.0 * TIME_OFFSET_MAX_STD
    assert abs(plain.offset) < 0.03 and plain.std < 0.05        # no lead to confound
    rec = realistic
    t_p, v_p = position_velocities(rec.fix_t, rec.fix_llh)
    car = estimate_time_offset(rec.t_true, rec.gyro, rec.accel, t_p, v_p, sideslip=True)
    assert car.std < TIME_OFFSET_MAX_STD and abs(car.offset) < 3.0 * car.std + 0.01


def test_the_imu_clock_and_its_drift(realistic, steady):
    c = imu_clock(realistic.t, realistic.gyro, realistic.accel, realistic.fix_t,
                  realistic.fix_llh)
    assert c.drift_determined
    assert c.offset == pytest.approx(realistic.imu_time_offset, abs=0.08)
    assert c.drift == pytest.approx(realistic.imu_time_drift, abs=100e-6)
    # the whole drive's offset: at the last stamp within 0.1 s of the truth
    end = c.offset + c.drift * (realistic.t[-1] - c.epoch)
    true_end = realistic.imu_time_offset + realistic.imu_time_drift * (
        realistic.t[-1] - realistic.imu_time_epoch)
    assert abs(end - true_end) < 0.1
    # a clock that keeps time: no drift claimed beyond the method's floor
    s = imu_clock(steady.t, steady.gyro, steady.accel, steady.fix_t, steady.fix_llh)
    assert s.offset == pytest.approx(-0.2, abs=0.08)
    assert not s.drift_determined or abs(s.drift) < 100e-6


def test_measure_timing_picks_the_positions_for_an_rtk_receiver(realistic):
    timing = measure_timing(realistic.t, realistic.gyro, realistic.accel, _gnss(realistic))
    assert timing.course_source == "positions"
    assert timing.velocity.determined and timing.clock is not None
    # a receiver of metre-level fixes: the course is its velocity, moved to its valid time
    coarse = dict(_gnss(realistic), std_pos_ned=np.full((len(realistic.fix_t), 3), 2.0))
    rng = np.random.default_rng(0)
    coarse["llh"] = realistic.fix_llh + np.column_stack([
        rng.normal(0, 2.0, len(realistic.fix_t)) / 6.4e6,
        rng.normal(0, 2.0, len(realistic.fix_t)) / (6.4e6 * math.cos(realistic.fix_llh[0, 0])),
        rng.normal(0, 3.0, len(realistic.fix_t))])
    t2 = measure_timing(realistic.t, realistic.gyro, realistic.accel, coarse)
    assert t2.course_source == "velocity" and t2.clock is None
    assert any("imu.time_drift: not measured" in n for n in t2.notes)
    # no GNSS at all: nothing
    t3 = measure_timing(realistic.t, realistic.gyro, realistic.accel, {})
    assert t3.course_source == "" and t3.velocity is None and t3.clock is None
