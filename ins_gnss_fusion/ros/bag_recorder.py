"""``bag_recorder``: records topics of the live graph to a rosbag2 with rosbags.

Each topic is subscribed with ``raw=True`` as soon as it appears in the graph (its type is
taken from ``get_topic_names_and_types``; the recorder keeps looking for topics that are
not there yet), and the CDR bytes are written as they arrive, never deserialized, so any
message type the package's rosbags typestore (:func:`ins_gnss_fusion.data.cdr.typestore`)
knows (every ROS 2 Jazzy standard type; others are looked up as ``.msg`` files in the ament
index and registered on it) can be recorded.

Parameters (``--ros-args -p name:=value``)
------------------------------------------
``output`` (string, required)
    The bag directory to create; an existing one is refused unless ``force`` (then it is
    replaced, provided it holds nothing but bag files).
``topics`` (string array, required)
    Topics to record (absolute names, e.g. ``/odometry/filtered``).
``storage`` (``mcap`` | ``sqlite3``, default mcap), ``compression`` (``zstd`` | ``none``,
default zstd; MCAP chunk compression)
``qos_reliable`` (bool, true)
    Subscribe RELIABLE with KEEP_ALL history: the recorder then exerts DDS backpressure on a
    reliable publisher and loses nothing (see ``bag_player``). A topic whose publishers are
    all best effort is subscribed best effort (a reliable reader would not match them),
    with a warning. ``false``: BEST_EFFORT, KEEP_LAST ``qos_depth`` (default 1000).
    Durability follows the publishers: TRANSIENT_LOCAL when they all offer it (so the
    latched ``/gnss/outage`` state is recorded), else VOLATILE.
``log_time`` (``receive`` | ``header``, default receive)
    The bag timestamp of each message: ``receive`` is the node's clock at reception, as
    ``ros2 bag record`` does (the wall clock, or the player's ``/clock`` with
    ``use_sim_time:=true``); ``header`` is the header stamp read from the first 12 bytes
    of the CDR data for types whose first field is ``std_msgs/Header`` (the output bag then
    lines up with the input bag's time base) and the node's clock for the others (set
    ``use_sim_time:=true`` so that both are bag time). The messages are stored unchanged
    either way: their stamps are inside them.
``stop_after_idle`` (s, default 0 = never)
    Stop once at least one message has arrived and none for this long (wall clock).
``force`` (bool, false)

The bag is closed cleanly on SIGINT, SIGTERM (after the messages already delivered are
drained, for up to ``drain_timeout`` s, default 2), idle stop or shutdown; it is readable
afterwards. Exit status 0; 1 on a bad parameter or an unwritable output.
"""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..data.cdr import typestore
from .bag_player import as_float, as_str_list, header_stamp_ns, message_class
from .runner import make_executor

_BAG_SUFFIXES = (".mcap", ".db3", ".db3-wal", ".db3-shm", ".db3-journal", ".zstd")
_DYN = ParameterDescriptor(dynamic_typing=True)


class RecorderError(RuntimeError):
    """Bad parameters or an output that cannot be written; one line."""


def _typestore_with(ts, msgtype):
    """Make sure ``msgtype`` is in the rosbags typestore ``ts`` (from the ament index)."""
    if msgtype in ts.types:
        return
    from rosbags.typesys import get_types_from_msg
    pending = [msgtype]
    found = {}
    while pending:
        name = pending.pop()
        if name in ts.types or name in found:
            continue
        pkg, _, leaf = name.split("/")
        try:
            from ament_index_python.packages import get_package_share_directory
            path = Path(get_package_share_directory(pkg)) / "msg" / f"{leaf}.msg"
            text = path.read_text(encoding="utf-8")
        except Exception:
            raise RecorderError(f"message type {name}: unknown to the rosbags typestore and "
                                f"no {pkg}/msg/{leaf}.msg in the ament index") from None
        types = get_types_from_msg(text, name)
        found.update(types)
        for _, (_, fields) in types.items():
            for _, desc in fields:
                for part in _referenced(desc):
                    pending.append(part)
    ts.register(found)


def _referenced(desc):
    """Type names a rosbags field description refers to."""
    out = []
    if isinstance(desc, tuple):
        kind, value = desc
        if isinstance(value, str) and "/" in value:
            out.append(value)
        elif isinstance(value, tuple):
            out.extend(_referenced(value))
    return out


def _has_leading_header(cls) -> bool:
    fields = list(cls.get_fields_and_field_types().values())
    return bool(fields) and fields[0] in ("std_msgs/Header", "std_msgs/msg/Header")


class BagRecorder(Node):
    """The ``bag_recorder`` node; :meth:`run` records until stopped."""

    def __init__(self, **kwargs):
        super().__init__("bag_recorder", **kwargs)
        defaults = {"output": "", "topics": None, "storage": "mcap", "compression": "zstd",
                    "qos_reliable": True, "qos_depth": 1000, "log_time": "receive",
                    "stop_after_idle": 0.0, "force": False, "drain_timeout": 2.0}
        raw = {k: self.declare_parameter(k, v, _DYN).value for k, v in defaults.items()}
        self.cfg = self._validate(raw)
        self.counts = {t: 0 for t in self.cfg["topics"]}
        self.subs = {}
        self.first_wall = None
        self.last_wall = None
        self.stop_requested = False
        self._closed = False
        self._open_writer()

    def _validate(self, raw):
        cfg = {}
        if not isinstance(raw["output"], str) or not raw["output"]:
            raise RecorderError("parameter output (the bag directory to write) is required")
        cfg["output"] = raw["output"]
        topics = as_str_list(raw["topics"], "topics")
        if not topics:
            raise RecorderError("parameter topics (the topics to record) is required")
        cfg["topics"] = ["/" + t.lstrip("/") for t in topics]
        choices = {"storage": ("mcap", "sqlite3"), "compression": ("zstd", "none"),
                   "log_time": ("receive", "header")}
        for key, allowed in choices.items():
            if raw[key] not in allowed:
                raise RecorderError(f"parameter {key} must be one of {', '.join(allowed)}, "
                                    f"got {raw[key]!r}")
            cfg[key] = raw[key]
        for key in ("qos_reliable", "force"):
            if not isinstance(raw[key], bool):
                raise RecorderError(f"parameter {key} must be true or false, got {raw[key]!r}")
            cfg[key] = raw[key]
        depth = raw["qos_depth"]
        if isinstance(depth, bool) or not isinstance(depth, int) or depth < 1:
            raise RecorderError(f"parameter qos_depth must be an integer >= 1, got {depth!r}")
        cfg["qos_depth"] = depth
        try:
            cfg["stop_after_idle"] = as_float(raw["stop_after_idle"], "stop_after_idle", 0.0)
            cfg["drain_timeout"] = as_float(raw["drain_timeout"], "drain_timeout", 0.0)
        except Exception as exc:
            raise RecorderError(str(exc)) from None
        return cfg

    # ------------------------------------------------------------------ the bag
    def _open_writer(self):
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
        out = Path(self.cfg["output"])
        if out.exists():
            if not self.cfg["force"]:
                raise RecorderError(f"output {out}: exists; refusing to overwrite "
                                    f"(set force:=true)")
            if not out.is_dir():
                raise RecorderError(f"output {out}: exists and is not a directory")
            others = [p.name for p in out.iterdir()
                      if p.name != "metadata.yaml" and not p.name.endswith(_BAG_SUFFIXES)]
            if others:
                raise RecorderError(f"output {out}: holds other files than a bag "
                                    f"({', '.join(sorted(others)[:3])}); not replacing it")
            for p in out.iterdir():
                p.unlink()
            out.rmdir()
        plugin = StoragePlugin.MCAP if self.cfg["storage"] == "mcap" else StoragePlugin.SQLITE3
        self.ts = typestore()
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            writer = Writer(out, version=9, storage_plugin=plugin)
            if self.cfg["storage"] == "mcap" and self.cfg["compression"] == "zstd":
                writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            writer.set_custom_data("ins_gnss_fusion.recorded_by", "ins_gnss_fusion bag_recorder")
            writer.set_custom_data("ins_gnss_fusion.log_time", self.cfg["log_time"])
            writer.open()
        except Exception as exc:
            raise RecorderError(f"output {out}: cannot create the bag: {exc}") from None
        self.writer = writer
        self.get_logger().info(f"recording {', '.join(self.cfg['topics'])} to {out}")

    def close(self):
        """Stop the subscriptions and close the bag (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for sub in self.subs.values():
            self.destroy_subscription(sub)
        self.subs.clear()
        self.writer.close()
        total = sum(self.counts.values())
        self.get_logger().info(f"closed {self.cfg['output']}: {total} messages "
                               + ", ".join(f"{t} {n}" for t, n in self.counts.items()))

    # ------------------------------------------------------------------ subscriptions
    def discover(self):
        """Subscribe to the wanted topics that have appeared; returns the missing ones."""
        missing = [t for t in self.cfg["topics"] if t not in self.subs]
        if not missing:
            return []
        types = dict(self.get_topic_names_and_types())
        for topic in missing:
            if topic in types and types[topic]:
                self._subscribe(topic, types[topic][0])
        return [t for t in self.cfg["topics"] if t not in self.subs]

    def _qos(self, topic):
        infos = self.get_publishers_info_by_topic(topic)
        durability = DurabilityPolicy.VOLATILE
        if infos and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                         for i in infos):
            durability = DurabilityPolicy.TRANSIENT_LOCAL
        if self.cfg["qos_reliable"]:
            if infos and all(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                             for i in infos):
                self.get_logger().warning(f"{topic}: publishers are best effort; subscribing "
                                          f"best effort (messages may be lost)")
                return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.cfg["qos_depth"],
                                  reliability=ReliabilityPolicy.BEST_EFFORT,
                                  durability=durability)
            return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=self.cfg["qos_depth"],
                              reliability=ReliabilityPolicy.RELIABLE, durability=durability)
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.cfg["qos_depth"],
                          reliability=ReliabilityPolicy.BEST_EFFORT, durability=durability)

    def _subscribe(self, topic, msgtype):
        cls = message_class(msgtype)
        _typestore_with(self.ts, msgtype)
        conn = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        use_header = self.cfg["log_time"] == "header" and _has_leading_header(cls)
        clock = self.get_clock()
        write = self.writer.write
        counts = self.counts

        def on_message(data, conn=conn, topic=topic):
            stamp = header_stamp_ns(data) if use_header else None
            if stamp is None:
                stamp = clock.now().nanoseconds
            write(conn, stamp, data)
            counts[topic] += 1
            self.last_wall = time.monotonic()
            if self.first_wall is None:
                self.first_wall = self.last_wall

        self.subs[topic] = self.create_subscription(cls, topic, on_message, self._qos(topic),
                                                    raw=True)
        self.get_logger().info(f"subscribed {topic} ({msgtype})")

    # ------------------------------------------------------------------ running
    def run(self, executor, should_stop=None):
        """Record until a stop request, ``should_stop()``, idle stop or shutdown; close."""
        idle = self.cfg["stop_after_idle"]
        next_poll = 0.0
        try:
            while rclpy.ok(context=self.context) and not self.stop_requested:
                if should_stop is not None and should_stop():
                    break
                now = time.monotonic()
                if now >= next_poll:
                    self.discover()
                    next_poll = now + 0.2
                executor.spin_once(timeout_sec=0.05)
                if idle > 0 and self.last_wall is not None \
                        and time.monotonic() - self.last_wall > idle:
                    self.get_logger().info(f"no message for {idle:g} s: stopping")
                    break
            self._drain(executor)
        finally:
            self.close()

    def _drain(self, executor):
        """Take what DDS has already delivered (after a stop request), briefly."""
        if not rclpy.ok(context=self.context):
            return
        deadline = time.monotonic() + self.cfg["drain_timeout"]
        quiet_since = time.monotonic()
        before = sum(self.counts.values())
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
            now_count = sum(self.counts.values())
            if now_count != before:
                before, quiet_since = now_count, time.monotonic()
            elif time.monotonic() - quiet_since > 0.1:
                break


def main(args=None):
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = None
    status = 0

    def request_stop(signum, frame):
        if node is not None:
            node.stop_requested = True
        else:
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    try:
        node = BagRecorder()
        executor = make_executor(node.context)
        executor.add_node(node)
        node.run(executor)
    except RecorderError as exc:
        if node is not None:
            node.get_logger().error(str(exc))
        else:
            print(f"bag_recorder: {exc}", file=sys.stderr)
        status = 1
    except KeyboardInterrupt:
        status = 0
    finally:
        if node is not None:
            node.close()
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
