"""A recorded output bag of the fusion node back to a solution.

The solution has the ``solution.csv`` columns. No rclpy: the bag is read with ``rosbags``
(:mod:`ins_gnss_fusion.data.bag_read`), the frames undone with :mod:`ins_gnss_fusion.frames`.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..core import earth
from ..core.attitude import euler_from_dcm
from ..frames import FLU_FRD, euler_covariance_from_map_rotation, map_rotation_matrices
from ..solution import SOLUTION_COLUMNS
from ..stamps import seconds_from_ns
from .bag_contract import BagError
from .bag_read import llh_from_fields, read_topics, rows_at_stamps
from .cdr import RawTopic, TopicFields

__all__ = ["odometry_bag_to_solution", "estimate_datum"]


def estimate_datum(llh, pos_enu):
    """The datum ``d`` with ``llh_to_enu(llh, d) = pos_enu``.

    Solved by fixed-point iteration, a few steps.

    Parameters
    ----------
    llh : array_like, shape (3,)
        A point, rad, rad, m.
    pos_enu : array_like, shape (3,)
        Its position in the map, m.

    Returns
    -------
    ndarray, shape (3,)
    """
    datum = np.asarray(earth.enu_to_llh(-np.asarray(pos_enu, dtype=float), llh), dtype=float)
    for _ in range(6):
        residual = earth.llh_to_enu(llh, datum) - pos_enu
        if np.max(np.abs(residual)) < 1e-9:
            break
        datum = earth.enu_to_llh(residual, datum)
    return datum


def _std(cov_diagonal):
    """Square roots of variances, negative ones (rounding) taken as zero."""
    return np.sqrt(np.maximum(cov_diagonal, 0.0))


def _matched_rows(odom: TopicFields, fix: TopicFields):
    """Stamps on both topics, increasing, and the index of the first message of each."""
    stamps, k_odom = np.unique(odom.stamp_ns(), return_index=True)
    fix_stamps, k_fix_all = np.unique(fix.stamp_ns(), return_index=True)
    keep = np.isin(stamps, fix_stamps)
    stamps, k_odom = stamps[keep], k_odom[keep]
    return stamps, k_odom, k_fix_all[np.searchsorted(fix_stamps, stamps)]


def _set_columns(sol, names, values):
    for i, name in enumerate(names):
        sol[name] = values[:, i]


def _navigation_columns(sol, odom, fix, k_odom, k_fix, datum):
    """Position, velocity, attitude and their standard deviations into ``sol``."""
    llh = llh_from_fields(fix)[k_fix]
    _set_columns(sol, ("lat", "lon", "h"), llh)
    if datum is None:
        datum = estimate_datum(llh[0], odom.get("position")[k_odom][0])
    mat_map = map_rotation_matrices(llh, np.asarray(datum, dtype=float))
    mat_map_flu = Rotation.from_quat(odom.get("orientation")[k_odom]).as_matrix()
    mat_nb = FLU_FRD @ np.swapaxes(mat_map_flu, -1, -2) @ mat_map      # (n, 3, 3)
    euler = euler_from_dcm(mat_nb)
    _set_columns(sol, ("roll", "pitch", "yaw"), euler)
    mat_ned_flu = np.swapaxes(mat_nb, -1, -2) @ FLU_FRD                  # FLU body -> NED
    _set_columns(sol, ("vn", "ve", "vd"),
                 np.einsum("nij,nj->ni", mat_ned_flu, odom.get("linear")[k_odom]))

    fix_cov = fix.get("position_covariance")[k_fix].reshape(-1, 3, 3)
    _set_columns(sol, ("lon_std", "lat_std", "h_std"),
                 _std(np.diagonal(fix_cov, axis1=1, axis2=2)))
    twist_cov = odom.get("twist_covariance")[k_odom].reshape(-1, 6, 6)[:, 0:3, 0:3]
    vel_cov = mat_ned_flu @ twist_cov @ np.swapaxes(mat_ned_flu, -1, -2)
    _set_columns(sol, ("vn_std", "ve_std", "vd_std"),
                 _std(np.diagonal(vel_cov, axis1=1, axis2=2)))
    rot_cov = odom.get("pose_covariance")[k_odom].reshape(-1, 6, 6)[:, 3:6, 3:6]
    euler_cov = euler_covariance_from_map_rotation(rot_cov, mat_nb, mat_map, euler)
    _set_columns(sol, ("roll_std", "pitch_std", "yaw_std"),
                 _std(np.diagonal(euler_cov, axis1=1, axis2=2)))


def _gnss_on(outage: RawTopic | None, row_log_ns):
    """1 / 0 per row from the last outage Bool logged at or before the row.

    1 when there is none.
    """
    gnss_on = np.ones(len(row_log_ns))
    if outage is None or not len(outage):
        return gnss_on
    log_ns = np.asarray(outage.log, dtype=np.int64)
    in_outage = np.array([bool(m.data) for m in outage.messages()])
    order = np.argsort(log_ns, kind="stable")
    log_ns, in_outage = log_ns[order], in_outage[order]
    idx = np.searchsorted(log_ns, row_log_ns, side="right") - 1
    has = idx >= 0
    gnss_on[has] = np.where(in_outage[idx[has]], 0.0, 1.0)
    return gnss_on


def odometry_bag_to_solution(path, *, odometry_topic="/odometry/filtered",
                             fix_topic="/fix/filtered", gyro_bias_topic="/imu/bias/gyro",
                             accel_bias_topic="/imu/bias/accel", outage_topic="/gnss/outage",
                             imu_convention="flu", datum=None) -> dict:
    """The solution of a recorded output bag.

    The solution maps ``solution.SOLUTION_COLUMNS`` to (n,) arrays. Rows are the stamps present on
    both ``odometry_topic`` and ``fix_topic`` (matched by the exact header stamp), in increasing
    order (duplicates dropped, the first kept).

    - ``t``: the header stamp, s.
    - ``lat, lon, h``: from the NavSatFix (exact; not from the ENU pose).
    - ``vn, ve, vd``: the Odometry twist (base_link FLU) rotated to NED with the orientation:
      ``v_n = C_b^n D v_flu``.
    - ``roll, pitch, yaw``: of ``C_n^b = D R^T A`` (``R`` the pose orientation, ``A = T N``
      the map axes at the datum, :mod:`ins_gnss_fusion.frames`; the datum is ``datum``
      (rad, rad, m) or, when None, solved from the first row's pose position and fix).
    - ``bg*``, ``ba*``: the bias Vector3Stamped at the same stamp, ``imu_convention`` 'flu'
      (converted to FRD) or 'frd'; NaN when missing.
    - ``lat_std, lon_std, h_std``: m, ``sqrt`` of the fix covariance's N, E, U diagonal (ENU
      m^2).
    - ``vn_std, ve_std, vd_std``: the twist covariance's linear block (base_link FLU) rotated
      to NED, ``(C_b^n D) C_flu (C_b^n D)^T``, square roots of the diagonal.
    - ``roll_std, pitch_std, yaw_std``: the pose covariance's orientation block read as the
      covariance of a small rotation of the body about the map's axes (what the node
      publishes), to Euler angles by :func:`frames.euler_covariance_from_map_rotation`;
      square roots of the diagonal. First-order exact for that reading (not near pitch
      +-90 deg); for a node that put roll/pitch/yaw variances there instead it is an
      approximation.
    - ``gnss_on``: 0 when the last ``outage_topic`` Bool (``data`` true = outage) received at
      or before the row's message was received (bag log times: both are recorded by the
      same recorder, std_msgs/Bool has no stamp) says outage, else 1 (1 when none).
    """
    if imu_convention not in ("flu", "frd"):
        raise BagError(f"imu_convention must be 'flu' or 'frd', got {imu_convention!r}")
    raw = read_topics(path, {odometry_topic, fix_topic, gyro_bias_topic, accel_bias_topic,
                             outage_topic})
    for need in (odometry_topic, fix_topic):
        if need not in raw:
            raise BagError(f"{path}: topic {need} not in the bag")
    odom, fix = TopicFields(raw[odometry_topic]), TopicFields(raw[fix_topic])
    stamps, k_odom, k_fix = _matched_rows(odom, fix)
    sol = {c: np.full(len(stamps), np.nan) for c in SOLUTION_COLUMNS}
    if len(stamps) == 0:
        sol["gnss_on"] = np.ones(0)
        return sol
    sol["t"] = seconds_from_ns(stamps)
    _navigation_columns(sol, odom, fix, k_odom, k_fix, datum)
    for topic, names in ((gyro_bias_topic, ("bgx", "bgy", "bgz")),
                         (accel_bias_topic, ("bax", "bay", "baz"))):
        if topic in raw:
            bias = TopicFields(raw[topic])
            values = rows_at_stamps(bias.stamp_ns(), bias.get("vector"), stamps, 3)
            _set_columns(sol, names, values @ FLU_FRD if imu_convention == "flu" else values)
    sol["gnss_on"] = _gnss_on(raw.get(outage_topic), odom.log[k_odom])
    return sol
