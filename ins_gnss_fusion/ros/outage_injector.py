"""The ``outage_injector`` node: withholds GNSS on a schedule, by message stamps.

Topics
    in: ``gnss/fix_raw`` (sensor_msgs/NavSatFix), ``gnss/vel_raw``
    (geometry_msgs/TwistWithCovarianceStamped, or TwistStamped with ``gnss_vel_type:
    twist``), ``imu/data`` (sensor_msgs/Imu, only its stamps), ``gnss/outage_cmd``
    (std_msgs/Bool, the manual gate: True forces an outage, False releases the gate);
    out: ``gnss/fix``, ``gnss/vel`` (the input messages, byte for byte, except inside an
    outage), ``gnss/outage`` (std_msgs/Bool, reliable, transient local, depth 1: a late
    subscriber gets the current state; published once at start and on every change).

Schedule
    ``outage_starts`` and ``outage_durations`` (s) with ``time_reference``, or
    ``outage_file`` (the YAML of ``ins-gnss-fusion run --outages``, read with
    :func:`ins_gnss_fusion.data.outages.load_outages`; set one or the other). An outage
    withholds the messages stamped in ``[start, start + duration)``.
    ``time_reference: absolute``: starts are in the messages' own time base.
    ``time_reference: first_imu``: starts count from the first stamp seen on ``imu/data``;
    if a GNSS message comes before any IMU message, its stamp is the reference instead
    (logged once). IMU stamps more than RESTART_BACKWARDS (1 s) older than the newest one,
    RESTART_CONFIRM (5) in a row, mean the source restarted (a bag loop): the reference
    becomes the first of them. A stray old stamp (the old timeline goes on) changes nothing;
    it is counted. The rule is the fusion engine's
    (:class:`ins_gnss_fusion.core.input_order.RestartDetector`, which holds the constants).

Every decision uses the header stamp of the message itself (never the wall clock); the
``gnss/outage`` state follows the newest stamp seen on any input, or the manual gate.
The messages are taken and passed on as serialized bytes (``raw=True``): the stamp is read
from the CDR header (the first field of all three types), so nothing is deserialized.
"""
import bisect
import math
import sys

from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu, NavSatFix
from std_msgs.msg import Bool

from ..core.input_order import RestartDetector
from ..data.cdr import header_stamp
from ..data.outages import INJECTOR_NODE_NAME
from ..data.outages import INJECTOR_PARAMETERS as PARAMETERS
from ..data.outages import validate_injector as validate
from . import params as rosparams
from .runner import LogThrottle, run_node

NODE_NAME = INJECTOR_NODE_NAME

class OutageInjector(Node):
    """The outage injector (module docstring). ``kwargs`` go to ``rclpy.node.Node``."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        try:
            rosparams.declare(self, PARAMETERS)
            cfg = rosparams.read(self, PARAMETERS, validate)
        except rosparams.ParameterError:
            self.destroy_node()
            raise
        self._throttled = LogThrottle(self.get_logger())
        self._t_ref = None            # reference stamp of first_imu schedules
        self._restarts = RestartDetector()      # the fusion engine's rule and constants
        self._newest = -math.inf      # newest stamp seen on any input
        self._manual = False
        self._state = None            # last published outage state
        self._warned_gnss_ref = False
        self.counts = {"fix passed": 0, "fix dropped": 0, "vel passed": 0, "vel dropped": 0,
                       "imu": 0, "imu stray stamps": 0}
        self.schedule = cfg["schedule"]
        self._absolute()
        q = cfg["queue_size"]
        in_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=q,
                            reliability=(ReliabilityPolicy.RELIABLE if cfg["reliable_inputs"]
                                         else ReliabilityPolicy.BEST_EFFORT),
                            durability=DurabilityPolicy.VOLATILE)
        out_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=q,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
        state_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                               reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
        vel_type = (TwistWithCovarianceStamped if cfg["gnss_vel_type"] == "twist_with_covariance"
                    else TwistStamped)
        self._vel_type = vel_type
        self._pub_fix = self.create_publisher(NavSatFix, "gnss/fix", out_qos)
        self._pub_vel = self.create_publisher(vel_type, "gnss/vel", out_qos)
        self._pub_state = self.create_publisher(Bool, "gnss/outage", state_qos)
        self.create_subscription(NavSatFix, "gnss/fix_raw", self._on_fix, in_qos, raw=True)
        self.create_subscription(vel_type, "gnss/vel_raw", self._on_vel, in_qos, raw=True)
        # only the first_imu reference needs the IMU stamps: an absolute schedule leaves the
        # 200 Hz stream alone (in a replay that is CPU the graph needs elsewhere)
        self._imu_sub = None
        self._in_qos = in_qos
        if cfg["schedule"].time_reference == "first_imu":
            self._imu_sub = self.create_subscription(Imu, "imu/data", self._on_imu, in_qos,
                                                     raw=True)
        self.create_subscription(Bool, "gnss/outage_cmd", self._on_cmd, QoSProfile(
            depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self._update_state()           # the initial state (False unless the schedule says)
        rosparams.install_validation(self, PARAMETERS, validate, on_change=self._apply)

    # ------------------------------------------------------------------ schedule
    def _apply(self, cfg):
        self.schedule = cfg["schedule"]
        if self.schedule.time_reference == "first_imu" and self._imu_sub is None:
            self._imu_sub = self.create_subscription(Imu, "imu/data", self._on_imu,
                                                     self._in_qos, raw=True)
        self._absolute()
        self._update_state()

    def _absolute(self):
        s = self.schedule
        if s.time_reference == "absolute":
            starts, ends = s.absolute(None)
        elif self._t_ref is not None:
            starts, ends = s.absolute(self._t_ref)
        else:
            starts = ends = []
        self._starts = [float(x) for x in starts]
        self._ends = [float(x) for x in ends]

    def in_outage(self, t):
        """True if the schedule withholds a message stamped ``t`` (manual gate aside)."""
        i = bisect.bisect_right(self._starts, t) - 1
        return i >= 0 and t < self._ends[i]

    def _set_reference(self, t, why):
        self._t_ref = t
        self._absolute()
        if why:
            self.get_logger().info(f"outage schedule counts from t = {t:.3f} s ({why})")

    def _observe(self, t):
        if t > self._newest:
            self._newest = t
            if self._starts:
                self._update_state()

    def _update_state(self):
        sched = self._newest > -math.inf and self.in_outage(self._newest)
        self._publish_state(self._manual or sched)

    def _publish_state(self, state):
        if state != self._state:
            self._state = state
            self._pub_state.publish(Bool(data=bool(state)))

    @property
    def outage(self):
        """The current outage state (schedule at the newest stamp, or the manual gate)."""
        return bool(self._state)

    # ------------------------------------------------------------------ callbacks
    def _stamp(self, data, msg_type):
        """Header stamp (s) from the CDR bytes, deserialized when not plain CDR."""
        stamp = header_stamp(data)
        if stamp is None:
            st = deserialize_message(data, msg_type).header.stamp
            stamp = (st.sec, st.nanosec)
        return stamp[0] + stamp[1] * 1e-9

    def _on_imu(self, data):
        self.counts["imu"] += 1
        t = self._stamp(data, Imu)
        restarted, release, strays = self._restarts.push(t, t)
        if strays:
            self.counts["imu stray stamps"] += len(strays)
            self._throttled.warning("strays", (
                f"{len(strays)} IMU stamps went back and the old timeline went on: ignored"))
        if restarted:
            self._newest = -math.inf
            if self.schedule.time_reference == "first_imu":
                self._set_reference(release[0], "the IMU source restarted")
            self.get_logger().warning(
                f"IMU stamp went back to {release[0]:.3f} s: source restarted")
        for t in release:
            if self._t_ref is None and self.schedule.time_reference == "first_imu":
                self._set_reference(t, "first IMU stamp")
            self._observe(t)

    def _gnss(self, data, msg_type, pub, kind):
        t = self._stamp(data, msg_type)
        if self._t_ref is None and self.schedule.time_reference == "first_imu":
            self._set_reference(t, "no IMU message yet: the first GNSS stamp")
        self._observe(t)
        if self._manual or self.in_outage(t):
            self.counts[kind + " dropped"] += 1
            return
        self.counts[kind + " passed"] += 1
        pub.publish(data)

    def _on_fix(self, data):
        self._gnss(data, NavSatFix, self._pub_fix, "fix")

    def _on_vel(self, data):
        self._gnss(data, self._vel_type, self._pub_vel, "vel")

    def _on_cmd(self, msg):
        self._manual = bool(msg.data)
        self.get_logger().info("manual outage gate " + ("closed" if self._manual else "released"))
        self._update_state()


def main(args=None):
    """Entry point of ``outage_injector``; returns the exit status.

    1 on invalid parameters.
    """
    return run_node(OutageInjector, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
