"""A recording's timing measured from its own data: each quantity on its own.

* :func:`estimate_time_offset`: the IMU stamps' offset from the gyro's heading increments
  against a GNSS course (optionally with the course's lead in turns fitted: ``sideslip``);
* :func:`velocity_time_offset`: when the receiver's velocity is valid against its own
  positions (a velocity made as the backward difference of 4 Hz positions is valid half an
  epoch before its stamp);
* :func:`position_velocities`: the velocity of the positions alone (central differences,
  valid at the fixes' stamps), the course the IMU offset is fitted to, so that the
  velocity's own lag does not move it;
* :func:`imu_clock`: the IMU stamps' offset against GNSS time in windows along the record
  (:func:`~.calibration.estimate_time_offset` on each), and its drift, the IMU clock's rate
  against GNSS time (a logger's PC clock runs hundreds of ppm off).

Every figure comes with what it rests on (epochs, windows, the RMS it improves) and whether
it is determined; a figure that is not is reported, never written.
"""
import math
from dataclasses import dataclass, field

import numpy as np

from ..core import earth
from ..core.attitude import wrap_angle


@dataclass(frozen=True)
class VelocityOffset:
    """When a receiver's velocity is valid against its positions.

    Attributes
    ----------
    offset : float
        Seconds to *add* to the velocity stamps (negative: valid before its stamp;
        ``gnss.vel_time_offset``).
    rms_at_zero, rms_best : float
        Horizontal RMS (m/s) of the velocity against the positions' velocity at its stamp,
        and at the stamp plus ``offset``.
    epochs : int
        Moving epochs used.
    determined : bool
        A minimum inside the trial span that lowers the RMS at 0 by more than its noise, or
        one that the RMS 0.1 s either side exceeds by as much (a velocity true at its stamp).
    lags, curve : ndarray
        The RMS against the trial offset.
    """

    offset: float
    rms_at_zero: float
    rms_best: float
    epochs: int
    determined: bool
    lags: np.ndarray = field(repr=False)
    curve: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class ImuClock:
    """The IMU stamps' offset against GNSS time, in windows, and its drift.

    Attributes
    ----------
    offset : float
        Seconds to add to the IMU stamps at ``epoch`` (``imu.time_offset``).
    drift : float
        Rate of that offset, s/s (``imu.time_drift``; 0 when not determined).
    epoch : float
        The IMU stamp at which ``offset`` holds (``imu.time_epoch``).
    drift_std : float
        One-sigma of the drift from the fit (s/s; inf with fewer than three windows).
    residual : float
        RMS of the windows' offsets about the fitted line, s.
    windows : ndarray, shape (k, 3)
        Each window kept: its centre (IMU stamp), offset (s) and the offset's standard
        error (s).
    drift_determined : bool
        Three windows or more spanning two minutes, and a drift larger than three times its
        sigma.
    """

    offset: float
    drift: float
    epoch: float
    drift_std: float
    residual: float
    windows: np.ndarray = field(repr=False)
    drift_determined: bool


@dataclass(frozen=True)
class TimeOffset:
    """IMU-to-GNSS time offset.

    Attributes
    ----------
    offset : float
        Seconds to *add* to the IMU stamps to put them on the GNSS time (negative: the IMU
        stamps are late, the samples were taken before their stamps).
    correlation : float
        Correlation coefficient of the heading and course increments at ``offset``.
    gain : float
        Slope of the course increments on the heading increments (about 1 for a vehicle).
    pairs : int
        Increment pairs used.
    lags, curve : ndarray, shape (k,)
        The correlation against the trial offset, s.
    slip : float
        With the sideslip fitted: how far ahead of the point that does not slide the
        course's point is, m (its course leads the heading by ``slip / speed`` in turns);
        0 otherwise.
    std : float
        One-sigma of ``offset``, s, the fit's other coefficients free
        (:func:`_offset_std`): large when the course's lead in turns and a time offset cannot
        be told apart (turns driven at one speed).
    """

    offset: float
    correlation: float
    gain: float
    pairs: int
    lags: np.ndarray = field(repr=False)
    curve: np.ndarray = field(repr=False)
    slip: float = 0.0
    std: float = math.inf


def _lowpass(t, y, width):
    """Centred moving mean of ``y`` (n, k) over ``width`` seconds (cumulative sums)."""
    c = np.concatenate([np.zeros((1, y.shape[1])), np.cumsum(y, axis=0)])
    lo = np.searchsorted(t, t - width / 2.0)
    hi = np.searchsorted(t, t + width / 2.0, side="right")
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def _heading(t, gyro, accel):
    """Integrated rate about the instantaneous down axis, rad, (n,).

    The down axis is that of the 1 s mean specific force ``f``.
    """
    down = -_lowpass(t, accel, 1.0)
    down /= np.linalg.norm(down, axis=-1, keepdims=True)
    rate = np.einsum("ij,ij->i", gyro, down)
    return np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])


def _course_pairs(gnss_t, vel_ned, span, min_speed):
    """Index pairs ``span`` apart with both ends moving, and their course increment.

    The increment is in rad.
    """
    speed = np.hypot(vel_ned[:, 0], vel_ned[:, 1])
    course = np.arctan2(vel_ned[:, 1], vel_ned[:, 0])
    dt = np.median(np.diff(gnss_t))
    step = max(1, int(round(span / dt)))
    i = np.arange(gnss_t.size - step)
    j = i + step
    ok = (speed[i] >= min_speed) & (speed[j] >= min_speed) \
        & (np.abs(gnss_t[j] - gnss_t[i] - step * dt) < 0.5 * dt)
    return i[ok], j[ok], wrap_angle(course[j[ok]] - course[i[ok]])


def estimate_time_offset(t, gyro, accel, gnss_t, vel_ned, max_offset=1.0, step=0.002,
                         span=0.5, min_speed=0.5, sideslip=False):
    """IMU-to-GNSS time offset from heading increments against course increments.

    The gyro rate about the vertical (from the 1 s mean specific force) is integrated to a
    heading; for GNSS epoch pairs ``span`` apart, both moving faster than ``min_speed``, the
    course increment is compared with the heading increment over the same interval of the
    IMU shifted by a trial offset. The offset maximizing their correlation is refined by a
    parabola through the best three trial offsets.

    With ``sideslip`` the course is that of a point ``l`` ahead of the one that does not
    slide (a car's rear axle), which leads the heading in a turn: ``course = heading + (l
    omega + c) / speed`` (``c`` a constant lateral speed, a mounting yaw's). The course
    increments are then fitted, for each trial offset, by least squares on the heading
    increments and the increments of ``omega / speed`` and ``1 / speed`` (``omega`` the
    IMU's rate about the vertical, its 0.5 s mean, at the shifted epoch); the curve is the
    multiple correlation. Without it that lead, ``l / speed`` (0.05-0.1 s for a car turning
    at 4-7 m/s), would be taken for a time offset.

    Parameters
    ----------
    t : array_like, shape (n,)
        IMU stamps, s.
    gyro, accel : array_like, shape (n, 3)
        Rate (rad/s), specific force (m/s^2), sensor axes.
    gnss_t : array_like, shape (k,)
        GNSS stamps, s, same time base.
    vel_ned : array_like, shape (k, 3)
        GNSS velocity, NED, m/s, valid at ``gnss_t``.
    max_offset, step, span : float
        Trial offsets ``-max_offset .. max_offset`` every ``step``, increment span, s.
    min_speed : float
        Speed, m/s, above which the course is used.
    sideslip : bool
        Fit the course's lead in turns too (above).

    Returns
    -------
    TimeOffset or None
        None with fewer than 20 usable pairs.
    """
    t = np.asarray(t, dtype=float)
    gnss_t = np.asarray(gnss_t, dtype=float)
    gyro, accel, vel_ned = (np.asarray(a, dtype=float) for a in (gyro, accel, vel_ned))
    heading = _heading(t, gyro, accel)
    i, j, d_course = _course_pairs(gnss_t, vel_ned, span, min_speed)
    inside = (gnss_t[i] - max_offset >= t[0]) & (gnss_t[j] + max_offset <= t[-1])
    i, j, d_course = i[inside], j[inside], d_course[inside]
    if i.size < 20:
        return None
    lags = np.arange(-max_offset, max_offset + step / 2.0, step)
    # a sample stamped s was taken at s + offset: the IMU heading at GNSS time T is h(T - offset)
    d_head = (np.interp(gnss_t[j][None, :] - lags[:, None], t, heading)
              - np.interp(gnss_t[i][None, :] - lags[:, None], t, heading))
    rate = _vertical_rate(t, gyro, accel)
    if sideslip:
        curve, slopes = _slip_fit(t, rate, gnss_t, vel_ned, i, j, d_course, d_head, lags)
    else:
        dc = d_course - d_course.mean()
        dh = d_head - d_head.mean(axis=1, keepdims=True)
        curve = (dh @ dc) / np.sqrt(np.sum(dh * dh, axis=1) * np.dot(dc, dc))
    k = int(np.argmax(curve))
    offset = lags[k]
    if 0 < k < lags.size - 1:
        a, b, c = curve[k - 1], curve[k], curve[k + 1]
        if a - 2 * b + c < 0:
            offset += 0.5 * step * (a - c) / (a - 2 * b + c)
    if sideslip:
        gain, slip = float(slopes[k, 0]), float(slopes[k, 1])
    else:
        gain, slip = float(np.dot(dh[k], dc) / np.dot(dh[k], dh[k])), 0.0
    columns = [d_head[k], np.ones(i.size)]
    if sideslip:
        columns += list(_slip_columns(t, rate, gnss_t, vel_ned, i, j, lags[k]))
    overlap = max(1, int(round(span / np.median(np.diff(gnss_t)))))
    std = _offset_std(t, rate, gnss_t, i, j, lags[k], np.column_stack(columns), d_course,
                      gain, overlap)
    return TimeOffset(offset=float(offset), correlation=float(curve[k]), gain=gain,
                      pairs=int(i.size), lags=lags, curve=curve, slip=slip, std=std)


def _vertical_rate(t, gyro, accel):
    """The rate about the 1 s mean down axis (its 0.5 s mean), rad/s, (n,)."""
    down = -_lowpass(t, accel, 1.0)
    down /= np.linalg.norm(down, axis=-1, keepdims=True)
    return _lowpass(t, np.einsum("ij,ij->i", gyro, down)[:, None], 0.5)[:, 0]


def _slip_columns(t, rate, gnss_t, vel_ned, i, j, lag):
    """The sideslip fit's increments of ``omega / speed`` and ``1 / speed`` at ``lag``."""
    inv_speed = 1.0 / np.maximum(np.hypot(vel_ned[:, 0], vel_ned[:, 1]), 1e-6)
    w_i = np.interp(gnss_t[i] - lag, t, rate)
    w_j = np.interp(gnss_t[j] - lag, t, rate)
    return w_j * inv_speed[j] - w_i * inv_speed[i], inv_speed[j] - inv_speed[i]


def _offset_std(t, rate, gnss_t, i, j, lag, x, d_course, gain, overlap):
    """One-sigma (s) of the time offset by least squares, the other coefficients free.

    The course increments' derivative with respect to the offset is ``gain`` times the
    rate's increment over the shifted interval; only its part outside the span of the other
    columns ``x`` (m, p) tells the offset. The residual's variance is inflated by
    ``overlap``, the epochs one increment spans (neighbouring increments share them).
    """
    jl = gain * (np.interp(gnss_t[j] - lag, t, rate) - np.interp(gnss_t[i] - lag, t, rate))
    coef, *_ = np.linalg.lstsq(x, d_course, rcond=None)
    resid = d_course - x @ coef
    dof = max(len(d_course) - x.shape[1] - 1, 1)
    sigma2 = float(resid @ resid) / dof * overlap
    q, _ = np.linalg.qr(x)
    jl_perp = jl - q @ (q.T @ jl)
    info = float(jl_perp @ jl_perp)
    return math.sqrt(sigma2 / info) if info > 0.0 else math.inf


def _slip_fit(t, rate, gnss_t, vel_ned, i, j, d_course, d_head, lags):
    """The course-on-heading fit with sideslip terms at each trial offset.

    The multiple correlation (k,) of the course increments on the heading increments and
    the increments of ``omega / speed`` and ``1 / speed``, and the slopes (k, 3), for each
    trial offset (:func:`estimate_time_offset`).
    """
    d_slip, d_inv = _slip_columns(t, rate, gnss_t, vel_ned, i, j, lags[:, None])
    d_inv = np.broadcast_to(d_inv, d_head.shape)
    x = np.stack([d_head, d_slip, d_inv, np.ones_like(d_head)], axis=-1)   # (k, p, 4)
    xtx = np.einsum("kpa,kpb->kab", x, x)
    xty = np.einsum("kpa,p->ka", x, d_course)
    coef = np.linalg.solve(xtx, xty[..., None])[..., 0]
    resid = d_course[None, :] - np.einsum("kpa,ka->kp", x, coef)
    total = np.sum((d_course - d_course.mean()) ** 2)
    curve = np.sqrt(np.clip(1.0 - np.sum(resid * resid, axis=1) / total, 0.0, 1.0))
    return curve, coef[:, :3]


def _local_ned(llh):
    llh = np.asarray(llh, dtype=float)
    return earth.llh_to_ned(llh, llh[0])


def position_velocities(gnss_t, llh):
    """The NED velocity of the positions themselves, at the fixes' stamps.

    Central differences ``(r[k+1] - r[k-1]) / (t[k+1] - t[k-1])`` (exact to the second
    order at ``t[k]``), only where both neighbours are one regular epoch away.

    Returns
    -------
    (t, vel) : ndarray (m,), (m, 3)
    """
    t = np.asarray(gnss_t, dtype=float)
    if t.size < 3:
        return np.zeros(0), np.zeros((0, 3))
    r = _local_ned(llh)
    dt = np.median(np.diff(t))
    before, after = t[1:-1] - t[:-2], t[2:] - t[1:-1]
    regular = (np.abs(before - dt) < 0.25 * dt) & (np.abs(after - dt) < 0.25 * dt)
    vel = (r[2:] - r[:-2]) / (t[2:] - t[:-2])[:, None]
    return t[1:-1][regular], vel[regular]


def gaussian_at(tq, t, values, sigma, reach=4):
    """``values`` (at sorted stamps ``t``) averaged with Gaussian weights at ``tq``.

    At each of ``tq``, over the ``reach`` samples on either side. With ``sigma`` the sample
    interval, the noise left does not depend on where ``tq`` falls between the samples
    (unlike linear interpolation, whose noise is least midway), so that a fit over trial
    time offsets does not prefer offsets that fall midway.
    """
    t = np.asarray(t, dtype=float)
    values = np.asarray(values, dtype=float)
    j = np.searchsorted(t, tq)[:, None] + np.arange(-reach, reach)[None, :]
    j = np.clip(j, 0, t.size - 1)
    w = np.exp(-0.5 * ((t[j] - np.asarray(tq, dtype=float)[:, None]) / sigma) ** 2)
    w /= w.sum(axis=1, keepdims=True)
    return np.einsum("qk,qkc->qc", w, values[j])


def velocity_time_offset(gnss_t, llh, vel_t, vel_ned, min_speed=0.5, max_offset=0.5,
                         step=0.005):
    """When the receiver's velocity is valid against its positions (module docstring).

    For trial offsets ``-max_offset .. max_offset``, the horizontal RMS of the velocity
    against the positions' velocity (:func:`position_velocities`, smoothed by
    :func:`gaussian_at`) at the velocity's stamp plus the offset, over the epochs moving
    faster than ``min_speed``; the minimum refined by a parabola. (Linear between fixes, the
    positions' noise would be halved midway between them, and a noisy receiver's velocity
    found valid half an epoch off.) Determined when the minimum lies inside the span and
    lowers the RMS at 0 by more than 10 % and more than three times its standard error, or
    when the RMS 0.1 s either side of it exceeds it by as much (a sharp minimum at 0).

    Returns
    -------
    VelocityOffset or None
        None with fewer than 40 moving velocity epochs inside the positions' span.
    """
    t_p, v_p = position_velocities(gnss_t, llh)
    vel_t = np.asarray(vel_t, dtype=float)
    vel_ned = np.asarray(vel_ned, dtype=float)
    if t_p.size < 10:
        return None
    speed = np.hypot(vel_ned[:, 0], vel_ned[:, 1])
    use = (speed >= min_speed) & (vel_t - max_offset >= t_p[0]) & (vel_t + max_offset <= t_p[-1])
    # both ends of the interpolation must be regular fixes (no gap in the positions)
    dt = np.median(np.diff(t_p))
    for sign in (-1.0, 1.0):
        k = np.clip(np.searchsorted(t_p, vel_t + sign * max_offset), 1, t_p.size - 1)
        use &= (t_p[k] - t_p[k - 1]) < 1.5 * dt
    if np.count_nonzero(use) < 40:
        return None
    tj, vj = vel_t[use], vel_ned[use, 0:2]
    lags = np.arange(-max_offset, max_offset + step / 2.0, step)
    curve = np.empty(lags.size)
    for i, lag in enumerate(lags):
        ref = gaussian_at(tj + lag, t_p, v_p[:, 0:2], dt)
        curve[i] = np.sqrt(np.mean(np.sum((vj - ref) ** 2, axis=1)))
    k = int(np.argmin(curve))
    offset = float(lags[k])
    if 0 < k < lags.size - 1:
        a, b, c = curve[k - 1], curve[k], curve[k + 1]
        if a - 2.0 * b + c > 0.0:
            offset += 0.5 * step * (a - c) / (a - 2.0 * b + c)
    at_zero = float(curve[int(np.argmin(np.abs(lags)))])
    best = float(curve[k])
    # the RMS's standard error, as a fraction: about 1 / sqrt(2 n)
    noise = at_zero / np.sqrt(2.0 * tj.size)
    interior = 0 < k < lags.size - 1
    # a minimum away from 0 that lowers the RMS at 0, or one at 0 that is sharp (the RMS a
    # tenth of a second either side is higher by as much): a receiver true at its stamps is
    # determined at 0, not left for a tune to move
    aside = min(float(curve[int(np.argmin(np.abs(lags - (lags[k] + d))))])
                for d in (-0.1, 0.1))
    determined = interior and (at_zero - best > max(0.1 * at_zero, 3.0 * noise)
                               or aside - best > max(0.1 * aside, 3.0 * noise))
    if not interior:
        offset = float(lags[k])
    return VelocityOffset(offset, at_zero, best, int(tj.size), bool(determined), lags, curve)


class _CourseFit:
    """A record's course increments and the IMU's regressors at any trial offset.

    The course increments of a record's GNSS epoch pairs and the IMU's regressors at any
    trial offset: heading increment, increments of ``omega / speed`` and of ``1 / speed``
    (:func:`~.calibration.estimate_time_offset` with ``sideslip``).
    """

    def __init__(self, t, gyro, accel, gnss_t, vel, span=0.5, min_speed=1.0):
        self.t = np.asarray(t, dtype=float)
        gyro, accel = np.asarray(gyro, dtype=float), np.asarray(accel, dtype=float)
        self.heading = _heading(self.t, gyro, accel)
        down = -_lowpass(self.t, accel, 1.0)
        down /= np.linalg.norm(down, axis=-1, keepdims=True)
        self.rate = _lowpass(self.t, np.einsum("ij,ij->i", gyro, down)[:, None], 0.5)[:, 0]
        self.gnss_t = np.asarray(gnss_t, dtype=float)
        vel = np.asarray(vel, dtype=float)
        self.i, self.j, self.d_course = _course_pairs(self.gnss_t, vel, span, min_speed)
        self.inv_speed = 1.0 / np.maximum(np.hypot(vel[:, 0], vel[:, 1]), 1e-6)
        self.mid = 0.5 * (self.gnss_t[self.i] + self.gnss_t[self.j])

    def design(self, lag, sel):
        """The regressors of the pairs ``sel`` at the trial offsets ``lag``.

        (..., p, 4) regressors of the pairs ``sel`` at the trial offsets ``lag`` (broadcast
        against the pairs: a sample stamped s was taken at s + lag).
        """
        ti, tj = self.gnss_t[self.i[sel]] - lag, self.gnss_t[self.j[sel]] - lag
        d_head = np.interp(tj, self.t, self.heading) - np.interp(ti, self.t, self.heading)
        d_slip = (np.interp(tj, self.t, self.rate) * self.inv_speed[self.j[sel]]
                  - np.interp(ti, self.t, self.rate) * self.inv_speed[self.i[sel]])
        d_inv = np.broadcast_to(self.inv_speed[self.j[sel]] - self.inv_speed[self.i[sel]],
                                d_head.shape)
        d_ay = (np.interp(tj, self.t, self.rate) / self.inv_speed[self.j[sel]]
                - np.interp(ti, self.t, self.rate) / self.inv_speed[self.i[sel]])
        return np.stack([d_head, d_slip, d_inv, d_ay, np.ones_like(d_head)], axis=-1)

    def inside(self, lo, hi, margin):
        """The pairs whose epochs lie in ``[lo, hi)`` and inside the IMU's span by margin."""
        a, b = self.gnss_t[self.i], self.gnss_t[self.j]
        return (self.mid >= lo) & (self.mid < hi) & (a - margin >= self.t[0]) \
            & (b + margin <= self.t[-1])

    def coefficients(self, line, sel):
        """The least-squares coefficients (4,) of the pairs ``sel`` at ``line(mid)``."""
        x = self.design(line(self.mid[sel]), sel)
        coef, *_ = np.linalg.lstsq(x, self.d_course[sel], rcond=None)
        return coef

    def offset(self, coef, sel, base, max_offset, step):
        """The offset minimizing the residual with ``coef`` fixed, and its error.

        The offset about ``base`` (per pair) minimizing the residual with ``coef`` fixed,
        and its standard error: ``(offset, se)``, or None.
        """
        lags = np.arange(-max_offset, max_offset + step / 2.0, step)
        x = self.design(base[None, :] + lags[:, None], sel)
        resid = self.d_course[sel][None, :] - x @ coef
        ss = np.sum(resid * resid, axis=1)
        k = int(np.argmin(ss))
        if not 0 < k < lags.size - 1:
            return None
        a, b, c = ss[k - 1], ss[k], ss[k + 1]
        curv = (a - 2.0 * b + c) / (step * step)
        if not curv > 0.0:
            return None
        best = lags[k] + 0.5 * step * (a - c) / (a - 2.0 * b + c)
        sigma2 = b / max(sel.sum() - 1, 1)
        # consecutive pairs share epochs: their residuals are correlated (x 2)
        return float(best), float(np.sqrt(2.0 * 2.0 * sigma2 / curv))


def _line_fit(x, y, se, rounds=3, reject=4.0):
    """A weighted straight line with outlying windows dropped.

    Weighted straight line ``y = a + b x`` with windows more than ``reject`` sigma off
    dropped (``rounds`` times): coefficients, covariance (scaled by the reduced chi-square
    when above 1), residual RMS and the mask kept.
    """
    keep = np.ones(x.size, dtype=bool)
    for _ in range(rounds):
        w = 1.0 / se[keep] ** 2
        design = np.column_stack([np.ones(keep.sum()), x[keep]])
        cov = np.linalg.inv(design.T @ (design * w[:, None]))
        coef = cov @ (design.T @ (w * y[keep]))
        resid = y - (coef[0] + coef[1] * x)
        new = np.abs(resid) <= reject * np.maximum(se, np.median(se))
        if new.sum() < 3 or np.array_equal(new, keep):
            break
        keep = new
    chi2 = float(np.sum((resid[keep] / se[keep]) ** 2)) / max(keep.sum() - 2, 1)
    return coef, cov * max(chi2, 1.0), float(np.sqrt(np.mean(resid[keep] ** 2))), keep


def imu_clock(t, gyro, accel, gnss_t, llh, window=60.0, max_offset=1.0, min_speed=1.0,
              step=0.002):
    """The IMU stamps' offset against GNSS time along the record, and its drift.

    The course is that of the positions themselves (:func:`position_velocities`), fitted
    with the heading increments and the course's lead in turns
    (:func:`~.calibration.estimate_time_offset` with ``sideslip``):

    1. the whole record gives the offset and the fit's coefficients (the gyro's gain, the
       slip);
    2. with those coefficients fixed, windows of ``window`` s overlapping by half each give
       an offset and its standard error (the curvature of the residual about its minimum);
    3. a weighted straight line through the windows' offsets (outliers dropped) gives the
       offset at the first stamp and the drift; steps 1-2 are repeated once with the stamps
       on that line, so that a drift does not blur the coefficients.

    Returns
    -------
    ImuClock or None
        None when the whole record's fit fails (too few moving epochs).
    """
    t = np.asarray(t, dtype=float)
    t_p, v_p = position_velocities(gnss_t, llh)
    whole = estimate_time_offset(t, gyro, accel, t_p, v_p, max_offset=max_offset,
                                 min_speed=min_speed, sideslip=True)
    if whole is None:
        return None
    fit = _CourseFit(t, gyro, accel, t_p, v_p, min_speed=min_speed)
    epoch = float(t[0])
    line = np.array([whole.offset, 0.0])
    result = None
    for _ in range(2):
        def on_line(x, c=line):
            return c[0] + c[1] * (x - epoch)
        every = fit.inside(-np.inf, np.inf, max_offset)
        coef = fit.coefficients(on_line, every)
        rows = []
        start = t_p[0] if t_p.size else t[0]
        while t_p.size and start + window <= t_p[-1] + 1e-9:
            sel = fit.inside(start, start + window, max_offset)
            if sel.sum() >= 20:
                got = fit.offset(coef, sel, on_line(fit.mid[sel]), 0.5, step)
                if got is not None:
                    rows.append((start + window / 2.0, on_line(start + window / 2.0)
                                 + got[0], got[1]))
            start += window / 2.0
        windows = np.array(rows).reshape(-1, 3)
        if len(windows) < 3 or windows[-1, 0] - windows[0, 0] < 120.0:
            spread = float(np.std(windows[:, 1])) if len(windows) else float("nan")
            return ImuClock(float(whole.offset), 0.0, epoch, np.inf, spread, windows, False)
        coef_line, cov, resid, keep = _line_fit(windows[:, 0] - epoch, windows[:, 1],
                                                windows[:, 2])
        line = coef_line
        result = (coef_line, cov, resid, windows[keep])
    coef_line, cov, resid, windows = result
    drift, drift_std = float(coef_line[1]), float(np.sqrt(cov[1, 1]))
    determined = abs(drift) > 3.0 * drift_std
    if not determined:
        return ImuClock(float(np.average(windows[:, 1], weights=windows[:, 2] ** -2)), 0.0,
                        epoch, drift_std, resid, windows, False)
    return ImuClock(float(coef_line[0]), drift, epoch, drift_std, resid, windows, True)


#: the positions' own velocity is the course when the receiver's velocity agrees with it to
#: this RMS (m/s, once on its validity time) or, without velocities, when the fixes' stated
#: horizontal sigma is below POSITIONS_PRECISE_M: an RTK receiver's, not a standalone one's
POSITIONS_AGREE_MS = 0.2
POSITIONS_PRECISE_M = 0.1


@dataclass(frozen=True)
class RecordingTiming:
    """A recording's timing, each quantity on its own (:func:`measure_timing`).

    Attributes
    ----------
    velocity : VelocityOffset or None
        When the receiver's velocity is valid against its positions.
    clock : ImuClock or None
        The IMU clock against the positions' course (None when the course is the
        receiver's velocity: its drift is not measured then).
    course_t, course_vel : ndarray
        The GNSS velocity the IMU is fitted to, valid at ``course_t``: the positions' own
        (``course_source`` 'positions') or the receiver's on its validity time
        ('velocity').
    course_source : str
        'positions', 'velocity' or '' (no GNSS velocity at all).
    notes : list of str
        What was measured and what was not, and why.
    """

    velocity: VelocityOffset | None
    clock: ImuClock | None
    course_t: np.ndarray = field(repr=False)
    course_vel: np.ndarray = field(repr=False)
    course_source: str
    notes: list


#: the stamps' jitter below this (s) is not written: the process noise it adds is under 2 %
#: of that of the 1.4 ms of a 0-5 ms stamp-on-publish jitter
STAMP_JITTER_MIN = 2e-4


def stamp_jitter(t):
    """The standard deviation of the stamps' jitter about the true sample times (s).

    A jitter ``d_k`` (independent, sigma ``s``) makes each interval ``T_k + d_k - d_(k-1)``:
    the intervals' autocovariance is ``-s^2`` at lag 1 and 0 at lag 2, where the sample
    times' own variations (a sensor whose interval alternates, a scheduler) give lags 1 and
    2 alike. So ``s^2 = max(gamma_2 - gamma_1, 0)``, over the positive intervals up to 2.5
    medians (not across gaps; a jitter as large as the interval stays inside). NaN for
    fewer than 100 of them.
    """
    d = np.diff(np.asarray(t, dtype=float))
    d = d[np.isfinite(d)]
    if d.size < 100:
        return math.nan
    med = float(np.median(d))
    d = d[(d > 0.0) & (d < 2.5 * med)]
    if d.size < 100:
        return math.nan
    x = d - d.mean()
    g1 = float(np.mean(x[1:] * x[:-1]))
    g2 = float(np.mean(x[2:] * x[:-2]))
    return math.sqrt(max(g2 - g1, 0.0))


def measure_timing(t, gyro, accel, gnss):
    """The timing of a recording: the velocity's validity, the course, the IMU clock.

    Parameters
    ----------
    t, gyro, accel : IMU stamps (s), rate (rad/s), specific force (m/s^2), sensor axes.
    gnss : mapping
        ``read_bag_arrays``'s ``gnss``: fixes (``t``, ``llh``, ``std_pos_ned``,
        ``status``) and velocities (``vel_t``, ``vel_n``), either optional.

    Returns
    -------
    RecordingTiming
    """
    notes = []
    fix_t, llh = np.asarray(gnss.get("t", ())), np.asarray(gnss.get("llh", np.empty((0, 3))))
    if len(fix_t):
        good = np.all(np.isfinite(llh), axis=1) & (np.asarray(gnss.get(
            "status", np.zeros(len(fix_t)))) >= 0)
        fix_t, llh = fix_t[good], llh[good]
    vel_t, vel = gnss.get("vel_t"), gnss.get("vel_n")
    has_vel = vel_t is not None and len(vel_t) >= 2
    velocity = None
    if has_vel and len(fix_t) >= 10:
        velocity = velocity_time_offset(fix_t, llh, vel_t, vel)
        if velocity is None:
            notes.append("gnss.vel_time_offset: fewer than 40 moving velocity epochs "
                         "between regular fixes")
        elif not velocity.determined:
            notes.append(f"gnss.vel_time_offset: not determined (best {velocity.offset:+.3f} "
                         f"s lowers the velocity's RMS against the positions' from "
                         f"{velocity.rms_at_zero:.3f} to {velocity.rms_best:.3f} m/s only)")
    precise = False
    if velocity is not None:
        precise = velocity.rms_best <= POSITIONS_AGREE_MS
    elif len(fix_t) >= 10:
        std = np.asarray(gnss.get("std_pos_ned", np.full((len(good), 3), np.nan)))[good]
        sigma = np.hypot(std[:, 0], std[:, 1])
        precise = bool(np.isfinite(sigma).any() and np.nanmedian(sigma) <= POSITIONS_PRECISE_M)
    if precise:
        course_t, course_vel = position_velocities(fix_t, llh)
        source = "positions"
        clock = imu_clock(t, gyro, accel, fix_t, llh)
        if clock is None:
            notes.append("imu.time_offset: too few moving epochs against the positions' course")
    elif has_vel:
        shift = velocity.offset if velocity is not None and velocity.determined else 0.0
        course_t, course_vel = np.asarray(vel_t, dtype=float) + shift, np.asarray(vel)
        source, clock = "velocity", None
        notes.append("imu.time_drift: not measured (the positions are not precise enough for "
                     "a course of their own; the receiver's velocity is the course)")
    else:
        course_t, course_vel, source, clock = np.zeros(0), np.zeros((0, 3)), "", None
    return RecordingTiming(velocity, clock, course_t, course_vel, source, notes)
