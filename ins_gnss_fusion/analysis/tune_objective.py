"""The objective a tune minimizes: drift from withheld fixes, and consistency.

A candidate's run withholds the recording's GNSS in the tune windows. :func:`window_scores`
measures, per window, the horizontal distance of the solution's antenna from each withheld
fix (RMS over the window, at 10, 20 and 30 s, at its end) and the error normalized by the
filter's own horizontal variances plus the fix's stated ones (NEES per dof: 1 when the
sigma the filter states in the outage is the one it has); with the GNSS on, the NIS per dof
of the position and velocity updates (outside the spans left out of the score).

:func:`objective` combines them, in natural-log units::

    J = mean_w ln(rms_w / 1 m)  +  |ln rho_out|  +  0.5 * mean_k |ln rho_k|

with ``rho_out = sqrt(mean_w NEES_w)`` and ``rho_k = sqrt(NIS_k)`` (k the GNSS position and
velocity): the ratio of the real error to the filter's sigma. A drift twice as large costs
ln 2 = 0.69, as much as an outage sigma off by a factor 2, or the GNSS-on sigmas off by a
factor 4. The drift alone would reward a filter that is right by luck and confident
without reason; the consistency alone a filter that drifts but says so.
"""
import math

import numpy as np

from .gnss_metrics import outage_drift, position_residuals

#: the GNSS kinds of the consistency term
NIS_KINDS = ("gnss_pos", "gnss_vel")
#: the drift read at these times into a window (s)
DRIFT_TIMES_S = (10.0, 20.0, 30.0)
#: the objective of a run that gave no score (never initialized, a window without a fix)
FAILED = 50.0


def _nees_per_dof(res, sel):
    ned = res["ned"][sel][:, :2]
    var = res["sol_std"][sel][:, :2] ** 2 + np.nan_to_num(res["std"][sel][:, :2]) ** 2
    good = np.all(np.isfinite(ned), axis=1) & np.all(var > 0, axis=1)
    if not good.any():
        return float("nan")
    return float(np.mean(np.sum(ned[good] ** 2 / var[good], axis=1)) / 2.0)


def _in_spans(t, spans):
    out = np.zeros(np.shape(t), dtype=bool)
    for start, end in spans:
        out |= (t >= start) & (t < end)
    return out


def nis_per_dof(nis, excluded=()):
    """kind -> mean NIS per dof of ``nis`` (InnovationLog.series) outside ``excluded``."""
    out = {}
    for kind in NIS_KINDS:
        entry = (nis or {}).get(kind)
        if not entry or not len(entry["t"]):
            continue
        t = np.asarray(entry["t"], dtype=float)
        values = np.asarray(entry["values"], dtype=float)[~_in_spans(t, excluded)]
        values = values[np.isfinite(values)]
        if values.size:
            out[kind] = float(values.mean() / entry["dof"])
    return out


def window_scores(sol, gnss, spans, lever_arm_b, nis=None, excluded=()):
    """The scores of ``sol`` whose GNSS was withheld in ``spans``.

    ``spans``: [(start, end)], abs s. Returns ``{'windows': [...], 'nis': {kind: NIS per dof}}``; each window's dict holds
    ``start``, ``end``, ``n_fixes``, ``rms_m``, ``end_m``, ``at_m`` (the drift at
    :data:`DRIFT_TIMES_S`, NaN past the window) and ``nees`` (per dof). ``excluded``: spans
    (abs s) whose updates the NIS leaves out.
    """
    starts = np.array([s for s, _ in spans], dtype=float)
    ends = np.array([e for _, e in spans], dtype=float)
    res = position_residuals(sol, gnss, lever_arm_b, (starts, ends))
    drift = outage_drift(res, (starts, ends), DRIFT_TIMES_S) if res is not None else None
    rows = []
    for i, (start, end) in enumerate(zip(starts, ends)):
        row = {"start": float(start), "end": float(end), "n_fixes": 0,
               "rms_m": float("nan"), "end_m": float("nan"), "nees": float("nan"),
               "at_m": [float("nan")] * len(DRIFT_TIMES_S)}
        if res is not None:
            sel = res["ok"] & res["covered"] & (res["t"] >= start) & (res["t"] < end)
            h = np.hypot(res["ned"][sel, 0], res["ned"][sel, 1])
            if h.size:
                row.update(n_fixes=int(h.size), rms_m=float(np.sqrt(np.mean(h ** 2))),
                           end_m=float(h[-1]), nees=_nees_per_dof(res, sel),
                           at_m=list(drift["outages"][i]["horizontal_at_m"]))
        rows.append(row)
    return {"windows": rows, "nis": nis_per_dof(nis, excluded)}


def objective(scores):
    """J of the module docstring for ``scores``.

    ``scores``: a list of :func:`window_scores`' results. The windows of every recording pooled; :data:`FAILED` when a window has no drift.
    Returns ``(J, parts)``: ``parts`` the drift term, ``rho_out`` and ``rho`` per kind.
    """
    windows = [w for s in scores for w in s["windows"]]
    rms = np.array([w["rms_m"] for w in windows], dtype=float)
    nees = np.array([w["nees"] for w in windows], dtype=float)
    if not windows or not np.all(np.isfinite(rms)) or not np.all(np.isfinite(nees)):
        return FAILED, {"failed": True}
    drift = float(np.mean(np.log(np.maximum(rms, 1e-3))))
    rho_out = math.sqrt(max(float(np.mean(nees)), 1e-12))
    rho = {}
    for kind in NIS_KINDS:
        values = [s["nis"][kind] for s in scores if kind in s["nis"]]
        if values:
            rho[kind] = math.sqrt(max(float(np.mean(values)), 1e-12))
    on = float(np.mean([abs(math.log(r)) for r in rho.values()])) if rho else 0.0
    value = drift + abs(math.log(rho_out)) + 0.5 * on
    return float(value), {"drift": drift, "rho_out": rho_out, "rho": rho}
