"""Figures of a run: the paper's Fig. 4 to 8, NEES and the outage table.

Fig. 4 to 8 are drawn as equivalents of the paper's figures. Every function draws one figure,
writes it as a PNG to ``path`` and returns the path. Figures are made with matplotlib's object API
on the Agg canvas (no pyplot, no global backend switch, safe without a display). Long series are
thinned to a few thousand points (block means for the 200 Hz specific force) so plotting stays
fast.

Time axes are in seconds since ``t0`` (the first IMU sample when known), as in the paper.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ins_gnss_fusion.analysis.metrics import (
    MS2_TO_MG, PAPER_T_OFFS, PAPER_TABLE, PARAM_UNITS, RAD_S_TO_DEG_H, G_STANDARD,
)
from ins_gnss_fusion.core import earth

__all__ = [
    "MAX_POINTS",
    "plot_biases",
    "plot_heading_specific_force",
    "plot_exyz_gnss_on",
    "plot_trajectory",
    "plot_exyz_outages",
    "plot_nees",
    "plot_outage_table",
]

#: Points per plotted series at most.
MAX_POINTS = 4000

_OUTAGE_COLOR = "tab:red"
_DPI = 110


def _stride(n: int, max_points: int = MAX_POINTS) -> int:
    return max(1, int(np.ceil(n / max_points)))


def _thin(*arrays: Any, max_points: int = MAX_POINTS) -> list[np.ndarray]:
    arrays = [np.asarray(a) for a in arrays]
    s = _stride(len(arrays[0]), max_points)
    return [a[::s] for a in arrays]


def _block_mean(t: np.ndarray, x: np.ndarray, max_points: int = MAX_POINTS):
    """Means over consecutive blocks (thinning and smoothing in one)."""
    s = _stride(t.size, max_points)
    if s == 1:
        return t, x
    m = (t.size // s) * s
    return (t[:m].reshape(-1, s).mean(axis=1),
            x[:m].reshape((-1, s) + x.shape[1:]).mean(axis=1))


def _save(fig: Figure, path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=_DPI)
    return path


def _ylim_from_zero(ax: Any, y: np.ndarray) -> None:
    """y axis from 0 to a little above the largest finite value."""
    y = np.asarray(y, dtype=float)
    top = float(np.nanmax(y)) if np.any(np.isfinite(y)) else 1.0
    ax.set_ylim(0.0, max(top * 1.08, 1e-3))


def _t0(t0: float | None, t: np.ndarray) -> float:
    return float(t[0]) if t0 is None else float(t0)


def _shade_outages(ax: Any, windows: Sequence[tuple[float, float]] | None, t0: float,
                   label: bool = True) -> None:
    for i, (s, e) in enumerate(windows or ()):
        ax.axvspan(s - t0, e - t0, color=_OUTAGE_COLOR, alpha=0.12, lw=0,
                   label="GNSS outage" if (label and i == 0) else None)


def _windows(starts_abs: Any, ends_abs: Any) -> list[tuple[float, float]]:
    if starts_abs is None:
        return []
    return [(float(s), float(e)) for s, e in zip(np.ravel(starts_abs), np.ravel(ends_abs))]


# --------------------------------------------------------------------------------------
# Fig. 4: biases
# --------------------------------------------------------------------------------------

def plot_biases(path: str | os.PathLike, sol: Mapping[str, Any],
                truth: Mapping[str, Any] | None = None, t0: float | None = None,
                truth_label: str = "truth") -> Path:
    """Fig. 4: estimated gyro (deg/h) and accelerometer (mg) constant drifts vs truth.

    Parameters
    ----------
    path : path-like
        PNG to write.
    sol : mapping
        A solution (``t``, ``bgx .. baz``).
    truth : mapping, optional
        ``gyro`` (rad/s) and ``accel`` (m/s^2), each (3,) constants or (m, 3) series with
        ``t`` (m,); ``label`` overrides ``truth_label``.
    t0 : float, optional
        Time origin, s (default: the solution's first epoch).
    """
    t = np.asarray(sol["t"], dtype=float)
    t0 = _t0(t0, t)
    label = (truth or {}).get("label", truth_label) if truth is not None else truth_label
    fig = Figure(figsize=(11, 8), constrained_layout=True)
    axes = fig.subplots(3, 2, sharex=True)
    groups = (("gyro", ("bgx", "bgy", "bgz"), RAD_S_TO_DEG_H, "deg/h", "gyro drift"),
              ("accel", ("bax", "bay", "baz"), MS2_TO_MG, "mg", "accelerometer drift"))
    for col, (kind, names, scale, unit, what) in enumerate(groups):
        for row, (name, axis) in enumerate(zip(names, "xyz")):
            ax = axes[row, col]
            tt, yy = _thin(t, np.asarray(sol[name], dtype=float) * scale)
            ax.plot(tt - t0, yy, color="tab:blue", lw=1.0, label="EKF estimate")
            if truth is not None and kind in truth:
                value = np.asarray(truth[kind], dtype=float)
                if value.ndim == 1:
                    ax.axhline(value[row] * scale, color="k", ls="--", lw=1.0, label=label)
                else:
                    tt2, yy2 = _thin(np.asarray(truth["t"], dtype=float), value[:, row] * scale)
                    ax.plot(tt2 - t0, yy2, color="k", ls="--", lw=0.8, label=label)
            ax.set_ylabel(f"{axis} {what}, {unit}")
            ax.grid(True, alpha=0.3)
            if row == 0:
                ax.legend(loc="best", fontsize=8)
            if row == 2:
                ax.set_xlabel("time since start, s")
    fig.suptitle("Fig. 4 equivalent: estimated gyro and accelerometer constant drifts")
    return _save(fig, path)


# --------------------------------------------------------------------------------------
# Fig. 5: heading error and specific force
# --------------------------------------------------------------------------------------

def plot_heading_specific_force(path: str | os.PathLike, errors: Mapping[str, Any],
                                imu_t: Any = None, imu_accel: Any = None,
                                t0: float | None = None,
                                windows: Sequence[tuple[float, float]] | None = None) -> Path:
    """Fig. 5: heading error (deg) above the normalized specific force ||f^b|| / g.

    Parameters
    ----------
    errors : mapping
        From :func:`ins_gnss_fusion.analysis.metrics.solution_errors` (``t``, ``yaw``).
    imu_t, imu_accel : array_like, (m,) and (m, 3), optional
        IMU times (s) and specific force (m/s^2). Without them the lower axes say so.
    t0 : float, optional
        Time origin, s.
    windows : sequence of (start, end), optional
        Outage windows (absolute s) to shade.
    """
    t = np.asarray(errors["t"], dtype=float)
    t0 = _t0(t0, t)
    fig = Figure(figsize=(11, 6.5), constrained_layout=True)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    tt, yy = _thin(t, np.asarray(errors["yaw"], dtype=float))
    ax1.plot(tt - t0, yy, color="tab:blue", lw=1.0, label="heading error (EKF - ref)")
    _shade_outages(ax1, windows, t0)
    ax1.set_ylabel("heading error, deg")
    ax1.grid(True, alpha=0.3)
    ax1.legend(loc="best", fontsize=8)
    if imu_t is not None and imu_accel is not None:
        ti = np.asarray(imu_t, dtype=float)
        fn = np.linalg.norm(np.asarray(imu_accel, dtype=float), axis=1) / G_STANDARD
        tb, fb = _block_mean(ti, fn)
        ax2.plot(tb - t0, fb, color="tab:green", lw=0.8, label="||f^b|| / g (block means)")
        ax2.axhline(1.0, color="k", ls="--", lw=0.8, label="1 g (no acceleration)")
        _shade_outages(ax2, windows, t0, label=False)
        ax2.legend(loc="best", fontsize=8)
    else:
        ax2.text(0.5, 0.5, "IMU specific force not available", ha="center", va="center",
                 transform=ax2.transAxes)
    ax2.set_ylabel("normalized specific force ||f^b||, g")
    ax2.set_xlabel("time since start, s")
    ax2.grid(True, alpha=0.3)
    fig.suptitle("Fig. 5 equivalent: heading error and normalized specific force")
    return _save(fig, path)


# --------------------------------------------------------------------------------------
# Fig. 6 and 8: E_XYZ
# --------------------------------------------------------------------------------------

def plot_exyz_gnss_on(path: str | os.PathLike, errors: Mapping[str, Any],
                      t0: float | None = None, gnss_floor_m: float | None = None) -> Path:
    """Fig. 6: E_XYZ (m) with GNSS on (samples with ``gnss_on == 0`` are left blank).

    Parameters
    ----------
    errors : mapping
        From ``solution_errors`` (``t``, ``e_xyz``, ``gnss_on``) of a run with GNSS
        always on, or of any run (only its GNSS-on part is drawn).
    gnss_floor_m : float, optional
        The GNSS's own 3-D RMS error vs the reference, drawn as a line.
    """
    t = np.asarray(errors["t"], dtype=float)
    t0 = _t0(t0, t)
    e = np.asarray(errors["e_xyz"], dtype=float).copy()
    on = np.asarray(errors.get("gnss_on", np.ones(t.size))) == 1
    e[~on] = np.nan
    fig = Figure(figsize=(11, 4.5), constrained_layout=True)
    ax = fig.subplots()
    tt, yy = _thin(t, e)
    ax.plot(tt - t0, yy, color="tab:blue", lw=1.0, label="E_XYZ, EKF vs ref (GNSS on)")
    if np.any(on):
        rms = float(np.sqrt(np.nanmean(e[on] ** 2)))
        ax.axhline(rms, color="tab:blue", ls=":", lw=1.0, label=f"RMS {rms:.2f} m")
    if gnss_floor_m is not None and np.isfinite(gnss_floor_m):
        ax.axhline(gnss_floor_m, color="tab:orange", ls="--", lw=1.0,
                   label=f"GNSS alone vs ref, RMS {gnss_floor_m:.2f} m")
    ax.set_xlabel("time since start, s")
    ax.set_ylabel("E_XYZ (3-D ECEF distance), m")
    _ylim_from_zero(ax, np.append(e, gnss_floor_m if gnss_floor_m is not None else np.nan))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Fig. 6 equivalent: 3-D position error E_XYZ with GNSS on")
    return _save(fig, path)


def plot_exyz_outages(path: str | os.PathLike, errors: Mapping[str, Any],
                      windows: Sequence[tuple[float, float]], t0: float | None = None) -> Path:
    """Fig. 8: E_XYZ (m) over the run with the GNSS outages shaded.

    Parameters
    ----------
    windows : sequence of (start, end)
        Outage windows, absolute s.
    """
    t = np.asarray(errors["t"], dtype=float)
    t0 = _t0(t0, t)
    fig = Figure(figsize=(11, 4.5), constrained_layout=True)
    ax = fig.subplots()
    tt, yy = _thin(t, np.asarray(errors["e_xyz"], dtype=float))
    ax.plot(tt - t0, yy, color="tab:blue", lw=1.0, label="E_XYZ, EKF vs ref")
    _shade_outages(ax, windows, t0)
    for i, (s, _) in enumerate(windows):
        ax.annotate(str(i + 1), (s - t0, 1.0), xycoords=("data", "axes fraction"),
                    ha="left", va="top", fontsize=8, color=_OUTAGE_COLOR)
    ax.set_xlabel("time since start, s")
    ax.set_ylabel("E_XYZ (3-D ECEF distance), m")
    _ylim_from_zero(ax, errors["e_xyz"])
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"Fig. 8 equivalent: E_XYZ with {len(windows)} simulated GNSS outages")
    return _save(fig, path)


# --------------------------------------------------------------------------------------
# Fig. 7: trajectory
# --------------------------------------------------------------------------------------

def plot_trajectory(path: str | os.PathLike, sol: Mapping[str, Any], ref: Any,
                    windows: Sequence[tuple[float, float]] | None = None) -> Path:
    """Fig. 7: reference and estimated trajectories, local east/north metres.

    The origin is the reference's first point. The estimate's outage segments are drawn
    in red.

    Parameters
    ----------
    sol : mapping
        A solution (``t, lat, lon, h``).
    ref : Reference or mapping
        ``lat, lon, h`` (rad, rad, m).
    windows : sequence of (start, end), optional
        Outage windows, absolute s.
    """
    def get(obj: Any, name: str) -> np.ndarray:
        return np.asarray(obj[name] if isinstance(obj, Mapping) else getattr(obj, name),
                          dtype=float)

    ref_llh = np.column_stack([get(ref, c) for c in ("lat", "lon", "h")])
    llh0 = ref_llh[0]
    ref_enu = earth.llh_to_enu(ref_llh, llh0)
    t = np.asarray(sol["t"], dtype=float)
    est_enu = earth.llh_to_enu(np.column_stack([np.asarray(sol[c], dtype=float)
                                                for c in ("lat", "lon", "h")]), llh0)
    fig = Figure(figsize=(8.5, 8), constrained_layout=True)
    ax = fig.subplots()
    r = _thin(ref_enu)[0]
    ax.plot(r[:, 0], r[:, 1], color="k", lw=1.2, label="reference")
    tt, e = _thin(t, est_enu)
    ax.plot(e[:, 0], e[:, 1], color="tab:blue", lw=0.9, ls="--", label="EKF estimate")
    for i, (s, end) in enumerate(windows or ()):
        m = (t >= s) & (t <= end)
        if np.any(m):
            seg = est_enu[m][::_stride(int(m.sum()))]
            ax.plot(seg[:, 0], seg[:, 1], color=_OUTAGE_COLOR, lw=2.2,
                    label="estimate during GNSS outages" if i == 0 else None)
            ax.annotate(str(i + 1), (seg[0, 0], seg[0, 1]), fontsize=8, color=_OUTAGE_COLOR)
    ax.plot(ref_enu[0, 0], ref_enu[0, 1], "o", color="k", ms=5, label="start")
    ax.set_xlabel("east, m")
    ax.set_ylabel("north, m")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Fig. 7 equivalent: trajectory with the simulated GNSS outages")
    return _save(fig, path)


# --------------------------------------------------------------------------------------
# NEES and the outage table
# --------------------------------------------------------------------------------------

def plot_nees(path: str | os.PathLike, series: Mapping[str, Mapping[str, Any]],
              alpha: float = 0.05, t0: float | None = None,
              windows: Sequence[tuple[float, float]] | None = None) -> Path:
    """NEES over time with the per-sample chi-square band.

    Parameters
    ----------
    series : mapping name -> {'t': (m,), 'values': (m,), 'dof': int}
        One or more NEES series (drawn thinned, with a 31-sample moving mean).
    alpha : float
        Two-sided level of the band.
    """
    from scipy.stats import chi2

    fig = Figure(figsize=(11, 4.8), constrained_layout=True)
    ax = fig.subplots()
    colors = ("tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown")
    dofs_drawn = set()
    t_first = None
    for k, (name, s) in enumerate(series.items()):
        t = np.asarray(s["t"], dtype=float)
        if t_first is None:
            t_first = _t0(t0, t)
        v = np.asarray(s["values"], dtype=float)
        dof = int(s["dof"])
        c = colors[k % len(colors)]
        tt, vv = _thin(t, v)
        ax.plot(tt - t_first, vv, color=c, lw=0.5, alpha=0.35)
        w = 31
        if v.size >= w:
            vf = np.where(np.isfinite(v), v, 0.0)
            cnt = np.convolve(np.isfinite(v).astype(float), np.ones(w), "same")
            with np.errstate(invalid="ignore", divide="ignore"):
                mm = np.convolve(vf, np.ones(w), "same") / cnt
            tt, mm = _thin(t, mm)
            ax.plot(tt - t_first, mm, color=c, lw=1.3, label=f"{name} (dof {dof}), moving mean")
        else:
            ax.plot([], [], color=c, label=f"{name} (dof {dof})")
        if dof not in dofs_drawn:
            lo, hi = chi2.ppf(alpha / 2, dof), chi2.ppf(1 - alpha / 2, dof)
            ax.axhspan(lo, hi, color=c, alpha=0.08, lw=0,
                       label=f"{100 * (1 - alpha):.0f}% chi-square band, dof {dof}")
            ax.axhline(dof, color=c, ls=":", lw=0.8)
            dofs_drawn.add(dof)
    _shade_outages(ax, windows, t_first or 0.0)
    ax.set_yscale("log")
    ax.set_xlabel("time since start, s")
    ax.set_ylabel("NEES (dimensionless)")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Consistency: normalized estimation error squared (not in the paper)")
    return _save(fig, path)


def plot_outage_table(path: str | os.PathLike, a: Mapping[str, Sequence[float]],
                      t_offs: Sequence[float] = PAPER_T_OFFS,
                      paper: Mapping[str, Sequence[float]] = PAPER_TABLE,
                      gnss_floor_m: float | None = None) -> Path:
    """The outage table as curves: a(x) vs T_OFF, ours beside the paper's.

    Four panels: E_XYZ, h, v_N and v_E, yaw.

    Parameters
    ----------
    a : mapping param -> (k,)
        Our a(x) (:func:`ins_gnss_fusion.analysis.metrics.outage_table`).
    t_offs : sequence, (k,)
        Our T_OFF values, s.
    paper : mapping param -> (6,)
        The paper's table at :data:`PAPER_T_OFFS`.
    gnss_floor_m : float, optional
        The GNSS's own E_XYZ RMS vs the reference, drawn on the E_XYZ panel.
    """
    t_offs = np.asarray(t_offs, dtype=float)
    pt = np.asarray(PAPER_T_OFFS)
    fig = Figure(figsize=(11, 8), constrained_layout=True)
    axes = fig.subplots(2, 2).ravel()
    panels = ((("E_XYZ",), "a(E_XYZ)"), (("h",), "a(h)"), (("v_N", "v_E"), "a(v_N), a(v_E)"),
              (("yaw",), "a(yaw)"))
    colors = ("tab:blue", "tab:green")
    for ax, (params, title) in zip(axes, panels):
        for c, p in zip(colors, params):
            if p in a:
                ax.plot(t_offs, np.asarray(a[p], dtype=float), "o-", color=c, label=f"{p} ours")
            if p in paper:
                ax.plot(pt, np.asarray(paper[p], dtype=float), "s--", color=c, mfc="none",
                        label=f"{p} paper")
        if params == ("E_XYZ",) and gnss_floor_m is not None and np.isfinite(gnss_floor_m):
            ax.axhline(gnss_floor_m, color="tab:orange", ls=":", lw=1.0,
                       label="GNSS alone vs ref (RMS)")
        ax.set_xlabel("T_OFF, s")
        ax.set_ylabel(f"{title}, {PARAM_UNITS[params[0]]}")
        ax.set_ylim(bottom=0)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        ax.set_title(title)
    fig.suptitle("Outage table: a(x) = mean over outages of RMSE_i(x) vs T_OFF, "
                 "ours and the paper's")
    return _save(fig, path)
