"""The error-state sigma-point (cubature) filter: the filter with cubature parts.

The paper's next step: the error-state filter of :mod:`~.error_state` with cubature parts,
beside the EKF's Jacobian ones. Same 21 error states (:mod:`~ins_gnss_fusion.core.state`),
same nominal state, same measurement kinds, same per-kind chi-square gate and gate recovery,
same closed loop; what differs is how the error covariance goes through the nonlinear models.
The treatment in full, and why it is so: see docs/notes/core.md, "ins_gnss_fusion.core.ukf".

The sigma points
    The spherical-radial cubature rule (Arasaratnam and Haykin 2009): ``2 n`` points
    ``+-sqrt(n) s_j``, ``s_j`` the columns of a square root of the covariance (Cholesky),
    equal weights ``1 / 2n`` (:func:`cubature_points`). An error point ``dx`` is a navigation
    state by the closed loop's own injection (:func:`retract`); the error of a state is the
    inverse map (:func:`local_errors`). Points farther than ``|dq| = 1`` (an attitude sigma
    above about 25 deg) are clipped to a half turn.
Time propagation
    The nominal state by :func:`~.mechanization.step` at the IMU rate, as the EKF's. The
    covariance every ``cov_interval`` (the EKF's rule, and always up to an update): the error
    points drawn at the start of the interval are carried over it by
    :func:`~.mechanization.step_points` with the interval's mean compensated rate and specific
    force (:class:`CubaturePropagation`); with ``cov_interval = 0`` the points go through every
    IMU sample. The new covariance is the second moment of the propagated errors about the
    nominal plus the process noise.
Process noise
    Additive: the EKF's own ``Qd`` (:func:`~.ekf.discretize`), so that both filters have one
    ``Q`` and a comparison of the two is a comparison of their treatment of the state
    nonlinearity.
Measurement update
    Each kind's own model is evaluated at sigma points drawn over the coordinates its
    Jacobian at the nominal touches (:class:`CubatureModel`); the statistically linearized
    ``(z, H, R')`` goes through the filter's update as the EKF's Jacobian does.
Record
    With ``record`` a :class:`~.estimator.StepRecord` per covariance step as the EKF's, with
    ``phi`` the statistical linearization of the propagation (the regression of the
    propagated error points on the drawn ones) and ``qd`` the additive noise.
"""
import math

import numpy as np
from scipy.linalg.lapack import dpotrf

from . import earth
from .attitude import dcm_from_quat
from .error_state import MAX_COV_STEP, CovarianceStep, ErrorStateFilter, FilterConfig
from .measurements import LinearizationPoints
from .mechanization import step_points
from .state import ATT, BA_GM, BA_RW, BG_GM, BG_RW, N_STATES, POS, TIME_DRIFT, TIME_OFFSET, VEL

#: number of linearization coordinates: dq, dr, dv and the total gyro bias error
N_LIN = 12
#: ``T`` (12 x 21): the error state to the coordinates a measurement kind can depend on
LIN_MAP = np.zeros((N_LIN, N_STATES))
LIN_MAP[0:9, 0:9] = np.eye(9)
LIN_MAP[9:12, BG_RW] = np.eye(3)
LIN_MAP[9:12, BG_GM] = np.eye(3)
#: the error state to the total gyro and accelerometer bias errors (6 x 21)
_BIAS_SUM = np.zeros((6, N_STATES))
_BIAS_SUM[0:3, BG_RW] = _BIAS_SUM[0:3, BG_GM] = np.eye(3)
_BIAS_SUM[3:6, BA_RW] = _BIAS_SUM[3:6, BA_GM] = np.eye(3)


# ---------------------------------------------------------------------------------- points
def square_root(P):
    """A square root ``S`` (``S S^T = P``) of a symmetric positive semi-definite P.

    The lower Cholesky factor, or from the eigen-decomposition (negative eigenvalues of
    rounding set to zero) when that fails.
    """
    L, info = dpotrf(P, lower=1, clean=1)
    if info == 0:
        return L
    vals, vecs = np.linalg.eigh(0.5 * (P + P.T))
    return vecs * np.sqrt(np.maximum(vals, 0.0))


def cubature_points(P):
    """The ``2 n`` cubature points of ``N(0, P)`` and the square root they come from.

    Returns the ``(n, 2n)`` columns ``+-sqrt(n) s_j`` and the square root ``S`` (each point
    has weight ``1 / 2n``).
    """
    S = square_root(P)
    n = P.shape[0]
    D = math.sqrt(n) * S
    return np.hstack([D, -D]), S


def _right_product(q):
    """The 4 x 4 matrix ``M`` with ``M @ p == quat_mult(p, q)`` for any ``p``."""
    q1, q2, q3, q4 = q
    return np.array([[q4, -q3, q2, q1], [q3, q4, -q1, q2], [-q2, q1, q4, q3],
                     [-q1, -q2, -q3, q4]])


def _llh_scale(lat, h):
    """``[1 / (M + h), 1 / ((N + h) cos lat), -1]``: NED metres to llh differences.

    From metres north, east, down to the latitude, longitude (rad) and height differences
    (the closed loop's convention).
    """
    m, n = earth.radii(lat)
    return np.array([1.0 / (m + h), 1.0 / ((n + h) * math.cos(lat)), -1.0])


def retract(x, dq, dr, dv):
    """States ``x (+) dx`` of error points: the closed loop's injection, vectorized.

    Parameters
    ----------
    x : 10 floats ``(q1, q2, q3, q4, lat, lon, h, vn, ve, vd)``, the nominal state.
    dq, dr, dv : (3, n) attitude (half-angle vector part), position (m NED) and velocity
        (m/s NED) errors of n points.

    Returns
    -------
    (10, n) array, the states (rows in the order of ``x``).
    """
    n = dq.shape[1]
    err = np.empty((4, n))
    err[0:3] = dq
    err[3] = np.sqrt(np.maximum(1.0 - (dq * dq).sum(axis=0), 0.0))
    out = np.empty((10, n))
    q = _right_product(x[0:4]) @ err                  # [dq, sqrt(1 - |dq|^2)] (x) q
    out[0:4] = q / np.sqrt((q * q).sum(axis=0))
    out[4:7] = np.array(x[4:7])[:, None] + _llh_scale(x[4], x[6])[:, None] * dr
    out[7:10] = np.array(x[7:10])[:, None] + dv
    return out


def local_errors(states):
    """The errors (9, n) ``[dq, dr, dv]`` of states (10, n) against the first one.

    The inverse of :func:`retract` there: ``dq`` the vector part of ``q_i (x) q_0^-1`` with a
    non-negative scalar part, ``dr`` the curvilinear difference in metres with the radii of
    the first state (:func:`~.earth.llh_delta_to_ned`), ``dv`` the velocity difference.
    """
    ref = states[:, 0].tolist()
    q_ref = ref[0:4]
    err = _right_product((-q_ref[0], -q_ref[1], -q_ref[2], q_ref[3])) @ states[0:4]
    out = np.empty((9, states.shape[1]))
    out[0:3] = err[0:3] * np.where(err[3] < 0.0, -1.0, 1.0)
    d = states[4:10] - states[4:10, 0:1]
    d[1] = (d[1] + math.pi) % (2.0 * math.pi) - math.pi        # longitude across +-pi
    out[3:6] = d[0:3] / _llh_scale(ref[4], ref[6])[:, None]
    out[6:9] = d[3:6]
    return out


# ---------------------------------------------------------------------------------- parts
class CubaturePropagation:
    """The error points of the interval's start carried over it by the mechanization.

    Plus the EKF's additive process noise (module docstring, Time propagation; see
    docs/notes/core.md, "Time propagation").
    """

    def propagate(self, filt, interval, transition):
        T = interval.time
        rate, force = interval.means()
        w, f = np.array(rate), np.array(force)
        model = filt.model
        # the Gauss-Markov bias errors decay over the interval: their mean factor over it
        # and the factor at its end
        gm_end = np.exp(-T / model.gm_tau)
        gm_mean = (1.0 - gm_end) * model.gm_tau / T
        D0, S = cubature_points(filt.covariance)
        D1 = _propagate_points(model, filt.interval_start, D0, w, f, T, gm_mean, gm_end)
        qd = model.process_noise(filt.nominal.x, w, f, T, filt.jitter_psd())
        P = D1 @ D1.T / D1.shape[1] + qd
        P = 0.5 * (P + P.T)
        if not transition:
            return CovarianceStep(P, None, None)
        half = D0.shape[1] // 2
        slope = (D1[:, :half] - D1[:, half:]) / (2.0 * math.sqrt(half))
        phi = np.linalg.lstsq(S.T, slope.T, rcond=None)[0].T   # slope S^-1
        return CovarianceStep(P, phi, qd)


def _propagate_points(model, x0, D0, w, f, T, gm_mean, gm_end):
    """The error points ``D0`` (n, m) drawn at ``x0`` carried over ``T``.

    By the mechanization with the mean rate ``w`` and force ``f`` (in sub-steps of at most
    MAX_COV_STEP), each point compensated by its own bias errors (their Gauss-Markov parts
    with the factors ``gm_mean`` over the interval, ``gm_end`` at its end); the clock states,
    linear, by their own model (the offset integrates the drift).
    """
    Dc = np.hstack([np.zeros((D0.shape[0], 1)), D0])        # the centre goes along
    factor = np.ones(N_STATES)
    factor[BG_GM], factor[BA_GM] = gm_mean[0:3], gm_mean[3:6]
    bias = (_BIAS_SUM * factor) @ Dc[:N_STATES]             # (6, m + 1) gyro, accel
    if model.scaled:
        scale_inv = np.zeros((6, 6))
        scale_inv[0:3, 0:3], scale_inv[3:6, 3:6] = model.gyro_scale_inv, model.accel_scale_inv
        bias = scale_inv @ bias
    inputs = np.concatenate([w, f])[:, None] - bias
    n = 1 if T <= MAX_COV_STEP else int(math.ceil(T / MAX_COV_STEP))
    states = retract(x0, Dc[ATT], Dc[POS], Dc[VEL])
    for _ in range(n):
        states = step_points(states, inputs[0:3], inputs[3:6], T / n)
    factor[BG_GM], factor[BA_GM] = gm_end[0:3], gm_end[3:6]
    D1 = D0.copy()
    D1[:N_STATES] *= factor[:, None]           # the bias errors: their linear model
    D1[0:9] = local_errors(states)[:, 1:]
    offset, drift = model.layout.index(TIME_OFFSET), model.layout.index(TIME_DRIFT)
    if offset is not None:
        D1[offset] = D0[offset] + T * D0[drift]
    return D1


class CubatureModel:
    """Each kind's statistical linearization over sigma points about the current state.

    See the module docstring, Measurement update, and docs/notes/core.md, "Measurement
    update". The points of one update are shared by the kinds with the same support.
    """

    def __init__(self):
        self._points = None         # during an update: support -> its sigma points

    def begin(self, filt):
        self._points = {}

    def end(self, filt):
        self._points = None

    def matrices(self, filt, m, lin):
        """``(zbar, H, R', R)`` of measurement ``m`` from its sigma points.

        About the current state (``lin`` its linearization; the points from the current
        covariance). ``R'`` adds to the stated ``R`` the linearization's error, which the
        adaptive noise does not scale.
        """
        z0, H0, R = m.matrices(lin)
        # the coordinates the kind's Jacobian touches (a gyro bias column: the total bias)
        support = np.flatnonzero(np.any(np.abs(H0) @ LIN_MAP.T != 0.0, axis=0))
        if support.size == 0:
            return np.asarray(z0, dtype=float), np.zeros_like(H0), R
        key = tuple(support)
        points = self._points if self._points is not None else {}
        if key not in points:
            P21 = filt.covariance[:N_STATES, :N_STATES]
            P_ss = (LIN_MAP @ P21 @ LIN_MAP.T)[np.ix_(support, support)]
            Y_s, _ = cubature_points(P_ss)
            Y = np.zeros((N_LIN, Y_s.shape[1]))
            Y[support] = Y_s
            points[key] = (Y_s, P_ss, linearization_points(filt, Y))
        Y_s, P_ss, lins = points[key]
        Z = m.innovations(lins)
        zbar = Z.mean(axis=1)
        dZ = Z - zbar[:, None]
        n_pts = Z.shape[1]
        cov_yz = -(Y_s @ dZ.T) / n_pts                 # Cov(y_s, h), h = measured - z
        G = np.linalg.lstsq(P_ss, cov_yz, rcond=None)[0].T     # Cov(z, y_s) P_ss^-1
        # R' = S - G P_ss G^T, S = Cov(z) + R
        R_eff = dZ @ dZ.T / n_pts - G @ P_ss @ G.T + R
        return zbar, G @ LIN_MAP[support], 0.5 * (R_eff + R_eff.T), R


def linearization_points(filt, Y):
    """The filter's nominal state moved by each point ``Y`` (12, m).

    ``Y`` holds points of the linearization coordinates; the result is a
    :class:`~.measurements.LinearizationPoints`.
    """
    nominal = filt.nominal
    states = retract(nominal.x, Y[0:3], Y[3:6], Y[6:9]).T
    mat_nb = np.swapaxes(dcm_from_quat(states[:, 0:4]), 1, 2)
    llh, vel = states[:, 4:7], states[:, 7:10]
    dbg = Y[9:12]
    sg = filt.model.gyro_scale_inv
    omega = (np.array(filt.rate)[:, None] - sg @ dbg).T
    bias = (np.array(nominal.gyro_bias)[:, None] + dbg).T
    return LinearizationPoints(mat_nb, llh, vel, omega, sg, bias, nominal.wheel_scale)


# ---------------------------------------------------------------------------------- filter
class ErrorStateUkf(ErrorStateFilter):
    """Closed-loop INS/GNSS error-state cubature Kalman filter (module docstring).

    The error-state filter with the cubature parts. The parameters are those of
    :class:`~.error_state.ErrorStateFilter` without its parts.
    """

    def __init__(self, config: FilterConfig, t0, nav0, P0, record=False):
        super().__init__(config, t0, nav0, P0, CubaturePropagation(), CubatureModel(),
                         record)
