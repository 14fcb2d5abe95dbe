"""The report of a solution against a bag's own GNSS: report.md and metrics.json.

Both are made from the metrics of :mod:`.gnss_metrics` and the figures of
:mod:`.gnss_figures`.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

from .gnss_figures import CAPTIONS, FIGURE_FILES
from .gnss_metrics import ATT_STD_COLUMNS, MAX_INTERP_GAP_S, REFERENCE_TEXT, VEL_STD_COLUMNS
from .solution_io import to_jsonable

def _cell(x: Any, fmt: str = ".2f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return format(float(x), fmt)


def _residual_table(r: Mapping[str, Any], unit: str, label: str) -> list[str]:
    u = unit.replace("/", "_")
    fmt = ".2f" if unit == "m" else ".3f"
    lines = [f"| {label} | horizontal | vertical |", "|---|---|---|"]
    for name, key in (("RMS", "rms"), ("95th percentile", "p95"), ("max", "max")):
        lines.append(f"| {name}, {unit} | {_cell(r.get(f'horizontal_{key}_{u}'), fmt)} | "
                     f"{_cell(r.get(f'vertical_{key}_{u}'), fmt)} |")
    lines.append(f"| receiver's stated sigma (median), {unit} | "
                 f"{_cell(r.get(f'stated_horizontal_sigma_median_{u}'), fmt)} | "
                 f"{_cell(r.get(f'stated_vertical_sigma_median_{u}'), fmt)} |")
    lines.append(f"| RMS / stated sigma | {_cell(r.get('horizontal_rms_over_stated'))} | "
                 f"{_cell(r.get('vertical_rms_over_stated'))} |")
    lines += ["", "| axis | mean | RMS |", "|---|---|---|"]
    for axis in ("north", "east", "down"):
        lines.append(f"| {axis}, {unit} | {_cell(r.get(f'{axis}_mean_{u}'), fmt)} | "
                     f"{_cell(r.get(f'{axis}_rms_{u}'), fmt)} |")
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
               str(r["n_fixes"])] + [_cell(v) for v in r[f"{key}_at_m"]]
        row.append(_cell(r["max_horizontal_m" if key == "horizontal" else "max_3d_m"]))
        lines.append("| " + " | ".join(row) + " |")
    mean_key, max_key = (("mean_horizontal_m", "max_horizontal_m") if key == "horizontal"
                         else ("mean_3d_m", "max_3d_m"))
    for label, k in (("mean", mean_key), ("max", max_key)):
        lines.append("| " + " | ".join([f"**{label}**", "", "", ""] + [_cell(v) for v in d[k]]
                                       + [""]) + " |")
    lines.append("")
    return lines


def _drift_section(d: Mapping[str, Any] | None) -> list[str]:
    if not d:
        return []
    lines = ["## Drift in the outages against the withheld fixes", "",
             "Distance of the solution (antenna) from the fixes inside each outage window "
             "[start, end), which the filter did not use, at each time since the outage "
             "start (the fix at that time, else linear between the fixes around it; a time "
             "past the last withheld fix but within the window reads that fix, the outage's "
             f"end, when it lies within {MAX_INTERP_GAP_S:g} s of the window's end; n/a "
             "past the window, and past a last fix further from it: the data ends in the "
             "outage). The fixes carry the receiver's own error "
             "(stated horizontal sigma in the last column of the per-outage table below); "
             "nothing is subtracted.", "", "### Horizontal, m", ""]
    lines += _drift_table(d, "horizontal", "horizontal")
    lines += ["### 3-D, m", ""]
    lines += _drift_table(d, "d3", "3-D")
    lines += ["### Per outage: at the last withheld fix", "",
              "| outage | time since start, s | horizontal, m | solution's horizontal sigma, "
              "m | receiver's stated horizontal sigma, m | error / sigma (NEES, 2 dof) |",
              "|---|---|---|---|---|---|"]
    for r in d["outages"]:
        lines.append(f"| {r['index']} | {_cell(r['last_tau_s'], '.1f')} | "
                     f"{_cell(r['last_horizontal_m'])} | "
                     f"{_cell(r['sol_sigma_horizontal_last_m'])} | "
                     f"{_cell(r['stated_horizontal_sigma_median_m'])} | "
                     f"{_cell(r.get('end_horizontal_nees'), '.2f')} |")
    lines.append("")
    cov = d.get("coverage")
    if cov and cov.get("n"):
        lines += ["### Does the forward sigma cover the drift?", "",
                  "Share of the outages whose horizontal error at the last withheld fix lies "
                  "inside the region of the solution's covariance (plus the fix's stated one) "
                  "that holds 68.3, 95.4 and 99.7 % of a Gaussian; a consistent filter has "
                  "those shares.", "", "| region | outages inside | a consistent filter |",
                  "|---|---|---|"]
        for k, a, e in zip(cov["levels"], cov["share"], cov["expected"]):
            lines.append(f"| {k} sigma | {_cell(100.0 * a, '.0f')} % of {cov['n']} | "
                         f"{100.0 * e:.1f} % |")
        lines.append("")
    return lines


def _sigma_bias_section(s: Mapping[str, Any], b: Mapping[str, Any] | None) -> list[str]:
    lines = []
    if s:
        deg = 180.0 / math.pi
        lines += ["## The solution's sigmas", "",
                  f"One sigma from the filter's covariance; final at t = "
                  f"{_cell(s.get('t_final'), '.3f')} s.", "",
                  "| quantity | final | median with GNSS on | max |", "|---|---|---|---|"]
        for c in s["final"]:
            unit, scale, fmt = (("deg", deg, ".3f") if c in ATT_STD_COLUMNS else
                                ("m/s", 1.0, ".3f") if c in VEL_STD_COLUMNS else ("m", 1.0, ".2f"))
            vals = [s[k][c] for k in ("final", "median_gnss_on", "max")]
            lines.append(f"| {c}, {unit} | " + " | ".join(
                _cell(None if v is None else v * scale, fmt) for v in vals) + " |")
        lines.append("")
    if b:
        lines += ["## Final bias estimates", "",
                  f"At t = {_cell(b.get('t'), '.3f')} s (the last epoch); no truth, so no error.",
                  "", "| axis | gyro, deg/h | accel, mg |", "|---|---|---|"]
        for i, axis in enumerate("xyz"):
            lines.append(f"| {axis} | {_cell(b['gyro_est_deg_h'][i], '.3f')} | "
                         f"{_cell(b['accel_est_mg'][i], '.3f')} |")
        lines.append("")
    return lines


def _nis_section(nis: Mapping[str, Any] | None) -> list[str]:
    if not nis:
        return []
    lines = ["## Innovations (NIS)", "",
             "NIS = nu^T S^-1 nu per update; for a consistent filter its mean is the dof and "
             "95 % of the updates fall inside the two-sided 95 % chi-square band.", "",
             "| kind | dof | updates | mean NIS / dof | fraction inside the 95% band | "
             "refused by the gate | forced in by the gate |",
             "|---|---|---|---|---|---|---|"]
    for kind, s in nis.items():
        shares = [s.get("refused_share"), s.get("forced_share")]
        lines.append(f"| {kind} | {s.get('dof')} | {s.get('n')} | "
                     f"{_cell(s.get('mean_over_dof'), '.3g')} | "
                     f"{_cell(s.get('fraction_in_sample_band'), '.3f')} | "
                     + " | ".join("n/a" if v is None else f"{100.0 * v:.2f} %" for v in shares)
                     + " |")
    lines.append("")
    return lines


def gnss_report_section(metrics: Mapping[str, Any]) -> list[str]:
    """Markdown lines (level-2 sections with tables) of the GNSS evaluation's metrics.

    The metrics are those of :func:`ins_gnss_fusion.analysis.gnss_metrics.evaluate_against_gnss`:
    the GNSS-on residuals (position, velocity), the outage drift, the sigmas and biases, the NIS.
    Sections without data are left out (a line says so for residuals).
    """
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
        f"[{_cell(s, '.3f')}, {_cell(e, '.3f')})" for s, e in zip(w["starts_abs"], w["ends_abs"]))
        + " s, absolute)" if n_out else ""))
    lines.append(f"- solution: {span.get('n_solution_rows')} epochs from "
                 f"{_cell(span.get('t_start'), '.3f')} to {_cell(span.get('t_end'), '.3f')} s "
                 f"({_cell(span.get('duration_s'), '.1f')} s); time origin "
                 f"{_cell(span.get('t_first'), '.3f')} s ({span.get('t_first_source')})")
    g = m.get("gnss") or {}
    lines.append(f"- GNSS: {g.get('n_fixes', 0)} fixes, {g.get('n_velocities', 0)} "
                 f"velocities; lever arm {m.get('lever_arm_b')} m (body FRD)")
    if meta.get("run_time_s") is not None:
        lines.append(f"- processing time: {_cell(meta['run_time_s'], '.1f')} s")
    lines += _timing_lines(meta.get("timing"))
    for key in ("command", "created"):
        if meta.get(key):
            lines.append(f"- {key}: `{meta[key]}`" if key == "command"
                         else f"- {key}: {meta[key]}")
    return lines + [""]


def _timing_lines(timing: Mapping[str, Any] | None) -> list[str]:
    """The timing the run used and what its clock states estimated (meta ``timing``)."""
    if not timing:
        return []
    epoch = timing["imu_time_epoch"]
    lines = [f"- timing used: imu.time_offset {timing['imu_time_offset']:+.4f} s at "
             + (f"imu.time_epoch {epoch:.3f} s" if epoch else "the first IMU stamp")
             + ", imu.time_drift "
             f"{timing['imu_time_drift'] * 1e6:+.1f} ppm, gnss.vel_time_offset "
             f"{timing['gnss_vel_time_offset']:+.4f} s"]
    est = timing.get("estimated")
    if est:
        lines.append(f"- estimated by the clock states (on top of those): IMU offset "
                     f"{est['offset_first_s'] * 1e3:+.1f} ms at the start, "
                     f"{est['offset_last_s'] * 1e3:+.1f} ms at the end (drift "
                     f"{est['drift_ppm']:+.1f} ppm over the run)")
    else:
        lines.append("- clock states off (filter.clock_states): the timing is as given")
    return lines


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
        From :func:`ins_gnss_fusion.analysis.gnss_metrics.evaluate_against_gnss`.
    figures : sequence of paths, or mapping key -> path
        From :func:`ins_gnss_fusion.analysis.gnss_figures.gnss_figures`; embedded with links
        relative to ``out_dir``, captioned by file name (:data:`FIGURE_FILES`).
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
            caption = CAPTIONS.get(key, key)
            lines += [f"### {caption}", "", f"![{caption}]({rel})", ""]
    (out_dir / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    path = out_dir / "report.md"
    path.write_text("\n".join(lines).rstrip() + "\n", encoding="utf-8")
    return path
