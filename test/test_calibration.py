"""Calibration: closed forms, a seeded IMU at rest with bias, noise and a 30 Hz line, time offset and
mounting of a simulated vehicle, and the figures of the real walk recording."""
from pathlib import Path

import numpy as np
import pytest

from ins_gnss_fusion.analysis.calibration import (calibrate, estimate_mounting,
                                                  estimate_time_offset, fit_allan,
                                                  gravity_axis, level_from_specific_force,
                                                  to_parameters)
from ins_gnss_fusion.analysis.nhc_frame import estimate_nhc_frame
from ins_gnss_fusion.analysis.solution_io import COLUMNS
from ins_gnss_fusion.config import BY_NAME
from ins_gnss_fusion.core.attitude import (dcm_from_euler, euler_from_quat, mount_matrix,
                                           quat_from_dcm)
from ins_gnss_fusion.data.imu_csv import read_imu_csv
from ins_gnss_fusion.data.rtklib import read_pos
from synthetic_imu import G, synthetic_imu

WALK = Path(__file__).resolve().parents[1] / "bags" / "walk_0827"


def test_gravity_axis_and_level_closed_form():
    assert gravity_axis([0.1, -0.2, -9.8]) == (2, -1)          # FRD z points down
    assert gravity_axis([0.0, 9.8, 0.3]) == (1, 1)             # y points up
    rpy = np.radians([12.0, -7.0, 40.0])
    f = dcm_from_euler(rpy) @ np.array([0.0, 0.0, -G])
    np.testing.assert_allclose(level_from_specific_force(f), rpy[:2], atol=1e-12)
    roll, pitch = level_from_specific_force([0.0, 0.0, G])       # upside down
    assert abs(roll) == pytest.approx(np.pi) and pitch == pytest.approx(0.0)


def test_seeded_rest_recovers_bias_noise_and_level():
    imu = synthetic_imu(seed=11, still=(30.0, 30.0), moving=20.0)
    cal = calibrate(imu.t, imu.gyro, imu.accel)
    t0 = imu.t[0]
    np.testing.assert_allclose(cal.standstills - t0, [[0.0, 30.0], [50.0, 80.0]], atol=1.0)
    # 57 s at rest, ARW 7e-4 rad/sqrt(s): the mean's sigma is 9e-5 rad/s
    np.testing.assert_allclose(cal.gyro_bias, imu.gyro_bias, atol=3e-4)
    assert cal.gyro_bias_segments.shape == (2, 3)
    f_true = imu.f_rest + imu.accel_bias
    np.testing.assert_allclose(cal.accel_mean, f_true, atol=5e-3)
    assert cal.accel_norm_error == pytest.approx(np.linalg.norm(f_true) - 9.80665, abs=5e-3)
    assert (cal.gravity_axis, cal.gravity_sign) == (2, -1)
    np.testing.assert_allclose([cal.roll, cal.pitch], level_from_specific_force(f_true), atol=1e-3)
    np.testing.assert_allclose(cal.gyro_noise.white, imu.arw, rtol=0.1)
    np.testing.assert_allclose(cal.accel_noise.white, imu.vrw, rtol=0.2)   # the line leaks +10 %
    # white noise only: no bias instability to find, and the report says so
    assert not cal.gyro_noise.bi_determined.any()
    assert any("gyro bias instability x" in note for note in cal.undetermined)
    assert any("no GNSS velocity" in note for note in cal.undetermined)
    assert cal.time_offset is None and cal.mounting is None


def test_allan_fit_white_noise_and_a_bias_that_turns():
    rng = np.random.default_rng(2)
    dt, n = 0.01, 200_000                                       # 2000 s
    white = 1e-3 * rng.normal(size=(n, 3)) / np.sqrt(dt)        # N = 1e-3
    drift = np.cumsum(1e-4 * np.sqrt(dt) * rng.normal(size=(n, 3)), axis=0)   # K = 1e-4
    t = np.arange(n) * dt
    fit = fit_allan(t, white + drift, [[t[0], t[-1]]], tau_min=0.1)
    np.testing.assert_allclose(fit.white, 1e-3, rtol=0.1)
    # white meets rate random walk at tau = sqrt(3) N / K = 17 s: the curve turns there
    assert np.all((fit.bi_tau > 5.0) & (fit.bi_tau < 60.0))
    short = fit_allan(t[:3000], white[:3000], [[t[0], t[2999]]])
    assert not short.bi_determined.any()


def vehicle(late=0.25, mount_deg=(180.0, 0.0, -90.0), seconds=120.0, seed=0):
    """A car weaving at 3-7 m/s: IMU (sensor axes, stamps ``late`` s late) and 4 Hz GNSS."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 0.01)
    w1, w2, w3 = 2 * np.pi * 0.05, 2 * np.pi * 0.23, 2 * np.pi * 0.03
    rate = 0.3 * np.sin(w1 * t) + 0.15 * np.sin(w2 * t + 1.0)
    speed, along = 5.0 + 2.0 * np.sin(w3 * t), 2.0 * w3 * np.cos(w3 * t)
    heading = -0.3 / w1 * np.cos(w1 * t) - 0.15 / w2 * np.cos(w2 * t + 1.0)
    f_b = np.stack([along, speed * rate, np.full(t.size, -G)], axis=-1)
    w_b = np.stack([np.zeros(t.size), np.zeros(t.size), rate], axis=-1)
    mat_sb = dcm_from_euler(np.radians(mount_deg))
    gyro = w_b @ mat_sb.T + rng.normal(0, 0.002, (t.size, 3))
    accel = f_b @ mat_sb.T + rng.normal(0, 0.05, (t.size, 3))
    k = np.arange(0, t.size, 25)
    vel = np.stack([speed[k] * np.cos(heading[k]), speed[k] * np.sin(heading[k]),
                    np.zeros(k.size)], axis=-1) + rng.normal(0, 0.02, (k.size, 3))
    return t + late, gyro, accel, t[k], vel


def test_time_offset_of_late_imu_stamps():
    t, gyro, accel, gnss_t, vel = vehicle(late=0.25)
    off = estimate_time_offset(t, gyro, accel, gnss_t, vel)
    assert off.offset == pytest.approx(-0.25, abs=0.01)
    assert off.correlation > 0.95 and off.gain == pytest.approx(1.0, abs=0.05)
    t, gyro, accel, gnss_t, vel = vehicle(late=-0.1)
    assert estimate_time_offset(t, gyro, accel, gnss_t, vel).offset == pytest.approx(0.1, abs=0.01)


@pytest.mark.parametrize("mount", [(180.0, 0.0, -90.0), (-0.5, -6.4, 5.6), (3.0, 2.0, 135.0)])
def test_mounting_recovered(mount):
    t, gyro, accel, gnss_t, vel = vehicle(late=0.0, mount_deg=mount)
    m = estimate_mounting(t, gyro, accel, gnss_t, vel)
    mat_sb = dcm_from_euler(np.radians(mount))
    angle = np.degrees(np.arccos(np.clip((np.trace(m.mat_bs @ mat_sb) - 1) / 2, -1, 1)))
    assert angle < 1.0
    assert m.yaw_fit > 0.9 and m.scale == pytest.approx(1.0, abs=0.1)


def _nhc_drive(rpy, lever):
    """A car whose rear axle does not slide, with the IMU misaligned by ``rpy`` and ``lever``
    from it: its 10 Hz solution with 0.02 m/s of velocity noise."""
    rng = np.random.default_rng(5)
    m = mount_matrix(np.array(rpy), "frd")                       # body -> vehicle
    t = np.arange(0.0, 600.0, 0.1)
    yaw_rate = 0.25 * np.sin(2.0 * np.pi * t / 40.0) ** 3        # turns and straight parts
    u = 8.0 + 4.0 * np.sin(2.0 * np.pi * t / 170.0)
    h = 40.0 / (2.0 * np.pi) * 0.25 * (np.cos(2.0 * np.pi * t / 40.0) ** 3 / 3.0
                                       - np.cos(2.0 * np.pi * t / 40.0))   # its integral
    w_b = np.column_stack([0 * t, 0 * t, yaw_rate]) @ m          # m^T w_v, row-wise
    l_b = m.T @ np.array([lever, 0.0, 0.0])
    v_b = np.column_stack([u, 0 * u, 0 * u]) @ m - np.cross(w_b, l_b)   # axle at rest sideways
    c_nb = m.T @ dcm_from_euler(np.column_stack([0 * h, 0 * h, h]))     # C_v^b C_n^v
    v_n = np.einsum("nji,nj->ni", c_nb, v_b) + 0.02 * rng.standard_normal((t.size, 3))
    euler = euler_from_quat(quat_from_dcm(c_nb))
    sol = {c: np.zeros(t.size) for c in COLUMNS}
    sol.update({"t": t, "vn": v_n[:, 0], "ve": v_n[:, 1], "vd": v_n[:, 2], "roll": euler[:, 0],
                "pitch": euler[:, 1], "yaw": euler[:, 2], "gnss_on": np.ones(t.size),
                "lat": np.full(t.size, 0.8)})
    return sol


@pytest.mark.parametrize("rpy, lever", [((0.0, -0.018, -0.019), -0.45),
                                         ((0.0, 0.03, 0.02), 0.3)])
def test_nhc_frame_and_lever_recovered(rpy, lever):
    """From the solution's own velocity and attitude: the frame to 1 mrad, the lever to 3 cm,
    and the lever takes out the lateral velocity of the turns."""
    frame = estimate_nhc_frame(_nhc_drive(rpy, lever))
    np.testing.assert_allclose(frame.rpy, rpy, atol=1e-3)
    assert frame.lever[0] == pytest.approx(lever, abs=0.03)
    assert frame.lever[1:].tolist() == [0.0, 0.0]
    assert frame.lateral_rms_lever < 0.5 * frame.lateral_rms


def test_nhc_frame_command_writes_a_parameters_file(tmp_path, capsys):
    from ins_gnss_fusion import cli
    from ins_gnss_fusion.analysis.solution_io import write_solution
    from ins_gnss_fusion.config import load_params_file
    sol = _nhc_drive((0.0, -0.018, -0.019), -0.45)
    write_solution(tmp_path / "solution.csv", sol)
    out = tmp_path / "nhc.yaml"
    assert cli.main(["nhc-frame", str(tmp_path / "solution.csv"), "--out", str(out)]) == 0
    values = load_params_file(out)
    frame = estimate_nhc_frame(sol)
    np.testing.assert_allclose(values["aids.nhc_mount_rpy"], frame.rpy, atol=1e-5)
    np.testing.assert_allclose(values["aids.nhc_lever"], frame.lever, atol=1e-3)
    assert "aids.nhc_lever" in capsys.readouterr().out
    assert cli.main(["nhc-frame", str(tmp_path / "solution.csv"), "--out", str(out)]) == 2
    sol["gnss_on"][:] = 0                                        # nothing GNSS-aided
    write_solution(tmp_path / "off.csv", sol)
    assert cli.main(["nhc-frame", str(tmp_path / "off.csv"), "--out",
                     str(tmp_path / "x.yaml")]) == 2
    assert "no NHC frame" in capsys.readouterr().err
    assert not (tmp_path / "x.yaml").exists()


def test_to_parameters_rotates_to_the_body_and_uses_package_names():
    imu = synthetic_imu(seed=12, still=(20.0, 20.0), moving=10.0)
    cal = calibrate(imu.t, imu.gyro, imu.accel, lat=np.radians(45.0), h=0.0)
    swap = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    params = to_parameters(cal, swap)
    assert set(params) <= set(BY_NAME)
    assert {"imu.gyro_bias", "imu.accel_bias", "imu.gyro_arw", "imu.accel_vrw"} <= set(params)
    assert "imu.gyro_gm_std" not in params                    # not determined: default kept
    np.testing.assert_allclose(params["imu.gyro_bias"], swap @ cal.gyro_bias)
    np.testing.assert_allclose(params["imu.gyro_arw"], cal.gyro_noise.white[[1, 0, 2]])
    # the vertical Earth rate (at 45 deg, 5.2e-5 rad/s) is removed along the up direction
    up = cal.accel_mean / np.linalg.norm(cal.accel_mean)
    raw = np.mean(imu.gyro[np.any([(imu.t >= a) & (imu.t <= b) for a, b in cal.standstills], 0)], 0)
    np.testing.assert_allclose(raw - cal.gyro_bias, 7.292115e-5 * np.sin(np.radians(45)) * up,
                               atol=1e-12)


@pytest.fixture(scope="module")
def walk():
    imu = read_imu_csv(WALK / "imu_1730_sf.csv", {
        "time": {"column": 0}, "gyro": {"columns": [4, 5, 6]},
        "accel": {"columns": [1, 2, 3], "unit": "g"}})
    pos = read_pos(WALK / "gnss_1730_sf.pos")
    cal = calibrate(imu.t, imu.gyro, imu.accel, pos.t, pos.vel_ned, lat=pos.llh[0, 0],
                    h=pos.llh[0, 2])
    return imu, pos, cal


def test_walk_standstills_gravity_and_bias(walk):
    imu, _, cal = walk
    rel = cal.standstills - imu.t[0]
    assert rel[0, 0] == pytest.approx(0.0, abs=0.1) and rel[-1, 1] == pytest.approx(134.27, abs=0.1)
    assert rel[-1, 0] == pytest.approx(114.6, abs=0.5)       # still again from 114.6 s
    assert np.all((rel[:-1, 1] < 10.0))                       # the walk: about 9.4 s to 114.7 s
    # z carries gravity and points up (reads +1.01 g): the sensor is upside down w.r.t. FRD
    assert (cal.gravity_axis, cal.gravity_sign) == (2, 1)
    assert abs(np.degrees(cal.roll)) == pytest.approx(178.3, abs=0.5)
    assert np.degrees(cal.pitch) == pytest.approx(0.10, abs=0.3)
    assert cal.accel_norm_error == pytest.approx(0.117, abs=0.02)     # |f| 1.2 % above g
    np.testing.assert_allclose(np.degrees(cal.gyro_bias), [0.077, -0.140, 0.179], atol=0.02)
    # start (0-3.4 s) and end (114.6-134.3 s) of the recording agree to 0.04 deg/s
    np.testing.assert_allclose(cal.gyro_bias_segments[0], cal.gyro_bias_segments[-1], atol=7e-4)


def test_walk_noise_and_time_offset(walk):
    _, _, cal = walk
    arw = np.degrees(cal.gyro_noise.white)                    # deg/s/sqrt(Hz)
    assert np.all((arw > 0.002) & (arw < 0.02))
    assert arw[2] < arw[0] and arw[2] < arw[1]                # z quieter than x, y
    vrw = cal.accel_noise.white / G * 1e6                     # ug/sqrt(Hz)
    assert np.all((vrw > 140.0) & (vrw < 400.0))              # 2-4 x the datasheet's 70
    assert not cal.gyro_noise.bi_determined.any()             # 20 s at rest is too short
    off = cal.time_offset
    assert off is not None and off.correlation > 0.85
    assert -0.5 < off.offset < -0.2                           # IMU stamps late, not 0 s
    i_zero = np.argmin(np.abs(off.lags))
    assert off.curve[i_zero] < off.correlation - 0.05
