"""The drift at each GNSS outage's end, as a share of the distance driven in it.

The figure a wheel odometer is judged by: the horizontal error of the solution's last row
inside each outage, against the truth, over the length of the truth's path from the outage's
start to that row.
"""
import numpy as np

from ..core import earth


def end_drift(sol, truth, schedule, t_first):
    """The drift at the end of each outage of ``schedule``, one dict per outage.

    Per outage of ``schedule``: a dict of ``start``, ``end`` (s, the last row's),
    ``drift_m`` (the horizontal error there), ``growth_m`` (its change since the outage's
    first row: what the outage added to the error the GNSS left), ``distance_m``, and
    ``percent``, ``growth_percent`` (each over the distance, %).

    ``sol`` a solution's columns (``t``, ``lat``, ``lon``, ``h``; rad, m), ``truth`` with
    ``t`` (p,) s and ``llh`` (p, 3) sampled densely enough to measure the path by (the
    IMU rate, or 1 Hz at car speeds: a 0.1 % shorter path in a turn); ``t_first`` what the
    schedule counts from.
    """
    t = np.asarray(sol["t"], dtype=float)
    tt = np.asarray(truth["t"], dtype=float)
    llh_true = np.asarray(truth["llh"], dtype=float)
    starts, ends = schedule.absolute(t_first)
    out = []
    for start, end in zip(starts, ends):
        k = int(np.searchsorted(t, end, side="left")) - 1
        if k < 0 or t[k] < start:
            continue
        j = int(np.searchsorted(t, start, side="left"))
        e_end, e_start = _error(sol, k, tt, llh_true), _error(sol, j, tt, llh_true)
        drift = float(np.hypot(e_end[0], e_end[1]))
        growth = float(np.hypot(*(e_end - e_start)[0:2]))
        path = llh_true[(tt >= start) & (tt <= t[k])]
        steps = earth.llh_delta_to_ned(path[1:], path[:-1]) if len(path) > 1 else np.zeros((0, 3))
        distance = float(np.hypot(steps[:, 0], steps[:, 1]).sum())
        share = (lambda x: 100.0 * x / distance) if distance > 0 else (lambda x: np.nan)
        out.append({"start": float(start), "end": float(t[k]), "drift_m": drift,
                    "growth_m": growth, "distance_m": distance, "percent": share(drift),
                    "growth_percent": share(growth)})
    return out


def _error(sol, k, tt, llh_true):
    """The solution's position error at row ``k`` against the truth (m, NED)."""
    at = np.array([np.interp(sol["t"][k], tt, llh_true[:, i]) for i in range(3)])
    est = np.array([sol["lat"][k], sol["lon"][k], sol["h"][k]])
    return earth.llh_delta_to_ned(est, at)
