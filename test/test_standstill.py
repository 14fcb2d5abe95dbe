"""Standstill detector: still parts found under a 30 Hz vibration, moving parts not, witness veto,
online equals offline (gaps, stamps going back), any rate from 50 to 1000 Hz."""
import time

import numpy as np
import pytest

from ins_gnss_fusion.core.standstill import (StandstillConfig, StandstillDetector, standstill_mask,
                                              window_statistics)
from synthetic_imu import synthetic_imu


def online(t, gyro, accel, config, speed_t=None, speed=None):
    det = StandstillDetector(config)
    out = np.empty(t.size, dtype=bool)
    k = 0
    for i in range(t.size):
        while speed_t is not None and k < speed_t.size and speed_t[k] <= t[i]:
            det.update_speed(speed_t[k], speed[k])
            k += 1
        out[i] = det.update(t[i], gyro[i], accel[i])
    return out


@pytest.mark.parametrize("rate, vib_hz", [(50.0, 30.0), (100.0, 29.3), (400.0, 30.0),
                                          (1000.0, 31.0)])
def test_still_found_and_moving_not_under_vibration(rate, vib_hz):
    imu = synthetic_imu(seed=3, rate=rate, vib_hz=vib_hz)
    # at rest the gyro sigma is 0.5 deg/s (vibration) + 0.4 deg/s (white at 100 Hz)
    rest = ~imu.moving
    assert 0.005 < np.std(imu.gyro[rest], axis=0).min()
    cfg = StandstillConfig()
    mask = standstill_mask(imu.t, imu.gyro, imu.accel, cfg, causal=False)
    assert not mask[imu.moving].any()
    tr = imu.t - imu.t[0]
    inner = rest & (np.abs(tr - 20.0) > 1.5) & (np.abs(tr - 40.0) > 1.5) & (tr > 1.5)
    assert mask[inner].mean() > 0.99
    causal = standstill_mask(imu.t, imu.gyro, imu.accel, cfg)
    # causal: the answer is the window's up to the block before (a delay of one block)
    assert causal[imu.moving].mean() <= cfg.block / 20.0 + 1e-9
    assert not causal[imu.moving & (tr >= 20.0 + cfg.block)].any()
    assert causal[inner].mean() > 0.99
    # causal decides after the window: nothing within the first window of the record
    assert not causal[tr < cfg.window].any()


def test_online_equals_offline_with_gaps_back_steps_and_witness():
    imu = synthetic_imu(seed=4, rate=200.0)
    t = imu.t.copy()
    keep = np.ones(t.size, dtype=bool)
    keep[5000:5200] = False                  # a 1 s gap
    t[7000] = t[6990]                        # a stamp going back
    t, gyro, accel = t[keep], imu.gyro[keep], imu.accel[keep]
    speed_t = imu.t[0] + np.arange(0.0, 60.0, 0.25)
    speed = np.where((speed_t - imu.t[0] >= 5.0) & (speed_t - imu.t[0] < 8.0), 3.0, 0.0)
    cfg = StandstillConfig()
    offline = standstill_mask(t, gyro, accel, cfg, speed_t=speed_t, speed=speed)
    assert np.array_equal(online(t, gyro, accel, cfg, speed_t, speed), offline)
    tr = t - imu.t[0]
    assert not offline[(tr > 5.0) & (tr < 8.0)].any()          # vetoed by the witness
    assert offline[(tr > 9.0) & (tr < 18.0)].all()
    assert not offline[(tr >= 25.0) & (tr < 26.0)].any()      # after the gap: a new window


def test_smooth_motion_needs_the_witness():
    # a vehicle cruising on a smooth road: the IMU alone looks still
    imu = synthetic_imu(seed=5, moving=0.0, still=(10.0, 10.0))
    mask = standstill_mask(imu.t, imu.gyro, imu.accel, causal=False)
    assert mask[imu.t - imu.t[0] > 2.0].all()
    speed_t = imu.t[0] + np.arange(0.0, 20.0, 0.25)
    vetoed = standstill_mask(imu.t, imu.gyro, imu.accel, speed_t=speed_t,
                             speed=np.full(speed_t.size, 8.0))
    assert not vetoed.any()
    stale = standstill_mask(imu.t, imu.gyro, imu.accel, speed_t=speed_t[:4],
                            speed=np.full(4, 8.0), causal=False)   # stops after 1 s: stale
    assert stale[imu.t - imu.t[0] > 3.0].all()


def test_thresholds_in_physical_units():
    t = np.arange(0.0, 3.0, 0.01)
    gyro = np.zeros((t.size, 3))
    accel = np.tile([0.0, 0.0, -9.80665], (t.size, 1))
    cfg = StandstillConfig(block=0.1, gyro_rate_max=0.02, accel_dev_max=0.15, accel_norm_max=0.5)
    gyro[:, 2] = 0.019
    assert window_statistics(t, gyro, accel, cfg).still(cfg).all()
    gyro[:, 2] = 0.021                                          # a steady 1.2 deg/s turn
    assert not window_statistics(t, gyro, accel, cfg).still(cfg).any()
    gyro[:, 2] = 0.0
    assert window_statistics(t, gyro, accel, cfg, gyro_bias=[0, 0, -0.021]).still(cfg).sum() == 0
    accel[:, 0] = np.where(t % 1.0 < 0.5, 0.14, -0.14)          # +-0.14 m/s^2 about the mean
    assert window_statistics(t, gyro, accel, cfg).still(cfg).all()
    accel[:, 0] = np.where(t % 1.0 < 0.5, 0.16, -0.16)
    assert not window_statistics(t, gyro, accel, cfg).still(cfg).any()
    accel[:, 0] = 0.0
    accel[:, 2] = -10.4                                         # |f| - g = 0.6 m/s^2
    assert not window_statistics(t, gyro, accel, cfg).still(cfg).any()
    off = StandstillConfig(accel_norm_max=None)
    assert window_statistics(t, gyro, accel, off).still(off).all()


def test_per_sample_cost_is_small():
    imu = synthetic_imu(seed=6, rate=1000.0, still=(5.0, 5.0), moving=0.0)
    det = StandstillDetector()
    gyro, accel = imu.gyro.tolist(), imu.accel.tolist()
    start = time.perf_counter()
    for i in range(imu.t.size):
        det.update(imu.t[i], gyro[i], accel[i])
    per_sample = (time.perf_counter() - start) / imu.t.size
    assert per_sample < 50e-6          # about 3 us here; 1000 Hz leaves 1 ms a sample


def test_config_validation():
    with pytest.raises(ValueError):
        StandstillConfig(window=0.05, block=0.1)
    with pytest.raises(ValueError):
        StandstillConfig(gyro_rate_max=0.0)
    assert StandstillConfig(window=1.0, block=0.1).blocks == 10
    assert StandstillConfig().blocks == 5


def test_the_next_decision_and_the_witness_veto_looked_ahead():
    """What the offline blocks read ahead: the stamp of the next decision, and until when
    the speed witness vetoes (the next speed given, or its timeout), the queue untouched."""
    cfg = StandstillConfig(block=0.2, speed_timeout=1.0, speed_max=0.2)
    det = StandstillDetector(cfg)
    assert det.next_decision() is None
    for t in (10.0, 10.05, 10.25):               # the second block opens at 10.25
        det.update(t, (0.0, 0.0, 0.0), (0.0, 0.0, 9.8))
    assert det.next_decision() == pytest.approx(10.4)
    assert det.witness_vetoes_until(10.3) is None            # no speed yet
    det.update_speed(10.3, 5.0)
    det.update_speed(10.9, 0.1)
    assert det.witness_vetoes_until(10.3) == 10.9             # until the slow one takes over
    assert det.witness_vetoes_until(10.95) is None            # the slow one vetoes nothing
    det2 = StandstillDetector(cfg)
    det2.update_speed(10.3, 5.0)
    assert det2.witness_vetoes_until(10.5) == pytest.approx(11.3)   # its timeout
    assert det2.witness_vetoes_until(11.4) is None
    assert len(det._speeds) == 2 and len(det2._speeds) == 1
