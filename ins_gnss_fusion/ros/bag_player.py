"""``bag_player``: replays a rosbag2 (MCAP or sqlite3) into the live graph.

It reads the bag with rosbags.

The messages are published as the CDR bytes stored in the bag (never deserialized), on
publishers of their recorded types (the message class is imported from the type name,
``sensor_msgs/msg/Imu`` -> ``sensor_msgs.msg.Imu``), so the header stamps are untouched.
``/clock`` (rosgraph_msgs/Clock) carries the bag time (the messages' log times: for a bag
written by ``ins-gnss-fusion convert``, their header stamps).

Parameters (``--ros-args -p name:=value``)
------------------------------------------
``bag`` (string, required)
    The bag directory (or a single ``.mcap`` / ``.db3`` file).
``topics`` (string array, default all)
    The topics to play.
``rate`` (float or ``max``, default 1.0)
    A factor of real time, paced on the wall clock (``2.0`` plays twice as fast);
    ``0`` or ``max``: lossless, as fast as the graph keeps up (below).
``start_offset`` (s, 0), ``duration`` (s, 0 = to the end)
    The span played, from the bag's first message.
``loop`` (bool, false)
    Play again from the start when done (the stamps repeat: consumers see a restart).
``publish_clock`` (bool, true), ``clock_period`` (s of bag time, 0.01)
    ``/clock`` before the first message, whenever the bag time has advanced by
    ``clock_period`` and once more at the end.
``wait_topics`` (string array, default none), ``wait_count`` (int, 1), ``wait_timeout``
(s, 30; 0 = forever), ``wait_settle`` (s, 0.5)
    Before the first message, wait until each of these played topics has ``wait_count``
    matched subscriptions, then ``wait_settle`` more seconds; a timeout is an error (exit
    status 1), not a silent start. The settle time is needed: DDS matches the two ends of
    a topic separately, the publisher's count only says that *its* end has matched, and a
    VOLATILE reader whose end matches later treats what was sent before as not meant for
    it (see docs/notes/ros.md, "Why the player waits to settle").
``pace_topic`` (string, default off), ``pace_type`` (string, default: from the graph),
``pace_max_lead`` (s, 0.5), ``pace_timeout`` (s, 5.0), ``pace_initial_rate`` (0 = off),
``pace_input_topic`` (string, default off)
    Progress pacing: a stamped topic the consumer publishes as it goes (the fusion node's
    ``/odometry/filtered``); the player never gets more than ``pace_max_lead`` of bag time
    ahead of the newest stamp seen there. If nothing new arrives for ``pace_timeout`` s of
    wall time, one more ``pace_max_lead`` is let through (with a warning) so that a
    consumer that is initializing (publishing nothing yet) cannot stall the replay. With
    ``pace_initial_rate`` > 0, until the first progress message the player plays at that
    factor of real time instead (no burst of ``pace_max_lead`` at once: a consumer that
    sorts its inputs in a window shorter than the lead would see a relayed topic late).
    With ``pace_input_topic`` (the consumer's input its progress follows: the fusion
    node's IMU), only that topic's messages are held, each by its own header stamp, the
    clock of the consumer's progress; the others go out in the bag's order between them.
    Without it every message is held by its log time. With it, a bag whose stamps run on
    another clock than its log times (a driver's time since boot, GPS time) is paced
    as well, and the fixes logged after the last IMU sample are not held for an output that
    cannot come (``pace_timeout`` each lead).
    Each pass of a ``loop`` is paced afresh: the progress counts from the pass's own first
    message, and a progress stamp more than ``pace_max_lead`` ahead of what the pass has
    published is not taken (a consumer is not ahead of its input: it is a late output of
    the pass before).
``max_rate_hz`` (float, 0 = no cap)
    At most this many messages per second of wall time.
``burst`` (int, 200)
    Messages published between two turns of the executor in ``max`` mode.
``exit_when_done`` (bool, true), ``ack_timeout`` (s, 30)
    When done, wait up to ``ack_timeout`` for every reliable subscriber to acknowledge what
    was sent, publish the last ``/clock`` and exit (status 0); else keep spinning.

Lossless mode (``rate: max``)
-----------------------------
The player has no acknowledgement topic from its consumers; losslessness comes from DDS
flow control, with two layers:

1. Every publisher is RELIABLE with KEEP_ALL history. A reliable writer keeps each sample
   until every matched reliable reader has acknowledged it, and a KEEP_ALL reader (the
   recorder, a node subscribing with ``reliable`` + ``keep_all``) does not acknowledge a
   sample it has no room for; when the writer's history is full, ``publish`` blocks (Fast
   DDS ``max_blocking_time``, 100 ms) and then fails *without writing the sample*: the
   player counts a retry, spins and publishes the same bytes again. So the player can
   never run ahead of a KEEP_ALL reliable reader by more than the history's resource
   limits: end-to-end backpressure, no message lost, whatever the speeds.
2. A consumer with a finite queue (KEEP_LAST depth d, best effort or reliable: the reader
   acknowledges and then overwrites what its callback has not taken) cannot be protected
   by DDS. For it, ``pace_topic`` bounds what is in flight to ``pace_max_lead`` of bag time
   ahead of the consumer's last output (at 200 Hz IMU, 0.5 s = 100 messages: d must exceed
   that, less the consumer's own reordering window and output period). At start the player
   warns about every best-effort subscriber of a played topic when no ``pace_topic`` is set
   (what pacing is worth: see docs/notes/ros.md, "Pacing a best-effort consumer").

The publishing loop never sleeps on the wall clock in this mode (unless ``max_rate_hz``).
"""
from __future__ import annotations

import importlib
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..data.cdr import header_stamp

try:                                   # the exception rclpy raises when publish() fails
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    _RCLError = _rclpy.RCLError
except (ImportError, AttributeError):  # pragma: no cover
    _RCLError = RuntimeError

_NS = 1_000_000_000
CLOCK_TOPIC = "/clock"


class PlayerError(RuntimeError):
    """The bag or the parameters cannot be played as asked; one line."""


def message_class(msgtype: str):
    """The rclpy message class of ``pkg/msg/Name`` (or ``pkg/Name``)."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise PlayerError(f"cannot resolve message type {msgtype!r}")
    try:
        module = importlib.import_module(f"{parts[0]}.{parts[1]}")
        return getattr(module, parts[2])
    except (ImportError, AttributeError):
        raise PlayerError(f"message type {msgtype} is not installed (no Python module "
                          f"{parts[0]}.{parts[1]}.{parts[2]})") from None


def as_str_list(value, name):
    """A string-array parameter given as None, a string (comma separated) or a list."""
    if value is None:
        return []
    if isinstance(value, str):
        return [v.strip() for v in value.split(",") if v.strip()]
    if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        return [v for v in value if v]
    raise PlayerError(f"parameter {name} must be a list of strings, got {value!r}")


def as_float(value, name, minimum=None):
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise PlayerError(f"parameter {name} must be a number, got {value!r}") from None
    if not math.isfinite(out) or (minimum is not None and out < minimum):
        raise PlayerError(f"parameter {name} must be a finite number >= {minimum}, "
                          f"got {value!r}")
    return out


def lossless_qos():
    """RELIABLE + KEEP_ALL + VOLATILE: the publishers' (and a lossless reader's) QoS."""
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def header_stamp_ns(data) -> int | None:
    """Stamp (ns) of a serialized message whose first field is a std_msgs/Header.

    From its bytes (:func:`ins_gnss_fusion.data.cdr.header_stamp`); None if not plain CDR.
    """
    stamp = header_stamp(data)
    return None if stamp is None else stamp[0] * _NS + stamp[1]


@dataclass
class PlayStats:
    """What one :meth:`BagPlayer.play` sent."""

    count: int = 0
    per_topic: dict = field(default_factory=dict)
    clock_count: int = 0
    retries: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    wall_time: float = 0.0          # first to last message published, s
    pace_releases: int = 0
    acked: bool = True
    ack_time: float = 0.0

    @property
    def rate(self) -> float:
        """Messages per second of wall time."""
        return self.count / self.wall_time if self.wall_time > 0 else math.inf

    @property
    def real_time_factor(self) -> float:
        """Bag time played per second of wall time."""
        if self.first_ns is None or self.wall_time <= 0:
            return math.nan
        return (self.last_ns - self.first_ns) / _NS / self.wall_time


_DYN = ParameterDescriptor(dynamic_typing=True)


class BagPlayer(Node):
    """The ``bag_player`` node; :meth:`play` publishes the bag once."""

    def __init__(self, **kwargs):
        super().__init__("bag_player", **kwargs)
        defaults = {
            "bag": "", "topics": None, "rate": 1.0, "start_offset": 0.0, "duration": 0.0,
            "loop": False, "publish_clock": True, "clock_period": 0.01, "wait_topics": None,
            "wait_count": 1, "wait_timeout": 30.0, "wait_settle": 0.5, "pace_topic": "",
            "pace_type": "", "pace_max_lead": 0.5, "pace_timeout": 5.0,
            "pace_initial_rate": 0.0, "pace_input_topic": "", "max_rate_hz": 0.0,
            "burst": 200, "exit_when_done": True, "ack_timeout": 30.0,
        }
        raw = {k: self.declare_parameter(k, v, _DYN).value for k, v in defaults.items()}
        self.cfg = self._validate(raw)
        self._open_bag()
        qos = lossless_qos()
        self.pubs = {}
        for topic, msgtype in self.topic_types.items():
            self.pubs[topic] = self.create_publisher(message_class(msgtype), topic, qos)
        self.clock_pub = None
        if self.cfg["publish_clock"]:
            from rosgraph_msgs.msg import Clock
            self._clock_cls = Clock
            self.clock_pub = self.create_publisher(
                Clock, CLOCK_TOPIC, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        self._pace_stamp = None         # the consumer's newest progress stamp (ns), this pass
        self._pace_sub = None
        self._pace_wall = None
        self._played_ns = None          # the newest stamp this pass has published (ns)
        self._pace_lead = int(round(self.cfg["pace_max_lead"] * _NS))
        self._pace_input = self.cfg["pace_input_topic"] or None
        if self._pace_input is not None and self._pace_input not in self.topic_types:
            raise PlayerError(f"pace_input_topic: {self._pace_input} is not a played topic")

    # ------------------------------------------------------------------ set-up
    def _validate(self, raw):
        cfg = {}
        bag = raw["bag"]
        if not isinstance(bag, str) or not bag:
            raise PlayerError("parameter bag (the bag to play) is required")
        cfg["bag"] = bag
        cfg["topics"] = as_str_list(raw["topics"], "topics")
        rate = raw["rate"]
        if isinstance(rate, str) and rate.strip().lower() == "max":
            rate = 0.0
        cfg["rate"] = as_float(rate, "rate", 0.0)
        for key in ("start_offset", "duration", "clock_period", "wait_timeout", "wait_settle",
                    "pace_max_lead", "pace_timeout", "pace_initial_rate", "max_rate_hz",
                    "ack_timeout"):
            cfg[key] = as_float(raw[key], key, 0.0)
        if cfg["pace_max_lead"] <= 0:
            raise PlayerError("parameter pace_max_lead must be > 0")
        for key in ("loop", "publish_clock", "exit_when_done"):
            if not isinstance(raw[key], bool):
                raise PlayerError(f"parameter {key} must be true or false, got {raw[key]!r}")
            cfg[key] = raw[key]
        for key, lo in (("wait_count", 1), ("burst", 1)):
            value = raw[key]
            if isinstance(value, bool) or not isinstance(value, int) or value < lo:
                raise PlayerError(f"parameter {key} must be an integer >= {lo}, "
                                  f"got {value!r}")
            cfg[key] = value
        cfg["wait_topics"] = as_str_list(raw["wait_topics"], "wait_topics")
        for key in ("pace_topic", "pace_type", "pace_input_topic"):
            if not isinstance(raw[key], str):
                raise PlayerError(f"parameter {key} must be a string, got {raw[key]!r}")
            cfg[key] = raw[key]
        return cfg

    def _open_bag(self):
        from ..data.bag_contract import BagError
        from ..data.bag_read import open_reader
        path = Path(self.cfg["bag"])
        try:
            reader = open_reader(path)
        except BagError as exc:
            raise PlayerError(str(exc)) from None
        self.reader = reader
        present = {}
        for c in reader.connections:
            present.setdefault(c.topic, c.msgtype)
        wanted = self.cfg["topics"] or sorted(present)
        missing = [t for t in wanted if t not in present]
        if missing:
            raise PlayerError(f"bag {path}: no topic {', '.join(missing)} "
                              f"(has {', '.join(sorted(present))})")
        if self.cfg["publish_clock"] and CLOCK_TOPIC in wanted:
            self.get_logger().warning("the bag's own /clock is not played (publish_clock)")
            wanted = [t for t in wanted if t != CLOCK_TOPIC]
        self.topic_types = {t: present[t] for t in wanted}
        for t in self.cfg["wait_topics"]:
            if t not in self.topic_types and t != CLOCK_TOPIC:
                raise PlayerError(f"wait_topics: {t} is not a played topic")
        self.connections = [c for c in reader.connections if c.topic in self.topic_types]
        start = reader.start_time + int(round(self.cfg["start_offset"] * _NS))
        stop = reader.end_time
        if self.cfg["duration"] > 0:
            stop = min(stop, start + int(round(self.cfg["duration"] * _NS)))
        self.span = (start, stop)

    def close(self):
        if getattr(self, "reader", None) is not None:
            self.reader.close()
            self.reader = None

    # ------------------------------------------------------------------ helpers
    def _spin(self, executor, timeout=0.0):
        if not rclpy.ok(context=self.context):
            raise ExternalShutdownException()
        executor.spin_once(timeout_sec=timeout)

    def wait_for_subscribers(self, executor):
        """Block until each ``wait_topics`` entry has ``wait_count`` subscriptions."""
        topics = self.cfg["wait_topics"]
        if not topics:
            return
        pubs = {t: (self.clock_pub if t == CLOCK_TOPIC else self.pubs[t]) for t in topics}
        if any(p is None for p in pubs.values()):
            raise PlayerError("wait_topics names /clock but publish_clock is false")
        need = self.cfg["wait_count"]
        timeout = self.cfg["wait_timeout"]
        deadline = time.monotonic() + timeout if timeout > 0 else math.inf
        while True:
            short = [t for t, p in pubs.items() if p.get_subscription_count() < need]
            if not short:
                break
            if time.monotonic() > deadline:
                raise PlayerError(f"no {need} subscriber(s) on {', '.join(short)} within "
                                  f"{timeout:g} s")
            self._spin(executor, 0.05)
        settle = time.monotonic() + self.cfg["wait_settle"]
        while time.monotonic() < settle:
            self._spin(executor, min(0.05, max(0.0, settle - time.monotonic())))

    def _check_lossless(self):
        """Warn about subscribers a max-rate replay cannot protect (see the module doc).

        Discovery tells a reader's reliability but not its history (KEEP_LAST readers
        cannot be told from KEEP_ALL ones here), so only best-effort readers are named.
        """
        if self.cfg["pace_topic"]:
            return
        for topic in self.pubs:
            for info in self.get_subscriptions_info_by_topic(topic):
                if info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT:
                    self.get_logger().warning(
                        f"{topic}: subscriber {info.node_namespace.rstrip('/')}/"
                        f"{info.node_name} is best effort: at rate max it may drop "
                        f"messages; set pace_topic or subscribe reliable keep_all")

    def _setup_pace(self, executor):
        topic = self.cfg["pace_topic"]
        if not topic or self._pace_sub is not None:
            return
        msgtype = self.cfg["pace_type"]
        timeout = self.cfg["wait_timeout"]
        deadline = time.monotonic() + timeout if timeout > 0 else math.inf
        while not msgtype:
            types = dict(self.get_topic_names_and_types())
            if topic in types and types[topic]:
                msgtype = types[topic][0]
                break
            if time.monotonic() > deadline:
                raise PlayerError(f"pace_topic {topic}: not in the graph within {timeout:g} s "
                                  f"(set pace_type to subscribe before it appears)")
            self._spin(executor, 0.05)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        self._pace_sub = self.create_subscription(message_class(msgtype), topic,
                                                  self._on_pace, qos, raw=True)
        self.get_logger().info(f"pacing on {topic} ({msgtype}): at most "
                               f"{self.cfg['pace_max_lead']:g} s of bag time ahead")

    def _on_pace(self, data):
        stamp = header_stamp_ns(data)
        played = self._played_ns
        if stamp is None or played is None or stamp > played + self._pace_lead:
            return                      # not this pass's progress (the module docstring)
        if self._pace_stamp is None or stamp > self._pace_stamp:
            self._pace_stamp = stamp
            self._pace_wall = time.monotonic()

    def _publish(self, pub, data, executor, stats):
        while True:
            try:
                pub.publish(data)
                return
            except _RCLError:
                # the writer's history is full (a KEEP_ALL reader is behind): the sample
                # was not written; let the graph drain and publish it again
                stats.retries += 1
                self._spin(executor, 0.001)

    def _send_clock(self, stamp_ns, stats):
        msg = self._clock_cls()
        msg.clock.sec = int(stamp_ns // _NS)
        msg.clock.nanosec = int(stamp_ns % _NS)
        self.clock_pub.publish(msg)
        stats.clock_count += 1

    # ------------------------------------------------------------------ playing
    def play(self, executor) -> PlayStats:
        """Wait for subscribers, publish the span once (or forever with ``loop``)."""
        self.wait_for_subscribers(executor)
        self._setup_pace(executor)
        if self.cfg["rate"] == 0.0:
            self._check_lossless()
        while True:
            stats = self._play_once(executor)
            if not self.cfg["loop"]:
                return stats

    def _play_once(self, executor) -> PlayStats:
        cfg = self.cfg
        stats = PlayStats(per_topic={t: 0 for t in self.pubs})
        rate, cap = cfg["rate"], cfg["max_rate_hz"]
        burst = cfg["burst"]
        lead = self._pace_lead
        clock_step = int(round(cfg["clock_period"] * _NS))
        # a pass is paced on its own progress, not on what the consumer did in the last one
        self._pace_stamp = self._played_ns = None
        start_ns, stop_ns = self.span
        span_ns = max(1, stop_ns - start_ns)
        log = self.get_logger()
        log.info(f"playing {cfg['bag']}: {len(self.pubs)} topic(s), "
                 f"{(stop_ns - start_ns) / _NS:.1f} s of bag time, rate "
                 f"{'max (lossless)' if rate == 0 else f'{rate:g}x'}")
        pubs = {c.id: self.pubs[c.topic] for c in self.connections}
        topic_of = {c.id: c.topic for c in self.connections}
        wall0 = time.monotonic()
        next_spin = wall0
        last_clock = None
        next_report = 0.1
        pace_base = None        # pacing before any progress message: from the first key
        for conn, stamp, data in self.reader.messages(connections=self.connections,
                                                      start=start_ns, stop=stop_ns):
            if stats.first_ns is None:
                stats.first_ns = stamp
            key = self._pace_key(topic_of[conn.id], stamp, data)
            if key is not None and pace_base is None:
                pace_base = key
                self._pace_wall = self._pace_start = time.monotonic()
            # pacing: wall clock (rate), message cap, consumer progress
            if rate > 0.0:
                target = wall0 + (stamp - stats.first_ns) / _NS / rate
                while True:
                    now = time.monotonic()
                    if now >= target:
                        break
                    if now >= next_spin:
                        self._spin(executor, 0.0)
                        next_spin = now + 0.05
                    time.sleep(min(target - now, 0.05))
            if cap > 0.0:
                target = wall0 + stats.count / cap
                now = time.monotonic()
                if now < target:
                    time.sleep(target - now)
            if key is not None:
                pace_base = self._wait_for_consumer(executor, key, pace_base, lead, stats)
            if self.clock_pub is not None and (last_clock is None
                                               or stamp - last_clock >= clock_step):
                self._send_clock(stamp, stats)
                last_clock = stamp
            self._publish(pubs[conn.id], data, executor, stats)
            stats.count += 1
            stats.per_topic[topic_of[conn.id]] += 1
            stats.last_ns = stamp
            if key is not None:
                self._played_ns = key
            if stats.count % burst == 0:
                self._spin(executor, 0.0)
            done = (stamp - start_ns) / span_ns
            if done >= next_report:
                log.info(f"{int(done * 100 + 1e-9):3d} % ({stats.count} messages, "
                         f"{time.monotonic() - wall0:.1f} s)")
                while next_report <= done:
                    next_report += 0.1
        stats.wall_time = time.monotonic() - wall0
        return self._finish(executor, stats)

    def _pace_key(self, topic, stamp, data):
        """The time a message is paced by (ns): None, not held (module docstring)."""
        if self._pace_sub is None:
            return None
        if self._pace_input is None:
            return stamp
        if topic != self._pace_input:
            return None
        key = header_stamp_ns(data)
        return stamp if key is None else key

    def _wait_for_consumer(self, executor, stamp, pace_base, lead, stats):
        """Hold the message stamped ``stamp`` until the pace topic's consumer is near it.

        Near: within ``lead`` ns of it; after ``pace_timeout`` s without progress let
        ``lead`` more go. Returns the (possibly advanced) pacing base.
        """
        cfg = self.cfg
        initial = cfg["pace_initial_rate"]
        while initial > 0.0 and self._pace_stamp is None:
            played = (time.monotonic() - self._pace_start) * initial * _NS
            if stamp <= pace_base + played:
                return pace_base
            self._spin(executor, 0.002)
        while True:
            ref = self._pace_stamp if self._pace_stamp is not None else pace_base
            ref = max(ref, pace_base)
            if stamp <= ref + lead:
                return pace_base
            self._spin(executor, 0.002)
            if time.monotonic() - self._pace_wall > cfg["pace_timeout"]:
                pace_base = ref + lead
                self._pace_wall = time.monotonic()
                stats.pace_releases += 1
                self.get_logger().warning(
                    f"pace_topic {cfg['pace_topic']}: no progress for "
                    f"{cfg['pace_timeout']:g} s; letting {lead / _NS:g} s more go")

    def _finish(self, executor, stats):
        """The last /clock, the wait for acknowledgements, the summary line."""
        if self.clock_pub is not None and stats.last_ns is not None:
            self._send_clock(stats.last_ns, stats)
        t_ack = time.monotonic()
        stats.acked = self._wait_acked(executor)
        stats.ack_time = time.monotonic() - t_ack
        rtf = stats.real_time_factor
        self.get_logger().info(
            f"done: {stats.count} messages in {stats.wall_time:.2f} s "
            f"({stats.rate:.0f} msg/s, {rtf:.1f}x real time), {stats.retries} "
            f"publish retries, {stats.clock_count} /clock; all acknowledged "
            f"{'' if stats.acked else 'NOT '}after {stats.ack_time:.2f} s")
        return stats

    def _wait_acked(self, executor):
        timeout = self.cfg["ack_timeout"]
        if timeout <= 0:
            return True
        from rclpy.duration import Duration
        deadline = time.monotonic() + timeout
        ok = True
        for topic, pub in self.pubs.items():
            while True:
                if pub.wait_for_all_acked(Duration(seconds=0.1)):
                    break
                self._spin(executor, 0.0)
                if time.monotonic() > deadline:
                    self.get_logger().warning(f"{topic}: not every subscriber acknowledged "
                                              f"within {timeout:g} s")
                    ok = False
                    break
        return ok


def main(args=None):
    rclpy.init(args=args)
    node = None
    executor = None
    status = 0
    try:
        node = BagPlayer()
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        node.play(executor)
        if not node.cfg["exit_when_done"]:
            executor.spin()
    except PlayerError as exc:
        if node is not None:
            node.get_logger().error(str(exc))
        else:
            print(f"bag_player: {exc}", file=sys.stderr)
        status = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        status = 0
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
