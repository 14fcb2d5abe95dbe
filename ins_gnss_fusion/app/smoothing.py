"""Post-processing of an offline run: the RTS-smoothed solution beside the forward.

:func:`smooth_run` runs :func:`ins_gnss_fusion.core.smoother.rts` backwards over the record
of a forward run (:func:`ins_gnss_fusion.app.offline.run_offline` with ``record=True``) and
gives the smoothed solution at the forward solution's rows, same columns, as a
:class:`~ins_gnss_fusion.app.offline.RunResult`; :func:`write_outputs` writes it as
``solution_smoothed.csv`` and puts its outage table beside the forward one in ``report.md``
and ``metrics.json`` (``run --smooth``, ``replay --smooth`` of a Turin bag);
:func:`write_bag_outputs` does the same with the figures of a user's bag, scored against its
own GNSS (``replay --smooth`` of any other bag). Every figure of it is post-processing: each
epoch uses the data after it, which a filter running in real time cannot.

Rows
----
The record has one step per covariance interval (0.05 s) and one at each update (the
covariance steps restart there), the solution one row per output epoch (10 Hz), on IMU
stamps. A row at a record's time (most of them on Turin) is that record's nominal with its
smoothed correction injected, and its smoothed covariance: exact. A row between two records
is the forward row's state (the filter's nominal there: nothing was injected between the
two) with the correction interpolated linearly in time between them (over 0.05 s it changes
by far less than its sigma), and the smoothed covariance of the earlier record: the forward
row's covariance is that record's too, the filter propagates it at the steps only
(:func:`~ins_gnss_fusion.core.smoother.at_times`). The rows after the last record (the last
IMU samples, less than one interval) keep the forward state and sigmas: no data came after
them.

With the clock states on, a forward row is stamped at the filter's time plus the offset it
estimated then; the smoothed offset differs from it by the smoothed correction ``d`` of that
state, so the smoothed state is that of the GNSS time ``t + d`` and the row at ``t`` is it
moved back along the velocity, ``r - v d``.
"""
import json
import time
from pathlib import Path

import numpy as np

from ..analysis.report import cell, evaluate_solution
from ..analysis.solution_io import to_jsonable, write_solution
from ..core import earth, smoother
from ..core.attitude import euler_from_quat, euler_rate_matrix, quat_from_euler
from ..core.estimator import NavState
from ..core.state import ATT, POS, TIME_OFFSET, VEL
from ..solution import SOLUTION_COLUMNS
from .offline import RunResult

#: the smoothed solution, beside ``solution.csv``
SMOOTHED_FILE = "solution_smoothed.csv"
#: what every table and line of the smoothed figures says it is
POST = "post-processing"


def smooth_run(result: RunResult, records) -> RunResult:
    """The smoothed solution of the forward run ``result`` and its step ``records``.

    Same rows and columns, ``cov_blocks`` the smoothed [dq, dr, dv] covariances,
    ``wall_time`` the smoother's own time (backward pass and rows), and
    ``extras['smoothed']`` the :class:`~ins_gnss_fusion.core.smoother.Smoothed` pass.
    """
    start = time.perf_counter()
    sm = smoother.rts(records)
    layout = result.extras.get("layout")
    offset_i = None if layout is None else layout.index(TIME_OFFSET)
    sol, blocks = smoothed_solution(result.solution, result.cov_blocks, records, sm, offset_i,
                                    result.extras.get("filter_t"))
    wall = time.perf_counter() - start
    return RunResult(sol, blocks, result.stats, wall, result.imu_steps,
                     {"smoothed": sm, "records": len(records)})


def smoothed_solution(sol, cov_blocks, records, sm, offset_i=None, filter_t=None):
    """The solution dict and (n, 9, 9) covariance blocks of ``sm`` at the forward rows.

    The rows are those of the forward solution ``sol`` (module docstring, Rows);
    ``offset_i`` the index of the clock's offset in the error state (None: no clock states),
    ``filter_t`` the filter's time of each row (the records' time base; default ``t``).
    """
    t = np.asarray(sol["t"], dtype=float)
    t_f = t if filter_t is None else np.asarray(filter_t, dtype=float)
    at = smoother.at_times(sm, t_f)
    rows = NavState(quat_from_euler(_cols(sol, "roll", "pitch", "yaw")),
                    _cols(sol, "lat", "lon", "h"), _cols(sol, "vn", "ve", "vd"),
                    _cols(sol, "bgx", "bgy", "bgz"), _cols(sol, "bax", "bay", "baz"))
    nav = smoother.inject(rows, at.dx)
    on = at.record >= 0
    if np.any(on):
        exact = smoother.smoothed_states([records[k] for k in at.record[on]],
                                         _select(sm, at.record[on]))
        nav = NavState(*(_put(getattr(nav, f), on, getattr(exact, f))
                         for f in ("quat", "llh", "vel_n", "gyro_bias", "accel_bias")))
    nav = _between_records(nav, t_f, at, records, sm)
    if offset_i is not None:
        nav = _at_row_time(nav, at.dx[:, offset_i])
    blocks = np.where(at.covered[:, None, None], at.block, np.asarray(cov_blocks, dtype=float))
    euler = euler_from_quat(nav.quat)
    e = euler_rate_matrix(euler)
    eul_var = np.einsum("nij,njk,nik->ni", e, 4.0 * blocks[:, ATT, ATT], e)
    values = np.column_stack([
        t, nav.llh, nav.vel_n, euler, nav.gyro_bias, nav.accel_bias,
        np.sqrt(np.einsum("nii->ni", blocks[:, POS, POS])),
        np.sqrt(np.einsum("nii->ni", blocks[:, VEL, VEL])), np.sqrt(eul_var),
        np.asarray(sol["gnss_on"], dtype=float)])
    return {c: values[:, i].copy() for i, c in enumerate(SOLUTION_COLUMNS)}, blocks


def _between_records(nav, t, at, records, sm):
    """Position and velocity of rows between two records, from their smoothed states.

    A cubic Hermite of the two smoothed positions and velocities (the velocity linear):
    within a covariance interval (0.05 s) it is exact to millimetres, and it does not take
    the forward row's nominal, which a measurement applied late (a rewind) may have
    corrected after the row was emitted.
    """
    between = at.covered & (at.record < 0)
    if not np.any(between):
        return nav
    k = np.searchsorted(sm.t, t[between] + smoother.SAME_TIME, side="right") - 1
    idx = np.unique(np.concatenate([k, k + 1]))
    states = smoother.smoothed_states([records[i] for i in idx], _select(sm, idx))
    where = {int(i): j for j, i in enumerate(idx)}
    a = np.array([where[int(i)] for i in k])
    b = np.array([where[int(i) + 1] for i in k])
    dt = (sm.t[k + 1] - sm.t[k])[:, None]
    s = (t[between][:, None] - sm.t[k][:, None]) / dt
    llh0, v0, v1 = states.llh[a], states.vel_n[a], states.vel_n[b]
    dp = earth.llh_delta_to_ned(states.llh[b], llh0)
    p = ((s ** 3 - 2.0 * s ** 2 + s) * dt * v0 + (3.0 * s ** 2 - 2.0 * s ** 3) * dp
         + (s ** 3 - s ** 2) * dt * v1)
    llh = smoother.llh_plus_ned(llh0, p)
    return NavState(nav.quat, _put(nav.llh, between, llh),
                    _put(nav.vel_n, between, (1.0 - s) * v0 + s * v1),
                    nav.gyro_bias, nav.accel_bias)


def _at_row_time(nav, shift):
    """``nav``, valid at the rows' times plus ``shift`` (s), moved back to them."""
    dr = -np.asarray(nav.vel_n, dtype=float) * np.asarray(shift, dtype=float)[:, None]
    llh = smoother.llh_plus_ned(nav.llh, dr)
    return NavState(nav.quat, llh, nav.vel_n, nav.gyro_bias, nav.accel_bias)


def _cols(sol, *names):
    return np.column_stack([np.asarray(sol[c], dtype=float) for c in names])


def _put(values, mask, new):
    out = np.array(values, dtype=float)
    out[mask] = new
    return out


def _select(sm, idx):
    """The part of a smoothed pass at the record indices ``idx`` (for its corrections)."""
    return smoother.Smoothed(sm.t[idx], sm.dx[idx], sm.dx_prior[idx], sm.var[idx],
                             sm.block[idx], sm.block_states)


# ----------------------------------------------------------------------------- outputs
def write_outputs(out, smoothed: RunResult, forward_metrics, dataset, schedule, t_first_imu,
                  extras, quiet=False):
    """``solution_smoothed.csv`` in ``out``, and the smoothed figures in the reports.

    The smoothed figures go beside the forward ones in ``report.md`` and under ``smoothed``
    in ``metrics.json`` (written before by the forward run's report); ``extras`` as for the
    forward report (its NEES series of the smoothed solution, the data duration). Returns the
    smoothed solution's metrics.
    """
    out = Path(out)
    write_solution(out / SMOOTHED_FILE, smoothed.solution)
    extras = dict(extras, run_time_s=smoothed.wall_time)
    metrics = evaluate_solution(smoothed.solution, dataset.ref, dataset.gnss, schedule,
                                t_first_imu, extras)
    has_truth = extras.get("nees") is not None
    _insert_section(out / "report.md",
                    _section(forward_metrics, metrics, smoothed, has_truth))
    _add_to_metrics(out / "metrics.json", smoothed, {
        k: metrics.get(k) for k in ("outages", "accuracy", "nees", "final_bias", "run")})
    if not quiet:
        print_summary(forward_metrics, metrics, out)
    return metrics


def write_bag_outputs(out, smoothed: RunResult, forward_metrics, metrics, quiet=False):
    """``solution_smoothed.csv`` in ``out``, and the smoothed figures of a user's bag.

    The figures go beside the forward ones in ``report.md`` and under ``smoothed`` in
    ``metrics.json`` (written before by the forward run's report). ``forward_metrics`` and
    ``metrics`` are the forward and the smoothed solution scored against the bag's GNSS
    (:func:`~ins_gnss_fusion.analysis.gnss_metrics.evaluate_against_gnss`), with ``truth``
    when the bag has a ground truth.
    """
    out = Path(out)
    write_solution(out / SMOOTHED_FILE, smoothed.solution)
    _insert_section(out / "report.md", _bag_section(forward_metrics, metrics, smoothed))
    _add_to_metrics(out / "metrics.json", smoothed, dict(
        {k: metrics.get(k) for k in ("position_residuals", "velocity_residuals",
                                     "outage_drift", "sigmas", "final_bias", "truth")},
        smoother_time_s=smoothed.wall_time))
    if not quiet:
        print_bag_summary(forward_metrics, metrics, out)


def _add_to_metrics(path, smoothed, figures):
    """``smoothed`` in the metrics file at ``path``: what it is, its file, its figures.

    The figures are ``figures``.
    """
    doc = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}
    doc["smoothed"] = to_jsonable({
        "what": f"{POST}: RTS smoother over the forward pass", "file": SMOOTHED_FILE,
        "records": smoothed.extras.get("records"), **figures})
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def _insert_section(report, lines):
    """The section goes after the forward outage table, or at the end of the report.

    After the forward outage table (before the accuracy section), or at the end of a report
    without one.
    """
    text = report.read_text(encoding="utf-8") if report.exists() else ""
    block = "\n".join(lines) + "\n"
    anchor = "\n## Accuracy against"
    i = text.find(anchor)
    text = text.rstrip("\n") + "\n\n" + block if i < 0 else \
        text[:i + 1] + block + "\n" + text[i + 1:]
    report.write_text(text, encoding="utf-8")


def _section(fwd, sm, smoothed, has_truth):
    lines = _heading(smoothed, "columns are the table above")
    lines += _outage_rows(fwd.get("outages"), sm.get("outages"))
    lines += _rms_line("GNSS on", (fwd.get("accuracy") or {}).get("gnss_on"),
                       (sm.get("accuracy") or {}).get("gnss_on"))
    lines += _nees_lines(fwd.get("nees") or {}, sm.get("nees") or {}, has_truth)
    return lines + _time_line(smoothed, (sm.get("run") or {}).get("real_time_factor"))


def _bag_section(fwd, sm, smoothed):
    """The section of a user's bag: its figures, forward and smoothed.

    GNSS-on residuals, drift from the withheld fixes and, with a ground truth, the errors
    against it, forward and smoothed.
    """
    lines = _heading(smoothed, "figures are the sections above")
    lines += _rms_line("GNSS-on residuals (solution - fix)", fwd.get("position_residuals"),
                       sm.get("position_residuals"))
    lines += _drift_rows(fwd.get("outage_drift"), sm.get("outage_drift"))
    truth_f, truth_s = fwd.get("truth") or {}, sm.get("truth") or {}
    if truth_s:
        lines += _rms_line("Against the bag's ground truth, GNSS on", truth_f.get("gnss_on"),
                           truth_s.get("gnss_on"))
        if truth_s.get("outages"):
            lines += _outage_rows(truth_f.get("outages"), truth_s["outages"],
                                  " against the bag's ground truth")
    return lines + _time_line(smoothed)


def _heading(smoothed, forward_where):
    """The section's title and what the smoothed solution is.

    The forward figures are where ``forward_where`` says.
    """
    return [f"## Smoothed solution ({POST}) beside the forward filter", "",
            f"`{SMOOTHED_FILE}` is **{POST}**, not what the filter gives in real time: a "
            f"Rauch-Tung-Striebel smoother ran backwards over the forward pass (its "
            f"transition, prior and posterior covariances and corrections at each of "
            f"{smoothed.extras.get('records')} covariance steps), so each epoch also uses "
            f"the fixes after it. The forward (real-time) {forward_where}.", ""]


def _time_line(smoothed, real_time_factor=None):
    return [f"Smoother ({POST}, after the forward run): {smoothed.wall_time:.2f} s for the "
            f"backward pass and the rows"
            + (f", {real_time_factor:.0f}x real time." if real_time_factor else "."), ""]


def _rms_line(label, fwd, sm):
    """Horizontal and vertical RMS (m) of the statistics ``fwd`` and ``sm``, one line."""
    fwd, sm = fwd or {}, sm or {}
    return [f"{label}, forward / smoothed ({POST}): horizontal RMS "
            f"{cell(fwd.get('horizontal_rms_m'), 'm')} / "
            f"{cell(sm.get('horizontal_rms_m'), 'm')} m, vertical RMS "
            f"{cell(fwd.get('vertical_rms_m'), 'm')} / "
            f"{cell(sm.get('vertical_rms_m'), 'm')} m.", ""]


def _drift_rows(fwd, sm):
    """The horizontal distance from the withheld fixes in each outage, both solutions.

    Forward and smoothed (:func:`~ins_gnss_fusion.analysis.gnss_metrics.outage_drift`).
    """
    if not fwd or not sm:
        return [f"No outages: no drift table ({POST}).", ""]
    # the times since the start that some outage lasts
    cols = [j for j in range(len(sm["drift_times_s"]))
            if any(_finite(o["horizontal_at_m"][j]) for o in sm["outages"])]
    head = ["outage"]
    for j in cols:
        x = sm["drift_times_s"][j]
        head += [f"{x:g} s forward", f"{x:g} s smoothed ({POST})"]
    head += ["last fix forward", f"last fix smoothed ({POST})"]
    lines = [f"Horizontal distance, m, of the forward and the smoothed ({POST}) solution "
             f"(antenna) from the withheld fixes at times since the outage start (as above) "
             f"and at the outage's last fix:", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for o_f, o_s in zip(fwd["outages"], sm["outages"]):
        row = [str(o_s["index"])]
        for j in cols:
            row += [cell(o_f["horizontal_at_m"][j], "m"), cell(o_s["horizontal_at_m"][j], "m")]
        row += [cell(o_f["last_horizontal_m"], "m"), cell(o_s["last_horizontal_m"], "m")]
        lines.append("| " + " | ".join(row) + " |")
    return lines + [""]


def _nees_lines(fwd, sm, has_truth):
    names = [n for n in ("position", "velocity", "attitude") if n in sm]
    if not names:
        return []
    against = "the synthesized truth" if has_truth else "`ref` (diagonal sigmas)"
    cells = [f"{n} {cell(sm[n].get('mean'), '')} (forward "
             f"{cell((fwd.get(n) or {}).get('mean'), '')})" for n in names]
    band = sm[names[0]]
    return [f"Mean NEES against {against}, 3 dof, smoothed ({POST}) and forward: "
            + "; ".join(cells) + f"; the 95 % band of the mean is "
            f"[{cell(band.get('band_low'), '')}, {cell(band.get('band_high'), '')}]. The "
            f"filter models the fixes' errors as white noise of the stated sigmas; errors of "
            f"a real receiver against the reference (slowly varying, a height offset) are "
            f"outside that model, and a smoother, with its smaller sigmas, shows them as a "
            f"larger NEES.", ""]


def _outage_rows(fwd, sm, against=""):
    if not fwd or not sm:
        return [f"No outages: no outage table ({POST}).", ""]
    offs = [float(x) for x in sm["t_offs"]]
    head = ["parameter"]
    for off in offs:
        head += [f"{off:g} s forward", f"{off:g} s smoothed ({POST})"]
    lines = [f"a(x){against}, forward and smoothed ({POST}), the mean over the outages of "
             f"the RMS error from the outage start to T_OFF (as above):", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in sm["params"]:
        unit = sm["units"][p]
        row = [f"{p}, {unit}"]
        for j in range(len(offs)):
            row += [cell(fwd["a"][p][j], unit), cell(sm["a"][p][j], unit)]
        lines.append("| " + " | ".join(row) + " |")
    return lines + [""]


def _finite(x):
    return x is not None and bool(np.isfinite(float(x)))


def print_bag_summary(fwd, sm, out):
    print(f"wrote {out}/{SMOOTHED_FILE} ({POST}: RTS smoother)")
    d_f, d_s = fwd.get("outage_drift"), sm.get("outage_drift")
    if d_f and d_s:
        cells = ", ".join(f"outage {o_s['index']} {cell(o_f['last_horizontal_m'], 'm')}/"
                          f"{cell(o_s['last_horizontal_m'], 'm')}"
                          for o_f, o_s in zip(d_f["outages"], d_s["outages"]))
        print(f"horizontal distance from the last withheld fix, forward/smoothed ({POST}), "
              f"m: {cells}")


def print_summary(fwd, sm, out):
    print(f"wrote {out}/{SMOOTHED_FILE} ({POST}: RTS smoother)")
    o_f, o_s = fwd.get("outages"), sm.get("outages")
    if o_f and o_s:
        cells = ", ".join(f"{t:g} s {cell(a, 'm')}/{cell(b, 'm')}" for t, a, b in
                          zip(o_s["t_offs"], o_f["a"]["E_XYZ"], o_s["a"]["E_XYZ"]))
        print(f"E_XYZ a(T_OFF) forward/smoothed ({POST}), m: {cells}")
    run = sm.get("run") or {}
    if run.get("run_time_s"):
        print(f"smoother time {run['run_time_s']:.2f} s, real-time factor "
              f"{run.get('real_time_factor') or float('nan'):.0f}x")
