"""CDR bytes (``ins_gnss_fusion.data.cdr``): the one header-stamp reader against rosbags'
deserializer on real messages of every stamped input type, both byte orders; the shared
typestore. No rclpy."""
import numpy as np
import pytest

from ins_gnss_fusion.data.cdr import RawTopic, TopicFields, header_stamp, padded, typestore

#: The stamped types the player, recorder, injector and replay read stamps of.
STAMPED_TYPES = ["sensor_msgs/msg/Imu", "sensor_msgs/msg/NavSatFix",
                 "geometry_msgs/msg/TwistWithCovarianceStamped",
                 "geometry_msgs/msg/TwistStamped", "nav_msgs/msg/Odometry",
                 "geometry_msgs/msg/Vector3Stamped"]


def _default_message(ts, msgtype, sec, nanosec, frame):
    """A message of ``msgtype`` with every field at its default and the given header."""
    header = ts.types["std_msgs/msg/Header"](
        stamp=ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame)
    cls = ts.types[msgtype]
    fields = {}
    for name, desc in ts.fielddefs[msgtype][1]:
        fields[name] = header if name == "header" else _default(ts, desc)
    return cls(**fields)


def _default(ts, desc):
    kind, value = desc
    if kind == 1:                                    # base type
        base = value[0]
        if base == "string":
            return "base_link"
        return 0.0 if base.startswith("float") else 0
    if kind == 2:                                    # a message
        return _default_message_plain(ts, value)
    if kind == 3:                                    # fixed array
        return np.zeros(value[1], dtype=np.float64)
    raise AssertionError(f"unexpected field kind {desc}")


def _default_message_plain(ts, msgtype):
    cls = ts.types[msgtype]
    return cls(**{name: _default(ts, desc) for name, desc in ts.fielddefs[msgtype][1]})


@pytest.mark.parametrize("msgtype", STAMPED_TYPES)
@pytest.mark.parametrize("little_endian", [True, False])
def test_header_stamp_equals_the_deserialized_stamp(msgtype, little_endian):
    ts = typestore()
    for sec, nanosec, frame in ((138001, 5_000_000, "gnss_link"), (-2, 750_000_000, ""),
                                (1_700_000_000, 999_999_999, "a" * 13), (0, 0, "map")):
        msg = _default_message(ts, msgtype, sec, nanosec, frame)
        data = bytes(ts.serialize_cdr(msg, msgtype, little_endian=little_endian))
        back = ts.deserialize_cdr(data, msgtype).header.stamp
        assert header_stamp(data) == (back.sec, back.nanosec) == (sec, nanosec)
        assert header_stamp(padded(data)) == (sec, nanosec)


def test_header_stamp_refuses_other_encapsulations_and_short_data():
    ts = typestore()
    msg = _default_message(ts, "sensor_msgs/msg/Imu", 5, 6, "base_link")
    data = bytearray(ts.serialize_cdr(msg, "sensor_msgs/msg/Imu"))
    assert header_stamp(bytes(data)) == (5, 6)
    assert header_stamp(bytes(data[:11])) is None
    for encapsulation in (b"\x00\x03", b"\x00\x07", b"\x01\x01"):   # PL_CDR, XCDR2, junk
        data[0:2] = encapsulation
        assert header_stamp(bytes(data)) is None


def test_padded_is_a_multiple_of_four_and_reads_back():
    ts = typestore()
    msg = _default_message(ts, "sensor_msgs/msg/NavSatFix", 1, 2, "gnss")
    data = bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/NavSatFix"))
    out = padded(data)
    assert len(out) % 4 == 0 and out[:len(data)] == data and set(out[len(data):]) <= {0}
    assert ts.deserialize_cdr(out, "sensor_msgs/msg/NavSatFix").header.stamp.nanosec == 2


def test_typestore_is_shared():
    assert typestore() is typestore()
    assert "sensor_msgs/msg/Imu" in typestore().types


def test_topic_fields_fast_path_equals_the_deserializer():
    """Same-layout messages take the fixed-layout path; mixed frame ids the slow one; both
    give the same arrays."""
    ts = typestore()
    rng = np.random.default_rng(0)
    for frames in (["gnss_link"] * 5, ["a", "bb", "ccc", "a", "bb"]):
        raw = RawTopic("sensor_msgs/msg/NavSatFix")
        expect = []
        for k, frame in enumerate(frames):
            msg = _default_message(ts, "sensor_msgs/msg/NavSatFix", 100 + k, 7 * k, frame)
            msg.latitude, msg.longitude, msg.altitude = rng.normal(size=3)
            msg.position_covariance = rng.normal(size=9)
            raw.add(k, padded(ts.serialize_cdr(msg, "sensor_msgs/msg/NavSatFix")))
            expect.append([msg.latitude, msg.longitude, msg.altitude])
        fields = TopicFields(raw)
        assert (fields.fast is not None) == (len(set(frames)) == 1)
        np.testing.assert_array_equal(fields.stamp_ns(),
                                      [(100 + k) * 10**9 + 7 * k for k in range(5)])
        got = np.column_stack([fields.get(n)[:, 0] for n in ("latitude", "longitude",
                                                             "altitude")])
        np.testing.assert_array_equal(got, expect)
