"""A consumer car simulated along the Turin drive: askew roof MEMS IMU, RTK GNSS.

:func:`consumer_car` makes, from the Turin reference trajectory (``ref.mat``), what a
consumer MEMS IMU on a car roof and an RTK receiver would have recorded, as described by a
:class:`VehicleProfile` (default :data:`CONSUMER_CAR`);
:func:`ins_gnss_fusion.data.vehicle_bag.write_profile_bag` writes it as a bag of the
contract with the mounting on ``/tf_static``, and
:func:`ins_gnss_fusion.profiles.consumer_car.profile_parameters` gives the fusion parameters a
user would set for this car. Everything is seeded: the same ``seed`` gives the same
recording, bit for bit.

The truth
---------
``base_link`` follows the reference: :func:`ins_gnss_fusion.data.synth.truth_from_reference`
at the IMU rate (100 Hz), and its exact error-free rate ``omega_ib`` and specific force per
sample interval from :func:`ins_gnss_fusion.core.mechanization.inverse_steps` (FRD). The IMU
sits at the origin of ``base_link``; the GNSS antenna at ``lever_arm_m`` in base_link FRD
(default the Turin lever arm, :data:`ins_gnss_fusion.data.turin.TURIN_LEVER_ARM`).

The IMU (sensor frame ``imu_link``)
-----------------------------------
* **Mounting**: ``mount_rpy_deg`` = (roll, pitch, yaw) of ``imu_link`` in ``base_link``
  (REP-103, FLU, as on ``/tf_static``: ``v_base = R v_imu``, ``R = Rz(yaw) Ry(pitch)
  Rx(roll)``). With ``M = frames.mount_matrix(rpy, 'flu')`` (IMU FRD -> base_link FRD) the
  error-free sensor data are ``u = M^T v`` of the vehicle's FRD ``v``.
* **Errors** (sensor axes, :meth:`ins_gnss_fusion.core.imu_model.ImuErrorModel.simulate`):
  white noise of densities ``gyro_arw_dps_rthz`` and ``accel_vrw_ug_rthz`` (each sample the
  mean over its interval, ``sigma = density * sqrt(rate)``); a turn-on constant bias drawn
  once, **uniformly** in ``+-gyro_bias_max_dps`` / ``+-accel_bias_max_mg`` per axis (so its
  standard deviation is the limit / sqrt(3)); plus a small first-order Gauss-Markov bias
  (``*_gm_std``, ``*_gm_tau_s``, stationary) and a small random walk (``*_rrw``, zero at the
  first sample).
* **Vibration** (the engine): a line at ``vibration_hz`` (30 Hz), amplitude
  ``vibration_gyro_dps`` on each gyro and ``vibration_accel_ms2`` on each accelerometer, with
  a random phase per axis. With ``vibration_sampling = 'mean'`` (the default) each sample
  holds the **mean of the continuous sinusoid over its 10 ms interval**, as an IMU's
  integrating front end delivers it (and as the package reads a sample: the mean over
  ``(t[k-1], t[k]]``): the recorded line has the amplitude ``A sinc(f dt) = 0.858 A`` and lags
  by half a sample. ``'point'`` samples the sinusoid at the sample times instead
  (amplitude ``A``). 30 Hz is below the 50 Hz Nyquist frequency of 100 Hz sampling, so the
  line appears at 30 Hz in the record (it does not alias; a 70 Hz line would fold to 30 Hz).
  The vibration is a sensor disturbance, not motion: the truth does not contain it.
* **Scale factor**: ``gyro_scale_error`` (a fraction per sensor axis, 0 by default) scales
  the true rate before the errors are added.
* **Stamps**: ``stamp = true time + imu_delay_s + imu_clock_drift_ppm * 1e-6 * (true time
  - first true time)`` (0.25 s late, no drift by default; ``imu.time_offset = -0.25``
  corrects it; with a drift, :attr:`VehicleRecording.imu_time_drift` and ``imu_time_epoch``
  are the ``imu.time_drift`` and ``imu.time_epoch`` that correct it).
* **Repeated samples**: a fraction ``repeat_fraction`` (2 %) of the samples, chosen from the
  seed (never the first), carry the previous recorded sample's values with their own new
  stamp (a logger's sample-and-hold: the true sample of that instant is lost; runs of
  repeats hold the last fresh value).
* **Low-pass**: with ``lowpass_hz`` > 0 the recorded rate and specific force (repeats
  included) go through a second-order Butterworth low-pass forwards and backwards (zero
  phase, as loggers' converters apply; off by default).

The GNSS (RTK)
--------------
Fixes at ``gnss_rate_hz`` (4 Hz) on whole quarter seconds of the time base, of the antenna
position, with the stated one-sigma ``gnss_pos_std_m`` (N, E, D: 1, 1, 2 cm) in their
covariance. The actual error per axis is a first-order Gauss-Markov process (stationary,
correlation time ``gnss_pos_gm_tau_s`` = 20 s, standard deviation ``gnss_pos_gm_share`` = 0.8
of the stated sigma) plus white noise (the rest: 0.6 of it), so that the total standard
deviation is the stated sigma: consistent on average, correlated in time as RTK is. The
velocity depends on ``gnss_vel_model``:

* ``'true'`` (the default): the antenna's velocity (NED, including the lever-arm term
  ``C_b^n (omega_nb x l)``) with white errors of ``gnss_vel_std_ms`` (3, 3, 5 cm/s), its
  covariance says so, stamped ``gnss_vel_lead_s`` = 0.125 s **before** its position epoch
  and true at its own stamp;
* ``'difference'``: as RTKLIB makes it from a receiver's positions, the backward difference
  of two consecutive recorded fixes (their errors included) stamped at the later fix: valid
  half an epoch **before** its stamp (``gnss.vel_time_offset = -0.125`` at 4 Hz), with the
  stated sigma ``gnss_vel_std_ms``.

:data:`REALISTIC_CAR` is the consumer car as a real one records it (the drive of issue 24):
IMU stamps 0.2 s late on a clock 250 ppm fast, 1 % gyro scale error, a 10 Hz zero-phase
low-pass, 2 % repeats, 30 Hz vibration, and the receiver's velocity the backward difference
of its positions.

Units: :class:`VehicleProfile` holds the datasheet figures in the units of their names
(deg, deg/s, ug, mg, ...); its properties give SI (rad, rad/s, m/s^2) for the code.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.signal import butter, filtfilt, lfilter

from ..core import earth, mechanization
from ..core.attitude import dcm_from_quat
from ..core.imu_model import ImuErrorModel, ImuErrors
from ..frames import mount_matrix
from .synth import Truth, truth_from_reference
from .turin import TURIN_LEVER_ARM

#: Standard gravity for ug / mg, m/s^2.
G0 = 9.80665
_DEG = math.pi / 180.0
_UG = 1e-6 * G0
_MG = 1e-3 * G0
#: child streams of the seed, in this order (one per random component)
_STREAMS = ("imu_errors", "turn_on", "vibration", "repeats", "gnss_pos_gm", "gnss_pos_white",
            "gnss_vel")


def _vec3(value) -> tuple:
    value = tuple(float(v) for v in np.broadcast_to(np.asarray(value, dtype=float), (3,)))
    return value


@dataclass(frozen=True)
class VehicleProfile:
    """The figures of a simulated vehicle, with their units in their names.

    The model is described in the module docstring. Per-axis figures are (x, y, z) of the IMU's own
    FRD axes; GNSS figures are N, E, D.
    """

    name: str = "consumer_car"
    # --- IMU
    imu_rate_hz: float = 100.0
    gyro_arw_dps_rthz: tuple = (0.04, 0.04, 0.007)        # deg/s/sqrt(Hz)
    accel_vrw_ug_rthz: tuple = (300.0, 450.0, 750.0)      # ug/sqrt(Hz)
    gyro_bias_max_dps: tuple = (0.17, 0.17, 0.17)         # deg/s, turn-on, uniform in +-
    accel_bias_max_mg: tuple = (14.0, 14.0, 14.0)         # mg, turn-on, uniform in +-
    gyro_gm_std_dps: tuple = (0.01, 0.01, 0.01)           # deg/s (about 36 deg/h)
    gyro_gm_tau_s: tuple = (100.0, 100.0, 100.0)          # s
    accel_gm_std_mg: tuple = (0.1, 0.1, 0.1)              # mg
    accel_gm_tau_s: tuple = (100.0, 100.0, 100.0)         # s
    gyro_rrw_dps_rts: tuple = (5e-4, 5e-4, 5e-4)          # deg/s/sqrt(s)
    accel_rrw_ug_rts: tuple = (10.0, 10.0, 10.0)          # ug/sqrt(s)
    vibration_hz: float = 30.0                            # Hz
    vibration_gyro_dps: float = 0.7                       # deg/s amplitude, each axis
    vibration_accel_ms2: float = 0.6                      # m/s^2 amplitude, each axis
    vibration_sampling: str = "mean"                      # 'mean' over each sample, 'point'
    mount_rpy_deg: tuple = (-0.5, -6.4, 5.6)              # deg, imu_link in base_link (FLU)
    imu_delay_s: float = 0.25                             # s, stamp - true time
    imu_clock_drift_ppm: float = 0.0                      # ppm, the stamps' clock rate error
    gyro_scale_error: tuple = (0.0, 0.0, 0.0)             # -, fraction per sensor axis
    repeat_fraction: float = 0.02                         # share of sample-and-hold repeats
    lowpass_hz: float = 0.0                               # Hz, zero-phase low-pass (0: off)
    # --- GNSS
    gnss_rate_hz: float = 4.0                             # Hz
    gnss_pos_std_m: tuple = (0.01, 0.01, 0.02)            # m, stated one-sigma N, E, D
    gnss_pos_gm_share: float = 0.8                        # -, Gauss-Markov share of the sigma
    gnss_pos_gm_tau_s: float = 20.0                       # s
    gnss_vel_std_ms: tuple = (0.03, 0.03, 0.05)           # m/s, one-sigma N, E, D
    gnss_vel_lead_s: float = 0.125                        # s, velocity stamp before its fix
    gnss_vel_model: str = "true"                          # 'true' or 'difference'
    lever_arm_m: tuple = tuple(TURIN_LEVER_ARM)           # m, antenna in base_link FRD

    def __post_init__(self):
        for f in dataclasses.fields(self):
            if f.type == "tuple":
                object.__setattr__(self, f.name, _vec3(getattr(self, f.name)))
        positive = ("imu_rate_hz", "gnss_rate_hz", "gnss_pos_gm_tau_s")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"VehicleProfile.{name} must be positive")
        if not 0.0 <= self.repeat_fraction < 1.0:
            raise ValueError("VehicleProfile.repeat_fraction must lie in [0, 1)")
        if not 0.0 <= self.gnss_pos_gm_share <= 1.0:
            raise ValueError("VehicleProfile.gnss_pos_gm_share must lie in [0, 1]")
        if self.gnss_vel_model not in ("true", "difference"):
            raise ValueError("VehicleProfile.gnss_vel_model must be 'true' or 'difference'")
        if not 0.0 <= self.lowpass_hz < self.imu_rate_hz / 2.0:
            raise ValueError("VehicleProfile.lowpass_hz must lie in [0, imu_rate_hz / 2)")
        if not abs(self.imu_clock_drift_ppm) < 1e4:
            raise ValueError("VehicleProfile.imu_clock_drift_ppm must be below 1e4 in size")
        if self.vibration_sampling not in ("mean", "point"):
            raise ValueError("VehicleProfile.vibration_sampling must be 'mean' or 'point'")
        if not 0.0 <= self.gnss_vel_lead_s < 1.0 / self.gnss_rate_hz + 1e-12:
            raise ValueError("VehicleProfile.gnss_vel_lead_s must lie in [0, 1/gnss_rate_hz]")

    # ---------------------------------------------------------------------- SI figures
    @property
    def gyro_arw(self) -> np.ndarray:
        """rad/s/sqrt(Hz), sensor axes."""
        return np.array(self.gyro_arw_dps_rthz) * _DEG

    @property
    def accel_vrw(self) -> np.ndarray:
        """m/s^2/sqrt(Hz), sensor axes."""
        return np.array(self.accel_vrw_ug_rthz) * _UG

    @property
    def gyro_bias_max(self) -> np.ndarray:
        """rad/s: the turn-on bias is uniform in +- this."""
        return np.array(self.gyro_bias_max_dps) * _DEG

    @property
    def accel_bias_max(self) -> np.ndarray:
        """m/s^2: the turn-on bias is uniform in +- this."""
        return np.array(self.accel_bias_max_mg) * _MG

    @property
    def mount_rpy(self) -> np.ndarray:
        """rad: imu_link's roll, pitch, yaw in base_link (REP-103, FLU)."""
        return np.array(self.mount_rpy_deg) * _DEG

    @property
    def vibration_gyro(self) -> float:
        """rad/s amplitude."""
        return self.vibration_gyro_dps * _DEG

    def error_model(self, gyro_bias=0.0, accel_bias=0.0) -> ImuErrorModel:
        """The sensor-axes :class:`ImuErrorModel` with the given constant biases (SI).

        It has no turn-on draw of its own (the profile draws it uniformly).
        """
        return ImuErrorModel(
            gyro_bias=gyro_bias, accel_bias=accel_bias, arw=self.gyro_arw, vrw=self.accel_vrw,
            gyro_rrw=np.array(self.gyro_rrw_dps_rts) * _DEG,
            accel_rrw=np.array(self.accel_rrw_ug_rts) * _UG,
            gyro_gm_std=np.array(self.gyro_gm_std_dps) * _DEG, gyro_gm_tau=self.gyro_gm_tau_s,
            accel_gm_std=np.array(self.accel_gm_std_mg) * _MG, accel_gm_tau=self.accel_gm_tau_s)

    def replace(self, **changes) -> VehicleProfile:
        """A copy with some figures changed."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict:
        """The figures as plain values keyed by their unit-suffixed names (for JSON)."""
        return {f.name: (list(v) if isinstance(v, tuple) else v)
                for f in dataclasses.fields(self) for v in [getattr(self, f.name)]}


#: The consumer car: MEMS IMU on the roof, mounted askew, RTK receiver (module docstring).
CONSUMER_CAR = VehicleProfile()

#: The consumer car as a real one records it (module docstring): late, drifting stamps, a
#: gyro scale error, a logger's low-pass and the receiver's velocity made from its positions
#: (its stated sigma that of the difference of two 1 cm fixes' white parts).
REALISTIC_CAR = CONSUMER_CAR.replace(
    name="realistic_car", imu_delay_s=0.2, imu_clock_drift_ppm=250.0,
    gyro_scale_error=(0.01, -0.008, 0.01), lowpass_hz=10.0, repeat_fraction=0.02,
    gnss_vel_model="difference", gnss_vel_std_ms=(0.035, 0.035, 0.07))


@dataclass(frozen=True, eq=False)
class VehicleRecording:
    """What :func:`consumer_car` made (n IMU samples, m fixes, k velocities).

    The recorded data
    -----------------
    t : (n,) IMU stamps, s (true time + ``imu_delay`` + the clock's drift).
    gyro, accel : (n, 3) the IMU's record as stamped: rad/s, m/s^2, **sensor axes** (FRD of
        ``imu_link``), errors, vibration and repeats included.
    fix_t : (m,) fix stamps, s (true). fix_llh : (m, 3) antenna lat, lon (rad), h (m).
    fix_std_ned : (3,) stated one-sigma, m.
    vel_t : (k,) velocity stamps (``fix_t - gnss_vel_lead_s``; for 'difference' the fixes'
        stamps but the first). vel_ned : (k, 3) antenna NED velocity, m/s. vel_std_ned :
        (3,) stated one-sigma, m/s. vel_valid_t : (k,) when each velocity is true
        (``vel_t``; half an epoch earlier for 'difference').

    The truth and the true values
    -----------------------------
    truth : Truth of base_link at the IMU's true sample times ``t_true`` (= ``truth.t``).
    gyro_true_base, accel_true_base : (n, 3) error-free per-interval rate and specific force
        of base_link, FRD. gyro_true_imu, accel_true_imu : the same in the sensor axes
        (``v @ mount_matrix``, i.e. ``M^T v``).
    repeated : (n,) bool, the sample-and-hold repeats. source : (n,) int, the true sample
        whose measurement each recorded row holds (``k`` when not repeated).
    imu_errors : ImuErrors of the sensor errors at every true sample (constant, random walk,
        Gauss-Markov, white; sensor axes). gyro_bias, accel_bias : (3,) the turn-on constant
        biases drawn (rad/s, m/s^2, sensor axes).
    gyro_vibration, accel_vibration : (n, 3) the vibration added to each true sample;
    vibration_phase : (6,) rad, gyro x, y, z then accel x, y, z (of ``sin(2 pi f t + phase)``,
        ``t`` counted from ``t_true[0]``).
    mount_rpy : (3,) rad; mount : (3, 3) ``M`` (sensor FRD -> base_link FRD).
    imu_delay : s, stamp - true time; :attr:`VehicleRecording.imu_time_offset` = -imu_delay.
    fix_error_ned, vel_error_ned : the errors added to the fixes (m) and velocities (m/s;
        for 'difference', the difference of the two fixes' errors over the epoch).
    lever_arm_b : (3,) antenna in base_link FRD, m. profile, seed.
    """

    profile: VehicleProfile
    seed: Any
    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    fix_t: np.ndarray
    fix_llh: np.ndarray
    fix_std_ned: np.ndarray
    vel_t: np.ndarray
    vel_ned: np.ndarray
    vel_std_ned: np.ndarray
    vel_valid_t: np.ndarray
    truth: Truth
    gyro_true_base: np.ndarray
    accel_true_base: np.ndarray
    gyro_true_imu: np.ndarray
    accel_true_imu: np.ndarray
    repeated: np.ndarray
    source: np.ndarray
    imu_errors: ImuErrors
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    gyro_vibration: np.ndarray
    accel_vibration: np.ndarray
    vibration_phase: np.ndarray
    mount_rpy: np.ndarray
    mount: np.ndarray
    imu_delay: float
    fix_error_ned: np.ndarray
    vel_error_ned: np.ndarray
    lever_arm_b: np.ndarray

    @property
    def t_true(self) -> np.ndarray:
        """(n,) the true time of each IMU sample (``truth.t``)."""
        return self.truth.t

    @property
    def imu_time_offset(self) -> float:
        """s to add to the IMU stamps for the true time at the first stamp.

        s to add to the IMU stamps to get the true time at the first stamp (the
        ``imu.time_offset`` at ``imu.time_epoch`` = :attr:`imu_time_epoch`).
        """
        return -float(self.imu_delay)

    @property
    def imu_time_drift(self) -> float:
        """s/s: the ``imu.time_drift`` that gives the true time of every stamp.

        s/s: the ``imu.time_drift`` that, with :attr:`imu_time_offset`, gives the true
        time of every stamp (``-r / (1 + r)`` of the clock's rate error ``r``).
        """
        r = float(self.profile.imu_clock_drift_ppm) * 1e-6
        return -r / (1.0 + r)

    @property
    def imu_time_epoch(self) -> float:
        """s: the first stamp (where :attr:`imu_time_offset` holds)."""
        return float(self.t[0])

    @property
    def rate(self) -> float:
        return float(self.profile.imu_rate_hz)

    @property
    def datum(self) -> np.ndarray:
        """The map origin of the truth odometry: base_link at the first true sample."""
        return np.asarray(self.truth.llh[0], dtype=float)

    def __len__(self) -> int:
        return len(self.t)


def _readonly(a) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


def _slice_truth(truth: Truth, lo: int, hi: int) -> Truth:
    return Truth(t=_readonly(truth.t[lo:hi]), llh=_readonly(truth.llh[lo:hi]),
                 vel_n=_readonly(truth.vel_n[lo:hi]), quat=_readonly(truth.quat[lo:hi]),
                 euler=_readonly(truth.euler[lo:hi]))


def _vibration(tau, dt, amplitude, omega, phase, sampling):
    """(n, 3) the vibration line of each sample.

    The mean of ``A sin(omega t + phase)`` over ``(tau - dt, tau]`` ('mean') or its value at
    ``tau`` ('point').
    """
    arg = omega * tau[:, None] + phase[None, :]
    if sampling == "point":
        return amplitude * np.sin(arg)
    return amplitude * (np.cos(arg - omega * dt) - np.cos(arg)) / (omega * dt)


def _gauss_markov(gen, std, tau, dt, m):
    """(m, 3) stationary first-order Gauss-Markov samples, exact discretization."""
    std = np.asarray(std, dtype=float)
    phi = math.exp(-dt / tau)
    drive = gen.standard_normal((m, 3)) * (std * math.sqrt(1.0 - phi * phi))
    x0 = gen.standard_normal(3) * std
    if m == 0:
        return np.zeros((0, 3))
    out = np.empty((m, 3))
    for j in range(3):
        out[:, j], _ = lfilter([1.0], [1.0, -phi], drive[:, j], zi=[phi * x0[j]])
    return out


def _ned_to_dllh(d_ned, llh):
    """First-order change of (lat, lon, h) of the NED offsets ``d_ned`` at ``llh``.

    Both are (n, 3).
    """
    m, n = earth.radii(llh[:, 0])
    return np.column_stack([d_ned[:, 0] / (m + llh[:, 2]),
                            d_ned[:, 1] / ((n + llh[:, 2]) * np.cos(llh[:, 0])),
                            -d_ned[:, 2]])


def _antenna(truth: Truth, gyro_true_base, lever):
    """Antenna llh (n, 3) and NED velocity (n, 3) at every truth sample."""
    mat_bn = np.swapaxes(dcm_from_quat(truth.quat), -1, -2)          # C_b^n
    llh = np.asarray(truth.llh, dtype=float)
    llh = np.column_stack([llh[:, 0], np.unwrap(llh[:, 1]), llh[:, 2]])
    vel = np.asarray(truth.vel_n, dtype=float)
    ant_llh = llh + _ned_to_dllh(mat_bn @ lever, llh)
    # rate at each sample instant: the mean of the two intervals around it
    g = np.asarray(gyro_true_base, dtype=float)
    w_ib = 0.5 * (g + np.vstack([g[1:], g[-1:]]))
    w_in = earth.rate_ie_n(llh[:, 0]) + earth.rate_en_n(llh[:, 0], llh[:, 2], vel)
    w_nb = w_ib - np.einsum("nji,nj->ni", mat_bn, w_in)              # - C_n^b w_in^n
    ant_vel = vel + np.einsum("nij,nj->ni", mat_bn, np.cross(w_nb, lever))
    return ant_llh, ant_vel


def _llh_difference(llh):
    """(m - 1, 3) NED offsets of each position from the one before it (first order)."""
    llh = np.asarray(llh, dtype=float)
    mid = 0.5 * (llh[1:] + llh[:-1])
    d = np.diff(llh, axis=0)
    d[:, 1] = (d[:, 1] + math.pi) % (2.0 * math.pi) - math.pi
    m, n = earth.radii(mid[:, 0])
    return np.column_stack([d[:, 0] * (m + mid[:, 2]),
                            d[:, 1] * (n + mid[:, 2]) * np.cos(mid[:, 0]), -d[:, 2]])


def _zero_phase(gyro, accel, cutoff_hz, rate):
    """The record through a second-order Butterworth low-pass, forwards and backwards."""
    b, a = butter(2, cutoff_hz / (0.5 * rate))
    return filtfilt(b, a, gyro, axis=0), filtfilt(b, a, accel, axis=0)


def _interp_rows(t_new, t, values):
    return np.column_stack([np.interp(t_new, t, values[:, j]) for j in range(values.shape[1])])


def consumer_car(dataset, seed=0, profile: VehicleProfile = CONSUMER_CAR, *,
                 start: float = 0.0, duration: float | None = None) -> VehicleRecording:
    """Simulate the car of ``profile`` along the Turin drive (module docstring).

    Parameters
    ----------
    dataset : TurinDataset or Reference
        ``load_dataset("bags/turin")`` (its ``ref`` is used) or the reference itself.
    seed : int or numpy.random.SeedSequence
        Seed of every random part (one child stream per component).
    profile : VehicleProfile
        The figures; default :data:`CONSUMER_CAR`.
    start, duration : float
        The span simulated: from ``start`` seconds after the first reference epoch, for
        ``duration`` seconds (default: to the end). The truth is the same whatever the span.

    Returns
    -------
    VehicleRecording
    """
    ref = getattr(dataset, "ref", dataset)
    rate = float(profile.imu_rate_hz)
    dt = 1.0 / rate
    truth_all = truth_from_reference(ref, rate)
    n_all = len(truth_all)
    lo = max(0, int(round(float(start) * rate)))
    hi = n_all if duration is None else min(n_all, lo + int(math.floor(duration * rate + 1e-6))
                                            + 1)
    if hi - lo < 2:
        raise ValueError(f"consumer_car: the span start={start}, duration={duration} holds "
                         f"fewer than 2 IMU samples")
    # the interval of the first sample needs the sample before it
    lo_inv = max(0, lo - 1)
    part = _slice_truth(truth_all, lo_inv, hi)
    gyro_b, accel_b = mechanization.inverse_steps(part.t, part.quat, part.llh, part.vel_n)
    if lo_inv < lo:
        gyro_b, accel_b = gyro_b[1:], accel_b[1:]
    truth = _slice_truth(truth_all, lo, hi)
    n = len(truth)
    t_true = np.asarray(truth.t)

    seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    children = dict(zip(_STREAMS, seq.spawn(len(_STREAMS))))
    gen = {k: np.random.default_rng(v) for k, v in children.items() if k != "imu_errors"}

    # --- mounting: the sensor sees u = M^T v
    rpy = profile.mount_rpy
    mount = mount_matrix(rpy, "flu")
    gyro_s, accel_s = gyro_b @ mount, accel_b @ mount

    # --- sensor errors: uniform turn-on constant, then the model's stochastic parts
    draws = gen["turn_on"].uniform(-1.0, 1.0, 6)
    gyro_bias = draws[:3] * profile.gyro_bias_max
    accel_bias = draws[3:] * profile.accel_bias_max
    model = profile.error_model(gyro_bias, accel_bias)
    gyro_scaled = gyro_s * (1.0 + np.array(profile.gyro_scale_error))
    gyro_m, accel_m, errors = model.simulate(t_true, gyro_scaled, accel_s,
                                             seed=children["imu_errors"])

    # --- the engine's vibration line
    phase = gen["vibration"].uniform(0.0, 2.0 * math.pi, 6)
    omega = 2.0 * math.pi * profile.vibration_hz
    tau = t_true - t_true[0]
    if profile.vibration_hz > 0:
        vib_g = _vibration(tau, dt, profile.vibration_gyro, omega, phase[:3],
                           profile.vibration_sampling)
        vib_a = _vibration(tau, dt, profile.vibration_accel_ms2, omega, phase[3:],
                           profile.vibration_sampling)
    else:
        vib_g = vib_a = np.zeros((n, 3))
    gyro_m = gyro_m + vib_g
    accel_m = accel_m + vib_a

    # --- sample-and-hold repeats, then the late stamps
    repeated = gen["repeats"].random(n) < profile.repeat_fraction
    repeated[0] = False
    source = np.where(repeated, 0, np.arange(n))
    source = np.maximum.accumulate(source)
    gyro_rec, accel_rec = gyro_m[source], accel_m[source]
    if profile.lowpass_hz > 0.0:
        gyro_rec, accel_rec = _zero_phase(gyro_rec, accel_rec, profile.lowpass_hz, rate)
    stamps = (t_true + profile.imu_delay_s
              + profile.imu_clock_drift_ppm * 1e-6 * (t_true - t_true[0]))

    # --- GNSS: 4 Hz fixes on the quarter seconds, velocities lead_s before them
    lever = np.array(profile.lever_arm_m, dtype=float)
    ant_llh, ant_vel = _antenna(truth, gyro_b, lever)
    g_rate, lead = float(profile.gnss_rate_hz), float(profile.gnss_vel_lead_s)
    k0 = math.ceil((t_true[0] + lead) * g_rate - 1e-6)
    k1 = math.floor(t_true[-1] * g_rate + 1e-6)
    fix_t = np.arange(k0, k1 + 1, dtype=float) / g_rate
    vel_t = fix_t - lead
    m = len(fix_t)
    fix_true = _interp_rows(fix_t, t_true, ant_llh)
    vel_true = _interp_rows(vel_t, t_true, ant_vel)
    std_p = np.array(profile.gnss_pos_std_m, dtype=float)
    std_v = np.array(profile.gnss_vel_std_ms, dtype=float)
    share = float(profile.gnss_pos_gm_share)
    pos_err = (_gauss_markov(gen["gnss_pos_gm"], share * std_p, profile.gnss_pos_gm_tau_s,
                             1.0 / g_rate, m)
               + gen["gnss_pos_white"].standard_normal((m, 3))
               * (math.sqrt(max(0.0, 1.0 - share * share)) * std_p))
    vel_err = gen["gnss_vel"].standard_normal((m, 3)) * std_v
    fix_llh = fix_true + _ned_to_dllh(pos_err, fix_true)
    vel_ned, vel_valid = vel_true + vel_err, vel_t
    if profile.gnss_vel_model == "difference":
        step = np.diff(fix_t)[:, None]
        vel_ned = _llh_difference(fix_llh) / step
        vel_err = vel_ned - _llh_difference(fix_true) / step
        vel_t = fix_t[1:]
        vel_valid = vel_t - 0.5 * step[:, 0]
    fix_llh[:, 1] = (fix_llh[:, 1] + math.pi) % (2.0 * math.pi) - math.pi

    ro = _readonly
    return VehicleRecording(
        profile=profile, seed=seed, t=ro(stamps), gyro=ro(gyro_rec), accel=ro(accel_rec),
        fix_t=ro(fix_t), fix_llh=ro(fix_llh), fix_std_ned=ro(std_p.copy()), vel_t=ro(vel_t),
        vel_ned=ro(vel_ned), vel_std_ned=ro(std_v.copy()), vel_valid_t=ro(vel_valid),
        truth=truth,
        gyro_true_base=ro(gyro_b), accel_true_base=ro(accel_b), gyro_true_imu=ro(gyro_s),
        accel_true_imu=ro(accel_s), repeated=ro(repeated), source=ro(source),
        imu_errors=errors, gyro_bias=ro(gyro_bias), accel_bias=ro(accel_bias),
        gyro_vibration=ro(vib_g), accel_vibration=ro(vib_a), vibration_phase=ro(phase),
        mount_rpy=ro(rpy.copy()), mount=ro(mount), imu_delay=float(profile.imu_delay_s),
        fix_error_ned=ro(pos_err), vel_error_ned=ro(vel_err), lever_arm_b=ro(lever))


# ------------------------------------------------------------------------------ parameters
