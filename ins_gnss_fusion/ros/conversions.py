"""Every frame, unit and time conversion between ROS messages and the core, in one place.

The core works in NED / FRD, radians and float seconds (``ins_gnss_fusion.core``); the ROS
graph uses REP-103 (ENU world, FLU body), REP-105 (``map`` / ``base_link``), REP-145 (IMU
data in the sensor's own axes, FLU by default), degrees in ``NavSatFix`` and
``builtin_interfaces/Time`` stamps. The node converts at the edge with these functions only.

Frames and matrices
-------------------
``T = earth.NED_ENU``
    swaps NED and ENU: ``vec_enu = T vec_ned`` and ``vec_ned = T vec_enu`` (T is symmetric,
    its own inverse and a proper rotation: pi about (1, 1, 0)/sqrt 2). Covariances map as
    ``T C T^T``.
``D = diag(1, -1, -1)``
    swaps FRD and FLU body axes (pi about x), ``(x, y, z) -> (x, -y, -z)`` both ways.
``N = C_n^n0``
    the local NED frame at the vehicle to the NED frame at the datum: the ``map`` frame is the
    ENU tangent plane *at the datum* (positions from :func:`earth.llh_to_enu`), so the
    orientation and the covariances of the pose are resolved on the datum's axes,
    ``A = T N`` (``N`` differs from I by about 1.6e-4 rad per km from the datum).

Orientation
-----------
The filter's quaternion ``q`` (scalar last, Shuster/Crassidis) has ``A(q) = C_n^b``. A
Shuster quaternion with ``A(q) = M`` has the same four components as the Hamilton
quaternion ``(x, y, z, w)`` of the rotation ``M^T``; so ``q`` read as a Hamilton quaternion
*is* the rotation ``C_b^n``. The ROS orientation of ``base_link`` (FLU) in ``map`` (ENU) is
the Hamilton quaternion of ``R = A C_b^n D`` (``v_map = R v_flu``), computed as the product
``h(A) (x) q (x) h(D)`` of Hamilton quaternions, ``h(D) = (1, 0, 0, 0)``,
``h(T) = (1/sqrt 2, 1/sqrt 2, 0, 0)``.

Covariances of the outputs (from the filter's 21 x 21 ``P``, error state in
``ins_gnss_fusion.core.state``)
-------------------------------------------------------------------------------------------
pose (``Odometry.pose.covariance``, 6 x 6 row-major, ``[x y z rotX rotY rotZ]``, map axes)
    position error ``A dr``; orientation error as a small rotation about the map axes: the
    filter's ``C_n^b = (I - 2 [dq x]) Chat_n^b`` gives ``C_b^n = (I + [eps_n x]) Chat_b^n``
    with ``eps_n = Chat_b^n (2 dq)``, so ``eps_map = A C_b^n 2 dq``. With
    ``J = [[0, A], [2 A C_b^n, 0]]`` on ``[dq, dr]``: ``cov = J P[0:6, 0:6] J^T`` (position,
    orientation and their cross terms). Left out: a position error also turns the local level
    frame, by 1/R = 1.6e-7 rad per metre.
twist (``Odometry.twist.covariance``, in ``base_link``)
    linear: ``v_b = C_n^b v_n`` has the error ``C_n^b dv + 2 [v_b x] dq`` (the attitude term
    matters at speed: 0.15 m/s sideways at 15 m/s and 0.01 rad of heading sigma), mapped FRD ->
    FLU; angular: the published rate is the mean compensated rate over the output period
    ``T_out`` minus the Earth rate (rate of base_link w.r.t. the Earth-fixed map); its error
    is ``-(db_rrw + db_gd) - mean(W_arw)``: the gyro bias covariance plus the white noise
    ``arw^2 / T_out`` (= ``arw^2 * output_rate``).
fix (``NavSatFix.position_covariance``)
    ``T P_rr T^T``: ENU at the fix itself (what the message means), type KNOWN.

Time
----
:func:`stamp_to_sec` is ``sec + nanosec * 1e-9``; :func:`sec_to_stamp` rounds to the nearest
nanosecond with the carry into ``sec``. The round trip ``stamp -> s -> stamp`` is exact while
a float holds nanoseconds (``|t| < 2**23 s``, about 97 days: GPS time of week, bag-relative
time); for Unix-epoch stamps (1.7e9 s) a float resolves 0.24 us, so the node keeps the
original ``(sec, nanosec)`` of each IMU sample to stamp its outputs.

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
"""
import math
from typing import NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import NavSatFix, NavSatStatus

from ..core import earth
from ..core.attitude import dcm_from_quat
from ..core.state import ATT, BG_GM, BG_RW, POS, VEL

#: NED <-> ENU (its own inverse): ``vec_enu = NED_ENU @ vec_ned``.
NED_ENU = earth.NED_ENU
#: FRD <-> FLU (its own inverse).
FLU_FRD = np.diag([1.0, -1.0, -1.0])

_S = math.sqrt(0.5)
#: Hamilton quaternions (x, y, z, w) of NED_ENU and of FLU_FRD.
H_NED_ENU = (_S, _S, 0.0, 0.0)
H_FLU_FRD = (1.0, 0.0, 0.0, 0.0)
_NS = 1_000_000_000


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


def sec_to_sec_nsec(t):
    """Float seconds to ``(sec, nanosec)`` integers, ``0 <= nanosec < 1e9``."""
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"cannot convert a non-finite time {t!r} to a stamp")
    sec = math.floor(t)
    ns = int(round((t - sec) * 1e9))
    if ns >= _NS:
        sec += 1
        ns -= _NS
    return int(sec), ns


# ---------------------------------------------------------------------------------- vectors
def flu_frd(v):
    """FLU <-> FRD (either way): ``(x, y, z) -> (x, -y, -z)``, a tuple."""
    return (v[0], -v[1], -v[2])


def enu_ned(v):
    """ENU <-> NED (either way): ``(a, b, c) -> (b, a, -c)``, a tuple."""
    return (v[1], v[0], -v[2])


def cov_enu_ned(c):
    """3 x 3 covariance ENU <-> NED (either way): ``T C T^T``."""
    c = np.asarray(c, dtype=float).reshape(3, 3)
    return NED_ENU @ c @ NED_ENU.T


def cov_flu_frd(c):
    """3 x 3 covariance FLU <-> FRD (either way): ``D C D^T``."""
    c = np.asarray(c, dtype=float).reshape(3, 3)
    return FLU_FRD @ c @ FLU_FRD.T


def llh_from_degrees(lat_deg, lon_deg, h):
    """``NavSatFix`` latitude/longitude (deg) and altitude (m) to the core's llh (rad, rad, m)."""
    return np.array([math.radians(lat_deg), math.radians(lon_deg), float(h)])


def degrees_from_llh(llh):
    """The core's llh (rad, rad, m) to ``(lat_deg, lon_deg, h)`` for a ``NavSatFix``."""
    return math.degrees(llh[0]), math.degrees(llh[1]), float(llh[2])


# ---------------------------------------------------------------------------------- quaternions
def hamilton_mult(a, b):
    """Hamilton product ``a (x) b`` of quaternions ``(x, y, z, w)``: ``R(a b) = R(a) R(b)``."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def hamilton_conj(q):
    return (-q[0], -q[1], -q[2], q[3])


def hamilton_matrix(q):
    """Rotation matrix ``R`` (``v' = R v``) of the unit Hamilton quaternion ``(x, y, z, w)``."""
    x, y, z, w = q
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)]])


def _h_ned_to_ecef(lat, lon):
    """Hamilton quaternion of C_n^e = Rz(lon) Ry(-lat - pi/2) (NED at lat, lon to ECEF)."""
    a = 0.5 * lon
    b = 0.5 * (-lat - 0.5 * math.pi)
    sa, ca, sb, cb = math.sin(a), math.cos(a), math.sin(b), math.cos(b)
    # (0, 0, sa, ca) (x) (0, sb, 0, cb)
    return (-sa * sb, ca * sb, sa * cb, ca * cb)


def datum_rotation(llh, datum):
    """Hamilton quaternion of ``N = C_n^n0``: local NED at ``llh`` to NED at ``datum``.

    ``datum`` None gives the identity (orientation w.r.t. the local ENU axes).
    """
    if datum is None:
        return (0.0, 0.0, 0.0, 1.0)
    return hamilton_mult(hamilton_conj(_h_ned_to_ecef(datum[0], datum[1])),
                         _h_ned_to_ecef(llh[0], llh[1]))


def map_rotation(llh, datum):
    """Hamilton quaternion and matrix of ``A = T N`` (local NED at ``llh`` -> map ENU axes)."""
    h = hamilton_mult(H_NED_ENU, datum_rotation(llh, datum))
    return h, hamilton_matrix(h)


def map_orientation(quat_nb, h_map=H_NED_ENU):
    """ROS orientation ``(x, y, z, w)`` of base_link (FLU) in map (ENU) from the filter's ``q``.

    ``quat_nb``: the filter's Shuster quaternion of C_n^b (scalar last); ``h_map``: Hamilton
    quaternion of ``A`` from :func:`map_rotation` (default ``T``: map axes = the local ENU).
    Returns ``h(A) (x) q (x) h(D)`` with a non-negative ``w``.
    """
    q = hamilton_mult(hamilton_mult(h_map, (quat_nb[0], quat_nb[1], quat_nb[2], quat_nb[3])),
                      H_FLU_FRD)
    return q if q[3] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def quat_from_map_orientation(q_ros, h_map=H_NED_ENU):
    """Inverse of :func:`map_orientation`: the filter's quaternion of C_n^b (scalar >= 0)."""
    q = hamilton_mult(hamilton_mult(hamilton_conj(h_map), tuple(q_ros)),
                      hamilton_conj(H_FLU_FRD))
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0.0 else -q


# ---------------------------------------------------------------------------------- covariances
def pose_covariance(P, quat_nb, mat_map, mat_nb=None):
    """6 x 6 pose covariance ``[x y z rotX rotY rotZ]`` on the map axes (see module docstring).

    ``mat_map`` is ``A`` from :func:`map_rotation`; ``mat_nb`` (C_n^b of ``quat_nb``) may be
    passed when already at hand.
    """
    if mat_nb is None:
        mat_nb = dcm_from_quat(np.asarray(quat_nb, dtype=float))
    mat_bn = mat_nb.T
    J = np.zeros((6, 6))
    J[0:3, 3:6] = mat_map
    J[3:6, 0:3] = 2.0 * (mat_map @ mat_bn)
    p6 = P[0:6, 0:6]   # [dq, dr]
    cov = J @ p6 @ J.T
    return 0.5 * (cov + cov.T)


#: indices of [dq, dv, b_rrw, b_gd] in the 21-state error vector
_TWIST_IDX = np.r_[np.arange(21)[ATT], np.arange(21)[VEL], np.arange(21)[BG_RW],
                   np.arange(21)[BG_GM]]
_TWIST_IX = np.ix_(_TWIST_IDX, _TWIST_IDX)


def twist_covariance(P, quat_nb, vel_b_frd, arw, period, mat_nb=None):
    """6 x 6 twist covariance in base_link (FLU): ``[vx vy vz wx wy wz]``.

    ``vel_b_frd``: the body velocity ``C_n^b v_n`` (FRD); ``arw``: (3,) gyro white noise
    density (rad/s/sqrt(Hz)); ``period``: the time the published rate is averaged over (s);
    ``mat_nb``: C_n^b of ``quat_nb``, when already at hand.
    """
    if mat_nb is None:
        mat_nb = dcm_from_quat(np.asarray(quat_nb, dtype=float))
    vx, vy, vz = vel_b_frd
    J = np.zeros((6, 12))
    J[0:3, 0:3] = 2.0 * np.array([[0.0, -vz, vy], [vz, 0.0, -vx], [-vy, vx, 0.0]])
    J[0:3, 3:6] = mat_nb
    J[3:6, 6:9] = -np.eye(3)
    J[3:6, 9:12] = -np.eye(3)
    J[0:3] = FLU_FRD @ J[0:3]
    J[3:6] = FLU_FRD @ J[3:6]
    sub = P[_TWIST_IX]
    cov = J @ sub @ J.T
    if period > 0.0:
        noise = np.square(np.asarray(arw, dtype=float)) / period
        cov[3:6, 3:6] += np.diag(noise)    # D diag D^T = diag
    return 0.5 * (cov + cov.T)


def navsat_covariance(P):
    """3 x 3 ENU position covariance (m^2) of the filter's position: ``T P_rr T^T``."""
    c = NED_ENU @ P[POS, POS] @ NED_ENU.T
    return 0.5 * (c + c.T)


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
class FixInput(NamedTuple):
    """A valid NavSatFix: stamp (s and ints), antenna llh (rad), NED covariance (m^2)."""

    t: float
    llh: np.ndarray
    cov_ned: np.ndarray
    cov_replaced: bool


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
    t = st.sec + st.nanosec * 1e-9
    w = msg.angular_velocity
    a = msg.linear_acceleration
    if flu:
        gyro = (w.x, -w.y, -w.z)
        accel = (a.x, -a.y, -a.z)
    else:
        gyro = (w.x, w.y, w.z)
        accel = (a.x, a.y, a.z)
    if not math.isfinite(gyro[0] + gyro[1] + gyro[2] + accel[0] + accel[1] + accel[2]):
        return t, gyro, accel, "non-finite value"
    if msg.angular_velocity_covariance[0] == -1.0:
        return t, gyro, accel, "angular velocity not provided"
    if msg.linear_acceleration_covariance[0] == -1.0:
        return t, gyro, accel, "linear acceleration not provided"
    return t, gyro, accel, ""


def navsatfix_to_fix(msg: NavSatFix, default_cov_ned):
    """``sensor_msgs/NavSatFix`` to ``(FixInput or None, reason)``; see the module docstring.

    ``default_cov_ned``: the configured 3 x 3 NED covariance (``gnss.pos_std``).
    """
    t = stamp_to_sec(msg.header.stamp)
    if msg.status.status < NavSatStatus.STATUS_FIX:
        return None, "no fix (status < 0)"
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
    return FixInput(t, llh_from_degrees(lat, lon, alt), cov, replaced), ""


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
