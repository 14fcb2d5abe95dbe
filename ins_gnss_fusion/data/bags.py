"""rosbag2 files of the dataset and of the node's output, with the ``rosbags`` library.

No rclpy here: bags are written and read with ``rosbags`` (``rosbags.rosbag2`` Writer and
Reader, the ``ROS2_JAZZY`` typestore, ``serialize_cdr`` / ``deserialize_cdr``), so this
module works on any machine; the live player and recorder are in ``ins_gnss_fusion.ros``.

:func:`convert_dataset`
    The dataset (GNSS, reference, a real or synthesized IMU) to a bag with the topics of the
    project's interface (docs/interfaces.md).
:func:`read_bag_arrays`, :func:`read_custom_data`
    A converted bag back to arrays in the core's conventions (NED, FRD, radians, seconds).
:func:`odometry_bag_to_solution`
    A recorded output bag of the fusion node to a solution dict (``solution.csv`` columns).

Topics written by :func:`convert_dataset`
-----------------------------------------
``/imu/data`` (sensor_msgs/Imu, frame ``base_link``)
    The IMU is the body frame, so its frame is ``base_link``; axes FLU (REP-103/145):
    ``angular_velocity`` the rate w.r.t. inertial space and ``linear_acceleration`` the
    specific force, both ``(x, -y, -z)`` of the core's FRD values. ``orientation_covariance[0]
    = -1`` (no orientation). ``angular_velocity_covariance`` = ``diag(arw^2 * rate)`` and
    ``linear_acceleration_covariance`` = ``diag(vrw^2 * rate)``: the variance of the white
    noise of one sample (the noise density squared over the sample interval), in FLU (a
    diagonal is the same in FRD and FLU).
``/gnss/fix_raw`` (sensor_msgs/NavSatFix, frame ``gnss_link``)
    Latitude and longitude in degrees, ``altitude`` the ellipsoidal height (m), status
    ``STATUS_FIX``, service ``SERVICE_GPS``; ``position_covariance`` ENU m^2, the receiver's
    one-sigma N, E, D (``stdm``) put on the E, N, U diagonal, type ``DIAGONAL_KNOWN``. The
    position is the antenna's (lever arm in the custom data).
``/gnss/vel_raw`` (geometry_msgs/TwistWithCovarianceStamped, frame ``gnss_link``)
    ``twist.linear`` is the GNSS velocity resolved on the **ENU world axes** (not on the
    axes of ``gnss_link``: a GNSS receiver measures velocity w.r.t. the Earth in local
    level axes, as ``navsat_transform`` consumers expect); ``angular`` zero. Covariance 6 x 6
    row-major: ``stdv^2`` on the linear diagonal (E, N, U), 1e6 on the angular diagonal
    (not measured).
``/ground_truth/odometry`` (nav_msgs/Odometry, ``map`` -> ``base_link``)
    Pose of base_link in ``map``: the ENU tangent plane at the **datum** (the first
    reference point, in the custom data), position from :func:`earth.llh_to_enu`, the
    orientation of the FLU body resolved on the map's axes (the ENU axes *at the datum*:
    ``R = T N C_b^n D`` with ``N = C_n^n0``, as the fusion node publishes it). Twist in
    base_link (FLU): the velocity ``C_n^b v_n`` and the rate of base_link w.r.t. the map
    (finite differences of the orientation). Covariances zero (truth). From the synthesized
    truth at the IMU rate when the IMU was synthesized, else from the 1 Hz reference.
``/ground_truth/fix`` (sensor_msgs/NavSatFix, frame ``base_link``)
    The true position of base_link; covariance type ``UNKNOWN`` (zeros).

Stamps, log times, bytes
--------------------
Header stamps are the dataset's own time base, GPS time of week for Turin (about 138001 s),
*not* shifted to Unix time: ``sec = floor(t)``, ``nanosec = round((t - sec) * 1e9)`` with
the carry. Every message's log time (the bag's timestamp) is its header stamp in
nanoseconds, so the bag's order is the stamp order (at equal stamps: velocity, fix, IMU,
truth). Each message is rosbags' CDR padded with zeros to a multiple of 4 bytes, the form
the rmw delivers (a raw subscription hands back the payload padded so): a bag played and
recorded again is then byte-identical. The bag's ``metadata.yaml`` ``custom_data``
(rosbag2 >= version 6; rosbags' ``Writer.set_custom_data``) says how the bag was made: keys
``ins_gnss_fusion.*``, see :data:`CUSTOM_KEYS`; structured values are JSON.

Storage: MCAP with zstd-compressed chunks (rosbags ``CompressionMode.STORAGE``, chunks of
about 1 MiB; ``metadata.yaml`` then reads ``compression_mode: ''`` as ``ros2 bag`` writes it
for storage-level compression), or sqlite3 on request (uncompressed).
"""
from __future__ import annotations

import heapq
import json
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.attitude import dcm_from_quat, euler_from_dcm, quat_from_dcm
from ins_gnss_fusion.core.imu_model import ImuErrorModel

__all__ = [
    "BagError",
    "ConvertResult",
    "TOPIC_IMU",
    "TOPIC_FIX",
    "TOPIC_VEL",
    "TOPIC_TRUTH_ODOM",
    "TOPIC_TRUTH_FIX",
    "CUSTOM_KEYS",
    "convert_dataset",
    "read_bag_arrays",
    "read_custom_data",
    "odometry_bag_to_solution",
    "stamps_from_seconds",
    "seconds_from_stamps",
    "enu_flu_quaternion",
    "quat_nb_from_enu_flu",
]

TOPIC_IMU = "/imu/data"
TOPIC_FIX = "/gnss/fix_raw"
TOPIC_VEL = "/gnss/vel_raw"
TOPIC_TRUTH_ODOM = "/ground_truth/odometry"
TOPIC_TRUTH_FIX = "/ground_truth/fix"

IMU_FRAME = "base_link"
GNSS_FRAME = "gnss_link"
MAP_FRAME = "map"
BASE_FRAME = "base_link"

#: Variance put on the (unmeasured) angular part of the GNSS twist covariance.
UNMEASURED_VARIANCE = 1.0e6

#: The custom_data keys written by :func:`convert_dataset` (values are strings; JSON where
#: marked).
CUSTOM_KEYS = {
    "ins_gnss_fusion.format": "bag layout version of this module ('1')",
    "ins_gnss_fusion.created_by": "what wrote the bag",
    "ins_gnss_fusion.dataset": "JSON: dataset directory and file checksums",
    "ins_gnss_fusion.imu_source": "ImuData.source, and for a file its SHA-256",
    "ins_gnss_fusion.imu_synthesized": "'true' or 'false'",
    "ins_gnss_fusion.imu_sha256": "SHA-256 of the IMU file ('' when synthesized)",
    "ins_gnss_fusion.imu_original": "'true' when the file is NaveGo's original ekinox_imu.mat",
    "ins_gnss_fusion.imu_rate_hz": "nominal IMU rate, Hz",
    "ins_gnss_fusion.imu_noise": "JSON: arw (rad/s/sqrt(Hz)), vrw (m/s^2/sqrt(Hz)) per axis",
    "ins_gnss_fusion.seed": "seed of the IMU synthesis ('' for a real IMU or when unknown)",
    "ins_gnss_fusion.frames": "JSON: frame and axes of each topic",
    "ins_gnss_fusion.time_base": "time base of the stamps",
    "ins_gnss_fusion.datum": "JSON: lat_deg, lon_deg, h_m of the map origin",
    "ins_gnss_fusion.lever_arm": "JSON: antenna lever arm, body FRD and FLU, m",
    "ins_gnss_fusion.gnss_std": "JSON: receiver one-sigma position (m) and velocity (m/s), NED",
    "ins_gnss_fusion.outages": "the bag holds every fix: outages are injected at replay",
    "ins_gnss_fusion.truth": "where /ground_truth/* come from",
    "ins_gnss_fusion.span": "JSON: t_start, t_end (s) of the bag, duration limit",
}

_NS = 1_000_000_000
_T = earth.NED_ENU
_D = np.diag([1.0, -1.0, -1.0])
_BAG_FILE_SUFFIXES = (".mcap", ".db3", ".db3-wal", ".db3-shm", ".db3-journal", ".zstd")


class BagError(ValueError):
    """A bag cannot be written or read as asked; the message is one line."""


@dataclass
class ConvertResult:
    """What :func:`convert_dataset` wrote.

    Attributes
    ----------
    path : Path
        The bag directory.
    storage : str
        'mcap' or 'sqlite3'.
    counts : dict
        Messages per topic.
    t_start, t_end : float
        First and last stamp written, s.
    wall_time : float
        Conversion time, s.
    size_bytes : int
        Size of the bag's files.
    custom_data : dict
        The metadata written.
    """

    path: Path
    storage: str
    counts: dict
    t_start: float
    t_end: float
    wall_time: float
    size_bytes: int
    custom_data: dict = field(default_factory=dict)

    @property
    def message_count(self) -> int:
        return int(sum(self.counts.values()))


# --------------------------------------------------------------------------------------
# Stamps and frames
# --------------------------------------------------------------------------------------

def stamps_from_seconds(t):
    """Float seconds to ``(sec, nanosec)`` integer arrays (nearest ns, carry into sec).

    ``sec = floor(t)``, ``nanosec = round((t - sec) * 1e9)``; ``0 <= nanosec < 1e9``.
    """
    t = np.asarray(t, dtype=float)
    if not np.all(np.isfinite(t)):
        raise BagError("cannot stamp a non-finite time")
    sec = np.floor(t)
    ns = np.rint((t - sec) * 1e9).astype(np.int64)
    sec = sec.astype(np.int64)
    carry = ns >= _NS
    sec = sec + carry
    ns = ns - carry * _NS
    return sec, ns


def seconds_from_stamps(sec, nanosec):
    """``sec + nanosec * 1e-9`` as float seconds (arrays or scalars)."""
    return np.asarray(sec, dtype=float) + np.asarray(nanosec, dtype=float) * 1e-9


def _map_rotation(llh, datum):
    """``A = T N``, ``N = C_n^n0`` (local NED at ``llh`` to NED at the datum); (n, 3, 3)."""
    llh = np.atleast_2d(np.asarray(llh, dtype=float))
    if datum is None:
        return np.broadcast_to(_T, (llh.shape[0], 3, 3))
    n0 = earth.mat_ne(datum[0], datum[1])                # C_e^n0
    ne = earth.mat_ne(llh[:, 0], llh[:, 1])              # C_e^n, (n, 3, 3)
    return _T @ (n0 @ np.swapaxes(ne, -1, -2))


def enu_flu_quaternion(quat_nb, llh=None, datum=None):
    """ROS orientation ``(x, y, z, w)`` of base_link (FLU) in the map (ENU) from C_n^b.

    ``R = T N C_n^b^T D`` with ``N = C_n^n0`` for a map at ``datum`` (``llh`` the point's
    position), ``N = I`` when ``datum`` is None (local ENU axes). Returns a Hamilton
    quaternion with ``w >= 0``, shape (n, 4) or (4,).
    """
    quat_nb = np.asarray(quat_nb, dtype=float)
    single = quat_nb.ndim == 1
    q = np.atleast_2d(quat_nb)
    c_bn = np.swapaxes(dcm_from_quat(q), -1, -2)
    a = _map_rotation(llh if llh is not None else np.zeros((len(q), 3)), datum)
    r = a @ c_bn @ _D
    h = Rotation.from_matrix(r).as_quat()
    h = np.where(h[:, 3:4] < 0.0, -h, h)
    return h[0] if single else h


def quat_nb_from_enu_flu(q_ros, llh=None, datum=None):
    """Inverse of :func:`enu_flu_quaternion`: the core's quaternion of C_n^b (scalar last).

    ``C_n^b = D R^T A`` with ``R`` the rotation of ``q_ros`` and ``A = T N``.
    """
    q_ros = np.asarray(q_ros, dtype=float)
    single = q_ros.ndim == 1
    q = np.atleast_2d(q_ros)
    r = Rotation.from_quat(q).as_matrix()
    a = _map_rotation(llh if llh is not None else np.zeros((len(q), 3)), datum)
    c_nb = _D @ np.swapaxes(r, -1, -2) @ a
    out = quat_from_dcm(c_nb)
    return out[0] if single else out


def _rate_wrt_map(t, c_nb, a):
    """Rate of the body w.r.t. the map, in the body (FRD), by finite differences.

    With ``M = C_b^map = A C_b^n``, ``M_{k+1} = M_k exp([w dt x])``: ``w`` is the rotation
    vector of ``M_lo^T M_hi`` over ``t_hi - t_lo``, central differences inside, one-sided
    at the ends. Zero for fewer than 2 samples.
    """
    n = len(t)
    if n < 2:
        return np.zeros((n, 3))
    m = Rotation.from_matrix(a @ np.swapaxes(c_nb, -1, -2))
    lo = np.r_[0, np.arange(n - 2), n - 2]
    hi = np.r_[1, np.arange(2, n), n - 1]
    rv = (m[lo].inv() * m[hi]).as_rotvec()
    return rv / (t[hi] - t[lo])[:, None]


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------

def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _storage_plugin(storage):
    from rosbags.rosbag2 import StoragePlugin
    plugins = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
    if storage not in plugins:
        raise BagError(f"storage must be 'mcap' or 'sqlite3', got {storage!r}")
    return plugins[storage]


def _bag_files(path: Path):
    return [p for p in path.iterdir()
            if p.name == "metadata.yaml" or p.name.endswith(_BAG_FILE_SUFFIXES)]


def _check_output(out: Path, force: bool):
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise BagError(f"{out}: exists and is not a bag directory")
        if not force:
            if any(out.iterdir()):
                raise BagError(f"{out}: a bag (or other files) already exists there; "
                               f"refusing to overwrite without force")


def _install(tmp_bag: Path, out: Path):
    """Move the bag written in ``tmp_bag`` to ``out``, replacing only bag files there."""
    if out.is_dir():
        for p in _bag_files(out):
            p.unlink()
        for p in tmp_bag.iterdir():
            p.replace(out / p.name)
        tmp_bag.rmdir()
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp_bag.replace(out)


def _dir_size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.iterdir() if p.is_file())


def _padded(data) -> bytes:
    """CDR bytes padded with zeros to a multiple of 4, as the rmw hands them over (so a
    message played and recorded again is byte-identical; rosbags reads both forms)."""
    data = bytes(data)
    return data + b"\0" * (-len(data) % 4)


class _Messages:
    """Builds the serialized messages of each topic from arrays (one generator per topic)."""

    def __init__(self, ts):
        self.ts = ts
        ty = ts.types
        self.Time = ty["builtin_interfaces/msg/Time"]
        self.Header = ty["std_msgs/msg/Header"]
        self.Vector3 = ty["geometry_msgs/msg/Vector3"]
        self.Quaternion = ty["geometry_msgs/msg/Quaternion"]
        self.Point = ty["geometry_msgs/msg/Point"]
        self.Pose = ty["geometry_msgs/msg/Pose"]
        self.PoseWC = ty["geometry_msgs/msg/PoseWithCovariance"]
        self.Twist = ty["geometry_msgs/msg/Twist"]
        self.TwistWC = ty["geometry_msgs/msg/TwistWithCovariance"]
        self.TwistWCS = ty["geometry_msgs/msg/TwistWithCovarianceStamped"]
        self.Imu = ty["sensor_msgs/msg/Imu"]
        self.NavSatFix = ty["sensor_msgs/msg/NavSatFix"]
        self.NavSatStatus = ty["sensor_msgs/msg/NavSatStatus"]
        self.Odometry = ty["nav_msgs/msg/Odometry"]

    def _header(self, sec, ns, frame):
        return self.Header(stamp=self.Time(sec=int(sec), nanosec=int(ns)), frame_id=frame)

    def imu(self, sec, ns, gyro_flu, accel_flu, gyro_cov, accel_cov):
        ser = self.ts.serialize_cdr
        V, Imu = self.Vector3, self.Imu
        ori = self.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        ori_cov = np.zeros(9)
        ori_cov[0] = -1.0
        g, a = gyro_flu.tolist(), accel_flu.tolist()
        for k in range(len(sec)):
            gk, ak = g[k], a[k]
            msg = Imu(header=self._header(sec[k], ns[k], IMU_FRAME), orientation=ori,
                      orientation_covariance=ori_cov,
                      angular_velocity=V(x=gk[0], y=gk[1], z=gk[2]),
                      angular_velocity_covariance=gyro_cov,
                      linear_acceleration=V(x=ak[0], y=ak[1], z=ak[2]),
                      linear_acceleration_covariance=accel_cov)
            yield _padded(ser(msg, "sensor_msgs/msg/Imu"))

    def navsatfix(self, sec, ns, frame, lat_deg, lon_deg, h, cov, cov_type):
        ser = self.ts.serialize_cdr
        status = self.NavSatStatus(status=self.NavSatStatus.STATUS_FIX,
                                   service=self.NavSatStatus.SERVICE_GPS)
        la, lo, hh = lat_deg.tolist(), lon_deg.tolist(), h.tolist()
        for k in range(len(sec)):
            msg = self.NavSatFix(header=self._header(sec[k], ns[k], frame), status=status,
                                 latitude=la[k], longitude=lo[k], altitude=hh[k],
                                 position_covariance=cov, position_covariance_type=cov_type)
            yield _padded(ser(msg, "sensor_msgs/msg/NavSatFix"))

    def twist_enu(self, sec, ns, vel_enu, cov6):
        ser = self.ts.serialize_cdr
        V = self.Vector3
        zero = V(x=0.0, y=0.0, z=0.0)
        v = vel_enu.tolist()
        for k in range(len(sec)):
            vk = v[k]
            msg = self.TwistWCS(header=self._header(sec[k], ns[k], GNSS_FRAME),
                                twist=self.TwistWC(twist=self.Twist(
                                    linear=V(x=vk[0], y=vk[1], z=vk[2]), angular=zero),
                                    covariance=cov6))
            yield _padded(ser(msg, "geometry_msgs/msg/TwistWithCovarianceStamped"))

    def odometry(self, sec, ns, pos_enu, quat_ros, vel_flu, rate_flu):
        ser = self.ts.serialize_cdr
        V = self.Vector3
        zero36 = np.zeros(36)
        p, q = pos_enu.tolist(), quat_ros.tolist()
        v, w = vel_flu.tolist(), rate_flu.tolist()
        for k in range(len(sec)):
            pk, qk, vk, wk = p[k], q[k], v[k], w[k]
            pose = self.Pose(position=self.Point(x=pk[0], y=pk[1], z=pk[2]),
                             orientation=self.Quaternion(x=qk[0], y=qk[1], z=qk[2], w=qk[3]))
            twist = self.Twist(linear=V(x=vk[0], y=vk[1], z=vk[2]),
                               angular=V(x=wk[0], y=wk[1], z=wk[2]))
            msg = self.Odometry(header=self._header(sec[k], ns[k], MAP_FRAME),
                                child_frame_id=BASE_FRAME,
                                pose=self.PoseWC(pose=pose, covariance=zero36),
                                twist=self.TwistWC(twist=twist, covariance=zero36))
            yield _padded(ser(msg, "nav_msgs/msg/Odometry"))


def _keyed(stream, ns_total, prio):
    for k, data in enumerate(stream):
        yield int(ns_total[k]), prio, data


def convert_dataset(dataset, imu, truth=None, out_path="bags/turin_bag", *, storage="mcap",
                    imu_model: ImuErrorModel | None = None, seed: int | None = None,
                    duration: float | None = None, truth_rate: float | None = None,
                    progress: Callable[[float], Any] | None = None,
                    force: bool = False) -> ConvertResult:
    """Write the dataset to a rosbag2 (see the module docstring for the topics).

    Parameters
    ----------
    dataset : TurinDataset
        ``gnss`` (the fixes), ``ref`` (the reference), ``directory``, ``params``.
    imu : ImuData
        The IMU to write (from the file, or ``synthesize_imu(...).imu``).
    truth : Truth or None
        The synthesized truth at the IMU rate (``synthesize_imu(...).truth``); None: the
        ground truth comes from the 1 Hz reference ``dataset.ref``.
    out_path : path-like
        The bag directory to create.
    storage : {'mcap', 'sqlite3'}
        MCAP with zstd chunks (default) or sqlite3.
    imu_model : ImuErrorModel, optional
        Gives ``arw`` and ``vrw`` for the IMU covariances; default
        ``ImuErrorModel.from_navego(dataset.params)``.
    seed : int, optional
        The synthesis seed, recorded in the custom data.
    duration : float, optional
        Keep only the first ``duration`` seconds (from the first IMU or GNSS stamp).
    truth_rate : float, optional
        Decimate the ground truth to about this rate (Hz); default: every truth sample.
    progress : callable, optional
        ``progress(fraction)`` about every 5 % of the messages written (and at 1.0).
    force : bool
        Replace the bag files of an existing bag at ``out_path`` (other files there are
        kept); without it an existing non-empty ``out_path`` is refused.

    Returns
    -------
    ConvertResult

    Raises
    ------
    BagError
        Output exists (without ``force``), bad storage or duration, empty selection.
    """
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, Writer

    start_wall = time.perf_counter()
    plugin = _storage_plugin(storage)
    out = Path(out_path)
    _check_output(out, force)
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        raise BagError(f"duration must be a positive number of seconds, got {duration!r}")
    if truth_rate is not None and not (truth_rate > 0):
        raise BagError(f"truth_rate must be positive, got {truth_rate!r}")
    if imu_model is None:
        imu_model = ImuErrorModel.from_navego(dataset.params)
    gnss, ref = dataset.gnss, dataset.ref

    # --- the time span
    t0 = float(min(imu.t[0], gnss.t[0]))
    t_stop = t0 + duration if duration is not None else math.inf

    def span(t):
        t = np.asarray(t)
        return np.flatnonzero(t < t_stop - 1e-9) if math.isfinite(t_stop) else np.arange(len(t))

    # --- IMU (FRD -> FLU)
    ki = span(imu.t)
    imu_t = np.asarray(imu.t)[ki]
    gyro_flu = np.asarray(imu.gyro)[ki] @ _D
    accel_flu = np.asarray(imu.accel)[ki] @ _D
    rate = float(imu.freq)
    gyro_cov = np.diag(np.square(np.asarray(imu_model.arw, dtype=float)) * rate).ravel()
    accel_cov = np.diag(np.square(np.asarray(imu_model.vrw, dtype=float)) * rate).ravel()

    # --- GNSS
    kg = span(gnss.t)
    g_t = np.asarray(gnss.t)[kg]
    std_p = np.asarray(gnss.std_pos_ned, dtype=float)
    std_v = np.asarray(gnss.std_vel_ned, dtype=float)
    fix_cov = np.diag(np.square(std_p) @ np.abs(_T)).ravel()       # N,E,D -> E,N,U
    vel_cov = np.zeros((6, 6))
    vel_cov[0:3, 0:3] = np.diag(np.square(std_v) @ np.abs(_T))
    vel_cov[3:6, 3:6] = np.eye(3) * UNMEASURED_VARIANCE
    vel_enu = np.asarray(gnss.vel_n)[kg] @ _T

    # --- truth
    datum = np.array([ref.lat[0], ref.lon[0], ref.h[0]], dtype=float)
    if truth is not None:
        tr_t, tr_llh = np.asarray(truth.t), np.asarray(truth.llh)
        tr_vel, tr_quat = np.asarray(truth.vel_n), np.asarray(truth.quat)
        truth_text = (f"synthesized truth at {1.0 / np.median(np.diff(tr_t)):.6g} Hz "
                      f"(the trajectory the IMU was synthesized from)")
    else:
        from ins_gnss_fusion.core.attitude import quat_from_euler
        tr_t, tr_llh = np.asarray(ref.t), np.asarray(ref.llh)
        tr_vel, tr_quat = np.asarray(ref.vel_n), quat_from_euler(ref.euler)
        truth_text = "ref.mat reference at 1 Hz (post-processed), velocity ref.vel"
    kt = span(tr_t)
    if truth_rate is not None and len(kt) > 1:
        step = max(1, int(round(1.0 / (truth_rate * np.median(np.diff(tr_t))))))
        kt = kt[::step]
        truth_text += f", decimated by {step}"
    tr_t, tr_llh, tr_vel, tr_quat = tr_t[kt], tr_llh[kt], tr_vel[kt], tr_quat[kt]
    c_nb = dcm_from_quat(tr_quat)
    a_map = _map_rotation(tr_llh, datum)
    pos_enu = earth.llh_to_enu(tr_llh, datum) if len(kt) else np.zeros((0, 3))
    quat_ros = (Rotation.from_matrix(a_map @ np.swapaxes(c_nb, -1, -2) @ _D).as_quat()
                if len(kt) else np.zeros((0, 4)))
    quat_ros = np.where(quat_ros[:, 3:4] < 0.0, -quat_ros, quat_ros)
    vel_flu = np.einsum("nij,nj->ni", c_nb, tr_vel) @ _D
    rate_flu = _rate_wrt_map(tr_t, c_nb, a_map) @ _D

    counts = {TOPIC_IMU: len(ki), TOPIC_FIX: len(kg), TOPIC_VEL: len(kg),
              TOPIC_TRUTH_ODOM: len(kt), TOPIC_TRUTH_FIX: len(kt)}
    total = sum(counts.values())
    if counts[TOPIC_IMU] == 0:
        raise BagError("no IMU sample in the selected span")

    # --- metadata
    custom = _custom_data(dataset, imu, imu_model, seed, datum, truth_text, t0,
                          duration, imu_t, g_t, tr_t)

    # --- write into a private directory beside the target, then move it in place
    tmp_root = out.parent / f".{out.name}.partial-{os.getpid()}"
    if tmp_root.exists():
        shutil.rmtree(tmp_root)
    tmp_root.mkdir(parents=True)
    tmp_bag = tmp_root / out.name
    ts = _typestore()
    mk = _Messages(ts)
    try:
        writer = Writer(tmp_bag, version=9, storage_plugin=plugin)
        if storage == "mcap":
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for key, value in custom.items():
            writer.set_custom_data(key, value)
        writer.open()
        try:
            conns = {
                TOPIC_VEL: writer.add_connection(
                    TOPIC_VEL, "geometry_msgs/msg/TwistWithCovarianceStamped", typestore=ts),
                TOPIC_FIX: writer.add_connection(TOPIC_FIX, "sensor_msgs/msg/NavSatFix",
                                                 typestore=ts),
                TOPIC_IMU: writer.add_connection(TOPIC_IMU, "sensor_msgs/msg/Imu",
                                                 typestore=ts),
                TOPIC_TRUTH_ODOM: writer.add_connection(TOPIC_TRUTH_ODOM,
                                                        "nav_msgs/msg/Odometry", typestore=ts),
                TOPIC_TRUTH_FIX: writer.add_connection(TOPIC_TRUTH_FIX,
                                                       "sensor_msgs/msg/NavSatFix",
                                                       typestore=ts),
            }
            order = list(conns)          # priority at equal stamps
            s_i, n_i = stamps_from_seconds(imu_t)
            s_g, n_g = stamps_from_seconds(g_t)
            s_t, n_t = stamps_from_seconds(tr_t)
            streams = [
                _keyed(mk.twist_enu(s_g, n_g, vel_enu, vel_cov.ravel()),
                       s_g * _NS + n_g, order.index(TOPIC_VEL)),
                _keyed(mk.navsatfix(s_g, n_g, GNSS_FRAME, np.degrees(gnss.lat[kg]),
                                    np.degrees(gnss.lon[kg]), np.asarray(gnss.h)[kg], fix_cov,
                                    2), s_g * _NS + n_g, order.index(TOPIC_FIX)),
                _keyed(mk.imu(s_i, n_i, gyro_flu, accel_flu, gyro_cov, accel_cov),
                       s_i * _NS + n_i, order.index(TOPIC_IMU)),
                _keyed(mk.odometry(s_t, n_t, pos_enu, quat_ros, vel_flu, rate_flu),
                       s_t * _NS + n_t, order.index(TOPIC_TRUTH_ODOM)),
                _keyed(mk.navsatfix(s_t, n_t, BASE_FRAME, np.degrees(tr_llh[:, 0]),
                                    np.degrees(tr_llh[:, 1]), tr_llh[:, 2], np.zeros(9), 0),
                       s_t * _NS + n_t, order.index(TOPIC_TRUTH_FIX)),
            ]
            conn_list = [conns[t] for t in order]
            every = max(1, total // 20)
            written = 0
            write = writer.write
            for stamp, prio, data in heapq.merge(*streams, key=lambda m: (m[0], m[1])):
                write(conn_list[prio], stamp, data)
                written += 1
                if progress is not None and written % every == 0:
                    progress(written / total)
        except BaseException:
            writer.abort()
            raise
        writer.close()
        _install(tmp_bag, out)
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)
    if progress is not None and written % every != 0:
        progress(1.0)
    all_t = np.concatenate([imu_t, g_t, tr_t])
    return ConvertResult(path=out, storage=storage, counts=counts, t_start=float(all_t.min()),
                         t_end=float(all_t.max()), wall_time=time.perf_counter() - start_wall,
                         size_bytes=_dir_size(out), custom_data=custom)


def _custom_data(dataset, imu, imu_model, seed, datum, truth_text, t0, duration, imu_t, g_t,
                 tr_t):
    try:
        from ins_gnss_fusion import __version__ as version
    except ImportError:          # pragma: no cover
        version = "unknown"
    try:
        sums = dataset.checksums()
    except Exception:            # informational only
        sums = {}
    lever = np.asarray(dataset.gnss.lever_arm_b, dtype=float)
    if imu.synthesized:
        source = f"synthesized: {imu.source}"
    else:
        source = f"file {imu.source} (sha256 {imu.sha256})"
    frames = {
        TOPIC_IMU: "frame base_link (the IMU is the body frame); axes FLU (REP-103/145); "
                   "angular_velocity rad/s w.r.t. inertial space, linear_acceleration = "
                   "specific force m/s^2; covariances = white-noise variance per sample",
        TOPIC_FIX: "frame gnss_link (antenna); lat/lon deg, altitude = ellipsoidal height m; "
                   "position_covariance ENU m^2, DIAGONAL_KNOWN",
        TOPIC_VEL: "frame_id gnss_link, but twist.linear is resolved on the ENU world axes "
                   "(m/s); angular not measured (variance 1e6)",
        TOPIC_TRUTH_ODOM: "map -> base_link; pose in the ENU tangent plane at the datum, "
                          "orientation on the map axes; twist in base_link FLU (rate "
                          "w.r.t. the map)",
        TOPIC_TRUTH_FIX: "frame base_link; true position, covariance UNKNOWN",
        "core": "inside the package: NED navigation frame, FRD body",
    }
    return {
        "ins_gnss_fusion.format": "1",
        "ins_gnss_fusion.created_by": f"ins_gnss_fusion {version} data.bags.convert_dataset",
        "ins_gnss_fusion.dataset": json.dumps({"directory": os.fspath(dataset.directory),
                                               "checksums_ok": {k: bool(v)
                                                                for k, v in sums.items()}}),
        "ins_gnss_fusion.imu_source": source,
        "ins_gnss_fusion.imu_synthesized": "true" if imu.synthesized else "false",
        "ins_gnss_fusion.imu_sha256": imu.sha256 or "",
        "ins_gnss_fusion.imu_original": "true" if imu.original else "false",
        "ins_gnss_fusion.imu_rate_hz": repr(float(imu.freq)),
        "ins_gnss_fusion.imu_noise": json.dumps({
            "arw_rad_s_sqrt_hz": np.asarray(imu_model.arw, dtype=float).tolist(),
            "vrw_m_s2_sqrt_hz": np.asarray(imu_model.vrw, dtype=float).tolist()}),
        "ins_gnss_fusion.seed": "" if seed is None else str(int(seed)),
        "ins_gnss_fusion.frames": json.dumps(frames),
        "ins_gnss_fusion.time_base": "GPS time of week, s (the dataset's own stamps, not "
                                     "shifted to Unix time)",
        "ins_gnss_fusion.datum": json.dumps({"lat_deg": math.degrees(datum[0]),
                                             "lon_deg": math.degrees(datum[1]),
                                             "h_m": float(datum[2]),
                                             "what": "first reference point (ref.mat)"}),
        "ins_gnss_fusion.lever_arm": json.dumps({"body_frd_m": lever.tolist(),
                                                 "body_flu_m": (lever @ _D).tolist(),
                                                 "what": "GNSS antenna w.r.t. the IMU"}),
        "ins_gnss_fusion.gnss_std": json.dumps({
            "pos_ned_m": np.asarray(dataset.gnss.std_pos_ned, dtype=float).tolist(),
            "vel_ned_m_s": np.asarray(dataset.gnss.std_vel_ned, dtype=float).tolist()}),
        "ins_gnss_fusion.outages": "none: every fix of the dataset is in the bag; GNSS "
                                   "outages are injected at replay (outage_injector)",
        "ins_gnss_fusion.truth": truth_text,
        "ins_gnss_fusion.span": json.dumps({
            "t_start": float(min(imu_t.min(), g_t.min() if len(g_t) else np.inf)),
            "t_end": float(max(imu_t.max(), g_t.max() if len(g_t) else -np.inf,
                               tr_t.max() if len(tr_t) else -np.inf)),
            "duration_limit_s": None if duration is None else float(duration)}),
    }


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------

def read_custom_data(path) -> dict:
    """The ``custom_data`` of a bag's ``metadata.yaml`` (str -> str; {} when absent)."""
    import yaml
    meta = Path(path) / "metadata.yaml"
    if not meta.is_file():
        raise BagError(f"{path}: not a rosbag2 directory (no metadata.yaml)")
    with open(meta, encoding="utf-8") as fh:
        doc = yaml.safe_load(fh) or {}
    info = doc.get("rosbag2_bagfile_information", {}) or {}
    return dict(info.get("custom_data") or {})


def _decode_custom(custom):
    out = {}
    for key, value in custom.items():
        try:
            out[key] = json.loads(value) if value[:1] in "[{" else value
        except (ValueError, TypeError):
            out[key] = value
    return out


def _open_reader(path):
    from rosbags.rosbag2 import Reader
    p = Path(path)
    if not p.exists():
        raise BagError(f"{path}: bag not found")
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:
        raise BagError(f"{path}: cannot open the bag: {exc}") from None
    return reader


class _Topic:
    """The raw messages of one topic: log times, lengths and the bytes end to end."""

    def __init__(self, msgtype):
        self.msgtype = msgtype
        self.log = []
        self.lengths = []
        self.buf = bytearray()

    def add(self, stamp, data):
        self.log.append(stamp)
        self.lengths.append(len(data))
        self.buf += data

    def __len__(self):
        return len(self.log)

    def raw(self, k):
        start = sum(self.lengths[:k])
        return bytes(self.buf[start:start + self.lengths[k]])

    def messages(self, ts):
        """Every message deserialized (the slow, general path)."""
        des = ts.deserialize_cdr
        out, pos = [], 0
        view = memoryview(self.buf)
        for n in self.lengths:
            out.append(des(view[pos:pos + n], self.msgtype))
            pos += n
        return out


def _read_topics(path, wanted):
    """``{topic: _Topic}`` for the topics of the bag among ``wanted``."""
    reader = _open_reader(path)
    try:
        conns = [c for c in reader.connections if c.topic in wanted]
        out = {}
        for c in conns:
            out.setdefault(c.topic, _Topic(c.msgtype))
        for conn, stamp, data in reader.messages(connections=conns):
            out[conn.topic].add(stamp, data)
        return out
    finally:
        reader.close()


# Fixed layouts of the message types read here, as CDR (XCDR1, little endian) sees them:
# ('header',) = builtin_interfaces/Time + frame_id string; ('str', name); (dtype, count, name).
_LAYOUTS = {
    "sensor_msgs/msg/Imu": [("header",), ("f8", 4, "orientation"), ("f8", 9, "orientation_cov"),
                            ("f8", 3, "angular_velocity"), ("f8", 9, "angular_velocity_cov"),
                            ("f8", 3, "linear_acceleration"),
                            ("f8", 9, "linear_acceleration_cov")],
    "sensor_msgs/msg/NavSatFix": [("header",), ("i1", 1, "status"), ("u2", 1, "service"),
                                  ("f8", 1, "latitude"), ("f8", 1, "longitude"),
                                  ("f8", 1, "altitude"), ("f8", 9, "position_covariance"),
                                  ("u1", 1, "position_covariance_type")],
    "geometry_msgs/msg/TwistWithCovarianceStamped": [("header",), ("f8", 3, "linear"),
                                                     ("f8", 3, "angular"),
                                                     ("f8", 36, "covariance")],
    "nav_msgs/msg/Odometry": [("header",), ("str", "child_frame_id"), ("f8", 3, "position"),
                              ("f8", 4, "orientation"), ("f8", 36, "pose_covariance"),
                              ("f8", 3, "linear"), ("f8", 3, "angular"),
                              ("f8", 36, "twist_covariance")],
    "geometry_msgs/msg/Vector3Stamped": [("header",), ("f8", 3, "vector")],
}


def _align(pos, size):
    """CDR alignment: offsets count from the end of the 4-byte encapsulation header."""
    return 4 + -(-(pos - 4) // size) * size


def _fast_fields(topic: _Topic):
    """The fields of a topic as arrays ``{name: (n, count)}``, plus ``sec``, ``nanosec``;
    None when the messages do not share one layout (then deserialize them one by one)."""
    layout = _LAYOUTS.get(topic.msgtype)
    n = len(topic)
    if layout is None or n == 0:
        return None
    length = topic.lengths[0]
    if any(k != length for k in topic.lengths):
        return None
    buf = np.frombuffer(bytes(topic.buf), dtype=np.uint8).reshape(n, length)
    if buf[0, 0] != 0 or buf[0, 1] != 1:          # not little-endian plain CDR
        return None
    first = bytes(buf[0])
    out, pos, fixed = {}, 4, []

    def string(pos):
        pos = _align(pos, 4)
        size = int.from_bytes(first[pos:pos + 4], "little")
        fixed.append((pos, 4))
        return pos + 4 + size

    for item in layout:
        if item[0] == "header":
            out["sec"] = buf[:, pos:pos + 4].copy().view("<i4")[:, 0].astype(np.int64)
            out["nanosec"] = buf[:, pos + 4:pos + 8].copy().view("<u4")[:, 0].astype(np.int64)
            pos = string(pos + 8)
        elif item[0] == "str":
            pos = string(pos)
        else:
            dtype, count, name = item
            size = np.dtype(dtype).itemsize
            pos = _align(pos, size)
            out[name] = buf[:, pos:pos + size * count].copy().view("<" + dtype
                                                                  if size > 1 else dtype)
            pos += size * count
    if pos > length:
        return None
    for p, size in fixed:                            # same string lengths everywhere
        if np.any(buf[:, p:p + size] != buf[0, p:p + size]):
            return None
    return out


class _Fields:
    """Field arrays of a topic: the fast fixed-layout path, else deserialized messages."""

    def __init__(self, topic: _Topic, ts):
        self.fast = _fast_fields(topic)
        self.log = np.asarray(topic.log, dtype=np.int64)
        self.n = len(topic)
        self.msgs = None if self.fast is not None else topic.messages(ts)
        self._check(topic, ts)

    def _check(self, topic, ts):
        """The fast path agrees with rosbags' deserializer on the first and last message."""
        if self.fast is None or self.n == 0:
            return
        for k in {0, self.n - 1}:
            msg = ts.deserialize_cdr(topic.raw(k), topic.msgtype)
            ok = (msg.header.stamp.sec == self.fast["sec"][k]
                  and msg.header.stamp.nanosec == self.fast["nanosec"][k])
            ref = _slow_row(msg, topic.msgtype)
            for name, value in ref.items():
                ok = ok and np.array_equal(np.asarray(value, dtype=float).ravel(),
                                           self.fast[name][k].astype(float), equal_nan=True)
            if not ok:
                self.fast = None
                self.msgs = topic.messages(ts)
                return

    def stamp_ns(self):
        if self.fast is not None:
            return self.fast["sec"] * _NS + self.fast["nanosec"]
        return _stamp_ns(self.msgs)

    def get(self, name):
        """(n, count) float array of a field of :data:`_LAYOUTS`."""
        if self.fast is not None:
            return self.fast[name].astype(float)
        rows = [_slow_row(m, None, name) for m in self.msgs]
        return np.array(rows, dtype=float).reshape(self.n, -1)


def _xyz(v):
    return (v.x, v.y, v.z)


def _slow_row(msg, msgtype, name=None):
    """A message's fields under the names of :data:`_LAYOUTS` (one, or all of them)."""
    t = msgtype or msg.__msgtype__
    if t == "sensor_msgs/msg/Imu":
        o = msg.orientation
        d = {"orientation": (o.x, o.y, o.z, o.w), "orientation_cov": msg.orientation_covariance,
             "angular_velocity": _xyz(msg.angular_velocity),
             "angular_velocity_cov": msg.angular_velocity_covariance,
             "linear_acceleration": _xyz(msg.linear_acceleration),
             "linear_acceleration_cov": msg.linear_acceleration_covariance}
    elif t == "sensor_msgs/msg/NavSatFix":
        d = {"status": (msg.status.status,), "service": (msg.status.service,),
             "latitude": (msg.latitude,), "longitude": (msg.longitude,),
             "altitude": (msg.altitude,), "position_covariance": msg.position_covariance,
             "position_covariance_type": (msg.position_covariance_type,)}
    elif t == "geometry_msgs/msg/TwistWithCovarianceStamped":
        d = {"linear": _xyz(msg.twist.twist.linear), "angular": _xyz(msg.twist.twist.angular),
             "covariance": msg.twist.covariance}
    elif t == "nav_msgs/msg/Odometry":
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        d = {"position": _xyz(p), "orientation": (o.x, o.y, o.z, o.w),
             "pose_covariance": msg.pose.covariance, "linear": _xyz(msg.twist.twist.linear),
             "angular": _xyz(msg.twist.twist.angular),
             "twist_covariance": msg.twist.covariance}
    elif t == "geometry_msgs/msg/Vector3Stamped":
        d = {"vector": _xyz(msg.vector)}
    else:
        raise BagError(f"unexpected message type {t}")
    return d if name is None else np.asarray(d[name], dtype=float).ravel()


def _fields(data, topic, ts):
    return _Fields(data[topic], ts) if topic in data else None


def _stamp_ns(msgs):
    return np.array([m.header.stamp.sec * _NS + m.header.stamp.nanosec for m in msgs],
                    dtype=np.int64).reshape(-1)


def _seconds(ns):
    ns = np.asarray(ns, dtype=np.int64)
    return seconds_from_stamps(ns // _NS, ns % _NS)


def _llh_of(f: _Fields):
    return np.column_stack([np.radians(f.get("latitude")[:, 0]),
                            np.radians(f.get("longitude")[:, 0]), f.get("altitude")[:, 0]])


def _by_stamp(keys, values, wanted, fill_width):
    """Rows of ``values`` whose stamp (``keys``) equals each of ``wanted``; NaN if none."""
    keys = np.asarray(keys, dtype=np.int64)
    out = np.full((len(wanted), fill_width), np.nan)
    if len(keys) == 0:
        return out
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    idx = np.searchsorted(sk, wanted)
    idx_c = np.minimum(idx, len(sk) - 1)
    hit = sk[idx_c] == wanted
    out[hit] = np.asarray(values)[order[idx_c[hit]]]
    return out


def read_bag_arrays(path, *, imu_topic=TOPIC_IMU, fix_topic=TOPIC_FIX, vel_topic=TOPIC_VEL,
                    truth_odom_topic=TOPIC_TRUTH_ODOM, truth_fix_topic=TOPIC_TRUTH_FIX) -> dict:
    """Read a converted bag back into arrays in the core's conventions.

    Returns
    -------
    dict
        ``imu``: ``t`` (n,) s, ``gyro``, ``accel`` (n, 3) FRD, ``gyro_cov``,
        ``accel_cov`` (n, 3, 3) FRD.
        ``gnss``: ``t`` (m,), ``llh`` (m, 3) rad/rad/m, ``pos_cov_ned`` (m, 3, 3),
        ``std_pos_ned`` (m, 3), ``status`` (m,), ``vel_t`` (k,), ``vel_n`` (k, 3) NED,
        ``vel_cov_ned`` (k, 3, 3), ``std_vel_ned`` (k, 3).
        ``truth``: ``t`` (p,), ``llh`` (p, 3) (from ``/ground_truth/fix``, exact),
        ``pos_enu`` (p, 3) map, ``vel_n`` (p, 3), ``quat`` (p, 4) C_n^b scalar last,
        ``euler`` (p, 3), ``rate_b`` (p, 3) FRD rate w.r.t. the map; ``datum`` (3,) or None.
        ``custom``: the custom data, JSON values decoded. ``topics``: ``{topic: (type,
        count)}`` of every topic in the bag.
        A section whose topics are missing from the bag is an empty dict.

    Messages of one layout (the same frame ids throughout, as :func:`convert_dataset`
    writes them) are parsed as arrays straight from the CDR bytes (checked against rosbags'
    deserializer on the first and last message); others are deserialized one by one.
    """
    ts = _typestore()
    topics = [imu_topic, fix_topic, vel_topic, truth_odom_topic, truth_fix_topic]
    data = _read_topics(path, set(topics))
    custom = _decode_custom(read_custom_data(path))
    reader = _open_reader(path)
    try:
        inventory = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
    finally:
        reader.close()
    out = {"imu": {}, "gnss": {}, "truth": {}, "custom": custom, "topics": inventory}

    f = _fields(data, imu_topic, ts)
    if f is not None:
        out["imu"] = {
            "t": _seconds(f.stamp_ns()),
            "gyro": f.get("angular_velocity") @ _D,
            "accel": f.get("linear_acceleration") @ _D,
            "gyro_cov": _D @ f.get("angular_velocity_cov").reshape(-1, 3, 3) @ _D,
            "accel_cov": _D @ f.get("linear_acceleration_cov").reshape(-1, 3, 3) @ _D,
        }
    f = _fields(data, fix_topic, ts)
    if f is not None:
        cov = _T @ f.get("position_covariance").reshape(-1, 3, 3) @ _T
        out["gnss"].update({
            "t": _seconds(f.stamp_ns()),
            "llh": _llh_of(f),
            "pos_cov_ned": cov,
            "std_pos_ned": np.sqrt(np.diagonal(cov, axis1=1, axis2=2)),
            "status": f.get("status")[:, 0].astype(int),
        })
    f = _fields(data, vel_topic, ts)
    if f is not None:
        cov = _T @ f.get("covariance").reshape(-1, 6, 6)[:, 0:3, 0:3] @ _T
        out["gnss"].update({
            "vel_t": _seconds(f.stamp_ns()),
            "vel_n": f.get("linear") @ _T,
            "vel_cov_ned": cov,
            "std_vel_ned": np.sqrt(np.diagonal(cov, axis1=1, axis2=2)),
        })
    f = _fields(data, truth_odom_topic, ts)
    if f is not None:
        datum = None
        d = custom.get("ins_gnss_fusion.datum")
        if isinstance(d, dict):
            datum = np.array([math.radians(d["lat_deg"]), math.radians(d["lon_deg"]),
                              d["h_m"]])
        t_odo = f.stamp_ns()
        pos_enu = f.get("position")
        fx = _fields(data, truth_fix_topic, ts)
        if fx is not None:
            llh = _by_stamp(fx.stamp_ns(), _llh_of(fx), t_odo, 3)
        elif datum is not None:
            llh = earth.enu_to_llh(pos_enu, datum)
        else:
            llh = np.full((f.n, 3), np.nan)
        quat = (quat_nb_from_enu_flu(f.get("orientation"), llh, datum) if f.n
                else np.zeros((0, 4)))
        c_nb = dcm_from_quat(quat)
        vel_b = f.get("linear") @ _D
        out["truth"] = {
            "t": _seconds(t_odo),
            "llh": llh,
            "pos_enu": pos_enu,
            "vel_n": np.einsum("nji,nj->ni", c_nb, vel_b),
            "quat": quat,
            "euler": euler_from_dcm(c_nb),
            "rate_b": f.get("angular") @ _D,
            "datum": datum,
        }
    return out


# --------------------------------------------------------------------------------------
# Recorded output of the fusion node -> solution
# --------------------------------------------------------------------------------------

def _estimate_datum(llh, pos_enu):
    """The datum ``d`` with ``llh_to_enu(llh, d) = pos_enu`` (fixed-point, a few steps)."""
    d = earth.enu_to_llh(-np.asarray(pos_enu, dtype=float), llh)  # first guess
    d = np.asarray(d, dtype=float)
    for _ in range(6):
        r = earth.llh_to_enu(llh, d) - pos_enu
        if np.max(np.abs(r)) < 1e-9:
            break
        d = earth.enu_to_llh(r, d)
    return d


def odometry_bag_to_solution(path, *, odometry_topic="/odometry/filtered",
                             fix_topic="/fix/filtered", gyro_bias_topic="/imu/bias/gyro",
                             accel_bias_topic="/imu/bias/accel", outage_topic="/gnss/outage",
                             imu_convention="flu", datum=None) -> dict:
    """The solution (``pipeline.SOLUTION_COLUMNS`` -> (n,) arrays) of a recorded output bag.

    Rows are the stamps present on both ``odometry_topic`` and ``fix_topic`` (matched by the
    exact header stamp), in increasing order (duplicates dropped, the first kept).

    - ``t``: the header stamp, s.
    - ``lat, lon, h``: from the NavSatFix (exact; not from the ENU pose).
    - ``vn, ve, vd``: the Odometry twist (base_link FLU) rotated to NED with the orientation:
      ``v_n = C_b^n D v_flu``.
    - ``roll, pitch, yaw``: of ``C_n^b = D R^T A`` (``R`` the pose orientation, ``A = T N``
      the map axes at the datum, as :mod:`ins_gnss_fusion.ros.conversions` publishes them;
      the datum is ``datum`` (rad, rad, m) or, when None, solved from the first row's pose
      position and fix).
    - ``bg*``, ``ba*``: the bias Vector3Stamped at the same stamp, ``imu_convention`` 'flu'
      (converted to FRD) or 'frd'; NaN when missing.
    - ``lat_std, lon_std, h_std``: m, ``sqrt`` of the fix covariance's N, E, U diagonal (ENU
      m^2).
    - ``vn_std, ve_std, vd_std``: the twist covariance's linear block (base_link FLU) rotated
      to NED, ``(C_b^n D) C_flu (C_b^n D)^T``, square roots of the diagonal.
    - ``roll_std, pitch_std, yaw_std``: from the pose covariance's orientation block, read
      as the covariance of a small rotation of the body about the map's axes (what
      :mod:`ins_gnss_fusion.ros.conversions` publishes): mapped to the local NED axes
      (``A^T C A``) and to the Euler angles to first order, ``d(euler) = E(euler)^-1 C_n^b
      d(theta_n)`` (``E`` maps Euler-angle rates to body rates); square roots of the
      diagonal. First-order exact for that reading (not near pitch +-90 deg); for a node
      that put roll/pitch/yaw variances there instead it is an approximation.
    - ``gnss_on``: 0 when the last ``outage_topic`` Bool (``data`` true = outage) received at
      or before the row's message was received (bag log times: both are recorded by the
      same recorder, std_msgs/Bool has no stamp) says outage, else 1 (1 when none).
    """
    from ..solution import SOLUTION_COLUMNS

    if imu_convention not in ("flu", "frd"):
        raise BagError(f"imu_convention must be 'flu' or 'frd', got {imu_convention!r}")
    ts = _typestore()
    wanted = {odometry_topic, fix_topic, gyro_bias_topic, accel_bias_topic, outage_topic}
    data = _read_topics(path, wanted)
    for need in (odometry_topic, fix_topic):
        if need not in data:
            raise BagError(f"{path}: topic {need} not in the bag")
    odo, fix = _Fields(data[odometry_topic], ts), _Fields(data[fix_topic], ts)
    odo_ns, fix_ns = odo.stamp_ns(), fix.stamp_ns()
    # rows: stamps on both topics, increasing, the first message of a repeated stamp
    ns, ko = np.unique(odo_ns, return_index=True)
    fu, kf_all = np.unique(fix_ns, return_index=True)
    keep = np.isin(ns, fu)
    ns, ko = ns[keep], ko[keep]
    kf = kf_all[np.searchsorted(fu, ns)]
    n = len(ns)
    sol = {c: np.full(n, np.nan) for c in SOLUTION_COLUMNS}
    if n == 0:
        sol["gnss_on"] = np.ones(0)
        return sol
    sol["t"] = _seconds(ns)
    llh = _llh_of(fix)[kf]
    sol["lat"], sol["lon"], sol["h"] = llh[:, 0], llh[:, 1], llh[:, 2]

    pos_enu = odo.get("position")[ko]
    if datum is None:
        datum = _estimate_datum(llh[0], pos_enu[0])
    datum = np.asarray(datum, dtype=float)
    r = Rotation.from_quat(odo.get("orientation")[ko]).as_matrix()
    a = _map_rotation(llh, datum)
    c_nb = _D @ np.swapaxes(r, -1, -2) @ a                 # (n, 3, 3)
    c_bn = np.swapaxes(c_nb, -1, -2)
    euler = euler_from_dcm(c_nb)
    sol["roll"], sol["pitch"], sol["yaw"] = euler[:, 0], euler[:, 1], euler[:, 2]
    m_v = c_bn @ _D                                          # FLU body -> NED
    v_n = np.einsum("nij,nj->ni", m_v, odo.get("linear")[ko])
    sol["vn"], sol["ve"], sol["vd"] = v_n[:, 0], v_n[:, 1], v_n[:, 2]

    # standard deviations
    fcov = fix.get("position_covariance")[kf].reshape(-1, 3, 3)
    sol["lat_std"] = np.sqrt(np.maximum(fcov[:, 1, 1], 0.0))
    sol["lon_std"] = np.sqrt(np.maximum(fcov[:, 0, 0], 0.0))
    sol["h_std"] = np.sqrt(np.maximum(fcov[:, 2, 2], 0.0))
    tcov = odo.get("twist_covariance")[ko].reshape(-1, 6, 6)[:, 0:3, 0:3]
    vcov = m_v @ tcov @ np.swapaxes(m_v, -1, -2)
    vstd = np.sqrt(np.maximum(np.diagonal(vcov, axis1=1, axis2=2), 0.0))
    sol["vn_std"], sol["ve_std"], sol["vd_std"] = vstd[:, 0], vstd[:, 1], vstd[:, 2]
    pcov = odo.get("pose_covariance")[ko].reshape(-1, 6, 6)[:, 3:6, 3:6]
    ncov = np.swapaxes(a, -1, -2) @ pcov @ a               # map axes -> local NED axes
    jac = _euler_jacobian(euler) @ c_nb                      # d(euler)/d(theta_n)
    ecov = jac @ ncov @ np.swapaxes(jac, -1, -2)
    estd = np.sqrt(np.maximum(np.diagonal(ecov, axis1=1, axis2=2), 0.0))
    sol["roll_std"], sol["pitch_std"], sol["yaw_std"] = estd[:, 0], estd[:, 1], estd[:, 2]

    # biases, matched by stamp
    for topic, cols in ((gyro_bias_topic, ("bgx", "bgy", "bgz")),
                        (accel_bias_topic, ("bax", "bay", "baz"))):
        if topic not in data:
            continue
        fb = _Fields(data[topic], ts)
        b = _by_stamp(fb.stamp_ns(), fb.get("vector"), ns, 3)
        if imu_convention == "flu":
            b = b @ _D
        for i, c in enumerate(cols):
            sol[c] = b[:, i]

    # gnss_on from the outage state, by log (receive) time
    gnss_on = np.ones(n)
    if outage_topic in data and len(data[outage_topic]):
        tp = data[outage_topic]
        o_log = np.asarray(tp.log, dtype=np.int64)
        o_val = np.array([bool(m.data) for m in tp.messages(ts)])
        order = np.argsort(o_log, kind="stable")
        o_log, o_val = o_log[order], o_val[order]
        row_log = odo.log[ko]
        idx = np.searchsorted(o_log, row_log, side="right") - 1
        has = idx >= 0
        gnss_on[has] = np.where(o_val[idx[has]], 0.0, 1.0)
    sol["gnss_on"] = gnss_on
    return sol


def _euler_jacobian(euler):
    """``E^-1`` of the ZYX Euler angles ``euler`` (n, 3); shape (n, 3, 3).

    For ZYX Euler angles (roll phi, pitch theta, yaw psi) of C_n^b, the body rate is
    ``w_b = E (dphi, dtheta, dpsi)`` with ``E = [[1, 0, -s_theta], [0, c_phi, s_phi
    c_theta], [0, -s_phi, c_phi c_theta]]``. A small rotation ``d(theta_n)`` of the body
    about navigation axes is ``C_n^b d(theta_n)`` about the body axes, so
    ``d(euler) = E^-1 C_n^b d(theta_n)``; this function returns ``E^-1``.
    """
    phi, theta = euler[:, 0], euler[:, 1]
    sp, cp = np.sin(phi), np.cos(phi)
    st, ct = np.sin(theta), np.cos(theta)
    ct = np.where(np.abs(ct) < 1e-9, 1e-9, ct)
    e_inv = np.zeros((len(phi), 3, 3))
    e_inv[:, 0, 0] = 1.0
    e_inv[:, 0, 1] = sp * st / ct
    e_inv[:, 0, 2] = cp * st / ct
    e_inv[:, 1, 1] = cp
    e_inv[:, 1, 2] = -sp
    e_inv[:, 2, 1] = sp / ct
    e_inv[:, 2, 2] = cp / ct
    return e_inv


def iter_bag(path, topics=None) -> Iterator[tuple[str, str, int, bytes]]:
    """``(topic, msgtype, log time ns, raw CDR bytes)`` of a bag in log-time order."""
    reader = _open_reader(path)
    try:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, stamp, data in reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, stamp, bytes(data)
    finally:
        reader.close()
