"""GNSS measurement models of the loosely coupled scheme, eq. (15), with the lever arm.

Each model returns ``(z, H, R)``: the innovation ``z`` (GNSS minus INS prediction of the
antenna's position or velocity; the paper's ``dZ``), its 21-column Jacobian ``H`` w.r.t. the
error state and its covariance ``R``. Positions are compared in metres north, east, down.

Antenna position: ``r_ant = r + C_b^n l_b``; with ``C_b^n = Chat_b^n (I + 2 [dq x])``,
``d(C_b^n l_b) = -2 Chat_b^n [l_b x] dq``.
Antenna velocity: ``v_ant = v + C_b^n (omega_nb^b x l_b)``, ``omega_nb^b = omega_ib^b -
C_n^b omega_in^n``; a gyro bias error ``db`` changes the compensated rate by ``-S_g^-1 db``.
"""
import numpy as np

from . import earth
from .attitude import cross3, skew
from .state import ATT, BG_GM, BG_RW, N_STATES, POS, VEL


def antenna_llh(llh, mat_nb, lever_arm_b):
    """Geodetic position of the antenna at ``lever_arm_b`` (body, m) from the IMU at ``llh``."""
    d = mat_nb @ lever_arm_b
    m, n = earth.radii(llh[0])
    return np.array([llh[0] + d[0] / (m + llh[2]),
                     llh[1] + d[1] / ((n + llh[2]) * np.cos(llh[0])),
                     llh[2] - d[2]])


def antenna_velocity(vel_n, mat_nb, omega_nb_b, lever_arm_b):
    """NED velocity of the antenna (m/s)."""
    return vel_n + mat_nb @ cross3(omega_nb_b, lever_arm_b)


def gnss_position(llh_meas, llh, mat_nb, lever_arm_b, cov_ned):
    """Position innovation (m, NED), H (3 x 21), R (3 x 3) for one fix."""
    z = earth.llh_delta_to_ned(np.asarray(llh_meas, dtype=float),
                               antenna_llh(llh, mat_nb, lever_arm_b))
    H = np.zeros((3, N_STATES))
    H[:, ATT] = -2.0 * mat_nb @ skew(lever_arm_b)
    H[:, POS] = np.eye(3)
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
    H[:, VEL] = np.eye(3)
    hb = mat_nb @ sl @ gyro_scale_inv
    H[:, BG_RW] = hb
    H[:, BG_GM] = hb
    return z, H, np.asarray(cov_ned, dtype=float)
