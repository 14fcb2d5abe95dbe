"""A 200 Hz IMU synthesized from the 1 Hz reference trajectory (``ref.mat``).

The Turin dataset ships without its raw IMU (``bags/turin/NOTICE.md``). This module makes one
from the reference, in two steps:

1. :func:`truth_from_reference` interpolates the reference to the IMU rate. Latitude,
   longitude (unwrapped) and height go through ``scipy.interpolate.CubicSpline`` (default
   not-a-knot ends), so the positions pass through the reference epochs exactly. The
   velocity is the splines' derivative mapped to NED, ``vn = (M + h) dlat/dt``,
   ``ve = (N + h) cos(lat) dlon/dt``, ``vd = -dh/dt``: it is consistent with the position,
   which ``ref.vel`` is not (NOTICE.md; by how much: see docs/notes/data.md,
   "ins_gnss_fusion.data.synth"). Roll, pitch and the unwrapped yaw go through cubic splines
   too and become quaternions with :func:`ins_gnss_fusion.core.attitude.quat_from_euler`.
2. :func:`synthesize_imu` obtains the error-free rates and specific forces from
   :func:`ins_gnss_fusion.core.mechanization.inverse_steps` (the exact inverse of the
   forward step: integrating them with :func:`~ins_gnss_fusion.core.mechanization.integrate`
   reproduces the truth) and corrupts them with
   :meth:`ins_gnss_fusion.core.imu_model.ImuErrorModel.simulate` (default: the Ekinox
   model, :func:`ins_gnss_fusion.data.turin.ekinox_model`).

The result says what it is: :attr:`ins_gnss_fusion.data.turin.ImuData.synthesized` is True and
:attr:`ins_gnss_fusion.data.turin.ImuData.source` reads e.g. "synthesized from ref.mat at 200 Hz
with the Ekinox error model, seed 0".
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from ins_gnss_fusion.core import earth, mechanization
from ins_gnss_fusion.core.attitude import quat_from_euler, wrap_angle
from ins_gnss_fusion.core.imu_model import ImuErrorModel, ImuErrors
from ins_gnss_fusion.data.turin import ImuData, Reference, ekinox_model

__all__ = ["Truth", "SynthResult", "EKINOX_ERRORS", "truth_from_reference", "synthesize_imu"]

#: The default error model: :func:`ins_gnss_fusion.data.turin.ekinox_model` with the
#: dataset's parameters.
EKINOX_ERRORS = ekinox_model()


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Truth:
    """The true trajectory at the IMU rate, n samples (read-only arrays).

    Attributes
    ----------
    t : ndarray, shape (n,)
        Times ``ref.t[0] + k / rate``, s.
    llh : ndarray, shape (n, 3)
        Latitude, longitude (rad, in (-pi, pi]), ellipsoidal height (m).
    vel_n : ndarray, shape (n, 3)
        NED velocity, m/s, the derivative of ``llh``.
    quat : ndarray, shape (n, 4)
        Attitude quaternion of C_n^b (scalar last).
    euler : ndarray, shape (n, 3)
        Roll, pitch, yaw (rad, ZYX; yaw wrapped to (-pi, pi]), the values ``quat`` was made of.
    """

    t: np.ndarray
    llh: np.ndarray
    vel_n: np.ndarray
    quat: np.ndarray
    euler: np.ndarray

    def state(self, k: int = 0) -> np.ndarray:
        """The mechanization state at sample k.

        ``(q1, q2, q3, q4, lat, lon, h, vn, ve, vd)``.
        """
        return np.concatenate([self.quat[k], self.llh[k], self.vel_n[k]])

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class SynthResult:
    """What :func:`synthesize_imu` made.

    Attributes
    ----------
    imu : ImuData
        The measurements (``synthesized=True``; ``source`` describes them).
    truth : Truth
        The trajectory they were made from.
    errors : ImuErrors or None
        The true error components applied (None when error-free).
    model : ImuErrorModel or None
        The error model used (None when error-free).
    gyro_true, accel_true : ndarray, shape (n, 3)
        The error-free ``omega_ib_b`` (rad/s) and ``f_b`` (m/s^2).
    """

    imu: ImuData
    truth: Truth
    errors: ImuErrors | None
    model: ImuErrorModel | None
    gyro_true: np.ndarray
    accel_true: np.ndarray


def truth_from_reference(ref: Reference, rate: float = 200.0) -> Truth:
    """Interpolate a reference trajectory to ``rate`` (see the module docstring).

    Parameters
    ----------
    ref : Reference
        At least 4 epochs, strictly increasing times.
    rate : float
        Output rate, Hz. Times are ``ref.t[0] + k / rate`` up to ``ref.t[-1]``.

    Returns
    -------
    Truth
    """
    if rate <= 0:
        raise ValueError(f"rate must be positive, got {rate!r}")
    t_ref = np.asarray(ref.t, dtype=float)
    if t_ref.size < 4:
        raise ValueError("truth_from_reference needs at least 4 reference epochs")
    span = t_ref[-1] - t_ref[0]
    n = int(np.floor(span * rate + 1e-6)) + 1
    x_ref = t_ref - t_ref[0]
    x = np.arange(n) / rate
    t = t_ref[0] + x

    def spline(values):
        return CubicSpline(x_ref, np.asarray(values, dtype=float))

    s_lat, s_lon, s_h = spline(ref.lat), spline(np.unwrap(ref.lon)), spline(ref.h)
    lat, lon, h = s_lat(x), s_lon(x), s_h(x)
    m, rn = earth.radii(lat)
    vel_n = np.column_stack([(m + h) * s_lat(x, 1),
                             (rn + h) * np.cos(lat) * s_lon(x, 1),
                             -s_h(x, 1)])
    euler = np.column_stack([spline(ref.roll)(x), spline(ref.pitch)(x),
                             spline(np.unwrap(ref.yaw))(x)])
    quat = quat_from_euler(euler)
    euler[:, 2] = wrap_angle(euler[:, 2])
    llh = np.column_stack([lat, wrap_angle(lon), h])
    return Truth(t=_readonly(t), llh=_readonly(llh), vel_n=_readonly(vel_n),
                 quat=_readonly(quat), euler=_readonly(euler))


def synthesize_imu(ref: Reference, errors: ImuErrorModel | None = EKINOX_ERRORS, seed=0,
                   rate: float = 200.0, *, ref_name: str = "ref.mat") -> SynthResult:
    """Synthesize an IMU record that follows ``ref``.

    Parameters
    ----------
    ref : Reference
        The reference trajectory (``load_reference("bags/turin/ref.mat")``).
    errors : ImuErrorModel or None
        Sensor error model; default the Ekinox model (:data:`EKINOX_ERRORS`); None gives
        the error-free measurements.
    seed : int
        Seed of :meth:`ImuErrorModel.simulate` (ignored when error-free).
    rate : float
        IMU rate, Hz.
    ref_name : str
        How ``source`` names the reference.

    Returns
    -------
    SynthResult
    """
    truth = truth_from_reference(ref, rate)
    gyro_true, accel_true = mechanization.inverse_steps(truth.t, truth.quat, truth.llh,
                                                        truth.vel_n)
    where = f"synthesized from {ref_name} at {rate:g} Hz"
    if errors is None:
        gyro, accel, applied = gyro_true.copy(), accel_true.copy(), None
        source = f"{where}, error-free"
    else:
        gyro, accel, applied = errors.simulate(truth.t, gyro_true, accel_true, seed=seed)
        if errors == EKINOX_ERRORS:
            what = "the Ekinox error model (NaveGo parameters)"
        elif errors == ImuErrorModel.error_free():
            what = "an all-zero error model"
        else:
            what = "a custom error model"
        source = f"{where} with {what}, seed {seed}"
    imu = ImuData(t=truth.t, gyro=_readonly(gyro), accel=_readonly(accel), freq=float(rate),
                  synthesized=True, source=source, sha256=None, original=None)
    return SynthResult(imu=imu, truth=truth, errors=applied, model=errors,
                       gyro_true=_readonly(gyro_true), accel_true=_readonly(accel_true))
