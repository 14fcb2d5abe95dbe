"""A wheel odometer's scale factor and time offset against the GNSS speed.

:func:`fit_wheel_scale` takes the odometer's forward speeds and the GNSS velocities of one
recording and finds the scale factor error ``k`` (the odometer reads ``(1 + k)`` times the
true speed: a tyre's effective radius off by ``k``) and the odometer's time offset (added to
its stamps, as ``wheel.time_offset``), by least squares over the GNSS epochs where the
vehicle drives straight and fast enough:

* the GNSS speed is the norm of its velocity (the road's slope is in the wheels' speed too),
  taken at the velocity's own stamps plus ``vel_time_offset`` (its validity time,
  :mod:`ins_gnss_fusion.analysis.timing`);
* the epochs used: speed at least ``min_speed`` (a wheel's quantization and creep weigh
  less), course rate at most ``max_course_rate`` (in a turn the antenna's and the rear axle's
  speeds differ by the lever arm), odometer samples on both sides within ``max_gap``;
* the odometer's speed is taken Gaussian-weighted over ``SMOOTH_S`` (zero phase): its
  white noise interpolated between samples would otherwise be least midway between them,
  and the fit would prefer offsets that put the epochs there;
* for each time offset of a grid (``lags``) the odometer is interpolated to the epochs less
  the offset and ``1 + k = sum(w s) / sum(s^2)``; the offset of the least residual, refined
  by a parabola through its neighbours, is the estimate; its one-sigma comes from the
  residual's curvature there (``2 sigma^2 / RSS''``). Residuals beyond 4 robust sigmas
  (a wheel that slipped, a GNSS glitch) are left out and the fit made again.

The scale's one-sigma is the residual's ``sigma / sqrt(sum(s^2))``; it is ``determined``
when at least ``MIN_EPOCHS`` epochs remain and that sigma is below ``MAX_SCALE_STD``; the
offset when its minimum is inside the grid and its sigma below ``MAX_OFFSET_STD``.
"""
import math
from dataclasses import dataclass

import numpy as np

from .timing import gaussian_at

#: the fewest GNSS epochs that make a determined scale, and its largest one-sigma
MIN_EPOCHS = 50
MAX_SCALE_STD = 0.002
#: the largest one-sigma (s) of a determined time offset
MAX_OFFSET_STD = 0.02
#: the one-sigma (s) of the Gaussian that smooths the odometer's speed
SMOOTH_S = 0.1
#: the offsets tried (s, added to the odometer's stamps)
LAGS = np.round(np.arange(-0.5, 0.5 + 1e-9, 0.005), 6)


@dataclass(frozen=True)
class WheelScaleFit:
    """What :func:`fit_wheel_scale` found (module docstring).

    ``scale`` k and ``scale_std``; ``time_offset`` (s) and ``time_offset_std`` (None when
    not determined); ``epochs`` used; ``determined`` (the scale); ``note`` (a line).
    """

    scale: float
    scale_std: float
    time_offset: float
    time_offset_std: float | None
    epochs: int
    determined: bool
    note: str


def _usable(gnss_t, vel, min_speed, max_course_rate):
    """Mask of the GNSS epochs fast enough and straight enough, and their speeds."""
    speed = np.linalg.norm(vel, axis=1)
    course = np.unwrap(np.arctan2(vel[:, 1], vel[:, 0]))
    if len(gnss_t) >= 3:
        rate = np.gradient(course, gnss_t)
    else:
        rate = np.full(len(gnss_t), np.inf)
    ok = np.isfinite(speed) & (speed >= min_speed) & (np.abs(rate) <= max_course_rate)
    return ok, speed


def _interp_at(t, wheel_t, wheel_speed, max_gap):
    """The odometer's smoothed speed at ``t``, NaN where no samples within ``max_gap``.

    Gaussian-weighted over ``SMOOTH_S`` (:func:`~.timing.gaussian_at`).
    """
    j = np.searchsorted(wheel_t, t)
    inside = (j > 0) & (j < len(wheel_t))
    jj = np.clip(j, 1, len(wheel_t) - 1)
    gap = wheel_t[jj] - wheel_t[jj - 1]
    dt = float(np.median(np.diff(wheel_t)))
    reach = max(1, int(math.ceil(3.0 * SMOOTH_S / dt))) if dt > 0.0 else 1
    out = gaussian_at(t, wheel_t, wheel_speed[:, None], SMOOTH_S, reach)[:, 0]
    return np.where(inside & (gap <= max_gap), out, np.nan)


def _fit_at(lag, t, s, wheel_t, wheel_speed, max_gap, keep=None):
    """``(1 + k, rss, n, residuals)`` of the epochs at one offset."""
    w = _interp_at(t - lag, wheel_t, wheel_speed, max_gap)
    ok = np.isfinite(w) if keep is None else (np.isfinite(w) & keep)
    if np.count_nonzero(ok) < 2:
        return math.nan, math.inf, 0, np.full(len(t), np.nan)
    gain = float(w[ok] @ s[ok] / (s[ok] @ s[ok]))
    res = np.where(ok, w - gain * s, np.nan)
    return gain, float(np.nansum(res ** 2)), int(np.count_nonzero(ok)), res


def _best_lag(lags, t, s, wheel_t, wheel_speed, max_gap, keep):
    """Index of the offset of least residual per epoch, and each offset's (rss, n)."""
    stats = [_fit_at(lag, t, s, wheel_t, wheel_speed, max_gap, keep)[1:3] for lag in lags]
    per = np.array([rss / n if n else np.inf for rss, n in stats])
    return int(np.argmin(per)), stats


def fit_wheel_scale(wheel_t, wheel_speed, gnss_t, gnss_vel_n, *, vel_time_offset=0.0,
                    min_speed=3.0, max_course_rate=0.05, max_gap=0.5,
                    lags=LAGS) -> WheelScaleFit:
    """The odometer's scale factor error and time offset against the GNSS speed.

    ``wheel_t`` (k,) s and ``wheel_speed`` (k,) m/s; ``gnss_t`` (m,) s and ``gnss_vel_n``
    (m, 3) NED m/s, valid at ``gnss_t + vel_time_offset``. Module docstring for the rest.
    """
    wt = np.asarray(wheel_t, dtype=float)
    ws = np.asarray(wheel_speed, dtype=float)
    finite = np.isfinite(wt) & np.isfinite(ws)
    order = np.argsort(wt[finite], kind="stable")
    wt, ws = wt[finite][order], ws[finite][order]
    gt = np.asarray(gnss_t, dtype=float) + float(vel_time_offset)
    vel = np.asarray(gnss_vel_n, dtype=float).reshape(-1, 3)
    ok, speed = _usable(gt, vel, min_speed, max_course_rate)
    t, s = gt[ok], speed[ok]
    if len(wt) < 2 or len(t) < 2:
        return WheelScaleFit(0.0, math.inf, 0.0, None, int(len(t)), False,
                             f"wheel.scale: not determined ({len(t)} GNSS epochs straight and "
                             f"faster than {min_speed:g} m/s, {len(wt)} odometer samples)")
    lags = np.asarray(lags, dtype=float)
    keep = None
    for _ in range(2):                   # the fit, then again without its outliers
        i, stats = _best_lag(lags, t, s, wt, ws, max_gap, keep)
        _, _, _, res = _fit_at(lags[i], t, s, wt, ws, max_gap, keep)
        mad = np.nanmedian(np.abs(res - np.nanmedian(res)))
        keep = np.isfinite(res) & (np.abs(res) <= 4.0 * 1.4826 * max(mad, 1e-6))
    gain, rss, n, _ = _fit_at(lags[i], t, s, wt, ws, max_gap, keep)
    lag, lag_std = float(lags[i]), None
    if 0 < i < len(lags) - 1 and n > 2:
        r0, r1, r2 = (stats[j][0] for j in (i - 1, i, i + 1))
        h = float(lags[i + 1] - lags[i])
        curv = (r0 - 2.0 * r1 + r2) / h ** 2
        if curv > 0.0:
            lag = float(lags[i] + 0.5 * h * (r0 - r2) / (r0 - 2.0 * r1 + r2))
            gain, rss, n, _ = _fit_at(lag, t, s, wt, ws, max_gap, keep)
            lag_std = math.sqrt(2.0 * (rss / (n - 1)) / curv)
    sigma = math.sqrt(rss / max(n - 1, 1))
    scale_std = sigma / math.sqrt(float(s[keep] @ s[keep])) if n else math.inf
    determined = n >= MIN_EPOCHS and scale_std <= MAX_SCALE_STD
    offset_ok = lag_std is not None and lag_std <= MAX_OFFSET_STD
    k = gain - 1.0
    note = (f"wheel.scale {k:+.5f} +/- {scale_std:.5f} from {n} GNSS epochs straight and faster "
            f"than {min_speed:g} m/s" + (f", odometer time offset {lag:+.3f} +/- "
                                         f"{lag_std:.3f} s" if offset_ok else
                                         ", its time offset not determined"))
    if not determined:
        note = f"wheel.scale: not determined ({note})"
    return WheelScaleFit(k, scale_std, lag if offset_ok else 0.0,
                         lag_std if offset_ok else None, n, determined, note)
