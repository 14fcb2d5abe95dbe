"""REP-105's map -> odom from the fused pose and the robot's local odometry.

On a robot's TF tree the local odometry (wheel odometry, a local filter) owns ``odom ->
base_link``, and a global localizer that also published ``map -> base_link`` would give
base_link a second parent. With ``publish_tf: map_to_odom`` the node publishes what REP-105,
Nav2 and robot_localization's global instance expect instead::

    T_map_odom = T_map_base(t) (x) T_odom_base(t)^-1

``T_map_base(t)`` is the fused pose of the solution epoch at stamp ``t`` (the
``odometry/filtered`` pose), ``T_odom_base(t)`` the local odometry's pose at the same stamp,
from its ``nav_msgs/Odometry`` on the input ``odom`` (:class:`transforms.PoseBuffer`:
interpolated between the poses around ``t``; the latest pose held when the solution is
newer, by at most ``odom_max_age`` s, as robot_localization takes the latest ``odom ->
base_link`` from TF). The transform is stamped ``t + transform_time_offset`` (the stamp rule
of robot_localization's ``transform_time_offset``) and goes on TF where tf2_ros imports and,
always, on the topic ``map_to_odom`` (geometry_msgs/TransformStamped, the outputs' QoS), so
that it is there on a pip install without tf2 (and testable). The maths is
:mod:`ins_gnss_fusion.transforms`; the message checks
:func:`ins_gnss_fusion.ros.conversions.odometry_pose`.
"""
from typing import NamedTuple

from geometry_msgs.msg import TransformStamped

from .. import transforms
from .conversions import odometry_pose, stamp_to_sec
from .outputs import OUTPUT_QOS, offset_stamp

#: the output topic of the transform (relative: namespaced and remappable like the others)
TOPIC = "map_to_odom"
#: s of odom poses kept, beyond twice the sort window (the outputs trail the input by it)
SPAN = 5.0


class MapOdomConfig(NamedTuple):
    """The parameters of the map -> odom output (``config.NodeConfig`` fields)."""

    map_frame: str
    odom_frame: str
    base_frame: str
    odom_max_age: float
    transform_time_offset: float
    sort_window: float


class MapToOdom:
    """The odom input's poses and the map -> odom output of ``node``.

    ``odom_topic``: the odom input's resolved name (for the diagnostics' words);
    ``tf_broadcaster``: a ``tf2_ros.TransformBroadcaster`` or None.
    """

    def __init__(self, node, odom_topic, tf_broadcaster=None, event_callbacks=None):
        self._pub = node.create_publisher(TransformStamped, TOPIC, OUTPUT_QOS,
                                          event_callbacks=event_callbacks)
        self._tf = tf_broadcaster
        self.odom_topic = odom_topic
        self.buffer = transforms.PoseBuffer(SPAN)
        self.cfg = None
        #: '' after a map -> odom was published, else why not (for the diagnostics)
        self.problem = f"no odom pose on {odom_topic} yet"
        self._msg = TransformStamped()

    def configure(self, cfg: MapOdomConfig):
        self.cfg = cfg
        self.buffer.span = SPAN + 2.0 * cfg.sort_window

    def take(self, msg):
        """Keep the pose of one odom message; '' or the reason it is refused."""
        t, pose, reason = odometry_pose(msg, self.cfg.odom_frame, self.cfg.base_frame)
        if pose is None:
            return reason
        return self.buffer.push(t, pose)

    def publish(self, stamp, map_base):
        """Publish map -> odom for the fused ``map_base`` (a Transform) at ``stamp``.

        ``stamp`` is ``(sec, nanosec)``. Returns how the odom pose was had ('interpolated'
        or 'held'), or None when nothing was published (``problem`` says why).
        """
        cfg = self.cfg
        t = stamp_to_sec(_Stamp(*stamp))
        odom_base, how = self.buffer.at(t, cfg.odom_max_age)
        if odom_base is None:
            self.problem = (f"no odom pose on {self.odom_topic} yet" if how == "no pose yet"
                            else f"odom on {self.odom_topic}: {how}")
            return None
        map_odom = transforms.map_to_odom(map_base, odom_base)
        m = self._msg
        m.header.stamp.sec, m.header.stamp.nanosec = offset_stamp(stamp,
                                                                  cfg.transform_time_offset)
        m.header.frame_id = cfg.map_frame
        m.child_frame_id = cfg.odom_frame
        tr, rot = m.transform.translation, m.transform.rotation
        tr.x, tr.y, tr.z = (float(v) for v in map_odom.pos)
        rot.x, rot.y, rot.z, rot.w = (float(v) for v in map_odom.quat)
        self._pub.publish(m)
        if self._tf is not None:
            self._tf.sendTransform(m)
        self.problem = ""
        return how


class _Stamp(NamedTuple):
    sec: int
    nanosec: int
