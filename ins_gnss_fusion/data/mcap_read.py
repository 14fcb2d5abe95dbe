"""The raw messages of chosen topics of MCAP files, read from their records.

No rclpy, no rosbags. The MCAP layout (mcap.dev/spec): the magic ``\\x89MCAP0\\r\\n``, then
records of an opcode byte and a uint64 length; a Channel (0x04) names a topic for an id, a
Message (0x05) holds ``channel id u16, sequence u32, log time u64, publish time u64`` and
the serialized message; a Chunk (0x06) holds such records, compressed (zstd, lz4 or none);
the data section ends at Data End (0x0F). Read so, the records of one message cost a few
lines of Python instead of rosbags' reader objects: the Turin bag (768,000 messages) in
about a quarter of the time.

:func:`read_mcap` raises :class:`Unsupported` for anything it does not handle (another
magic, an unknown compression, a truncated record): the caller then reads the bag with
rosbags, whose errors say what is wrong with it.
"""
from __future__ import annotations

import mmap
import struct

__all__ = ["MAGIC", "Unsupported", "read_mcap"]

MAGIC = b"\x89MCAP0\r\n"
_CHANNEL, _MESSAGE, _CHUNK, _DATA_END = 0x04, 0x05, 0x06, 0x0F
_RECORD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQ")          # channel id, sequence, log time
_CHUNK_HEAD = struct.Struct("<QQQI")           # start, end, uncompressed size, crc
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


class Unsupported(Exception):
    """What this reader does not read (rosbags reads it, or says why it cannot)."""


def _decompress(name, data, size):
    if name == "":
        raw = bytes(data)
    elif name == "zstd":
        try:
            from compression import zstd             # Python 3.14
        except ImportError:
            from backports import zstd               # (rosbags' dependency before it)
        raw = zstd.decompress(data)
    elif name == "lz4":
        from lz4.frame import decompress
        raw = decompress(data)
    else:
        raise Unsupported(f"chunk compression {name!r}")
    if len(raw) != size:
        raise Unsupported("chunk size mismatch")
    return raw


def _string(buf, pos):
    """``(text, position after it)`` of an MCAP string (uint32 length, UTF-8 bytes)."""
    n, = _U32.unpack_from(buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]).decode("utf-8"), pos + 4 + n


class _Records:
    """The messages of the wanted topics, as they come: per topic, log times and bytes."""

    def __init__(self, wanted):
        self.wanted = set(wanted)
        self.ids = {}                  # channel id -> topic (wanted topics only)
        self.out = {}                  # topic -> ([log ns], [bytes])

    def scan(self, buf, pos, end, top):
        """The records of ``buf[pos:end]`` (the file's, ``top``, or a chunk's)."""
        ids = self.ids
        head = _MESSAGE_HEAD.unpack_from
        record = _RECORD.unpack_from
        while pos < end:
            if pos + 9 > end:
                raise Unsupported("truncated record")
            op, length = record(buf, pos)
            start = pos + 9
            pos = start + length
            if pos > end:
                raise Unsupported("truncated record")
            if op == _MESSAGE:
                cid, _, log_ns = head(buf, start)
                topic = ids.get(cid)
                if topic is not None:
                    entry = self.out[topic]
                    entry[0].append(log_ns)
                    entry[1].append(bytes(buf[start + 22:pos]))
            elif op == _CHUNK and top:
                self._chunk(buf, start, pos)
            elif op == _CHANNEL:
                cid, = _U16.unpack_from(buf, start)
                topic, _ = _string(buf, start + 4)        # (after the schema id)
                if topic in self.wanted:
                    ids[cid] = topic
                    self.out.setdefault(topic, ([], []))
            elif op == _DATA_END and top:
                return

    def _chunk(self, buf, start, end):
        _, _, size, _ = _CHUNK_HEAD.unpack_from(buf, start)
        compression, pos = _string(buf, start + 28)
        n, = _U64.unpack_from(buf, pos)
        if pos + 8 + n > end:
            raise Unsupported("truncated chunk")
        raw = _decompress(compression, buf[pos + 8:pos + 8 + n], size)
        self.scan(raw, 0, len(raw), top=False)


def read_mcap(paths, wanted):
    """``{topic: (log times ns, messages' bytes)}`` of ``wanted`` topics in ``paths``.

    In log-time order per topic (a stable sort where the files are not). A wanted topic
    without a channel in the files is left out.
    """
    records = _Records(wanted)
    for path in paths:
        with open(path, "rb") as f:
            try:
                buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
            except ValueError:                       # an empty file
                raise Unsupported("empty file") from None
            try:
                if buf[:8] != MAGIC:
                    raise Unsupported("not an MCAP file")
                records.scan(buf, 8, len(buf), top=True)
            except (struct.error, UnicodeDecodeError) as exc:
                raise Unsupported(str(exc)) from None
            finally:
                buf.close()
    out = {}
    for topic, (log, data) in records.out.items():
        if any(b < a for a, b in zip(log, log[1:])):
            order = sorted(range(len(log)), key=log.__getitem__)
            log, data = [log[k] for k in order], [data[k] for k in order]
        out[topic] = (log, data)
    return out
