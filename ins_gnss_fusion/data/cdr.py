"""Serialized ROS 2 messages (CDR): the bag typestore, header stamps, field arrays.

No rclpy: the ``rosbags`` typestore (``ROS2_JAZZY``) serializes and deserializes, and the
messages of the bag contract (:mod:`ins_gnss_fusion.data.bag_contract`) are read as arrays
straight from their bytes.

:func:`typestore`
    The one rosbags typestore of the package (cached; the recorder registers the types it
    finds in the ament index on it).
:func:`header_stamp`
    ``(sec, nanosec)`` of a message whose first field is a ``std_msgs/Header``, from its
    bytes (the player, the recorder, the outage injector and the replay read stamps so).
:class:`RawTopic`, :class:`TopicFields`
    The raw messages of one topic, and their fields as ``(n, count)`` arrays.

CDR as read here: a 4-byte encapsulation header (``00 01`` little endian, ``00 00`` big
endian plain CDR), then the fields, each aligned to its size counted from the end of that
header; a ``Header`` starts with ``int32 sec, uint32 nanosec``.
"""
from __future__ import annotations

import functools
import struct

import numpy as np

from .bag_contract import BagError

__all__ = ["typestore", "header_stamp", "imu_fields", "padded", "RawTopic", "TopicFields",
           "LAYOUTS"]

_HEADER_STAMP_LE = struct.Struct("<iI")
_HEADER_STAMP_BE = struct.Struct(">iI")
#: a sensor_msgs/Imu after its frame_id: orientation, angular velocity, linear acceleration,
#: each with its 9 covariances (37 doubles)
_IMU_DOUBLES = {1: struct.Struct("<37d"), 0: struct.Struct(">37d")}
_LENGTH = {1: struct.Struct("<I"), 0: struct.Struct(">I")}


@functools.lru_cache(maxsize=1)
def typestore():
    """The rosbags ``ROS2_JAZZY`` typestore shared by every bag user of the package."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def header_stamp(data) -> tuple[int, int] | None:
    """The header stamp of a serialized message whose first field is a std_msgs/Header.

    Parameters
    ----------
    data : bytes-like
        The CDR bytes, encapsulation header included.

    Returns
    -------
    (sec, nanosec) : tuple of int, or None
        None for another encapsulation than plain CDR (the caller then deserializes) or
        fewer than 12 bytes.
    """
    if len(data) < 12 or data[0] != 0 or data[1] not in (0, 1):
        return None
    layout = _HEADER_STAMP_LE if data[1] == 1 else _HEADER_STAMP_BE
    return layout.unpack_from(data, 4)


def imu_fields(data):
    """The fields of a serialized sensor_msgs/Imu that the fusion node reads.

    Parameters
    ----------
    data : bytes-like
        The CDR bytes, encapsulation header included (plain CDR, either byte order).

    Returns
    -------
    ``(sec, nanosec, frame_id, gyro, gyro_cov0, accel, accel_cov0)``: the header stamp and
    frame, the angular velocity and linear acceleration (3-tuples of floats) and element 0 of
    their covariances (-1 when not provided, REP-145). ValueError when ``data`` is not one.
    """
    stamp = header_stamp(data)
    if stamp is None or len(data) < 16:
        raise ValueError("not a plain CDR message")
    sec, nanosec = stamp
    order = data[1]
    (size,) = _LENGTH[order].unpack_from(data, 12)
    pos = _align(16 + size, 8)
    if size < 1 or len(data) < pos + _IMU_DOUBLES[order].size:
        raise ValueError("too short for a sensor_msgs/Imu")
    frame_id = bytes(data[16:16 + size - 1]).decode("utf-8", "replace")
    v = _IMU_DOUBLES[order].unpack_from(data, pos)
    return sec, nanosec, frame_id, v[13:16], v[16], v[25:28], v[28]


def padded(data) -> bytes:
    """CDR bytes padded with zeros to a multiple of 4, as the rmw hands them over.

    So a message played and recorded again is byte-identical; rosbags reads both forms.
    """
    data = bytes(data)
    return data + b"\0" * (-len(data) % 4)


class RawTopic:
    """The raw messages of one topic: log times, lengths and the bytes end to end."""

    def __init__(self, msgtype):
        self.msgtype = msgtype
        self.log = []
        self.lengths = []
        self.buf = bytearray()

    def add(self, log_ns, data):
        """Append one message received (logged) at ``log_ns``."""
        self.log.append(log_ns)
        self.lengths.append(len(data))
        self.buf += data

    def extend(self, log_ns, messages):
        """Append messages logged at ``log_ns`` (two lists, in order)."""
        self.log += log_ns
        self.lengths += [len(m) for m in messages]
        self.buf += b"".join(messages)

    def __len__(self):
        return len(self.log)

    def raw(self, k):
        """The bytes of message ``k``."""
        start = sum(self.lengths[:k])
        return bytes(self.buf[start:start + self.lengths[k]])

    def messages(self):
        """Every message deserialized (the slow, general path)."""
        deserialize = typestore().deserialize_cdr
        out, pos = [], 0
        view = memoryview(self.buf)
        for n in self.lengths:
            out.append(deserialize(view[pos:pos + n], self.msgtype))
            pos += n
        return out


# Fixed layouts of the message types read here, as CDR (XCDR1, little endian) sees them:
# ('header',) = builtin_interfaces/Time + frame_id string; ('str', name); (dtype, count, name).
LAYOUTS = {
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


def _same_length_rows(topic: RawTopic):
    """The messages as an (n, length) uint8 array, or None.

    The array is made when all are little-endian plain CDR of one length.
    """
    length = topic.lengths[0]
    if any(k != length for k in topic.lengths):
        return None
    rows = np.frombuffer(bytes(topic.buf), dtype=np.uint8).reshape(len(topic), length)
    if rows[0, 0] != 0 or rows[0, 1] != 1:
        return None
    return rows


def _fixed_layout_fields(topic: RawTopic):
    """A topic's fields as arrays ``{name: (n, count)}``, plus ``sec``, ``nanosec``.

    None when the messages do not share one layout (then deserialize them one by one).
    """
    layout = LAYOUTS.get(topic.msgtype)
    if layout is None or len(topic) == 0:
        return None
    rows = _same_length_rows(topic)
    if rows is None:
        return None
    first = bytes(rows[0])
    out, pos, string_sizes = {}, 4, []

    def skip_string(pos):
        pos = _align(pos, 4)
        size = int.from_bytes(first[pos:pos + 4], "little")
        string_sizes.append(pos)
        return pos + 4 + size

    for item in layout:
        if item[0] == "header":
            out["sec"] = rows[:, pos:pos + 4].copy().view("<i4")[:, 0].astype(np.int64)
            out["nanosec"] = rows[:, pos + 4:pos + 8].copy().view("<u4")[:, 0].astype(np.int64)
            pos = skip_string(pos + 8)
        elif item[0] == "str":
            pos = skip_string(pos)
        else:
            dtype, count, name = item
            size = np.dtype(dtype).itemsize
            pos = _align(pos, size)
            out[name] = rows[:, pos:pos + size * count].copy().view("<" + dtype
                                                                   if size > 1 else dtype)
            pos += size * count
    if pos > rows.shape[1]:
        return None
    for p in string_sizes:                           # same string lengths everywhere
        if np.any(rows[:, p:p + 4] != rows[0, p:p + 4]):
            return None
    return out


class TopicFields:
    """Field arrays of a topic: the fast fixed-layout path, else deserialized messages.

    The fast path is checked against rosbags' deserializer on the first and last message
    and dropped for the slow one if they disagree.
    """

    def __init__(self, topic: RawTopic):
        self.fast = _fixed_layout_fields(topic)
        self.log = np.asarray(topic.log, dtype=np.int64)
        self.n = len(topic)
        self.msgs = None if self.fast is not None else topic.messages()
        if self.fast is not None and not self._fast_agrees(topic):
            self.fast = None
            self.msgs = topic.messages()

    def _fast_agrees(self, topic):
        """The fast path agrees with rosbags' deserializer on the first and last message."""
        for k in {0, self.n - 1}:
            msg = typestore().deserialize_cdr(topic.raw(k), topic.msgtype)
            if (msg.header.stamp.sec != self.fast["sec"][k]
                    or msg.header.stamp.nanosec != self.fast["nanosec"][k]):
                return False
            for name, value in _message_fields(msg, topic.msgtype).items():
                if not np.array_equal(np.asarray(value, dtype=float).ravel(),
                                      self.fast[name][k].astype(float), equal_nan=True):
                    return False
        return True

    def stamp_ns(self):
        """(n,) int64 header stamps, ns."""
        if self.fast is not None:
            return self.fast["sec"] * 1_000_000_000 + self.fast["nanosec"]
        return np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                         for m in self.msgs], dtype=np.int64).reshape(-1)

    def get(self, name):
        """(n, count) float array of a field of :data:`LAYOUTS`."""
        if self.fast is not None:
            return self.fast[name].astype(float)
        rows = [np.asarray(_message_fields(m)[name], dtype=float).ravel() for m in self.msgs]
        return np.array(rows, dtype=float).reshape(self.n, -1)


def _xyz(v):
    return (v.x, v.y, v.z)


def _message_fields(msg, msgtype=None):
    """A deserialized message's fields under the names of :data:`LAYOUTS`."""
    kind = msgtype or msg.__msgtype__
    if kind == "sensor_msgs/msg/Imu":
        o = msg.orientation
        return {"orientation": (o.x, o.y, o.z, o.w),
                "orientation_cov": msg.orientation_covariance,
                "angular_velocity": _xyz(msg.angular_velocity),
                "angular_velocity_cov": msg.angular_velocity_covariance,
                "linear_acceleration": _xyz(msg.linear_acceleration),
                "linear_acceleration_cov": msg.linear_acceleration_covariance}
    if kind == "sensor_msgs/msg/NavSatFix":
        return {"status": (msg.status.status,), "service": (msg.status.service,),
                "latitude": (msg.latitude,), "longitude": (msg.longitude,),
                "altitude": (msg.altitude,), "position_covariance": msg.position_covariance,
                "position_covariance_type": (msg.position_covariance_type,)}
    if kind == "geometry_msgs/msg/TwistWithCovarianceStamped":
        return {"linear": _xyz(msg.twist.twist.linear),
                "angular": _xyz(msg.twist.twist.angular), "covariance": msg.twist.covariance}
    if kind == "nav_msgs/msg/Odometry":
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        return {"position": _xyz(p), "orientation": (o.x, o.y, o.z, o.w),
                "pose_covariance": msg.pose.covariance,
                "linear": _xyz(msg.twist.twist.linear),
                "angular": _xyz(msg.twist.twist.angular),
                "twist_covariance": msg.twist.covariance}
    if kind == "geometry_msgs/msg/Vector3Stamped":
        return {"vector": _xyz(msg.vector)}
    raise BagError(f"unexpected message type {kind}")
