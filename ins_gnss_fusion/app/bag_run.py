"""A bag's offline run and its scores.

The node's parameters of a replay, the offline rebuild the graph must reproduce, and the
report against the bag's own GNSS and truth.

``replay``, ``evaluate --bag`` and ``batch`` share these: the node's parameters for a bag
(:func:`replay_values`: the Turin profile for a Turin bag, the user's files, the replay's
settings, the initial state from the bag's truth or ``auto``, the mount of its
``/tf_static``), its inputs (:func:`bag_inputs`, through the one offline home
:mod:`.offline`) and its scores (:func:`bag_metrics`, :func:`bag_report`).
"""
import numpy as np

from .. import config
from ..analysis.gnss_metrics import evaluate_against_gnss
from ..analysis.truth_scores import append_truth_section, truth_scores
from ..core import earth
from ..core.attitude import (euler_from_quat, quat_conj, quat_from_euler, quat_mult,
                             rotvec_from_quat)
from ..core.initialization import from_parameters
from ..data.bag_read import iter_bag
from ..data.cdr import header_stamp, typestore
from ..profiles.turin import turin_parameters
from ..ros.graph import HISTORY, QUEUE_TIME, SORT_WINDOW
from ..solution import GNSS_ON_WINDOW
from .measurements import gnss_measurements, merged, wheel_measurements
from .offline import OfflineInputs, run_offline
from .parameters import load_layered
from .turin_run import reference_state


def node_parameters(truth0, t_first_imu, user_values, output_rate):
    """The fusion node's parameters for a replay: the user's, plus the initial state.

    ``truth0`` = (llh, vel_n, quat) at ``t_first_imu``; None: ``initial_state.mode: auto``.
    """
    values = replay_settings(user_values, output_rate)
    if truth0 is None:
        values["initial_state.mode"] = "auto"
        return values
    llh, vel, quat = truth0
    euler = euler_from_quat(np.asarray(quat, dtype=float))
    values.update({
        "initial_state.mode": "parameters",
        "initial_state.t": float(t_first_imu),
        "initial_state.lat": float(np.degrees(llh[0])),
        "initial_state.lon": float(np.degrees(llh[1])),
        "initial_state.h": float(llh[2]),
        "initial_state.vel_ned": [float(v) for v in vel],
        "initial_state.rpy": [float(v) for v in euler],
        "datum": [float(np.degrees(llh[0])), float(np.degrees(llh[1])), float(llh[2])],
    })
    return values


def replay_settings(user_values, output_rate):
    """The user's values with what a lossless replay needs of the node.

    That is the rate, window, queues, history, reliable inputs.
    """
    values = dict(user_values)
    values.update({
        "output_rate": float(output_rate),
        # long enough that a fix relayed by the injector reaches the node before the IMU
        # has passed it, even while the graph is still connecting
        "sort_window": max(float(values.get("sort_window", 0.0)), SORT_WINDOW),
        # the player may lead by sort_window + 0.5 s: the input queues must hold that much
        # so that nothing is dropped
        "queue_time": max(float(values.get("queue_time", 0.0)), QUEUE_TIME),
        "filter.history": max(float(values.get("filter.history", 0.0)), HISTORY),
        "reliable_inputs": True,
    })
    return values


def is_turin_bag(arrays):
    """Whether the bag is the Turin dataset converted by ``convert``.

    Its custom data says so: written by ``convert_dataset``; a vehicle profile along the Turin
    trajectory is not.
    """
    custom = arrays.get("custom") or {}
    return "ins_gnss_fusion.dataset" in custom and \
        str(custom.get("ins_gnss_fusion.created_by", "")).endswith("convert_dataset")


def truth_state_at(truth, t, sampled=True):
    """(llh, vel_n, quat) of the bag's truth at ``t``.

    With ``sampled``, the truth's own sample when it has one at ``t`` (the trajectory a
    synthesized IMU was made from); else the state ``run`` starts from, the cubic spline of
    :func:`ins_gnss_fusion.app.turin_run.reference_state` through the truth's epochs (a 1 Hz
    reference, whose own velocity ``run`` does not use): so ``replay --init truth`` starts
    where ``run`` does.
    """
    from types import SimpleNamespace
    k = int(np.argmin(np.abs(truth["t"] - t)))
    if sampled and abs(truth["t"][k] - t) < 1e-9:
        return truth["llh"][k], truth["vel_n"][k], truth["quat"][k]
    e = truth["euler"]
    ref = SimpleNamespace(t=truth["t"], lat=truth["llh"][:, 0], lon=truth["llh"][:, 1],
                          h=truth["llh"][:, 2], roll=e[:, 0], pitch=e[:, 1], yaw=e[:, 2])
    llh, vel, euler = reference_state(ref, t)
    return llh, vel, quat_from_euler(euler)


def replay_values(arrays, params_file, init, output_rate, mount=None):
    """The node's parameters for a replay of ``arrays``, ``init`` 'truth' or 'auto'.

    ``arrays`` as read_bag_arrays gives them. The Turin profile for a Turin bag, the user's
    file, the replay's settings and, for 'truth', the initial state; ``mount`` (rad, the bag's
    ``/tf_static``, :func:`~ins_gnss_fusion.data.bag_read.static_mount`) is ``imu.mount_rpy``
    unless the user's file gives it. ValueError for a bad choice or value.
    """
    user = dict(turin_parameters()) if is_turin_bag(arrays) else {}
    user.update(load_layered(params_file) if params_file else {})
    t_first = float(arrays["imu"]["t"][0])
    truth0 = None
    if init == "truth":
        truth = arrays.get("truth") or {}
        if not len(truth.get("t", ())) or not np.all(np.isfinite(truth["llh"][0])):
            raise ValueError("--init truth: the bag has no usable ground-truth topic "
                             "(/ground_truth/odometry with /ground_truth/fix); use --init auto")
        # a Turin bag of an IMU file carries the 1 Hz reference as its truth: run starts from
        # its spline; one of a synthesized IMU carries the trajectory itself
        custom = arrays.get("custom") or {}
        sampled = not is_turin_bag(arrays) or \
            str(custom.get("ins_gnss_fusion.imu_synthesized", "")).lower() == "true"
        truth0 = truth_state_at(truth, t_first, sampled)
    elif init != "auto":
        raise ValueError(f"--init {init}: expected auto or truth")
    if mount is not None and "imu.mount_rpy" not in user:
        user["imu.mount_rpy"] = [float(v) for v in mount]
    values = node_parameters(truth0, t_first, user, output_rate)
    config.validate(values)     # refuse bad parameters before starting anything
    return values


def bag_inputs(arrays, values, schedule, t_first):
    """The offline inputs of a bag's ``arrays`` with the node's parameter ``values``.

    With ``initial_state.mode: parameters`` the filter starts at ``t_first`` from the stated
    state; with ``auto`` the engine initializes itself from the same samples as the node. A
    fix the node would refuse is left out here too, and a fix or velocity without covariance
    gets the configured one, as at the node's edge (:func:`~.measurements.gnss_measurements`).
    """
    params = config.validate(values)
    imu = arrays["imu"]
    start = None
    if params.init.mode == "parameters":
        _, nav, P0 = from_parameters(params.init, params.imu)
        start = (t_first, nav, P0)
    measurements = merged(gnss_measurements(arrays["gnss"], params, schedule, t_first),
                          wheel_measurements(arrays.get("wheel"), params))
    return OfflineInputs(params, imu["t"], imu["gyro"], imu["accel"], measurements, start)


def rebuild(arrays, values, schedule, t_first, output_rate, *, record=False, on_update=None):
    """The offline run of a bag (:func:`bag_inputs`), the one a replay must reproduce.

    Returns its :class:`~.offline.RunResult`, ``gnss_on`` as the replay's rows have it
    (:func:`gnss_on_rows` of the bag's fixes outside the outages).
    """
    result = run_offline(bag_inputs(arrays, values, schedule, t_first), output_rate,
                         record=record, on_update=on_update)
    sol = result.solution
    fix_t = np.asarray(arrays["gnss"].get("t", ()), dtype=float)
    if len(schedule) and len(fix_t):
        fix_t = fix_t[~schedule.in_outage(fix_t, t_first)]
    sol["gnss_on"] = gnss_on_rows(sol["t"], fix_t, schedule, t_first)
    return result


def timing_summary(values, result):
    """The timing a run used, and what its clock states estimated on top of it.

    The timing a run used (its parameters) and, with the clock states on, what they
    estimated on top of it: the residual IMU offset at the first and last rows (s, the
    rows' ``t`` less the filter's own time) and its rate over the run (ppm).
    """
    params = config.validate(values)
    out = {"imu_time_offset": float(params["imu.time_offset"]),
           "imu_time_drift": float(params["imu.time_drift"]),
           "imu_time_epoch": float(params["imu.time_epoch"]),
           "gnss_vel_time_offset": float(params["gnss.vel_time_offset"]),
           "clock_states": bool(params["filter.clock_states"]), "estimated": None}
    sol = result.solution
    t = np.asarray(sol["t"], dtype=float)
    filter_t = result.extras.get("filter_t")
    if out["clock_states"] and filter_t is not None and t.size >= 2:
        lag = t - np.asarray(filter_t, dtype=float)
        span = float(t[-1] - t[0])
        out["estimated"] = {"offset_first_s": float(lag[0]), "offset_last_s": float(lag[-1]),
                            "drift_ppm": float((lag[-1] - lag[0]) / span * 1e6) if span > 0
                            else 0.0}
    return out


def outages_not_aided(sol, schedule, t_first):
    """``sol`` with ``gnss_on`` 0 inside the scheduled outages, as in ``run``.

    Not GNSS-aided even in the second after the outage's last fix (in place; returns
    ``sol``).
    """
    if len(schedule) and len(sol["t"]):
        sol["gnss_on"] = np.where(schedule.in_outage(sol["t"], t_first), 0.0, sol["gnss_on"])
    return sol


def matched_stamps(ta, tb, tol=1e-6):
    """Indices ``(ia, ib)`` of the stamps of ``ta`` and ``tb`` within ``tol`` s.

    Each stamp of ``ta`` is paired with the nearest of ``tb`` (sorted or not); a stamp the
    float round trip of a CSV or a message moved by a nanosecond still pairs.
    """
    ta, tb = np.asarray(ta, float), np.asarray(tb, float)
    if not len(ta) or not len(tb):
        return np.zeros(0, int), np.zeros(0, int)
    order = np.argsort(tb, kind="stable")
    sb = tb[order]
    j = np.zeros(len(ta), int)
    if len(sb) > 1:
        j = np.clip(np.searchsorted(sb, ta), 1, len(sb) - 1)
        j = np.where(np.abs(sb[j - 1] - ta) <= np.abs(sb[j] - ta), j - 1, j)
    hit = np.abs(sb[j] - ta) <= tol
    return np.flatnonzero(hit), order[j[hit]]


def compare_solutions(replayed, offline):
    """Largest differences on the common stamps: position (m), attitude (rad)."""
    ta, tb = np.asarray(replayed["t"], float), np.asarray(offline["t"], float)
    ia, ib = matched_stamps(ta, tb)
    if not len(ia):
        return {"rows_compared": 0, "rows_replay": int(len(ta)), "rows_offline": int(len(tb))}

    def llh(s, i):
        return np.column_stack([s["lat"][i], s["lon"][i], s["h"][i]])

    def quat(s, i):
        return quat_from_euler(np.column_stack([s["roll"][i], s["pitch"][i], s["yaw"][i]]))
    dpos = np.linalg.norm(earth.llh_delta_to_ned(llh(replayed, ia), llh(offline, ib)), axis=1)
    datt = np.linalg.norm(rotvec_from_quat(quat_mult(quat(replayed, ia),
                                                     quat_conj(quat(offline, ib)))), axis=1)
    return {"rows_compared": int(len(ia)), "rows_replay": int(len(ta)),
            "rows_offline": int(len(tb)), "max_position_diff_m": float(dpos.max()),
            "max_attitude_diff_rad": float(datt.max())}


def recorded_stamps(bag, topic):
    """Header stamps (s, sorted) of the messages of ``topic`` in a bag.

    Read straight from the CDR bytes (:func:`ins_gnss_fusion.data.cdr.header_stamp`;
    deserialized when not plain CDR).
    """
    out = []
    for _, msgtype, _, data in iter_bag(bag, topics=[topic]):
        stamp = header_stamp(data)
        if stamp is None:
            header = typestore().deserialize_cdr(data, msgtype).header
            stamp = (header.stamp.sec, header.stamp.nanosec)
        out.append(stamp[0] + stamp[1] * 1e-9)
    return np.sort(np.array(out, dtype=float))


def graph_gnss_on(sol, output_bag, schedule, t_first):
    """``gnss_on`` of the graph's rows.

    :func:`gnss_on_rows` of the fixes the injector let through, as recorded.
    """
    sol["gnss_on"] = gnss_on_rows(sol["t"], recorded_stamps(output_bag, "/gnss/fix"),
                                  schedule, t_first)


def gnss_on_rows(row_t, fix_t, schedule, t_first):
    """1 for a row GNSS-aided, as in run; 0 else.

    GNSS-aided: a fix stamped within GNSS_ON_WINDOW before it, and the row not inside a
    scheduled outage. ``fix_t`` sorted, GNSS time (the rows' time).
    """
    row_t = np.asarray(row_t, dtype=float)
    fix_t = np.asarray(fix_t, dtype=float)
    if not len(fix_t):
        return np.zeros(len(row_t))
    i = np.searchsorted(fix_t, row_t, side="right") - 1
    last = np.where(i >= 0, fix_t[np.clip(i, 0, None)], -np.inf)
    on = row_t - last <= GNSS_ON_WINDOW
    if len(schedule):
        on &= ~schedule.in_outage(row_t, t_first)
    return on.astype(float)


def bag_metrics(sol, arrays, schedule, t_first, lever_arm_b, nis=None):
    """The metrics of ``sol`` against a bag's own GNSS, and against its truth.

    With the ``nis`` series of the updates (:class:`~.offline.InnovationLog`); under
    ``truth`` the scores against its truth when it has one.
    """
    metrics = evaluate_against_gnss(sol, arrays["gnss"], schedule if len(schedule) else None,
                                    t_first, lever_arm_b, nis)
    if arrays["truth"]:
        metrics["truth"] = truth_scores(sol, arrays["truth"], schedule, t_first)
    return metrics


def bag_report(out, sol, arrays, schedule, t_first, lever_arm_b, meta, nis=None,
               figures=True):
    """report.md, metrics.json and figures of ``sol`` against a bag's GNSS and truth.

    The figures with ``figures``; against its own GNSS, and against its truth when it has
    one (replay, evaluate --bag, batch). Returns the metrics.
    """
    from ..analysis.gnss_figures import gnss_figures
    from ..analysis.gnss_report import write_gnss_report
    metrics = bag_metrics(sol, arrays, schedule, t_first, lever_arm_b, nis)
    figures = gnss_figures(out, sol, arrays["gnss"], metrics, nis=nis) if figures else []
    write_gnss_report(out, metrics, figures, meta)
    append_truth_section(out, metrics.get("truth"))
    return metrics


def bag_imu_meta(custom):
    """The IMU description of a bag written by ``convert`` (its custom data)."""
    k = "ins_gnss_fusion."
    src = str(custom.get(k + "imu_source", ""))
    imu = {"source": src,
           "synthesized": str(custom.get(k + "imu_synthesized", "")).lower() == "true"}
    try:
        imu["seed"] = int(custom.get(k + "seed"))
    except (TypeError, ValueError):
        pass
    if custom.get(k + "imu_sha256"):
        imu["sha256"] = custom[k + "imu_sha256"]
        imu["original"] = str(custom.get(k + "imu_original", "")).lower() == "true"
    return imu
