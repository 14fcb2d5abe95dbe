"""The paper's error-state EKF: linearized error dynamics and the Kalman steps.

The continuous-time error dynamics ``ddx/dt = F dx + G w`` (:class:`ErrorDynamics`), from
eqs. (1)-(3) and the bias models (8)-(13) with the error definitions of
:mod:`ins_gnss_fusion.core.state` (true minus estimated); ``F_vr`` holds the gravity gradient
(the vertical-channel instability) and the Coriolis/transport terms. All partial derivatives
are exact, including those of the radii of curvature. Then their discretization over a
covariance step of several IMU steps (:func:`discretize`, for
:class:`ins_gnss_fusion.core.error_state_ekf.ErrorStateEkf`), the covariance prediction, the
NIS of the gates and the closed-loop correction. The equations and their derivation: see
docs/notes/core.md, "The error dynamics" and "Discretization".
"""
import functools
import math

import numpy as np
from scipy.linalg.lapack import dgesv, dpotrf, dtrtri

from . import earth
from .state import ATT, BA_GM, BA_RW, BG_GM, BG_RW, N_ACCRW, N_AD, N_ARW, N_GD, N_NOISE, \
    N_RRW, N_STATES, N_VRW, POS, VEL

_I3 = np.eye(3)


@functools.lru_cache(maxsize=None)
def _identity(n):
    """``np.eye(n)``, made once per size (read-only)."""
    eye = np.eye(n)
    eye.flags.writeable = False
    return eye


def rate_jacobians(lat, h, vel_n):
    """Derivatives of omega_ie^n, omega_en^n and gravity w.r.t. lat, h and velocity.

    Returns ``(d_wie_dlat, d_wen_dlat, d_wen_dh, d_wen_dv, dg_dlat, dg_dh)``: three
    3-tuples, a 3 x 3 (row tuples; only its first two columns are non-zero) and two floats.
    """
    sl, cl = math.sin(lat), math.cos(lat)
    s2 = sl * sl
    w = 1.0 - earth.E2 * s2
    rn = earth.A / math.sqrt(w)
    rm = earth.A * (1.0 - earth.E2) / (w * math.sqrt(w))
    dn = rn * earth.E2 * sl * cl / w          # dN/dlat
    dm = 3.0 * rm * earth.E2 * sl * cl / w    # dM/dlat
    vn, ve, _ = vel_n
    nh, mh = rn + h, rm + h
    tl = sl / cl
    d_wie_dlat = (-earth.OMEGA_IE * sl, 0.0, -earth.OMEGA_IE * cl)
    d_wen_dlat = (-ve * dn / nh ** 2, vn * dm / mh ** 2,
                  -ve * (1.0 / (cl * cl) / nh - tl * dn / nh ** 2))
    d_wen_dh = (-ve / nh ** 2, vn / mh ** 2, ve * tl / nh ** 2)
    d_wen_dv = ((0.0, 1.0 / nh, 0.0), (-1.0 / mh, 0.0, 0.0), (0.0, -tl / nh, 0.0))
    dg_dlat = (earth.G0 * (earth.G_A1 + 2.0 * earth.G_A2 * s2) + h * earth.G_A4) * 2.0 * sl * cl
    dg_dh = earth.G_A3 + earth.G_A4 * s2 + 2.0 * earth.G_A5 * h
    return d_wie_dlat, d_wen_dlat, d_wen_dh, d_wen_dv, dg_dlat, dg_dh


def _floats(v):
    """An array as (nested) Python floats; a sequence as it is."""
    return v.tolist() if isinstance(v, np.ndarray) else v


class ErrorDynamics:
    """``F`` and ``G`` of one IMU error model at any navigation state.

    The bias blocks (Gauss-Markov rates, the gyro scale compensation) and the noise inputs
    do not change with the state: they are built once here, and :meth:`matrices` writes the
    blocks that do into copies (the filter makes F and G at the covariance rate).

    Parameters
    ----------
    gyro_tau, accel_tau : (3,) Gauss-Markov correlation times (s).
    gyro_scale_inv, accel_scale_inv : (3, 3) ``(I + S)^-1`` of the calibrated scale factors.
    """

    def __init__(self, gyro_tau, accel_tau, gyro_scale_inv=_I3, accel_scale_inv=_I3):
        sg = -0.5 * np.asarray(gyro_scale_inv, dtype=float)
        self._accel_scale_inv = np.asarray(accel_scale_inv, dtype=float)
        F = np.zeros((N_STATES, N_STATES))
        F[ATT, BG_RW] = F[ATT, BG_GM] = sg
        for sl, tau in ((BG_GM, gyro_tau), (BA_GM, accel_tau)):
            F[sl, sl] = np.diag(-1.0 / np.asarray(tau, dtype=float))
        G = np.zeros((N_STATES, N_NOISE))
        G[ATT, N_ARW] = sg
        for rows, cols in ((BG_RW, N_RRW), (BG_GM, N_GD), (BA_RW, N_ACCRW), (BA_GM, N_AD)):
            G[rows, cols] = _I3
        self._F, self._G = F, G

    def constant_parts(self):
        """Copies of F and G with the blocks that depend on the state zero."""
        return self._F.copy(), self._G.copy()

    def matrices(self, mat_nb, llh, vel_n, omega_ib_b, f_b):
        """``F`` (21 x 21) and ``G`` (21 x 18), new arrays.

        mat_nb : (3, 3) C_b^n of the estimate.  llh : (3,) lat, lon (rad), h (m).
        vel_n : (3,) NED m/s.  omega_ib_b, f_b : (3,) compensated rate (rad/s) and
        specific force (m/s^2). Arrays or (nested) sequences of floats.
        """
        mat_a = -(np.asarray(mat_nb, dtype=float) @ self._accel_scale_inv)
        F = self._F.copy()
        F[0:9, 0:9] = np.array(_navigation_block(_floats(mat_nb), _floats(llh), _floats(vel_n),
                                                 _floats(omega_ib_b), _floats(f_b))
                               ).reshape(9, 9)
        F[VEL, BA_RW] = F[VEL, BA_GM] = mat_a
        G = self._G.copy()
        G[VEL, N_VRW] = mat_a
        return F, G


def error_dynamics(mat_nb, llh, vel_n, omega_ib_b, f_b, gyro_tau, accel_tau,
                   gyro_scale_inv=_I3, accel_scale_inv=_I3):
    """Continuous-time ``F`` (21 x 21) and ``G`` (21 x 18) at one navigation state.

    Parameters
    ----------
    mat_nb : (3, 3) C_b^n of the estimate.
    llh : (3,) lat, lon (rad), h (m).  vel_n : (3,) NED m/s.
    omega_ib_b, f_b : (3,) compensated rate (rad/s) and specific force (m/s^2).
    gyro_tau, accel_tau : (3,) Gauss-Markov correlation times (s).
    gyro_scale_inv, accel_scale_inv : (3, 3) ``(I + S)^-1`` of the calibrated scale factors.

    One call of :class:`ErrorDynamics` (which a filter keeps, to make F and G often).
    """
    return ErrorDynamics(gyro_tau, accel_tau, gyro_scale_inv,
                         accel_scale_inv).matrices(mat_nb, llh, vel_n, omega_ib_b, f_b)


def _navigation_block(c, llh, vel_n, omega_ib_b, f_b):
    """Rows and columns ``[dq, dr, dv]`` of F: the 81 entries, row by row.

    ``c`` is C_b^n as row lists. ``F_qq = -[omega x]``, ``F_qr = -1/2 C^T D_r``,
    ``F_qv = -1/2 C^T D_v``; ``F_rr``, ``F_rv = I``; ``F_vq = -2 C [f x]``,
    ``F_vr = [v x] D_cor`` plus the gravity gradient,
    ``F_vv = -[(2 omega_ie + omega_en) x] + [v x] D_v``. ``D_r`` (``d omega_in / d dr``) and
    ``D_cor`` (``d (2 omega_ie + omega_en) / d dr``) have only N and D columns (the error in
    latitude is dr_N / (M + h), the error in height -dr_D), ``D_v`` (``d omega_en / d dv``)
    only N and E columns.

    Worked out entry by entry in Python floats, which is cheaper than building F from 3 x 3
    numpy products as the formulas read; the filter makes F at the covariance rate (see
    docs/notes/core.md, "The navigation block written out").
    """
    lat, _, h = llh
    sl, cl = math.sin(lat), math.cos(lat)
    w = 1.0 - earth.E2 * sl * sl
    n = earth.A / math.sqrt(w)
    m = earth.A * (1.0 - earth.E2) / (w * math.sqrt(w))
    mh, nh = m + h, n + h
    tl = sl / cl
    dn = n * earth.E2 * sl * cl / w
    vn, ve, vd = vel_n
    (ie_lat0, _, ie_lat2), (en_lat0, en_lat1, en_lat2), (en_h0, en_h1, en_h2), d_wen_dv, \
        dg_dlat, dg_dh = rate_jacobians(lat, h, vel_n)
    # D_r: column N (rn*), column D (rd*); D_cor: column N (cn*), column D = that of D_r;
    # D_v: column N (0, vn1, 0), column E (ve0, 0, ve2)
    rn0, rn1, rn2 = (ie_lat0 + en_lat0) / mh, en_lat1 / mh, (ie_lat2 + en_lat2) / mh
    cn0, cn1, cn2 = (2.0 * ie_lat0 + en_lat0) / mh, en_lat1 / mh, (2.0 * ie_lat2 + en_lat2) / mh
    rd0, rd1, rd2 = -en_h0, -en_h1, -en_h2
    vn1, ve0, ve2 = d_wen_dv[1][0], d_wen_dv[0][1], d_wen_dv[2][1]
    (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = c
    wx, wy, wz = omega_ib_b
    fx, fy, fz = f_b
    # 2 omega_ie + omega_en
    ox, oy, oz = (2.0 * earth.OMEGA_IE * cl + ve / nh, -vn / mh,
                  -2.0 * earth.OMEGA_IE * sl - ve * tl / nh)
    return (
        # attitude: -[omega x] | -1/2 C^T D_r | -1/2 C^T D_v (column j of C^T: row j of C)
        0.0, wz, -wy,
        -0.5 * (c00 * rn0 + c10 * rn1 + c20 * rn2), 0.0,
        -0.5 * (c00 * rd0 + c10 * rd1 + c20 * rd2),
        -0.5 * (c10 * vn1), -0.5 * (c00 * ve0 + c20 * ve2), 0.0,
        -wz, 0.0, wx,
        -0.5 * (c01 * rn0 + c11 * rn1 + c21 * rn2), 0.0,
        -0.5 * (c01 * rd0 + c11 * rd1 + c21 * rd2),
        -0.5 * (c11 * vn1), -0.5 * (c01 * ve0 + c21 * ve2), 0.0,
        wy, -wx, 0.0,
        -0.5 * (c02 * rn0 + c12 * rn1 + c22 * rn2), 0.0,
        -0.5 * (c02 * rd0 + c12 * rd1 + c22 * rd2),
        -0.5 * (c12 * vn1), -0.5 * (c02 * ve0 + c22 * ve2), 0.0,
        # position (NED metres)
        0.0, 0.0, 0.0, -vd / mh, 0.0, vn / mh, 1.0, 0.0, 0.0,
        0.0, 0.0, 0.0, (ve * tl - ve * dn / nh) / mh,
        dn * vn / (mh * nh) - vd / nh - vn * tl / mh, ve / nh, 0.0, 1.0, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        # velocity: -2 C [f x] | [v x] D_cor + gravity | -[(2 w_ie + w_en) x] + [v x] D_v,
        # the rows of [v x] being (0, -vd, ve), (vd, 0, -vn), (-ve, vn, 0)
        -2.0 * (c01 * fz - c02 * fy), -2.0 * (c02 * fx - c00 * fz), -2.0 * (c00 * fy - c01 * fx),
        -vd * cn1 + ve * cn2, 0.0, -vd * rd1 + ve * rd2,
        -vd * vn1, oz + ve * ve2, -oy,
        -2.0 * (c11 * fz - c12 * fy), -2.0 * (c12 * fx - c10 * fz), -2.0 * (c10 * fy - c11 * fx),
        vd * cn0 - vn * cn2, 0.0, vd * rd0 - vn * rd2,
        -oz, vd * ve0 - vn * ve2, ox,
        -2.0 * (c21 * fz - c22 * fy), -2.0 * (c22 * fx - c20 * fz), -2.0 * (c20 * fy - c21 * fx),
        -ve * cn0 + vn * cn1 + dg_dlat / mh, 0.0, -ve * rd0 + vn * rd1 - dg_dh,
        oy + vn * vn1, -ox - ve * ve0, 0.0,
    )


def discretize(F, G, q_psd, dt, q_pos=None):
    """Transition matrix and process noise covariance over ``dt``.

    ``Phi = I + F dt + (F dt)^2 / 2`` and
    ``Qd = Q dt + (F Q + Q F^T) dt^2 / 2 + F Q F^T dt^3 / 3`` with ``Q = G Qc G^T``: the series
    of the exact integral (see docs/notes/core.md, "Discretization").

    ``q_psd`` is the (18,) diagonal of the continuous noise PSD (see
    ``ImuErrorModel.noise_psd``); ``q_pos`` (3,) or None, a white-noise PSD on the position
    states (m^2/s, N, E, D: the receiver's position error as a random walk,
    ``FilterConfig.pos_rw``), added to ``Q``.
    """
    fdt = F * dt
    phi = _identity(F.shape[0]) + fdt + 0.5 * (fdt @ fdt)
    q1 = (G * q_psd) @ G.T
    if q_pos is not None:
        q1[POS, POS] += np.diag(q_pos)
    fq = F @ q1
    qd = dt * q1 + (0.5 * dt * dt) * (fq + fq.T) + (dt ** 3 / 3.0) * (fq @ F.T)
    return phi, 0.5 * (qd + qd.T)


def predict(P, phi, qd):
    """Covariance prediction ``Phi P Phi^T + Qd`` (returns a new symmetric array)."""
    p = phi @ P @ phi.T + qd
    return 0.5 * (p + p.T)


def nis(S, z):
    """Normalized innovation squared ``z^T S^-1 z``: each kind's gate, at every update.

    LAPACK's dgesv called directly: it is the solve of ``np.linalg.solve`` without its checks
    and error state, which cost more than the solve of a 3 x 3 (see docs/notes/core.md, "The
    NIS solve"). Raises ``LinAlgError`` for a singular ``S``, as ``np.linalg.solve`` does.
    """
    _, _, x, info = dgesv(S, z)
    if info > 0:
        raise np.linalg.LinAlgError("Singular matrix")
    return float(z @ x)


def correct(P, z, H, R, PHt=None, S=None):
    """Kalman correction of a zero-mean error state (closed loop).

    Cholesky solve of the innovation covariance, Joseph-form covariance update. ``PHt``
    (``P H^T``) and ``S`` (``H P H^T + R``) may be passed when the caller has them.

    Returns
    -------
    dx : (21,) estimated error; P : new covariance; nis : ``z^T S^-1 z``;
    nu : (m,) normalized innovation ``L^-1 z`` with ``S = L L^T``.
    """
    if PHt is None or S is None:
        PHt = P @ H.T
        S = H @ PHt + R
    # LAPACK's dpotrf and dtrtri called directly, as for the NIS: numpy's cholesky and inv
    # wrap the same factorizations in checks that cost more than they do on an m x m
    L, info = dpotrf(0.5 * (S + S.T), lower=True, clean=True)
    if info != 0:
        raise np.linalg.LinAlgError("Matrix is not positive definite")
    # S^-1 = L^-T L^-1 from the inverse of the (small) triangular factor
    Linv, info = dtrtri(L, lower=True)
    if info != 0:
        raise np.linalg.LinAlgError("Singular matrix")
    K = PHt @ (Linv.T @ Linv)
    nu = Linv @ z
    dx = K @ z
    IKH = _identity(P.shape[0]) - K @ H
    P = IKH @ P @ IKH.T + K @ R @ K.T
    return dx, 0.5 * (P + P.T), float(nu @ nu), nu
