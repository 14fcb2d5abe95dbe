"""The fusion node's diagnostics: its counts as pairs, a level and a message.

The engine's statistics and the node's own counts as ``(key, value)`` pairs, a level and a
message.

Keys: ``state``, the input rates (from stamps), ``imu received/accepted/rejected``,
``imu rejected: <reason>``, ``imu gaps``, ``gnss fixes received``, ``gnss velocities
received``; for each measurement kind (``gnss_pos``, ``gnss_vel``, ...) ``<kind> applied``,
``<kind> rejected``, ``<kind> rejected: <reason>``, ``<kind> late``, ``<kind> gated``,
``<kind> gated as a jump``, ``<kind> forced``, ``<kind> last nis``; the engine's and the
node's counts by name (``source restarts``, ``bad covariance replaced``, ``outputs
published``, ...); with the aids on, the standstill detector's ``standstills``,
``standstill s`` and ``standstills vetoed by the filter speed`` (of the filter running); the
time since the last GNSS update, the position sigmas and the sort buffer's length. With
``publish_tf: map_to_odom`` the node adds ``odom received``, ``odom restarts``, ``odom
refused`` (and ``odom refused: <reason>``), ``map -> odom published`` and ``map -> odom``
('published' or why not: a WARN). With ``wheel.enabled`` it adds ``wheel received`` and
``wheel restarts``; the wheel input's refusals are ``wheel_speed rejected: <reason>``, with the
kind's own counts (:mod:`ins_gnss_fusion.ros.wheel_input`).
"""
import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus

from .. import health as health_levels
from ..core.measurements import KINDS
from ..core.sequencer import GATE, GATE_JUMP

#: A GNSS gap longer than this (s of stamps) is dead-reckoning, said in an OK report's
#: message; WARN only beyond ``diagnostics_gnss_timeout`` or ``diagnostics_max_std``
DEAD_RECKONING = 2.0
#: the measurement kinds of the GNSS, whose last update the reports time
GNSS_KINDS = ("gnss_pos", "gnss_vel")
#: Diagnostics ERROR when this many malformed inputs arrived since the previous report.
BAD_INPUT_ERROR = 10
#: reasons that mean a malformed message (as opposed to a valid one not used)
MALFORMED = ("non-finite", "not provided", "out of range", "went backwards", "duplicate",
             "not positive definite", "implausible", "malformed")


def _rejections(stats, counts):
    """IMU and per-kind rejections of the filter and of the edge, by reason."""
    imu = dict(stats.imu_rejected)
    kinds = {k: dict(v) for k, v in stats.rejected.items()}
    for key, n in counts.items():
        head, sep, reason = key.partition(" rejected: ")
        if not sep:
            continue
        table = imu if head == "imu" else kinds.setdefault(head, {})
        table[reason] = table.get(reason, 0) + n
    return imu, kinds


def _kind_values(stats, kinds_rej):
    kv = []
    for kind in sorted(set(KINDS) | set(kinds_rej), key=lambda k: (k not in KINDS, k)):
        rej = kinds_rej.get(kind, {})
        kv.append((f"{kind} applied", stats.applied.get(kind, 0)))
        kv.append((f"{kind} rejected", sum(rej.values())))
        for reason in sorted(rej):
            kv.append((f"{kind} rejected: {reason}", rej[reason]))
        kv.append((f"{kind} late", stats.late.get(kind, 0)))
        kv.append((f"{kind} gated", rej.get(GATE, 0) + rej.get(GATE_JUMP, 0)))
        kv.append((f"{kind} gated as a jump", rej.get(GATE_JUMP, 0)))
        kv.append((f"{kind} forced", stats.forced.get(kind, 0)))
        kv.append((f"{kind} last nis", stats.last_nis.get(kind, math.nan)))
    return kv


def diagnostics_values(engine, received, rates, counts, held):
    """``(kv, malformed)``: the module docstring's pairs and the malformed input count.

    ``malformed`` is the number of malformed inputs so far. ``received``: messages per input;
    ``rates``: Hz per input; ``counts``: the node's own counts (merged with the engine's).
    """
    stats = engine.stats
    all_counts = dict(engine.counts)
    for k, n in counts.items():
        all_counts[k] = all_counts.get(k, 0) + n
    imu_rej, kinds_rej = _rejections(stats, all_counts)
    kv = [("state", engine.state), ("imu rate [Hz]", rates["imu"]),
          ("gnss rate [Hz]", rates["gnss"]), ("imu received", received["imu"]),
          ("imu accepted", stats.imu_accepted), ("imu rejected", sum(imu_rej.values()))]
    kv += [(f"imu rejected: {k}", imu_rej[k]) for k in sorted(imu_rej)]
    kv += [("imu gaps", stats.imu_gaps), ("gnss fixes received", received["fix"]),
           ("gnss velocities received", received["vel"])]
    kv += _kind_values(stats, kinds_rej)
    kv += [(k, n) for k, n in sorted(all_counts.items()) if " rejected: " not in k]
    if engine.aids is not None:
        kv += list(engine.aids.counts.items())
    kv += _filter_values(engine)
    kv += engine.health.values()
    kv.append(("sort buffer", held))
    malformed = sum(n for table in [imu_rej, *kinds_rej.values()] for r, n in table.items()
                    if any(m in r for m in MALFORMED))
    malformed += sum(n for k, n in all_counts.items() if "replaced" in k
                     or (k.startswith("odom refused: ") and any(m in k for m in MALFORMED)))
    return kv, malformed


def _filter_values(engine):
    filt = engine.filter
    since = sig_h = sig_v = math.nan
    if filt is not None:
        # the GNSS's own updates: the aids' (NHC at every epoch) do not bound the drift
        last = max((filt.stats.last_t.get(k, -math.inf) for k in GNSS_KINDS))
        if math.isfinite(last):
            since = max(filt.t - last, 0.0)
        d = np.diag(filt.P)
        sig_h = math.sqrt(d[3] + d[4])
        sig_v = math.sqrt(d[5])
    return [("time since last gnss update [s]", since),
            ("position sigma horizontal [m]", sig_h),
            ("position sigma vertical [m]", sig_v)]


#: counters whose growth since the previous report makes it WARN: the solution is degraded
#: (a receiver's jump refused, a stop's velocity forced in, input missing). A fix refused
#: or forced in now and then is not here: their rates, and the recoveries that end a
#: divergence, are judged by the engine's health (:mod:`ins_gnss_fusion.health`)
DEGRADED = (("gnss_pos gated as a jump", "GNSS position jump refused by the gate"),
            ("gnss_vel gated as a jump", "GNSS velocity jump refused by the gate"),
            ("zupt forced", "ZUPT forced in (the INS velocity drifted at a stop)"),
            ("imu gaps", "IMU gap"),
            ("imu missing samples (stamp gaps)", "IMU samples missing"),
            ("re-initialized after an IMU gap", "re-initialization after an IMU gap"),
            ("imu clock re-synchronized to the GNSS", "IMU clock re-synchronized to the GNSS"),
            ("odom refused", "odom message refused (frame, stamp or pose)"))


def degraded(kv, previous):
    """What grew since the ``previous`` report's values (a dict), in words.

    '' or e.g. '2 IMU gap, 1 GNSS position jump refused by the gate'.
    """
    values = dict(kv)
    parts = []
    def grown(key):
        return int(values.get(key, 0) or 0) - int(previous.get(key, 0) or 0)

    for key, what in DEGRADED:
        n = grown(key)
        if n > 0:
            parts.append(f"{n} {what}")
    for key in sorted(values):
        if key.startswith("incompatible qos: ") and grown(key) > 0:
            parts.append(key)
    return ", ".join(parts)


def level_and_message(kv, new_malformed, previous=None, health=(health_levels.OK, ""),
                      gnss_timeout=10.0, max_std=0.0):
    """The DiagnosticStatus level and message of a report.

    ``previous``: the values of the report before, for what grew since; ``health``: the
    engine's consistency verdict (:meth:`ins_gnss_fusion.health.Consistency.verdict`).
    A GNSS gap is dead-reckoning: said at OK up to ``gnss_timeout`` s (the
    ``diagnostics_gnss_timeout`` parameter) while the horizontal sigma stays within
    ``max_std`` m (``diagnostics_max_std``; 0: no bound), WARN beyond either.
    """
    values = dict(kv)
    since = values["time since last gnss update [s]"]
    sig_h = values.get("position sigma horizontal [m]", math.nan)
    if new_malformed >= BAD_INPUT_ERROR:
        return DiagnosticStatus.ERROR, f"{new_malformed} malformed inputs since last report"
    judged, why = health
    if judged == health_levels.ERROR:
        return DiagnosticStatus.ERROR, f"inconsistent: {why}"
    grew = degraded(kv, previous or {})
    silent = values.get("inputs without a publisher")
    if silent:
        return DiagnosticStatus.WARN, (f"no publisher on {silent} (a remap to the wrong "
                                       f"name? a driver not started?); {values['state']}")
    if values["state"] != "running":
        return DiagnosticStatus.WARN, values["state"] + (f"; {grew}" if grew else "")
    map_odom = values.get("map -> odom", "published")
    if map_odom != "published":
        return DiagnosticStatus.WARN, f"no map -> odom: {map_odom}"
    if math.isnan(since):
        return DiagnosticStatus.WARN, "no GNSS update yet"
    if since > gnss_timeout:
        return DiagnosticStatus.WARN, (f"no GNSS update for {since:.1f} s (over "
                                       f"diagnostics_gnss_timeout, {gnss_timeout:g} s): "
                                       f"dead-reckoning, horizontal sigma {sig_h:.2f} m")
    if max_std and sig_h > max_std:
        return DiagnosticStatus.WARN, (f"horizontal sigma {sig_h:.2f} m over "
                                       f"diagnostics_max_std ({max_std:g} m); no GNSS "
                                       f"update for {since:.1f} s")
    if grew:
        return DiagnosticStatus.WARN, f"degraded since last report: {grew}"
    if judged == health_levels.WARN:
        return DiagnosticStatus.WARN, f"degraded: {why}"
    if since > DEAD_RECKONING:
        return DiagnosticStatus.OK, (f"dead-reckoning: no GNSS update for {since:.1f} s, "
                                     f"horizontal sigma {sig_h:.2f} m")
    return DiagnosticStatus.OK, "running"


def fmt(v):
    """A diagnostics value as text."""
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.6g}"
    return str(v)
