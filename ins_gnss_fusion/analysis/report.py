"""Evaluate a solution against the reference, draw its figures, write the report.

Three calls, in this order, make ``report.md``, ``metrics.json`` and the PNG figures::

    metrics = evaluate_solution(sol, ref, gnss, schedule, t_first_imu, extras)
    figures = make_figures(out_dir, sol, ref, metrics, extras)
    write_report(out_dir, metrics, figures, meta)

``sol`` is a solution dict (:mod:`ins_gnss_fusion.analysis.solution_io`), ``ref`` and
``gnss`` the dataset's :class:`~ins_gnss_fusion.data.turin.Reference` and
:class:`~ins_gnss_fusion.data.turin.GnssData` (or mappings with the same fields), ``meta``
the run's metadata (keys in :mod:`~ins_gnss_fusion.analysis.solution_io`).

``extras`` is an optional dict of what only the runner knows; every key is optional:

``imu_t``, ``imu_accel``
    IMU times (m,) s and specific force (m, 3) m/s^2, for ||f^b|| in Fig. 5.
``true_bias``
    ``{'gyro', 'accel'}`` in rad/s and m/s^2: (3,) constants (e.g. the reference constant
    drifts ``gb_sta``, ``ab_sta``) or (m, 3) series with ``'t'`` (m,) (the synthesized
    IMU's true bias); optional ``'label'`` for the figure legend.
``nees``
    a NEES series ``{'t', 'values', 'dof'}`` computed by the runner (e.g. against the
    synthetic truth), or a dict name -> such series.
``sol_gnss_on``
    a second solution run with GNSS always on, drawn in Fig. 6 instead of the GNSS-on part
    of ``sol``.
``run_time_s``, ``data_duration_s``
    processing time and data span, s (else taken from ``meta`` by :func:`write_report`).

The metrics dict (also ``metrics.json``) is JSON-ready (lists, floats, None for NaN); its
keys are listed in :func:`evaluate_solution`.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ins_gnss_fusion.analysis import metrics as M
from ins_gnss_fusion.analysis import plots
from ins_gnss_fusion.analysis.solution_io import to_jsonable

__all__ = ["SCHEMA", "FIGURE_FILES", "evaluate_solution", "make_figures", "write_report"]

#: Identifies the layout of metrics.json.
SCHEMA = "ins_gnss_fusion.metrics/1"

#: Figure key -> file name written by :func:`make_figures`.
FIGURE_FILES = {
    "fig4_biases": "fig4_biases.png",
    "fig5_heading_specific_force": "fig5_heading_specific_force.png",
    "fig6_exyz_gnss_on": "fig6_exyz_gnss_on.png",
    "fig7_trajectory": "fig7_trajectory.png",
    "fig8_exyz_outages": "fig8_exyz_outages.png",
    "nees": "nees.png",
    "outage_table": "outage_table.png",
}

_FIGURE_CAPTIONS = {
    "fig4_biases": "Fig. 4 equivalent: estimated gyro and accelerometer constant drifts",
    "fig5_heading_specific_force": "Fig. 5 equivalent: heading error and normalized "
                                   "specific force",
    "fig6_exyz_gnss_on": "Fig. 6 equivalent: E_XYZ with GNSS on",
    "fig7_trajectory": "Fig. 7 equivalent: trajectory with the GNSS outages",
    "fig8_exyz_outages": "Fig. 8 equivalent: E_XYZ with the GNSS outages shaded",
    "nees": "NEES over time with the chi-square band",
    "outage_table": "Outage table: a(x) vs T_OFF, ours and the paper's",
}


def _nees_series(extras: Mapping[str, Any] | None) -> dict[str, dict[str, Any]]:
    if not extras or extras.get("nees") is None:
        return {}
    n = extras["nees"]
    if "values" in n:
        return {str(n.get("label", "runner")): n}
    return {str(k): v for k, v in n.items()}


def evaluate_solution(sol: Mapping[str, Any], ref: Any, gnss: Any = None, schedule: Any = None,
                      t_first_imu: float | None = None,
                      extras: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """All the metrics of a solution, JSON-ready.

    Parameters
    ----------
    sol : mapping
        The solution (``solution.csv`` columns).
    ref : Reference or mapping
        The reference trajectory.
    gnss : GnssData or mapping, optional
        The GNSS fixes, for the GNSS's own error vs the reference.
    schedule : OutageSchedule, optional
        The outages applied; None or an empty schedule gives no outage table.
    t_first_imu : float, optional
        Time of the first IMU sample, s; needed by ``first_imu`` schedules. When None it is
        taken from ``extras['imu_t'][0]``, else the solution's first epoch (recorded in
        ``span.t_first_imu_source``).
    extras : mapping, optional
        See the module docstring (``true_bias``, ``nees``, ``imu_t``, ``run_time_s``, ...).

    Returns
    -------
    dict
        ``schema``; ``span`` {``t_start``, ``t_end``, ``duration_s``, ``n_solution_rows``,
        ``n_ref_samples``, ``t_first_imu``, ``t_first_imu_source``};
        ``accuracy`` {``gnss_on``, ``whole_run``: :func:`metrics.accuracy_stats` dicts};
        ``gnss_vs_ref`` (:func:`metrics.gnss_errors` or None);
        ``outages`` (None, or {``time_reference``, ``starts``, ``durations``, ``starts_abs``,
        ``ends_abs``, ``t_offs``, ``params``, ``units``, ``a`` {param: [k]}, ``rmse``
        {param: [n][k]}, ``n_samples`` [n][k], ``n_outages_used`` [k], ``paper``
        {param: [6]}, ``paper_t_offs``, ``ratio_to_paper`` {param: [k]} (ours / paper where
        the T_OFF matches), ``max_e_xyz_m`` [n] (largest E_XYZ inside each outage)});
        ``final_bias`` (:func:`metrics.final_bias_errors`);
        ``nees`` {``position``, ``velocity``, ``attitude`` (vs ref from the solution's
        sigmas) and any runner series: :func:`metrics.nees_summary` dicts};
        ``run`` {``run_time_s``, ``data_duration_s``, ``real_time_factor``} (None values when
        not known yet).
    """
    extras = dict(extras or {})
    t = np.asarray(sol["t"], dtype=float)
    errors = M.solution_errors(sol, ref)

    source = "argument"
    if t_first_imu is None:
        if extras.get("imu_t") is not None and len(extras["imu_t"]):
            t_first_imu, source = float(np.asarray(extras["imu_t"])[0]), "extras.imu_t"
        else:
            t_first_imu, source = float(t[0]), "solution start (assumed)"

    out: dict[str, Any] = {
        "schema": SCHEMA,
        "span": {"t_start": float(t[0]), "t_end": float(t[-1]),
                 "duration_s": float(t[-1] - t[0]), "n_solution_rows": int(t.size),
                 "n_ref_samples": int(errors["t"].size), "t_first_imu": float(t_first_imu),
                 "t_first_imu_source": source},
        "accuracy": M.gnss_on_stats(errors),
        "gnss_vs_ref": M.gnss_errors(gnss, ref) if gnss is not None else None,
        "outages": None,
    }

    if schedule is not None and len(schedule):
        starts_abs, ends_abs = schedule.absolute(t_first_imu)
        table = M.outage_table(errors, starts_abs)
        max_e = []
        for s, e in zip(starts_abs, ends_abs):
            m = (errors["t"] >= s - 1e-6) & (errors["t"] <= e + 1e-6)
            max_e.append(float(errors["e_xyz"][m].max()) if np.any(m) else float("nan"))
        ratio = {}
        for p in M.PARAMS:
            row = []
            for j, off in enumerate(table["t_offs"]):
                if off in M.PAPER_T_OFFS:
                    row.append(table["a"][p][j] / M.PAPER_TABLE[p][M.PAPER_T_OFFS.index(off)])
                else:
                    row.append(float("nan"))
            ratio[p] = row
        out["outages"] = {
            "time_reference": schedule.time_reference,
            "starts": schedule.starts, "durations": schedule.durations,
            "starts_abs": starts_abs, "ends_abs": ends_abs,
            "t_offs": table["t_offs"], "params": list(table["params"]),
            "units": table["units"], "a": table["a"], "rmse": table["rmse"],
            "n_samples": table["n_samples"], "n_outages_used": table["n_outages_used"],
            "paper": {p: list(v) for p, v in M.PAPER_TABLE.items()},
            "paper_t_offs": list(M.PAPER_T_OFFS),
            "ratio_to_paper": ratio, "max_e_xyz_m": max_e,
        }

    out["final_bias"] = M.final_bias_errors(sol, extras.get("true_bias"))

    nees_out = {name: M.nees_summary(v, 3) for name, v in M.solution_nees(errors).items()}
    for name, s in _nees_series(extras).items():
        nees_out[name] = M.nees_summary(s["values"], int(s["dof"]))
    out["nees"] = nees_out

    run_time = extras.get("run_time_s")
    duration = extras.get("data_duration_s")
    out["run"] = _run_block(run_time, duration)
    return to_jsonable(out)


def _run_block(run_time: Any, duration: Any) -> dict[str, Any]:
    run_time = None if run_time is None else float(run_time)
    duration = None if duration is None else float(duration)
    rtf = (duration / run_time) if (run_time and duration is not None and run_time > 0) else None
    return {"run_time_s": run_time, "data_duration_s": duration, "real_time_factor": rtf}


def make_figures(out_dir: str | os.PathLike, sol: Mapping[str, Any], ref: Any,
                 metrics: Mapping[str, Any],
                 extras: Mapping[str, Any] | None = None) -> dict[str, Path]:
    """Draw every figure into ``out_dir`` (created if needed).

    Parameters
    ----------
    out_dir : path-like
    sol : mapping
        The solution.
    ref : Reference or mapping
    metrics : mapping
        From :func:`evaluate_solution` (outage windows, time origin, GNSS floor).
    extras : mapping, optional
        ``imu_t``/``imu_accel`` (Fig. 5), ``true_bias`` (Fig. 4), ``nees`` (NEES plot),
        ``sol_gnss_on`` (Fig. 6); see the module docstring.

    Returns
    -------
    dict figure key -> Path
        Keys of :data:`FIGURE_FILES`; ``outage_table`` only when there were outages.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    extras = dict(extras or {})
    errors = M.solution_errors(sol, ref)
    t0 = (metrics.get("span") or {}).get("t_first_imu")
    outages = metrics.get("outages")
    windows = plots._windows(outages["starts_abs"], outages["ends_abs"]) if outages else []
    gvr = metrics.get("gnss_vs_ref") or {}
    floor = gvr.get("e_xyz_rms_m")
    floor = float(floor) if floor is not None else None
    f = {k: out_dir / v for k, v in FIGURE_FILES.items()}
    figs: dict[str, Path] = {}

    figs["fig4_biases"] = plots.plot_biases(f["fig4_biases"], sol, extras.get("true_bias"),
                                            t0=t0)
    figs["fig5_heading_specific_force"] = plots.plot_heading_specific_force(
        f["fig5_heading_specific_force"], errors, extras.get("imu_t"), extras.get("imu_accel"),
        t0=t0, windows=windows)
    sol_on = extras.get("sol_gnss_on")
    errors_on = M.solution_errors(sol_on, ref) if sol_on is not None else errors
    figs["fig6_exyz_gnss_on"] = plots.plot_exyz_gnss_on(f["fig6_exyz_gnss_on"], errors_on,
                                                        t0=t0, gnss_floor_m=floor)
    figs["fig7_trajectory"] = plots.plot_trajectory(f["fig7_trajectory"], sol, ref, windows)
    figs["fig8_exyz_outages"] = plots.plot_exyz_outages(f["fig8_exyz_outages"], errors,
                                                        windows, t0=t0)
    series = {f"{k} vs ref": {"t": errors["t"], "values": v, "dof": 3}
              for k, v in M.solution_nees(errors).items()}
    series.update(_nees_series(extras))
    if series:
        figs["nees"] = plots.plot_nees(f["nees"], series, t0=t0, windows=windows)
    if outages:
        figs["outage_table"] = plots.plot_outage_table(
            f["outage_table"], outages["a"], outages["t_offs"], gnss_floor_m=floor)
    return figs


# --------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------

def cell(x: Any, unit: str) -> str:
    """A figure as the reports print it: by its unit.

    ``n/a`` when missing or not finite.
    """
    if x is None or not math.isfinite(float(x)):
        return "n/a"
    x = float(x)
    if unit == "rad":
        return f"{x:.2e}"
    if unit == "m":
        return f"{x:.2f}"
    if unit in ("m/s", "deg"):
        return f"{x:.3f}"
    return f"{x:.3g}"


def _imu_statement(meta: Mapping[str, Any]) -> list[str]:
    imu = meta.get("imu") or {}
    if not imu:
        return ["**IMU: not recorded in the metadata** (the run did not say which IMU it "
                "used)."]
    if imu.get("synthesized"):
        freq = imu.get("freq", 200)
        freq = f"{float(freq):g}" if freq is not None else "200"
        errors = imu.get("errors", "ekinox")
        seed = imu.get("seed")
        seed_txt = f", seed {seed}" if seed is not None else ", seed not recorded"
        model = ("with the Ekinox error model" if errors != "none"
                 else "error-free (no sensor errors)")
        lines = [f"**IMU: synthesized {freq} Hz IMU from ref.mat {model}{seed_txt}.** "
                 f"The real Ekinox file was not used."]
        lines.append("")
        lines.append("> A synthesized IMU is easier than the real one: its errors follow "
                     "exactly the model the filter assumes (constant, random-walk and "
                     "Gauss-Markov biases, white noise, with the stated parameters), and "
                     "the trajectory it encodes is `ref` itself, with no unmodelled "
                     "vibration, scale-factor, misalignment or timing errors. The outage "
                     "figures below are therefore expected to be better than the paper's, "
                     "which come from the real Ekinox data.")
        return lines
    path = imu.get("path", "?")
    sha = imu.get("sha256")
    original = imu.get("original")
    if original:
        verdict = "its SHA-256 matches NaveGo's original `ekinox_imu.mat`"
    elif original is False:
        verdict = "its SHA-256 does **not** match NaveGo's original `ekinox_imu.mat`"
    else:
        verdict = "not checked against NaveGo's original"
    return [f"**IMU: the real IMU file `{path}`** (SHA-256 `{sha or 'not recorded'}`; "
            f"{verdict})."]


def _outage_section(o: Mapping[str, Any], gvr: Mapping[str, Any] | None) -> list[str]:
    t_offs = [float(x) for x in o["t_offs"]]
    paper_offs = [float(x) for x in o.get("paper_t_offs", M.PAPER_T_OFFS)]
    n = len(o["starts"])
    lines = ["## Outage table: ours beside the paper's", "",
             f"a(x) = (1/n) sum_i RMSE_i(x), the RMS error of x from the start of outage i "
             f"to T_OFF seconds into it, averaged over the n = {n} outages (the paper: "
             f"n = 7). Each cell: ours, then the paper's value. The last column is the "
             f"GNSS receiver's own RMS error against `ref` over the whole run: the position "
             f"rows cannot be expected to start below it.", ""]
    head = ["parameter"]
    for off in t_offs:
        head += [f"{off:g} s ours", f"{off:g} s paper"]
    head.append("GNSS vs ref")
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    gnss_cell = {}
    if gvr:
        gnss_cell = {"phi": cell(gvr.get("lat_rms_rad"), "rad"),
                     "lambda": cell(gvr.get("lon_rms_rad"), "rad"),
                     "h": cell(gvr.get("h_rms_m"), "m"),
                     "E_XYZ": cell(gvr.get("e_xyz_rms_m"), "m"),
                     "v_N": cell(gvr.get("vn_rms_m_s"), "m/s"),
                     "v_E": cell(gvr.get("ve_rms_m_s"), "m/s"),
                     "v_D": cell(gvr.get("vd_rms_m_s"), "m/s")}
    for p in o["params"]:
        unit = o["units"][p]
        row = [f"{p}, {unit}"]
        for j, off in enumerate(t_offs):
            row.append(cell(o["a"][p][j], unit))
            if off in paper_offs:
                row.append(M.PAPER_TABLE_TEXT[p][paper_offs.index(off)])
            else:
                row.append("-")
        row.append(gnss_cell.get(p, "-"))
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    if gvr:
        lines.append(f"GNSS alone vs `ref` (lever arm "
                     f"{'removed' if gvr.get('lever_arm_corrected') else 'not removed'}): "
                     f"horizontal RMS {cell(gvr.get('horizontal_rms_m'), 'm')} m, vertical "
                     f"RMS {cell(gvr.get('vertical_rms_m'), 'm')} m, mean height offset "
                     f"{cell(gvr.get('h_mean_m'), 'm')} m (GNSS minus ref), over "
                     f"{gvr.get('n_samples')} reference epochs.")
        lines.append("")
    # per outage
    lines += ["### Per outage: RMSE_i(E_XYZ), m", ""]
    head = ["outage", "start, s after first IMU", "start (abs), s"]
    head += [f"{off:g} s" for off in t_offs] + ["max E_XYZ in outage, m"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    starts_abs = o["starts_abs"]
    for i in range(n):
        rel = float(o["starts"][i])
        row = [str(i + 1), f"{rel:g}" if o["time_reference"] == "first_imu" else "-",
               f"{float(starts_abs[i]):.3f}"]
        row += [cell(o["rmse"]["E_XYZ"][i][j], "m") for j in range(len(t_offs))]
        row.append(cell(o["max_e_xyz_m"][i], "m"))
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    counts = o.get("n_samples")
    if counts:
        lines.append(f"Samples per window: {counts[0][0]} at {t_offs[0]:g} s to "
                     f"{counts[0][-1]} at {t_offs[-1]:g} s (1 Hz reference epochs, start "
                     f"and end inclusive).")
        lines.append("")
    return lines


def _accuracy_section(acc: Mapping[str, Any], gvr: Mapping[str, Any] | None) -> list[str]:
    on, whole = acc.get("gnss_on") or {}, acc.get("whole_run") or {}
    gvr = gvr or {}
    rows = (("horizontal position RMS, m", "horizontal_rms_m", "m"),
            ("vertical position RMS, m", "vertical_rms_m", "m"),
            ("E_XYZ RMS, m", "e_xyz_rms_m", "m"),
            ("E_XYZ max, m", "e_xyz_max_m", "m"),
            ("v_N RMS, m/s", "vn_rms_m_s", "m/s"),
            ("v_E RMS, m/s", "ve_rms_m_s", "m/s"),
            ("v_D RMS, m/s", "vd_rms_m_s", "m/s"),
            ("roll RMS, deg", "roll_rms_deg", "deg"),
            ("pitch RMS, deg", "pitch_rms_deg", "deg"),
            ("yaw RMS, deg", "yaw_rms_deg", "deg"))
    lines = ["## Accuracy against `ref`", "",
             "Errors at the 1 Hz reference epochs. \"GNSS on\": epochs where the solution "
             "was applying GNSS (gnss_on = 1); \"whole run\": every epoch, outages included.",
             "", "| quantity | GNSS on | whole run | GNSS alone vs ref |", "|---|---|---|---|"]
    for label, key, unit in rows:
        g = cell(gvr.get(key), unit) if key in gvr else "-"
        lines.append(f"| {label} | {cell(on.get(key), unit)} | {cell(whole.get(key), unit)} "
                     f"| {g} |")
    lines.append(f"| samples | {on.get('n_samples', 'n/a')} | {whole.get('n_samples', 'n/a')} "
                 f"| {gvr.get('n_samples', '-')} |")
    lines += ["", "For context (NOTICE.md): NaveGo's loosely coupled filter on the real 200 Hz "
              "data reaches about 2.33 m horizontal and 2.47 m vertical RMS against `ref` "
              "with GNSS always on.", ""]
    return lines


def _bias_section(b: Mapping[str, Any]) -> list[str]:
    lines = ["## Final bias estimates", "",
             f"At t = {b.get('t', float('nan')):.3f} s (the last epoch). Gyro in deg/h, "
             f"accelerometer in mg (1 mg = {M.G_STANDARD / 1000:.6g} m/s^2); error = "
             f"estimated minus true.", ""]
    has_truth = "gyro_true_deg_h" in b
    if has_truth:
        lines += ["| axis | gyro est | gyro true | gyro error | accel est | accel true "
                  "| accel error |", "|---|---|---|---|---|---|---|"]
    else:
        lines += ["| axis | gyro est, deg/h | accel est, mg |", "|---|---|---|"]
    for i, axis in enumerate("xyz"):
        if has_truth:
            lines.append(f"| {axis} | {b['gyro_est_deg_h'][i]:.3f} | {b['gyro_true_deg_h'][i]:.3f}"
                         f" | {b['gyro_err_deg_h'][i]:.3f} | {b['accel_est_mg'][i]:.3f} | "
                         f"{b['accel_true_mg'][i]:.3f} | {b['accel_err_mg'][i]:.3f} |")
        else:
            lines.append(f"| {axis} | {b['gyro_est_deg_h'][i]:.3f} | "
                         f"{b['accel_est_mg'][i]:.3f} |")
    if not has_truth:
        lines += ["", "No bias truth was given, so no bias error is reported."]
    lines.append("")
    return lines


def _nees_section(nees: Mapping[str, Any]) -> list[str]:
    if not nees:
        return []
    lines = ["## Consistency (NEES)", "",
             "NEES = e^T P^-1 e per epoch. \"vs ref\" rows use the solution's own diagonal "
             "sigmas and the error against `ref`, which is not the truth and sits about 2 m "
             "from the real GNSS, so they test the reported sigmas against the error a user "
             "sees rather than strict filter consistency. The band of the mean assumes "
             "independent samples, which successive epochs are not.", "",
             "| series | dof | samples | mean NEES | 95% band of the mean | mean in band "
             "| fraction in per-sample 95% band |", "|---|---|---|---|---|---|---|"]
    for name, s in nees.items():
        label = f"{name} vs ref" if name in ("position", "velocity", "attitude") else name
        mean = s.get("mean")
        lines.append(f"| {label} | {s.get('dof')} | {s.get('n')} | "
                     f"{'n/a' if mean is None else f'{mean:.3g}'} | "
                     f"[{_fmt3(s.get('band_low'))}, {_fmt3(s.get('band_high'))}] | "
                     f"{'yes' if s.get('mean_in_band') else 'no'} | "
                     f"{_fmt3(s.get('fraction_in_sample_band'))} (expected "
                     f"{_fmt3(s.get('expected_fraction'))}) |")
    lines.append("")
    return lines


def _fmt3(x: Any) -> str:
    return "n/a" if x is None else f"{float(x):.3g}"


def write_report(out_dir: str | os.PathLike, metrics: Mapping[str, Any],
                 figures: Mapping[str, str | os.PathLike], meta: Mapping[str, Any]) -> Path:
    """Write ``out_dir/report.md`` and ``out_dir/metrics.json``.

    Parameters
    ----------
    out_dir : path-like
        Created if needed; existing ``report.md`` and ``metrics.json`` are replaced (the
        caller decides about ``--force``).
    metrics : mapping
        From :func:`evaluate_solution`.
    figures : mapping key -> path
        From :func:`make_figures`; embedded with links relative to ``out_dir``.
    meta : mapping
        The run's metadata (``imu``, ``outages``, ``filter``, ``run_time_s``,
        ``data_duration_s``, ...; see :mod:`ins_gnss_fusion.analysis.solution_io`).
        Its run time fills ``metrics['run']`` where that is empty.

    Returns
    -------
    Path
        The report's path.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = dict(meta or {})
    doc = json.loads(json.dumps(to_jsonable(metrics)))
    run = dict(doc.get("run") or {})
    if run.get("run_time_s") is None or run.get("data_duration_s") is None:
        run = _run_block(run.get("run_time_s") if run.get("run_time_s") is not None
                         else meta.get("run_time_s"),
                         run.get("data_duration_s") if run.get("data_duration_s") is not None
                         else meta.get("data_duration_s", (doc.get("span") or {}).get(
                             "duration_s")))
    doc["run"] = run
    doc["imu"] = to_jsonable(meta.get("imu"))
    doc["figures"] = {k: os.path.relpath(v, out_dir) for k, v in figures.items()}

    span = doc.get("span") or {}
    lines = ["# SINS/GNSS loosely coupled EKF on the Turin drive: our results beside "
             "Al Bitar & Gavrilov (2019)", ""]
    lines += _imu_statement(meta)
    lines += ["", "## What was run", ""]
    mode = meta.get("mode", "offline")
    filt = meta.get("filter", "ekf")
    lines.append(f"- mode: {mode}; filter: {str(filt).upper()}"
                 f"{'; INS only (no GNSS update)' if meta.get('ins_only') else ''}")
    if meta.get("dataset"):
        lines.append(f"- dataset: `{meta['dataset']}`")
    o = doc.get("outages")
    if o:
        rel = ", ".join(f"{float(s):g}" for s in o["starts"])
        durs = sorted({float(d) for d in o["durations"]})
        origin = ("after the first IMU sample" if o["time_reference"] == "first_imu"
                  else "absolute time")
        lines.append(f"- GNSS outages: {len(o['starts'])} of "
                     f"{', '.join(f'{d:g}' for d in durs)} s, starting at {rel} s ({origin})")
    else:
        lines.append("- GNSS outages: none")
    lines.append(f"- solution: {span.get('n_solution_rows')} epochs from "
                 f"{_fmt_t(span.get('t_start'))} to {_fmt_t(span.get('t_end'))} s "
                 f"({cell(span.get('duration_s'), 'm')} s), compared with `ref` at "
                 f"{span.get('n_ref_samples')} epochs; first IMU sample at "
                 f"{_fmt_t(span.get('t_first_imu'))} s ({span.get('t_first_imu_source')})")
    if meta.get("command"):
        lines.append(f"- command: `{meta['command']}`")
    if meta.get("created"):
        lines.append(f"- created: {meta['created']}")
    lines.append("")

    if o:
        lines += _outage_section(o, doc.get("gnss_vs_ref"))
    lines += _accuracy_section(doc.get("accuracy") or {}, doc.get("gnss_vs_ref"))
    if doc.get("final_bias"):
        lines += _bias_section(doc["final_bias"])
    lines += _nees_section(doc.get("nees") or {})

    lines += ["## Run time", ""]
    rt, dd, rtf = run.get("run_time_s"), run.get("data_duration_s"), run.get("real_time_factor")
    lines.append(f"- processing time: {'n/a' if rt is None else f'{rt:.1f} s'}")
    lines.append(f"- data processed: {'n/a' if dd is None else f'{dd:.1f} s'}")
    lines.append(f"- real-time factor: {'n/a' if rtf is None else f'{rtf:.1f}x real time'}")
    graph_s = meta.get("graph_time_s")
    if graph_s and dd:
        lines.append(f"- of it in the ROS 2 graph (from starting the player to its exit): "
                     f"{graph_s:.1f} s, {dd / graph_s:.1f}x real time")
        cpu = meta.get("graph_cpu_s") or {}
        if cpu:
            from .resources import cpu_shares
            lines.append("- CPU while playing, share of one core: " + cpu_shares(cpu, graph_s))
    lines.append("")

    if figures:
        lines += ["## Figures", ""]
        for key, p in figures.items():
            caption = _FIGURE_CAPTIONS.get(key, key)
            lines += [f"### {caption}", "", f"![{caption}]({doc['figures'][key]})", ""]

    (out_dir / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    path = out_dir / "report.md"
    path.write_text("\n".join(lines).rstrip() + "\n", encoding="utf-8")
    return path


def _fmt_t(x: Any) -> str:
    return "n/a" if x is None else f"{float(x):.3f}"
