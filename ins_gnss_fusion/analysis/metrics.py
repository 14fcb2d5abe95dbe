"""Accuracy metrics of a solution against the reference: the paper's outage table.

Everything here is numpy (plus :mod:`ins_gnss_fusion.core`); only :func:`nees_summary`
imports ``scipy.stats`` for the chi-square quantiles.

The paper's figure of merit (Al Bitar & Gavrilov 2019, the table after Fig. 8): for each
navigation parameter x and each of the n = 7 simulated GNSS outages i,
``RMSE_i(x)`` is the RMS of the error of x from the start of outage i to ``T_OFF`` seconds
into it, and ``a(x) = (1/n) sum_i RMSE_i(x)``, tabulated for T_OFF = 10, 20, ..., 60 s.

Errors (:func:`solution_errors`) are *estimate minus reference* at the reference epochs
(1 Hz for Turin) inside the solution's time span. The solution is linearly interpolated to
those epochs (angles unwrapped first). Units follow the paper's table: latitude and
longitude errors in rad, height and E_XYZ in m, velocities in m/s, attitude in degrees
(wrapped to (-180, 180]). ``E_XYZ`` is the 3-D distance between the two positions in ECEF.

Outage windows: the samples of outage i used at ``T_OFF`` are the reference epochs t with
``start_i <= t <= start_i + T_OFF`` (both inclusive, with a 1 microsecond tolerance for
floating-point times). At 1 Hz that is ``T_OFF + 1`` samples when the start falls on an
epoch.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.attitude import dcm_from_euler

__all__ = [
    "PARAMS",
    "PARAM_UNITS",
    "PARAM_ERROR_KEY",
    "PAPER_T_OFFS",
    "PAPER_TABLE",
    "PAPER_TABLE_TEXT",
    "G_STANDARD",
    "RAD_S_TO_DEG_H",
    "MS2_TO_MG",
    "wrap_deg",
    "solution_errors",
    "outage_table",
    "accuracy_stats",
    "gnss_on_stats",
    "gnss_error_series",
    "gnss_errors",
    "receiver_bridge",
    "nees",
    "nees_summary",
    "solution_nees",
    "final_bias_errors",
]

#: The rows of the paper's table, in its order.
PARAMS = ("phi", "lambda", "h", "E_XYZ", "v_N", "v_E", "v_D", "roll", "pitch", "yaw")

#: Unit of each row (as in the paper).
PARAM_UNITS = {"phi": "rad", "lambda": "rad", "h": "m", "E_XYZ": "m", "v_N": "m/s",
               "v_E": "m/s", "v_D": "m/s", "roll": "deg", "pitch": "deg", "yaw": "deg",
               "horizontal": "m"}

#: Which series of :func:`solution_errors` each row is computed from.
PARAM_ERROR_KEY = {"phi": "lat", "lambda": "lon", "h": "h", "E_XYZ": "e_xyz", "v_N": "vn",
                   "v_E": "ve", "v_D": "vd", "roll": "roll", "pitch": "pitch", "yaw": "yaw",
                   "horizontal": "horizontal"}

#: The columns of the paper's table: T_OFF, s.
PAPER_T_OFFS = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0)

#: The paper's table as printed (docs/paper_summary.md), a(x) per T_OFF, in its units.
PAPER_TABLE_TEXT = {
    "phi": ("2.0e-7", "3.6e-7", "6.0e-7", "9.4e-7", "1.4e-6", "2.0e-6"),
    "lambda": ("4.8e-7", "10e-7", "18e-7", "2.6e-6", "3.7e-6", "4.9e-6"),
    "h": ("2.00", "2.40", "2.60", "2.68", "2.74", "2.86"),
    "E_XYZ": ("3.01", "5.67", "8.82", "12.74", "17.71", "24.02"),
    "v_N": ("0.134", "0.196", "0.288", "0.351", "0.453", "0.595"),
    "v_E": ("0.281", "0.420", "0.515", "0.604", "0.723", "0.852"),
    "v_D": ("0.036", "0.037", "0.039", "0.039", "0.040", "0.044"),
    "roll": ("0.072", "0.086", "0.098", "0.107", "0.119", "0.132"),
    "pitch": ("0.085", "0.088", "0.099", "0.109", "0.118", "0.127"),
    "yaw": ("1.613", "1.670", "1.720", "1.777", "1.840", "1.898"),
}

#: The paper's table as numbers: ``PAPER_TABLE[param][j]`` is a(param) at ``PAPER_T_OFFS[j]``.
PAPER_TABLE = {k: tuple(float(v) for v in row) for k, row in PAPER_TABLE_TEXT.items()}

#: Standard gravity for milli-g, m/s^2.
G_STANDARD = 9.80665
#: rad/s to deg/h.
RAD_S_TO_DEG_H = 180.0 / np.pi * 3600.0
#: m/s^2 to mg.
MS2_TO_MG = 1000.0 / G_STANDARD

_EPS_T = 1e-6


def _field(obj: Any, name: str) -> np.ndarray:
    """``obj.name`` or ``obj[name]`` as a float array."""
    if isinstance(obj, Mapping):
        return np.asarray(obj[name], dtype=float)
    return np.asarray(getattr(obj, name), dtype=float)


def wrap_deg(a: Any) -> np.ndarray:
    """Wrap angles in degrees to (-180, 180]."""
    return 180.0 - (180.0 - np.asarray(a, dtype=float)) % 360.0


def _wrap_rad(a: Any) -> np.ndarray:
    return np.pi - (np.pi - np.asarray(a, dtype=float)) % (2.0 * np.pi)


# --------------------------------------------------------------------------------------
# Errors against the reference
# --------------------------------------------------------------------------------------

def solution_errors(sol: Mapping[str, Any], ref: Any) -> dict[str, np.ndarray]:
    """Errors of a solution at the reference epochs within the solution's time span.

    Parameters
    ----------
    sol : mapping
        A solution (:mod:`ins_gnss_fusion.analysis.solution_io` columns; the ``*_std``
        columns and ``gnss_on`` are optional).
    ref : Reference or mapping
        Has ``t, lat, lon, h`` (n,), ``vel_n`` (n, 3), ``roll, pitch, yaw`` (n,).

    Returns
    -------
    dict str -> ndarray, m samples (estimate minus reference)
        ``t`` (s), ``ref_index`` (int, index into ``ref``), ``lat``, ``lon`` (rad),
        ``h`` (m), ``north``, ``east``, ``down`` (m, curvilinear difference at the
        reference point), ``horizontal`` (m), ``e_xyz`` (m, ECEF distance), ``vn``, ``ve``,
        ``vd`` (m/s), ``roll``, ``pitch``, ``yaw`` (deg, wrapped to (-180, 180]),
        ``gnss_on`` (int8: 1 only when the solution samples on both sides of the epoch have
        ``gnss_on == 1``; all ones when the solution has no ``gnss_on``) and, when the
        solution has them, ``std_ned`` (m, 3), ``std_vel`` (m/s, 3), ``std_att`` (rad, 3)
        interpolated one-sigma values.

    Raises
    ------
    ValueError
        When no reference epoch lies inside the solution's span.
    """
    ts = np.asarray(sol["t"], dtype=float)
    tr = _field(ref, "t")
    keep = (tr >= ts[0] - _EPS_T) & (tr <= ts[-1] + _EPS_T)
    idx = np.flatnonzero(keep)
    if idx.size == 0:
        raise ValueError(f"no reference epoch inside the solution's span "
                         f"[{ts[0]:.3f}, {ts[-1]:.3f}] s (reference "
                         f"[{tr[0]:.3f}, {tr[-1]:.3f}] s)")
    t = np.clip(tr[idx], ts[0], ts[-1])

    def at(values: Any, unwrap: bool = False) -> np.ndarray:
        v = np.asarray(values, dtype=float)
        if unwrap:
            v = np.unwrap(v)
        return np.interp(t, ts, v)

    lat = at(sol["lat"])
    lon = _wrap_rad(at(sol["lon"], unwrap=True))
    h = at(sol["h"])
    r_lat, r_lon, r_h = _field(ref, "lat")[idx], _field(ref, "lon")[idx], _field(ref, "h")[idx]
    llh_est = np.column_stack((lat, lon, h))
    llh_ref = np.column_stack((r_lat, r_lon, r_h))
    ned = earth.llh_delta_to_ned(llh_est, llh_ref)
    e_xyz = np.linalg.norm(earth.llh_to_ecef(llh_est) - earth.llh_to_ecef(llh_ref), axis=1)
    vel_ref = _field(ref, "vel_n")[idx]
    out: dict[str, np.ndarray] = {
        "t": tr[idx].copy(),
        "ref_index": idx,
        "lat": lat - r_lat,
        "lon": _wrap_rad(lon - r_lon),
        "h": h - r_h,
        "north": ned[:, 0],
        "east": ned[:, 1],
        "down": ned[:, 2],
        "horizontal": np.hypot(ned[:, 0], ned[:, 1]),
        "e_xyz": e_xyz,
        "vn": at(sol["vn"]) - vel_ref[:, 0],
        "ve": at(sol["ve"]) - vel_ref[:, 1],
        "vd": at(sol["vd"]) - vel_ref[:, 2],
    }
    for name in ("roll", "pitch", "yaw"):
        est = at(sol[name], unwrap=True)
        out[name] = wrap_deg(np.degrees(est - _field(ref, name)[idx]))

    if "gnss_on" in sol:
        on = np.asarray(sol["gnss_on"])
        right = np.clip(np.searchsorted(ts, t, side="left"), 0, ts.size - 1)
        exact = np.abs(ts[right] - t) <= _EPS_T
        left = np.where(exact, right, np.clip(right - 1, 0, None))
        out["gnss_on"] = np.minimum(on[left], on[right]).astype(np.int8)
    else:
        out["gnss_on"] = np.ones(t.size, dtype=np.int8)

    for key, cols in (("std_ned", ("lat_std", "lon_std", "h_std")),
                      ("std_vel", ("vn_std", "ve_std", "vd_std")),
                      ("std_att", ("roll_std", "pitch_std", "yaw_std"))):
        if all(c in sol for c in cols):
            out[key] = np.column_stack([at(sol[c]) for c in cols])
    return out


def _rms(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def outage_table(errors: Mapping[str, np.ndarray], starts_abs: Sequence[float],
                 t_offs: Sequence[float] = PAPER_T_OFFS,
                 params: Sequence[str] = PARAMS) -> dict[str, Any]:
    """The paper's table: RMSE of each parameter over the first T_OFF s of each outage.

    Parameters
    ----------
    errors : mapping
        From :func:`solution_errors` (keys ``t`` and those of :data:`PARAM_ERROR_KEY`).
    starts_abs : sequence of float, shape (n,)
        Outage starts in the data's time base, s
        (:meth:`ins_gnss_fusion.data.outages.OutageSchedule.absolute`).
    t_offs : sequence of float, shape (k,)
        The T_OFF columns, s.
    params : sequence of str
        The rows (:data:`PARAMS`, the paper's; ``'horizontal'`` is also known).

    Returns
    -------
    dict
        ``params`` (tuple, :data:`PARAMS`), ``units`` (dict), ``t_offs`` (k,),
        ``starts_abs`` (n,), ``a`` (dict param -> ndarray (k,): mean over the outages of
        RMSE_i, the paper's a(x); outages without any sample are left out of the mean),
        ``rmse`` (dict param -> ndarray (n, k): RMSE_i(x) at each T_OFF, NaN where the
        window holds no sample), ``n_samples`` (int ndarray (n, k): samples in each window),
        ``n_outages_used`` (int ndarray (k,): outages with at least one sample).
    """
    t = np.asarray(errors["t"], dtype=float)
    starts = np.asarray(starts_abs, dtype=float).reshape(-1)
    offs = np.asarray(t_offs, dtype=float).reshape(-1)
    n, k = starts.size, offs.size
    counts = np.zeros((n, k), dtype=int)
    masks = np.zeros((n, k, t.size), dtype=bool)
    for i, s in enumerate(starts):
        for j, off in enumerate(offs):
            masks[i, j] = (t >= s - _EPS_T) & (t <= s + off + _EPS_T)
            counts[i, j] = int(masks[i, j].sum())
    rmse: dict[str, np.ndarray] = {}
    a: dict[str, np.ndarray] = {}
    used = (counts > 0).sum(axis=0)
    for param in params:
        e = np.asarray(errors[PARAM_ERROR_KEY[param]], dtype=float)
        m = np.full((n, k), np.nan)
        for i in range(n):
            for j in range(k):
                if counts[i, j]:
                    m[i, j] = _rms(e[masks[i, j]])
        rmse[param] = m
        with np.errstate(invalid="ignore"):
            a[param] = np.array([np.nanmean(m[:, j]) if used[j] else np.nan
                                 for j in range(k)])
    return {"params": tuple(params), "units": {p: PARAM_UNITS[p] for p in params},
            "t_offs": offs,
            "starts_abs": starts, "a": a, "rmse": rmse, "n_samples": counts,
            "n_outages_used": used}


# --------------------------------------------------------------------------------------
# Accuracy with GNSS on
# --------------------------------------------------------------------------------------

def accuracy_stats(errors: Mapping[str, np.ndarray], mask: Any = None) -> dict[str, float]:
    """RMS errors over the samples selected by ``mask`` (all when None).

    Returns
    -------
    dict str -> float
        ``n_samples``; ``horizontal_rms_m`` (sqrt of the mean of north^2 + east^2),
        ``vertical_rms_m``, ``e_xyz_rms_m``, ``e_xyz_max_m``, ``north_rms_m``,
        ``east_rms_m``, ``lat_rms_rad``, ``lon_rms_rad``; ``vn_rms_m_s``, ``ve_rms_m_s``,
        ``vd_rms_m_s``, ``vel_rms_m_s`` (3-D); ``roll_rms_deg``, ``pitch_rms_deg``,
        ``yaw_rms_deg``. NaN when no sample is selected.
    """
    t = np.asarray(errors["t"])
    sel = np.ones(t.size, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)

    def r(key: str) -> float:
        return _rms(np.asarray(errors[key], dtype=float)[sel])

    n = int(sel.sum())
    e_xyz = np.asarray(errors["e_xyz"], dtype=float)[sel]
    vel = np.column_stack([np.asarray(errors[c], dtype=float)[sel] for c in ("vn", "ve", "vd")])
    return {
        "n_samples": n,
        "horizontal_rms_m": r("horizontal"),
        "vertical_rms_m": r("down"),
        "e_xyz_rms_m": r("e_xyz"),
        "e_xyz_max_m": float(e_xyz.max()) if n else float("nan"),
        "north_rms_m": r("north"),
        "east_rms_m": r("east"),
        "lat_rms_rad": r("lat"),
        "lon_rms_rad": r("lon"),
        "vn_rms_m_s": r("vn"),
        "ve_rms_m_s": r("ve"),
        "vd_rms_m_s": r("vd"),
        "vel_rms_m_s": float(np.sqrt(np.mean(np.sum(vel * vel, axis=1)))) if n else float("nan"),
        "roll_rms_deg": r("roll"),
        "pitch_rms_deg": r("pitch"),
        "yaw_rms_deg": r("yaw"),
    }


def gnss_on_stats(errors: Mapping[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Accuracy with GNSS applied and over the whole run.

    Returns
    -------
    dict
        ``gnss_on``: :func:`accuracy_stats` over the samples with ``gnss_on == 1``;
        ``whole_run``: over all samples.
    """
    on = np.asarray(errors["gnss_on"]) == 1
    return {"gnss_on": accuracy_stats(errors, on), "whole_run": accuracy_stats(errors)}


def gnss_errors(gnss: Any, ref: Any, lever_arm: bool = True) -> dict[str, Any]:
    """The GNSS receiver's own error against the reference.

    It is the floor of the position rows. The fixes are linearly interpolated to the reference
    epochs that have a fix on both sides no more than 1.5 fix periods apart. With ``lever_arm``,
    the antenna offset ``C_b^n lever_arm_b`` (from the reference attitude) is removed from the GNSS
    position, so that both refer to the IMU; velocities are compared as they are (the lever-arm
    velocity, below a few cm/s for a 0.2 m arm, is neglected).

    Parameters
    ----------
    gnss : GnssData or mapping
        ``t, lat, lon, h`` (n,), ``vel_n`` (n, 3); ``lever_arm_b`` (3,) and ``freq`` used
        when present.
    ref : Reference or mapping

    Returns
    -------
    dict
        :func:`accuracy_stats`-style RMS values (without attitude): ``n_samples``,
        ``horizontal_rms_m``, ``vertical_rms_m``, ``e_xyz_rms_m``, ``north_rms_m``,
        ``east_rms_m``, ``lat_rms_rad``, ``lon_rms_rad``, ``h_rms_m``, ``h_mean_m`` (mean
        GNSS-minus-reference height, m), ``vn_rms_m_s``, ``ve_rms_m_s``, ``vd_rms_m_s``,
        ``lever_arm_corrected`` (bool).
    """
    e = gnss_error_series(gnss, ref, lever_arm)
    if e["t"].size == 0:
        nan = float("nan")
        return {"n_samples": 0, "horizontal_rms_m": nan, "vertical_rms_m": nan,
                "e_xyz_rms_m": nan, "north_rms_m": nan, "east_rms_m": nan,
                "lat_rms_rad": nan, "lon_rms_rad": nan, "h_rms_m": nan, "h_mean_m": nan,
                "vn_rms_m_s": nan, "ve_rms_m_s": nan, "vd_rms_m_s": nan,
                "lever_arm_corrected": e["lever_arm_corrected"]}
    ned, dv, dh = e["ned"], e["vel"], e["h"]
    return {
        "n_samples": int(e["t"].size),
        "horizontal_rms_m": _rms(np.hypot(ned[:, 0], ned[:, 1])),
        "vertical_rms_m": _rms(ned[:, 2]),
        "e_xyz_rms_m": _rms(e["e_xyz"]),
        "north_rms_m": _rms(ned[:, 0]),
        "east_rms_m": _rms(ned[:, 1]),
        "lat_rms_rad": _rms(e["lat"]),
        "lon_rms_rad": _rms(e["lon"]),
        "h_rms_m": _rms(dh),
        "h_mean_m": float(np.mean(dh)),
        "vn_rms_m_s": _rms(dv[:, 0]),
        "ve_rms_m_s": _rms(dv[:, 1]),
        "vd_rms_m_s": _rms(dv[:, 2]),
        "lever_arm_corrected": e["lever_arm_corrected"],
    }


def gnss_error_series(gnss: Any, ref: Any, lever_arm: bool = True) -> dict[str, Any]:
    """The receiver's error (GNSS minus reference) at each scored reference epoch.

    The epochs are those that :func:`gnss_errors` scores, with its rules.

    Returns
    -------
    dict
        ``t`` (m,) reference epochs (s), ``ned`` (m, 3) position error (m, at the reference
        point), ``e_xyz`` (m,) (m, ECEF distance), ``lat``, ``lon`` (rad), ``h`` (m),
        ``vel`` (m, 3) (m/s, NED), ``lever_arm_corrected`` (bool).
    """
    tg = _field(gnss, "t")
    tr = _field(ref, "t")
    try:
        freq = float(_field(gnss, "freq"))
    except (AttributeError, KeyError, TypeError):
        freq = 1.0 / float(np.median(np.diff(tg))) if tg.size > 1 else 1.0
    right = np.searchsorted(tg, tr, side="left")
    inside = (right > 0) & (right < tg.size)
    exact = (right < tg.size) & (np.abs(tg[np.clip(right, 0, tg.size - 1)] - tr) <= _EPS_T)
    r_c = np.clip(right, 1, tg.size - 1)
    gap = tg[r_c] - tg[r_c - 1]
    ok = exact | (inside & (gap <= 1.5 / freq))
    idx = np.flatnonzero(ok)
    t = tr[idx]
    g_llh = np.column_stack([np.interp(t, tg, _field(gnss, c)) for c in ("lat", "lon", "h")])
    g_vel = np.column_stack([np.interp(t, tg, _field(gnss, "vel_n")[:, j]) for j in range(3)])
    r_llh = np.column_stack([_field(ref, c)[idx] for c in ("lat", "lon", "h")])
    corrected = False
    if lever_arm and idx.size:
        try:
            larm = _field(gnss, "lever_arm_b").reshape(3)
        except (AttributeError, KeyError):
            larm = np.zeros(3)
        euler = np.column_stack([_field(ref, c)[idx] for c in ("roll", "pitch", "yaw")])
        arm_n = np.einsum("nji,j->ni", dcm_from_euler(euler), larm)  # C_b^n larm
        # antenna position of the reference, then compare with the GNSS
        m, nr = earth.radii(r_llh[:, 0])
        ant = r_llh.copy()
        ant[:, 0] += arm_n[:, 0] / (m + r_llh[:, 2])
        ant[:, 1] += arm_n[:, 1] / ((nr + r_llh[:, 2]) * np.cos(r_llh[:, 0]))
        ant[:, 2] -= arm_n[:, 2]
        r_llh = ant
        corrected = bool(np.any(larm != 0))
    if not idx.size:
        empty = np.zeros((0, 3))
        return {"t": t, "ned": empty, "e_xyz": t.copy(), "lat": t.copy(), "lon": t.copy(),
                "h": t.copy(), "vel": empty, "lever_arm_corrected": bool(lever_arm)}
    return {"t": t, "ned": earth.llh_delta_to_ned(g_llh, r_llh),
            "e_xyz": np.linalg.norm(earth.llh_to_ecef(g_llh) - earth.llh_to_ecef(r_llh),
                                    axis=1),
            "lat": g_llh[:, 0] - r_llh[:, 0], "lon": _wrap_rad(g_llh[:, 1] - r_llh[:, 1]),
            "h": g_llh[:, 2] - r_llh[:, 2], "vel": g_vel - _field(ref, "vel_n")[idx],
            "lever_arm_corrected": corrected}


def receiver_bridge(gnss: Any, ref: Any, starts_abs: Sequence[float],
                    durations: Sequence[float], t_offs: Sequence[float] = PAPER_T_OFFS,
                    window: float = 3.0) -> dict[str, Any]:
    """E_XYZ a(T_OFF) of the receiver's own error carried across each outage.

    The error carried is the mean of its NED error over the ``window`` s before the outage, going
    linearly to the mean over the ``window`` s after it. That is what an estimate scores that holds
    the receiver at both ends of each outage and is exact in between: a smoother that follows the
    receiver where it is on cannot be expected below it (the floor of its outage table).

    Returns
    -------
    dict
        ``t_offs`` (k,), ``a`` (k,) (m: the mean over the outages of the RMS from the start
        to T_OFF, as :func:`outage_table`), ``rmse`` (n, k), ``ends`` (n, 2) (m: the norm of
        the error at the two ends).
    """
    e = gnss_error_series(gnss, ref)
    t, ned = e["t"], e["ned"]
    tt = _field(ref, "t")
    offs = np.asarray(t_offs, dtype=float).reshape(-1)
    rmse = np.full((len(starts_abs), offs.size), np.nan)
    ends = np.full((len(starts_abs), 2), np.nan)
    for i, (s, d) in enumerate(zip(starts_abs, durations)):
        before = (t >= s - window - _EPS_T) & (t < s - _EPS_T)
        after = (t > s + d + _EPS_T) & (t <= s + d + window + _EPS_T)
        if not (before.any() and after.any()):
            continue
        e0, e1 = ned[before].mean(axis=0), ned[after].mean(axis=0)
        ends[i] = np.linalg.norm(e0), np.linalg.norm(e1)
        for j, off in enumerate(offs):
            inside = tt[(tt >= s - _EPS_T) & (tt <= s + min(off, d) + _EPS_T)]
            x = ((inside - s) / d)[:, None]
            rmse[i, j] = _rms(np.linalg.norm((1.0 - x) * e0 + x * e1, axis=1))
    with np.errstate(invalid="ignore"):
        a = np.array([np.nanmean(rmse[:, j]) if np.isfinite(rmse[:, j]).any() else np.nan
                      for j in range(offs.size)])
    return {"t_offs": offs, "a": a, "rmse": rmse, "ends": ends}


# --------------------------------------------------------------------------------------
# Consistency: normalized estimation error squared
# --------------------------------------------------------------------------------------

def _positive_definite(cov: np.ndarray) -> np.ndarray:
    """(n,) True where the (n, k, k) matrices are symmetric positive definite.

    The matrices must all be finite.
    """
    sym = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    scale = np.max(np.abs(cov), axis=(1, 2))
    asym = np.max(np.abs(cov - sym), axis=(1, 2))
    smallest = np.linalg.eigvalsh(sym)[:, 0]
    return (smallest > 0.0) & (asym <= 1e-9 * scale)


def nees(err: Any, cov: Any) -> np.ndarray:
    """Normalized estimation error squared ``e^T P^-1 e`` of each sample, vectorized.

    Parameters
    ----------
    err : array_like, shape (n, k) (or (k,))
        Errors (estimate minus truth, or the other way: the sign does not matter).
    cov : array_like, shape (n, k, k) covariances, or (n, k) one-sigma values (a diagonal
        covariance); (k, k) or (k,) for one sample.

    Returns
    -------
    ndarray, shape (n,) (or a 0-d value for one sample)
        NaN where a value is not finite or the covariance is not symmetric positive
        definite (a zero or negative sigma, a singular or indefinite matrix).

    Raises
    ------
    ValueError
        ``cov`` has neither shape.
    """
    e = np.asarray(err, dtype=float)
    c = np.asarray(cov, dtype=float)
    single = e.ndim == 1
    e2 = np.atleast_2d(e)
    if c.shape == e.shape:  # standard deviations
        c2 = np.atleast_2d(c)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = e2 / c2
            out = np.sum(z * z, axis=1)
        out[~np.all(c2 > 0, axis=1)] = np.nan
    elif c.shape == e.shape + (e.shape[-1],):
        c3 = c.reshape((-1,) + c.shape[-2:])
        out = np.full(e2.shape[0], np.nan)
        good = np.all(np.isfinite(c3), axis=(1, 2)) & np.all(np.isfinite(e2), axis=1)
        good[good] = _positive_definite(c3[good])
        if np.any(good):
            solved = np.linalg.solve(c3[good], e2[good][..., None])[..., 0]
            out[good] = np.einsum("ni,ni->n", e2[good], solved)
    else:
        raise ValueError(f"nees: err has shape {e.shape}; cov must have shape {e.shape} "
                         f"(std) or {e.shape + (e.shape[-1],)} (covariance), got {c.shape}")
    return out[0] if single else out


def nees_summary(values: Any, dof: int, alpha: float = 0.05) -> dict[str, Any]:
    """Average NEES and chi-square acceptance bands.

    For a consistent filter each NEES value is chi-square with ``dof`` degrees of freedom,
    and the average of N independent values times N is chi-square with ``N dof``. The band
    for the average is ``[chi2.ppf(alpha/2, N dof) / N, chi2.ppf(1 - alpha/2, N dof) / N]``.
    Successive samples of one filter run are correlated, so over a run the average band is
    a narrow, optimistic test; the per-sample fraction is the more robust figure.

    Parameters
    ----------
    values : array_like, shape (n,)
        NEES values; non-finite ones are left out (and counted).
    dof : int
        Degrees of freedom of each value (the error's dimension).
    alpha : float
        Two-sided significance level.

    Returns
    -------
    dict
        ``n``, ``n_nonfinite``, ``dof``, ``alpha``, ``mean``, ``band_low``, ``band_high``
        (for the average), ``mean_in_band`` (bool), ``sample_band_low``,
        ``sample_band_high`` (the per-sample ``1 - alpha`` band), ``fraction_in_sample_band``
        and ``expected_fraction`` (= ``1 - alpha``).
    """
    from scipy.stats import chi2

    v = np.asarray(values, dtype=float).reshape(-1)
    finite = np.isfinite(v)
    v = v[finite]
    n = int(v.size)
    dof = int(dof)
    if dof <= 0:
        raise ValueError(f"nees_summary: dof must be positive, got {dof}")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"nees_summary: alpha must be in (0, 1), got {alpha}")
    lo_s, hi_s = chi2.ppf(alpha / 2.0, dof), chi2.ppf(1.0 - alpha / 2.0, dof)
    if n:
        mean = float(v.mean())
        lo, hi = chi2.ppf(alpha / 2.0, n * dof) / n, chi2.ppf(1.0 - alpha / 2.0, n * dof) / n
        frac = float(np.mean((v >= lo_s) & (v <= hi_s)))
    else:
        mean = lo = hi = frac = float("nan")
    return {"n": n, "n_nonfinite": int((~finite).sum()), "dof": dof, "alpha": float(alpha),
            "mean": mean, "band_low": float(lo), "band_high": float(hi),
            "mean_in_band": bool(n and lo <= mean <= hi),
            "sample_band_low": float(lo_s), "sample_band_high": float(hi_s),
            "fraction_in_sample_band": frac, "expected_fraction": 1.0 - float(alpha)}


def solution_nees(errors: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """NEES series of the solution's own sigmas against the reference.

    Uses the diagonal one-sigma columns (correlations between axes are not in the file). Against
    the Turin ``ref`` (not the truth, and offset from the real GNSS: see docs/notes/analysis.md,
    "ins_gnss_fusion.analysis.metrics") these are a check of the reported sigmas versus the error
    the user sees, not a strict consistency test.

    Returns
    -------
    dict
        ``position`` (NED m, dof 3), ``velocity`` (dof 3), ``attitude`` (roll, pitch, yaw,
        dof 3), each an ndarray (m,), for the sigma groups present in ``errors``.
    """
    out = {}
    if "std_ned" in errors:
        e = np.column_stack((errors["north"], errors["east"], errors["down"]))
        out["position"] = nees(e, errors["std_ned"])
    if "std_vel" in errors:
        e = np.column_stack((errors["vn"], errors["ve"], errors["vd"]))
        out["velocity"] = nees(e, errors["std_vel"])
    if "std_att" in errors:
        e = np.radians(np.column_stack((errors["roll"], errors["pitch"], errors["yaw"])))
        out["attitude"] = nees(e, errors["std_att"])
    return out


# --------------------------------------------------------------------------------------
# Biases
# --------------------------------------------------------------------------------------

def _truth_at(truth: Mapping[str, Any], name: str, t: float) -> np.ndarray:
    value = np.asarray(truth[name], dtype=float)
    if value.ndim == 1:
        return value.reshape(3)
    tt = np.asarray(truth["t"], dtype=float)
    return np.array([np.interp(t, tt, value[:, j]) for j in range(3)])


def final_bias_errors(sol: Mapping[str, Any],
                      truth: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The estimated biases at the last epoch and, with a truth, their errors.

    Parameters
    ----------
    sol : mapping
        A solution with ``t`` and ``bgx .. baz``.
    truth : mapping, optional
        ``gyro`` (rad/s) and ``accel`` (m/s^2), each (3,) constants or (m, 3) series with
        ``t`` (m,) (interpolated to the last epoch).

    Returns
    -------
    dict
        ``t`` (s), ``gyro_est_deg_h`` [3], ``accel_est_mg`` [3]; with a truth also
        ``gyro_true_deg_h``, ``accel_true_mg``, ``gyro_err_deg_h``, ``accel_err_mg``
        (estimated minus true) and ``truth_kind`` (``'series'`` or ``'constant'``).
        Lists of floats.
    """
    t_end = float(np.asarray(sol["t"])[-1])
    bg = np.array([float(np.asarray(sol[c])[-1]) for c in ("bgx", "bgy", "bgz")])
    ba = np.array([float(np.asarray(sol[c])[-1]) for c in ("bax", "bay", "baz")])
    out: dict[str, Any] = {"t": t_end, "gyro_est_deg_h": (bg * RAD_S_TO_DEG_H).tolist(),
                           "accel_est_mg": (ba * MS2_TO_MG).tolist()}
    if truth is not None:
        g = _truth_at(truth, "gyro", t_end)
        a = _truth_at(truth, "accel", t_end)
        out.update({
            "gyro_true_deg_h": (g * RAD_S_TO_DEG_H).tolist(),
            "accel_true_mg": (a * MS2_TO_MG).tolist(),
            "gyro_err_deg_h": ((bg - g) * RAD_S_TO_DEG_H).tolist(),
            "accel_err_mg": ((ba - a) * MS2_TO_MG).tolist(),
            "truth_kind": "constant" if np.asarray(truth["gyro"]).ndim == 1 else "series",
        })
    return out
