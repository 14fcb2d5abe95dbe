"""Reading a bag's topics straight from its MCAP records (``data.mcap_read``) gives what
rosbags' reader gives, message for message: chunks compressed with zstd or not at all,
several topics interleaved, log times out of order in the file; and what it does not read
(messages compressed one by one, a truncated file) goes to rosbags, with rosbags' error."""
import numpy as np
import pytest

from ins_gnss_fusion.data import bag_read
from ins_gnss_fusion.data.bag_contract import BagError
from ins_gnss_fusion.data.bag_read import read_topics
from ins_gnss_fusion.data.cdr import typestore
from ins_gnss_fusion.data.mcap_read import Unsupported, read_mcap

TOPICS = {"/a": "sensor_msgs/msg/Imu", "/b": "sensor_msgs/msg/NavSatFix",
          "/c": "sensor_msgs/msg/Imu"}


def _write(path, mode, log_times, seed=0):
    """A bag of TOPICS with messages of random bytes and lengths at ``log_times``."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    rng = np.random.default_rng(seed)
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(getattr(CompressionMode, mode), CompressionFormat.ZSTD)
    writer.open()
    conns = [writer.add_connection(t, m, typestore=typestore()) for t, m in TOPICS.items()]
    for k, log_ns in enumerate(log_times):
        data = rng.integers(0, 256, int(rng.integers(8, 400)), dtype=np.uint8).tobytes()
        writer.write(conns[k % len(conns) if k % 7 else 0], int(log_ns), data)
    writer.close()
    return path


def _by_rosbags(monkeypatch, path, topics):
    with monkeypatch.context() as m:
        m.setattr(bag_read, "_read_mcap_fast", lambda reader, wanted: None)
        return read_topics(path, topics)


def _same(a, b):
    assert set(a) == set(b)
    for topic in a:
        assert a[topic].msgtype == b[topic].msgtype
        assert a[topic].log == b[topic].log, topic
        assert a[topic].lengths == b[topic].lengths and a[topic].buf == b[topic].buf, topic


@pytest.mark.parametrize("mode", ["STORAGE", "NONE"])
def test_the_records_read_are_rosbags_messages(tmp_path, monkeypatch, mode):
    # 30,000 messages: several chunks; one topic left out
    bag = _write(tmp_path / "bag", mode, np.arange(30000) * 1_000_000 + 5)
    calls = []
    real = bag_read.read_mcap
    monkeypatch.setattr(bag_read, "read_mcap", lambda *a: calls.append(a) or real(*a))
    fast = read_topics(bag, {"/a", "/b", "/nothing"})
    assert calls and sum(len(t) for t in fast.values()) > 20000
    _same(fast, _by_rosbags(monkeypatch, bag, {"/a", "/b", "/nothing"}))


def test_log_times_out_of_order_come_sorted_per_topic(tmp_path, monkeypatch):
    rng = np.random.default_rng(4)
    log = np.cumsum(rng.integers(1, 1000, 3000)) * 1000
    swap = rng.permutation(len(log))[:300]
    log[swap] = log[swap[::-1]]                 # some of them in the wrong order
    bag = _write(tmp_path / "bag", "STORAGE", log, seed=4)
    fast = read_topics(bag, set(TOPICS))
    for t in fast.values():
        assert all(b >= a for a, b in zip(t.log, t.log[1:]))
    _same(fast, _by_rosbags(monkeypatch, bag, set(TOPICS)))


def test_messages_compressed_one_by_one_are_read_by_rosbags(tmp_path, monkeypatch):
    bag = _write(tmp_path / "bag", "MESSAGE", np.arange(500) * 1_000_000)
    monkeypatch.setattr(bag_read, "read_mcap", lambda *a: pytest.fail("read_mcap called"))
    assert len(read_topics(bag, {"/a"})["/a"]) > 0


def test_a_truncated_file_is_not_read_and_rosbags_says_why(tmp_path):
    bag = _write(tmp_path / "bag", "STORAGE", np.arange(30000) * 1_000_000)
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    with pytest.raises(Unsupported):
        read_mcap([mcap], {"/a"})
    with pytest.raises(BagError, match="cannot (open|read) the bag"):
        read_topics(bag, {"/a"})
