"""A solution against the GNSS itself: the report of a bag that has no ground truth.

A user's bag (IMU + GNSS, no truth topic) can still show two things: how closely the
solution follows the fixes it was given, and how far it drifts from the fixes it was
*not* given (the ones inside the GNSS outages the injector or a schedule withheld). Three
calls, in this order, make ``report.md``, ``metrics.json`` and the PNG figures::

    metrics = evaluate_against_gnss(sol, gnss, schedule, t_first, lever_arm_b, nis)
    figures = gnss_figures(out_dir, sol, gnss, metrics, nis=nis)
    write_gnss_report(out_dir, metrics, figures, meta)

**The reference is the receiver's own solution, with its own error** (its stated sigma,
and whatever it does not state: multipath, a wrong RTK fix, a datum offset). Nothing is
subtracted from the residuals or the drift (no mean offset, no error at the outage start):
they are the solution minus the fix, as the user would see them on a map. A residual RMS
near the receiver's stated sigma is as good as this comparison can show.

Inputs
------
``sol``
    A solution dict (:data:`ins_gnss_fusion.solution.SOLUTION_COLUMNS`; the ``*_std``
    columns and ``gnss_on`` are optional). Its position is the IMU's.
``gnss``
    The ``gnss`` section of ``ins_gnss_fusion.data.bag_read.read_bag_arrays``: positions
    ``t`` (m,) s, ``llh`` (m, 3) rad/rad/m, ``std_pos_ned`` (m, 3) m (or ``pos_cov_ned``
    (m, 3, 3) m^2), ``status`` (m,) (the fixes the node refuses are left out and counted
    as bad status: STATUS_NO_FIX (-1) and statuses below STATUS_UNKNOWN (-2), by
    :func:`ins_gnss_fusion.frames.fix_status_usable`; STATUS_UNKNOWN ones are scored, as
    the node uses them); velocities ``vel_t`` (k,) s, ``vel_n``
    (k, 3) m/s NED, ``std_vel_ned`` (k, 3) (or ``vel_cov_ned``). Either group may be
    missing (a velocity-only or a position-only source); missing sigmas are NaN.
``lever_arm_b``
    The antenna in the body frame (FRD, m): antenna = IMU + C_b^n l_b; the antenna's
    velocity is v + C_b^n (w_nb^b x l_b), with the body rate w_nb^b from the attitude
    difference between the two solution rows around the stamp.

The solution at a stamp
-----------------------
Linear between the two rows around it (:func:`solution_at`): latitude and height as they
are, longitude through the +-pi cut, velocity and sigmas linearly; the attitude as a
rotation (C_b^n of the earlier row times the fraction of the relative rotation), so a yaw
through +-180 deg interpolates the short way. Stamps outside the solution's span, or
between two rows more than :data:`MAX_INTERP_GAP_S` apart, are not used. A stamp counts as
GNSS-aided when the rows on both sides have ``gnss_on == 1`` (the row itself on an exact
hit). Positions are compared on the local NED tangent plane at the fix (exact, ECEF
difference rotated to the fix's NED).

Outage windows
--------------
``schedule`` is None (no outage), an object with ``absolute(t_first) -> (starts, ends)``
(an ``ins_gnss_fusion.data.outages.OutageSchedule``; only that method is called), or a pair
``(starts, ends)`` of absolute times, s. A window is half open, ``start <= t < end``, as in
the schedule. ``t_first`` (what ``first_imu`` schedules count from) defaults to the
solution's first row, recorded in ``span.t_first_source``.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from scipy.spatial.transform import Rotation

from ins_gnss_fusion.analysis import metrics as M
from ins_gnss_fusion.analysis import plots
from ins_gnss_fusion.analysis.solution_io import to_jsonable
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.attitude import dcm_from_euler
from ins_gnss_fusion.frames import fix_status_usable

__all__ = ["SCHEMA", "DRIFT_TIMES_S", "MAX_INTERP_GAP_S", "REFERENCE_TEXT", "FIGURE_FILES",
           "outage_windows", "solution_at", "position_residuals", "velocity_residuals",
           "residual_stats", "outage_drift", "nis_summary", "evaluate_against_gnss",
           "gnss_figures", "gnss_report_section", "write_gnss_report"]

#: Identifies the layout of this metrics.json.
SCHEMA = "ins_gnss_fusion.gnss_metrics/1"

#: Times since the outage start at which the drift table is read, s.
DRIFT_TIMES_S = (5.0, 10.0, 15.0, 20.0, 30.0, 45.0, 60.0)

#: Largest gap between two solution rows (or two fixes) interpolated across, s.
MAX_INTERP_GAP_S = 2.0

#: What the comparison is against (the report's and metrics.json's statement).
REFERENCE_TEXT = ("The reference is the GNSS receiver's own solution, with its own error "
                  "(its stated sigma, and what it does not state: multipath, a wrong RTK "
                  "fix, a datum offset); there is no ground truth. Residuals are the "
                  "solution (antenna, lever arm applied) minus the fix; nothing else is "
                  "subtracted.")

#: Figure key -> file name written by :func:`gnss_figures`.
FIGURE_FILES = {
    "gnss_trajectory": "gnss_trajectory.png",
    "gnss_residuals": "gnss_residuals.png",
    "gnss_velocity_residuals": "gnss_velocity_residuals.png",
    "gnss_outage_drift": "gnss_outage_drift.png",
    "gnss_sigmas": "gnss_sigmas.png",
    "gnss_biases": "gnss_biases.png",
    "gnss_nis": "gnss_nis.png",
}

_CAPTIONS = {
    "gnss_trajectory": "Trajectory: the solution and the GNSS fixes (withheld fixes marked)",
    "gnss_residuals": "Position residuals (solution minus fix) with +-3 stated sigma",
    "gnss_velocity_residuals": "Velocity residuals (solution minus GNSS) with +-3 stated "
                               "sigma",
    "gnss_outage_drift": "Drift during the outages against the withheld fixes",
    "gnss_sigmas": "The solution's one-sigma values",
    "gnss_biases": "Estimated gyro and accelerometer biases",
    "gnss_nis": "Normalized innovation squared of the GNSS updates",
}

_EPS_T = 1e-6
_POS_STD = ("lat_std", "lon_std", "h_std")
_VEL_STD = ("vn_std", "ve_std", "vd_std")
_ATT_STD = ("roll_std", "pitch_std", "yaw_std")


# --------------------------------------------------------------------------------------
# Outage windows and the solution at a stamp
# --------------------------------------------------------------------------------------

def outage_windows(schedule: Any, t_first: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Outage starts and ends in absolute time, s, sorted by start.

    Parameters
    ----------
    schedule : None, object with ``absolute(t_first)``, or pair ``(starts, ends)``
        See the module docstring.
    t_first : float or None
        Time of the first IMU sample, s (for ``first_imu`` schedules).

    Raises
    ------
    ValueError
        Starts and ends of different lengths, or an end not after its start.
    """
    if schedule is None:
        return np.empty(0), np.empty(0)
    pair = schedule.absolute(t_first) if hasattr(schedule, "absolute") else schedule
    starts = np.asarray(pair[0], dtype=float).reshape(-1)
    ends = np.asarray(pair[1], dtype=float).reshape(-1)
    if starts.shape != ends.shape:
        raise ValueError(f"{starts.size} outage start(s) but {ends.size} end(s)")
    if np.any(~(ends > starts)):
        raise ValueError("every outage must end after it starts")
    order = np.argsort(starts, kind="stable")
    return starts[order], ends[order]


def _in_windows(t: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """``start <= t < end`` for some window, (n,) bool."""
    t = np.asarray(t, dtype=float)
    if starts.size == 0:
        return np.zeros(t.shape, dtype=bool)
    i = np.searchsorted(starts, t, side="right") - 1
    return (i >= 0) & (t < ends[np.clip(i, 0, None)])


def _wrap(a: Any) -> np.ndarray:
    return np.pi - (np.pi - np.asarray(a, dtype=float)) % (2.0 * np.pi)


def _column(sol: Mapping[str, Any], name: str, n: int) -> np.ndarray:
    return np.asarray(sol[name], dtype=float) if name in sol else np.full(n, np.nan)


def solution_at(sol: Mapping[str, Any], t: Any,
                max_gap_s: float = MAX_INTERP_GAP_S) -> dict[str, np.ndarray]:
    """The solution interpolated to the times ``t`` (rules in the module docstring).

    Parameters
    ----------
    sol : mapping
        A solution with at least two rows.
    t : array_like, shape (m,)
        Times, s.
    max_gap_s : float
        Rows further apart than this are not interpolated between, s.

    Returns
    -------
    dict
        ``valid`` (m,) bool (the stamp is covered); ``llh`` (m, 3) rad/rad/m; ``vel_n``
        (m, 3) m/s; ``mat_bn`` (m, 3, 3) C_b^n; ``rate_b`` (m, 3) rad/s (w_nb^b over the
        interval); ``gnss_on`` (m,) int; ``std_pos`` (m, 3) m, ``std_vel`` (m, 3) m/s
        (NaN when the solution has no sigmas).
    """
    ts = np.asarray(sol["t"], dtype=float)
    t = np.asarray(t, dtype=float).reshape(-1)
    if ts.size < 2:
        raise ValueError("the solution needs at least two rows")
    n = ts.size
    i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, n - 2)
    dt = ts[i + 1] - ts[i]
    w = np.clip((t - ts[i]) / dt, 0.0, 1.0)
    at_lo, at_hi = np.abs(t - ts[i]) <= _EPS_T, np.abs(t - ts[i + 1]) <= _EPS_T
    inside = (t >= ts[0] - _EPS_T) & (t <= ts[-1] + _EPS_T)

    def lin(values: np.ndarray, wrap: bool = False) -> np.ndarray:
        d = values[i + 1] - values[i]
        out = values[i] + w * (_wrap(d) if wrap else d)
        return _wrap(out) if wrap else out

    col = {c: _column(sol, c, n) for c in ("lat", "lon", "h", "vn", "ve", "vd")
           + _POS_STD + _VEL_STD}
    euler = np.column_stack([_column(sol, c, n) for c in ("roll", "pitch", "yaw")])
    mat_lo = np.swapaxes(dcm_from_euler(euler[i]), -1, -2)
    mat_hi = np.swapaxes(dcm_from_euler(euler[i + 1]), -1, -2)
    if t.size:
        rotvec = Rotation.from_matrix(np.swapaxes(mat_lo, -1, -2) @ mat_hi).as_rotvec()
        mat_bn = mat_lo @ Rotation.from_rotvec(w[:, None] * rotvec).as_matrix()
    else:
        rotvec, mat_bn = np.zeros((0, 3)), np.zeros((0, 3, 3))
    on = np.asarray(sol["gnss_on"]).astype(int) if "gnss_on" in sol else np.ones(n, int)
    gnss_on = np.where(at_lo, on[i], np.where(at_hi, on[i + 1], np.minimum(on[i], on[i + 1])))
    return {
        "valid": inside & ((dt <= max_gap_s) | at_lo | at_hi),
        "llh": np.column_stack((lin(col["lat"]), lin(col["lon"], wrap=True), lin(col["h"]))),
        "vel_n": np.column_stack([lin(col[c]) for c in ("vn", "ve", "vd")]),
        "mat_bn": mat_bn, "rate_b": rotvec / dt[:, None], "gnss_on": gnss_on,
        "std_pos": np.column_stack([lin(col[c]) for c in _POS_STD]),
        "std_vel": np.column_stack([lin(col[c]) for c in _VEL_STD]),
    }


def _ned_about(llh: np.ndarray, llh_ref: np.ndarray) -> np.ndarray:
    """NED (m) of each ``llh`` on the tangent plane at the matching ``llh_ref`` (n, 3)."""
    d = earth.llh_to_ecef(llh) - earth.llh_to_ecef(llh_ref)
    return np.einsum("nij,nj->ni", earth.mat_ne(llh_ref[:, 0], llh_ref[:, 1]), d)


# --------------------------------------------------------------------------------------
# Residuals against the fixes
# --------------------------------------------------------------------------------------

def _has(gnss: Mapping[str, Any] | None, *keys: str) -> bool:
    return gnss is not None and all(k in gnss and gnss[k] is not None for k in keys)


def _stated_std(gnss: Mapping[str, Any], std_key: str, cov_key: str, m: int) -> np.ndarray:
    """(m, 3) stated one-sigma values: ``std_key``, else the diagonal of ``cov_key``."""
    if _has(gnss, std_key):
        return np.asarray(gnss[std_key], dtype=float).reshape(m, 3)
    if _has(gnss, cov_key):
        cov = np.asarray(gnss[cov_key], dtype=float).reshape(m, 3, 3)
        return np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None))
    return np.full((m, 3), np.nan)


def _classify(t: np.ndarray, ok: np.ndarray, at: Mapping[str, np.ndarray],
              windows: tuple[np.ndarray, np.ndarray]) -> dict[str, np.ndarray]:
    withheld = _in_windows(t, *(np.asarray(w, dtype=float).reshape(-1) for w in windows))
    return {"ok": ok, "covered": at["valid"], "withheld": withheld,
            "aided": at["gnss_on"] == 1,
            "used": ok & at["valid"] & ~withheld & (at["gnss_on"] == 1)}


def position_residuals(sol: Mapping[str, Any], gnss: Mapping[str, Any] | None,
                       lever_arm_b: Sequence[float] = (0.0, 0.0, 0.0),
                       windows: tuple[Any, Any] = ((), ())) -> dict[str, np.ndarray] | None:
    """Solution antenna minus fix, NED (m) about each fix, at every fix stamp.

    Parameters
    ----------
    sol, gnss : mappings
        See the module docstring.
    lever_arm_b : sequence of 3 floats
        Antenna in the body frame (FRD), m.
    windows : (starts, ends)
        Outage windows, absolute s (:func:`outage_windows`).

    Returns
    -------
    dict or None
        None when ``gnss`` has no positions. Else (m = number of fixes): ``t`` (m,) s,
        ``llh`` (m, 3) the fixes, ``ned`` (m, 3) m the residual (NaN where the solution
        does not cover the stamp), ``std`` (m, 3) m stated sigma, ``sol_std`` (m, 3) m the
        solution's sigma; masks (m,) ``ok`` (a status the node uses, finite), ``covered``,
        ``withheld`` (inside an outage), ``aided`` (``gnss_on``), ``used`` (ok, covered,
        aided, not withheld: the GNSS-on residuals).
    """
    if not _has(gnss, "t", "llh"):
        return None
    t = np.asarray(gnss["t"], dtype=float).reshape(-1)
    llh = np.asarray(gnss["llh"], dtype=float).reshape(t.size, 3)
    at = solution_at(sol, t)
    arm_n = np.einsum("nij,j->ni", at["mat_bn"], np.asarray(lever_arm_b, dtype=float))
    with np.errstate(invalid="ignore"):
        ned = _ned_about(at["llh"], llh) + arm_n
    ned[~at["valid"]] = np.nan
    status = (np.asarray(gnss["status"]).reshape(-1) if _has(gnss, "status")
              else np.zeros(t.size, int))
    ok = fix_status_usable(status) & np.all(np.isfinite(llh), axis=1)
    out = {"t": t, "llh": llh, "ned": ned, "sol_std": at["std_pos"],
           "std": _stated_std(gnss, "std_pos_ned", "pos_cov_ned", t.size)}
    out.update(_classify(t, ok, at, windows))
    return out


def velocity_residuals(sol: Mapping[str, Any], gnss: Mapping[str, Any] | None,
                       lever_arm_b: Sequence[float] = (0.0, 0.0, 0.0),
                       windows: tuple[Any, Any] = ((), ())) -> dict[str, np.ndarray] | None:
    """Solution antenna velocity minus the GNSS velocity, NED (m/s), at every velocity stamp.

    The antenna moves at ``v + C_b^n (w_nb^b x l_b)``. Returns None when ``gnss`` has no
    velocities; else the keys of :func:`position_residuals` (``ned`` in m/s, ``std`` and
    ``sol_std`` in m/s, no ``llh``); ``ok`` is finite velocity (the velocity message has no
    status).
    """
    if not _has(gnss, "vel_t", "vel_n"):
        return None
    t = np.asarray(gnss["vel_t"], dtype=float).reshape(-1)
    vel = np.asarray(gnss["vel_n"], dtype=float).reshape(t.size, 3)
    at = solution_at(sol, t)
    spin = np.cross(at["rate_b"], np.asarray(lever_arm_b, dtype=float))
    ned = at["vel_n"] + np.einsum("nij,nj->ni", at["mat_bn"], spin) - vel
    ned[~at["valid"]] = np.nan
    ok = np.all(np.isfinite(vel), axis=1)
    out = {"t": t, "ned": ned, "sol_std": at["std_vel"],
           "std": _stated_std(gnss, "std_vel_ned", "vel_cov_ned", t.size)}
    out.update(_classify(t, ok, at, windows))
    return out


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _p95(x: np.ndarray) -> float:
    return float(np.percentile(x, 95.0)) if x.size else float("nan")


def _max(x: np.ndarray) -> float:
    return float(np.max(x)) if x.size else float("nan")


def _median_positive(x: np.ndarray) -> float:
    x = x[np.isfinite(x) & (x > 0.0)]
    return float(np.median(x)) if x.size else float("nan")


def residual_stats(res: Mapping[str, np.ndarray] | None, unit: str = "m") -> dict | None:
    """Statistics of the GNSS-on residuals (``res['used']``).

    Parameters
    ----------
    res : mapping or None
        From :func:`position_residuals` or :func:`velocity_residuals`.
    unit : str
        Key suffix, ``'m'`` or ``'m_s'``.

    Returns
    -------
    dict or None
        Counts ``n_epochs``, ``n_used``, ``n_withheld`` (inside outages, covered),
        ``n_not_aided`` (outside outages, ``gnss_on`` 0), ``n_outside_solution``,
        ``n_bad_status``; ``north_mean_<u>``, ``north_rms_<u>`` (and east, down);
        ``horizontal_rms/p95/max_<u>`` (of sqrt(N^2 + E^2)), ``vertical_rms/p95/max_<u>``
        (of |D|); the receiver's stated sigma over the same epochs,
        ``stated_horizontal_sigma_median_<u>`` (median of sqrt(sN^2 + sE^2), the figure the
        horizontal RMS compares with) and ``stated_vertical_sigma_median_<u>`` (median sD);
        ``horizontal_rms_over_stated`` and ``vertical_rms_over_stated``. NaN (None in
        JSON) where there is nothing to compute.
    """
    if res is None:
        return None
    ok, cov, wh, used = res["ok"], res["covered"], res["withheld"], res["used"]
    e, s = res["ned"][used], res["std"][used]
    horiz, vert = np.hypot(e[:, 0], e[:, 1]), np.abs(e[:, 2])
    out: dict[str, Any] = {
        "n_epochs": int(ok.size), "n_used": int(used.sum()),
        "n_withheld": int((ok & cov & wh).sum()),
        "n_not_aided": int((ok & cov & ~wh & ~res["aided"]).sum()),
        "n_outside_solution": int((ok & ~cov).sum()), "n_bad_status": int((~ok).sum())}
    for j, axis in enumerate(("north", "east", "down")):
        out[f"{axis}_mean_{unit}"] = float(np.mean(e[:, j])) if e.size else float("nan")
        out[f"{axis}_rms_{unit}"] = _rms(e[:, j])
    for name, x in (("horizontal", horiz), ("vertical", vert)):
        out[f"{name}_rms_{unit}"] = _rms(x)
        out[f"{name}_p95_{unit}"] = _p95(x)
        out[f"{name}_max_{unit}"] = _max(x)
    sh = _median_positive(np.hypot(s[:, 0], s[:, 1]))
    sv = _median_positive(s[:, 2])
    out[f"stated_horizontal_sigma_median_{unit}"] = sh
    out[f"stated_vertical_sigma_median_{unit}"] = sv
    out["horizontal_rms_over_stated"] = out[f"horizontal_rms_{unit}"] / sh
    out["vertical_rms_over_stated"] = out[f"vertical_rms_{unit}"] / sv
    return out


# --------------------------------------------------------------------------------------
# Outage drift against the withheld fixes
# --------------------------------------------------------------------------------------

def _vector_at(tau: np.ndarray, vec: np.ndarray, x: float) -> np.ndarray | None:
    """``vec`` (n, 3) at ``tau == x``: the sample there, else linear between the two around
    it (no further apart than :data:`MAX_INTERP_GAP_S`); None outside."""
    j = int(np.searchsorted(tau, x - _EPS_T))
    if j < tau.size and abs(tau[j] - x) <= _EPS_T:
        return vec[j]
    if 0 < j < tau.size and tau[j] - tau[j - 1] <= MAX_INTERP_GAP_S:
        f = (x - tau[j - 1]) / (tau[j] - tau[j - 1])
        return vec[j - 1] + f * (vec[j] - vec[j - 1])
    return None


def _one_outage(res: Mapping[str, np.ndarray], k: int, start: float, end: float,
                drift_times: Sequence[float]) -> dict[str, Any]:
    sel = res["ok"] & res["covered"] & (res["t"] >= start) & (res["t"] < end)
    tau = res["t"][sel] - start
    ned = res["ned"][sel]
    horiz, d3 = np.hypot(ned[:, 0], ned[:, 1]), np.linalg.norm(ned, axis=1)
    at_h, at_3 = [], []
    for x in drift_times:
        v = _vector_at(tau, ned, float(x)) if x < end - start - _EPS_T else None
        at_h.append(float("nan") if v is None else float(np.hypot(v[0], v[1])))
        at_3.append(float("nan") if v is None else float(np.linalg.norm(v)))
    sol_std, std = res["sol_std"][sel], res["std"][sel]
    return {
        "index": k + 1, "start_abs": float(start), "end_abs": float(end),
        "duration_s": float(end - start), "n_fixes": int(sel.sum()),
        "tau_s": tau, "horizontal_m": horiz, "d3_m": d3,
        "horizontal_at_m": at_h, "d3_at_m": at_3,
        "max_horizontal_m": _max(horiz), "max_3d_m": _max(d3),
        "last_tau_s": float(tau[-1]) if tau.size else float("nan"),
        "last_horizontal_m": float(horiz[-1]) if tau.size else float("nan"),
        "sol_sigma_horizontal_last_m": (float(np.hypot(*sol_std[-1, :2])) if tau.size
                                        else float("nan")),
        "stated_horizontal_sigma_median_m": _median_positive(np.hypot(std[:, 0], std[:, 1])),
    }


def _over_outages(rows: list[dict[str, Any]], key: str, k: int) -> tuple[list, list, list]:
    """Mean, max and count over the outages of ``row[key][j]`` for each of the k times."""
    table = np.array([r[key] for r in rows], dtype=float).reshape(len(rows), k)
    have = np.isfinite(table)
    count = have.sum(axis=0)
    with np.errstate(invalid="ignore"):
        mean = np.where(count > 0, np.nansum(table, axis=0) / np.maximum(count, 1), np.nan)
    big = np.where(count > 0, np.max(np.where(have, table, -np.inf), axis=0), np.nan)
    return mean.tolist(), big.tolist(), count.tolist()


def outage_drift(res: Mapping[str, np.ndarray] | None, windows: tuple[Any, Any],
                 drift_times: Sequence[float] = DRIFT_TIMES_S) -> dict[str, Any] | None:
    """Distance of the solution (antenna) from the fixes inside each outage window.

    The fixes inside ``[start, end)`` were withheld from the filter; the distance is the
    residual of :func:`position_residuals` as it is (horizontal and 3-D), against the time
    since the start. The table reads it at each of ``drift_times`` strictly inside the
    window: the fix at that time, else linear between the fixes around it (as NED vectors);
    NaN where the window holds no fix there.

    Returns
    -------
    dict or None
        None without positions or outages. Else ``drift_times_s`` [k]; ``outages``: one
        dict per window, ``index`` (1-based), ``start_abs``, ``end_abs``, ``duration_s``,
        ``n_fixes``, the curves ``tau_s``, ``horizontal_m``, ``d3_m`` [n_fixes], the table
        ``horizontal_at_m``, ``d3_at_m`` [k], ``max_horizontal_m``, ``max_3d_m``,
        ``last_tau_s``, ``last_horizontal_m``, ``sol_sigma_horizontal_last_m`` (the
        solution's own horizontal sigma at the last fix), ``stated_horizontal_sigma_median_m``
        (the receiver's, inside the window); over the outages ``mean_horizontal_m``,
        ``max_horizontal_m``, ``mean_3d_m``, ``max_3d_m``, ``n_outages`` [k].
    """
    starts, ends = (np.asarray(w, dtype=float).reshape(-1) for w in windows)
    if res is None or starts.size == 0:
        return None
    k = len(drift_times)
    rows = [_one_outage(res, i, s, e, drift_times) for i, (s, e) in enumerate(zip(starts, ends))]
    mean_h, max_h, count = _over_outages(rows, "horizontal_at_m", k)
    mean_3, max_3, _ = _over_outages(rows, "d3_at_m", k)
    return {"drift_times_s": [float(x) for x in drift_times], "outages": rows,
            "mean_horizontal_m": mean_h, "max_horizontal_m": max_h,
            "mean_3d_m": mean_3, "max_3d_m": max_3, "n_outages": count}


# --------------------------------------------------------------------------------------
# NIS, sigmas, biases
# --------------------------------------------------------------------------------------

def _nis_entry(entry: Any) -> tuple[np.ndarray, np.ndarray, int]:
    """``(t, nis, dof)`` of a tuple or of a mapping ``{'t', 'values' | 'nis', 'dof'}``."""
    if isinstance(entry, Mapping):
        values = entry["values"] if "values" in entry else entry["nis"]
        t, dof = entry["t"], entry["dof"]
    else:
        t, values, dof = entry
    return (np.asarray(t, dtype=float).reshape(-1), np.asarray(values, dtype=float).reshape(-1),
            int(dof))


def nis_summary(nis: Mapping[str, Any] | None, alpha: float = 0.05) -> dict[str, Any]:
    """Summaries of the filter's normalized innovations squared, per measurement kind.

    Parameters
    ----------
    nis : mapping kind -> (t (n,) s, nis (n,), dof) or None
        One NIS value per update; a mapping ``{'t', 'values', 'dof'}`` is accepted too.
    alpha : float
        Two-sided level of the per-update chi-square band.

    Returns
    -------
    dict kind -> dict
        :func:`ins_gnss_fusion.analysis.metrics.nees_summary` (``n`` the count, ``mean``,
        ``sample_band_low``/``high``, ``fraction_in_sample_band``, ...) plus
        ``mean_over_dof`` (1 for a consistent filter), ``t_start`` and ``t_end`` (s).
    """
    out = {}
    for kind, entry in (nis or {}).items():
        t, values, dof = _nis_entry(entry)
        s = M.nees_summary(values, dof, alpha)
        s["mean_over_dof"] = s["mean"] / dof
        s["t_start"] = float(t[0]) if t.size else float("nan")
        s["t_end"] = float(t[-1]) if t.size else float("nan")
        out[str(kind)] = s
    return out


def _sigma_block(sol: Mapping[str, Any]) -> dict[str, Any]:
    """Final, median-with-GNSS-on and largest one-sigma values, in the solution's units."""
    cols = [c for c in _POS_STD + _VEL_STD + _ATT_STD if c in sol]
    if not cols:
        return {}
    on = (np.asarray(sol["gnss_on"]) == 1 if "gnss_on" in sol
          else np.ones(len(sol["t"]), dtype=bool))
    out: dict[str, Any] = {"t_final": float(np.asarray(sol["t"])[-1]), "final": {},
                           "median_gnss_on": {}, "max": {}}
    for c in cols:
        v = np.asarray(sol[c], dtype=float)
        out["final"][c] = float(v[-1])
        out["median_gnss_on"][c] = float(np.median(v[on])) if np.any(on) else float("nan")
        out["max"][c] = float(np.nanmax(v)) if np.any(np.isfinite(v)) else float("nan")
    if "lat_std" in sol and "lon_std" in sol:
        out["final_horizontal_m"] = float(np.hypot(out["final"]["lat_std"],
                                                   out["final"]["lon_std"]))
    return out


def evaluate_against_gnss(sol: Mapping[str, Any], gnss: Mapping[str, Any] | None,
                          schedule: Any = None, t_first: float | None = None,
                          lever_arm_b: Sequence[float] = (0.0, 0.0, 0.0),
                          nis: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Every metric of a solution against the GNSS, JSON-ready (NaN as None).

    The reference is the receiver's own solution with its own error (its stated sigma);
    see the module docstring for the inputs and the interpolation.

    Parameters
    ----------
    sol : mapping
        The solution (IMU position).
    gnss : mapping or None
        The bag's ``gnss`` section; positions or velocities may be missing.
    schedule : None, OutageSchedule-like, or (starts, ends)
        The outages (module docstring).
    t_first : float, optional
        Time of the first IMU sample, s (default: the solution's first row).
    lever_arm_b : sequence of 3 floats
        Antenna in the body frame (FRD), m.
    nis : mapping kind -> (t, nis, dof), optional
        The filter's innovations (:func:`nis_summary`).

    Returns
    -------
    dict
        ``schema``; ``reference`` (:data:`REFERENCE_TEXT`); ``span`` {``t_start``,
        ``t_end``, ``duration_s``, ``n_solution_rows``, ``t_first``, ``t_first_source``};
        ``lever_arm_b`` [3]; ``outage_windows`` {``starts_abs``, ``ends_abs``};
        ``gnss`` {``has_position``, ``has_velocity``, ``n_fixes``, ``n_velocities``};
        ``position_residuals`` and ``velocity_residuals`` (:func:`residual_stats`, units
        m and m/s, or None); ``outage_drift`` (:func:`outage_drift` or None);
        ``sigmas`` {``t_final``, ``final``, ``median_gnss_on``, ``max``: column -> value
        in the solution's units (m, m/s, rad), ``final_horizontal_m``};
        ``final_bias`` (:func:`ins_gnss_fusion.analysis.metrics.final_bias_errors`:
        ``t``, ``gyro_est_deg_h``, ``accel_est_mg``); ``nis`` (:func:`nis_summary`).
    """
    t = np.asarray(sol["t"], dtype=float)
    source = "argument"
    if t_first is None:
        t_first, source = float(t[0]), "solution start (assumed)"
    windows = outage_windows(schedule, t_first)
    larm = [float(x) for x in np.asarray(lever_arm_b, dtype=float).reshape(3)]
    pos = position_residuals(sol, gnss, larm, windows)
    vel = velocity_residuals(sol, gnss, larm, windows)
    has_bias = all(c in sol for c in ("bgx", "bgy", "bgz", "bax", "bay", "baz"))
    out = {
        "schema": SCHEMA, "reference": REFERENCE_TEXT,
        "span": {"t_start": float(t[0]), "t_end": float(t[-1]),
                 "duration_s": float(t[-1] - t[0]), "n_solution_rows": int(t.size),
                 "t_first": float(t_first), "t_first_source": source},
        "lever_arm_b": larm,
        "outage_windows": {"starts_abs": windows[0], "ends_abs": windows[1]},
        "gnss": {"has_position": pos is not None, "has_velocity": vel is not None,
                 "n_fixes": 0 if pos is None else int(pos["t"].size),
                 "n_velocities": 0 if vel is None else int(vel["t"].size)},
        "position_residuals": residual_stats(pos, "m"),
        "velocity_residuals": residual_stats(vel, "m_s"),
        "outage_drift": outage_drift(pos, windows),
        "sigmas": _sigma_block(sol),
        "final_bias": M.final_bias_errors(sol) if has_bias else None,
        "nis": nis_summary(nis),
    }
    return to_jsonable(out)


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------

def _windows_of(metrics: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    w = metrics.get("outage_windows") or {}
    return (np.asarray(w.get("starts_abs") or [], dtype=float),
            np.asarray(w.get("ends_abs") or [], dtype=float))


def _fig_trajectory(path: Path, sol: Mapping[str, Any], pos: Mapping[str, np.ndarray],
                    windows: tuple[np.ndarray, np.ndarray]) -> Path:
    """Solution (IMU) and fixes on the local east/north plane at the first good fix."""
    good = pos["ok"]
    sol_llh = np.column_stack([np.asarray(sol[c], dtype=float) for c in ("lat", "lon", "h")])
    llh0 = pos["llh"][good][0] if np.any(good) else sol_llh[0]
    sol_enu = earth.llh_to_enu(sol_llh, llh0)
    fix_enu = earth.llh_to_enu(np.where(good[:, None], pos["llh"], llh0), llh0)
    t = np.asarray(sol["t"], dtype=float)
    fig = Figure(figsize=(8.5, 8), constrained_layout=True)
    ax = fig.subplots()
    fixes = plots._thin(fix_enu[good & ~pos["withheld"]])[0]
    ax.plot(fixes[:, 0], fixes[:, 1], ".", color="k", ms=2.5, label="GNSS fixes (used)")
    s = plots._thin(sol_enu)[0]
    ax.plot(s[:, 0], s[:, 1], color="tab:blue", lw=0.9, label="solution (IMU)")
    for i, (start, end) in enumerate(zip(*windows)):
        m = (t >= start) & (t < end)
        if np.any(m):
            seg = sol_enu[m]
            ax.plot(seg[:, 0], seg[:, 1], color=plots._OUTAGE_COLOR, lw=2.0,
                    label="solution in GNSS outages" if i == 0 else None)
            ax.annotate(str(i + 1), (seg[0, 0], seg[0, 1]), fontsize=8,
                        color=plots._OUTAGE_COLOR)
    held = fix_enu[good & pos["withheld"]]
    if held.size:
        ax.plot(held[:, 0], held[:, 1], "x", color="tab:orange", ms=4,
                label="withheld fixes (not used by the filter)")
    ax.set_xlabel("east, m")
    ax.set_ylabel("north, m")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Trajectory: solution and GNSS fixes (local east/north at the first fix)")
    return plots._save(fig, path)


def _fig_residuals(path: Path, res: Mapping[str, np.ndarray], t0: float,
                   windows: tuple[np.ndarray, np.ndarray], unit: str, what: str) -> Path:
    """N, E, D residuals of the GNSS-on epochs with the receiver's +-3 stated sigma."""
    used = res["used"]
    t = res["t"][used] - t0
    fig = Figure(figsize=(11, 7.5), constrained_layout=True)
    axes = fig.subplots(3, 1, sharex=True)
    tt, ee, ss = plots._thin(t, res["ned"][used], res["std"][used])
    for j, (ax, axis) in enumerate(zip(axes, ("north", "east", "down"))):
        ax.plot(tt, ee[:, j], ".", color="tab:blue", ms=2.5, label=f"{what} residual")
        if np.any(np.isfinite(ss[:, j])):
            ax.plot(tt, 3.0 * ss[:, j], color="k", lw=0.8, ls="--",
                    label="+-3 stated sigma (receiver)")
            ax.plot(tt, -3.0 * ss[:, j], color="k", lw=0.8, ls="--")
        plots._shade_outages(ax, list(zip(*windows)), t0, label=(j == 0))
        ax.set_ylabel(f"{axis}, {unit}")
        ax.grid(True, alpha=0.3)
        if j == 0:
            ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time since start, s")
    fig.suptitle(f"{what.capitalize()} residuals, solution (antenna) minus GNSS, GNSS on")
    return plots._save(fig, path)


def _fig_drift(path: Path, drift: Mapping[str, Any]) -> Path:
    """Horizontal and 3-D drift against the withheld fixes vs time since the outage start."""
    fig = Figure(figsize=(11, 7), constrained_layout=True)
    axes = fig.subplots(2, 1, sharex=True)
    rows = drift["outages"]
    for ax, key, mean_key, label in ((axes[0], "horizontal_m", "mean_horizontal_m",
                                      "horizontal"), (axes[1], "d3_m", "mean_3d_m", "3-D")):
        for r in rows:
            tau = np.asarray(list(r["tau_s"]), dtype=float)
            y = np.asarray([np.nan if v is None else v for v in r[key]], dtype=float)
            ax.plot(tau, y, lw=1.0, label=f"outage {r['index']}" if len(rows) <= 10 else None)
        mean = np.asarray([np.nan if v is None else v for v in drift[mean_key]], dtype=float)
        ax.plot(drift["drift_times_s"], mean, "ks--", mfc="none", label="mean over outages")
        sig = [r["stated_horizontal_sigma_median_m"] for r in rows
               if r.get("stated_horizontal_sigma_median_m") is not None]
        if sig and key == "horizontal_m":
            ax.axhline(float(np.median(sig)), color="tab:orange", ls=":", lw=1.0,
                       label="receiver's stated horizontal sigma (median)")
        ax.set_ylabel(f"{label} distance from the fixes, m")
        ax.set_ylim(bottom=0)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize=8, ncol=2)
    axes[-1].set_xlabel("time since the outage start, s")
    fig.suptitle("Drift during the GNSS outages against the withheld fixes (the receiver's "
                 "own solution)")
    return plots._save(fig, path)


def _fig_sigmas(path: Path, sol: Mapping[str, Any], t0: float,
                windows: tuple[np.ndarray, np.ndarray]) -> Path:
    """The solution's one-sigma position (m), velocity (m/s) and attitude (deg)."""
    t = np.asarray(sol["t"], dtype=float)
    groups = [(cols, unit, scale) for cols, unit, scale in
              ((_POS_STD, "position sigma, m", 1.0), (_VEL_STD, "velocity sigma, m/s", 1.0),
               (_ATT_STD, "attitude sigma, deg", 180.0 / np.pi))
              if all(c in sol for c in cols)]
    fig = Figure(figsize=(11, 2.6 * max(len(groups), 1) + 0.6), constrained_layout=True)
    axes = np.atleast_1d(fig.subplots(max(len(groups), 1), 1, sharex=True))
    for ax, (cols, unit, scale) in zip(axes, groups):
        for c in cols:
            tt, yy = plots._thin(t, np.asarray(sol[c], dtype=float) * scale)
            ax.plot(tt - t0, yy, lw=1.0, label=c)
        plots._shade_outages(ax, list(zip(*windows)), t0)
        ax.set_yscale("log")
        ax.set_ylabel(unit)
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(loc="best", fontsize=8)
    if not groups:
        axes[0].text(0.5, 0.5, "the solution has no sigmas", ha="center", va="center",
                     transform=axes[0].transAxes)
    axes[-1].set_xlabel("time since start, s")
    fig.suptitle("The solution's one-sigma values (from the filter's covariance)")
    return plots._save(fig, path)


def _fig_biases(path: Path, sol: Mapping[str, Any], t0: float,
                windows: tuple[np.ndarray, np.ndarray]) -> Path:
    """Estimated gyro (deg/h) and accelerometer (mg) biases, one panel per axis."""
    t = np.asarray(sol["t"], dtype=float)
    fig = Figure(figsize=(11, 8), constrained_layout=True)
    axes = fig.subplots(3, 2, sharex=True)
    groups = ((("bgx", "bgy", "bgz"), M.RAD_S_TO_DEG_H, "gyro bias, deg/h"),
              (("bax", "bay", "baz"), M.MS2_TO_MG, "accelerometer bias, mg"))
    for col, (names, scale, what) in enumerate(groups):
        for row, (name, axis) in enumerate(zip(names, "xyz")):
            ax = axes[row, col]
            tt, yy = plots._thin(t, np.asarray(sol[name], dtype=float) * scale)
            ax.plot(tt - t0, yy, color="tab:blue", lw=1.0, label="estimate")
            plots._shade_outages(ax, list(zip(*windows)), t0, label=(row == 0))
            ax.set_ylabel(f"{axis} {what}")
            ax.grid(True, alpha=0.3)
            if row == 0:
                ax.legend(loc="best", fontsize=8)
            if row == 2:
                ax.set_xlabel("time since start, s")
    fig.suptitle("Estimated gyro and accelerometer biases (body frame)")
    return plots._save(fig, path)


def _moving_mean(v: np.ndarray, w: int = 31) -> np.ndarray:
    vf = np.where(np.isfinite(v), v, 0.0)
    cnt = np.convolve(np.isfinite(v).astype(float), np.ones(w), "same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.convolve(vf, np.ones(w), "same") / cnt


def _fig_nis(path: Path, nis: Mapping[str, Any], t0: float,
             windows: tuple[np.ndarray, np.ndarray], alpha: float = 0.05) -> Path:
    """NIS per update, one panel per kind, with the per-update chi-square band."""
    from scipy.stats import chi2

    kinds = list(nis.items())
    fig = Figure(figsize=(11, 2.8 * len(kinds) + 0.6), constrained_layout=True)
    axes = np.atleast_1d(fig.subplots(len(kinds), 1, sharex=True))
    for ax, (kind, entry) in zip(axes, kinds):
        t, v, dof = _nis_entry(entry)
        tt, vv = plots._thin(t - t0, v)
        ax.plot(tt, vv, ".", color="tab:blue", ms=2, alpha=0.5, label=f"{kind} NIS")
        if v.size >= 31:
            tt, mm = plots._thin(t - t0, _moving_mean(v))
            ax.plot(tt, mm, color="tab:blue", lw=1.3, label="31-update moving mean")
        lo, hi = chi2.ppf(alpha / 2, dof), chi2.ppf(1 - alpha / 2, dof)
        ax.axhspan(lo, hi, color="tab:green", alpha=0.1, lw=0,
                   label=f"{100 * (1 - alpha):.0f}% chi-square band, dof {dof}")
        ax.axhline(dof, color="tab:green", ls=":", lw=0.8)
        plots._shade_outages(ax, list(zip(*windows)), t0)
        ax.set_yscale("log")
        ax.set_ylabel("NIS")
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time since start, s")
    fig.suptitle("Normalized innovation squared of the GNSS updates")
    return plots._save(fig, path)


def gnss_figures(out_dir: str | os.PathLike, sol: Mapping[str, Any],
                 gnss: Mapping[str, Any] | None, metrics: Mapping[str, Any],
                 nis: Mapping[str, Any] | None = None) -> list[Path]:
    """Draw the figures of the GNSS evaluation into ``out_dir`` (created if needed).

    Parameters
    ----------
    out_dir : path-like
    sol, gnss : mappings
        The inputs of :func:`evaluate_against_gnss`.
    metrics : mapping
        Its result (lever arm, outage windows, time origin, drift curves).
    nis : mapping kind -> (t, nis, dof), optional
        The filter's innovations; the NIS figure is drawn when given.

    Returns
    -------
    list of Path
        The PNGs written, named as in :data:`FIGURE_FILES`: the trajectory and the
        position residuals (with positions), the velocity residuals (with velocities), the
        outage drift (with outages and positions), the sigmas, the biases (when the
        solution has them) and the NIS (when given).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    f = {k: out_dir / v for k, v in FIGURE_FILES.items()}
    windows = _windows_of(metrics)
    t0 = (metrics.get("span") or {}).get("t_first")
    t0 = float(np.asarray(sol["t"])[0] if t0 is None else t0)
    larm = metrics.get("lever_arm_b") or (0.0, 0.0, 0.0)
    pos = position_residuals(sol, gnss, larm, windows)
    vel = velocity_residuals(sol, gnss, larm, windows)
    figs = []
    if pos is not None:
        figs.append(_fig_trajectory(f["gnss_trajectory"], sol, pos, windows))
        figs.append(_fig_residuals(f["gnss_residuals"], pos, t0, windows, "m", "position"))
    if vel is not None:
        figs.append(_fig_residuals(f["gnss_velocity_residuals"], vel, t0, windows, "m/s",
                                   "velocity"))
    if metrics.get("outage_drift"):
        figs.append(_fig_drift(f["gnss_outage_drift"], metrics["outage_drift"]))
    figs.append(_fig_sigmas(f["gnss_sigmas"], sol, t0, windows))
    if all(c in sol for c in ("bgx", "bgy", "bgz", "bax", "bay", "baz")):
        figs.append(_fig_biases(f["gnss_biases"], sol, t0, windows))
    if nis:
        figs.append(_fig_nis(f["gnss_nis"], nis, t0, windows))
    return figs


# --------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------

def _f(x: Any, fmt: str = ".2f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return format(float(x), fmt)


def _residual_table(r: Mapping[str, Any], unit: str, label: str) -> list[str]:
    u = unit.replace("/", "_")
    fmt = ".2f" if unit == "m" else ".3f"
    lines = [f"| {label} | horizontal | vertical |", "|---|---|---|"]
    for name, key in (("RMS", "rms"), ("95th percentile", "p95"), ("max", "max")):
        lines.append(f"| {name}, {unit} | {_f(r.get(f'horizontal_{key}_{u}'), fmt)} | "
                     f"{_f(r.get(f'vertical_{key}_{u}'), fmt)} |")
    lines.append(f"| receiver's stated sigma (median), {unit} | "
                 f"{_f(r.get(f'stated_horizontal_sigma_median_{u}'), fmt)} | "
                 f"{_f(r.get(f'stated_vertical_sigma_median_{u}'), fmt)} |")
    lines.append(f"| RMS / stated sigma | {_f(r.get('horizontal_rms_over_stated'))} | "
                 f"{_f(r.get('vertical_rms_over_stated'))} |")
    lines += ["", "| axis | mean | RMS |", "|---|---|---|"]
    for axis in ("north", "east", "down"):
        lines.append(f"| {axis}, {unit} | {_f(r.get(f'{axis}_mean_{u}'), fmt)} | "
                     f"{_f(r.get(f'{axis}_rms_{u}'), fmt)} |")
    lines += ["", f"{r.get('n_used')} epochs used of {r.get('n_epochs')}: "
              f"{r.get('n_withheld')} inside outages (withheld), {r.get('n_not_aided')} "
              f"where the solution was not GNSS-aided, {r.get('n_outside_solution')} outside "
              f"the solution's span, {r.get('n_bad_status', 0)} with a bad status.", ""]
    return lines


def _drift_table(d: Mapping[str, Any], key: str, what: str) -> list[str]:
    times = [float(x) for x in d["drift_times_s"]]
    head = ["outage", "start (abs), s", "duration, s", "fixes"]
    head += [f"{x:g} s" for x in times] + [f"max {what}, m"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in d["outages"]:
        row = [str(r["index"]), f"{float(r['start_abs']):.3f}", f"{float(r['duration_s']):g}",
               str(r["n_fixes"])] + [_f(v) for v in r[f"{key}_at_m"]]
        row.append(_f(r["max_horizontal_m" if key == "horizontal" else "max_3d_m"]))
        lines.append("| " + " | ".join(row) + " |")
    mean_key, max_key = (("mean_horizontal_m", "max_horizontal_m") if key == "horizontal"
                         else ("mean_3d_m", "max_3d_m"))
    for label, k in (("mean", mean_key), ("max", max_key)):
        lines.append("| " + " | ".join([f"**{label}**", "", "", ""] + [_f(v) for v in d[k]]
                                       + [""]) + " |")
    lines.append("")
    return lines


def _drift_section(d: Mapping[str, Any] | None) -> list[str]:
    if not d:
        return []
    lines = ["## Drift in the outages against the withheld fixes", "",
             "Distance of the solution (antenna) from the fixes inside each outage window "
             "[start, end), which the filter did not use, at each time since the outage "
             "start (the fix at that time, else linear between the fixes around it; n/a "
             "past the window or the last fix). The fixes carry the receiver's own error "
             "(stated horizontal sigma in the last column of the per-outage table below); "
             "nothing is subtracted.", "", "### Horizontal, m", ""]
    lines += _drift_table(d, "horizontal", "horizontal")
    lines += ["### 3-D, m", ""]
    lines += _drift_table(d, "d3", "3-D")
    lines += ["### Per outage: at the last withheld fix", "",
              "| outage | time since start, s | horizontal, m | solution's horizontal sigma, "
              "m | receiver's stated horizontal sigma, m |", "|---|---|---|---|---|"]
    for r in d["outages"]:
        lines.append(f"| {r['index']} | {_f(r['last_tau_s'], '.1f')} | "
                     f"{_f(r['last_horizontal_m'])} | {_f(r['sol_sigma_horizontal_last_m'])} "
                     f"| {_f(r['stated_horizontal_sigma_median_m'])} |")
    lines.append("")
    return lines


def _sigma_bias_section(s: Mapping[str, Any], b: Mapping[str, Any] | None) -> list[str]:
    lines = []
    if s:
        deg = 180.0 / math.pi
        lines += ["## The solution's sigmas", "",
                  f"One sigma from the filter's covariance; final at t = "
                  f"{_f(s.get('t_final'), '.3f')} s.", "",
                  "| quantity | final | median with GNSS on | max |", "|---|---|---|---|"]
        for c in s["final"]:
            unit, scale, fmt = (("deg", deg, ".3f") if c in _ATT_STD else
                                ("m/s", 1.0, ".3f") if c in _VEL_STD else ("m", 1.0, ".2f"))
            vals = [s[k][c] for k in ("final", "median_gnss_on", "max")]
            lines.append(f"| {c}, {unit} | " + " | ".join(
                _f(None if v is None else v * scale, fmt) for v in vals) + " |")
        lines.append("")
    if b:
        lines += ["## Final bias estimates", "",
                  f"At t = {_f(b.get('t'), '.3f')} s (the last epoch); no truth, so no error.",
                  "", "| axis | gyro, deg/h | accel, mg |", "|---|---|---|"]
        for i, axis in enumerate("xyz"):
            lines.append(f"| {axis} | {_f(b['gyro_est_deg_h'][i], '.3f')} | "
                         f"{_f(b['accel_est_mg'][i], '.3f')} |")
        lines.append("")
    return lines


def _nis_section(nis: Mapping[str, Any] | None) -> list[str]:
    if not nis:
        return []
    lines = ["## Innovations (NIS)", "",
             "NIS = nu^T S^-1 nu per update; for a consistent filter its mean is the dof and "
             "95 % of the updates fall inside the two-sided 95 % chi-square band.", "",
             "| kind | dof | updates | mean NIS / dof | fraction inside the 95% band |",
             "|---|---|---|---|---|"]
    for kind, s in nis.items():
        lines.append(f"| {kind} | {s.get('dof')} | {s.get('n')} | "
                     f"{_f(s.get('mean_over_dof'), '.3g')} | "
                     f"{_f(s.get('fraction_in_sample_band'), '.3f')} |")
    lines.append("")
    return lines


def gnss_report_section(metrics: Mapping[str, Any]) -> list[str]:
    """Markdown lines (level-2 sections with tables) of :func:`evaluate_against_gnss`'s
    metrics: the GNSS-on residuals (position, velocity), the outage drift, the sigmas and
    biases, the NIS. Sections without data are left out (a line says so for residuals)."""
    m = json.loads(json.dumps(to_jsonable(metrics)))
    lines = ["## Solution against the GNSS (GNSS on)", "",
             "At every fix outside the outages where the solution was GNSS-aided: the "
             "solution interpolated to the fix stamp, moved to the antenna with the lever arm "
             f"{m.get('lever_arm_b')} m (body FRD), minus the fix, on the local NED plane at "
             "the fix. The receiver's stated sigma is the figure to compare the RMS with.", ""]
    pos, vel = m.get("position_residuals"), m.get("velocity_residuals")
    if pos:
        lines += ["### Position", ""] + _residual_table(pos, "m", "position residual")
    else:
        lines += ["No GNSS positions in the data.", ""]
    if vel:
        lines += ["### Velocity", ""] + _residual_table(vel, "m/s", "velocity residual")
    else:
        lines += ["No GNSS velocities in the data.", ""]
    lines += _drift_section(m.get("outage_drift"))
    lines += _sigma_bias_section(m.get("sigmas") or {}, m.get("final_bias"))
    lines += _nis_section(m.get("nis"))
    return lines


def _run_lines(meta: Mapping[str, Any], m: Mapping[str, Any]) -> list[str]:
    span = m.get("span") or {}
    w = m.get("outage_windows") or {}
    n_out = len(w.get("starts_abs") or [])
    lines = ["## What was run", ""]
    for key, label in (("bag", "bag"), ("dataset", "dataset"), ("mode", "mode"),
                       ("filter", "filter"), ("params", "parameters")):
        if meta.get(key):
            lines.append(f"- {label}: `{meta[key]}`")
    lines.append(f"- GNSS outages: {n_out}" + (" (" + ", ".join(
        f"[{_f(s, '.3f')}, {_f(e, '.3f')})" for s, e in zip(w["starts_abs"], w["ends_abs"]))
        + " s, absolute)" if n_out else ""))
    lines.append(f"- solution: {span.get('n_solution_rows')} epochs from "
                 f"{_f(span.get('t_start'), '.3f')} to {_f(span.get('t_end'), '.3f')} s "
                 f"({_f(span.get('duration_s'), '.1f')} s); time origin "
                 f"{_f(span.get('t_first'), '.3f')} s ({span.get('t_first_source')})")
    g = m.get("gnss") or {}
    lines.append(f"- GNSS: {g.get('n_fixes', 0)} fixes, {g.get('n_velocities', 0)} "
                 f"velocities; lever arm {m.get('lever_arm_b')} m (body FRD)")
    if meta.get("run_time_s") is not None:
        lines.append(f"- processing time: {_f(meta['run_time_s'], '.1f')} s")
    for key in ("command", "created"):
        if meta.get(key):
            lines.append(f"- {key}: `{meta[key]}`" if key == "command"
                         else f"- {key}: {meta[key]}")
    return lines + [""]


def _jsonable_meta(meta: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in meta.items():
        try:
            out[str(k)] = to_jsonable(v)
        except TypeError:
            out[str(k)] = str(v)
    return out


def write_gnss_report(out_dir: str | os.PathLike, metrics: Mapping[str, Any],
                      figures: Sequence[str | os.PathLike] | Mapping[str, Any],
                      meta: Mapping[str, Any] | None = None) -> Path:
    """Write ``out_dir/report.md`` and ``out_dir/metrics.json`` of the GNSS evaluation.

    Parameters
    ----------
    out_dir : path-like
        Created if needed; an existing ``report.md`` / ``metrics.json`` is replaced (the
        caller decides about ``--force``).
    metrics : mapping
        From :func:`evaluate_against_gnss`.
    figures : sequence of paths, or mapping key -> path
        From :func:`gnss_figures`; embedded with links relative to ``out_dir``, captioned
        by file name (:data:`FIGURE_FILES`).
    meta : mapping, optional
        The run's metadata (``bag``, ``dataset``, ``mode``, ``filter``, ``params``,
        ``run_time_s``, ``command``, ``created``; all optional), stored under ``meta``.

    Returns
    -------
    Path
        The report's path.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = dict(meta or {})
    paths = list(figures.values()) if isinstance(figures, Mapping) else list(figures)
    by_file = {v: k for k, v in FIGURE_FILES.items()}
    doc = json.loads(json.dumps(to_jsonable(metrics)))
    doc["figures"] = {by_file.get(Path(p).name, Path(p).stem): os.path.relpath(p, out_dir)
                      for p in paths}
    doc["meta"] = _jsonable_meta(meta)
    lines = ["# SINS/GNSS solution against the GNSS receiver (no ground truth)", "",
             "## What the reference is", "", f"**{REFERENCE_TEXT}**", "",
             "The GNSS-on residuals show how closely the solution follows the fixes it was "
             "given; the outage drift shows how far it wanders from the fixes it was not "
             "given. Neither is an accuracy against the truth.", ""]
    lines += _run_lines(meta, doc)
    lines += gnss_report_section(doc)
    if doc["figures"]:
        lines += ["## Figures", ""]
        for key, rel in doc["figures"].items():
            caption = _CAPTIONS.get(key, key)
            lines += [f"### {caption}", "", f"![{caption}]({rel})", ""]
    (out_dir / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    path = out_dir / "report.md"
    path.write_text("\n".join(lines).rstrip() + "\n", encoding="utf-8")
    return path
