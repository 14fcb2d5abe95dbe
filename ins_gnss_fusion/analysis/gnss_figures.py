"""The figures of a solution against a bag's own GNSS, as PNG.

The metrics are those of :mod:`.gnss_metrics`; the figures show the trajectory, the
residuals, the outage drift, the sigmas, the biases and the NIS.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from matplotlib.figure import Figure

from ..core import earth
from . import metrics as M
from . import plots
from .gnss_metrics import (ATT_STD_COLUMNS, POS_STD_COLUMNS, VEL_STD_COLUMNS, nis_entry,
                           position_residuals, velocity_residuals)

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

#: Figure key -> its caption in report.md.
CAPTIONS = {
    "gnss_trajectory": "Trajectory: the solution and the GNSS fixes (withheld fixes marked)",
    "gnss_residuals": "Position residuals (solution minus fix) with +-3 stated sigma",
    "gnss_velocity_residuals": "Velocity residuals (solution minus GNSS) with +-3 stated "
                               "sigma",
    "gnss_outage_drift": "Drift during the outages against the withheld fixes",
    "gnss_sigmas": "The solution's one-sigma values",
    "gnss_biases": "Estimated gyro and accelerometer biases",
    "gnss_nis": "Normalized innovation squared of the GNSS updates",
}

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
    """Horizontal and 3-D drift against the withheld fixes.

    Drawn against the time since the outage start.
    """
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
              ((POS_STD_COLUMNS, "position sigma, m", 1.0), (VEL_STD_COLUMNS, "velocity sigma, m/s", 1.0),
               (ATT_STD_COLUMNS, "attitude sigma, deg", 180.0 / np.pi))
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
        t, v, dof = nis_entry(entry)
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
        The inputs of :func:`ins_gnss_fusion.analysis.gnss_metrics.evaluate_against_gnss`.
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
