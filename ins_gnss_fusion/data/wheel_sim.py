"""A car's wheel odometry simulated along a true trajectory: speed and yaw rate.

:func:`simulate_wheel` makes, from a :class:`~ins_gnss_fusion.data.synth.Truth` of base_link
(the consumer car's, :func:`~ins_gnss_fusion.data.vehicle_sim.consumer_car`, or the Turin
reference's, :func:`~ins_gnss_fusion.data.synth.truth_from_reference`), what an odometer
at ``lever_m`` (base_link FRD, from the IMU: the rear axle's centre) would report at
``rate_hz``: its true forward speed ``[C_n^b v_n + omega_nb^b x l]_x`` times ``1 +
scale_error`` (a tyre's radius off by that much), plus white noise of ``noise_std_ms``,
quantized to ``quantum_ms``; and the yaw rate ``[omega_nb^b]_z`` with white noise of
``yaw_rate_std_rads``. The rates are the exact ones that make the mechanization follow the
truth (:func:`~ins_gnss_fusion.core.mechanization.inverse_steps`), of the interval ending at
each sample, linearly interpolated to the odometer's stamps (true time plus ``delay_s``, on
whole periods). Seeded: the same seed gives the same record.
"""
import math
from dataclasses import dataclass, replace

import numpy as np

from ..core import earth, mechanization
from ..core.attitude import dcm_from_quat


@dataclass(frozen=True)
class WheelProfile:
    """The figures of a simulated odometer, with their units in their names."""

    rate_hz: float = 50.0
    scale_error: float = 0.01               # -, reads 1 % fast
    quantum_ms: float = 0.01                # m/s, the speed's resolution
    noise_std_ms: float = 0.02              # m/s, white, before the quantization
    yaw_rate_std_rads: float = 0.002        # rad/s, white
    lever_m: tuple = (-1.0, 0.0, 0.3)       # m, base_link FRD, from the IMU
    delay_s: float = 0.0                    # s, stamp - true time

    def replace(self, **changes):
        """A copy with some figures changed."""
        return replace(self, **changes)


#: 50 Hz, 1 % scale error, 1 cm/s quantization, 2 cm/s noise (the module docstring)
CAR_WHEEL = WheelProfile()


@dataclass(frozen=True, eq=False)
class WheelRecording:
    """What :func:`simulate_wheel` made (k samples): stamps, readings, true values.

    ``t`` (k,) s; ``speed`` (k,) m/s as reported; ``yaw_rate`` (k,) rad/s as reported;
    ``true_speed``, ``true_yaw_rate`` (k,) without scale, noise and quantization;
    ``profile``.
    """

    t: np.ndarray
    speed: np.ndarray
    yaw_rate: np.ndarray
    true_speed: np.ndarray
    true_yaw_rate: np.ndarray
    profile: WheelProfile

    def arrays(self):
        """The record as a source's wheel arrays (``t``, ``speed``, ``yaw_rate``)."""
        return {"t": self.t, "speed": self.speed, "yaw_rate": self.yaw_rate}


def body_rates(truth):
    """``omega_nb^b`` (n, 3) of the truth: the interval's exact rate less the frame's."""
    gyro, _ = mechanization.inverse_steps(truth.t, truth.quat, truth.llh, truth.vel_n)
    c_nb = dcm_from_quat(np.asarray(truth.quat))                     # (n, 3, 3) C_n^b
    lat, h = truth.llh[:, 0], truth.llh[:, 2]
    w_in = earth.rate_ie_n(lat) + earth.rate_en_n(lat, h, truth.vel_n)
    return gyro - np.einsum("nij,nj->ni", c_nb, w_in)


def simulate_wheel(truth, profile: WheelProfile = CAR_WHEEL, seed=0) -> WheelRecording:
    """The odometer of ``profile`` along ``truth`` (module docstring)."""
    omega_nb = body_rates(truth)
    c_nb = dcm_from_quat(np.asarray(truth.quat))
    v_b = np.einsum("nij,nj->ni", c_nb, truth.vel_n) + np.cross(
        omega_nb, np.asarray(profile.lever_m, dtype=float))
    rate = float(profile.rate_hz)
    t_true = np.asarray(truth.t, dtype=float)
    k0 = math.ceil((t_true[0] + profile.delay_s) * rate - 1e-6)
    k1 = math.floor((t_true[-1] + profile.delay_s) * rate + 1e-6)
    stamps = np.arange(k0, k1 + 1, dtype=float) / rate
    at = stamps - profile.delay_s
    speed = np.interp(at, t_true, v_b[:, 0])
    yaw_rate = np.interp(at, t_true, omega_nb[:, 2])
    gen = np.random.default_rng(seed)
    noisy = (1.0 + profile.scale_error) * speed + gen.normal(0.0, profile.noise_std_ms,
                                                              len(at))
    quantum = profile.quantum_ms
    reported = np.round(noisy / quantum) * quantum if quantum > 0 else noisy
    reported_rate = yaw_rate + gen.normal(0.0, profile.yaw_rate_std_rads, len(at))
    return WheelRecording(stamps, reported, reported_rate, speed, yaw_rate, profile)
