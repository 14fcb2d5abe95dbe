"""CDR bytes of many messages of one layout at once, from arrays (bag writing).

No rclpy, no rosbags. A message whose fields are fixed-size numbers, fixed-size arrays of
them and strings that are the same in every message (a frame id) has the same layout in
each: :class:`Layout` lays its fields out once, as little-endian CDR does (each primitive
aligned to its size from the end of the 4-byte encapsulation header; a string as a uint32
length counting its NUL, its bytes and the NUL), and fills an ``(n, length)`` byte array
column by column. Rows are padded with zeros to a multiple of 4, as the rmw hands messages
over (:func:`~ins_gnss_fusion.data.cdr.padded`).

The messages are laid out by :data:`.cdr.LAYOUTS`, the table the reader parses them with
(:func:`layout_rows`). Serializing 60,000 IMU messages this way takes milliseconds, where a
message object and a call of rosbags' ``serialize_cdr`` take about 26 us each.
:func:`checked_rows` compares the first row of each stream with rosbags' own bytes and
gives rosbags' messages should they ever differ (:mod:`.bag_write`); the tests compare
every row.
"""
from __future__ import annotations

import numpy as np

__all__ = ["Layout", "layout_rows", "checked_rows", "CHUNK"]

#: little endian, plain CDR; two option bytes
ENCAPSULATION = bytes((0, 1, 0, 0))


class Layout:
    """The fields of one message type in order: columns of ``n`` values or constants.

    ``n`` is the number of messages. Numbers are given as arrays of shape ``(n,)`` or
    ``(n, count)``, or a constant of shape ``()`` or ``(count,)`` for every message.
    """

    def __init__(self, n):
        self.n = int(n)
        self._fields = []          # (offset after the encapsulation header, uint8 (n, k) or bytes)
        self._pos = 0

    def _align(self, size):
        self._pos += -self._pos % size

    def numbers(self, dtype, values, count=1):
        """``count`` numbers of ``dtype`` (a little-endian numpy type: '<f8', '<i4', ...)."""
        dtype = np.dtype(dtype)
        self._align(dtype.itemsize)
        values = np.asarray(values)
        if values.shape in ((), (count,)):
            data = np.asarray(np.broadcast_to(values, (count,)), dtype=dtype).tobytes()
        else:
            column = np.ascontiguousarray(np.reshape(values, (self.n, count)), dtype=dtype)
            data = column.view(np.uint8).reshape(self.n, count * dtype.itemsize)
        self._fields.append((self._pos, data))
        self._pos += count * dtype.itemsize
        return self

    def floats(self, values, count=1):
        """``count`` float64 values (a ``float64[count]`` array, or consecutive fields)."""
        return self.numbers("<f8", values, count)

    def string(self, text):
        """A string, the same in every message."""
        raw = text.encode("utf-8") + b"\0"
        self._align(4)
        self._fields.append((self._pos, np.array([len(raw)], dtype="<u4").tobytes() + raw))
        self._pos += 4 + len(raw)
        return self

    def header(self, sec, nanosec, frame_id):
        """A ``std_msgs/Header``: stamps ``(n,)``, one frame id."""
        return self.numbers("<i4", sec).numbers("<u4", nanosec).string(frame_id)

    def rows(self):
        """The messages' bytes, ``(n, length)`` uint8, each row padded to a multiple of 4."""
        size = 4 + self._pos
        out = np.zeros((self.n, size + (-size % 4)), dtype=np.uint8)
        out[:, :4] = np.frombuffer(ENCAPSULATION, dtype=np.uint8)
        for pos, data in self._fields:
            start = 4 + pos
            if isinstance(data, bytes):
                out[:, start:start + len(data)] = np.frombuffer(data, dtype=np.uint8)
            else:
                out[:, start:start + data.shape[1]] = data
        return out


def layout_rows(spec, sec, nanosec, frame_id, values):
    """The rows of the messages that ``spec`` lays out (a ``cdr.LAYOUTS`` entry).

    ``spec``: ``('header',)`` (stamps ``sec``, ``nanosec`` (n,), one ``frame_id``),
    ``('str', name)`` (a string ``values[name]``) and ``(dtype, count, name)`` (numbers
    ``values[name]``), in order: the table the reader parses the same messages with.
    """
    layout = Layout(len(sec))
    for item in spec:
        if item[0] == "header":
            layout.header(sec, nanosec, frame_id)
        elif item[0] == "str":
            layout.string(values[item[1]])
        else:
            dtype, count, name = item
            layout.numbers("<" + dtype, values[name], count)
    return layout.rows()


#: rows serialized at a time by :func:`checked_rows`
CHUNK = 20000


def checked_rows(n, layout, messages):
    """The ``n`` messages as bytes, ``layout(lo, hi)`` rows checked against rosbags.

    ``messages`` yields rosbags' serialization of each message (the reference); its first
    is compared with the first row, and should they ever differ its messages are given.
    """
    first = next(messages, None)
    if first is None:
        return
    chunk = CHUNK
    rows = layout(0, min(n, chunk))
    if rows[0].tobytes() != first:
        yield first
        yield from messages
        return
    for lo in range(0, n, chunk):
        if lo:
            rows = layout(lo, min(n, lo + chunk))
        for row in rows:
            yield row.tobytes()
