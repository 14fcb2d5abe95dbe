"""A solution against the GNSS itself: the metrics of a bag without ground truth.

A user's bag (IMU + GNSS, no truth topic) can still show two things: how closely the
solution follows the fixes it was given, and how far it drifts from the fixes it was
*not* given (the ones inside the GNSS outages the injector or a schedule withheld). Three
calls, in this order, make ``report.md``, ``metrics.json`` and the PNG figures::

    metrics = gnss_metrics.evaluate_against_gnss(sol, gnss, schedule, t_first, lever, nis)
    figures = gnss_figures.gnss_figures(out_dir, sol, gnss, metrics, nis=nis)
    gnss_report.write_gnss_report(out_dir, metrics, figures, meta)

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

from typing import Any, Mapping, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from ..core import earth
from ..core.attitude import dcm_from_euler
from ..frames import fix_status_usable
from . import metrics as M
from .solution_io import to_jsonable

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

_EPS_T = 1e-6
#: the solution's sigma columns of position, velocity and attitude
POS_STD_COLUMNS = ("lat_std", "lon_std", "h_std")
VEL_STD_COLUMNS = ("vn_std", "ve_std", "vd_std")
ATT_STD_COLUMNS = ("roll_std", "pitch_std", "yaw_std")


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
           + POS_STD_COLUMNS + VEL_STD_COLUMNS}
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
        "std_pos": np.column_stack([lin(col[c]) for c in POS_STD_COLUMNS]),
        "std_vel": np.column_stack([lin(col[c]) for c in VEL_STD_COLUMNS]),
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
    """Solution antenna velocity minus the GNSS velocity, NED (m/s).

    The residual is taken at every velocity stamp. The antenna moves at
    ``v + C_b^n (w_nb^b x l_b)``. Returns None when ``gnss`` has no velocities; else the keys of
    :func:`position_residuals` (``ned`` in m/s, ``std`` and ``sol_std`` in m/s, no ``llh``);
    ``ok`` is finite velocity (the velocity message has no status).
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
    """``vec`` (n, 3) at ``tau == x``: the sample there, else linear between two.

    The two samples around ``x`` are no further apart than :data:`MAX_INTERP_GAP_S`; None
    outside.
    """
    j = int(np.searchsorted(tau, x - _EPS_T))
    if j < tau.size and abs(tau[j] - x) <= _EPS_T:
        return vec[j]
    if 0 < j < tau.size and tau[j] - tau[j - 1] <= MAX_INTERP_GAP_S:
        f = (x - tau[j - 1]) / (tau[j] - tau[j - 1])
        return vec[j - 1] + f * (vec[j] - vec[j - 1])
    return None


def _one_outage(res: Mapping[str, np.ndarray], k: int, start: float, end: float,
                drift_times: Sequence[float]) -> dict[str, Any]:
    inside = res["ok"] & (res["t"] >= start) & (res["t"] < end)
    sel = inside & res["covered"]
    tau = res["t"][sel] - start
    ned = res["ned"][sel]
    horiz, d3 = np.hypot(ned[:, 0], ned[:, 1]), np.linalg.norm(ned, axis=1)
    at_h, at_3 = [], []
    last = float(tau[-1]) if tau.size else float("nan")
    for x in drift_times:
        v = None
        if x < end - start - _EPS_T and x <= last + _EPS_T:
            v = _vector_at(tau, ned, float(x))
        elif last < x <= end - start + _EPS_T and end - start - last <= MAX_INTERP_GAP_S:
            v = ned[-1]                     # the outage's end: its last withheld fix
        at_h.append(float("nan") if v is None else float(np.hypot(v[0], v[1])))
        at_3.append(float("nan") if v is None else float(np.linalg.norm(v)))
    sol_std, std = res["sol_std"][sel], res["std"][sel]
    end_nees = float("nan")
    if tau.size:
        var = sol_std[-1, :2] ** 2 + np.nan_to_num(std[-1, :2]) ** 2
        if np.all(var > 0):
            end_nees = float(np.sum(ned[-1, :2] ** 2 / var))
    return {
        "index": k + 1, "start_abs": float(start), "end_abs": float(end),
        "duration_s": float(end - start), "n_fixes": int(sel.sum()),
        "n_withheld": int(inside.sum()),
        "tau_s": tau, "horizontal_m": horiz, "d3_m": d3,
        "horizontal_at_m": at_h, "d3_at_m": at_3,
        "max_horizontal_m": _max(horiz), "max_3d_m": _max(d3),
        "last_tau_s": float(tau[-1]) if tau.size else float("nan"),
        "last_horizontal_m": float(horiz[-1]) if tau.size else float("nan"),
        "sol_sigma_horizontal_last_m": (float(np.hypot(*sol_std[-1, :2])) if tau.size
                                        else float("nan")),
        "stated_horizontal_sigma_median_m": _median_positive(np.hypot(std[:, 0], std[:, 1])),
        "end_horizontal_nees": end_nees,
    }


#: two-sided probabilities of 1, 2 and 3 sigma, and the chi-square (2 dof) radii squared
#: of those regions in the plane: -2 ln(1 - P)
SIGMA_LEVELS = (1, 2, 3)
_SIGMA_P = (0.682689492, 0.954499736, 0.997300204)


def sigma_coverage(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """How often the forward sigma at an outage's end covers the real drift there.

    Per outage the horizontal error at its last withheld fix, normalized by the solution's
    horizontal variances plus the fix's stated ones (``end_horizontal_nees``, chi-square
    with 2 dof for a consistent filter), against the regions holding 68.3, 95.4 and 99.7 %
    of a Gaussian (1, 2, 3 sigma): the share of outages inside each (``share``), beside the
    share a consistent filter has (``expected``), over ``n`` outages.
    """
    nees = np.array([r["end_horizontal_nees"] for r in rows], dtype=float)
    nees = nees[np.isfinite(nees)]
    radii = [-2.0 * np.log(1.0 - p) for p in _SIGMA_P]
    share = [float(np.mean(nees <= r2)) if nees.size else float("nan") for r2 in radii]
    return {"levels": list(SIGMA_LEVELS), "share": share, "expected": list(_SIGMA_P),
            "n": int(nees.size)}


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
    a time past the window's last withheld fix but within its length reads that last fix
    (the outage's end: a 30 s outage of 4 Hz fixes ends at 29.75 s); NaN where the window
    holds no fix there.

    Returns
    -------
    dict or None
        None without positions or outages. Else ``drift_times_s`` [k]; ``outages``: one
        dict per window, ``index`` (1-based), ``start_abs``, ``end_abs``, ``duration_s``,
        ``n_fixes``, the curves ``tau_s``, ``horizontal_m``, ``d3_m`` [n_fixes], the table
        ``horizontal_at_m``, ``d3_at_m`` [k], ``max_horizontal_m``, ``max_3d_m``,
        ``last_tau_s``, ``last_horizontal_m``, ``sol_sigma_horizontal_last_m`` (the
        solution's own horizontal sigma at the last fix), ``stated_horizontal_sigma_median_m``
        (the receiver's, inside the window), ``end_horizontal_nees`` (the error at the last
        fix normalized by the sigmas, :func:`sigma_coverage`); over the outages
        ``mean_horizontal_m``, ``max_horizontal_m``, ``mean_3d_m``, ``max_3d_m``,
        ``n_outages`` [k]; ``coverage`` (:func:`sigma_coverage`).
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
            "mean_3d_m": mean_3, "max_3d_m": max_3, "n_outages": count,
            "coverage": sigma_coverage(rows)}


# --------------------------------------------------------------------------------------
# NIS, sigmas, biases
# --------------------------------------------------------------------------------------

def nis_entry(entry: Any) -> tuple[np.ndarray, np.ndarray, int]:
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
        ``mean_over_dof`` (1 for a consistent filter), ``t_start`` and ``t_end`` (s); with
        the entry's ``outcomes`` ({status: count}, :class:`~ins_gnss_fusion.app.offline.
        InnovationLog`) also those, ``refused_share``, the share of the kind's
        measurements the gate refused ('gated' or 'rejected'), and ``forced_share``, the
        share it forced in.
    """
    out = {}
    for kind, entry in (nis or {}).items():
        t, values, dof = nis_entry(entry)
        s = M.nees_summary(values, dof, alpha)
        s["mean_over_dof"] = s["mean"] / dof
        counts = entry.get("outcomes") if isinstance(entry, Mapping) else None
        if counts:
            total = sum(counts.values())
            s["outcomes"] = {str(k): int(v) for k, v in counts.items()}
            s["refused_share"] = (counts.get("gated", 0) + counts.get("rejected", 0)) / total
            s["forced_share"] = counts.get("forced", 0) / total
        s["t_start"] = float(t[0]) if t.size else float("nan")
        s["t_end"] = float(t[-1]) if t.size else float("nan")
        out[str(kind)] = s
    return out


def _sigma_block(sol: Mapping[str, Any]) -> dict[str, Any]:
    """Final, median-with-GNSS-on and largest one-sigma values.

    The values are in the solution's units.
    """
    cols = [c for c in POS_STD_COLUMNS + VEL_STD_COLUMNS + ATT_STD_COLUMNS if c in sol]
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

