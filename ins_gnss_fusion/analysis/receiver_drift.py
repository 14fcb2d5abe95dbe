"""How fast a receiver's position error wanders, from its own fixes and velocities.

The figure is the ``gnss.pos_rw`` parameter, measured without a reference. A receiver's velocity
(Doppler) does not share the slow error of its position (multipath, atmosphere, a float solution),
so the running sum of the steps ``d = (p_(k+1) - p_k) - (v_k + v_(k+1)) / 2 (t_(k+1) - t_k)`` (NED
metres, each step on the tangent plane of its first fix) is the position error up to a constant,
plus the white noise of the fixes and the integrated noise of the velocities. The variance of its
change over a lag ``L`` is ``var(L) = 2 s^2 + q L`` for a random walk of PSD ``q`` (m^2/s) and
white fix noise of sigma ``s``: :func:`receiver_drift` fits that line to the variances at the lags
of :data:`LAGS_S` (tens of seconds) per axis, and ``sqrt(q)`` of its slope is the ``gnss.pos_rw``
that states it (m/sqrt(s)); the intercept is the white part. The derivation, and why the velocity
noise is left out: see docs/notes/analysis.md, "ins_gnss_fusion.analysis.receiver_drift".

A lag table whose ``var / L`` is about flat says the wander is a random walk on those scales;
one falling with ``L`` says a bounded (Gauss-Markov) error or white noise (slope near zero:
nothing to state).
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from ins_gnss_fusion.core import earth
from ins_gnss_fusion.frames import fix_status_usable

__all__ = ["LAGS_S", "MAX_STEP_S", "receiver_drift"]

#: lags (s) over which the wander is measured
LAGS_S = (10.0, 20.0, 30.0, 60.0)
#: a step between fixes longer than this (s) breaks the running sum (a gap)
MAX_STEP_S = 1.0


def _velocity_at(gnss: Mapping[str, Any], t: np.ndarray) -> np.ndarray:
    vel = np.asarray(gnss["vel_n"], dtype=float).reshape(-1, 3)
    vt = np.asarray(gnss.get("vel_t", gnss["t"]), dtype=float).reshape(-1)
    if vt.size != vel.shape[0]:
        raise ValueError(f"{vt.size} velocity stamps for {vel.shape[0]} velocities")
    ok = np.isfinite(vt) & np.all(np.isfinite(vel), axis=1)
    vt, vel = vt[ok], vel[ok]
    if vt.size < 2:
        raise ValueError("receiver drift: fewer than two usable GNSS velocities")
    order = np.argsort(vt, kind="stable")
    vt, vel = vt[order], vel[order]
    out = np.column_stack([np.interp(t, vt, vel[:, i]) for i in range(3)])
    # no velocity near a fix: not used (an interpolation across a gap is not a measurement)
    j = np.clip(np.searchsorted(vt, t), 1, vt.size - 1)
    near = np.minimum(np.abs(vt[j] - t), np.abs(vt[j - 1] - t)) <= MAX_STEP_S
    out[~near] = np.nan
    return out


def receiver_drift(gnss: Mapping[str, Any], lags: Sequence[float] = LAGS_S) -> dict:
    """The random walk of the receiver's position error (see the module docstring).

    Parameters
    ----------
    gnss : mapping
        ``t`` (m,) s and ``llh`` (m, 3) rad/rad/m of the fixes; ``vel_n`` (k, 3) NED m/s
        with ``vel_t`` (k,) s (or at the fixes' own stamps when ``vel_t`` is absent): the
        ``gnss`` section of ``data.bag_read.read_bag_arrays``, or the Turin dataset's.
        With ``status`` (m,), the fixes the node refuses are left out
        (:func:`ins_gnss_fusion.frames.fix_status_usable`).
    lags : sequence of float
        The lags, s.

    Returns
    -------
    dict
        ``lags_s`` (k,), ``var_m2`` (k, 3) the variance of the error's change over each lag
        (N, E, D), ``pairs`` (k,) how many pairs each holds, ``psd_m2_s`` (3,) the slope
        of ``var`` against the lag (least squares, at least 0), ``white_m2`` (3,) its
        intercept, ``pos_rw`` (3,) the square root of the slope (m/sqrt(s)), ``steps`` and
        ``gaps`` (the steps used, the breaks).
    """
    t = np.asarray(gnss["t"], dtype=float).reshape(-1)
    llh = np.asarray(gnss["llh"], dtype=float).reshape(-1, 3)
    ok = np.isfinite(t) & np.all(np.isfinite(llh), axis=1)
    if "status" in gnss:
        ok &= fix_status_usable(np.asarray(gnss["status"]).reshape(-1))
    t, llh = t[ok], llh[ok]
    order = np.argsort(t, kind="stable")
    t, llh = t[order], llh[order]
    if t.size < 3:
        raise ValueError("receiver drift: fewer than three usable fixes")
    vel = _velocity_at(gnss, t)
    dt = np.diff(t)
    step = earth.llh_delta_to_ned(llh[1:], llh[:-1]) - 0.5 * (vel[1:] + vel[:-1]) * dt[:, None]
    good = (dt > 0.0) & (dt <= MAX_STEP_S) & np.all(np.isfinite(step), axis=1)
    # the running sum within each stretch of good steps; a bad step starts a new stretch
    segment = np.concatenate([[0], np.cumsum(~good)])
    err = np.concatenate([np.zeros((1, 3)), np.cumsum(np.where(good[:, None], step, 0.0),
                                                      axis=0)])
    lags = np.asarray(lags, dtype=float).reshape(-1)
    var = np.full((lags.size, 3), np.nan)
    pairs = np.zeros(lags.size, dtype=int)
    for i, lag in enumerate(lags):
        j = np.searchsorted(t, t + lag)
        inside = j < t.size
        a = np.flatnonzero(inside)
        b = j[inside]
        keep = (segment[a] == segment[b]) & (np.abs(t[b] - t[a] - lag) <= 0.1 * lag)
        a, b = a[keep], b[keep]
        pairs[i] = a.size
        if a.size:
            d = err[b] - err[a]
            var[i] = np.mean(d * d, axis=0)
    used = pairs > 0
    if used.sum() < 2:
        raise ValueError("receiver drift: fewer than two lags with a stretch of fixes that "
                         "long")
    slope, white = np.polyfit(lags[used], var[used], 1)
    psd = np.maximum(slope, 0.0)
    return {"lags_s": lags, "var_m2": var, "pairs": pairs, "psd_m2_s": psd,
            "white_m2": white, "pos_rw": np.sqrt(psd), "steps": int(good.sum()),
            "gaps": int((~good).sum())}
