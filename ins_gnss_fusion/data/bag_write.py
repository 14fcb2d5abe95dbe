"""Writing rosbag2 files of the bag contract with ``rosbags``, from arrays.

No rclpy. :func:`write_bag` writes a bag of the contract
(:mod:`ins_gnss_fusion.data.bag_contract`: topics, frames, stamps, storage) from plain
arrays in the core's conventions (:class:`ImuSeries`, :class:`FixSeries`, optional
:class:`VelocitySeries` and :class:`TruthSeries`): any source of IMU samples and fixes can
reuse it. :func:`ins_gnss_fusion.data.turin_bag.convert_dataset` is the Turin dataset's
caller: it selects the span, makes the covariances from the dataset's figures and writes the
custom data (:data:`CUSTOM_KEYS`).

Optional, for sensors that are not the body frame: :attr:`ImuSeries.frame_id` (default
``base_link``, the contract's) names the IMU messages' frame, and ``static_transforms``
(:class:`StaticTransform`) adds one ``tf2_msgs/msg/TFMessage`` on ``/tf_static``, stamped at
the bag's first stamp and recorded with the QoS a ``/tf_static`` publisher offers (reliable,
transient local, keep last 1: :func:`tf_static_qos`), e.g. ``base_link -> imu_link`` with the
IMU's mounting. Without them the bag is byte for byte what it was.
"""
from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..core import earth
from ..core.attitude import dcm_from_quat
from ..frames import (FLU_FRD, NED_ENU, cov_enu_ned, cov_flu_frd, enu_flu_quaternion,
                      map_rotation_matrices, rate_wrt_map)
from ..stamps import NS_PER_S, stamps_from_seconds
from .bag_contract import (BASE_FRAME, GNSS_FRAME, IMU_FRAME, MAP_FRAME, ODOM_FRAME,
                           TOPIC_FIX, TOPIC_IMU, TOPIC_WHEEL,
                           TOPIC_TRUTH_FIX, TOPIC_TRUTH_ODOM, TOPIC_VEL, UNMEASURED_VARIANCE,
                           BagError)
from .cdr import LAYOUTS, padded, typestore
from .cdr_write import checked_rows, layout_rows

__all__ = ["ImuSeries", "FixSeries", "VelocitySeries", "TruthSeries", "WheelSeries",
           "StaticTransform", "BagWriteResult", "CUSTOM_KEYS", "TOPIC_TF_STATIC", "tf_static_qos", "write_bag"]

#: The static transforms topic (tf2_msgs/msg/TFMessage), written when asked.
TOPIC_TF_STATIC = "/tf_static"

#: The custom_data keys written by ``turin_bag.convert_dataset`` (values are strings; JSON where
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

_COUNT_ORDER = (TOPIC_IMU, TOPIC_FIX, TOPIC_VEL, TOPIC_TRUTH_ODOM, TOPIC_TRUTH_FIX,
                TOPIC_WHEEL, TOPIC_TF_STATIC)
_BAG_FILE_SUFFIXES = (".mcap", ".db3", ".db3-wal", ".db3-shm", ".db3-journal", ".zstd")
_STATUS_FIX, _SERVICE_GPS = 0, 1                 # sensor_msgs/NavSatStatus
_COV_UNKNOWN, _COV_DIAGONAL_KNOWN, _COV_KNOWN = 0, 2, 3   # NavSatFix covariance types


# --------------------------------------------------------------------------------------
# The inputs: arrays in the core's conventions (NED, FRD, radians, seconds)
# --------------------------------------------------------------------------------------

@dataclass
class ImuSeries:
    """IMU samples for ``/imu/data``.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Stamps, s.
    gyro, accel : ndarray, shape (n, 3)
        Angular rate w.r.t. inertial space (rad/s) and specific force (m/s^2), body FRD.
    gyro_cov, accel_cov : ndarray, shape (3, 3)
        White-noise covariance of one sample, FRD (for a noise density ``arw``:
        ``diag(arw^2 * rate)``).
    frame_id : str
        ``header.frame_id`` of the messages: ``base_link`` (the contract: the IMU is the body
        frame), or the sensor's own frame (e.g. ``imu_link``, with its mounting on
        ``/tf_static``) when the data are in the sensor's axes.
    """

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    gyro_cov: np.ndarray
    accel_cov: np.ndarray
    frame_id: str = IMU_FRAME


@dataclass
class FixSeries:
    """GNSS fixes for ``/gnss/fix_raw``.

    Stamps ``t`` (m,) s; antenna ``llh`` (m, 3) rad, rad, m; position covariance ``cov_ned``
    (m, 3, 3) or one (3, 3) for all, NED m^2; ``status`` (m,) ``NavSatStatus`` values (-1 no
    fix, 0 fix, 1 SBAS, 2 GBAS), None: 0.
    """

    t: np.ndarray
    llh: np.ndarray
    cov_ned: np.ndarray
    status: np.ndarray | None = None


@dataclass
class VelocitySeries:
    """GNSS velocities for ``/gnss/vel_raw``.

    Stamps ``t`` (k,) s; ``vel_ned`` (k, 3) m/s w.r.t. the Earth; its covariance ``cov_ned``
    (k, 3, 3) or one (3, 3), NED (m/s)^2.
    """

    t: np.ndarray
    vel_ned: np.ndarray
    cov_ned: np.ndarray


@dataclass
class WheelSeries:
    """Wheel odometry for ``/wheel/odometry``.

    Stamps ``t`` (k,) s; forward ``speed`` (k,) m/s; ``yaw_rate`` (k,) rad/s about down
    (FRD, the core's sign; written about up) or None (written 0, its variance 0); the
    one-sigma ``speed_std`` (m/s) and ``yaw_rate_std`` (rad/s), None: the covariance is
    zeros (the odometer gives none).
    """

    t: np.ndarray
    speed: np.ndarray
    yaw_rate: np.ndarray | None = None
    speed_std: float | None = None
    yaw_rate_std: float | None = None


@dataclass
class TruthSeries:
    """The true trajectory for ``/ground_truth/odometry`` and ``/ground_truth/fix``.

    Attributes
    ----------
    t : ndarray, shape (p,)
        Stamps, s.
    llh : ndarray, shape (p, 3)
        Position of base_link, rad, rad, m.
    vel_ned : ndarray, shape (p, 3)
        NED velocity, m/s.
    quat_nb : ndarray, shape (p, 4)
        Attitude quaternion of C_n^b, scalar last.
    """

    t: np.ndarray
    llh: np.ndarray
    vel_ned: np.ndarray
    quat_nb: np.ndarray


@dataclass
class StaticTransform:
    """One static transform for ``/tf_static``: the pose of ``child`` in ``parent``.

    Attributes
    ----------
    parent, child : str
        ``header.frame_id`` and ``child_frame_id`` (e.g. ``base_link``, ``imu_link``).
    translation : array_like, shape (3,)
        Origin of ``child`` in ``parent`` (m, the parent's REP-103 axes).
    rotation : array_like, shape (4,)
        Hamilton quaternion ``(x, y, z, w)`` of the rotation ``R`` with ``v_parent = R
        v_child`` (as tf: REP-103 frames).
    """

    parent: str
    child: str
    translation: Any = (0.0, 0.0, 0.0)
    rotation: Any = (0.0, 0.0, 0.0, 1.0)


def tf_static_qos():
    """The QoS a tf2 static broadcaster offers, as a rosbags ``Qos``.

    Reliable, transient local, keep last 1 (durations infinite, as ``ros2 bag record`` writes
    them).
    """
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)
    infinite = QosTime(sec=9223372036, nsec=854775807)
    return Qos(history=QosHistory.KEEP_LAST, depth=1, reliability=QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL, deadline=infinite, lifespan=infinite,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=infinite,
               avoid_ros_namespace_conventions=False)


@dataclass
class BagWriteResult:
    """What :func:`write_bag` wrote.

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
        Writing (conversion) time, s.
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
# Messages
# --------------------------------------------------------------------------------------

def _no_negative_zero(values):
    """``values + 0.0``: a -0.0 from a sign flip becomes 0.0.

    The bytes are then the same as before.
    """
    return np.asarray(values, dtype=float) + 0.0


class _MessageBuilder:
    """Serialized, padded messages of each topic from arrays (one generator per topic)."""

    def __init__(self):
        self.store = typestore()
        types = self.store.types
        self.Time = types["builtin_interfaces/msg/Time"]
        self.Header = types["std_msgs/msg/Header"]
        self.Vector3 = types["geometry_msgs/msg/Vector3"]
        self.Quaternion = types["geometry_msgs/msg/Quaternion"]
        self.Point = types["geometry_msgs/msg/Point"]
        self.Pose = types["geometry_msgs/msg/Pose"]
        self.PoseWC = types["geometry_msgs/msg/PoseWithCovariance"]
        self.Twist = types["geometry_msgs/msg/Twist"]
        self.TwistWC = types["geometry_msgs/msg/TwistWithCovariance"]
        self.TwistWCS = types["geometry_msgs/msg/TwistWithCovarianceStamped"]
        self.Imu = types["sensor_msgs/msg/Imu"]
        self.NavSatFix = types["sensor_msgs/msg/NavSatFix"]
        self.NavSatStatus = types["sensor_msgs/msg/NavSatStatus"]
        self.Odometry = types["nav_msgs/msg/Odometry"]

    def _header(self, sec, nanosec, frame):
        return self.Header(stamp=self.Time(sec=int(sec), nanosec=int(nanosec)),
                           frame_id=frame)

    def _vector(self, xyz):
        return self.Vector3(x=xyz[0], y=xyz[1], z=xyz[2])

    def imu(self, sec, nanosec, gyro_flu, accel_flu, gyro_cov, accel_cov, frame=IMU_FRAME):
        orientation_cov = np.zeros(9)
        orientation_cov[0] = -1.0

        def layout(lo, hi):
            return layout_rows(LAYOUTS["sensor_msgs/msg/Imu"], sec[lo:hi], nanosec[lo:hi],
                               frame, {"orientation": (0.0, 0.0, 0.0, 1.0),
                                       "orientation_cov": orientation_cov,
                                       "angular_velocity": gyro_flu[lo:hi],
                                       "angular_velocity_cov": gyro_cov,
                                       "linear_acceleration": accel_flu[lo:hi],
                                       "linear_acceleration_cov": accel_cov})
        return checked_rows(len(sec), layout, self._imu_messages(
            sec, nanosec, gyro_flu, accel_flu, gyro_cov, accel_cov, orientation_cov, frame))

    def _imu_messages(self, sec, nanosec, gyro_flu, accel_flu, gyro_cov, accel_cov,
                      orientation_cov, frame):
        serialize = self.store.serialize_cdr
        orientation = self.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        for k in range(len(sec)):          # (a row at a time: only the first is needed)
            msg = self.Imu(header=self._header(sec[k], nanosec[k], frame),
                           orientation=orientation, orientation_covariance=orientation_cov,
                           angular_velocity=self._vector(gyro_flu[k].tolist()),
                           angular_velocity_covariance=gyro_cov,
                           linear_acceleration=self._vector(accel_flu[k].tolist()),
                           linear_acceleration_covariance=accel_cov)
            yield padded(serialize(msg, "sensor_msgs/msg/Imu"))

    def navsatfix(self, sec, nanosec, frame, llh, cov_enu, cov_type, status):
        lat, lon = np.degrees(llh[:, 0]), np.degrees(llh[:, 1])

        def layout(lo, hi):
            return layout_rows(LAYOUTS["sensor_msgs/msg/NavSatFix"], sec[lo:hi],
                               nanosec[lo:hi], frame, {
                                   "status": status[lo:hi], "service": _SERVICE_GPS,
                                   "latitude": lat[lo:hi], "longitude": lon[lo:hi],
                                   "altitude": llh[lo:hi, 2],
                                   "position_covariance": cov_enu[lo:hi],
                                   "position_covariance_type": cov_type[lo:hi]})
        return checked_rows(len(sec), layout, self._navsatfix_messages(
            sec, nanosec, frame, lat, lon, llh[:, 2], cov_enu, cov_type, status))

    def _navsatfix_messages(self, sec, nanosec, frame, lat, lon, h, cov_enu, cov_type,
                            status):
        serialize = self.store.serialize_cdr
        for k in range(len(sec)):
            fix_status = self.NavSatStatus(status=int(status[k]), service=_SERVICE_GPS)
            msg = self.NavSatFix(header=self._header(sec[k], nanosec[k], frame),
                                 status=fix_status, latitude=float(lat[k]),
                                 longitude=float(lon[k]), altitude=float(h[k]),
                                 position_covariance=cov_enu[k],
                                 position_covariance_type=int(cov_type[k]))
            yield padded(serialize(msg, "sensor_msgs/msg/NavSatFix"))

    def twist_enu(self, sec, nanosec, vel_enu, cov6):
        def layout(lo, hi):
            return layout_rows(LAYOUTS["geometry_msgs/msg/TwistWithCovarianceStamped"],
                               sec[lo:hi], nanosec[lo:hi], GNSS_FRAME,
                               {"linear": vel_enu[lo:hi], "angular": 0.0,
                                "covariance": cov6[lo:hi]})
        return checked_rows(len(sec), layout, self._twist_messages(sec, nanosec, vel_enu, cov6))

    def _twist_messages(self, sec, nanosec, vel_enu, cov6):
        serialize = self.store.serialize_cdr
        zero = self.Vector3(x=0.0, y=0.0, z=0.0)
        for k in range(len(sec)):
            twist = self.Twist(linear=self._vector(vel_enu[k].tolist()), angular=zero)
            msg = self.TwistWCS(header=self._header(sec[k], nanosec[k], GNSS_FRAME),
                                twist=self.TwistWC(twist=twist, covariance=cov6[k]))
            yield padded(serialize(msg, "geometry_msgs/msg/TwistWithCovarianceStamped"))

    def tf_static(self, sec, nanosec, transforms):
        """One TFMessage holding every static transform, all stamped ``sec, nanosec``."""
        types = self.store.types
        stamped = []
        for tf in transforms:
            p = [float(v) for v in np.asarray(tf.translation, dtype=float).reshape(3)]
            q = np.asarray(tf.rotation, dtype=float).reshape(4)
            q = [float(v) for v in q / np.linalg.norm(q)]
            transform = types["geometry_msgs/msg/Transform"](
                translation=self.Vector3(x=p[0], y=p[1], z=p[2]),
                rotation=self.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))
            stamped.append(types["geometry_msgs/msg/TransformStamped"](
                header=self._header(sec[0], nanosec[0], tf.parent),
                child_frame_id=tf.child, transform=transform))
        msg = types["tf2_msgs/msg/TFMessage"](transforms=stamped)
        yield padded(self.store.serialize_cdr(msg, "tf2_msgs/msg/TFMessage"))

    def odometry(self, sec, nanosec, pos_enu, quat_ros, vel_flu, rate_flu):
        def layout(lo, hi):
            return layout_rows(LAYOUTS["nav_msgs/msg/Odometry"], sec[lo:hi], nanosec[lo:hi],
                               MAP_FRAME, {"child_frame_id": BASE_FRAME,
                                           "position": pos_enu[lo:hi],
                                           "orientation": quat_ros[lo:hi],
                                           "pose_covariance": 0.0,
                                           "linear": vel_flu[lo:hi],
                                           "angular": rate_flu[lo:hi],
                                           "twist_covariance": 0.0})
        return checked_rows(len(sec), layout, self._odometry_messages(
            sec, nanosec, pos_enu, quat_ros, vel_flu, rate_flu))

    def _odometry_messages(self, sec, nanosec, pos_enu, quat_ros, vel_flu, rate_flu):
        serialize = self.store.serialize_cdr
        zero36 = np.zeros(36)
        for k in range(len(sec)):
            p, q = pos_enu[k].tolist(), quat_ros[k].tolist()
            pose = self.Pose(position=self.Point(x=p[0], y=p[1], z=p[2]),
                             orientation=self.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))
            twist = self.Twist(linear=self._vector(vel_flu[k].tolist()),
                               angular=self._vector(rate_flu[k].tolist()))
            msg = self.Odometry(header=self._header(sec[k], nanosec[k], MAP_FRAME),
                                child_frame_id=BASE_FRAME,
                                pose=self.PoseWC(pose=pose, covariance=zero36),
                                twist=self.TwistWC(twist=twist, covariance=zero36))
            yield padded(serialize(msg, "nav_msgs/msg/Odometry"))

    def wheel_odometry(self, sec, nanosec, speed, yaw_rate_flu, cov36):
        serialize = self.store.serialize_cdr
        pose = self.PoseWC(pose=self.Pose(position=self.Point(x=0.0, y=0.0, z=0.0),
                                          orientation=self.Quaternion(x=0.0, y=0.0, z=0.0,
                                                                      w=1.0)),
                           covariance=np.zeros(36))
        speed, rate = speed.tolist(), yaw_rate_flu.tolist()
        for k in range(len(sec)):
            twist = self.Twist(linear=self.Vector3(x=speed[k], y=0.0, z=0.0),
                               angular=self.Vector3(x=0.0, y=0.0, z=rate[k]))
            msg = self.Odometry(header=self._header(sec[k], nanosec[k], ODOM_FRAME),
                                child_frame_id=BASE_FRAME, pose=pose,
                                twist=self.TwistWC(twist=twist, covariance=cov36[k]))
            yield padded(serialize(msg, "nav_msgs/msg/Odometry"))


# --------------------------------------------------------------------------------------
# The generic writer
# --------------------------------------------------------------------------------------

def _per_row(cov, n):
    """A (3, 3) or (n, 3, 3) covariance as (n, 3, 3)."""
    return np.broadcast_to(np.asarray(cov, dtype=float), (n, 3, 3))


def _fix_covariances(cov_ned, n):
    """ENU covariances (n, 9) and their NavSatFix types (DIAGONAL_KNOWN when diagonal)."""
    cov_enu = _no_negative_zero(cov_enu_ned(_per_row(cov_ned, n)))
    off_diagonal = cov_enu * (1.0 - np.eye(3))
    cov_type = np.where(np.any(off_diagonal != 0.0, axis=(1, 2)), _COV_KNOWN,
                        _COV_DIAGONAL_KNOWN)
    return cov_enu.reshape(n, 9), cov_type


def _velocity_covariances(cov_ned, n):
    """6 x 6 twist covariances (n, 36): ENU linear block, unmeasured angular block."""
    cov6 = np.zeros((n, 6, 6))
    cov6[:, 0:3, 0:3] = _no_negative_zero(cov_enu_ned(_per_row(cov_ned, n)))
    cov6[:, 3:6, 3:6] = np.eye(3) * UNMEASURED_VARIANCE
    return cov6.reshape(n, 36)


def _truth_messages(build, truth, datum):
    """The two truth streams' arguments: odometry (map at ``datum``) and the true fix."""
    t = np.asarray(truth.t, dtype=float)
    llh = np.asarray(truth.llh, dtype=float).reshape(-1, 3)
    quat_nb = np.asarray(truth.quat_nb, dtype=float).reshape(-1, 4)
    mat_nb = dcm_from_quat(quat_nb)
    mat_map = map_rotation_matrices(llh, datum)
    pos_enu = earth.llh_to_enu(llh, datum) if len(t) else np.zeros((0, 3))
    quat_ros = enu_flu_quaternion(quat_nb, llh, datum)
    vel_flu = np.einsum("nij,nj->ni", mat_nb, np.asarray(truth.vel_ned, dtype=float)) @ FLU_FRD
    rate_flu = rate_wrt_map(t, mat_nb, mat_map) @ FLU_FRD
    sec, nanosec = stamps_from_seconds(t)
    n = len(t)
    return (build.odometry(sec, nanosec, pos_enu, quat_ros, vel_flu, rate_flu),
            build.navsatfix(sec, nanosec, BASE_FRAME, llh, np.zeros((n, 9)),
                            np.full(n, _COV_UNKNOWN), np.full(n, _STATUS_FIX)))


def _wheel_messages(build, wheel):
    """The wheel odometry stream's arguments: speed, FLU yaw rate, twist covariances."""
    t = np.asarray(wheel.t, dtype=float)
    n = len(t)
    rate = np.zeros(n) if wheel.yaw_rate is None else -np.asarray(wheel.yaw_rate, dtype=float)
    cov = np.zeros((n, 36))
    if wheel.speed_std is not None:
        cov[:, 0] = float(wheel.speed_std) ** 2
    if wheel.yaw_rate_std is not None and wheel.yaw_rate is not None:
        cov[:, 35] = float(wheel.yaw_rate_std) ** 2
    sec, nanosec = stamps_from_seconds(t)
    return sec, nanosec, build.wheel_odometry(sec, nanosec, np.asarray(wheel.speed, dtype=float),
                                              _no_negative_zero(rate), cov)


def _streams(imu, fixes, velocities, truth, datum, static_transforms=None, t_first=None,
             wheel=None):
    """``{topic: (msgtype, stamps s, message generator)}``, in connection order.

    The order is that of the bag's connections, which is also the order at equal stamps
    (``/tf_static``, when written, is stamped ``t_first`` and comes first).
    """
    build = _MessageBuilder()
    out = {}
    if static_transforms:
        sec, nanosec = stamps_from_seconds(np.array([t_first], dtype=float))
        out[TOPIC_TF_STATIC] = ("tf2_msgs/msg/TFMessage", sec, nanosec,
                                build.tf_static(sec, nanosec, list(static_transforms)))
    if velocities is not None:
        n = len(velocities.t)
        sec, nanosec = stamps_from_seconds(velocities.t)
        out[TOPIC_VEL] = ("geometry_msgs/msg/TwistWithCovarianceStamped", sec, nanosec,
                          build.twist_enu(sec, nanosec, np.asarray(velocities.vel_ned) @ NED_ENU,
                                          _velocity_covariances(velocities.cov_ned, n)))
    n = len(fixes.t)
    sec, nanosec = stamps_from_seconds(fixes.t)
    cov_enu, cov_type = _fix_covariances(fixes.cov_ned, n)
    status = np.full(n, _STATUS_FIX) if fixes.status is None else np.asarray(fixes.status)
    out[TOPIC_FIX] = ("sensor_msgs/msg/NavSatFix", sec, nanosec,
                      build.navsatfix(sec, nanosec, GNSS_FRAME,
                                      np.asarray(fixes.llh, dtype=float).reshape(-1, 3),
                                      cov_enu, cov_type, status))
    sec, nanosec = stamps_from_seconds(imu.t)
    out[TOPIC_IMU] = ("sensor_msgs/msg/Imu", sec, nanosec,
                      build.imu(sec, nanosec, np.asarray(imu.gyro) @ FLU_FRD,
                                np.asarray(imu.accel) @ FLU_FRD,
                                _no_negative_zero(cov_flu_frd(imu.gyro_cov)).ravel(),
                                _no_negative_zero(cov_flu_frd(imu.accel_cov)).ravel(),
                                imu.frame_id))
    if truth is not None:
        sec, nanosec = stamps_from_seconds(truth.t)
        odometry, true_fix = _truth_messages(build, truth, datum)
        out[TOPIC_TRUTH_ODOM] = ("nav_msgs/msg/Odometry", sec, nanosec, odometry)
        out[TOPIC_TRUTH_FIX] = ("sensor_msgs/msg/NavSatFix", sec, nanosec, true_fix)
    if wheel is not None:
        out[TOPIC_WHEEL] = ("nav_msgs/msg/Odometry",) + _wheel_messages(build, wheel)
    return out


def _merged_order(streams):
    """``(log time ns, stream index)`` of every message of ``streams``, by time.

    At equal times in the streams' order, and within a stream in its own order.
    """
    log_ns = [np.asarray(sec, dtype=np.int64) * NS_PER_S + np.asarray(nanosec, dtype=np.int64)
              for _, sec, nanosec, _ in streams.values()]
    which = np.concatenate([np.full(len(t), i) for i, t in enumerate(log_ns)])
    times = np.concatenate(log_ns)
    order = np.lexsort((which, times))        # (stable: each stream keeps its order)
    return zip(times[order].tolist(), which[order].tolist())


def storage_plugin(storage):
    from rosbags.rosbag2 import StoragePlugin
    plugins = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
    if storage not in plugins:
        raise BagError(f"storage must be 'mcap' or 'sqlite3', got {storage!r}")
    return plugins[storage]


def check_output(out: Path, force: bool):
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise BagError(f"{out}: exists and is not a bag directory")
        if not force and any(out.iterdir()):
            raise BagError(f"{out}: a bag (or other files) already exists there; "
                           f"refusing to overwrite without force")


def _install(tmp_bag: Path, out: Path):
    """Move the bag written in ``tmp_bag`` to ``out``, replacing only bag files there."""
    if out.is_dir():
        for p in out.iterdir():
            if p.name == "metadata.yaml" or p.name.endswith(_BAG_FILE_SUFFIXES):
                p.unlink()
        for p in tmp_bag.iterdir():
            p.replace(out / p.name)
        tmp_bag.rmdir()
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp_bag.replace(out)


def _write_messages(bag_dir, storage, custom_data, streams, progress):
    """Write ``streams`` merged by log time into a new bag at ``bag_dir``.

    ``streams`` is that of :func:`_streams`; returns the number of messages written.
    """
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, Writer
    total = sum(len(sec) for _, sec, _, _ in streams.values())
    every = max(1, total // 20)
    writer = Writer(bag_dir, version=9, storage_plugin=storage_plugin(storage))
    if storage == "mcap":
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    for key, value in custom_data.items():
        writer.set_custom_data(key, value)
    writer.open()
    written = 0
    try:
        connections = [writer.add_connection(topic, msgtype, typestore=typestore(),
                                             **({"offered_qos_profiles": [tf_static_qos()]}
                                                if topic == TOPIC_TF_STATIC else {}))
                       for topic, (msgtype, _, _, _) in streams.items()]
        messages = [iter(m) for _, _, _, m in streams.values()]
        for log_ns, priority in _merged_order(streams):
            writer.write(connections[priority], log_ns, next(messages[priority]))
            written += 1
            if progress is not None and written % every == 0:
                progress(written / total)
    except BaseException:
        writer.abort()
        raise
    writer.close()
    if progress is not None and written % every != 0:
        progress(1.0)
    return written


def write_bag(out_path, imu: ImuSeries, fixes: FixSeries,
              velocities: VelocitySeries | None = None, truth: TruthSeries | None = None, *,
              datum=None, custom_data: dict | None = None, storage: str = "mcap",
              progress: Callable[[float], Any] | None = None,
              force: bool = False,
              static_transforms: list[StaticTransform] | None = None,
              wheel: WheelSeries | None = None) -> BagWriteResult:
    """Write a bag of the contract from arrays.

    The contract is that of :mod:`ins_gnss_fusion.data.bag_contract`.

    Parameters
    ----------
    out_path : path-like
        The bag directory to create.
    imu : ImuSeries
        ``/imu/data``; at least one sample.
    fixes : FixSeries
        ``/gnss/fix_raw`` (may be empty).
    velocities : VelocitySeries, optional
        ``/gnss/vel_raw``; None: no such topic.
    truth : TruthSeries, optional
        ``/ground_truth/odometry`` and ``/ground_truth/fix``; None: no such topics.
    datum : array_like, shape (3,), optional
        The map origin (rad, rad, m) of the truth odometry; default the first truth point.
    custom_data : dict of str to str, optional
        The ``metadata.yaml`` custom data, written in this order.
    storage : {'mcap', 'sqlite3'}
        MCAP with zstd chunks (default) or sqlite3.
    progress : callable, optional
        ``progress(fraction)`` about every 5 % of the messages written (and at 1.0).
    force : bool
        Replace the bag files of an existing bag at ``out_path`` (other files there are
        kept); without it an existing non-empty ``out_path`` is refused.
    static_transforms : list of StaticTransform, optional
        Written as one ``/tf_static`` message (tf2_msgs/msg/TFMessage) at the first stamp of
        the bag, offered QoS reliable + transient local; None or empty: no such topic.
    wheel : WheelSeries, optional
        ``/wheel/odometry``; None: no such topic.

    Returns
    -------
    BagWriteResult

    Raises
    ------
    BagError
        Output exists (without ``force``), bad storage, no IMU sample, a non-finite stamp.
    """
    start_wall = time.perf_counter()
    storage_plugin(storage)
    out = Path(out_path)
    check_output(out, force)
    if len(imu.t) == 0:
        raise BagError("no IMU sample to write")
    series = [s for s in (imu, fixes, velocities, truth, wheel) if s is not None]
    all_t = np.concatenate([np.asarray(s.t, dtype=float) for s in series])
    if not np.all(np.isfinite(all_t)):
        raise BagError("cannot stamp a non-finite time")
    if truth is not None and datum is None and len(truth.t):
        datum = np.asarray(truth.llh, dtype=float)[0]
    streams = _streams(imu, fixes, velocities, truth, datum, static_transforms,
                       float(all_t.min()), wheel)
    tmp_root = out.parent / f".{out.name}.partial-{os.getpid()}"
    if tmp_root.exists():
        shutil.rmtree(tmp_root)
    tmp_root.mkdir(parents=True)
    try:
        _write_messages(tmp_root / out.name, storage, custom_data or {}, streams, progress)
        _install(tmp_root / out.name, out)
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)
    counts = {topic: len(streams[topic][1]) for topic in _COUNT_ORDER if topic in streams}
    size = sum(p.stat().st_size for p in out.iterdir() if p.is_file())
    return BagWriteResult(path=out, storage=storage, counts=counts, t_start=float(all_t.min()),
                          t_end=float(all_t.max()), wall_time=time.perf_counter() - start_wall,
                          size_bytes=size, custom_data=dict(custom_data or {}))
