"""A source's GNSS and wheel odometry as the filter's measurements.

It is the one builder for every offline path. A source's GNSS is a dict of arrays, the form
:func:`ins_gnss_fusion.data.bag_read.read_bag_arrays` gives (``t``, ``llh``, ``pos_cov_ned``,
``status``; ``vel_t``, ``vel_n``, ``vel_cov_ned``); :func:`turin_gnss` makes the Turin
dataset's fixes into it.
"""
import math

import numpy as np

from ..core.attitude import mount_matrix
from ..core.measurements import GnssPosition, GnssVelocity
from ..core.odometry import odometry_measurements
from ..frames import fix_status_usable


def turin_gnss(gnss, keep=None):
    """The Turin dataset's fixes as a source's GNSS arrays.

    The fixes are a :class:`~ins_gnss_fusion.data.turin.GnssData`; ``keep``: a mask of the
    fixes to take. Every fix is usable, the dataset's stated sigmas are the covariances, the
    velocity is at the stamp of its fix.
    """
    rows = np.arange(len(gnss.t)) if keep is None else np.flatnonzero(keep)
    cov_p = np.diag(np.square(gnss.std_pos_ned))
    cov_v = np.diag(np.square(gnss.std_vel_ned))
    t = np.asarray(gnss.t, dtype=float)[rows]
    return {"t": t, "llh": np.column_stack([gnss.lat, gnss.lon, gnss.h])[rows],
            "pos_cov_ned": np.broadcast_to(cov_p, (len(rows), 3, 3)),
            "vel_t": t, "vel_n": np.asarray(gnss.vel_n)[rows],
            "vel_cov_ned": np.broadcast_to(cov_v, (len(rows), 3, 3))}


def gnss_measurements(gnss, params, schedule=None, t_first=None):
    """The GNSS arrays ``gnss`` as position and velocity measurements of the antenna.

    The velocity with ``gnss.use_velocity``; each at its own stamp, outside the
    ``schedule``'s outages (counted from ``t_first``), in (stamp, kind) order. A fix the node
    would refuse (:func:`~ins_gnss_fusion.frames.fix_status_usable`) is left out as the node
    leaves it; a covariance of zeros (none given) is replaced by ``gnss.pos_std``,
    ``gnss.vel_std``.
    """
    lever = params.gnss.lever_arm_b
    out = []
    for key, t_key, kind, std, use in (
            ("llh", "t", GnssPosition, params.gnss.pos_std, True),
            ("vel_n", "vel_t", GnssVelocity, params.gnss.vel_std, params.gnss.use_velocity)):
        if not use or key not in gnss:
            continue
        t = np.asarray(gnss[t_key], dtype=float)
        keep = np.ones(len(t), bool)
        if schedule is not None and len(schedule):
            keep &= ~schedule.in_outage(t, t_first)
        if key == "llh" and "status" in gnss:
            keep &= fix_status_usable(gnss["status"])
        covs = gnss["pos_cov_ned" if key == "llh" else "vel_cov_ned"]
        default = np.diag(np.square(std))
        values = gnss[key]
        for i in np.flatnonzero(keep):
            cov = covs[i] if np.any(covs[i]) else default
            out.append(kind(float(t[i]), values[i], cov, lever))
    out.sort(key=lambda m: (m.t, m.order))
    return out


def wheel_measurements(wheel, params):
    """A source's wheel arrays as measurements with ``wheel.enabled`` (else none).

    ``wheel``: ``t`` (k,) s, ``speed`` (k,) m/s and optionally ``yaw_rate`` (k,) rad/s,
    ``speed_std``, ``yaw_rate_std`` (k,) (NaN: the configured sigma) and ``child_frame`` (the
    form :func:`ins_gnss_fusion.data.bag_read.read_bag_arrays` gives; None or empty: none), in
    (stamp, kind) order. The stamps are the sensor's: the engine adds ``wheel.time_offset``.
    ValueError when the odometry is not of ``base_frame`` (the node refuses every message).
    """
    config = params.wheel
    if not config.enabled or not wheel or not len(wheel.get("t", ())):
        return []
    child = wheel.get("child_frame")
    if child is not None and child != params.node.base_frame:
        raise ValueError(f"wheel odometry: child_frame_id '{child}' is not base_frame "
                         f"'{params.node.base_frame}' (its twist must be base_frame's)")
    mat_vb = mount_matrix(params.aids.nhc_mount_rpy, "frd")
    n = len(wheel["t"])
    rates = wheel.get("yaw_rate")
    speed_std = _sigmas(wheel.get("speed_std"), n)
    rate_std = _sigmas(wheel.get("yaw_rate_std"), n)
    out = []
    for i, t in enumerate(np.asarray(wheel["t"], dtype=float).tolist()):
        rate = None if rates is None else float(rates[i])
        out += odometry_measurements(config, mat_vb, t, float(wheel["speed"][i]), rate,
                                     speed_std[i], rate_std[i])
    return out


def _sigmas(values, n):
    """Per-sample sigmas as a list, None where NaN or not given (the configured one)."""
    if values is None:
        return [None] * n
    return [None if not math.isfinite(v) else v for v in np.asarray(values, float).tolist()]


def merged(*lists):
    """Measurement lists as one, in (stamp, kind) order."""
    return sorted((m for ms in lists for m in ms), key=lambda m: (m.t, m.order))
