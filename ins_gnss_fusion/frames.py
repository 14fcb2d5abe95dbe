"""Frames of the core and of ROS, and the maths between them (numpy only, no ROS).

The core works in NED / FRD (``ins_gnss_fusion.core``); the ROS graph and the bags use
REP-103 (ENU world, FLU body) and REP-105 (``map`` / ``base_link``). The node
(``ros.conversions``) and the bag code (``data.bag_write``, ``data.bag_read``,
``data.bag_solution``) convert with these functions only. The derivations of the orientation
and covariance rules below are in docs/notes/frames.md.

Frames and matrices
-------------------
``T = NED_ENU``
    swaps NED and ENU: ``vec_enu = T vec_ned`` and ``vec_ned = T vec_enu`` (T is symmetric,
    its own inverse and a proper rotation: pi about (1, 1, 0)/sqrt 2). Covariances map as
    ``T C T^T``.
``D = FLU_FRD = diag(1, -1, -1)``
    swaps FRD and FLU body axes (pi about x), ``(x, y, z) -> (x, -y, -z)`` both ways.
``N = C_n^n0``
    the local NED frame at the vehicle to the NED frame at the datum: the ``map`` frame is the
    ENU tangent plane *at the datum* (positions from :func:`earth.llh_to_enu`), so the
    orientation and the covariances of the pose are resolved on the datum's axes,
    ``A = T N`` (``N`` differs from I by about 1.6e-4 rad per km from the datum).

Orientation
-----------
The filter's quaternion ``q`` (scalar last, Shuster/Crassidis) has ``A(q) = C_n^b``; read as
a Hamilton quaternion it is the rotation ``C_b^n``. The ROS orientation of ``base_link``
(FLU) in ``map`` (ENU) is the Hamilton quaternion of ``R = A C_b^n D`` (``v_map = R v_flu``).
One point at a time (the node, per message): :func:`map_rotation`, :func:`map_orientation`,
:func:`quat_from_map_orientation`; n points as arrays (the bags):
:func:`map_rotation_matrices`, :func:`enu_flu_quaternion`, :func:`quat_nb_from_enu_flu`.
The two forms agree to rounding.

Covariances of the outputs (from the filter's 21 x 21 ``P``, error state in
``ins_gnss_fusion.core.state``)
-------------------------------------------------------------------------------------------
pose (``Odometry.pose.covariance``, 6 x 6 row-major, ``[x y z rotX rotY rotZ]``, map axes)
    position error ``A dr``; orientation error as a small rotation about the map axes,
    ``eps_map = A C_b^n 2 dq``. With ``J = [[0, A], [2 A C_b^n, 0]]`` on ``[dq, dr]``:
    ``cov = J P[0:6, 0:6] J^T`` (position, orientation and their cross terms), to first
    order. :func:`euler_covariance_from_map_rotation` reads the orientation block back as
    Euler-angle covariances.
twist (``Odometry.twist.covariance``, in ``base_link``)
    linear: ``v_b = C_n^b v_n`` has the error ``C_n^b dv + 2 [v_b x] dq``, mapped FRD ->
    FLU; angular: the published rate is the mean compensated rate over the output period
    ``T_out`` minus the Earth rate (rate of base_link w.r.t. the Earth-fixed map); its error
    is ``-(db_rrw + db_gd) - mean(W_arw)``: the gyro bias covariance plus the white noise
    ``arw^2 / T_out`` (= ``arw^2 * output_rate``).
fix (``NavSatFix.position_covariance``)
    ``T P_rr T^T``: ENU at the fix itself (what the message means), type KNOWN.

Mounting of the IMU
-------------------
``imu.mount_rpy = (roll, pitch, yaw)`` (rad, REP-103 fixed axes X-Y-Z, i.e. ``R = Rz(yaw)
Ry(pitch) Rx(roll)``) is the orientation of the IMU's frame in ``base_link``, as in
``/tf_static``: ``v_base = R v_imu``. It is stated in the convention of the data
(``imu_convention``): with ``flu`` the IMU frame and ``base_link`` are both REP-103 frames
(the tf case), with ``frd`` both are FRD. The core takes FRD vectors: the message vector in
FRD is ``u`` (``D v_msg`` for flu, ``v_msg`` for frd) and the vehicle's FRD vector is
``M u`` with ``M = D R D`` (flu) or ``M = R`` (frd): :func:`mount_matrix`;
:func:`mount_rpy` is its inverse (both live in ``core.attitude``, for the engine).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from .core import earth
from .core.attitude import (dcm_from_quat, euler_rate_matrix, mount_matrix, mount_rpy,
                            quat_from_dcm)
from .core.state import ATT, BG_GM, BG_RW, POS, VEL

__all__ = [
    "NED_ENU", "FLU_FRD", "H_NED_ENU", "H_FLU_FRD",
    "flu_frd", "enu_ned", "cov_enu_ned", "cov_flu_frd",
    "hamilton_mult", "hamilton_conj", "hamilton_matrix",
    "datum_rotation", "map_rotation", "map_orientation", "quat_from_map_orientation",
    "map_rotation_matrices", "enu_flu_quaternion", "quat_nb_from_enu_flu", "rate_wrt_map",
    "pose_covariance", "twist_covariance", "navsat_covariance",
    "euler_covariance_from_map_rotation", "mount_matrix", "mount_rpy",
]

#: NED <-> ENU (its own inverse): ``vec_enu = NED_ENU @ vec_ned``.
NED_ENU = earth.NED_ENU
#: FRD <-> FLU (its own inverse).
FLU_FRD = np.diag([1.0, -1.0, -1.0])

_SQRT_HALF = math.sqrt(0.5)
#: Hamilton quaternions (x, y, z, w) of NED_ENU and of FLU_FRD.
H_NED_ENU = (_SQRT_HALF, _SQRT_HALF, 0.0, 0.0)
H_FLU_FRD = (1.0, 0.0, 0.0, 0.0)


# ---------------------------------------------------------------------------------- vectors
def flu_frd(v):
    """FLU <-> FRD (either way) of one vector: ``(x, y, z) -> (x, -y, -z)``, a tuple.

    For (n, 3) arrays use ``vec @ FLU_FRD``.
    """
    return (v[0], -v[1], -v[2])


def enu_ned(v):
    """ENU <-> NED (either way) of one vector: ``(a, b, c) -> (b, a, -c)``, a tuple.

    For (n, 3) arrays use ``vec @ NED_ENU``.
    """
    return (v[1], v[0], -v[2])


def _as_cov3(cov):
    """``cov`` as (..., 3, 3): 9 row-major values (..., 9) are reshaped."""
    cov = np.asarray(cov, dtype=float)
    return cov.reshape(cov.shape[:-1] + (3, 3)) if cov.shape[-1:] == (9,) else cov


def cov_enu_ned(cov):
    """Covariance ENU <-> NED (either way): ``T C T^T``.

    Parameters
    ----------
    cov : array_like, shape (..., 3, 3) or (..., 9) row-major

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    return NED_ENU @ _as_cov3(cov) @ NED_ENU.T


def cov_flu_frd(cov):
    """Covariance FLU <-> FRD (either way): ``D C D^T``; shapes as :func:`cov_enu_ned`."""
    return FLU_FRD @ _as_cov3(cov) @ FLU_FRD.T


# ---------------------------------------------------------------------------------- quaternions
def hamilton_mult(a, b):
    """Hamilton product ``a (x) b`` of quaternions ``(x, y, z, w)``.

    ``R(a b) = R(a) R(b)``.
    """
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def hamilton_conj(q):
    """Conjugate (the inverse rotation) of a unit Hamilton quaternion ``(x, y, z, w)``."""
    return (-q[0], -q[1], -q[2], q[3])


def hamilton_matrix(q):
    """Rotation matrix ``R`` of the unit Hamilton quaternion ``(x, y, z, w)``.

    ``v' = R v``.
    """
    x, y, z, w = q
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)]])


def _h_ned_to_ecef(lat, lon):
    """Hamilton quaternion of C_n^e (NED at lat, lon to ECEF).

    ``C_n^e = Rz(lon) Ry(-lat - pi/2)``.
    """
    a = 0.5 * lon
    b = 0.5 * (-lat - 0.5 * math.pi)
    sa, ca, sb, cb = math.sin(a), math.cos(a), math.sin(b), math.cos(b)
    # (0, 0, sa, ca) (x) (0, sb, 0, cb)
    return (-sa * sb, ca * sb, sa * cb, ca * cb)


# ---------------------------------------------------------------------------------- one point
def datum_rotation(llh, datum):
    """Hamilton quaternion of ``N = C_n^n0``: local NED at ``llh`` to NED at ``datum``.

    ``datum`` None gives the identity (orientation w.r.t. the local ENU axes).
    """
    if datum is None:
        return (0.0, 0.0, 0.0, 1.0)
    return hamilton_mult(hamilton_conj(_h_ned_to_ecef(datum[0], datum[1])),
                         _h_ned_to_ecef(llh[0], llh[1]))


def map_rotation(llh, datum):
    """Hamilton quaternion and matrix of ``A = T N``.

    ``A`` takes the local NED axes at ``llh`` to the map's ENU axes.
    """
    h = hamilton_mult(H_NED_ENU, datum_rotation(llh, datum))
    return h, hamilton_matrix(h)


def map_orientation(quat_nb, h_map=H_NED_ENU):
    """ROS orientation of base_link (FLU) in map (ENU) from the filter's ``q``.

    The orientation is a Hamilton quaternion ``(x, y, z, w)``. ``quat_nb``: the filter's
    Shuster quaternion of C_n^b (scalar last); ``h_map``: Hamilton quaternion of ``A`` from
    :func:`map_rotation` (default ``T``: map axes = the local ENU).
    Returns ``h(A) (x) q (x) h(D)`` with a non-negative ``w``.
    """
    q = hamilton_mult(hamilton_mult(h_map, (quat_nb[0], quat_nb[1], quat_nb[2], quat_nb[3])),
                      H_FLU_FRD)
    return q if q[3] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def quat_from_map_orientation(q_ros, h_map=H_NED_ENU):
    """Inverse of :func:`map_orientation`: the filter's quaternion of C_n^b.

    The quaternion is scalar last, with the scalar >= 0.
    """
    q = hamilton_mult(hamilton_mult(hamilton_conj(h_map), tuple(q_ros)),
                      hamilton_conj(H_FLU_FRD))
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0.0 else -q


# ---------------------------------------------------------------------------------- n points
def map_rotation_matrices(llh, datum):
    """``A = T N`` with ``N = C_n^n0`` (local NED at each ``llh`` to NED at the datum).

    Parameters
    ----------
    llh : array_like, shape (n, 3) or (3,)
        Latitude, longitude (rad), height (m) of each point.
    datum : array_like, shape (3,), or None
        The map's origin; None: ``N = I`` (the local ENU axes).

    Returns
    -------
    ndarray, shape (n, 3, 3)
    """
    llh = np.atleast_2d(np.asarray(llh, dtype=float))
    if datum is None:
        return np.broadcast_to(NED_ENU, (llh.shape[0], 3, 3))
    mat_n0e = earth.mat_ne(datum[0], datum[1])            # C_e^n0
    mat_ne = earth.mat_ne(llh[:, 0], llh[:, 1])           # C_e^n, (n, 3, 3)
    return NED_ENU @ (mat_n0e @ np.swapaxes(mat_ne, -1, -2))


def _positive_w(quat_xyzw):
    """Hamilton quaternions (n, 4) with the sign that makes ``w >= 0``."""
    return np.where(quat_xyzw[:, 3:4] < 0.0, -quat_xyzw, quat_xyzw)


def enu_flu_quaternion(quat_nb, llh=None, datum=None):
    """ROS orientation ``(x, y, z, w)`` of base_link (FLU) in the map (ENU) from C_n^b.

    ``R = A C_n^b^T D`` with ``A`` from :func:`map_rotation_matrices` at ``llh`` (the
    points' positions; the local ENU axes when ``datum`` is None). Takes ``quat_nb`` of
    shape (n, 4) or (4,) (the core's scalar-last quaternion) and returns a Hamilton
    quaternion with ``w >= 0`` of the same shape.
    """
    quat_nb = np.asarray(quat_nb, dtype=float)
    single = quat_nb.ndim == 1
    quat_rows = np.atleast_2d(quat_nb)
    if len(quat_rows) == 0:
        return np.zeros((0, 4))
    mat_bn = np.swapaxes(dcm_from_quat(quat_rows), -1, -2)
    llh = llh if llh is not None else np.zeros((len(quat_rows), 3))
    mat_map_flu = map_rotation_matrices(llh, datum) @ mat_bn @ FLU_FRD
    quat_ros = _positive_w(Rotation.from_matrix(mat_map_flu).as_quat())
    return quat_ros[0] if single else quat_ros


def quat_nb_from_enu_flu(quat_ros, llh=None, datum=None):
    """Inverse of :func:`enu_flu_quaternion`: the core's quaternion of C_n^b.

    The quaternion is scalar last. ``C_n^b = D R^T A`` with ``R`` the rotation of
    ``quat_ros`` (n, 4) or (4,).
    """
    quat_ros = np.asarray(quat_ros, dtype=float)
    single = quat_ros.ndim == 1
    quat_rows = np.atleast_2d(quat_ros)
    if len(quat_rows) == 0:
        return np.zeros((0, 4))
    mat_map_flu = Rotation.from_quat(quat_rows).as_matrix()
    llh = llh if llh is not None else np.zeros((len(quat_rows), 3))
    mat_nb = FLU_FRD @ np.swapaxes(mat_map_flu, -1, -2) @ map_rotation_matrices(llh, datum)
    quat_nb = quat_from_dcm(mat_nb)
    return quat_nb[0] if single else quat_nb


def rate_wrt_map(t, mat_nb, mat_map):
    """Rate of the body w.r.t. the map, in the body (FRD), by finite differences.

    With ``M = C_b^map = A C_b^n``, ``M_{k+1} = M_k exp([w dt x])``: ``w`` is the rotation
    vector of ``M_lo^T M_hi`` over ``t_hi - t_lo``, central differences inside, one-sided
    at the ends.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Times, s.
    mat_nb : ndarray, shape (n, 3, 3)
        C_n^b at each time.
    mat_map : ndarray, shape (n, 3, 3)
        ``A`` at each time (:func:`map_rotation_matrices`).

    Returns
    -------
    ndarray, shape (n, 3)
        rad/s; zeros for fewer than 2 samples.
    """
    n = len(t)
    if n < 2:
        return np.zeros((n, 3))
    body_in_map = Rotation.from_matrix(mat_map @ np.swapaxes(mat_nb, -1, -2))
    lo = np.r_[0, np.arange(n - 2), n - 2]
    hi = np.r_[1, np.arange(2, n), n - 1]
    rotvec = (body_in_map[lo].inv() * body_in_map[hi]).as_rotvec()
    return rotvec / (t[hi] - t[lo])[:, None]


# ---------------------------------------------------------------------------------- covariances
def pose_covariance(P, quat_nb, mat_map, mat_nb=None):
    """6 x 6 pose covariance ``[x y z rotX rotY rotZ]`` on the map axes.

    ``cov = J P[0:6, 0:6] J^T`` as in the module docstring (the derivation: see
    docs/notes/frames.md, "Covariance of the pose"). ``mat_map`` is ``A`` from
    :func:`map_rotation`; ``mat_nb`` (C_n^b of ``quat_nb``) may be passed when already at hand.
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


#: NavSatStatus: no fix, and Jazzy's default for a driver that never sets the field
STATUS_NO_FIX = -1
STATUS_UNKNOWN = -2


def fix_status_problem(status):
    """Why a NavSatFix of this ``status`` is not a fix to use; '' when it is.

    Only STATUS_NO_FIX (-1) says there is no fix (as robot_localization reads it);
    STATUS_UNKNOWN (-2), left by a driver that never sets the field, is used (the node counts
    it); below -2 is no status at all. The node's edge and the offline reading of a bag both
    decide by this rule.
    """
    if status == STATUS_NO_FIX:
        return "no fix (STATUS_NO_FIX)"
    if status < STATUS_UNKNOWN:
        return f"invalid status {status}"
    return ""


def fix_status_usable(status):
    """:func:`fix_status_problem` of an array of statuses: True where the fix is used."""
    status = np.asarray(status)
    return (status != STATUS_NO_FIX) & (status >= STATUS_UNKNOWN)


def navsat_covariance(P):
    """3 x 3 ENU position covariance (m^2) of the filter's position: ``T P_rr T^T``."""
    c = NED_ENU @ P[POS, POS] @ NED_ENU.T
    return 0.5 * (c + c.T)


def euler_covariance_from_map_rotation(cov_map, mat_nb, mat_map, euler):
    """Euler-angle covariance from that of a small rotation about the map's axes.

    The orientation block of a pose covariance (what :func:`pose_covariance` publishes)
    is mapped to the local NED axes, ``A^T C A``, then to roll, pitch, yaw to first order:
    ``d(euler) = E C_n^b d(theta_n)`` with ``E`` of
    :func:`ins_gnss_fusion.core.attitude.euler_rate_matrix`. Not valid near pitch +-90 deg.

    Parameters
    ----------
    cov_map : ndarray, shape (n, 3, 3)
        Covariance of the rotation about the map axes, rad^2.
    mat_nb : ndarray, shape (n, 3, 3)
        C_n^b.
    mat_map : ndarray, shape (n, 3, 3)
        ``A`` (:func:`map_rotation_matrices`).
    euler : ndarray, shape (n, 3)
        Roll, pitch, yaw of ``mat_nb``, rad.

    Returns
    -------
    ndarray, shape (n, 3, 3)
        rad^2.
    """
    cov_ned = np.swapaxes(mat_map, -1, -2) @ cov_map @ mat_map
    jac = euler_rate_matrix(euler) @ mat_nb                 # d(euler) / d(theta_n)
    return jac @ cov_ned @ np.swapaxes(jac, -1, -2)

