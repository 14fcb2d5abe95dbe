"""The ``ins_gnss_fusion`` node: a thin ROS 2 adapter around the core's InsGnssFilter.

Inputs (``qos_profile_sensor_data`` with depth ``queue_size``)
    ``imu/data`` (sensor_msgs/Imu, axes ``imu_convention``), ``gnss/fix``
    (sensor_msgs/NavSatFix), ``gnss/vel`` (geometry_msgs/TwistWithCovarianceStamped, or
    TwistStamped with ``gnss_vel_type: twist``; ENU; not subscribed when
    ``gnss.use_velocity`` is false).
Outputs (reliable, depth 10), at ``output_rate`` on the IMU stamps chosen by
:class:`ins_gnss_fusion.solution.OutputClock` (the rows of the offline run), stamped with
the IMU stamp of the state; nothing before the filter is initialized:
    ``odometry/filtered`` (nav_msgs/Odometry: ``map_frame`` -> ``base_frame``, pose in the
    ENU tangent plane at the datum, twist in base_link), ``fix/filtered`` (NavSatFix of
    base_link, covariance KNOWN, ENU), ``imu/bias/gyro`` and ``imu/bias/accel``
    (Vector3Stamped, in the IMU's own axes and frame id), TF ``map -> base_link`` when
    ``tf2_ros`` imports and ``publish_tf`` is set; ``diagnostics`` (DiagnosticArray, one
    status 'ins_gnss_fusion: filter', at ``diagnostics_rate`` on a steady-clock timer).
    Frame and covariance conventions: :mod:`ins_gnss_fusion.ros.conversions`.

Message handling, all by header stamps (never the wall clock):

* the IMU callback also takes up to DRAIN_BATCH samples already waiting in its queue (one
  executor wake per batch: see ``_guarded``); the GNSS inputs are taken one per wake;
* every message is converted at the edge; refused input is counted by reason (diagnostics
  ``imu rejected: <reason>``, ``gnss rejected: <reason>``) and never reaches the filter;
* a fix is paired with the velocity of the same stamp (within 1 ms); it is held for up to
  50 ms of stamps for its velocity and then applied alone ('fixes without velocity');
* ``sort_window > 0``: messages wait in a heap and are processed in stamp order once older
  than the newest stamp minus the window (velocity, then fix, then IMU at equal stamps: the
  offline order), so a lossless replay gives the offline numbers; flushed on shutdown;
* an IMU stamp more than 1 s older than the newest one means the source restarted (a bag
  loop): the filter is reset and re-initialized ('source restarts'); smaller steps back and
  duplicates are refused by the filter and counted; gaps longer than
  ``filter.max_imu_gap`` are bridged by the filter with the sample's mean rate and specific
  force and counted ('imu gaps');
* a state or covariance that is not finite is never published: counted ('non-finite
  outputs suppressed') and the filter re-initialized;
* ``initial_state.mode: auto`` uses :class:`ins_gnss_fusion.core.initialization.AutoInitializer`
  (its status is the diagnostics 'state'); ``parameters`` starts at ``initial_state.t`` or
  the first IMU stamp (that sample only fixes the time, as in the offline run).

The datum of ``map`` is the ``datum`` parameter (deg, deg, m), else the first valid fix
(or, in mode parameters with outputs due before any fix, the initial position); it is kept
across re-initializations (a ``datum`` set at run time takes effect at the next one).
Parameter changes at run time: see ``config/fusion.yaml``. The sort buffer is flushed on
shutdown while the ROS context is still up (Ctrl-C shuts the context down first).
"""
import heapq
import math
import sys
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import (TransformStamped, TwistStamped, TwistWithCovarianceStamped,
                               Vector3Stamped)
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, NavSatFix, NavSatStatus

from ..core import earth
from ..core.attitude import dcm_from_quat
from ..core.filter import GnssFix, InsGnssFilter
from ..core.initialization import auto_initializer, from_parameters
from ..solution import OutputClock
from . import conversions as cv
from . import params as rosparams
from .runner import run_node

NODE_NAME = "ins_gnss_fusion"
#: A fix and a velocity whose stamps differ by at most this are one epoch (s).
PAIR_TOLERANCE = 1e-3
#: How long a fix waits for its velocity before it is applied alone: until a GNSS message
#: stamped this much later arrives (s) ...
PAIR_HOLD = 0.05
#: ... or the IMU is this far past it (a receiver that sends no velocity at all). Both are
#: measured in stamps, so receiver latency does not split the pairs.
PAIR_HOLD_IMU = 1.0
#: Wall-clock seconds without any input after which the sort window is flushed (the only
#: use of the wall clock besides the diagnostics timer: it decides when, never what).
IDLE_FLUSH = 0.5
#: Messages a subscription callback takes from its own queue after the one it was given.
DRAIN_BATCH = 10
#: An IMU stamp this much older than the newest means the source restarted (s).
RESTART_BACKWARDS = 1.0
#: Diagnostics WARN when no GNSS update was applied for this long (s of stamps).
GNSS_STALE = 2.0
#: Diagnostics ERROR when this many malformed inputs arrived since the previous report.
BAD_INPUT_ERROR = 10

_VEL, _FIX, _IMU = 0, 1, 2        # heap priorities at equal stamps (the offline order)
_MALFORMED = ("non-finite", "not provided", "out of range", "went backwards", "duplicate")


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
        p = self.params
        self._apply_live(p)
        self._use_vel = p["gnss.use_velocity"]
        self._datum = None             # set by _reset_filter (parameter) or the first fix
        self._datum_ecef = None
        self._datum_ne = None
        # processing state
        self._heap = []
        self._seq = 0
        self._newest = -math.inf       # newest stamp seen (arrival), for the sort window
        self._imu_newest = None        # newest IMU stamp seen (arrival), for restarts
        self._last_t = -math.inf       # newest stamp processed
        self._gnss_last = -math.inf    # newest GNSS stamp processed (fix or velocity)
        self._held_fixes = []
        self._held_vels = []
        self._filt = None
        self._init = None
        self._out_clock = None
        self._w_acc = [0.0, 0.0, 0.0, 0.0]   # sum of rate * dt (FRD) and the time, since output
        self._imu_frame = ""
        self.counts = {}
        self._filter_totals = {}
        self.received = {"imu": 0, "fix": 0, "vel": 0}
        # (count, stamp, first) at the last report, or at the first message (first = True)
        self._rate_marks = {"imu": None, "gnss": None}
        self._last_stamp = {"imu": None, "gnss": None}
        self._bad_at_report = 0
        self._last_result = None
        self.latency_log = None        # a list to append per-IMU callback times to (bench)
        self._reset_filter()
        # outputs
        out_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
        self._pub_odom = self.create_publisher(Odometry, "odometry/filtered", out_qos)
        self._pub_fix = self.create_publisher(NavSatFix, "fix/filtered", out_qos)
        self._pub_bg = self.create_publisher(Vector3Stamped, "imu/bias/gyro", out_qos)
        self._pub_ba = self.create_publisher(Vector3Stamped, "imu/bias/accel", out_qos)
        self._pub_diag = self.create_publisher(DiagnosticArray, "diagnostics", out_qos)
        self._tf = None
        try:
            import tf2_ros  # noqa: F401  (not in the PyPI wheels; present on a ROS install)
            from tf2_ros import TransformBroadcaster
            self._tf = TransformBroadcaster(self)
        except ImportError:
            pass
        self._odom = Odometry()
        self._navsat = NavSatFix()
        self._navsat.status.status = NavSatStatus.STATUS_FIX
        self._navsat.status.service = NavSatStatus.SERVICE_GPS
        self._navsat.position_covariance_type = NavSatFix.COVARIANCE_TYPE_KNOWN
        self._vg = Vector3Stamped()
        self._va = Vector3Stamped()
        # inputs
        self._processors = {_IMU: self._process_imu, _FIX: self._process_fix,
                            _VEL: self._process_vel}
        in_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=p["queue_size"],
                            reliability=(ReliabilityPolicy.RELIABLE if p["reliable_inputs"]
                                         else ReliabilityPolicy.BEST_EFFORT),
                            durability=DurabilityPolicy.VOLATILE)
        self._vel_cov = p["gnss_vel_type"] == "twist_with_covariance"
        # (type, topic, handler, whether a wake takes the waiting batch: see _guarded)
        inputs = [(Imu, "imu/data", self._on_imu, True),
                  (NavSatFix, "gnss/fix", self._on_fix, False)]
        if self._use_vel:
            inputs.append((TwistWithCovarianceStamped if self._vel_cov else TwistStamped,
                           "gnss/vel", self._on_vel, False))
        for msg_type, topic, handler, batched in inputs:
            callback = self._guarded(handler)
            sub = self.create_subscription(msg_type, topic, callback, in_qos)
            if batched:
                callback.subscription = sub
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # when the input stops (end of a bag, a dead driver) the sort window must not hold
        # the last messages for ever: after IDLE_FLUSH s without input, process them all
        self._last_arrival = time.monotonic()
        self._idle_reported = True
        self._idle_timer = self.create_timer(IDLE_FLUSH / 2, self._flush_if_idle,
                                             clock=self._steady)
        self._diag_timer = None
        self._make_diag_timer()
        rosparams.install_validation(self, on_change=self._on_params)

    # ------------------------------------------------------------------ parameters
    def _apply_live(self, p):
        """The parameters that take effect at once (the others at re-initialization)."""
        self.params = p
        self._flu = p["imu_convention"] == "flu"
        self._map_frame = p["map_frame"]
        self._base_frame = p["base_frame"]
        self._publish_tf = p["publish_tf"]
        self._output_rate = p["output_rate"]
        self._window = p["sort_window"]
        self._pos_cov = np.diag(np.square(p["gnss.pos_std"]))
        self._vel_cov_default = np.diag(np.square(p["gnss.vel_std"]))
        self._arw = np.array(p["imu.gyro_arw"])

    def _on_params(self, p):
        old = self.params
        self._apply_live(p)
        if p["output_rate"] != old["output_rate"] and self._out_clock is not None:
            self._out_clock = OutputClock(p["output_rate"])
        if p["diagnostics_rate"] != old["diagnostics_rate"]:
            self._make_diag_timer()
        if p["sort_window"] < old["sort_window"]:
            # what the smaller window no longer holds; with no window at all, everything
            # held (new input then goes straight to the filter, after it, in order)
            self._guarded_call(lambda: self._drain(
                math.inf if p["sort_window"] <= 0.0 else None))

    def _make_diag_timer(self):
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
        self._diag_timer = self.create_timer(1.0 / self.params["diagnostics_rate"],
                                             self.publish_diagnostics, clock=self._steady)

    def _flush_if_idle(self):
        """Once the input has gone quiet: process what is held and report (once)."""
        if self._idle_reported or \
                time.monotonic() - self._last_arrival <= max(IDLE_FLUSH, 2 * self._window):
            return
        self._idle_reported = True
        if self._heap or self._held_fixes:
            # the held input changes the state: process it and report the final counts
            self._guarded_call(self.flush)
            self.publish_diagnostics()

    # ------------------------------------------------------------------ callbacks
    def _on_imu(self, msg):
        if self.latency_log is not None:
            start = time.perf_counter()
        self.received["imu"] += 1
        t, gyro, accel, reason = cv.imu_sample(msg, self._flu)
        if not self._imu_frame:
            self._imu_frame = msg.header.frame_id or self._base_frame
        if self._rate_marks["imu"] is None:
            self._rate_marks["imu"] = (self.received["imu"], t, True)
        self._last_stamp["imu"] = t
        if reason:
            self._count("imu rejected: " + reason)
        else:
            if self._imu_newest is not None and t < self._imu_newest - RESTART_BACKWARDS:
                self._restart(f"IMU stamp went back {self._imu_newest - t:.3f} s")
            if self._imu_newest is None or t > self._imu_newest:
                self._imu_newest = t
            st = msg.header.stamp
            item = (t, st.sec, st.nanosec, gyro, accel)
            self._dispatch(t, _IMU, item)
        if self.latency_log is not None:
            self.latency_log.append(time.perf_counter() - start)

    def _on_fix(self, msg):
        self.received["fix"] += 1
        fx, reason = cv.navsatfix_to_fix(msg, self._pos_cov)
        ts = cv.stamp_to_sec(msg.header.stamp)
        if self._rate_marks["gnss"] is None:
            self._rate_marks["gnss"] = (self.received["fix"], ts, True)
        self._last_stamp["gnss"] = ts
        if fx is None:
            self._count("gnss rejected: " + reason)
            return
        if fx.cov_replaced:
            self._count("bad covariance replaced")
        self._dispatch(fx.t, _FIX, fx)

    def _on_vel(self, msg):
        self.received["vel"] += 1
        v, reason = cv.twist_to_velocity(msg, self._vel_cov, self._vel_cov_default)
        if v is None:
            self._count("gnss velocity rejected: " + reason)
            return
        if v.cov_replaced:
            self._count("bad velocity covariance replaced")
        self._dispatch(v.t, _VEL, v)

    def _guarded(self, handler):
        """The subscription callback around ``handler``: notes the arrival (for the idle
        flush), turns an unexpected exception into a counted re-initialization and, once
        ``callback.subscription`` is set (the IMU's), takes up to DRAIN_BATCH more messages
        waiting in that subscription's queue.

        The executor builds and waits on its whole wait set (inputs, the QoS events of
        every publisher and subscription, timers, parameter services) for each message it
        hands out: about 0.2 ms here, against 20 us of filter work per IMU sample. Taking
        the waiting IMU samples in one go spends that once per batch; the queue keeps its
        order. The GNSS inputs (10 messages/s) are served one message per wake, so that
        fixes and velocities still arrive interleaved for their pairing, and a batch puts
        the IMU at most DRAIN_BATCH samples (50 ms at 200 Hz) ahead of them. A sort window
        longer than that absorbs it; without one, a fix the batch has passed is applied by
        the filter's exact late-fix replay (counted as a late fix; the outputs already
        published in between are not published again). A queue holds more than one message
        only when the node has fallen behind its input. Written for the
        SingleThreadedExecutor that ``runner.run_node`` uses (one callback at a time)."""
        def callback(msg):
            self._last_arrival = time.monotonic()
            self._idle_reported = False
            sub = callback.subscription
            more = DRAIN_BATCH if sub is not None else 0
            while True:
                try:
                    handler(msg)
                except Exception as exc:  # noqa: BLE001 - keep the node alive, report it
                    self._internal_error(exc)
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
        """``fn()`` from a timer or parameter callback, with the subscriptions' guard."""
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - keep the node alive, report it
            self._internal_error(exc)

    def _internal_error(self, exc):
        """An unexpected exception while handling input: count it, log it once per kind,
        and start the filter afresh rather than let the node die or publish garbage."""
        key = f"internal errors: {type(exc).__name__}"
        if not self.counts.get(key):
            self.get_logger().error(f"{type(exc).__name__}: {exc}; re-initializing the filter")
        self._count(key)
        self._reset_filter()

    # ------------------------------------------------------------------ ordering
    def _dispatch(self, t, kind, item):
        """Process an input now, or hold it in the sort window."""
        if self._window > 0.0:
            self._enqueue(t, kind, item)
        else:
            self._processors[kind](item)

    def _enqueue(self, t, prio, item):
        self._seq += 1
        heapq.heappush(self._heap, (t, prio, self._seq, item))
        # the window follows the IMU clock: one GNSS message with a wild stamp cannot
        # push it ahead for good
        if prio == _IMU and t > self._newest:
            self._newest = t
        self._drain()

    def _drain(self, limit=None):
        """Process the buffered messages stamped before ``limit``, by default the newest
        stamp minus the window (``math.inf``: all of them), in stamp order."""
        if limit is None:
            limit = self._newest - self._window
        heap = self._heap
        while heap and heap[0][0] < limit:
            _, kind, _, it = heapq.heappop(heap)
            self._processors[kind](it)

    def flush(self):
        """Process everything held in the sort buffer, then the fixes waiting for a velocity."""
        self._drain(math.inf)
        while self._held_fixes:
            self._deliver(self._held_fixes.pop(0), None)

    # ------------------------------------------------------------------ processing
    def _process_imu(self, item):
        t = item[0]
        if t > self._last_t:
            self._last_t = t
            if self._held_fixes and t - self._held_fixes[0].t > PAIR_HOLD_IMU:
                self._expire_held(t, PAIR_HOLD_IMU)
        filt = self._filt
        if filt is None:
            if self._auto:
                r = self._init.push_imu(t, item[3], item[4])
                if r:
                    self._count("imu rejected: " + r)
                elif self._init.result() is not None:
                    self._start_from_initializer()
                return
            # mode parameters, t0 = the first IMU stamp: this sample only fixes the time
            t0_none, nav, P0 = from_parameters(self.params)
            self._start_filter(t, nav, P0)
            if self._out_clock.due(t) and self._filt.t == t:
                self._publish(item[1], item[2])
            return
        t_prev = filt.t
        if t == t_prev and filt.stats["imu_accepted"] == 0:
            # the sample at the initial state's own stamp only fixes the time
            if self._out_clock.due(t):
                self._publish(item[1], item[2])
            return
        r = filt.push_imu(t, item[3], item[4])
        if r is True:
            w = filt.last_rate()
            dt = t - t_prev
            acc = self._w_acc
            acc[0] += w[0] * dt
            acc[1] += w[1] * dt
            acc[2] += w[2] * dt
            acc[3] += dt
        if self._out_clock.due(t) and filt.t == t:
            self._publish(item[1], item[2])

    def _process_fix(self, fx):
        if self._last_t < fx.t:
            self._last_t = fx.t
        if self._gnss_last < fx.t:
            self._gnss_last = fx.t
        if self._held_vels:
            self._prune_vels(fx.t)
        for i, v in enumerate(self._held_vels):
            if abs(v.t - fx.t) <= PAIR_TOLERANCE:
                del self._held_vels[i]
                self._deliver(fx, v)
                return
        if not self._use_vel:
            self._deliver(fx, None)
            return
        self._held_fixes.append(fx)
        self._expire_held(self._gnss_last)

    def _process_vel(self, v):
        if self._gnss_last < v.t:
            self._gnss_last = v.t
            self._expire_held(v.t)
        if self._held_vels:
            self._prune_vels(v.t)
        for i, fx in enumerate(self._held_fixes):
            if abs(v.t - fx.t) <= PAIR_TOLERANCE:
                del self._held_fixes[i]
                self._deliver(fx, v)
                return
        self._held_vels.append(v)

    def _prune_vels(self, now):
        """Drop held velocities whose fix did not come within PAIR_HOLD of stamps."""
        now = max(now, self._gnss_last)
        keep = []
        for old in self._held_vels:
            if now - old.t > PAIR_HOLD:
                self._count("velocities without fix")
            else:
                keep.append(old)
        self._held_vels = keep

    def _expire_held(self, now, hold=PAIR_HOLD):
        while self._held_fixes and now - self._held_fixes[0].t > hold:
            self._deliver(self._held_fixes.pop(0), None)

    def _deliver(self, fx, v):
        """Apply one GNSS epoch (fix, optional velocity) to the filter or the initializer."""
        if v is None and self._use_vel:
            self._count("fixes without velocity")
        if self._datum is None:
            self._set_datum(fx.llh)
        fix = GnssFix(fx.t, fx.llh, fx.cov_ned, None if v is None else v.vel_ned,
                      None if v is None else v.cov_ned)
        if self._filt is None:
            if self._init is not None:
                self._init.push_gnss(fix)
                if self._init.result() is not None:
                    self._start_from_initializer()
            else:
                self._count("gnss rejected: before the initial state")
            return
        self._last_result = self._filt.push_gnss(fix)

    # ------------------------------------------------------------------ filter life cycle
    def _reset_filter(self):
        """Forget the filter; the next samples re-initialize it (as at start-up), with the
        parameters as they are now (a ``datum`` parameter replaces the current datum)."""
        self._fold_filter_stats()
        self._auto = self.params["initial_state.mode"] == "auto"
        if self.params["datum"]:
            self._set_datum(cv.llh_from_degrees(*self.params["datum"]))
        self._filt = None
        self._out_clock = None
        self._init = auto_initializer(self.params) if self._auto else None
        if not self._auto:
            t0, nav, P0 = from_parameters(self.params)
            if t0 is not None:
                self._start_filter(t0, nav, P0)

    def _start_filter(self, t0, nav, P0):
        self._filt = InsGnssFilter(self.params.filter_config(), t0, nav, P0)
        self._out_clock = OutputClock(self._output_rate)
        self._w_acc = [0.0, 0.0, 0.0, 0.0]

    def _start_from_initializer(self):
        init = self._init
        t0, nav, P0 = init.result()
        self._start_filter(t0, nav, P0)
        self.get_logger().info(f"initialized at t = {t0:.3f} s: {init.status}")
        self._init = None
        filt = self._filt
        for t, g, a in init.samples_after(t0):
            t_prev = filt.t
            if filt.push_imu(t, g, a) is True:
                w = filt.last_rate()
                dt = t - t_prev
                acc = self._w_acc
                for k in range(3):
                    acc[k] += w[k] * dt
                acc[3] += dt
            if self._out_clock.due(t) and filt.t == t:
                self._publish(*cv.sec_to_sec_nsec(t))
                if self._filt is not filt:     # reset by a non-finite state
                    return

    def _fold_filter_stats(self):
        filt = getattr(self, "_filt", None)
        if filt is None:
            return
        tot = self._filter_totals
        for key, val in filt.stats.items():
            if isinstance(val, dict):
                d = tot.setdefault(key, {})
                for k, n in val.items():
                    d[k] = d.get(k, 0) + n
            elif key in ("imu_accepted", "imu_gaps", "gnss_applied", "gnss_late", "gnss_forced"):
                tot[key] = tot.get(key, 0) + val

    def _restart(self, why):
        """The source restarted (bag loop): finish the old data, reset, re-initialize."""
        self.flush()
        self._count("source restarts")
        self.get_logger().warning(f"{why}: source restarted, re-initializing the filter")
        self._reset_filter()
        self._held_fixes = []
        self._held_vels = []
        self._newest = -math.inf
        self._last_t = -math.inf
        self._gnss_last = -math.inf
        self._imu_newest = None
        self._rate_marks = {"imu": None, "gnss": None}

    def _count(self, key, n=1):
        self.counts[key] = self.counts.get(key, 0) + n

    # ------------------------------------------------------------------ outputs
    def _set_datum(self, llh):
        self._datum = np.array(llh, dtype=float)
        self._datum_ecef = earth.llh_to_ecef(self._datum)
        self._datum_ne = earth.mat_ne(self._datum[0], self._datum[1])

    def _enu(self, lat, lon, h):
        """ENU coordinates (m) in the map plane of a point (scalar floats; no numpy)."""
        sl, cl = math.sin(lat), math.cos(lat)
        n = earth.A / math.sqrt(1.0 - earth.E2 * sl * sl)
        x = (n + h) * cl * math.cos(lon) - self._datum_ecef[0]
        y = (n + h) * cl * math.sin(lon) - self._datum_ecef[1]
        z = (n * (1.0 - earth.E2) + h) * sl - self._datum_ecef[2]
        m = self._datum_ne
        north = m[0, 0] * x + m[0, 1] * y + m[0, 2] * z
        east = m[1, 0] * x + m[1, 1] * y + m[1, 2] * z
        down = m[2, 0] * x + m[2, 1] * y + m[2, 2] * z
        return east, north, -down

    def _publish(self, sec, nsec):
        filt = self._filt
        x = filt.state_tuple()
        P = filt.P
        if not (math.isfinite(sum(x)) and np.isfinite(P).all()):
            self._count("non-finite outputs suppressed")
            self.get_logger().error("non-finite filter state: not published, re-initializing")
            self._reset_filter()
            return
        if self._datum is None:
            self._set_datum(x[4:7])
        quat = x[0:4]
        lat, lon, h = x[4], x[5], x[6]
        llh = (lat, lon, h)
        h_map, mat_map = cv.map_rotation(llh, self._datum)
        ori = cv.map_orientation(quat, h_map)
        mat_nb = dcm_from_quat(np.array(quat))
        pose_cov = cv.pose_covariance(P, quat, mat_map, mat_nb)
        vel_b = mat_nb @ np.array(x[7:10])
        acc = self._w_acc
        if acc[3] > 0.0:
            w_ib = np.array(acc[0:3]) / acc[3]
            period = acc[3]
        else:
            w_ib = np.array(filt.last_rate())
            period = 1.0 / self._output_rate
        w_eb = w_ib - mat_nb @ np.array([earth.OMEGA_IE * math.cos(lat), 0.0,
                                         -earth.OMEGA_IE * math.sin(lat)])
        twist_cov = cv.twist_covariance(P, quat, vel_b, self._arw, period, mat_nb)
        self._w_acc = [0.0, 0.0, 0.0, 0.0]
        east, north, up = self._enu(lat, lon, h)
        if not (math.isfinite(east + north + up + sum(ori)) and np.isfinite(pose_cov).all()
                and np.isfinite(twist_cov).all() and np.isfinite(w_eb).all()):
            self._count("non-finite outputs suppressed")
            return
        # odometry
        od = self._odom
        hd = od.header
        hd.stamp.sec = sec
        hd.stamp.nanosec = nsec
        hd.frame_id = self._map_frame
        od.child_frame_id = self._base_frame
        pose = od.pose.pose
        pose.position.x, pose.position.y, pose.position.z = east, north, up
        o = pose.orientation
        o.x, o.y, o.z, o.w = ori
        od.pose.covariance = pose_cov.ravel()
        tw = od.twist.twist
        tw.linear.x, tw.linear.y, tw.linear.z = float(vel_b[0]), -float(vel_b[1]), -float(vel_b[2])
        tw.angular.x, tw.angular.y, tw.angular.z = (float(w_eb[0]), -float(w_eb[1]),
                                                    -float(w_eb[2]))
        od.twist.covariance = twist_cov.ravel()
        self._pub_odom.publish(od)
        # fix
        nf = self._navsat
        nf.header.stamp.sec = sec
        nf.header.stamp.nanosec = nsec
        nf.header.frame_id = self._base_frame
        nf.latitude = math.degrees(lat)
        nf.longitude = math.degrees(lon)
        nf.altitude = h
        nf.position_covariance = cv.navsat_covariance(P).ravel()
        self._pub_fix.publish(nf)
        # biases, in the IMU's own axes
        bg, ba = filt.bias_tuples()
        if self._flu:
            bg, ba = cv.flu_frd(bg), cv.flu_frd(ba)
        frame = self._imu_frame or self._base_frame
        for m, b, pub in ((self._vg, bg, self._pub_bg), (self._va, ba, self._pub_ba)):
            m.header.stamp.sec = sec
            m.header.stamp.nanosec = nsec
            m.header.frame_id = frame
            m.vector.x, m.vector.y, m.vector.z = b
            pub.publish(m)
        if self._tf is not None and self._publish_tf:
            tfm = TransformStamped()
            tfm.header = od.header
            tfm.child_frame_id = self._base_frame
            tfm.transform.translation.x = east
            tfm.transform.translation.y = north
            tfm.transform.translation.z = up
            tfm.transform.rotation = pose.orientation
            self._tf.sendTransform(tfm)
        self._count("outputs published")

    # ------------------------------------------------------------------ diagnostics
    def diagnostics_values(self):
        """The diagnostics as (key, value) pairs, and the level and message."""
        filt = self._filt
        st = {}
        tot = self._filter_totals
        cur = filt.stats if filt is not None else {}
        for key in ("imu_accepted", "imu_gaps", "gnss_applied", "gnss_late", "gnss_forced"):
            st[key] = tot.get(key, 0) + cur.get(key, 0)
        for key in ("imu_rejected", "gnss_rejected"):
            d = dict(tot.get(key, {}))
            for k, n in cur.get(key, {}).items():
                d[k] = d.get(k, 0) + n
            st[key] = d
        imu_rej = dict(st["imu_rejected"])
        gnss_rej = dict(st["gnss_rejected"])
        for k, n in self.counts.items():
            if k.startswith("imu rejected: "):
                r = k[len("imu rejected: "):]
                imu_rej[r] = imu_rej.get(r, 0) + n
            elif k.startswith("gnss rejected: "):
                r = k[len("gnss rejected: "):]
                gnss_rej[r] = gnss_rej.get(r, 0) + n
        gated = sum(n for k, n in gnss_rej.items() if k.startswith("innovation gate"))
        kv = []
        if filt is None:
            state = "initializing: " + (self._init.status if self._init is not None
                                        else "waiting for the first IMU sample")
        else:
            state = "running"
        kv.append(("state", state))
        kv.append(("imu rate [Hz]", self._rate("imu", self.received["imu"])))
        kv.append(("gnss rate [Hz]", self._rate("gnss", self.received["fix"])))
        kv.append(("imu received", self.received["imu"]))
        kv.append(("imu accepted", st["imu_accepted"]))
        kv.append(("imu rejected", sum(imu_rej.values())))
        for k in sorted(imu_rej):
            kv.append((f"imu rejected: {k}", imu_rej[k]))
        kv.append(("imu gaps", st["imu_gaps"]))
        kv.append(("gnss fixes received", self.received["fix"]))
        kv.append(("gnss velocities received", self.received["vel"]))
        kv.append(("gnss applied", st["gnss_applied"]))
        kv.append(("gnss rejected", sum(gnss_rej.values())))
        for k in sorted(gnss_rej):
            kv.append((f"gnss rejected: {k}", gnss_rej[k]))
        kv.append(("late fixes", st["gnss_late"]))
        kv.append(("gated", gated))
        kv.append(("forced after gate rejections", st["gnss_forced"]))
        for k in ("fixes without velocity", "velocities without fix", "bad covariance replaced",
                  "bad velocity covariance replaced", "source restarts",
                  "non-finite outputs suppressed", "outputs published"):
            kv.append((k, self.counts.get(k, 0)))
        for k in sorted(self.counts):
            if k.startswith("gnss velocity rejected: "):
                kv.append((k, self.counts[k]))
        since = math.nan
        sig_h = sig_v = nis_p = nis_v = math.nan
        if filt is not None:
            last = filt.stats["last_update_t"]
            if math.isfinite(last):
                since = max(filt.t - last, 0.0)
            d = np.diag(filt.P)
            sig_h = math.sqrt(d[3] + d[4])
            sig_v = math.sqrt(d[5])
            nis_p = filt.stats["last_nis_pos"]
            nis_v = filt.stats["last_nis_vel"]
        kv.append(("time since last gnss update [s]", since))
        kv.append(("position sigma horizontal [m]", sig_h))
        kv.append(("position sigma vertical [m]", sig_v))
        kv.append(("last nis pos", nis_p))
        kv.append(("last nis vel", nis_v))
        kv.append(("sort buffer", len(self._heap)))
        bad = sum(n for k, n in list(imu_rej.items()) + list(gnss_rej.items())
                  if any(m in k for m in _MALFORMED))
        bad += self.counts.get("bad covariance replaced", 0)
        bad += self.counts.get("bad velocity covariance replaced", 0)
        bad += sum(n for k, n in self.counts.items() if k.startswith("gnss velocity rejected"))
        new_bad = bad - self._bad_at_report
        self._bad_at_report = bad
        if new_bad >= BAD_INPUT_ERROR:
            level, message = DiagnosticStatus.ERROR, f"{new_bad} malformed inputs since last report"
        elif filt is None:
            level, message = DiagnosticStatus.WARN, state
        elif not (since <= GNSS_STALE):
            level = DiagnosticStatus.WARN
            message = ("no GNSS update yet" if math.isnan(since)
                       else f"no GNSS update for {since:.1f} s")
        else:
            level, message = DiagnosticStatus.OK, "running"
        return kv, level, message

    def _rate(self, which, count):
        """Message rate from the stamps since the previous report (Hz): 0 when nothing came
        since then, nan when it cannot be told (no messages yet, stamps not advancing)."""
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
                                  hardware_id=self._imu_frame or self._base_frame)
        status.values = [KeyValue(key=k, value=_fmt(v)) for k, v in kv]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [status]
        self._pub_diag.publish(arr)

    def destroy_node(self):
        try:
            if rclpy.ok(context=self.context):
                self.flush()
        except Exception:   # noqa: BLE001 - shutting down: never mask the original exit
            pass
        return super().destroy_node()


def _fmt(v):
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def main(args=None):
    """Entry point of ``fusion_node``; returns the exit status (1 on invalid parameters)."""
    return run_node(FusionNode, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
