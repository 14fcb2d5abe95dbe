"""The paper's error-state EKF: linearized error dynamics and the Kalman steps.

Error dynamics (continuous time, ``ddx/dt = F dx + G w``), derived from eqs. (1)-(3) and the
bias models (8)-(13) with the error definitions of :mod:`ins_gnss_fusion.core.state`
(true minus estimated; ``C = Chat_b^n``, ``omega = omegahat_ib^b``, ``f = fhat^b``,
``S^-1 = (I + S)^-1`` the calibrated scale-factor compensation):

``ddq/dt = -[omega x] dq - 1/2 S_g^-1 (b_rrw + b_gd) - 1/2 C^T domega_in^n - 1/2 S_g^-1 W_arw``
``ddr/dt = F_rr dr + dv``
``ddv/dt = -2 C [f x] dq + F_vr dr + F_vv dv - C S_a^-1 (b_accrw + b_ad) - C S_a^-1 W_vrw``
``db_rrw/dt = W_rrw``, ``db_gd/dt = -b_gd / tau_g + W_gd`` and the same for the accelerometers.

``domega_in^n = D_r dr + D_v dv`` comes from the dependence of the Earth and transport rates
on latitude, height and velocity; ``F_vr`` holds the gravity gradient (the vertical-channel
instability) and the Coriolis/transport terms. All partial derivatives are exact, including
those of the radii of curvature; ``test/test_ekf.py`` checks F against finite differences of
the nonlinear model.

Discretization over a covariance step of length ``T`` (several 200 Hz IMU steps, see
:class:`ins_gnss_fusion.core.error_state_ekf.ErrorStateEkf`): ``Phi = I + F T + (F T)^2 / 2`` and
``Qd = Q T + (F Q + Q F^T) T^2 / 2 + F Q F^T T^3 / 3`` with ``Q = G Qc G^T`` (the
series of the exact integral, exact for the position-velocity double integrator).
"""
import math

import numpy as np

from . import earth
from .state import ATT, BA_GM, BA_RW, BG_GM, BG_RW, N_ACCRW, N_AD, N_ARW, N_GD, N_NOISE, \
    N_RRW, N_STATES, N_VRW, POS, VEL

_I3 = np.eye(3)


def rate_jacobians(lat, h, vel_n):
    """Partial derivatives of omega_ie^n, omega_en^n and gravity w.r.t. lat, h and velocity.

    Returns ``(d_wie_dlat, d_wen_dlat, d_wen_dh, d_wen_dv, dg_dlat, dg_dh)``: three (3,)
    vectors, a (3, 3) matrix and two floats.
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
    d_wie_dlat = np.array([-earth.OMEGA_IE * sl, 0.0, -earth.OMEGA_IE * cl])
    d_wen_dlat = np.array([-ve * dn / nh ** 2, vn * dm / mh ** 2,
                           -ve * (1.0 / (cl * cl) / nh - tl * dn / nh ** 2)])
    d_wen_dh = np.array([-ve / nh ** 2, vn / mh ** 2, ve * tl / nh ** 2])
    d_wen_dv = np.array([[0.0, 1.0 / nh, 0.0], [-1.0 / mh, 0.0, 0.0], [0.0, -tl / nh, 0.0]])
    dg_dlat = (earth.G0 * (earth.G_A1 + 2.0 * earth.G_A2 * s2) + h * earth.G_A4) * 2.0 * sl * cl
    dg_dh = earth.G_A3 + earth.G_A4 * s2 + 2.0 * earth.G_A5 * h
    return d_wie_dlat, d_wen_dlat, d_wen_dh, d_wen_dv, dg_dlat, dg_dh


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
    wie = (earth.OMEGA_IE * cl, 0.0, -earth.OMEGA_IE * sl)
    wen = (ve / nh, -vn / mh, -ve * tl / nh)
    d_wie_dlat, d_wen_dlat, d_wen_dh, d_wen_dv, dg_dlat, dg_dh = rate_jacobians(lat, h, vel_n)

    # the error in latitude is dr_N / (M + h), the error in height -dr_D: only columns
    # N and D of the position block are non-zero in the rate and gravity partials
    d_win_dr = np.zeros((3, 3))
    d_win_dr[:, 0] = (d_wie_dlat + d_wen_dlat) / mh
    d_win_dr[:, 2] = -d_wen_dh
    d_cor_dr = np.zeros((3, 3))
    d_cor_dr[:, 0] = (2.0 * d_wie_dlat + d_wen_dlat) / mh
    d_cor_dr[:, 2] = -d_wen_dh

    F = np.zeros((N_STATES, N_STATES))
    mat_bn = mat_nb.T
    wx, wy, wz = omega_ib_b
    # attitude
    F[0:3, 0:3] = ((0.0, wz, -wy), (-wz, 0.0, wx), (wy, -wx, 0.0))   # -[omega x]
    F[ATT, POS] = -0.5 * mat_bn @ d_win_dr
    F[ATT, VEL] = -0.5 * mat_bn @ d_wen_dv
    F[ATT, BG_RW] = -0.5 * gyro_scale_inv
    F[ATT, BG_GM] = -0.5 * gyro_scale_inv
    # position (NED metres)
    F[3, 6] = F[4, 7] = F[5, 8] = 1.0
    F[3, 3] = -vd / mh
    F[3, 5] = vn / mh
    F[4, 3] = (ve * tl - ve * dn / nh) / mh
    F[4, 4] = dn * vn / (mh * nh) - vd / nh - vn * tl / mh
    F[4, 5] = ve / nh
    # velocity
    fx, fy, fz = f_b
    F[VEL, ATT] = -2.0 * mat_nb @ np.array(((0.0, -fz, fy), (fz, 0.0, -fx), (-fy, fx, 0.0)))
    cx, cy, cz = 2.0 * wie[0] + wen[0], 2.0 * wie[1] + wen[1], 2.0 * wie[2] + wen[2]
    sv = np.array(((0.0, -vd, ve), (vd, 0.0, -vn), (-ve, vn, 0.0)))
    F[VEL, POS] = sv @ d_cor_dr
    F[8, 3] += dg_dlat / mh
    F[8, 5] += -dg_dh
    F[VEL, VEL] = np.array(((0.0, cz, -cy), (-cz, 0.0, cx), (cy, -cx, 0.0))) + sv @ d_wen_dv
    mat_a = mat_nb @ accel_scale_inv
    F[VEL, BA_RW] = -mat_a
    F[VEL, BA_GM] = -mat_a
    # bias models
    F[12, 12], F[13, 13], F[14, 14] = -1.0 / gyro_tau[0], -1.0 / gyro_tau[1], -1.0 / gyro_tau[2]
    F[18, 18], F[19, 19], F[20, 20] = (-1.0 / accel_tau[0], -1.0 / accel_tau[1],
                                       -1.0 / accel_tau[2])

    G = np.zeros((N_STATES, N_NOISE))
    G[ATT, N_ARW] = -0.5 * gyro_scale_inv
    G[BG_RW, N_RRW] = _I3
    G[BG_GM, N_GD] = _I3
    G[VEL, N_VRW] = -mat_a
    G[BA_RW, N_ACCRW] = _I3
    G[BA_GM, N_AD] = _I3
    return F, G


def discretize(F, G, q_psd, dt):
    """Transition matrix and process noise covariance over ``dt`` (see the module docstring).

    ``q_psd`` is the (18,) diagonal of the continuous noise PSD (see ``ImuErrorModel.noise_psd``).
    """
    fdt = F * dt
    phi = np.eye(F.shape[0]) + fdt + 0.5 * (fdt @ fdt)
    q1 = (G * q_psd) @ G.T
    fq = F @ q1
    qd = dt * q1 + (0.5 * dt * dt) * (fq + fq.T) + (dt ** 3 / 3.0) * (fq @ F.T)
    return phi, 0.5 * (qd + qd.T)


def predict(P, phi, qd):
    """Covariance prediction ``Phi P Phi^T + Qd`` (returns a new symmetric array)."""
    p = phi @ P @ phi.T + qd
    return 0.5 * (p + p.T)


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
    L = np.linalg.cholesky(0.5 * (S + S.T))
    # S^-1 = L^-T L^-1 from the inverse of the (small) triangular factor
    Linv = np.linalg.inv(L)
    K = PHt @ (Linv.T @ Linv)
    nu = Linv @ z
    dx = K @ z
    IKH = np.eye(P.shape[0]) - K @ H
    P = IKH @ P @ IKH.T + K @ R @ K.T
    return dx, 0.5 * (P + P.T), float(nu @ nu), nu
