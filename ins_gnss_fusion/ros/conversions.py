"""Every frame, unit and time conversion between ROS messages and the core.

All of them, in one place.

The core works in NED / FRD, radians and float seconds (``ins_gnss_fusion.core``); the ROS
graph uses REP-103 (ENU world, FLU body), REP-105 (``map`` / ``base_link``), REP-145 (IMU
data in the sensor's own axes, FLU by default), degrees in ``NavSatFix`` and
``builtin_interfaces/Time`` stamps. The node converts at the edge with these functions only.

Frames, orientation and the output covariances are pure maths, in
:mod:`ins_gnss_fusion.frames` (its docstring writes the conventions down); they are imported
here under their own names (``flu_frd``, ``map_rotation``, ``pose_covariance``, ...) for the
node, which calls them through this module. What is left here is message <-> array code.

Time
----
:func:`stamp_to_sec` is ``sec + nanosec * 1e-9``; :func:`sec_to_stamp` rounds to the nearest
nanosecond with the carry into ``sec`` (:mod:`ins_gnss_fusion.stamps`). The round trip
``stamp -> s -> stamp`` is exact while a float holds nanoseconds (``|t| < 2**23 s``, about
97 days: GPS time of week, bag-relative time); for Unix-epoch stamps (1.7e9 s) a float
resolves 0.24 us, so the node keeps the original ``(sec, nanosec)`` of each IMU sample to
stamp its outputs.

Input validation
----------------
:func:`imu_sample`, :func:`navsatfix_to_fix`, :func:`twist_to_velocity` return the arrays and
an empty reason, or ``None`` and a short reason string (the keys counted in the node's
diagnostics). Covariance rules: a ``NavSatFix`` with ``COVARIANCE_TYPE_UNKNOWN`` gets the
configured ``gnss.pos_std``; a known type whose matrix is not finite, symmetric and positive
definite (all zero, a negative variance, ...) gets the configured one too and is flagged
``cov_replaced`` (counted as 'bad covariance replaced'); ``DIAGONAL_KNOWN`` uses the
diagonal only. A twist covariance that is all zero means "unknown" (configured
``gnss.vel_std``, not counted); any other non positive definite one is replaced and flagged.
``TwistStamped`` carries no covariance: the configured one is used.
:func:`odometry_pose` checks the local odometry of ``publish_tf: map_to_odom`` (its frame
ids, a finite pose, a unit orientation). :func:`odometry_wheel` takes the wheel speed (and
yaw rate) out of a ``nav_msgs/Odometry`` twist (base_frame FLU): an all-zero twist
covariance means "unknown" (the configured sigmas, not counted); a used variance that is not
finite and positive is replaced by the configured one and flagged.
"""
import math
import struct
from typing import NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import NavSatFix

from .. import frames
from ..data import cdr
from ..frames import cov_enu_ned
# the frame maths the node calls through this module (``cv.map_rotation`` ...); new code
# imports them from ins_gnss_fusion.frames
from ..frames import (  # noqa: F401
    flu_frd,
    map_orientation,
    map_rotation,
    navsat_covariance,
    pose_covariance,
    twist_covariance,
)
from ..stamps import sec_to_sec_nsec
from ..transforms import Transform


# ---------------------------------------------------------------------------------- time
def stamp_to_sec(stamp):
    """``builtin_interfaces/Time`` to float seconds: ``sec + nanosec * 1e-9``."""
    return stamp.sec + stamp.nanosec * 1e-9


def sec_to_stamp(t, out=None):
    """Float seconds to ``builtin_interfaces/Time`` (nearest ns, carry into ``sec``).

    ``out``: an existing Time to fill (returned); a new one otherwise.
    """
    sec, ns = sec_to_sec_nsec(t)
    msg = Time() if out is None else out
    msg.sec = sec
    msg.nanosec = ns
    return msg


# ---------------------------------------------------------------------------------- units
def llh_from_degrees(lat_deg, lon_deg, h):
    """``NavSatFix`` latitude/longitude (deg) and altitude (m) to the core's llh.

    The core's llh is in rad, rad, m.
    """
    return np.array([math.radians(lat_deg), math.radians(lon_deg), float(h)])


def degrees_from_llh(llh):
    """The core's llh (rad, rad, m) to ``(lat_deg, lon_deg, h)`` for a ``NavSatFix``."""
    return math.degrees(llh[0]), math.degrees(llh[1]), float(llh[2])


# ---------------------------------------------------------------------------------- checks
def is_covariance(c):
    """True if ``c`` is a finite, symmetric, positive definite 3 x 3 matrix."""
    c = np.asarray(c, dtype=float)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        return False
    scale = float(np.max(np.abs(c)))
    if scale == 0.0 or np.max(np.abs(c - c.T)) > 1e-9 * scale:
        return False
    try:
        np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        return False
    return True


# ---------------------------------------------------------------------------------- inputs
#: NavSatStatus.STATUS_UNKNOWN (new in Jazzy; spelled out for the older message packages)
STATUS_UNKNOWN = frames.STATUS_UNKNOWN


class FixInput(NamedTuple):
    """A valid NavSatFix: stamp (s and ints), antenna llh (rad), NED covariance (m^2).

    ``status_unknown``: the driver left ``status`` at STATUS_UNKNOWN (-2, Jazzy's default).
    """

    t: float
    llh: np.ndarray
    cov_ned: np.ndarray
    cov_replaced: bool
    status_unknown: bool = False


class VelocityInput(NamedTuple):
    """A valid GNSS velocity: stamp (s), NED velocity (m/s), NED covariance ((m/s)^2)."""

    t: float
    vel_ned: np.ndarray
    cov_ned: np.ndarray
    cov_replaced: bool


def imu_sample(msg, flu=True):
    """``sensor_msgs/Imu`` to ``(t, gyro_frd, accel_frd, reason)``.

    ``gyro_frd``, ``accel_frd`` are tuples (rad/s, m/s^2, body FRD); ``flu`` says the message
    is in FLU (REP-145) rather than FRD. ``reason`` is '' when usable, else 'non-finite
    value' or 'angular velocity not provided' / 'linear acceleration not provided' (REP-145:
    covariance element 0 = -1). Non-finite values are returned as they are with the reason.
    """
    st = msg.header.stamp
    w = msg.angular_velocity
    a = msg.linear_acceleration
    return _sample(st.sec, st.nanosec, (w.x, w.y, w.z), msg.angular_velocity_covariance[0],
                   (a.x, a.y, a.z), msg.linear_acceleration_covariance[0], flu)


def imu_sample_raw(data, flu=True):
    """A serialized ``sensor_msgs/Imu`` (CDR bytes) to imu_sample's tuple, and more.

    ``(t, gyro_frd, accel_frd, reason, (sec, nanosec), frame_id)``: the same numbers as
    :func:`imu_sample` of the message, read from its bytes (:func:`~ins_gnss_fusion.data.cdr.
    imu_fields`) without building the message, which costs more than the filter's step. A
    message that cannot be read gives the reason 'malformed message' and NaN values.
    """
    try:
        sec, nanosec, frame_id, w, w_cov0, a, a_cov0 = cdr.imu_fields(data)
    except (ValueError, struct.error):
        nan3 = (math.nan, math.nan, math.nan)
        return math.nan, nan3, nan3, "malformed message", (0, 0), ""
    return (*_sample(sec, nanosec, w, w_cov0, a, a_cov0, flu), (sec, nanosec), frame_id)


def _sample(sec, nanosec, w, w_cov0, a, a_cov0, flu):
    t = sec + nanosec * 1e-9
    if flu:
        gyro = (w[0], -w[1], -w[2])
        accel = (a[0], -a[1], -a[2])
    else:
        gyro, accel = tuple(w), tuple(a)
    if not math.isfinite(gyro[0] + gyro[1] + gyro[2] + accel[0] + accel[1] + accel[2]):
        return t, gyro, accel, "non-finite value"
    if w_cov0 == -1.0:
        return t, gyro, accel, "angular velocity not provided"
    if a_cov0 == -1.0:
        return t, gyro, accel, "linear acceleration not provided"
    return t, gyro, accel, ""


def navsatfix_to_fix(msg: NavSatFix, default_cov_ned):
    """``sensor_msgs/NavSatFix`` to ``(FixInput or None, reason)``.

    See the module docstring.

    ``default_cov_ned``: the configured 3 x 3 NED covariance (``gnss.pos_std``).
    """
    t = stamp_to_sec(msg.header.stamp)
    status = msg.status.status
    # only STATUS_NO_FIX (-1) says there is no fix; STATUS_UNKNOWN (-2) is used, and counted
    problem = frames.fix_status_problem(status)
    if problem:
        return None, problem
    lat, lon, alt = msg.latitude, msg.longitude, msg.altitude
    if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)):
        return None, "non-finite position"
    if abs(lat) > 90.0 or abs(lon) > 180.0:
        return None, "latitude or longitude out of range"
    kind = msg.position_covariance_type
    replaced = False
    if kind == NavSatFix.COVARIANCE_TYPE_UNKNOWN:
        cov = np.array(default_cov_ned, dtype=float)
    else:
        c = np.array(msg.position_covariance, dtype=float).reshape(3, 3)
        if kind == NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN:
            c = np.diag(np.diag(c))
        if is_covariance(c):
            cov = cov_enu_ned(c)
        else:
            cov = np.array(default_cov_ned, dtype=float)
            replaced = True
    return FixInput(t, llh_from_degrees(lat, lon, alt), cov, replaced,
                    status == STATUS_UNKNOWN), ""


def twist_to_velocity(msg, with_covariance, default_cov_ned):
    """GNSS velocity message (ENU) to ``(VelocityInput or None, reason)``.

    ``with_covariance``: ``geometry_msgs/TwistWithCovarianceStamped`` (True) or
    ``TwistStamped`` (False). ``default_cov_ned``: the configured ``gnss.vel_std`` covariance.
    """
    t = stamp_to_sec(msg.header.stamp)
    lin = msg.twist.twist.linear if with_covariance else msg.twist.linear
    ve, vn, vu = lin.x, lin.y, lin.z
    if not (math.isfinite(ve) and math.isfinite(vn) and math.isfinite(vu)):
        return None, "non-finite velocity"
    replaced = False
    cov = None
    if with_covariance:
        c6 = np.asarray(msg.twist.covariance, dtype=float).reshape(6, 6)
        c = c6[0:3, 0:3]
        if np.any(c != 0.0):
            if is_covariance(c):
                cov = cov_enu_ned(c)
            else:
                replaced = True
    if cov is None:
        cov = np.array(default_cov_ned, dtype=float)
    return VelocityInput(t, np.array([vn, ve, -vu]), cov, replaced), ""


#: largest departure of an odom orientation's norm from 1 that is normalized, not refused
QUAT_NORM_TOLERANCE = 1e-2


def odometry_pose(msg, odom_frame, base_frame):
    """A local odometry's ``nav_msgs/Odometry`` to ``(t, Transform or None, reason)``.

    The pose ``odom_frame -> base_frame`` (:class:`ins_gnss_fusion.transforms.Transform`) of
    a message whose ``header.frame_id`` is ``odom_frame`` and ``child_frame_id`` is
    ``base_frame`` (a leading '/' is ignored, as tf2 does); its orientation normalized. The
    reasons: 'non-finite pose', 'orientation not a unit quaternion (norm x)', 'frame_id ...
    is not odom_frame ...', 'child_frame_id ... is not base_frame ...'.
    """
    t = stamp_to_sec(msg.header.stamp)
    frame, child = msg.header.frame_id.lstrip("/"), msg.child_frame_id.lstrip("/")
    if frame != odom_frame:
        return t, None, f"frame_id '{msg.header.frame_id}' is not odom_frame '{odom_frame}'"
    if child != base_frame:
        return t, None, (f"child_frame_id '{msg.child_frame_id}' is not base_frame "
                         f"'{base_frame}'")
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    pos = np.array([p.x, p.y, p.z])
    quat = np.array([o.x, o.y, o.z, o.w])
    if not (np.isfinite(pos).all() and np.isfinite(quat).all() and math.isfinite(t)):
        return t, None, "non-finite pose"
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        return t, None, f"orientation not a unit quaternion (norm {norm:.3g})"
    return t, Transform(pos, quat / norm), ""


class WheelInput(NamedTuple):
    """A valid wheel odometry sample: stamp, forward speed, yaw rate and sigmas.

    The stamp in s, the forward speed in m/s; ``yaw_rate`` (rad/s) is about the vehicle's *down* axis (the core's FRD; ROS's
    ``angular.z`` negated), None when not asked for; ``speed_std`` (m/s), ``yaw_rate_std``
    (rad/s) from the twist covariance or the configured ones; ``cov_replaced``: a used
    variance was not finite and positive and the configured one was taken.
    """

    t: float
    speed: float
    yaw_rate: float | None
    speed_std: float
    yaw_rate_std: float
    cov_replaced: bool


def _sigma(variance, default):
    """``(sqrt(variance), False)`` when finite and positive, else ``(default, True)``."""
    if math.isfinite(variance) and variance > 0.0:
        return math.sqrt(variance), False
    return default, True


def odometry_wheel(msg, base_frame, with_yaw_rate, speed_std, yaw_rate_std):
    """``nav_msgs/Odometry`` of a wheel odometer to ``(WheelInput or None, reason)``.

    The forward speed is ``twist.twist.linear.x`` and the yaw rate ``twist.twist.angular.z``
    (with ``with_yaw_rate``), both in ``child_frame_id``, which must be ``base_frame`` (a
    leading '/' ignored); variances ``twist.covariance[0]`` and ``[35]`` (module
    docstring), else ``speed_std``, ``yaw_rate_std``. The reasons: 'non-finite speed',
    'non-finite yaw rate', "child_frame_id '...' is not base_frame '...'". The pose and
    ``header.frame_id`` are not used.
    """
    t = stamp_to_sec(msg.header.stamp)
    if msg.child_frame_id.lstrip("/") != base_frame:
        return None, (f"child_frame_id '{msg.child_frame_id}' is not base_frame "
                      f"'{base_frame}'")
    tw = msg.twist.twist
    speed = tw.linear.x
    if not math.isfinite(speed):
        return None, "non-finite speed"
    rate = None
    if with_yaw_rate:
        if not math.isfinite(tw.angular.z):
            return None, "non-finite yaw rate"
        rate = -tw.angular.z                # FLU (about up) -> FRD (about down)
    cov = msg.twist.covariance
    replaced = False
    if any(c != 0.0 for c in cov):
        speed_std, replaced = _sigma(cov[0], speed_std)
        if with_yaw_rate:
            yaw_rate_std, bad = _sigma(cov[35], yaw_rate_std)
            replaced = replaced or bad
    return WheelInput(t, float(speed), rate, float(speed_std), float(yaw_rate_std),
                      replaced), ""
