"""IMU calibration from a recording: biases, level, noise, timing and mounting.

Everything is estimated from arrays (an IMU record in its own sensor axes, SI, and optionally
GNSS velocities); nothing is assumed from a datasheet or a vendor's configuration.

* **Standstills**: :func:`ins_gnss_fusion.core.standstill.standstill_mask` (non-causal), runs
  of at least ``min_duration`` seconds.
* **Gyro bias** (sensor axes): the mean rate over the standstills, less the vertical part of
  the Earth rate when the latitude is known. The horizontal Earth rate (``OMEGA_IE cos(lat)``,
  5.6e-5 rad/s at 40 deg) points north, unknown in the sensor frame, and stays in the figure.
* **Gravity axis and level**: the sensor axis closest to the standstill mean specific force
  and its sign (+1: the axis points up, it reads +g at rest); the roll and pitch of the sensor
  axes taken as an FRD body, ``roll = atan2(-f_y, -f_z)``, ``pitch = atan2(f_x, hypot(f_y,
  f_z))``. At one attitude an accelerometer bias cannot be told from a tilt: only the norm
  error ``|f| - g`` along the vertical is observable.
* **Noise**: the overlapping Allan deviation of :mod:`ins_gnss_fusion.analysis.allan`, pooled
  over the standstills after resampling each on a uniform grid through the integrated angle
  (the recordings' stamps need not be uniform). The white density (ARW, VRW) and the flicker
  floor (bias instability ``B``, ``ADEV = 0.664 B``) come from a non-negative least-squares
  fit, relative residuals, of ``AVAR = N^2 / tau + 0.441 B^2 + K^2 tau / 3`` for
  ``tau >= tau_min``, each tau weighted by its equivalent degrees of freedom. A vibration line
  outweighs white noise up to long ``tau``, so narrow spectral lines are first scaled down to
  the spectrum's running median above 2 Hz (:func:`_remove_lines`; how far a line reaches: see
  docs/notes/analysis.md, "ins_gnss_fusion.analysis.calibration"). ``B`` counts as determined
  only when the deviation has turned (its minimum lies before the longest tau).
* **Time offset** (:func:`~.timing.estimate_time_offset`): heading increments of the gyro about the
  vertical against the GNSS course increments while moving.
* **Mounting** (:func:`estimate_mounting`): the level from the mean specific force while
  moving, the yaw from the horizontal specific force against the GNSS along-track and
  centripetal accelerations (body x forward, y right, z down: a vehicle moves along x).
"""
from dataclasses import dataclass
from typing import List, Optional

import numpy as np
from scipy.ndimage import median_filter
from scipy.optimize import nnls

from ins_gnss_fusion.analysis.allan import allan_deviation, edf_overlapping
from ins_gnss_fusion.core.attitude import dcm_from_euler, euler_from_dcm, wrap_angle
from ins_gnss_fusion.core.earth import OMEGA_IE, gravity
from ins_gnss_fusion.core.standstill import StandstillConfig, standstill_mask

from .timing import TimeOffset, estimate_time_offset

__all__ = ["NoiseFit", "TimeOffset", "Mounting", "Calibration", "find_standstills",
           "gravity_axis", "level_from_specific_force", "fit_allan", "estimate_time_offset",
           "estimate_mounting", "calibrate", "to_parameters"]

_FLICKER = 2.0 * np.log(2.0) / np.pi        # AVAR of flicker = _FLICKER * B^2 (0.441)


@dataclass(frozen=True)
class NoiseFit:
    """Allan-deviation noise figures of three channels.

    Attributes
    ----------
    white : ndarray, shape (3,)
        White density N (rad/s/sqrt(Hz) or m/s^2/sqrt(Hz)).
    bias_instability : ndarray, shape (3,)
        Flicker floor B (rad/s or m/s^2); meaningful where ``bi_determined``.
    bi_tau : ndarray, shape (3,)
        Tau of the deviation's minimum, s.
    bi_determined : ndarray of bool, shape (3,)
        The deviation turned before the longest tau.
    tau : ndarray, shape (m,)
        Averaging times, s.
    adev : ndarray, shape (m, 3)
        Pooled Allan deviation.
    """

    white: np.ndarray
    bias_instability: np.ndarray
    bi_tau: np.ndarray
    bi_determined: np.ndarray
    tau: np.ndarray
    adev: np.ndarray


@dataclass(frozen=True)
class Mounting:
    """Orientation of the IMU's axes w.r.t. the FRD body.

    Attributes
    ----------
    rpy : ndarray, shape (3,)
        Roll, pitch, yaw of the IMU frame w.r.t. the body (rad, ZYX, as the body w.r.t. NED):
        ``mat_sb = dcm_from_euler(rpy)`` projects body vectors onto the sensor axes.
    mat_bs : ndarray, shape (3, 3)
        Sensor to body, ``mat_sb.T``: ``vec_b = mat_bs @ vec_s``.
    yaw_fit : float
        Correlation of the horizontal specific force with the GNSS accelerations (0..1).
    scale : float
        Gain of that fit (about 1 when the lever arm and tilt changes are small).
    samples : int
        GNSS epochs used.
    """

    rpy: np.ndarray
    mat_bs: np.ndarray
    yaw_fit: float
    scale: float
    samples: int


@dataclass(frozen=True)
class Calibration:
    """Calibration figures of one recording, sensor axes, SI (module docstring).

    ``None`` marks a figure that could not be determined; ``undetermined`` says why.
    """

    standstills: np.ndarray
    accel_mean: Optional[np.ndarray]
    gravity_axis: Optional[int]
    gravity_sign: Optional[int]
    roll: Optional[float]
    pitch: Optional[float]
    gyro_bias: Optional[np.ndarray]
    gyro_bias_segments: np.ndarray
    accel_norm_error: Optional[float]
    gyro_noise: Optional[NoiseFit]
    accel_noise: Optional[NoiseFit]
    time_offset: Optional[TimeOffset]
    mounting: Optional[Mounting]
    undetermined: List[str]


def find_standstills(t, gyro, accel, config=StandstillConfig(), min_duration=2.0,
                     speed_t=None, speed=None):
    """Standstill intervals of a record.

    Parameters
    ----------
    t : array_like, shape (n,)
        Stamps, s.
    gyro, accel : array_like, shape (n, 3)
        Rate (rad/s), specific force (m/s^2).
    config : StandstillConfig
    min_duration : float
        Shortest interval kept, s.
    speed_t, speed : array_like, shape (k,), optional
        GNSS speed witness (s, m/s).

    Returns
    -------
    ndarray, shape (k, 2)
        Start and end stamps of each interval, s (first and last still sample).
    """
    t = np.asarray(t, dtype=float)
    mask = standstill_mask(t, gyro, accel, config, speed_t=speed_t, speed=speed, causal=False)
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    keep = t[stops] - t[starts] >= min_duration
    return np.stack([t[starts[keep]], t[stops[keep]]], axis=-1).reshape(-1, 2)


def gravity_axis(accel_mean):
    """The sensor axis that carries gravity and its sign.

    Parameters
    ----------
    accel_mean : array_like, shape (3,)
        Mean specific force at rest, m/s^2.

    Returns
    -------
    axis : int
        0, 1, 2 for x, y, z.
    sign : int
        +1 when the axis points up (reads +g at rest), -1 when it points down (FRD z).
    """
    f = np.asarray(accel_mean, dtype=float)
    axis = int(np.argmax(np.abs(f)))
    return axis, int(np.sign(f[axis]))


def level_from_specific_force(accel_mean):
    """Roll and pitch (rad) of the sensor axes, taken as an FRD body, at rest.

    From ``accel_mean``, the mean specific force ``f`` at rest, (3,).
    """
    fx, fy, fz = np.asarray(accel_mean, dtype=float)
    return float(np.arctan2(-fy, -fz)), float(np.arctan2(fx, np.hypot(fy, fz)))


def _segment_masks(t, segments):
    return [(t >= a) & (t <= b) for a, b in segments]


def _uniform(t, y, dt):
    """Resample rates ``y`` (n, 3) onto a uniform grid through their integral.

    The integral is a sum of rectangles.
    """
    angle = np.concatenate([[np.zeros(3)], np.cumsum(y[1:] * np.diff(t)[:, None], axis=0)])
    grid = np.arange(t[0], t[-1], dt)
    if grid.size < 3:
        return np.empty((0, 3))
    theta = np.stack([np.interp(grid, t, angle[:, c]) for c in range(3)], axis=-1)
    return np.diff(theta, axis=0) / dt


def _remove_lines(y, dt, factor=20.0, half_width=16, f_min=2.0):
    """Scale the periodogram's narrow lines above ``f_min`` down to the running median.

    Bins above ``f_min`` (Hz) and above ``factor`` times their running median are scaled down to it
    (white noise exceeds 20 times its median in one bin in a million). A vibration line (a narrow
    peak of the spectrum) outweighs white noise in the Allan deviation up to long ``tau``; removing
    it here costs the white noise a few bins.

    Parameters
    ----------
    y : ndarray, shape (n, 3)
        Uniformly sampled rates.
    """
    spec = np.fft.rfft(y - y.mean(axis=0), axis=0)
    power = np.abs(spec) ** 2
    level = median_filter(power, size=(2 * half_width + 1, 1), mode="nearest")
    freq = np.fft.rfftfreq(y.shape[0], dt)
    line = (power > factor * np.maximum(level, 1e-300)) & (freq >= f_min)[:, None]
    spec[line] *= np.sqrt(level[line] / power[line])
    return np.fft.irfft(spec, n=y.shape[0], axis=0) + y.mean(axis=0)


def _pooled_adev(pieces, dt, tau_max):
    """Allan deviation pooled over uniform pieces.

    The averaging factors are log-spaced up to ``tau_max``.
    """
    longest = max(p.shape[0] for p in pieces)
    top = int(min(tau_max / dt, longest // 2))
    if top < 2:
        return None, None, None
    m = np.unique(np.geomspace(1, top, 40).astype(int))
    num, den, edf = np.zeros((m.size, 3)), np.zeros((m.size, 1)), np.zeros(m.size)
    for piece in pieces:
        ok = 2 * m <= piece.shape[0]
        if not ok.any():
            continue
        _, adev = allan_deviation(piece, dt, m[ok])
        weight = (piece.shape[0] + 1 - 2 * m[ok])[:, None]
        num[ok] += adev ** 2 * weight
        den[ok] += weight
        edf[ok] += edf_overlapping(piece.shape[0], m[ok], "white")
    ok = den[:, 0] > 0
    return m[ok] * dt, np.sqrt(num[ok] / den[ok]), edf[ok]


def fit_allan(t, y, segments, tau_min=0.1):
    """Noise figures of a three-channel rate record over the given still segments.

    Parameters
    ----------
    t : array_like, shape (n,)
        Stamps, s.
    y : array_like, shape (n, 3)
        Rates (rad/s or m/s^2).
    segments : array_like, shape (k, 2)
        Still intervals (s).
    tau_min : float
        Shortest averaging time in the fit, s.

    Returns
    -------
    NoiseFit or None
        None when no segment is longer than ``4 tau_min``.
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    masks = [mk for mk in _segment_masks(t, segments) if mk.sum() > 3]
    if not masks:
        return None
    dt = float(np.median(np.concatenate([np.diff(t[mk]) for mk in masks])))
    pieces = [_remove_lines(p, dt) for p in (_uniform(t[mk], y[mk], dt) for mk in masks)
              if p.shape[0] >= 4]
    pieces = [p for p in pieces if p.shape[0] >= 4]
    longest = max((p.shape[0] for p in pieces), default=0) * dt
    if longest < 4.0 * tau_min:
        return None
    tau, adev, edf = _pooled_adev(pieces, dt, longest / 4.0)
    if tau is None:
        return None
    use = tau >= tau_min
    tau_fit = tau[use]
    basis = np.stack([1.0 / tau_fit, np.full(tau_fit.size, _FLICKER), tau_fit / 3.0], axis=-1)
    white, bi = np.empty(3), np.empty(3)
    for c in range(3):
        avar = adev[use, c] ** 2
        # relative residuals, each weighted by its sampling error (the AVAR's is sqrt(2/edf))
        weight = np.sqrt(edf[use] / 2.0)
        coef, _ = nnls(basis * (weight / avar)[:, None], weight)
        white[c], bi[c] = np.sqrt(coef[0]), np.sqrt(coef[1])
    at_min = np.argmin(adev, axis=0)
    determined = (at_min < tau.size - 3) & (bi > 0.0)
    return NoiseFit(white=white, bias_instability=bi, bi_tau=tau[at_min],
                    bi_determined=determined, tau=tau, adev=adev)


def _gnss_accelerations(gnss_t, vel_ned, half, min_speed):
    """Along-track and centripetal acceleration (m/s^2) at the moving epochs.

    By centred differences over ``+-half`` seconds; returns the epoch indices and the two
    arrays.
    """
    dt = np.median(np.diff(gnss_t))
    h = max(1, int(round(half / dt)))
    k = np.arange(h, gnss_t.size - h)
    speed = np.hypot(vel_ned[:, 0], vel_ned[:, 1])
    course = np.arctan2(vel_ned[:, 1], vel_ned[:, 0])
    span = gnss_t[k + h] - gnss_t[k - h]
    ok = (np.abs(span - 2 * h * dt) < 0.5 * dt) & (speed[k - h] >= min_speed) \
        & (speed[k + h] >= min_speed)
    k, span = k[ok], span[ok]
    along = (speed[k + h] - speed[k - h]) / span
    lateral = speed[k] * wrap_angle(course[k + h] - course[k - h]) / span
    return k, along, lateral


def estimate_mounting(t, gyro, accel, gnss_t, vel_ned, moving=None, half=0.5, min_speed=0.5):
    """Roll, pitch and yaw of the IMU w.r.t. the FRD body.

    The vehicle is taken to move along body x. Level: the roll and pitch of the mean specific force
    over the moving samples (velocity changes average out over a drive; a mean centripetal force
    would tilt it). Yaw: in the levelled sensor frame the horizontal specific force, averaged over
    ``+-half`` s about each GNSS epoch, is fitted as ``e^{i yaw'} (a_along + i a_lateral) + c``
    (complex plane, ``c`` absorbing a constant tilt residual), with GNSS along-track and
    centripetal accelerations over the same interval. The gyro is not used; the IMU stamps must
    already be on the GNSS time (apply :func:`estimate_time_offset` first).

    Parameters
    ----------
    t, gyro, accel
        IMU record (s, rad/s, m/s^2), sensor axes, stamps on the GNSS time.
    gnss_t, vel_ned : array_like, shapes (k,), (k, 3)
        GNSS stamps (s) and NED velocity (m/s).
    moving : array_like of bool, shape (n,), optional
        Samples used for the level (default: all).
    half, min_speed : float
        Half averaging interval (s); speed (m/s) above which epochs are used.

    Returns
    -------
    Mounting or None
        None with fewer than 20 usable epochs.
    """
    t, accel = np.asarray(t, dtype=float), np.asarray(accel, dtype=float)
    gnss_t, vel_ned = np.asarray(gnss_t, dtype=float), np.asarray(vel_ned, dtype=float)
    use = np.ones(t.size, dtype=bool) if moving is None else np.asarray(moving, dtype=bool)
    roll, pitch = level_from_specific_force(accel[use].mean(axis=0))
    mat_ls = dcm_from_euler(np.array([roll, pitch, 0.0])).T        # sensor -> level frame
    k, along, lateral = _gnss_accelerations(gnss_t, vel_ned, half, min_speed)
    k_in = (gnss_t[k] - half >= t[0]) & (gnss_t[k] + half <= t[-1])
    k, along, lateral = k[k_in], along[k_in], lateral[k_in]
    if k.size < 20:
        return None
    c = np.concatenate([np.zeros((1, 3)), np.cumsum(accel, axis=0)])
    lo = np.searchsorted(t, gnss_t[k] - half)
    hi = np.searchsorted(t, gnss_t[k] + half)
    f_level = ((c[hi] - c[lo]) / (hi - lo)[:, None]) @ mat_ls.T
    h = f_level[:, 0] + 1j * f_level[:, 1]
    a = along + 1j * lateral
    design = np.stack([a, np.ones_like(a)], axis=-1)
    (z, _), *_ = np.linalg.lstsq(design, h, rcond=None)
    resid_free = h - h.mean()
    fit = abs(np.vdot(a - a.mean(), resid_free)) / np.sqrt(
        np.vdot(a - a.mean(), a - a.mean()).real * np.vdot(resid_free, resid_free).real)
    yaw = float(np.angle(z))                      # body x at angle yaw in the level frame
    mat_bs = dcm_from_euler(np.array([0.0, 0.0, yaw])) @ mat_ls
    rpy = euler_from_dcm(mat_bs.T)
    return Mounting(rpy=rpy, mat_bs=mat_bs, yaw_fit=float(fit), scale=float(abs(z)),
                    samples=int(k.size))


def _static_figures(t, gyro, accel, segments, lat, h):
    """Mean specific force, gyro bias (total and per segment), norm error; and notes."""
    notes = []
    masks = _segment_masks(t, segments)
    still = np.any(masks, axis=0)
    f_mean = accel[still].mean(axis=0)
    up = f_mean / np.linalg.norm(f_mean)
    earth = np.zeros(3)
    if lat is None:
        notes.append("gyro bias: latitude unknown, the vertical Earth rate (up to 7.3e-5 rad/s) "
                     "is left in it")
        g_local = 9.80665
        notes.append("accelerometer norm error: latitude unknown, measured against 9.80665 m/s^2")
    else:
        earth = OMEGA_IE * np.sin(lat) * up
        g_local = float(gravity(lat, 0.0 if h is None else h))
    notes.append("gyro bias: the horizontal Earth rate (OMEGA_IE cos(lat)) stays in it; its "
                 "direction in the sensor frame needs the heading")
    bias = gyro[still].mean(axis=0) - earth
    per_segment = np.stack([gyro[mk].mean(axis=0) - earth for mk in masks])
    notes.append("accelerometer bias: at one attitude only |f| - g along the vertical is "
                 "observable (bias and scale factor alike); the horizontal components are "
                 "indistinguishable from the level")
    return f_mean, bias, per_segment, float(np.linalg.norm(f_mean) - g_local), notes


def _noise_notes(name, fit):
    if fit is None:
        return [f"{name} noise: no standstill long enough for an Allan deviation (>= 0.4 s)"]
    notes = []
    longest = fit.tau[-1]
    for c, axis in enumerate("xyz"):
        if not fit.bi_determined[c]:
            notes.append(f"{name} bias instability {axis}: the Allan deviation still falls at "
                         f"the longest tau ({longest:.1f} s); upper bound "
                         f"{fit.adev[-1, c] / 0.664:.3g}")
    return notes


def calibrate(t, gyro, accel, gnss_t=None, gnss_vel_ned=None, lat=None, h=None,
              config=None, min_duration=2.0, tau_min=0.1, max_offset=1.0, sideslip=False):
    """Calibration figures of a recording (module docstring).

    Parameters
    ----------
    t : array_like, shape (n,)
        IMU stamps, s.
    gyro, accel : array_like, shape (n, 3)
        Rate (rad/s) and specific force (m/s^2), sensor axes.
    gnss_t, gnss_vel_ned : array_like, shapes (k,), (k, 3), optional
        GNSS stamps (s, same base) and NED velocities (m/s): speed witness, time offset, mount.
    lat, h : float, optional
        Latitude (rad) and height (m): Earth rate and local gravity.
    config : StandstillConfig, optional
        Default: the defaults with the gravity at ``lat``, ``h``.
    min_duration, tau_min, max_offset : float
        Shortest standstill (s), shortest Allan tau in the fit (s), largest time offset (s).
    sideslip : bool
        Fit the course's lead in turns with the time offset (:func:`estimate_time_offset`).

    Returns
    -------
    Calibration
    """
    t, gyro, accel = (np.asarray(a, dtype=float) for a in (t, gyro, accel))
    if config is None:
        g = 9.80665 if lat is None else float(gravity(lat, 0.0 if h is None else h))
        config = StandstillConfig(gravity=g)
    has_gnss = gnss_t is not None and gnss_vel_ned is not None
    speed = None
    if has_gnss:
        gnss_t, gnss_vel_ned = np.asarray(gnss_t, dtype=float), np.asarray(gnss_vel_ned, float)
        speed = np.hypot(gnss_vel_ned[:, 0], gnss_vel_ned[:, 1])
    segments = find_standstills(t, gyro, accel, config, min_duration,
                                gnss_t if has_gnss else None, speed)
    notes = [] if has_gnss else ["time offset and mounting: no GNSS velocity given"]
    static = dict(accel_mean=None, gravity_axis=None, gravity_sign=None, roll=None, pitch=None,
                  gyro_bias=None, gyro_bias_segments=np.empty((0, 3)), accel_norm_error=None,
                  gyro_noise=None, accel_noise=None)
    if segments.shape[0] == 0:
        notes.append(f"biases, level, gravity axis, noise: no standstill of {min_duration} s")
    else:
        f_mean, bias, per_segment, norm_error, more = _static_figures(
            t, gyro, accel, segments, lat, h)
        axis, sign = gravity_axis(f_mean)
        roll, pitch = level_from_specific_force(f_mean)
        gyro_noise = fit_allan(t, gyro, segments, tau_min)
        accel_noise = fit_allan(t, accel, segments, tau_min)
        notes += more + _noise_notes("gyro", gyro_noise) + _noise_notes("accel", accel_noise)
        static.update(accel_mean=f_mean, gravity_axis=axis, gravity_sign=sign, roll=roll,
                      pitch=pitch, gyro_bias=bias, gyro_bias_segments=per_segment,
                      accel_norm_error=norm_error, gyro_noise=gyro_noise,
                      accel_noise=accel_noise)
    offset = mounting = None
    if has_gnss:
        offset, mounting, more = _timing_and_mount(t, gyro, accel, gnss_t, gnss_vel_ned,
                                                   segments, max_offset, sideslip)
        notes += more
    return Calibration(standstills=segments, time_offset=offset, mounting=mounting,
                       undetermined=notes, **static)


#: the range of the mounting fit's scale (specific force against GNSS acceleration) that a
#: body carrying the IMU rigidly shows (a car: 1.06; the handheld walk: 0.53)
MOUNT_SCALE = (0.7, 1.4)
#: the range of the time offset fit's gain (GNSS course increments on the gyro's heading
#: increments) of a gyro read right: a car about 1, the handheld walk 0.90. A flipped axis
#: makes it negative (the walk with its gyro z negated: -0.90), a rate given in deg/s read
#: as rad/s 57 (the walk: 51)
GYRO_GAIN = (0.3, 3.0)


def gyro_problem(offset) -> str:
    """Why the gyro cannot be read as given, from the time offset fit's gain, or ''.

    A fit that correlates (``offset.correlation``) with a gain outside GYRO_GAIN: the gyro
    turns against the GNSS course (an axis's sign) or by another amount (its unit).
    """
    gain = offset.gain
    if GYRO_GAIN[0] <= gain <= GYRO_GAIN[1]:
        return ""
    fit = (f"the GNSS course turns {gain:.3g} times the gyro's heading (correlation "
           f"{offset.correlation:.2f})")
    if gain < 0.0:
        return (f"{fit}: the gyro turns the wrong way; check the sign of its axes (the "
                f"IMU columns, or the convention)")
    return f"{fit}: check the gyro's unit (rad/s; deg/s read as rad/s is 57.3)"


#: s: how far a coarse search looks for the IMU's stamps when they match the GNSS course
#: nowhere within the time offset fit's range (GPS time against UTC: 18 s since 2017)
FAR_OFFSET, FAR_STEP, FAR_CORRELATION = 30.0, 0.02, 0.7


def _far_offset(t, gyro, accel, gnss_t, vel_ned, max_offset):
    """Why the IMU's stamps are on another clock than the GNSS's, or ''.

    When the heading increments match the course increments well only beyond
    ``max_offset`` (within FAR_OFFSET s).
    """
    far = estimate_time_offset(t, gyro, accel, gnss_t, vel_ned, max_offset=FAR_OFFSET,
                               step=FAR_STEP)
    if far is None or far.correlation < FAR_CORRELATION or abs(far.offset) <= max_offset:
        return ""
    return (f"the IMU's stamps are {abs(far.offset):.2f} s "
            f"{'ahead of' if far.offset < 0 else 'behind'} the GNSS's (its heading turns "
            f"with the GNSS course there, correlation {far.correlation:.2f}; within "
            f"{max_offset:g} s it does not): two clocks, UTC against GPS time (18 s)? Put "
            f"them on one (the IMU column map's time offset, or the driver's clock)")


def _timing_and_mount(t, gyro, accel, gnss_t, vel_ned, segments, max_offset, sideslip):
    notes = []
    offset = estimate_time_offset(t, gyro, accel, gnss_t, vel_ned, max_offset=max_offset,
                                  sideslip=sideslip)
    if offset is None:
        notes.append("time offset: fewer than 20 moving GNSS epoch pairs")
        return None, None, notes
    if offset.correlation < 0.5 or abs(offset.offset) >= max_offset - 1e-9:
        # nothing matches within the range, or the best is at its edge: further off?
        far = _far_offset(t, gyro, accel, gnss_t, vel_ned, max_offset)
        if far:
            raise ValueError(far)
    if offset.correlation < 0.5:
        notes.append(f"time offset: weak correlation ({offset.correlation:.2f}), not used")
        offset = None
    elif problem := gyro_problem(offset):
        raise ValueError(problem)
    shift = 0.0 if offset is None else offset.offset
    moving = ~np.any(_segment_masks(t, segments), axis=0) if segments.size else None
    mounting = estimate_mounting(t + shift, gyro, accel, gnss_t, vel_ned, moving)
    if mounting is None:
        notes.append("mounting: fewer than 20 moving GNSS epochs")
    elif mounting.yaw_fit < 0.5:
        notes.append(f"mounting yaw: weak fit ({mounting.yaw_fit:.2f}), not used")
        mounting = None
    elif not MOUNT_SCALE[0] <= mounting.scale <= MOUNT_SCALE[1]:
        # a body that carries the IMU feels its GNSS accelerations one for one; a hand
        # or a pocket that turns against the course does not
        notes.append(f"mounting yaw: the specific force follows the GNSS accelerations "
                     f"{mounting.scale:.2f} for one (fit {mounting.yaw_fit:.2f}): the IMU does "
                     f"not move with the course, not used")
        mounting = None
    return offset, mounting, notes


def to_parameters(cal, mat_bs=None):
    """The calibration as the package's parameters.

    The names are those of ``ins_gnss_fusion.config``, the axes the FRD body.

    Parameters
    ----------
    cal : Calibration
    mat_bs : array_like, shape (3, 3), optional
        Sensor to body rotation. Default: ``cal.mounting.mat_bs`` when determined, else the
        identity (the sensor axes are taken as FRD).

    Returns
    -------
    dict
        ``imu.gyro_bias``, ``imu.accel_bias`` (the norm error along the vertical, see the module
        docstring), ``imu.gyro_arw``, ``imu.accel_vrw``, and ``imu.gyro_gm_std`` / ``_tau``,
        ``imu.accel_gm_std`` / ``_tau`` where the bias instability was determined; lists of
        floats, SI. Figures that were not determined are left out (the defaults stay).
        Per-axis noise densities are rotated as variances (exact for axis permutations).
    """
    if mat_bs is None:
        mat_bs = cal.mounting.mat_bs if cal.mounting is not None else np.eye(3)
    mat_bs = np.asarray(mat_bs, dtype=float)
    out = {}
    if cal.gyro_bias is not None:
        out["imu.gyro_bias"] = (mat_bs @ cal.gyro_bias).tolist()
        up = cal.accel_mean / np.linalg.norm(cal.accel_mean)
        out["imu.accel_bias"] = (mat_bs @ (cal.accel_norm_error * up)).tolist()
    for name, fit in (("gyro", cal.gyro_noise), ("accel", cal.accel_noise)):
        if fit is None:
            continue
        white = np.sqrt((mat_bs ** 2) @ fit.white ** 2)
        out["imu.gyro_arw" if name == "gyro" else "imu.accel_vrw"] = white.tolist()
        if fit.bi_determined.all():
            # a Gauss-Markov bias peaks at 0.62 std near tau = 1.89 T (docs/notes/analysis.md)
            out[f"imu.{name}_gm_std"] = np.sqrt((mat_bs ** 2) @ (0.664 * fit.bias_instability
                                                                / 0.62) ** 2).tolist()
            out[f"imu.{name}_gm_tau"] = (np.abs(mat_bs) @ (fit.bi_tau / 1.89)).tolist()
    return out
