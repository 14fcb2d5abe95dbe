"""Measurements as objects: each kind gives ``(z, H, R)`` at a navigation state.

Each kind knows its name, its degrees of freedom, how to validate itself and how to give
``(z, H, R)`` at a navigation state. ``z`` is the innovation (measured minus predicted; the
paper's ``dZ`` of eq. (15)), ``H`` its 21-column Jacobian w.r.t. the error state and ``R`` its
covariance. An estimator stacks the measurements of one stamp in the order of :data:`KINDS`
and gates each kind by its own degrees of freedom. Adding a kind is one class with ``kind``,
``dof``, ``validate`` and ``matrices`` plus ``@register`` (see docs/notes/core.md, "Adding a
kind"); ``innovations`` (``z`` at many states at once, for the sigma-point filter) is
optional.

GNSS models, with the lever arm. Antenna position: ``r_ant = r + C_b^n l_b``; with
``C_b^n = Chat_b^n (I + 2 [dq x])``, ``d(C_b^n l_b) = -2 Chat_b^n [l_b x] dq``.
Antenna velocity: ``v_ant = v + C_b^n (omega_nb^b x l_b)``, ``omega_nb^b = omega_ib^b -
C_n^b omega_in^n``; a gyro bias error ``db`` changes the compensated rate by ``-S_g^-1 db``.
Positions are compared in metres north, east, down.
"""
import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from scipy.linalg.lapack import dpotrf

from . import earth
from .attitude import cross3, skew
from .state import ATT, BG_GM, BG_RW, N_STATES, POS, TIME_OFFSET, VEL

#: heights beyond this are refused as implausible (m)
MAX_HEIGHT = 1e5
_I3 = np.eye(3)
_I3.flags.writeable = False


def antenna_llh(llh, mat_nb, lever_arm_b):
    """Geodetic position of the antenna at ``lever_arm_b`` (body, m) from the IMU's.

    The IMU is at ``llh``: ``llh`` (3,) with ``mat_nb`` (3, 3), or n points, (n, 3) with
    (n, 3, 3).
    """
    llh = np.asarray(llh, dtype=float)
    d = mat_nb @ np.asarray(lever_arm_b, dtype=float)
    lat, h = llh[..., 0], llh[..., 2]
    m, n = earth.radii(lat)
    return np.stack([lat + d[..., 0] / (m + h),
                     llh[..., 1] + d[..., 1] / ((n + h) * np.cos(lat)),
                     h - d[..., 2]], axis=-1)


def antenna_velocity(vel_n, mat_nb, omega_nb_b, lever_arm_b):
    """NED velocity of the antenna (m/s)."""
    return vel_n + mat_nb @ cross3(omega_nb_b, lever_arm_b)


def gnss_position(llh_meas, llh, mat_nb, lever_arm_b, cov_ned):
    """Position innovation (m, NED), H (3 x 21), R (3 x 3) for one fix."""
    z = earth.llh_delta_to_ned(np.asarray(llh_meas, dtype=float),
                               antenna_llh(llh, mat_nb, lever_arm_b))
    H = np.zeros((3, N_STATES))
    H[:, ATT] = -2.0 * mat_nb @ skew(lever_arm_b)
    H[:, POS] = _I3
    return z, H, np.asarray(cov_ned, dtype=float)


def gnss_velocity(vel_meas, vel_n, mat_nb, omega_nb_b, lever_arm_b, cov_ned,
                  gyro_scale_inv=np.eye(3), omega_in_b=np.zeros(3)):
    """Velocity innovation (m/s, NED), H (3 x 21), R (3 x 3) for one fix.

    ``omega_in_b`` is C_n^b omega_in^n: an attitude error also rotates it, which changes
    ``omega_nb^b`` by ``-2 [omega_in_b x] dq``.
    """
    lever_rate = cross3(omega_nb_b, lever_arm_b)
    z = np.asarray(vel_meas, dtype=float) - (vel_n + mat_nb @ lever_rate)
    H = np.zeros((3, N_STATES))
    sl = skew(lever_arm_b)
    H[:, ATT] = -2.0 * mat_nb @ (skew(lever_rate) - sl @ skew(omega_in_b))
    H[:, VEL] = _I3
    hb = mat_nb @ sl @ gyro_scale_inv
    H[:, BG_RW] = hb
    H[:, BG_GM] = hb
    return z, H, np.asarray(cov_ned, dtype=float)


@dataclass(frozen=True)
class Linearization:
    """The navigation state a measurement is linearized at.

    ``mat_nb`` C_b^n, ``llh`` (rad, rad, m), ``vel_n`` NED m/s, ``omega_ib_b`` the compensated
    rate of the last IMU interval (rad/s), ``gyro_scale_inv`` ``(I + S_g)^-1``, ``gyro_bias``
    the total gyro bias estimate (rad/s, FRD), ``accel_n`` the NED acceleration of the last
    covariance interval (m/s^2), ``wheel_scale`` the odometer's scale factor estimate (-).
    """

    mat_nb: np.ndarray
    llh: np.ndarray
    vel_n: np.ndarray
    omega_ib_b: np.ndarray
    gyro_scale_inv: np.ndarray
    gyro_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_n: np.ndarray = field(default_factory=lambda: np.zeros(3))
    wheel_scale: float = 0.0


@dataclass(frozen=True)
class LinearizationPoints:
    """Navigation states at n points, as :class:`Linearization` with a first axis of n.

    The first axis is on each field but ``gyro_scale_inv`` and ``wheel_scale`` (shared):
    ``mat_nb`` (n, 3, 3), ``llh``, ``vel_n``, ``omega_ib_b``, ``gyro_bias`` (n, 3). The
    sigma-point filter evaluates every measurement's innovation at such a set
    (:meth:`Measurement.innovations`).
    """

    mat_nb: np.ndarray
    llh: np.ndarray
    vel_n: np.ndarray
    omega_ib_b: np.ndarray
    gyro_scale_inv: np.ndarray
    gyro_bias: np.ndarray
    wheel_scale: float = 0.0

    def __len__(self):
        return self.llh.shape[0]

    def point(self, i):
        """Point ``i`` as a :class:`Linearization`."""
        return Linearization(self.mat_nb[i], self.llh[i], self.vel_n[i], self.omega_ib_b[i],
                             self.gyro_scale_inv, self.gyro_bias[i],
                             wheel_scale=self.wheel_scale)


def omega_in_b(lin):
    """``C^T omega_in^n``: the navigation frame's rate in the body (rad/s)."""
    llh, vel = lin.llh, lin.vel_n
    return lin.mat_nb.T @ (earth.rate_ie_n(llh[0]) + earth.rate_en_n(llh[0], llh[2], vel))


def _point_velocity_parts(lin, lever_b):
    """``(C^T v_n, C^T omega_in^n or None, v_b)`` of :func:`point_velocity_b`.

    ``C^T omega_in^n`` is None without a lever arm (it is not needed then).
    """
    v_rot = lin.mat_nb.T @ lin.vel_n
    if not np.any(lever_b):
        return v_rot, None, v_rot
    w_in_b = omega_in_b(lin)
    return v_rot, w_in_b, v_rot + cross3(np.asarray(lin.omega_ib_b, dtype=float) - w_in_b,
                                         lever_b)


def point_velocity(lin, lever_b):
    """The body-frame velocity ``v_b`` (m/s) of the point at ``lever_b`` (body, m)."""
    return _point_velocity_parts(lin, lever_b)[2]


def point_velocity_b(lin, lever_b):
    """The body-frame velocity of the point at ``lever_b`` (body, m) and its Jacobian.

    ``v_b = C^T v_n + omega_nb^b x l_b`` (m/s) and ``H`` (3 x 21) w.r.t. the error state:
    ``2 [(C^T v_n) x] + 2 [l_b x] [(C^T omega_in^n) x]`` on attitude, ``C^T`` on velocity,
    ``[l_b x] (I + S_g)^-1`` on both gyro bias states.
    """
    v_rot, w_in_b, v_b = _point_velocity_parts(lin, lever_b)
    H = np.zeros((3, N_STATES))
    H[:, ATT] = 2.0 * skew(v_rot)
    H[:, VEL] = lin.mat_nb.T
    if w_in_b is not None:
        sl = skew(lever_b)
        H[:, ATT] += 2.0 * sl @ skew(w_in_b)
        H[:, BG_RW] = H[:, BG_GM] = sl @ lin.gyro_scale_inv
    return v_b, H


#: the registered measurement kinds by name, in stacking order
KINDS = {}


def register(cls):
    """Class decorator: make a measurement kind known (stacking order, diagnostics)."""
    if cls.kind in KINDS:
        raise ValueError(f"measurement kind {cls.kind!r} registered twice")
    cls.order = len(KINDS)
    KINDS[cls.kind] = cls
    return cls


class Measurement:
    """Base of the measurement kinds: a stamp ``t`` (s) and the kind's own data."""

    kind: ClassVar[str] = ""
    dof: ClassVar[int] = 0
    order: ClassVar[int] = -1
    #: the error states the kind measures directly (same size as ``z``), or None: they are
    #: inflated when a gate that refused the kind for too long lets it in again
    states: ClassVar[slice | None] = None
    #: the states whose errors integrate into ``states`` (a position's velocity): inflated
    #: too by the recovery, by the innovation over the time without an update
    rate_states: ClassVar[slice | None] = None
    #: whether the gate's recovery may force the kind in after a streak of rejections
    #: (True for the sensors that anchor the solution and for the ZUPT; False for the ZARU
    #: and the NHC)
    recover: ClassVar[bool] = True
    #: whether the first refusal after ``gate_reset_time`` without an applied update forces
    #: the kind in at once (back after an outage: the INS drifted, re-anchor on it); False:
    #: only a run of refusals that long does, once (a ZUPT, whose first refusals at the
    #: start of a standstill may be the end of a smooth deceleration)
    reanchor: ClassVar[bool] = True
    #: whether the sensor itself can jump (a position fix: multipath, a wrong ambiguity, a
    #: new datum): a step of its innovation is then held off as a jump (EKF gate). A
    #: velocity's step is the INS's (bad IMU samples), so it is not
    can_jump: ClassVar[bool] = False
    #: for a kind that can jump: the kind of the same sensor's rate (a GNSS velocity for a
    #: GNSS position), with ``vel_n`` (m/s NED) and ``cov_ned``, against which the jump test
    #: holds the step between two of its fixes (the receiver against itself), or None
    rate_witness: ClassVar[str | None] = None
    #: whether the gate scales the kind's covariance by its running NIS (a sensor whose
    #: stated noise may be too small: the GNSS kinds), :mod:`~.gate`
    adapts: ClassVar[bool] = False
    t: float

    def validate(self) -> str:
        """'' when usable, else the reason it is refused."""
        raise NotImplementedError

    def matrices(self, lin: Linearization):
        """``(z, H, R)`` at ``lin``: (dof,), (dof, 21), (dof, dof)."""
        raise NotImplementedError

    def extra_columns(self, lin: Linearization) -> dict:
        """The columns of ``H`` of the optional states the kind depends on, at ``lin``.

        A dict name -> (dof,) array (:mod:`~.state`). None by default.
        """
        return {}

    def innovations(self, points: LinearizationPoints):
        """``z`` at each of the n points, (dof, n): the first element of :meth:`matrices`.

        A kind may give it without its Jacobian and for all points at once (the GNSS kinds
        do; the sigma-point filter asks for it at up to 36 points per update).
        """
        return np.column_stack([self.matrices(points.point(i))[0]
                                for i in range(len(points))])


def covariance_problem(cov, dof, what):
    """'' when ``cov`` is a finite positive definite dof x dof matrix, else the reason."""
    if cov is None:
        return f"{what} covariance not positive definite"
    c = np.asarray(cov, dtype=float)
    if c.shape != (dof, dof) or not np.isfinite(c).all():
        return f"{what} covariance not positive definite"
    # LAPACK's Cholesky factorization itself (info > 0: not positive definite): every
    # measurement is validated, and np.linalg.cholesky's wrapping costs several times more
    _, info = dpotrf(0.5 * (c + c.T), lower=True)
    return "" if info == 0 else f"{what} covariance not positive definite"


def _finite3(v):
    v = np.asarray(v, dtype=float)
    return v.shape == (3,) and bool(np.isfinite(v).all())


def _stamp_and_vector_problem(t, vec, what):
    """'' or the reason: a non-finite stamp, or ``vec`` not three finite numbers."""
    if not math.isfinite(t):
        return "non-finite stamp"
    return "" if _finite3(vec) else f"non-finite {what}"


@register
@dataclass(frozen=True)
class GnssPosition(Measurement):
    """Antenna position fix: ``llh`` (rad, rad, m), ``cov_ned`` 3 x 3 (m^2, NED)."""

    kind: ClassVar[str] = "gnss_pos"
    dof: ClassVar[int] = 3
    adapts: ClassVar[bool] = True
    states: ClassVar[slice] = POS
    rate_states: ClassVar[slice] = VEL
    can_jump: ClassVar[bool] = True
    rate_witness: ClassVar[str] = "gnss_vel"
    t: float
    llh: np.ndarray
    cov_ned: np.ndarray
    lever_arm_b: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def validate(self):
        problem = _stamp_and_vector_problem(self.t, self.llh, "position")
        if problem:
            return problem
        lat, lon, h = (float(v) for v in self.llh)
        if abs(lat) > math.pi / 2 or abs(lon) > math.pi:
            return "latitude or longitude out of range"
        if abs(h) > MAX_HEIGHT:
            return "height out of range"
        return covariance_problem(self.cov_ned, 3, "position")

    def matrices(self, lin):
        return gnss_position(self.llh, lin.llh, lin.mat_nb, self.lever_arm_b, self.cov_ned)

    def extra_columns(self, lin):
        # a fix of GNSS time t_g applied at filter time t_g - offset: an offset error e
        # leaves the state e later than the fix, the antenna -v e from it
        return {TIME_OFFSET: -_antenna_velocity_at(lin, self.lever_arm_b)}

    def innovations(self, points):
        antenna = antenna_llh(points.llh, points.mat_nb, self.lever_arm_b)
        return earth.llh_delta_to_ned(np.asarray(self.llh, dtype=float)[None, :], antenna).T


@register
@dataclass(frozen=True)
class GnssVelocity(Measurement):
    """Antenna NED velocity ``vel_n`` (m/s), ``cov_ned`` 3 x 3 ((m/s)^2)."""

    kind: ClassVar[str] = "gnss_vel"
    dof: ClassVar[int] = 3
    adapts: ClassVar[bool] = True
    states: ClassVar[slice] = VEL
    t: float
    vel_n: np.ndarray
    cov_ned: np.ndarray
    lever_arm_b: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def validate(self):
        return (_stamp_and_vector_problem(self.t, self.vel_n, "velocity")
                or covariance_problem(self.cov_ned, 3, "velocity"))

    def matrices(self, lin):
        llh, vel = lin.llh, lin.vel_n
        w_in = earth.rate_ie_n(llh[0]) + earth.rate_en_n(llh[0], llh[2], vel)
        w_in_b = lin.mat_nb.T @ w_in
        omega_nb = lin.omega_ib_b - w_in_b
        return gnss_velocity(self.vel_n, vel, lin.mat_nb, omega_nb, self.lever_arm_b,
                             self.cov_ned, lin.gyro_scale_inv, w_in_b)

    def extra_columns(self, lin):
        return {TIME_OFFSET: -np.asarray(lin.accel_n, dtype=float)}

    def innovations(self, points):
        llh, vel, c = points.llh, points.vel_n, points.mat_nb
        w_in = earth.rate_ie_n(llh[:, 0]) + earth.rate_en_n(llh[:, 0], llh[:, 2], vel)
        w_in_b = np.einsum("nji,nj->ni", c, w_in)                          # C^T w_in
        lever_rate = np.cross(points.omega_ib_b - w_in_b,
                              np.asarray(self.lever_arm_b, dtype=float))
        antenna = vel + np.einsum("nij,nj->ni", c, lever_rate)
        return (np.asarray(self.vel_n, dtype=float)[None, :] - antenna).T


def _antenna_velocity_at(lin, lever_arm_b):
    """The NED velocity of the antenna at ``lever_arm_b`` at the state ``lin``."""
    llh, vel = lin.llh, lin.vel_n
    w_in = earth.rate_ie_n(llh[0]) + earth.rate_en_n(llh[0], llh[2], vel)
    omega_nb = lin.omega_ib_b - lin.mat_nb.T @ w_in
    return antenna_velocity(vel, lin.mat_nb, omega_nb, lever_arm_b)
