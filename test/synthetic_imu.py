"""A seeded synthetic IMU record: still, moving, still, with bias, white noise and a vibration line."""
from dataclasses import dataclass

import numpy as np

from ins_gnss_fusion.core.attitude import dcm_from_euler

G = 9.80665


@dataclass(frozen=True)
class SyntheticImu:
    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    moving: np.ndarray        # truth: (n,) bool
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    arw: float
    vrw: float
    f_rest: np.ndarray        # error-free specific force at rest, sensor axes


def synthetic_imu(seed=0, rate=100.0, still=(20.0, 20.0), moving=20.0, arw=np.radians(0.04),
                  vrw=500e-6 * G, vib_hz=30.0, vib_gyro=0.012, vib_accel=0.6, rpy=(2.0, -1.0, 0.0)):
    """Still ``still[0]`` s, moving ``moving`` s, still ``still[1]`` s (FRD, tilted by ``rpy`` deg).

    ``arw`` rad/s/sqrt(Hz), ``vrw`` m/s^2/sqrt(Hz); the vibration line has amplitude
    ``vib_gyro`` rad/s and ``vib_accel`` m/s^2 on every axis, random phases.
    """
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate
    t = 1000.0 + np.arange(int(round((still[0] + moving + still[1]) * rate))) * dt
    tr = t - t[0]
    is_moving = (tr >= still[0]) & (tr < still[0] + moving)
    f_rest = dcm_from_euler(np.radians(rpy)) @ np.array([0.0, 0.0, -G])
    w = 2 * np.pi * tr[:, None]
    motion_gyro = np.array([0.2, 0.15, 0.3]) * np.sin(w * [0.5, 0.3, 0.2])
    motion_accel = np.array([0.8, 0.5, 0.4]) * np.sin(w * [0.7, 0.4, 1.1] + 1.0)
    gyro_bias = np.array([0.003, -0.002, 0.0015])
    accel_bias = np.array([0.05, -0.08, 0.1])
    phase = rng.uniform(0, 2 * np.pi, (2, 3))
    gyro = (np.where(is_moving[:, None], motion_gyro, 0.0) + gyro_bias
            + vib_gyro * np.sin(2 * np.pi * vib_hz * tr[:, None] + phase[0])
            + rng.normal(0.0, arw / np.sqrt(dt), (t.size, 3)))
    accel = (f_rest + np.where(is_moving[:, None], motion_accel, 0.0) + accel_bias
             + vib_accel * np.sin(2 * np.pi * vib_hz * tr[:, None] + phase[1])
             + rng.normal(0.0, vrw / np.sqrt(dt), (t.size, 3)))
    return SyntheticImu(t, gyro, accel, is_moving, gyro_bias, accel_bias, arw, vrw, f_rest)
