"""The offline run: the same engine as the node, driven from arrays in time order.

:func:`run_engine` feeds an IMU record and measurements (outages removed) to a
:class:`~ins_gnss_fusion.fusion.FusionEngine` and collects the solution at its output rate;
:func:`initial_state` builds the paper's initialization from the reference. The ROS node
drives the same engine, so a lossless replay through the graph gives the same numbers.
"""
import gc
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .core import earth
from .core.attitude import euler_from_quat, quat_from_euler, wrap_angle
from .core.estimator import NavState, initial_covariance
from .core.state import ATT, POS, VEL
from .fusion import FusionEngine, solution_row
from .solution import SOLUTION_COLUMNS

def reference_state(ref, t):
    """Position, velocity (from the position spline, see NOTICE.md) and attitude at ``t``."""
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
    """The paper's initialization: state from the reference at ``t0``; covariance from
    ``ini_align_err``, the GNSS accuracy and the bias statistics; biases from calibration.

    With a synthesized IMU, ``truth`` (its 200 Hz trajectory, which starts at ``t0``) gives
    the state instead, so that the mechanization starts exactly where the IMU was made."""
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


def gnss_measurements(gnss, params, keep=None):
    """The dataset's fixes as GNSS position and (when ``gnss.use_velocity``) velocity
    measurements of the antenna, in stamp order (``keep``: boolean mask, e.g. outside
    outages)."""
    from .core.measurements import GnssPosition, GnssVelocity
    cov_p = np.diag(np.square(gnss.std_pos_ned))
    cov_v = np.diag(np.square(gnss.std_vel_ned))
    lever = params.gnss.lever_arm_b
    use_vel = params.gnss.use_velocity
    idx = np.arange(len(gnss.t)) if keep is None else np.flatnonzero(keep)
    llh = np.column_stack([gnss.lat, gnss.lon, gnss.h])
    out = []
    for i in idx:
        t = float(gnss.t[i])
        out.append(GnssPosition(t, llh[i], cov_p, lever))
        if use_vel:
            out.append(GnssVelocity(t, gnss.vel_n[i], cov_v, lever))
    return out


@dataclass
class RunResult:
    solution: dict
    cov_blocks: np.ndarray          # (n, 9, 9) covariance of [dq, dr, dv] at the output rows
    stats: dict
    wall_time: float
    imu_steps: int
    extras: dict = field(default_factory=dict)


def run_filter(params, t0, nav, P0, imu_t, imu_gyro, imu_accel, measurements,
               output_rate=10.0, progress=None, record=False):
    """The filter started at ``t0`` from ``nav``, ``P0``, driven through the IMU record and
    the measurements (outages removed): a :class:`RunResult` at ``output_rate``. With
    ``record``, ``extras['record']`` holds the estimator's step record (for
    :func:`ins_gnss_fusion.smoothing.smooth_run`)."""
    engine = FusionEngine(params, output_rate=output_rate, record=record)
    engine.start(t0, nav, P0)
    result = run_engine(engine, imu_t, imu_gyro, imu_accel, measurements, progress)
    if record:
        result.extras["record"] = step_record(engine)
    return result


def step_record(engine: FusionEngine):
    """The step record of ``engine``'s filter (of the filter running at the end: a restart
    begins a new record; empty when none runs)."""
    return [] if engine.filter is None else engine.filter.estimator.record


def run_engine(engine: FusionEngine, imu_t, imu_gyro, imu_accel, measurements, progress=None):
    """Drive ``engine`` through the IMU record and the measurements in time order
    (a measurement before the IMU sample of its stamp, as the node's sort window releases
    them); returns a :class:`RunResult` of the rows emitted meanwhile.

    ``progress(fraction)`` is called about every 5 % of the record.
    """
    start = time.perf_counter()
    rows, blocks = [], []

    def on_output(t, _stamp):
        rows.append(solution_row(engine.filter, engine.gnss_on(t)))
        blocks.append(engine.filter.P[0:9, 0:9].copy())

    engine.on_output = on_output
    # the loop makes millions of short-lived tuples and no reference cycles: the cyclic
    # garbage collector would only rescan the kept history over and over
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        _feed(engine, imu_t, imu_gyro, imu_accel, measurements, progress)
        engine.flush()
    finally:
        engine.on_output = None
        if gc_was_enabled:
            gc.enable()
    wall = time.perf_counter() - start
    arr = np.array(rows) if rows else np.zeros((0, len(SOLUTION_COLUMNS)))
    sol = {c: arr[:, i] for i, c in enumerate(SOLUTION_COLUMNS)}
    # engine_state: 'running', or what an engine still initializing waits for
    return RunResult(sol, np.array(blocks), engine.stats, wall, len(imu_t),
                     {"engine_state": engine.state})


def _feed(engine, imu_t, imu_gyro, imu_accel, measurements, progress):
    tl = np.asarray(imu_t, dtype=float).tolist()
    gl = np.asarray(imu_gyro, dtype=float).tolist()
    al = np.asarray(imu_accel, dtype=float).tolist()
    mi, nm = 0, len(measurements)
    n = len(tl)
    every = max(1, n // 20)
    push_imu, push = engine.push_imu, engine.push
    for k in range(n):
        t = tl[k]
        while mi < nm and measurements[mi].t <= t:
            push(measurements[mi])
            mi += 1
        push_imu(t, gl[k], al[k])
        if progress is not None and k % every == 0:
            progress(k / n)
    if progress is not None:
        progress(1.0)


def state_errors(sol, cov_blocks, truth_t, truth_llh, truth_vel, truth_quat):
    """Errors (true minus estimated) in the filter's own error coordinates at the output
    rows, for NEES: attitude ``dq`` (half-angle, body), position (m NED), velocity."""
    from .core.attitude import quat_conj, quat_mult, quat_normalize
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
    from .analysis.metrics import nees
    return {name: nees(err, blocks[:, sl, sl])
            for name, err, sl in (("attitude", dq, ATT), ("position", dr, POS),
                                  ("velocity", dv, VEL))}
