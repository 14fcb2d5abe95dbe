"""Wheel odometry as measurement kinds (core/odometry.py): the Jacobians, including the
scale factor state's column, against finite differences through the filter's own
injection; the scale state in the layout and its prior; the engine's wheel inputs (the time
offset, refused when disabled, counted and judged per kind)."""
import math

import numpy as np
import pytest

from ins_gnss_fusion import config
from ins_gnss_fusion.core.attitude import mount_matrix, quat_from_euler
from ins_gnss_fusion.core.error_state import FilterConfig, WheelScaleState
from ins_gnss_fusion.core.error_state_ekf import ErrorStateEkf
from ins_gnss_fusion.core.estimator import NavState
from ins_gnss_fusion.core.odometry import WheelSpeed, WheelYawRate
from ins_gnss_fusion.core.state import N_STATES, WHEEL_SCALE, StateLayout
from ins_gnss_fusion.fusion import FusionEngine
from ins_gnss_fusion.health import JUDGED

NAV = NavState(quat_from_euler(np.array([0.1, -0.2, 2.0])), np.array([0.8, 0.13, 250.0]),
               np.array([8.0, -5.0, 0.4]), np.array([1e-3, -2e-3, 5e-4]), np.zeros(3))
MOUNT = mount_matrix([0.01, -0.02, 0.03], "frd")


def _filter(scale=0.012, clock=False):
    from ins_gnss_fusion.core.error_state import ClockStates
    cfg = FilterConfig(config.validate().imu, wheel_scale=WheelScaleState(scale=scale),
                       clock=ClockStates() if clock else None)
    n = cfg.layout.size
    ekf = ErrorStateEkf(cfg, 0.0, NAV, np.eye(N_STATES) * 1e-6)
    ekf._rate = (0.05, -0.02, 0.3)
    return ekf, n


def _jacobians(m, clock=False):
    """H of ``m`` over the whole layout and its finite differences (z = y - h(x))."""
    ekf, n = _filter(clock=clock)
    lin = ekf.linearization()
    z0, H, _ = ekf._linearized(m, m.matrices(lin), lin)[1:4]
    num = np.zeros_like(H)
    step = 1e-6
    for i in range(n):
        e, _ = _filter(clock=clock)
        dx = np.zeros(n)
        dx[i] = step
        e._inject(dx)
        e._rate = tuple(np.add(ekf._rate, ekf._bg) - e._bg)
        z1 = m.matrices(e.linearization())[0]
        num[:, i] = (z0 - z1) / step
    return H, num


@pytest.mark.parametrize("case", ["plain", "mounted", "lever", "yaw_rate", "clock"])
def test_wheel_jacobians_match_finite_differences(case):
    m = {"plain": WheelSpeed(0.0, 9.0, 0.05),
         "mounted": WheelSpeed(0.0, 9.0, 0.05, MOUNT),
         "lever": WheelSpeed(0.0, 9.0, 0.05, MOUNT, np.array([-1.2, 0.3, 0.5])),
         "clock": WheelSpeed(0.0, 9.0, 0.05, MOUNT, np.array([-1.2, 0.3, 0.5])),
         "yaw_rate": WheelYawRate(0.0, 0.28, 0.01, MOUNT)}[case]
    H, num = _jacobians(m, clock=case == "clock")
    assert np.allclose(H, num, atol=2e-5 * max(1.0, np.abs(H).max())), np.abs(H - num).max()
    # the columns that must be there are: attitude, velocity, and the scale for the speed
    assert np.abs(H[0, 0:3]).max() > 1.0 and np.abs(H[0, 6:9]).max() > 0.5 \
        if case != "yaw_rate" else np.abs(H[0, 9:12]).max() > 0.5
    layout = _filter(clock=case == "clock")[0].layout
    k = layout.index(WHEEL_SCALE)
    if case == "yaw_rate":
        assert H[0, k] == 0.0
    else:
        assert abs(H[0, k]) > 5.0          # the predicted speed before the scale (-7.6 m/s)


def test_the_lever_arm_adds_the_turn_rate_times_its_length():
    # a right turn (0.3 rad/s about down) with the odometer 1.2 m behind the IMU: no change
    # forward; a wheel 1 m to the left of it, on the outside of the turn, 0.3 m/s faster
    ekf, _ = _filter(scale=0.0)
    lin = ekf.linearization()
    v_fwd = WheelSpeed(0.0, 0.0, 0.05)._forward(lin)[0]
    behind = WheelSpeed(0.0, 0.0, 0.05, lever_b=np.array([-1.2, 0.0, 0.0]))._forward(lin)[0]
    left = WheelSpeed(0.0, 0.0, 0.05, lever_b=np.array([0.0, -1.0, 0.0]))._forward(lin)[0]
    assert behind == pytest.approx(v_fwd, abs=1e-4)
    assert left - v_fwd == pytest.approx(0.3, abs=1e-4)


def test_the_scale_state_follows_the_clock_states_and_takes_its_prior():
    assert StateLayout(("time_offset", "time_drift", "wheel_scale")).index(WHEEL_SCALE) == 23
    with pytest.raises(ValueError):
        StateLayout(("wheel_scale", "time_offset"))
    ekf, n = _filter(scale=0.012)
    assert n == 22 and ekf.layout.index(WHEEL_SCALE) == 21
    assert ekf.covariance[21, 21] == pytest.approx(0.02 ** 2)
    assert ekf.wheel_scale == 0.012
    # the prior mean scales the prediction: a speed read 1.2 % high has no innovation
    lin = ekf.linearization()
    m = WheelSpeed(0.0, 0.0, 0.05)
    true_forward = m._forward(lin)[0]
    z = WheelSpeed(0.0, 1.012 * true_forward, 0.05).matrices(lin)[0]
    assert abs(z[0]) < 1e-9
    with pytest.raises(ValueError):
        WheelScaleState(scale_std=0.0)


def test_an_update_estimates_the_scale_and_a_rewind_restores_it():
    ekf, _ = _filter(scale=0.0)
    lin = ekf.linearization()
    forward = WheelSpeed(0.0, 0.0, 0.05)._forward(lin)[0]
    snap = ekf.snapshot()
    # the velocity is known to 1 mm/s: a speed read 1 % high is the scale's
    ekf.update([WheelSpeed(0.0, 1.01 * forward, 0.01)])
    assert ekf.wheel_scale == pytest.approx(0.01, rel=0.1)
    ekf.restore(snap)
    assert ekf.wheel_scale == 0.0


def test_bad_wheel_samples_are_refused_with_a_reason():
    assert WheelSpeed(math.nan, 1.0, 0.05).validate() == "non-finite stamp"
    assert WheelSpeed(0.0, math.inf, 0.05).validate() == "non-finite speed"
    assert WheelSpeed(0.0, 150.0, 0.05).validate() == "speed out of range"
    assert WheelSpeed(0.0, 1.0, 0.0).validate()
    assert WheelYawRate(0.0, math.nan, 0.01).validate()
    assert WheelSpeed(0.0, -3.0, 0.05).validate() == ""      # reversing


def test_the_engine_moves_wheel_stamps_and_refuses_them_when_disabled():
    on = FusionEngine(config.validate({"wheel.enabled": True, "wheel.time_offset": -0.1,
                                       "wheel.yaw_rate": True}))
    ms = on.wheel_measurements(10.0, 5.0, 0.1)
    assert [m.kind for m in ms] == ["wheel_speed", "wheel_yaw_rate"]
    held = []
    on._window.push = lambda t, prio, m, on_clock=False: held.append(m)
    for m in ms:
        on.push(m)
    assert [m.t for m in held] == [pytest.approx(9.9)] * 2
    off = FusionEngine(config.validate())
    assert len(off.wheel_measurements(10.0, 5.0, 0.1)) == 1     # no yaw rate unless asked
    off.push(off.wheel_measurements(10.0, 5.0)[0])
    assert off.counts == {"wheel odometry not used (wheel.enabled false)": 1}
    # the scale state is in the filter only when the wheel speed is used
    assert config.validate({"wheel.enabled": True}).filter.estimator.layout.index(WHEEL_SCALE)
    assert config.validate().filter.estimator.layout.index(WHEEL_SCALE) is None
    assert "wheel_speed" in JUDGED


def test_the_simulated_odometer_reads_the_true_forward_speed_scaled_and_quantized():
    from ins_gnss_fusion.data.synth import Truth
    from ins_gnss_fusion.data.wheel_sim import WheelProfile, simulate_wheel
    # a car heading north-east at 10 m/s, turning at 0.2 rad/s about down, for 4 s at 100 Hz
    t = np.arange(0.0, 4.0 + 1e-9, 0.01)
    yaw = 0.8 + 0.2 * t
    vel = np.column_stack([10.0 * np.cos(yaw), 10.0 * np.sin(yaw), np.zeros_like(t)])
    llh = np.column_stack([0.8 + np.cumsum(vel[:, 0]) * 0.01 / 6.37e6,
                           0.1 + np.cumsum(vel[:, 1]) * 0.01 / (6.39e6 * math.cos(0.8)),
                           np.full_like(t, 250.0)])
    euler = np.column_stack([np.zeros_like(t), np.zeros_like(t), yaw])
    truth = Truth(t, llh, vel, quat_from_euler(euler), euler)
    profile = WheelProfile(rate_hz=50.0, scale_error=0.01, quantum_ms=0.01, noise_std_ms=0.0,
                           yaw_rate_std_rads=0.0, lever_m=(-1.0, -0.8, 0.0))
    rec = simulate_wheel(truth, profile)
    inner = slice(5, -5)
    assert np.allclose(np.diff(rec.t), 0.02)
    # forward speed 10 m/s, plus the lever's share: 0.8 m to the left, outside the turn
    assert np.allclose(rec.true_speed[inner], 10.0 + 0.2 * 0.8, atol=5e-3)
    assert np.allclose(rec.true_yaw_rate[inner], 0.2, atol=1e-3)
    assert np.allclose(rec.speed[inner], 1.01 * rec.true_speed[inner], atol=0.005 + 1e-9)
    assert np.allclose(np.round(rec.speed / 0.01) * 0.01, rec.speed)
    noisy = simulate_wheel(truth, profile.replace(noise_std_ms=0.02), seed=4)
    assert 0.012 < np.std(noisy.speed[inner] - rec.speed[inner]) < 0.03
    assert np.array_equal(noisy.speed, simulate_wheel(truth, noisy.profile, seed=4).speed)
