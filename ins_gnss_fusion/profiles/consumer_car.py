"""The fusion parameters a user would give for a simulated car.

The car is that of :mod:`ins_gnss_fusion.data.vehicle_sim`; the parameters are its datasheet
figures, mounting, delay and lever arm.
"""
import math

import numpy as np

from ..data.vehicle_sim import VehicleRecording


def _rotate_density(mat, density):
    """Per-axis figures of independent channels seen on other axes: variances rotated."""
    return np.sqrt((np.asarray(mat) ** 2) @ (np.asarray(density, dtype=float) ** 2))


def profile_parameters(recording: VehicleRecording, axes: str = "base_link") -> dict:
    """The fusion parameters a user would give for this car.

    The names are those of ``ins_gnss_fusion.config``. The IMU figures are the profile's datasheet
    values (not the draws of this recording): white-noise densities, Gauss-Markov and random-walk
    figures, no calibrated bias (``imu.gyro_bias = imu.accel_bias = 0``) and turn-on sigmas of the
    uniform draw, limit / sqrt(3). ``axes='base_link'`` (default) states the per-axis figures on
    the FRD axes of base_link, where the filter works once ``imu.mount_rpy`` has rotated the data
    (variances rotated: ``sqrt(M^2 @ sigma^2)``, as ``analysis.calibration.to_parameters`` does);
    ``axes='sensor'`` gives them on the IMU's own axes. The vibration line is left out of the
    white-noise figures: it averages out in the integrated attitude and velocity. Also
    ``imu_convention`` ('flu', the bag's), ``imu.mount_rpy`` (rad, REP-103), ``imu.time_offset``
    (s, -0.25: added to the IMU stamps), ``gnss.lever_arm`` (m, base_link FRD) and ``gnss.pos_std``
    / ``gnss.vel_std`` (the stated sigmas, for messages without a covariance). Values are lists of
    floats (or a float / str).
    """
    if axes not in ("base_link", "sensor"):
        raise ValueError(f"axes must be 'base_link' or 'sensor', got {axes!r}")
    p = recording.profile
    mat = np.asarray(recording.mount) if axes == "base_link" else np.eye(3)
    model = p.error_model()
    weights = np.abs(mat) / np.abs(mat).sum(axis=1, keepdims=True)

    def rot(v):
        return [float(x) for x in _rotate_density(mat, v)]

    def tau(v):
        return [float(round(x, 9)) for x in weights @ np.asarray(v, dtype=float)]

    sqrt3 = math.sqrt(3.0)
    return {
        "imu_convention": "flu",
        "imu.gyro_arw": rot(model.arw),
        "imu.accel_vrw": rot(model.vrw),
        "imu.gyro_rrw": rot(model.gyro_rrw),
        "imu.accel_rrw": rot(model.accel_rrw),
        "imu.gyro_gm_std": rot(model.gyro_gm_std),
        "imu.gyro_gm_tau": tau(model.gyro_gm_tau),
        "imu.accel_gm_std": rot(model.accel_gm_std),
        "imu.accel_gm_tau": tau(model.accel_gm_tau),
        "imu.gyro_bias": [0.0, 0.0, 0.0],
        "imu.accel_bias": [0.0, 0.0, 0.0],
        "imu.gyro_turn_on_std": rot(p.gyro_bias_max / sqrt3),
        "imu.accel_turn_on_std": rot(p.accel_bias_max / sqrt3),
        "imu.mount_rpy": [float(x) for x in recording.mount_rpy],
        "imu.time_offset": recording.imu_time_offset,
        "gnss.lever_arm": [float(x) for x in recording.lever_arm_b],
        "gnss.pos_std": [float(x) for x in recording.fix_std_ned],
        "gnss.vel_std": [float(x) for x in recording.vel_std_ned],
    }
