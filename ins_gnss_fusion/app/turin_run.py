"""The Turin dataset's offline run: its inputs, initialization and report.

Its inputs, the paper's initialization from the reference, and the report against the
reference (``run``, ``evaluate``, the Turin replay).
"""
import math

import numpy as np

from ..analysis.metrics import nees
from ..core import earth
from ..core.attitude import quat_conj, quat_from_euler, quat_mult, quat_normalize, wrap_angle
from ..core.estimator import NavState, initial_covariance
from ..core.imu_model import ImuErrorModel
from ..core.state import ATT, POS, VEL
from ..data.turin import DatasetError, load_dataset
from .errors import UsageError
from .measurements import gnss_measurements, turin_gnss
from .offline import OfflineInputs, run_offline

#: variance given to a state the IMU file leaves at zero in a pure-inertial run (SI units)
PURE_INERTIAL_VARIANCE = 1e-12


def load_turin(directory, imu_file=None):
    """The Turin dataset (:func:`~ins_gnss_fusion.data.turin.load_dataset`).

    UsageError when it cannot be read.
    """
    try:
        return load_dataset(directory, imu_file)
    except DatasetError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"{directory}: {exc.strerror or exc}") from None


def imu_source(dataset, imu_errors="ekinox", seed=0):
    """The IMU record: the dataset's IMU file, or synthesized from ref.mat.

    Synthesized with the Ekinox errors (``imu_errors`` 'ekinox') or none ('none'). Returns
    ``(imu, synth)``, ``synth`` None for a file.
    """
    if dataset.imu is not None:
        return dataset.imu, None
    from ..data.synth import synthesize_imu
    model = ImuErrorModel.from_navego(dataset.params) if imu_errors == "ekinox" else None
    synth = synthesize_imu(dataset.ref, model, seed=seed)
    return synth.imu, synth


def imu_meta(imu, synth, seed, imu_errors):
    """What a solution's meta file says of its IMU."""
    if synth is not None:
        return {"synthesized": True, "seed": seed, "errors": imu_errors, "freq": imu.freq,
                "source": imu.source}
    return {"synthesized": False, "path": str(imu.source), "sha256": imu.sha256,
            "original": imu.original, "freq": imu.freq, "source": imu.source}


def reference_state(ref, t):
    """Position, velocity and attitude at ``t``.

    The velocity is from the position spline (see NOTICE.md).
    """
    from scipy.interpolate import CubicSpline
    i = int(np.clip(np.searchsorted(ref.t, t), 0, len(ref.t) - 1))
    lo, hi = max(0, i - 4), min(len(ref.t), i + 5)
    tt = ref.t[lo:hi]
    lat_s = CubicSpline(tt, ref.lat[lo:hi])
    lon_s = CubicSpline(tt, ref.lon[lo:hi])
    h_s = CubicSpline(tt, ref.h[lo:hi])
    lat, lon, h = float(lat_s(t)), float(lon_s(t)), float(h_s(t))
    m, n = earth.radii(lat)
    vel = np.array([(m + h) * lat_s(t, 1), (n + h) * math.cos(lat) * lon_s(t, 1), -h_s(t, 1)])
    yaw = np.unwrap(ref.yaw[lo:hi])
    euler = np.array([np.interp(t, tt, ref.roll[lo:hi]), np.interp(t, tt, ref.pitch[lo:hi]),
                      float(wrap_angle(np.interp(t, tt, yaw)))])
    return np.array([lat, lon, h]), vel, euler


def initial_state(ref, t0, params, truth=None):
    """The paper's initialization: state, covariance and biases at ``t0``.

    State from the reference at ``t0``; covariance from ``ini_align_err``, the GNSS accuracy
    and the bias statistics; biases from calibration.

    With a synthesized IMU, ``truth`` (its 200 Hz trajectory, which starts at ``t0``) gives
    the state instead, so that the mechanization starts exactly where the IMU was made.
    """
    if truth is not None and abs(truth.t[0] - t0) < 1e-9:
        llh, vel, euler = truth.llh[0], truth.vel_n[0], truth.euler[0]
    else:
        llh, vel, euler = reference_state(ref, t0)
    imu = params.imu
    nav = NavState(quat_from_euler(euler), llh, vel, np.asarray(imu.gyro_bias, dtype=float),
                   np.asarray(imu.accel_bias, dtype=float))
    P0 = initial_covariance(euler, np.array(params["initial_state.att_std"]),
                            np.array(params["initial_state.pos_std"]),
                            np.array(params["initial_state.vel_std"]), imu)
    return nav, P0


def turin_inputs(dataset, imu, synth, schedule, params, ins_only=False):
    """The offline inputs of the Turin drive: IMU, fixes and initial state.

    The IMU record, the fixes outside the outages, and the paper's initial state at the first
    IMU sample (which fixes its time and its output row, as in the node: the same rows as a
    replay of the same data). With ``ins_only`` no measurement, and the states an error-free
    IMU leaves without variance get PURE_INERTIAL_VARIANCE (the covariance only gives the
    sigma columns).
    """
    t0 = float(imu.t[0])
    measurements = [] if ins_only else gnss_measurements(turin_gnss(dataset.gnss), params,
                                                         schedule, t0)
    nav, P0 = initial_state(dataset.ref, t0, params, synth.truth if synth is not None else None)
    if ins_only:
        d = np.diag(P0).copy()
        P0 = P0 + np.diag(np.where(d > 0.0, 0.0, PURE_INERTIAL_VARIANCE))
    return OfflineInputs(params, imu.t, imu.gyro, imu.accel, measurements, (t0, nav, P0))


def run_turin(dataset, imu, synth, schedule, params, output_rate=10.0, ins_only=False,
              progress=None, record=False):
    """The offline run of the Turin drive (:func:`turin_inputs`): its RunResult.

    With the step record in ``extras['record']`` when ``record`` (for the smoother); inside
    an outage GNSS is off even in the second after its last fix.
    """
    result = run_offline(turin_inputs(dataset, imu, synth, schedule, params, ins_only),
                         output_rate, record=record, progress=progress)
    if not ins_only and len(schedule) and len(result.solution["t"]):
        sol = result.solution
        sol["gnss_on"] = np.where(schedule.in_outage(sol["t"], float(imu.t[0])), 0.0,
                                  sol["gnss_on"])
    return result


def state_errors(sol, cov_blocks, truth_t, truth_llh, truth_vel, truth_quat):
    """Errors (true minus estimated) in the filter's error coordinates, for NEES.

    At the output rows: attitude ``dq`` (half-angle, body), position (m NED), velocity.
    """
    t = sol["t"]
    idx = np.clip(np.searchsorted(truth_t, t), 0, len(truth_t) - 1)
    ok = np.abs(truth_t[idx] - t) < 1e-6
    idx = idx[ok]
    q_est = quat_from_euler(np.column_stack([sol["roll"], sol["pitch"], sol["yaw"]])[ok])
    dq = quat_normalize(quat_mult(truth_quat[idx], quat_conj(q_est)))[:, :3]
    llh_est = np.column_stack([sol["lat"], sol["lon"], sol["h"]])[ok]
    dr = earth.llh_delta_to_ned(truth_llh[idx], llh_est)
    dv = truth_vel[idx] - np.column_stack([sol["vn"], sol["ve"], sol["vd"]])[ok]
    return ok, dq, dr, dv, cov_blocks[ok]


def nees_series(dq, dr, dv, blocks):
    """Per-row NEES of attitude, position and velocity (3 dof each)."""
    return {name: nees(err, blocks[:, sl, sl])
            for name, err, sl in (("attitude", dq, ATT), ("position", dr, POS),
                                  ("velocity", dv, VEL))}


def report_extras(solution, cov_blocks, imu, synth, dataset):
    """What the Turin report adds to the metrics of a solution.

    The IMU's specific force, the true (or reference) biases and, with a synthesized IMU and
    ``cov_blocks``, the NEES against the synthesized truth.
    """
    extras = {"imu_t": imu.t, "imu_accel": imu.accel}
    if synth is None:
        extras["true_bias"] = {"gyro": np.asarray(dataset.params.gb_sta),
                               "accel": np.asarray(dataset.params.ab_sta),
                               "label": "reference constant drifts (gb_sta, ab_sta)"}
        return extras
    truth = synth.truth
    extras["true_bias"] = true_bias(synth)
    if cov_blocks is not None and len(solution["t"]):
        ok, dq, dr, dv, blocks = state_errors(solution, cov_blocks, truth.t, truth.llh,
                                              truth.vel_n, truth.quat)
        series = nees_series(dq, dr, dv, blocks)
        tt = solution["t"][ok]
        extras["nees"] = {name: {"t": tt, "values": v, "dof": 3,
                                 "label": f"{name} NEES vs the synthesized truth"}
                          for name, v in series.items()}
    return extras


def true_bias(synth):
    """The biases a synthesized IMU was made with.

    Its total constant + RW + GM series.
    """
    if synth.errors is None:
        return {"gyro": np.zeros(3), "accel": np.zeros(3), "label": "error-free IMU (zero)"}
    return {"t": synth.errors.t, "gyro": synth.errors.total_gyro_bias(),
            "accel": synth.errors.total_accel_bias(),
            "label": "simulated truth (constant + RW + GM)"}


def write_turin_outputs(out, sol, dataset, schedule, t_first_imu, extras, meta,
                        figures=True):
    """solution.csv, its meta, metrics.json, figures and report.md of a Turin solution.

    The solution of the Turin drive, against its reference; returns the metrics. No
    figures without ``figures`` (the report's tables and metrics.json are the same).
    """
    from ..analysis.report import evaluate_solution, make_figures, write_report
    from ..analysis.solution_io import write_meta, write_solution
    out.mkdir(parents=True, exist_ok=True)
    write_solution(out / "solution.csv", sol)
    write_meta(out, meta)
    metrics = evaluate_solution(sol, dataset.ref, dataset.gnss, schedule, t_first_imu, extras)
    figs = make_figures(out, sol, dataset.ref, metrics, extras) if figures else {}
    write_report(out, metrics, figs, meta)
    return metrics
