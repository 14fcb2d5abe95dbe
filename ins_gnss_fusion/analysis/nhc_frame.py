"""The frame of the non-holonomic constraint from a GNSS-aided solution of a drive.

The frame is the IMU's residual misalignment to the direction of motion and the point that
does not slide (``ins-gnss-fusion nhc-frame``).
"""
from dataclasses import dataclass

import numpy as np

@dataclass(frozen=True)
class NhcFrame:
    """The frame of the non-holonomic constraint, from a GNSS-aided drive.

    Made by :func:`estimate_nhc_frame`.

    Attributes
    ----------
    rpy : ndarray, shape (3,)
        ``aids.nhc_mount_rpy``: the IMU body's roll (0), pitch and yaw in that frame (rad).
    lever : ndarray, shape (3,)
        ``aids.nhc_lever``: from the IMU to the point that does not slide, forward part only
        (m; negative: the IMU is ahead of it).
    lateral_rms, lateral_rms_lever : float
        RMS lateral velocity in that frame while moving, without and with the lever (m/s):
        what is left for ``aids.nhc_std``.
    samples : int
        Solution rows used.
    vertical_rms : float
        RMS vertical velocity in that frame over the same rows (m/s).
    median_speed : float
        Median speed of those rows (m/s).
    """

    rpy: np.ndarray
    lever: np.ndarray
    lateral_rms: float
    lateral_rms_lever: float
    samples: int
    vertical_rms: float = float("nan")
    median_speed: float = float("nan")


def estimate_nhc_frame(sol, min_speed=2.0, straight_rate=0.02, max_rate=0.5):
    """The NHC's frame and lever from a GNSS-aided solution of a drive.

    No truth is needed. The body velocity ``v_b = C_n^b v_n`` of the GNSS-aided rows faster than
    ``min_speed`` gives the direction the vehicle moves in: its component-wise median over the
    straight stretches (``|omega_z| < straight_rate``) is the constraint frame's x axis, whence the
    pitch and yaw of ``rpy``. In that frame the lateral velocity of the IMU in a turn is
    ``-l_x omega_z`` (the point ``l`` does not slide): a least-squares line through the rows
    turning slower than ``max_rate`` gives ``l_x``. The body rates are the solution's own, from the
    time derivative of its Euler angles.

    Parameters
    ----------
    sol : mapping
        A solution (``t``, ``vn``, ``ve``, ``vd``, ``roll``, ``pitch``, ``yaw``,
        ``gnss_on``) at a steady rate, e.g. ``solution.csv`` (or the smoothed one) of a run
        or replay without the NHC.

    Returns
    -------
    NhcFrame or None
        None with fewer than 100 straight rows.
    """
    from ins_gnss_fusion.core.attitude import dcm_from_quat, mount_matrix, quat_from_euler
    t = np.asarray(sol["t"], dtype=float)

    def col(*names):
        return np.column_stack([np.asarray(sol[c], dtype=float) for c in names])
    euler = col("roll", "pitch", "yaw")
    v_b = np.einsum("nij,nj->ni", dcm_from_quat(quat_from_euler(euler)), col("vn", "ve", "vd"))
    if t.size < 3:
        return None
    roll, pitch = euler[:, 0], euler[:, 1]
    d_roll, d_pitch, d_yaw = (np.gradient(np.unwrap(a), t) for a in euler.T)
    rate = np.column_stack([d_roll - np.sin(pitch) * d_yaw,      # omega_nb^b of ZYX angles
                            np.cos(roll) * d_pitch + np.sin(roll) * np.cos(pitch) * d_yaw,
                            -np.sin(roll) * d_pitch + np.cos(roll) * np.cos(pitch) * d_yaw])
    speed = np.linalg.norm(v_b, axis=1)
    use = (np.asarray(sol["gnss_on"]) == 1) & (speed > min_speed) & \
        np.all(np.isfinite(v_b), axis=1) & np.all(np.isfinite(rate), axis=1)
    straight = use & (np.abs(rate[:, 2]) < straight_rate)
    if straight.sum() < 100:
        return None
    d = np.median(v_b[straight] / speed[straight, None], axis=0)
    d /= np.linalg.norm(d)
    # the (pitch, yaw) whose mount matrix takes d to the x axis (either sign convention)
    best = None
    for sp in (1.0, -1.0):
        for sy in (1.0, -1.0):
            rpy = np.array([0.0, sp * np.arctan2(d[2], np.hypot(d[0], d[1])),
                            sy * np.arctan2(d[1], d[0])])
            miss = np.linalg.norm(mount_matrix(rpy, "frd") @ d - np.array([1.0, 0.0, 0.0]))
            if best is None or miss < best[0]:
                best = (miss, rpy)
    rpy = best[1]
    m = mount_matrix(rpy, "frd")
    turn = use & (np.abs(rate[:, 2]) < max_rate)
    v_frame = v_b[turn] @ m.T
    lateral = v_frame[:, 1]
    w_z = (rate[turn] @ m.T)[:, 2]
    design = np.column_stack([np.ones_like(w_z), w_z])
    (_, slope), *_ = np.linalg.lstsq(design, lateral, rcond=None)
    rms = float(np.sqrt(np.mean(lateral ** 2)))
    rms_lever = float(np.sqrt(np.mean((lateral - slope * w_z) ** 2)))
    return NhcFrame(rpy=rpy, lever=np.array([-slope, 0.0, 0.0]), lateral_rms=rms,
                    lateral_rms_lever=rms_lever, samples=int(turn.sum()),
                    vertical_rms=float(np.sqrt(np.mean(v_frame[:, 2] ** 2))),
                    median_speed=float(np.median(speed[turn])))
