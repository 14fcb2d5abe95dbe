"""The fusion node's outputs: one solution epoch as messages and a transform.

One solution epoch as Odometry, NavSatFix, the bias vectors and the map -> base_link
transform (``publish_tf: map_to_base_link``; the map -> odom of ``map_to_odom`` is
:mod:`ins_gnss_fusion.ros.map_odom`'s, on the broadcaster made here).

Frames and covariances follow :mod:`ins_gnss_fusion.frames` (REP-103/105): the pose is
``base_link`` in the ENU tangent plane of the datum (``map``), the twist in ``base_link``
(FLU), the fix is of ``base_link`` with an ENU covariance, the biases are in the IMU's own
axes and frame id.
"""
import math

import numpy as np
from geometry_msgs.msg import TransformStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import NavSatFix, NavSatStatus

from .. import frames
from ..core import earth
from ..core.attitude import dcm_from_quat
from ..transforms import Transform

OUTPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)


class SolutionPublisher:
    """Publishers and reused messages of the solution topics of ``node``."""

    def __init__(self, node, event_callbacks=None):
        """``event_callbacks(topic)``: the PublisherEventCallbacks of a topic, or None."""
        def pub(msg_type, topic):
            events = event_callbacks(topic) if event_callbacks is not None else None
            return node.create_publisher(msg_type, topic, OUTPUT_QOS, event_callbacks=events)

        self._pub_odom = pub(Odometry, "odometry/filtered")
        self._pub_fix = pub(NavSatFix, "fix/filtered")
        self._pub_bg = pub(Vector3Stamped, "imu/bias/gyro")
        self._pub_ba = pub(Vector3Stamped, "imu/bias/accel")
        self.tf_broadcaster = None
        try:
            from tf2_ros import TransformBroadcaster   # on a ROS install, not in the wheels
            self.tf_broadcaster = TransformBroadcaster(node)
        except ImportError:
            # said once at start: a TF that silently never comes is a day lost
            node.get_logger().warning(
                "tf2_ros does not import (the pip wheels have no tf2_ros): no TF is "
                "broadcast (neither map -> base_link nor map -> odom); odometry/filtered "
                "carries the pose of base_link in map and, with publish_tf: map_to_odom, "
                "the map_to_odom topic the map -> odom transform")
        self._odom = Odometry()
        self._navsat = NavSatFix()
        self._navsat.status.status = NavSatStatus.STATUS_FIX
        self._navsat.status.service = NavSatStatus.SERVICE_GPS
        self._navsat.position_covariance_type = NavSatFix.COVARIANCE_TYPE_KNOWN
        self._vg = Vector3Stamped()
        self._va = Vector3Stamped()

    def publish(self, stamp, nav, P, rate, datum, frames_cfg, gnss_on=True):
        """Publish one epoch.

        ``stamp`` (sec, nanosec); ``nav`` NavState; ``P`` 21 x 21; ``rate`` (w_ib_b FRD
        rad/s, averaging period s); ``datum`` llh of map; ``frames_cfg`` the node section
        (frames, convention, tf); ``gnss_on`` False while dead-reckoning: the NavSatFix's
        status is then STATUS_NO_FIX (no GNSS fix aids it; its covariance says how far it
        may be off). Returns False (nothing published) when an output is not finite.
        """
        odom = self._odometry(nav, P, rate, datum, frames_cfg)
        if odom is None:
            return False
        sec, nsec = stamp
        for msg in (self._odom, self._navsat, self._vg, self._va):
            msg.header.stamp.sec = sec
            msg.header.stamp.nanosec = nsec
        self._odom.header.frame_id = frames_cfg.map_frame
        self._pub_odom.publish(self._odom)
        self._fill_fix(nav, P, frames_cfg.base_frame)
        self._navsat.status.status = (NavSatStatus.STATUS_FIX if gnss_on
                                      else NavSatStatus.STATUS_NO_FIX)
        self._pub_fix.publish(self._navsat)
        self._publish_biases(nav, frames_cfg)
        if self.tf_broadcaster is not None and frames_cfg.publish_tf == "map_to_base_link":
            self._send_tf(stamp, frames_cfg)
        return True

    def base_pose(self):
        """The pose of base_link in map last published, as a ``transforms.Transform``."""
        p, o = self._odom.pose.pose.position, self._odom.pose.pose.orientation
        return Transform(np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]))

    def _odometry(self, nav, P, rate, datum, cfg):
        quat = nav.quat
        llh = nav.llh
        h_map, mat_map = frames.map_rotation(llh, datum)
        ori = frames.map_orientation(quat, h_map)
        mat_bn = dcm_from_quat(quat)
        pose_cov = frames.pose_covariance(P, quat, mat_map, mat_bn)
        vel_b = mat_bn @ nav.vel_n
        w_ib, period = rate
        if period <= 0.0:
            period = 1.0 / cfg.output_rate
        lat = llh[0]
        w_eb = w_ib - mat_bn @ np.array([earth.OMEGA_IE * math.cos(lat), 0.0,
                                         -earth.OMEGA_IE * math.sin(lat)])
        twist_cov = frames.twist_covariance(P, quat, vel_b, cfg.gyro_arw, period, mat_bn)
        east, north, up = (float(v) for v in earth.llh_to_enu(llh, datum))
        if not (math.isfinite(east + north + up + sum(ori)) and np.isfinite(pose_cov).all()
                and np.isfinite(twist_cov).all() and np.isfinite(w_eb).all()):
            return None
        od = self._odom
        od.child_frame_id = cfg.base_frame
        pose = od.pose.pose
        pose.position.x, pose.position.y, pose.position.z = east, north, up
        o = pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in ori)
        od.pose.covariance = pose_cov.ravel()
        lin = frames.flu_frd(vel_b)
        ang = frames.flu_frd(w_eb)
        tw = od.twist.twist
        tw.linear.x, tw.linear.y, tw.linear.z = (float(v) for v in lin)
        tw.angular.x, tw.angular.y, tw.angular.z = (float(v) for v in ang)
        od.twist.covariance = twist_cov.ravel()
        return od

    def _fill_fix(self, nav, P, base_frame):
        nf = self._navsat
        nf.header.frame_id = base_frame
        nf.latitude = math.degrees(nav.llh[0])
        nf.longitude = math.degrees(nav.llh[1])
        nf.altitude = float(nav.llh[2])
        nf.position_covariance = frames.navsat_covariance(P).ravel()

    def _publish_biases(self, nav, cfg):
        bg, ba = nav.gyro_bias, nav.accel_bias
        if cfg.imu_convention == "flu":
            bg, ba = frames.flu_frd(bg), frames.flu_frd(ba)
        frame = cfg.imu_frame or cfg.base_frame
        for m, b, pub in ((self._vg, bg, self._pub_bg), (self._va, ba, self._pub_ba)):
            m.header.frame_id = frame
            m.vector.x, m.vector.y, m.vector.z = (float(v) for v in b)
            pub.publish(m)

    def _send_tf(self, stamp, cfg):
        od = self._odom
        tfm = TransformStamped()
        tfm.header.stamp.sec, tfm.header.stamp.nanosec = offset_stamp(
            stamp, cfg.transform_time_offset)
        tfm.header.frame_id = cfg.map_frame
        tfm.child_frame_id = cfg.base_frame
        p = od.pose.pose.position
        tfm.transform.translation.x, tfm.transform.translation.y = p.x, p.y
        tfm.transform.translation.z = p.z
        tfm.transform.rotation = od.pose.pose.orientation
        self.tf_broadcaster.sendTransform(tfm)


def offset_stamp(stamp, offset):
    """``stamp`` (sec, nanosec) plus ``offset`` s, to the nanosecond.

    The transforms' stamp (``transform_time_offset``, as robot_localization's).
    """
    sec, nsec = divmod(stamp[0] * 1_000_000_000 + stamp[1] + round(offset * 1e9),
                       1_000_000_000)
    return int(sec), int(nsec)
