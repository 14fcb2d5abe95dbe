"""The ``ins_gnss_fusion`` node: a thin ROS 2 adapter around the fusion engine.

Inputs (``qos_profile_sensor_data`` with depth ``queue_time`` x MAX_INPUT_RATE messages;
RELIABLE with ``reliable_inputs``)
    ``imu/data`` (sensor_msgs/Imu, axes ``imu_convention``), ``gnss/fix``
    (sensor_msgs/NavSatFix), ``gnss/vel`` (geometry_msgs/TwistWithCovarianceStamped, or
    TwistStamped with ``gnss_vel_type: twist``; ENU; not subscribed when
    ``gnss.use_velocity`` is false); with ``publish_tf: map_to_odom``, ``odom``
    (nav_msgs/Odometry ``odom_frame -> base_frame`` of the local odometry); with
    ``wheel.enabled``, ``wheel/odometry`` (nav_msgs/Odometry, its twist in ``base_frame``:
    :mod:`ins_gnss_fusion.ros.wheel_input`).
Outputs (reliable, depth 10; :mod:`ins_gnss_fusion.ros.outputs`), at ``output_rate`` on the
IMU stamps chosen by :class:`ins_gnss_fusion.solution.OutputClock` (the rows of the offline
run), stamped with the IMU stamp of the state; nothing before the filter is initialized:
    ``odometry/filtered``, ``fix/filtered``, ``imu/bias/gyro``, ``imu/bias/accel``; by
    ``publish_tf``, TF ``map -> base_link`` (when ``tf2_ros`` imports) or ``map -> odom``
    (:mod:`ins_gnss_fusion.ros.map_odom`: on TF when tf2_ros imports, always on
    ``map_to_odom``), stamped ``+ transform_time_offset``; ``diagnostics``
    (:mod:`ins_gnss_fusion.ros.diagnostics`, at ``diagnostics_rate`` on a steady timer).

Each message is converted at the edge (:mod:`ins_gnss_fusion.ros.conversions`) into an IMU
sample or a measurement (GNSS position and GNSS velocity are two kinds, each at its own
stamp) and handed to :class:`ins_gnss_fusion.fusion.FusionEngine`, which owns the sort
window, restarts, initialization, the filter and the output clock: the same code as the
offline run. Refused input is counted by reason and never reaches the filter; a state that
is not finite is never published (counted, and the filter re-initialized); an unexpected
exception in a callback is counted and logged once per kind, and the filter re-initialized.

Under the SingleThreadedExecutor the IMU callback also takes up to DRAIN_BATCH samples
already waiting in its queue (one executor wake per batch, see ``_guarded``). The datum of ``map`` is the ``datum`` parameter
(deg, deg, m), else the first published position; it is kept across re-initializations (a
``datum`` parameter set at run time takes effect at the next restart). The sort buffer is
flushed on shutdown while the context is still up (``runner.run_node`` takes SIGINT and
SIGTERM itself, so that rclpy's handlers do not shut the context down first).
"""
import math
import sys
import time
from typing import NamedTuple

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from nav_msgs.msg import Odometry
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSPolicyKind, QoSProfile,
                       ReliabilityPolicy)
from sensor_msgs.msg import Imu, NavSatFix

from ..fusion import FusionEngine
from ..stamps import sec_to_sec_nsec
from . import conversions as cv
from . import diagnostics as diag
from . import params as rosparams
from .map_odom import MapOdomConfig, MapToOdom
from .outputs import OUTPUT_QOS, SolutionPublisher
from .runner import LogThrottle, run_node
from .wheel_input import WheelOdometryInput

NODE_NAME = "ins_gnss_fusion"
#: Wall-clock seconds without any input after which the sort window is flushed (the only
#: use of the wall clock besides the diagnostics timer: it decides when, never what).
IDLE_FLUSH = 0.5
#: Messages a subscription callback takes from its own queue after the one it was given.
DRAIN_BATCH = 10
#: s after start-up after which an input with no message and no publisher is a WARN
SILENT_AFTER = 10.0


class _OutputConfig(NamedTuple):
    map_frame: str
    base_frame: str
    publish_tf: str
    transform_time_offset: float
    output_rate: float
    imu_convention: str
    imu_frame: str
    gyro_arw: np.ndarray


#: the highest input rate the queues are sized for (Hz): depth = queue_time x this
MAX_INPUT_RATE = 1000.0


def queue_depth(queue_time):
    """The input QoS depth (messages) that holds ``queue_time`` s at MAX_INPUT_RATE."""
    return max(10, int(math.ceil(queue_time * MAX_INPUT_RATE)))


class FusionNode(Node):
    """The fusion node (module docstring). ``kwargs`` go to ``rclpy.node.Node``."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        try:
            rosparams.declare(self)
            self.params = rosparams.read(self)
        except rosparams.ParameterError:
            self.destroy_node()
            raise
        self.counts = {}
        # and "odom", "wheel" when subscribed
        self.received = {"imu": 0, "fix": 0, "vel": 0}
        self._map_odom = None           # the map -> odom output (publish_tf: map_to_odom)
        self._wheel = None              # the wheel/odometry input's checks (wheel.enabled)
        # (count, stamp, first) at the last report, or at the first message (first = True)
        self._rate_marks = {"imu": None, "gnss": None}
        self._last_stamp = {"imu": None, "gnss": None}
        self._malformed_at_report = 0
        self._kv_at_report = {}
        self._reported = (DiagnosticStatus.OK, "")
        self._imu_frame = ""
        self._imu_frame_in = ""         # the frame_id of the first IMU message
        self._datum = None
        self.latency_log = None        # a list to append per-IMU callback times to (bench)
        self._started = time.monotonic()
        self._said_silent = set()
        self._throttled = LogThrottle(self.get_logger())
        self.engine = FusionEngine(
            self.params, on_output=self._publish, on_restart=self._on_restart,
            on_initialized=lambda t0, status: self.get_logger().info(
                f"initialized at t = {t0:.3f} s: {status}"))
        self._apply_live(self.params)
        self._set_datum_parameter()
        self._solution = SolutionPublisher(self, lambda topic: PublisherEventCallbacks(
            incompatible_qos=self._qos_reporter(topic, "subscriber")))
        self._pub_diag = self.create_publisher(
            DiagnosticArray, "diagnostics", OUTPUT_QOS, event_callbacks=PublisherEventCallbacks(
                incompatible_qos=self._qos_reporter("diagnostics", "subscriber")))
        self._subscribe()
        if self.params.node.publish_tf == "map_to_odom":
            self._subscribe_odom()
        if self.params.wheel.enabled:
            self._subscribe_wheel()
        self._static_tf = {}            # (parent, child) -> rotation matrix, from /tf_static
        self._subscribe_tf_static()
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # when the input stops (end of a bag, a dead driver) the sort window must not hold
        # the last messages for ever: after IDLE_FLUSH s without input, process them all
        self._last_arrival = time.monotonic()
        self._idle_reported = True
        self._idle_timer = self.create_timer(IDLE_FLUSH / 2, self._flush_if_idle,
                                             clock=self._steady)
        self._diag_timer = None
        self._make_diag_timer()
        rosparams.install_validation(self, on_change=self._on_params,
                                     startup_only=rosparams.STARTUP_ONLY)

    def _subscribe(self):
        p = self.params.node
        self._in_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST,
                                  depth=queue_depth(p.queue_time),
                                  reliability=(ReliabilityPolicy.RELIABLE if p.reliable_inputs
                                               else ReliabilityPolicy.BEST_EFFORT),
                                  durability=DurabilityPolicy.VOLATILE)
        self._vel_cov = p.gnss_vel_type == "twist_with_covariance"
        self._inputs = {}
        #: messages a batched callback takes after its own (0 under the EventsExecutor)
        self.drain_batch = DRAIN_BATCH
        # (key, type, topic, handler, whether a wake takes the waiting batch: see _guarded)
        # the IMU as raw bytes, read by the package's own CDR reader: rclpy's message
        # building costs more than the filter's step (docs/notes/ros.md, "The IMU raw")
        self._add_input("imu", Imu, "imu/data", self._on_imu, True, raw=True)
        self._add_input("fix", NavSatFix, "gnss/fix", self._on_fix)
        if self.params.gnss.use_velocity:
            self._add_input("vel", TwistWithCovarianceStamped if self._vel_cov else
                            TwistStamped, "gnss/vel", self._on_vel)

    def _add_input(self, key, msg_type, topic, handler, batched=False, raw=False):
        callback = self._guarded(handler)
        sub = self.create_subscription(
            msg_type, topic, callback, self._in_qos,
            event_callbacks=SubscriptionEventCallbacks(
                incompatible_qos=self._qos_reporter(topic, "publisher")), raw=raw)
        self._inputs[key] = sub
        if batched:
            callback.subscription = sub

    def _subscribe_odom(self):
        """The odom input and the map -> odom output, once (:mod:`.map_odom`).

        At start-up with ``publish_tf: map_to_odom``, or when it is first set so; the
        input's QoS is the other inputs'.
        """
        if self._map_odom is not None:
            return
        self.received["odom"] = 0
        self._add_input("odom", Odometry, "odom", self._on_odom, batched=True)
        self._map_odom = MapToOdom(
            self, self._inputs["odom"].topic_name, self._solution.tf_broadcaster,
            PublisherEventCallbacks(incompatible_qos=self._qos_reporter("map_to_odom",
                                                                        "subscriber")))
        self._map_odom.configure(self._map_odom_config(self.params.node))

    def _subscribe_wheel(self):
        """The wheel/odometry input, once: at start-up or when wheel.enabled is first set."""
        if self._wheel is not None:
            return
        self.received["wheel"] = 0
        self._add_input("wheel", Odometry, "wheel/odometry", self._on_wheel, batched=True)
        self._wheel = WheelOdometryInput(self._inputs["wheel"].topic_name)

    @staticmethod
    def _map_odom_config(node):
        return MapOdomConfig(node.map_frame, node.odom_frame, node.base_frame,
                             node.odom_max_age, node.transform_time_offset, node.sort_window)

    def silent_inputs(self):
        """The inputs (resolved topic names) with no message and no publisher yet.

        Only once the node has run SILENT_AFTER s: a remap to a wrong name, or a driver that
        never started. Each is logged once.
        """
        if time.monotonic() - self._started < SILENT_AFTER:
            return []
        silent = []
        for key, sub in self._inputs.items():
            if key == "odom" and self.params.node.publish_tf != "map_to_odom":
                continue                # subscribed once, not used now
            if key == "wheel" and not self.params.wheel.enabled:
                continue
            if self.received[key] == 0 and sub.get_publisher_count() == 0:
                silent.append(sub.topic_name)
                if sub.topic_name not in self._said_silent:
                    self._said_silent.add(sub.topic_name)
                    self.get_logger().warning(
                        f"{sub.topic_name}: no publisher and no message after "
                        f"{SILENT_AFTER:.0f} s (a remap to the wrong name? a driver not "
                        f"started?)")
        return silent

    def _qos_reporter(self, topic, peer):
        """The incompatible-QoS event handler of ``topic``.

        The event: a ``peer`` (publisher of an input, subscriber of an output) that the QoS
        policies keep from matching, so no message flows between them; counted as
        'incompatible qos: <topic> (<policy>)' (the diagnostics WARN when it grows) and
        logged.
        """
        topic = self._resolved(topic)

        def report(info):
            try:
                policy = QoSPolicyKind(info.last_policy_kind).name
            except ValueError:
                policy = str(info.last_policy_kind)
            self._count(f"incompatible qos: {topic} ({policy})",
                        max(int(info.total_count_change), 1))
            self.get_logger().warning(
                f"{topic}: a {peer} with an incompatible QoS ({policy}) cannot be matched; "
                f"this node offers or requests {self._qos_text(topic)}")
        return report

    def _resolved(self, topic):
        """``topic`` as the graph names it (namespace and remaps applied)."""
        try:
            return self.resolve_topic_name(topic)
        except Exception:   # noqa: BLE001 - an rclpy without it: the name as written
            return topic

    def _qos_text(self, topic):
        if topic in [self._resolved(t) for t in ("imu/data", "gnss/fix", "gnss/vel", "odom",
                                                         "wheel/odometry")]:
            rel = "RELIABLE" if self.params.node.reliable_inputs else "BEST_EFFORT"
            return f"{rel}, VOLATILE (reliable_inputs: {self.params.node.reliable_inputs})"
        return "RELIABLE, VOLATILE"

    def _subscribe_tf_static(self):
        """``/tf_static``: the transform base_frame -> the IMU's frame_id, for the mount.

        Where tf2_msgs is installed (a ROS install, not the pip wheels); the transform gives
        ``imu.mount_rpy`` unless the parameters state a mount of their own.
        """
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            return
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(TFMessage, "/tf_static", self._guarded(self._on_tf_static),
                                 qos)

    def _on_tf_static(self, msg):
        from scipy.spatial.transform import Rotation
        for tf in msg.transforms:
            q = tf.transform.rotation
            key = (tf.header.frame_id.lstrip("/"), tf.child_frame_id.lstrip("/"))
            self._static_tf[key] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        self._mount_from_tf()

    def _mount_from_tf(self):
        """Apply the /tf_static mount once the IMU's frame is known (module docstring)."""
        if not self._static_tf or not self._imu_frame or self.counts.get("mount from /tf_static") \
                or self.counts.get("mount from /tf_static refused"):
            return
        if any(self.params["imu.mount_rpy"]):
            return                      # the parameters' own mount wins
        R = self._static_tf.get((self.params.node.base_frame, self._imu_frame.lstrip("/")))
        if R is None:
            return
        from ..core.attitude import euler_from_dcm, mount_matrix
        rpy = euler_from_dcm(R.T)       # v_base = R v_imu (REP-103 roll, pitch, yaw)
        if self.params.node.imu_convention == "frd":
            rpy = euler_from_dcm((mount_matrix(rpy, "flu")).T)
        from rclpy.parameter import Parameter
        # through the node's own parameter (validated, applied by _on_params, and kept by
        # later parameter changes)
        result = self.set_parameters([Parameter("imu.mount_rpy", Parameter.Type.DOUBLE_ARRAY,
                                                [float(v) for v in rpy])])[0]
        if not result.successful:
            self._count("mount from /tf_static refused")
            self.get_logger().warning(f"imu.mount_rpy from /tf_static refused: {result.reason}")
            return
        self._count("mount from /tf_static")
        self.get_logger().info(f"imu.mount_rpy from /tf_static ({self.params.node.base_frame} "
                               f"-> {self._imu_frame}): {np.degrees(rpy).round(2).tolist()} deg")

    # ------------------------------------------------------------------ parameters
    def _apply_live(self, p):
        """The parameters that take effect at once (the others at re-initialization)."""
        self.params = p
        node = p.node
        self._flu = node.imu_convention == "flu"
        self._pos_cov = np.diag(np.square(p.gnss.pos_std))
        self._vel_cov_default = np.diag(np.square(p.gnss.vel_std))
        self._out_cfg = _OutputConfig(node.map_frame, node.base_frame, node.publish_tf,
                                      node.transform_time_offset, node.output_rate,
                                      node.imu_convention, self._imu_frame,
                                      np.array(p["imu.gyro_arw"]))
        if self._map_odom is not None:
            self._map_odom.configure(self._map_odom_config(node))

    def _on_params(self, p):
        old = self.params
        later = rosparams.at_reinitialization(
            n for n in p.values if p.values[n] != old.values.get(n))
        if later and self.engine.filter is not None:
            self.get_logger().warning(
                f"{', '.join(later)}: applied at the next (re-)initialization; the running "
                f"filter keeps the value it started with")
        self._apply_live(p)
        if p.node.publish_tf == "map_to_odom":
            self._subscribe_odom()
        if p.wheel.enabled:
            self._subscribe_wheel()
        self._guarded_call(lambda: self.engine.configure(p))
        if p.node.diagnostics_rate != old.node.diagnostics_rate:
            self._make_diag_timer()

    def _set_datum_parameter(self):
        if self.params.node.datum:
            self._datum = np.array(cv.llh_from_degrees(*self.params.node.datum))

    def _make_diag_timer(self):
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
        self._diag_timer = self.create_timer(1.0 / self.params.node.diagnostics_rate,
                                             self.publish_diagnostics, clock=self._steady)

    def _flush_if_idle(self):
        """Once the input has gone quiet: process what is held and report (once)."""
        quiet = max(IDLE_FLUSH, 2 * self.params.node.sort_window)
        if self._idle_reported or time.monotonic() - self._last_arrival <= quiet:
            return
        self._idle_reported = True
        if self.engine.unsettled:
            self._guarded_call(self.flush)
            self.publish_diagnostics()

    # ------------------------------------------------------------------ callbacks
    def _on_imu(self, data):
        """One sensor_msgs/Imu, as its CDR bytes (the subscription is raw)."""
        if self.latency_log is not None:
            start = time.perf_counter()
        self.received["imu"] += 1
        t, gyro, accel, reason, stamp, frame_id = cv.imu_sample_raw(data, self._flu)
        if reason == "malformed message":
            self._count("imu rejected: " + reason)
            return
        if not self._imu_frame:
            self._imu_frame = frame_id or self.params.node.base_frame
            self._imu_frame_in = frame_id
            self._out_cfg = self._out_cfg._replace(imu_frame=self._imu_frame)
            self._mount_from_tf()
        elif frame_id != self._imu_frame_in:
            self._count("imu frame_id changed (first one kept)")
            self._throttled.warning("imu frame", (
                f"imu/data frame_id is '{frame_id}', was '{self._imu_frame_in}': "
                "the samples are used with the first frame's mount"))
        self._mark_rate("imu", t)
        if reason:
            self._count("imu rejected: " + reason)
        else:
            self.engine.push_imu(t, gyro, accel, stamp)
        if self.latency_log is not None:
            self.latency_log.append(time.perf_counter() - start)

    def _on_fix(self, msg):
        self.received["fix"] += 1
        self._mark_rate("gnss", cv.stamp_to_sec(msg.header.stamp))
        fx, reason = cv.navsatfix_to_fix(msg, self._pos_cov)
        if fx is None:
            self._count("gnss_pos rejected: " + reason)
            return
        if fx.cov_replaced:
            self._count("bad covariance replaced")
        if fx.status_unknown:
            self._count("gnss_pos status unknown (used)")
        self.engine.push(self.engine.gnss_position(fx.t, fx.llh, fx.cov_ned))

    def _on_vel(self, msg):
        self.received["vel"] += 1
        v, reason = cv.twist_to_velocity(msg, self._vel_cov, self._vel_cov_default)
        if v is None:
            self._count("gnss_vel rejected: " + reason)
            return
        if v.cov_replaced:
            self._count("bad velocity covariance replaced")
        self.engine.push(self.engine.gnss_velocity(v.t, v.vel_ned, v.cov_ned))

    def _on_odom(self, msg):
        self.received["odom"] += 1
        reason = self._map_odom.take(msg)
        if reason:
            self._count("odom refused")
            self._count("odom refused: " + reason)
            self._throttled.warning("odom", f"{self._map_odom.odom_topic}: refused: {reason}")

    def _on_wheel(self, msg):
        self.received["wheel"] += 1
        sample, reason = self._wheel.take(msg, self.params.node.base_frame, self.params.wheel)
        if sample is None:
            self._count("wheel_speed rejected: " + reason)
            self._throttled.warning("wheel", f"{self._wheel.topic}: refused: {reason}")
            return
        if sample.cov_replaced:
            self._count("bad wheel covariance replaced")
        for m in self.engine.wheel_measurements(sample.t, sample.speed, sample.yaw_rate,
                                                sample.speed_std, sample.yaw_rate_std):
            self.engine.push(m)

    def _mark_rate(self, which, t):
        if self._rate_marks[which] is None:
            count = self.received["imu" if which == "imu" else "fix"]
            self._rate_marks[which] = (count, t, True)
        self._last_stamp[which] = t

    def _guarded(self, handler):
        """The subscription callback around ``handler``, with its guard and IMU batch.

        It notes the arrival (for the idle flush), turns an unexpected exception into a
        counted re-initialization and, once ``callback.subscription`` is set (the IMU's, the
        wheel odometry's and the odom input's), takes up to DRAIN_BATCH more messages
        waiting in that subscription's queue.

        The executor builds and waits on its whole wait set (inputs, the QoS events of every
        publisher and subscription, timers, parameter services) for each message it hands
        out, which costs far more than the filter's work per IMU sample (see
        docs/notes/ros.md, "Why the IMU callback takes a batch"). Taking the waiting IMU
        samples in one go spends that once per batch; the queue keeps its order. The GNSS
        inputs (10 messages/s) are served one message per wake (a 50 Hz odometer served so
        fell seconds behind a batched IMU and lost a fifth of its messages), and a batch puts
        the IMU at most DRAIN_BATCH samples (50 ms at 200 Hz) ahead of them. A sort window longer than
        that absorbs it; without one, a measurement the batch has passed is applied by the
        filter's exact late replay (counted as late). A queue holds more than one message
        only when the node has fallen behind its input. Only for the
        SingleThreadedExecutor (``INS_GNSS_FUSION_EXECUTOR=single``): ``runner.run_node``
        sets :attr:`drain_batch` to 0 under the EventsExecutor (its default), which hands
        out each message as an event of its own and lost or reordered the ones taken from
        under it (the replay's solution differed from the offline run's).
        """
        def callback(msg):
            self._last_arrival = time.monotonic()
            self._idle_reported = False
            sub = callback.subscription
            more = self.drain_batch if sub is not None else 0
            while True:
                self._guarded_call(lambda: handler(msg))
                if not more:
                    return
                more -= 1
                try:
                    with sub.handle:
                        taken = sub.handle.take_message(sub.msg_type, sub.raw)
                except InvalidHandle:     # destroyed while shutting down
                    return
                if taken is None:
                    return
                msg = taken[0]
        callback.subscription = None
        return callback

    def _guarded_call(self, fn):
        """``fn()`` with the callbacks' guard.

        An unexpected exception is counted, logged once per kind, and the filter starts
        afresh rather than the node dying.
        """
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - keep the node alive, report it
            key = f"internal errors: {type(exc).__name__}"
            if not self.counts.get(key):
                self.get_logger().error(f"{type(exc).__name__}: {exc}; re-initializing")
            self._count(key)
            self.engine.reset()

    # ------------------------------------------------------------------ engine events
    def _on_restart(self, why):
        self.get_logger().warning(f"{why}: re-initializing the filter")
        self._rate_marks = {"imu": None, "gnss": None}
        self._set_datum_parameter()

    def _publish(self, t, stamp):
        engine = self.engine
        filt = engine.filter
        nav, P = filt.nav, filt.P
        if not (np.isfinite(nav.quat).all() and np.isfinite(nav.llh).all()
                and np.isfinite(nav.vel_n).all() and np.isfinite(P).all()):
            self._count("non-finite outputs suppressed")
            self.get_logger().error("non-finite filter state: not published, re-initializing")
            engine.reset()
            return
        if self._datum is None:
            self._datum = np.array(nav.llh, dtype=float)
        stamp = stamp if stamp is not None else sec_to_sec_nsec(t)
        if self._solution.publish(stamp, nav, P, engine.mean_rate(), self._datum,
                                  self._out_cfg, engine.gnss_on(t)):
            self._count("outputs published")
            if self._out_cfg.publish_tf == "map_to_odom":
                how = self._map_odom.publish(stamp, self._solution.base_pose())
                self._count("map -> odom published" if how else "map -> odom not published")
                if how == "held":
                    self._count("map -> odom with the latest odom pose held")
        else:
            self._count("non-finite outputs suppressed")

    def flush(self, final=False):
        """Process everything held in the sort window (``final``: the engine's)."""
        self.engine.flush(final)

    def _count(self, key, n=1):
        self.counts[key] = self.counts.get(key, 0) + n

    # ------------------------------------------------------------------ diagnostics
    def diagnostics_values(self):
        """The diagnostics as (key, value) pairs, and the level and message."""
        rates = {"imu": self._rate("imu", self.received["imu"]),
                 "gnss": self._rate("gnss", self.received["fix"])}
        kv, malformed = diag.diagnostics_values(self.engine, self.received, rates,
                                                self.counts, self.engine.held)
        kv.append(("inputs without a publisher", ", ".join(self.silent_inputs())))
        if self.params.node.publish_tf == "map_to_odom":
            kv += [("odom received", self.received["odom"]),
                   ("odom restarts", self._map_odom.buffer.restarts),
                   ("map -> odom", self._map_odom.problem or "published")]
        if self._wheel is not None:
            kv += [("wheel received", self.received["wheel"]),
                   ("wheel restarts", self._wheel.restarts)]
        new = malformed - self._malformed_at_report
        self._malformed_at_report = malformed
        node = self.params.node
        level, message = diag.level_and_message(kv, new, self._kv_at_report,
                                                self.engine.health.verdict(),
                                                node.diagnostics_gnss_timeout,
                                                node.diagnostics_max_std)
        self._kv_at_report = dict(kv)
        if (level, message) != self._reported:
            # a line in the log when the state of the solution changes (at most one a
            # report, at diagnostics_rate), not only in /diagnostics
            self._reported = (level, message)
            if level == DiagnosticStatus.OK:     # (rclpy: one severity per call site)
                self.get_logger().info(f"diagnostics: {message}")
            elif level == DiagnosticStatus.ERROR:
                self.get_logger().error(f"diagnostics: {message}")
            else:
                self.get_logger().warning(f"diagnostics: {message}")
        return kv, level, message

    def _rate(self, which, count):
        """Message rate from the stamps since the previous report (Hz).

        0 when nothing came since then, nan when it cannot be told (no messages yet, stamps
        not advancing).
        """
        mark = self._rate_marks[which]
        t1 = self._last_stamp[which]
        if mark is None or t1 is None:
            return math.nan
        n0, t0, first = mark
        if count == n0:
            return math.nan if first else 0.0
        if t1 <= t0:
            return math.nan
        self._rate_marks[which] = (count, t1, False)
        return (count - n0) / (t1 - t0)

    def publish_diagnostics(self):
        kv, level, message = self.diagnostics_values()
        status = DiagnosticStatus(level=level, name=f"{NODE_NAME}: filter", message=message,
                                  hardware_id=self._imu_frame or self.params.node.base_frame)
        status.values = [KeyValue(key=k, value=diag.fmt(v)) for k, v in kv]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [status]
        self._pub_diag.publish(arr)

    def destroy_node(self):
        try:
            if rclpy.ok(context=self.context):
                self.flush(final=True)
        except Exception:   # noqa: BLE001 - shutting down: never mask the original exit
            pass
        return super().destroy_node()


def main(args=None):
    """Entry point of ``fusion_node``; returns the exit status.

    1 on invalid parameters.
    """
    return run_node(FusionNode, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
