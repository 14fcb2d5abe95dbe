"""Short bags cut from a longer one, for the tests that replay or batch a bag (test_batch,
test_replay_smooth): :func:`cut_bag`; a bag's copy with topics left out or renamed:
:func:`copy_bag`."""
from ins_gnss_fusion.data.bag_read import read_custom_data


def cut_bag(src, dst, t_from, t_to, custom=True):
    """The messages of ``src`` logged in [t_from, t_to) s after its start, as a new bag with
    the same connections and (with ``custom``) the same custom data; without it the bag is
    no longer one ``convert`` wrote (a user's bag to the replay)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
    with Reader(src) as reader:
        writer = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for key, value in (read_custom_data(src) if custom else {}).items():
            writer.set_custom_data(key, value)
        writer.open()
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data,
                                             rihs01=c.digest,
                                             serialization_format=c.ext.serialization_format,
                                             offered_qos_profiles=c.ext.offered_qos_profiles)
                 for c in reader.connections}
        t0 = reader.start_time
        for conn, log_ns, data in reader.messages(start=t0 + int(t_from * 1e9),
                                                  stop=t0 + int(t_to * 1e9)):
            writer.write(conns[conn.id], log_ns, data)
        writer.close()


def copy_bag(src, dst, keep=lambda topic: True, rename=None, empty=False, log_shift_ns=0,
             drop=None):
    """The connections of ``src`` whose topic ``keep`` accepts, each renamed by ``rename``
    (topic -> new name), with their messages (none with ``empty``), as a new bag.

    ``log_shift_ns`` is added to every log time (not to the messages' stamps); ``drop(topic,
    log_time_ns)`` true leaves that message out."""
    from rosbags.rosbag2 import Reader, Writer

    from ins_gnss_fusion.data.cdr import typestore
    store = typestore()
    with Reader(src) as r, Writer(dst, version=8) as w:
        conns = {c.id: w.add_connection((rename or {}).get(c.topic, c.topic), c.msgtype,
                                        typestore=store)
                 for c in r.connections if keep(c.topic)}
        if not empty:
            for c, t_ns, raw in r.messages():
                if c.id in conns and not (drop is not None and drop(c.topic, t_ns)):
                    w.write(conns[c.id], t_ns + log_shift_ns, raw)
