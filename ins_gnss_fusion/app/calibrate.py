"""``calibrate``: a bag's standstills, motion and timing as the node's parameters.

:func:`calibrate_bag` reads the IMU and GNSS of a bag back, runs
:func:`ins_gnss_fusion.analysis.calibration.calibrate` and turns the figures into the
node's parameters (:class:`BagCalibration`); :func:`write_params_yaml` writes them as a ROS
params file for ``fusion_node --ros-args --params-file``; :func:`calibration_report` is a
short plain-text summary.

Axes: with ``imu_convention: flu`` the message vector is read as ``u = D v_msg`` (``D =
diag(1, -1, -1)``) and the vehicle's FRD vector is ``M u``; with ``frd``, ``u = v_msg``.
:func:`calibrate_bag` estimates ``M`` for the convention asked and writes ``imu.mount_rpy =
frames.mount_rpy(M, convention)``.

Residual bias uncertainty after calibration (``imu.*_turn_on_std``)
--------------------------------------------------------------------
The sigma of the constant bias about the calibrated value, for the recording calibrated
(the same power-on; for another run use the datasheet's turn-on repeatability). In the IMU
axes, per axis, the root sum of squares of

* gyro: the white noise of the standstill mean, ``N / sqrt(T)`` (``N`` the ARW, ``T`` the
  total standstill time); the bias's change within the recording, the larger of the
  largest departure of one standstill's mean from the pooled mean and the Allan deviation
  at the longest tau; the Earth rate left in the bias, ``OMEGA_IE cos(lat)`` on the
  horizontal (``OMEGA_IE`` on every axis when the latitude is unknown);
* accelerometer, along the vertical (the one direction observed): ``N / sqrt(T)`` (``N``
  the VRW along the vertical), the largest departure of one standstill's mean vertical
  specific force from the pooled one, and the gravity model (1e-3 m/s^2 from normal
  gravity at the fix's latitude, 0.03 m/s^2 without a latitude); on the horizontal the
  generic default (``config.GENERIC_MEMS``), since a horizontal bias is not told from the
  level at one attitude.

The covariance so made is rotated into the vehicle frame, ``M C M^T``, and the square roots
of its diagonal are written.
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Tuple

import numpy as np

from .. import config
from ..analysis.calibration import Calibration, calibrate, to_parameters
from ..analysis.timing import STAMP_JITTER_MIN, measure_timing, stamp_jitter
from ..core.earth import OMEGA_IE
from ..data.bag_contract import (TOPIC_FIX, TOPIC_IMU, TOPIC_TRUTH_FIX, TOPIC_TRUTH_ODOM,
                                 TOPIC_VEL, TOPIC_WHEEL, BagError)
from ..data.bag_read import missing_topic, read_bag_arrays, role_topics, static_mount
from ..frames import FLU_FRD, mount_matrix, mount_rpy
from .ground_vehicle import ground_vehicle, wheel_odometer

#: the ground truth's topics, never taken for the GNSS
TRUTH_TOPICS = (TOPIC_TRUTH_FIX, TOPIC_TRUTH_ODOM)
#: gravity model error along the vertical, m/s^2: normal gravity at the latitude, or none
_G_MODEL_STD, _G_UNKNOWN_STD = 1e-3, 0.03
_DEG = math.pi / 180.0
#: the largest one-sigma (s) of an IMU time offset that is written
TIME_OFFSET_MAX_STD = 0.05
_UG = 9.80665e-6


@dataclass
class BagCalibration:
    """The parameters calibrated from a bag (:func:`calibrate_bag`).

    Attributes
    ----------
    values : dict
        Parameter name (``ins_gnss_fusion.config``) -> value: lists of floats (vehicle FRD,
        SI), ``imu.mount_rpy`` (rad), ``imu.time_offset`` (s), ``imu_convention``.
    determined : list of str
        Names of the parameters estimated from the bag.
    not_determined : list of (str, str)
        Name (or name and component) and the reason; those not in ``values`` keep their
        defaults.
    calibration : Calibration
        The figures in the IMU's FRD axes (``u`` of the module docstring).
    mat_bs : ndarray, shape (3, 3)
        ``M``: the IMU's FRD axes to the vehicle's FRD.
    notes : list of str
        Caveats of the figures (the calibration's, and the rule of the turn-on sigmas).
    source : str
        The bag.
    t_first : float
        First IMU stamp, s (the report's times count from it).
    timing : RecordingTiming or None
        The recording's timing (:func:`ins_gnss_fusion.analysis.timing.measure_timing`).
    vehicle : GroundVehicle or None
        Whether the vehicle is wheeled, and its constraints
        (:func:`~.ground_vehicle.ground_vehicle`; None when not looked at).
    """

    values: dict
    determined: List[str]
    not_determined: List[Tuple[str, str]]
    calibration: Calibration
    mat_bs: np.ndarray = field(default_factory=lambda: np.eye(3))
    notes: List[str] = field(default_factory=list)
    source: str = ""
    t_first: float = 0.0
    timing: object = None
    vehicle: object = None


# ------------------------------------------------------------------------------ calibration
def _imu_view(imu: dict, convention: str):
    """The bag's IMU as the node reads it: ``u`` (n, 3) of the module docstring.

    ``read_bag_arrays`` gives ``D v_msg`` (the flu reading); the frd reading is ``v_msg``.
    """
    if convention == "flu":
        return imu["gyro"], imu["accel"]
    return imu["gyro"] @ FLU_FRD, imu["accel"] @ FLU_FRD


def _first_fix(gnss: dict):
    """Latitude (rad) and height (m) of the first usable fix, or (None, None)."""
    llh = np.asarray(gnss.get("llh", np.empty((0, 3))))
    status = np.asarray(gnss.get("status", np.zeros(len(llh))))
    ok = np.flatnonzero((status >= 0) & np.all(np.isfinite(llh), axis=1)) if len(llh) else []
    if len(ok) == 0:
        return None, None
    return float(llh[ok[0], 0]), float(llh[ok[0], 2])


def _level_matrix(accel_mean, axis, sign):
    """``M`` from the level alone: gravity to the vehicle's z, then the small tilt.

    A right-angle rotation ``P`` takes the sensor axis carrying gravity (``axis``, ``sign``
    +1 when it points up) to the vehicle's down axis (vehicle x: the first other sensor axis);
    the shortest rotation then takes the measured down direction onto it. The yaw is that of
    ``P``: not observed.
    """
    down = np.zeros(3)
    down[axis] = -float(sign)
    x_axis = np.zeros(3)
    x_axis[1 if axis == 0 else 0] = 1.0
    perm = np.stack([x_axis, np.cross(down, x_axis), down])
    a = -perm @ np.asarray(accel_mean, dtype=float)
    a /= np.linalg.norm(a)
    v = np.cross(a, [0.0, 0.0, 1.0])
    s2, c = float(v @ v), float(a[2])
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    tilt = np.eye(3) + vx + (vx @ vx) * ((1.0 - c) / s2 if s2 > 1e-30 else 0.5)
    return tilt @ perm


def _mounting(cal: Calibration):
    """``M`` and the (name, reason) entries of what of it is not determined."""
    if cal.mounting is not None:
        return cal.mounting.mat_bs, []
    why = _notes(cal, ("mounting", "time offset and mounting")) or "no mounting fit"
    if cal.accel_mean is None:
        return np.eye(3), [("imu.mount_rpy", f"{why}; no standstill for the level either: "
                                              "identity")]
    mat = _level_matrix(cal.accel_mean, cal.gravity_axis, cal.gravity_sign)
    return mat, [("imu.mount_rpy yaw", f"{why}; roll and pitch from the level at rest, yaw "
                                       "that of the gravity axis (a right-angle rotation)")]


def _notes(cal: Calibration, prefixes) -> str:
    """The calibration's notes starting with any of ``prefixes``, joined."""
    return "; ".join(n for n in cal.undetermined if n.startswith(tuple(prefixes)))


def calibrate_bag(bag, *, imu_topic=TOPIC_IMU, fix_topic=TOPIC_FIX, vel_topic=TOPIC_VEL,
                  convention="flu", min_standstill=2.0, look_at_vehicle=True,
                  log=lambda m: None, wheel_topic=TOPIC_WHEEL) -> BagCalibration:
    """Calibrate the IMU of a bag and express the figures as the node's parameters.

    Parameters
    ----------
    bag : path-like
        A rosbag2 directory.
    imu_topic, fix_topic, vel_topic : str
        sensor_msgs/Imu, sensor_msgs/NavSatFix, geometry_msgs/TwistWithCovarianceStamped
        (ENU); the GNSS topics are optional (latitude, speed witness, time offset, mounting).
    wheel_topic : str
        nav_msgs/Odometry of a wheel odometer, optional: its scale factor and time offset
        against the GNSS speed (:func:`~.ground_vehicle.wheel_odometer`).
    convention : {'flu', 'frd'}
        How the node reads the IMU messages (``imu_convention``, written too).
    min_standstill : float
        Shortest standstill used, s.
    look_at_vehicle : bool
        Run the filter over the recording to see whether the vehicle is wheeled, and give
        it the NHC (:func:`~.ground_vehicle.ground_vehicle`).
    log : callable
        Progress lines.

    Returns
    -------
    BagCalibration
        ``imu.gyro_bias``, ``imu.accel_bias``, ``imu.gyro_arw``, ``imu.accel_vrw`` (and the
        Gauss-Markov figures when the bias instability is determined) in the vehicle FRD
        frame (``to_parameters(cal, mat_bs=M)``), ``imu.mount_rpy`` (rad), ``imu.time_offset``
        (s, added to the IMU stamps) when determined, ``imu.gyro_turn_on_std`` and
        ``imu.accel_turn_on_std`` (module docstring).

    Raises
    ------
    ValueError
        Unknown convention; BagError: the bag cannot be read or has no IMU messages.
    """
    if convention not in ("flu", "frd"):
        raise ValueError(f"convention must be 'flu' or 'frd', got {convention!r}")
    fix_topic, vel_topic = (None if t in (None, "", "none") else t for t in (fix_topic, vel_topic))
    if not (min_standstill > 0.0 and math.isfinite(min_standstill)):
        raise ValueError(f"min_standstill must be a positive number of seconds, got "
                         f"{min_standstill}")
    arrays = read_bag_arrays(bag, imu_topic=imu_topic, fix_topic=fix_topic, vel_topic=vel_topic,
                             wheel_topic=None if wheel_topic in ("", "none") else wheel_topic)
    imu, gnss = arrays["imu"], arrays["gnss"]
    if not imu or len(imu["t"]) == 0:
        raise BagError(missing_topic(bag, arrays["topics"], "IMU", imu_topic, "--imu-topic")
                       or f"{bag}: no IMU messages on {imu_topic}")
    # the GNSS is optional, but a GNSS topic named wrong (the bag has others of its type,
    # the ground truth's aside) would quietly calibrate without it; 'none' says so
    inventory = arrays["topics"]
    for role, topic, option in (("fix", fix_topic, "--fix-topic"),
                                ("velocity", vel_topic, "--vel-topic")):
        if topic is not None and topic not in inventory and \
                role_topics(inventory, role, TRUTH_TOPICS):
            raise BagError(missing_topic(bag, inventory, role, topic, option, TRUTH_TOPICS)
                           + f" ({option} none: calibrate without)")
    t = imu["t"]
    gyro, accel = _imu_view(imu, convention)
    lat, h = _first_fix(gnss)
    timing = measure_timing(t, gyro, accel, gnss)
    course = (timing.course_t, timing.course_vel) if timing.course_source else (None, None)
    cal = calibrate(t, gyro, accel, *course, lat=lat, h=h, min_duration=min_standstill,
                    sideslip=True)
    cal = _with_clock(cal, timing)
    mat_bs, mount_missing = _mounting(cal)
    yaw_fitted = cal.mounting is not None
    mat_bs, mount_missing, tf_note = _tf_mount(bag, imu_topic, convention, cal, mat_bs,
                                               mount_missing)
    values = {"imu_convention": convention}
    values.update({k: _rounded_zero(x) for k, x in to_parameters(cal, mat_bs=mat_bs).items()})
    values["imu.mount_rpy"] = [float(a) for a in mount_rpy(mat_bs, convention)]
    # the offset comes from the gyro's heading increments against the GNSS course: it holds
    # when the IMU turns with the course, which a determined mounting yaw shows; a handheld
    # device (the walk: -0.35 s, where a replay tracks best near 0 to +0.1 s) does not
    sharp = cal.time_offset is not None and cal.time_offset.std <= TIME_OFFSET_MAX_STD
    if sharp and yaw_fitted:
        values.update(_clock_values(cal, timing))
    if timing.velocity is not None and timing.velocity.determined:
        values["gnss.vel_time_offset"] = round(float(timing.velocity.offset), 4)
    jitter = stamp_jitter(t)
    if jitter >= STAMP_JITTER_MIN:      # (NaN: too few intervals to tell)
        values["imu.stamp_jitter"] = round(jitter, 6)
    turn_on, rule = _turn_on_stds(cal, t, accel, mat_bs, lat)
    values.update(turn_on)
    determined, missing = _bookkeeping(cal, values, lat)
    if not determined:
        raise ValueError(_nothing_determined(cal, accel, min_standstill))
    speed, speed_note = _heading_speed(gnss)
    if speed is not None:
        values["init.heading_speed"] = speed
        determined.append("init.heading_speed")
    if speed_note:
        rule = rule + [speed_note]
    rule = tf_note + rule
    if cal.time_offset is not None and yaw_fitted and not sharp:
        missing = [m for m in missing if m[0] != "imu.time_offset"] + [(
            "imu.time_offset", f"estimate {cal.time_offset.offset:+.3f} +/- "
            f"{cal.time_offset.std:.3f} s (heading increments against the GNSS course) not "
            f"written: the course's lead in turns and a time offset are not told apart on "
            f"this recording (turns at one speed)")]
    if cal.time_offset is not None and not yaw_fitted:
        missing = [m for m in missing if m[0] != "imu.time_offset"] + [(
            "imu.time_offset", f"estimate {cal.time_offset.offset:+.3f} s (heading increments "
            f"against the GNSS course) not written: it assumes the IMU turns with the course, "
            f"and the mounting yaw was not determined; check it with a replay")]
    determined += [k for k in ("gnss.vel_time_offset", "imu.time_drift") if k in values]
    missing += _timing_missing(timing, values)
    vehicle = None
    if look_at_vehicle and gnss:
        vehicle = ground_vehicle(arrays, values, log)
        values.update(vehicle.values)
        determined += list(vehicle.values)
        rule = rule + [vehicle.note]
    wheel, wheel_note = wheel_odometer(arrays, values)
    values.update(wheel)
    determined += [k for k in wheel if k != "wheel.enabled"]
    rule = rule + ([wheel_note] if wheel_note else [])
    return BagCalibration(values=values, determined=determined,
                          not_determined=mount_missing + missing, calibration=cal,
                          mat_bs=np.asarray(mat_bs, dtype=float),
                          notes=[n for n in cal.undetermined if _is_caveat(n)] + rule
                          + _timing_notes(timing, values),
                          source=os.fspath(bag), t_first=float(t[0]), timing=timing,
                          vehicle=vehicle)


def _with_clock(cal: Calibration, timing):
    """The calibration with the IMU time offset of the positions' course.

    The calibration with the IMU time offset of the positions' course (the whole
    record's, or the clock line's at the first stamp when its drift is determined).
    """
    clock = timing.clock
    if clock is None or cal.time_offset is None:
        return cal
    return dataclasses.replace(cal, time_offset=dataclasses.replace(
        cal.time_offset, offset=float(clock.offset)))


def _clock_values(cal: Calibration, timing):
    """The clock's parameters: the IMU time offset, and its drift when determined.

    ``imu.time_offset`` and, with a determined drift, ``imu.time_drift`` and
    ``imu.time_epoch``.
    """
    out = {"imu.time_offset": round(float(cal.time_offset.offset), 4)}
    clock = timing.clock
    if clock is not None and clock.drift_determined:
        out["imu.time_drift"] = float(f"{clock.drift:.4g}")
        out["imu.time_epoch"] = float(clock.epoch)
    return out


def _timing_missing(timing, values):
    """The (name, reason) entries of the timing figures not written."""
    out = []
    clock = timing.clock
    if "imu.time_offset" in values and "imu.time_drift" not in values and clock is not None:
        out.append(("imu.time_drift", f"not determined ({clock.drift * 1e6:+.0f} +- "
                                      f"{clock.drift_std * 1e6:.0f} ppm over "
                                      f"{len(clock.windows)} windows); the filter's clock "
                                      f"states estimate it"))
    if "gnss.vel_time_offset" not in values:
        why = next((n for n in timing.notes if n.startswith("gnss.vel_time_offset")), "")
        out.append(("gnss.vel_time_offset", why.split(": ", 1)[-1] if why else
                    "no GNSS positions and velocities to compare"))
    return out


def _timing_notes(timing, values):
    """What the timing rests on, for the file's comments and the report."""
    notes = []
    vel = timing.velocity
    if vel is not None and "gnss.vel_time_offset" in values:
        where = (f"{vel.rms_best:.3f} m/s {-vel.offset:.3f} s earlier"
                 if abs(vel.offset) >= 0.005 else "a sharp minimum there")
        notes.append(f"gnss.vel_time_offset {vel.offset:+.3f} s: the receiver's velocity "
                     f"against its positions' differences, RMS {vel.rms_at_zero:.3f} m/s at "
                     f"its stamp, {where} ({vel.epochs} moving epochs)")
    clock = timing.clock
    if clock is not None and "imu.time_offset" in values:
        what = (f"drift {clock.drift * 1e6:+.0f} +- {clock.drift_std * 1e6:.0f} ppm"
                if clock.drift_determined else "no drift determined")
        notes.append(f"imu.time_offset {values['imu.time_offset']:+.3f} s at the first stamp: "
                     f"gyro heading increments against the positions' course (the course's "
                     f"lead in turns fitted), {len(clock.windows)} windows of 60 s, {what}, "
                     f"windows' RMS about the line {clock.residual:.3f} s; a car's sideslip "
                     f"leaves about 0.05 s: the filter's clock states refine it")
    elif timing.course_source == "velocity" and "imu.time_offset" in values:
        notes.append("imu.time_offset: gyro heading increments against the receiver's "
                     "velocity course (on its validity time)")
    jitter = values.get("imu.stamp_jitter")
    notes.append(f"imu.stamp_jitter {jitter * 1e3:.2f} ms: the IMU intervals' lag-1 against "
                 f"lag-2 autocovariance (stamps taken on receipt or publish)" if jitter else
                 f"imu.stamp_jitter: under {STAMP_JITTER_MIN * 1e3:.1f} ms, the stamps taken "
                 f"as the sample times")
    return notes


#: largest angle (deg) between the vehicle's down axis of the bag's /tf_static mount and
#: that of the level at rest for the tf to be taken (a road's slope at the standstill)
TF_LEVEL_TOLERANCE = 10.0


def _tf_mount(bag, imu_topic, convention, cal: Calibration, mat_bs, mount_missing):
    """The bag's ``/tf_static`` mount where the calibration left the yaw open.

    The bag's ``/tf_static`` mount (what a replay takes when the parameters give none)
    in place of a mounting whose yaw the calibration did not determine, when its down axis
    agrees with the level at rest: ``(mat_bs, mount_missing, notes)``.
    """
    tf = static_mount(bag, imu_topic) if mount_missing else None
    if tf is None:
        return mat_bs, mount_missing, []
    mat_tf = mount_matrix(tf[0], convention)
    where = (f"the bag's /tf_static {tf[1]} -> {tf[2]} "
             f"({_vec(np.degrees(tf[0]), fmt='{:.2f}')} deg)")
    if cal.accel_mean is None:
        return mat_tf, [], [f"imu.mount_rpy: {where}; no standstill for a level, and the "
                            f"mounting yaw not determined here"]
    # the vehicle's down axis in the IMU's axes (row 2 of M, v_vehicle = M v_imu)
    angle = math.degrees(math.acos(float(np.clip(mat_bs[2] @ mat_tf[2], -1.0, 1.0))))
    if angle > TF_LEVEL_TOLERANCE:
        return mat_bs, mount_missing + [(
            "imu.mount_rpy from /tf_static", f"{where} not used: its down axis is "
            f"{angle:.1f} deg from the level at rest (a placeholder or a wrong transform?)")], []
    level = mount_rpy(mat_bs, convention)
    return mat_tf, [], [f"imu.mount_rpy: {where}, the mounting yaw not being determined here "
                        f"(the level at rest gives roll, pitch {math.degrees(level[0]):.2f}, "
                        f"{math.degrees(level[1]):.2f} deg, {angle:.1f} deg from the tf's down "
                        f"axis)"]


#: velocity epochs above ``init.heading_speed`` a bag needs for the auto initialization
HEADING_EPOCHS = 10
#: the heading speed proposed for a slow platform: this many times the receiver's median
#: horizontal velocity sigma (a course sigma of about 0.1 rad), at least HEADING_SPEED_MIN
HEADING_SIGMAS = 10.0
HEADING_SPEED_MIN = 0.5


def _heading_speed(gnss):
    """``init.heading_speed`` for a bag whose GNSS speed rarely reaches the default.

    ``init.heading_speed`` for a bag whose GNSS speed rarely reaches the default (a walk,
    a slow robot): ``(value or None, note or '')``. None keeps the default: the bag has
    HEADING_EPOCHS velocity epochs above it, or no velocities at all.
    """
    vel = gnss.get("vel_n")
    if vel is None or len(vel) == 0:
        return None, ""
    default = config.BY_NAME["init.heading_speed"].default
    speed = np.hypot(vel[:, 0], vel[:, 1])
    if np.count_nonzero(speed > default) >= HEADING_EPOCHS:
        return None, ""
    sigma = np.hypot(gnss["std_vel_ned"][:, 0], gnss["std_vel_ned"][:, 1])
    sigma = float(np.median(sigma[np.isfinite(sigma)])) if np.isfinite(sigma).any() else 0.0
    value = max(math.ceil(HEADING_SIGMAS * sigma * 10.0) / 10.0, HEADING_SPEED_MIN)
    top = float(np.max(speed))
    if value >= default or np.count_nonzero(speed > value) < HEADING_EPOCHS:
        return None, (f"init.heading_speed: the GNSS speed reaches {top:.1f} m/s at most, "
                      f"too slow for a course heading (needs {value:.1f} m/s); the auto "
                      f"initialization will wait: start it from parameters (initial_state.mode)")
    return value, (f"init.heading_speed {value:.1f} m/s: the GNSS speed stays below the "
                   f"default {default:g} m/s (at most {top:.1f} m/s); {HEADING_SIGMAS:g} times "
                   f"the receiver's velocity sigma ({sigma:.3f} m/s)")


def _nothing_determined(cal: Calibration, accel, min_standstill) -> str:
    """Why a calibration found nothing to write, with a hint.

    The hint when the accelerometer's magnitude is not gravity's (a unit given wrong).
    """
    g = float(np.median(np.linalg.norm(accel, axis=1)))
    hint = ""
    if not 5.0 < g < 15.0:
        hint = (f"; the accelerometer reads {g:.3g} m/s^2 at the median, not about 9.8: "
                f"check its unit")
    return (f"nothing to calibrate: no standstill of {min_standstill:g} s or more "
            f"(--min-standstill) and no mounting fit{hint}")


def _is_caveat(note: str) -> bool:
    """A calibration note that qualifies a figure written (rather than one missing)."""
    return note.startswith(("gyro bias:", "accelerometer norm error:"))


def _rounded_zero(vec):
    """A vector (list) with its rounding-level components set to 0.

    The components below 1e-15 of its norm (rotation rounding of exact zeros).
    """
    v = np.asarray(vec, dtype=float)
    return np.where(np.abs(v) < 1e-15 * np.max(np.abs(v), initial=0.0), 0.0, v).tolist()


# ------------------------------------------------------------------------------ residual bias
def _still_masks(cal: Calibration, t):
    return [(t >= a) & (t <= b) for a, b in cal.standstills]


def _gyro_residual_cov(cal: Calibration, still_time, up, lat):
    """Covariance (3, 3) of the gyro bias about its calibration, IMU axes, (rad/s)^2."""
    white = cal.gyro_noise.white if cal.gyro_noise is not None else np.zeros(3)
    spread = np.max(np.abs(cal.gyro_bias_segments - cal.gyro_bias), axis=0)
    drift = cal.gyro_noise.adev[-1] if cal.gyro_noise is not None else np.zeros(3)
    change = np.maximum(spread, drift)
    cov = np.diag(white ** 2 / still_time + change ** 2)
    if lat is None:
        return cov + OMEGA_IE ** 2 * np.eye(3)
    return cov + (OMEGA_IE * math.cos(lat)) ** 2 * (np.eye(3) - np.outer(up, up))


def _accel_residual_cov(cal: Calibration, t, accel, still_time, up, lat):
    """Covariance (3, 3) of the accelerometer bias about its calibration, IMU axes."""
    vrw = cal.accel_noise.white if cal.accel_noise is not None else np.zeros(3)
    vertical = np.array([accel[mk].mean(axis=0) @ up for mk in _still_masks(cal, t)])
    spread = float(np.max(np.abs(vertical - cal.accel_mean @ up)))
    g_model = _G_UNKNOWN_STD if lat is None else _G_MODEL_STD
    var_v = float(up @ np.diag(vrw ** 2) @ up) / still_time + spread ** 2 + g_model ** 2
    var_h = config.GENERIC_MEMS["accel_turn_on_std"] ** 2
    return var_v * np.outer(up, up) + var_h * (np.eye(3) - np.outer(up, up))


def _turn_on_stds(cal: Calibration, t, accel, mat_bs, lat):
    """The turn-on bias sigmas (vehicle FRD) and the rule's text.

    ``imu.gyro_turn_on_std`` and ``imu.accel_turn_on_std`` (vehicle FRD) and the rule's
    text; nothing without a standstill (module docstring).
    """
    if cal.gyro_bias is None:
        return {}, []
    still_time = float(np.sum(cal.standstills[:, 1] - cal.standstills[:, 0]))
    up = cal.accel_mean / np.linalg.norm(cal.accel_mean)
    out = {}
    for name, cov in (("imu.gyro_turn_on_std", _gyro_residual_cov(cal, still_time, up, lat)),
                      ("imu.accel_turn_on_std",
                       _accel_residual_cov(cal, t, accel, still_time, up, lat))):
        out[name] = np.sqrt(np.diag(mat_bs @ cov @ mat_bs.T)).tolist()
    rule = (f"turn-on sigmas: residual after calibration over {still_time:.1f} s at rest "
            "(white noise of the mean, bias change between standstills, Earth rate left in "
            "the gyro bias, gravity model); horizontal accelerometer: the generic default "
            f"{config.GENERIC_MEMS['accel_turn_on_std']} m/s^2 (not observable at one "
            "attitude); valid for this recording's power-on")
    return out, [rule]


# ------------------------------------------------------------------------------ bookkeeping
_NOT_ESTIMATED = (
    ("imu.gyro_rrw, imu.accel_rrw", "bias random walk: not estimated (the recording's "
                                    "standstills are too short); defaults kept"),
    ("imu.gyro_scale, imu.accel_scale", "scale factors: not estimated (needs several "
                                        "attitudes or rates); defaults kept"),
    ("gnss.lever_arm", "antenna lever arm: not estimated; default kept"),
)


def _bookkeeping(cal: Calibration, values: dict, lat):
    """``determined`` (names) and ``not_determined`` ((name, reason)), the mount aside."""
    determined = [k for k in values if k.startswith("imu.") and k != "imu.mount_rpy"]
    if cal.mounting is not None or cal.accel_mean is not None:
        determined.insert(0, "imu.mount_rpy")
    missing = []
    if cal.gyro_bias is None:
        missing.append(("imu.gyro_bias, imu.accel_bias, imu.gyro_arw, imu.accel_vrw",
                        _notes(cal, ("biases",)) or "no standstill"))
    else:
        missing.append(("imu.accel_bias horizontal", _notes(cal, ("accelerometer bias",))))
    for kind, fit, unit in (("gyro", cal.gyro_noise, "deg/s"), ("accel", cal.accel_noise, "ug")):
        if f"imu.{kind}_gm_std" not in values:
            missing.append((f"imu.{kind}_gm_std, imu.{kind}_gm_tau",
                            _instability_reason(cal, kind, fit, unit)))
    if "imu.time_offset" not in values:
        missing.append(("imu.time_offset", _notes(cal, ("time offset",)) or "no estimate"))
    if lat is None:
        missing.append(("latitude", "no fix: Earth rate and local gravity not removed"))
    return determined, missing + list(_NOT_ESTIMATED)


def _instability_reason(cal: Calibration, kind, fit, unit) -> str:
    """Why the bias instability of ``kind`` is not determined.

    With its upper bounds in ``unit`` ('deg/s' or 'ug').
    """
    if fit is None:
        return _notes(cal, (f"{kind} noise",)) or "no Allan deviation"
    axes = "".join(a for a, ok in zip("xyz", fit.bi_determined) if not ok)
    scale, fmt = (1 / _DEG, "{:.2g}") if unit == "deg/s" else (1 / _UG, "{:.0f}")
    bound = _vec(fit.adev[-1] / 0.664 * scale, fmt=fmt)
    return (f"the Allan deviation still falls at the longest tau ({fit.tau[-1]:.1f} s) on "
            f"{axes}; upper bounds {bound} {unit} (IMU axes); defaults kept")


# ------------------------------------------------------------------------------ outputs
def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def write_params_yaml(calibration: BagCalibration, path) -> Path:
    """Write the calibrated parameters as the node's params file.

    Layout ``/**/ins_gnss_fusion: ros__parameters:`` (the node in any namespace) with nested
    keys (``imu: gyro_bias: [...]``), preceded by YAML comments listing what was determined
    and what was not, and why. The
    values are checked with ``config.validate`` first (nothing is written when they fail).
    An existing file at ``path`` is replaced.

    Parameters
    ----------
    calibration : BagCalibration
    path : path-like

    Returns
    -------
    Path
    """
    values = {k: _plain_floats(v) for k, v in calibration.values.items()}
    lines = [f"{config.NODE_NAME} parameters calibrated from {calibration.source or 'a bag'}",
             "(ins-gnss-fusion calibrate); SI units, vehicle FRD, angles rad.",
             "determined: " + ", ".join(calibration.determined), "not determined:"]
    lines += [f"  {name}: {_one_line(reason)}" for name, reason in calibration.not_determined]
    lines += [f"note: {_one_line(n)}" for n in calibration.notes]
    return config.write_params_file(path, values, lines)


def _plain_floats(value):
    """numpy values to plain Python floats/lists (for YAML)."""
    if isinstance(value, (list, tuple, np.ndarray)):
        return [float(x) for x in value]
    if isinstance(value, (np.floating, np.integer)):
        return float(value)
    return value


def _vec(values, scale=1.0, fmt="{:.4g}"):
    return "(" + ", ".join(fmt.format(v * scale) for v in values) + ")"


def calibration_report(calibration: BagCalibration) -> str:
    """A short plain-text summary of a :class:`BagCalibration` (figures with units)."""
    c, v = calibration.calibration, calibration.values
    lines = [f"calibration of {calibration.source or 'the bag'} "
             f"(imu_convention {v.get('imu_convention', 'flu')})"]
    lines += _static_lines(calibration)
    rpy = np.degrees(v["imu.mount_rpy"])
    lines.append(f"imu.mount_rpy: {_vec(rpy, fmt='{:.2f}')} deg (roll, pitch, yaw of the IMU "
                 f"in base_link)" + ("" if c.mounting is None else
                                    f", yaw fit {c.mounting.yaw_fit:.2f}"))
    lines += [f"timing: {_one_line(n)}" for n in calibration.notes
              if n.startswith(("imu.time_", "gnss.vel_time_offset"))]
    if calibration.vehicle is not None:
        lines.append(f"vehicle: {_one_line(calibration.vehicle.note)}")
    lines.append("not determined:")
    lines += [f"  - {name}: {_one_line(reason)}" for name, reason in calibration.not_determined]
    return "\n".join(lines) + "\n"


def _gravity_line(c: Calibration, convention: str) -> str:
    """Where gravity is, in the message's axes, and the level of the IMU's FRD axes."""
    axis = c.gravity_axis
    sign = c.gravity_sign * (FLU_FRD[axis, axis] if convention == "flu" else 1.0)
    g = float(np.linalg.norm(c.accel_mean))
    return (f"gravity: on the messages' {'+' if sign > 0 else '-'}{'xyz'[axis]} axis (reads "
            f"{g / 9.80665:.4f} g at rest: that axis points up); level of the IMU axes read "
            f"as {convention}: roll {math.degrees(c.roll):.2f}, pitch "
            f"{math.degrees(c.pitch):.2f} deg")


def _static_lines(calibration: BagCalibration):
    """Report lines of the standstill figures (empty without a standstill)."""
    c, v = calibration.calibration, calibration.values
    if c.gyro_bias is None:
        return ["no standstill: no bias, level or noise figures"]
    spans = ", ".join(f"{a - calibration.t_first:.1f}-{b - calibration.t_first:.1f}"
                      for a, b in c.standstills)
    total = float(np.sum(c.standstills[:, 1] - c.standstills[:, 0]))
    lines = [f"standstills: {spans} s from the first IMU stamp ({total:.1f} s in all)",
             _gravity_line(c, v.get("imu_convention", "flu")),
             f"imu.gyro_bias: {_vec(v['imu.gyro_bias'], 1 / _DEG)} deg/s (vehicle FRD)",
             f"imu.accel_bias: {_vec(v['imu.accel_bias'])} m/s^2 (vehicle FRD; |f| - g = "
             f"{c.accel_norm_error:+.4f} m/s^2 along the vertical only)"]
    if "imu.gyro_arw" in v:
        lines.append(f"imu.gyro_arw: {_vec(v['imu.gyro_arw'], 1 / _DEG)} deg/s/sqrt(Hz)")
    if "imu.accel_vrw" in v:
        lines.append(f"imu.accel_vrw: {_vec(v['imu.accel_vrw'], 1 / _UG, '{:.0f}')} "
                     "ug/sqrt(Hz)")
    lines.append(f"imu.gyro_turn_on_std: {_vec(v['imu.gyro_turn_on_std'], 1 / _DEG)} deg/s; "
                 f"imu.accel_turn_on_std: {_vec(v['imu.accel_turn_on_std'])} m/s^2")
    return lines


def new_output(path, force):
    """``--out`` as a Path; refused when it exists and not ``force``."""
    from .errors import UsageError
    out = Path(path)
    if out.exists() and not force:
        raise UsageError(f"--out {out}: exists (use --force to overwrite)")
    return out


def calibrate_to_file(bag, out, *, imu_topic=TOPIC_IMU, fix_topic=TOPIC_FIX,
                      vel_topic=TOPIC_VEL, convention="flu", min_standstill=2.0, force=False,
                      look_at_vehicle=True, log=lambda m: None, wheel_topic=TOPIC_WHEEL):
    """The ``calibrate`` command: the bag's calibration written to ``out``.

    Returns the :class:`BagCalibration`; UsageError for what cannot be used.
    """
    from .errors import UsageError
    if not min_standstill > 0:
        raise UsageError("--min-standstill must be positive (s)")
    out = new_output(out, force)
    try:
        cal = calibrate_bag(bag, imu_topic=imu_topic, fix_topic=fix_topic,
                            vel_topic=vel_topic, convention=convention,
                            min_standstill=min_standstill, look_at_vehicle=look_at_vehicle,
                            log=log, wheel_topic=wheel_topic)
    except (BagError, ValueError, OSError) as exc:
        text = str(exc)
        raise UsageError(text if text.startswith(str(bag)) else f"{bag}: {text}") from None
    write_params_yaml(cal, out)
    return cal
