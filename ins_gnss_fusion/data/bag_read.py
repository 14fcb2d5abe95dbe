"""Reading rosbag2 files with rosbags: a converted bag back to the core's arrays.

No rclpy. :func:`read_bag_arrays` reads a bag of the contract
(:mod:`ins_gnss_fusion.data.bag_contract`) into arrays in the core's conventions (NED, FRD,
radians, seconds); :func:`read_custom_data` its ``metadata.yaml`` custom data;
:func:`iter_bag` the raw messages in log-time order; :func:`open_reader` and
:func:`read_topics` are the shared steps (also of :mod:`ins_gnss_fusion.data.bag_solution`).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Iterator

import numpy as np

from ..core import earth
from ..core.attitude import dcm_from_quat, euler_from_dcm
from ..frames import FLU_FRD, NED_ENU, cov_enu_ned, cov_flu_frd, quat_nb_from_enu_flu
from ..stamps import seconds_from_ns
from .bag_contract import (TOPIC_FIX, TOPIC_IMU, TOPIC_TRUTH_FIX, TOPIC_TRUTH_ODOM, TOPIC_VEL,
                           TOPIC_WHEEL, BagError)
from .cdr import RawTopic, TopicFields, typestore
from .mcap_read import Unsupported, read_mcap

__all__ = ["read_custom_data", "decode_custom_data", "open_reader", "read_topics", "iter_bag",
           "read_bag_arrays", "llh_from_fields", "rows_at_stamps", "static_mount",
           "missing_topic", "role_topics", "topic_roles"]


def read_custom_data(path) -> dict:
    """The ``custom_data`` of a bag's ``metadata.yaml`` (str -> str; {} when absent)."""
    import yaml
    meta = Path(path) / "metadata.yaml"
    if not meta.is_file():
        raise BagError(f"{path}: not a rosbag2 directory (no metadata.yaml)")
    with open(meta, encoding="utf-8") as fh:
        doc = yaml.safe_load(fh) or {}
    info = doc.get("rosbag2_bagfile_information", {}) or {}
    return dict(info.get("custom_data") or {})


def decode_custom_data(custom) -> dict:
    """Custom data with the JSON values (those starting with '[' or '{') decoded."""
    out = {}
    for key, value in custom.items():
        try:
            out[key] = json.loads(value) if value[:1] in "[{" else value
        except (ValueError, TypeError):
            out[key] = value
    return out


def open_reader(path):
    """An open rosbags ``Reader`` of the bag at ``path``.

    :class:`BagError` if it cannot be opened.
    """
    from rosbags.rosbag2 import Reader
    p = Path(path)
    if not p.exists():
        raise BagError(f"{path}: bag not found")
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:
        raise BagError(f"{path}: cannot open the bag: {exc}") from None
    return reader


def read_topics(path, wanted) -> dict[str, RawTopic]:
    """``{topic: RawTopic}`` for the topics of the bag among ``wanted``."""
    reader = open_reader(path)
    try:
        conns = [c for c in reader.connections if c.topic in wanted]
        out = {}
        for c in conns:
            out.setdefault(c.topic, RawTopic(c.msgtype))
        if not conns:       # (rosbags reads every connection when given none)
            return out
        fast = _read_mcap_fast(reader, set(out))
        if fast is not None:
            for topic, (log, data) in fast.items():
                out[topic].extend(log, data)
            return out
        try:
            for conn, log_ns, data in reader.messages(connections=conns):
                out[conn.topic].add(log_ns, data)
        except Exception as exc:        # a damaged file: rosbags' and mcap's own errors
            raise BagError(f"{path}: cannot read the bag (damaged or truncated?): "
                           f"{type(exc).__name__}: {exc}") from None
        return out
    finally:
        reader.close()


def _read_mcap_fast(reader, topics):
    """``read_mcap`` of the open bag's MCAP files, or None where rosbags must read it.

    None: another storage or compression, a file :mod:`.mcap_read` does not read, or a
    topic it did not find (rosbags then reads the bag, and says what is wrong with a damaged
    one).
    """
    if getattr(reader, "compression_mode", "") not in (None, "", "storage"):
        return None                    # (messages or the whole file compressed)
    storages = getattr(getattr(reader, "storage", None), "storages", None) or []
    paths = [getattr(st, "path", None) for st in storages]
    if not paths or any(type(st).__name__ != "McapReader" or path is None
                        for st, path in zip(storages, paths)):
        return None
    try:
        found = read_mcap(paths, topics)
    except Unsupported:
        return None
    return found if set(found) == set(topics) else None


#: the message types each role of a bag may carry
ROLE_TYPES = {"IMU": ("sensor_msgs/msg/Imu",), "fix": ("sensor_msgs/msg/NavSatFix",),
              "velocity": ("geometry_msgs/msg/TwistWithCovarianceStamped",
                           "geometry_msgs/msg/TwistStamped"),
              "truth odometry": ("nav_msgs/msg/Odometry",),
              "truth fix": ("sensor_msgs/msg/NavSatFix",),
              "wheel odometry": ("nav_msgs/msg/Odometry",)}


def role_topics(inventory, role, exclude=()):
    """The topics of a bag that carry a type the ``role`` can use, sorted.

    ``inventory`` is ``read_bag_arrays``' ``topics``; those in ``exclude`` are left out.
    """
    return sorted(t for t, (msgtype, _) in inventory.items()
                  if msgtype in ROLE_TYPES[role] and t not in exclude)


def missing_topic(path, inventory, role, topic, option, exclude=()):
    """'' when ``topic`` is in the bag, else the line that says so.

    ``inventory`` is ``read_bag_arrays``' ``topics``. The line names the bag's topics of the
    ``role``'s types (:func:`role_topics`); ``option`` is the command-line option that names
    the topic.
    """
    if topic in inventory:
        return ""
    others = role_topics(inventory, role, exclude)
    where = (f"its {role} topics: {', '.join(others)}" if others else
             f"it has no {role} topic; its topics: {', '.join(sorted(inventory)) or 'none'}")
    return f"{path}: no {role} topic {topic} ({option}); {where}"


def topic_roles(given, path=None):
    """``{topic: role}`` of ``(role, topic)`` pairs.

    A None topic: the role is not read. BagError when one topic is given two roles (``path``:
    the bag, for the message).
    """
    roles = {}
    for role, topic in given:
        if topic is None:
            continue
        if topic in roles:
            raise BagError(f"{path + ': ' if path else ''}{topic} is given as both the "
                           f"{roles[topic]} and the {role} topic")
        roles[topic] = role
    return roles


def check_role(path, role, topic, msgtype):
    """:class:`BagError` unless ``topic`` carries a type the ``role`` can use."""
    if msgtype not in ROLE_TYPES[role]:
        raise BagError(f"{path}: {topic} carries {msgtype}, not {'an' if role[0] in 'IAEOU' else 'a'} {role} message "
                       f"({' or '.join(ROLE_TYPES[role])})")


def iter_bag(path, topics=None) -> Iterator[tuple[str, str, int, bytes]]:
    """``(topic, msgtype, log time ns, raw CDR bytes)`` of a bag in log-time order."""
    reader = open_reader(path)
    try:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if not conns:       # (rosbags reads every connection when given none)
            return
        for conn, log_ns, data in reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, log_ns, bytes(data)
    finally:
        reader.close()


def llh_from_fields(fix: TopicFields):
    """(n, 3) latitude, longitude (rad), altitude (m) of NavSatFix fields."""
    return np.column_stack([np.radians(fix.get("latitude")[:, 0]),
                            np.radians(fix.get("longitude")[:, 0]), fix.get("altitude")[:, 0]])


def rows_at_stamps(keys, values, wanted, width):
    """The rows of ``values`` stamped (``keys``) at each of ``wanted``; NaN if none.

    Parameters
    ----------
    keys : array_like of int, shape (m,)
        Stamps (ns) of the rows of ``values``.
    values : array_like, shape (m, width)
    wanted : array_like of int, shape (n,)
    width : int

    Returns
    -------
    ndarray, shape (n, width)
    """
    keys = np.asarray(keys, dtype=np.int64)
    out = np.full((len(wanted), width), np.nan)
    if len(keys) == 0:
        return out
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    idx = np.minimum(np.searchsorted(sorted_keys, wanted), len(sorted_keys) - 1)
    hit = sorted_keys[idx] == wanted
    out[hit] = np.asarray(values)[order[idx[hit]]]
    return out


def _imu_arrays(imu: TopicFields):
    return {
        "t": seconds_from_ns(imu.stamp_ns()),
        "gyro": imu.get("angular_velocity") @ FLU_FRD,
        "accel": imu.get("linear_acceleration") @ FLU_FRD,
        "gyro_cov": cov_flu_frd(imu.get("angular_velocity_cov")),
        "accel_cov": cov_flu_frd(imu.get("linear_acceleration_cov")),
    }


def _fix_arrays(fix: TopicFields):
    cov = cov_enu_ned(fix.get("position_covariance"))
    return {"t": seconds_from_ns(fix.stamp_ns()), "llh": llh_from_fields(fix),
            "pos_cov_ned": cov, "std_pos_ned": np.sqrt(np.diagonal(cov, axis1=1, axis2=2)),
            "status": fix.get("status")[:, 0].astype(int)}


def _velocity_arrays(vel: TopicFields):
    cov = cov_enu_ned(vel.get("covariance").reshape(-1, 6, 6)[:, 0:3, 0:3])
    return {"vel_t": seconds_from_ns(vel.stamp_ns()), "vel_n": vel.get("linear") @ NED_ENU,
            "vel_cov_ned": cov, "std_vel_ned": np.sqrt(np.diagonal(cov, axis1=1, axis2=2))}


def _wheel_std(variance):
    """One-sigmas of twist variances where positive and finite, else NaN (configured)."""
    v = np.asarray(variance, dtype=float)
    ok = np.isfinite(v) & (v > 0.0)
    return np.where(ok, np.sqrt(np.where(ok, v, 1.0)), np.nan)


def _wheel_arrays(odom: TopicFields, raw):
    """A wheel odometry topic as the node's ``wheel/odometry`` input reads it.

    ``speed`` the twist's forward speed, ``yaw_rate`` about down (FRD), ``speed_std`` and
    ``yaw_rate_std`` the message's one-sigmas, NaN where the node takes the configured ones
    (a covariance of zeros, or a variance not positive), ``child_frame`` of its first message.
    """
    cov = odom.get("twist_covariance")
    given = np.any(cov != 0.0, axis=1)
    child = typestore().deserialize_cdr(raw.raw(0), raw.msgtype).child_frame_id
    return {"t": seconds_from_ns(odom.stamp_ns()), "speed": odom.get("linear")[:, 0],
            "yaw_rate": -odom.get("angular")[:, 2],
            "speed_std": np.where(given, _wheel_std(cov[:, 0]), np.nan),
            "yaw_rate_std": np.where(given, _wheel_std(cov[:, 35]), np.nan),
            "child_frame": child.lstrip("/")}


def _datum_of(custom):
    """The map datum (rad, rad, m) recorded in the custom data, or None."""
    d = custom.get("ins_gnss_fusion.datum")
    if not isinstance(d, dict):
        return None
    return np.array([math.radians(d["lat_deg"]), math.radians(d["lon_deg"]), d["h_m"]])


def _truth_arrays(odom: TopicFields, truth_fix: TopicFields | None, datum):
    stamp_ns = odom.stamp_ns()
    pos_enu = odom.get("position")
    if truth_fix is not None:
        llh = rows_at_stamps(truth_fix.stamp_ns(), llh_from_fields(truth_fix), stamp_ns, 3)
    elif datum is not None:
        llh = earth.enu_to_llh(pos_enu, datum)
    else:
        llh = np.full((odom.n, 3), np.nan)
    quat = quat_nb_from_enu_flu(odom.get("orientation"), llh, datum)
    mat_nb = dcm_from_quat(quat)
    vel_b = odom.get("linear") @ FLU_FRD
    return {"t": seconds_from_ns(stamp_ns), "llh": llh, "pos_enu": pos_enu,
            "vel_n": np.einsum("nji,nj->ni", mat_nb, vel_b), "quat": quat,
            "euler": euler_from_dcm(mat_nb), "rate_b": odom.get("angular") @ FLU_FRD,
            "datum": datum}


def read_bag_arrays(path, *, imu_topic=TOPIC_IMU, fix_topic=TOPIC_FIX, vel_topic=TOPIC_VEL,
                    truth_odom_topic=TOPIC_TRUTH_ODOM, truth_fix_topic=TOPIC_TRUTH_FIX,
                    wheel_topic=TOPIC_WHEEL) -> dict:
    """Read a converted bag back into arrays in the core's conventions.

    Returns
    -------
    dict
        ``imu``: ``t`` (n,) s, ``gyro``, ``accel`` (n, 3) FRD, ``gyro_cov``,
        ``accel_cov`` (n, 3, 3) FRD.
        ``gnss``: ``t`` (m,), ``llh`` (m, 3) rad/rad/m, ``pos_cov_ned`` (m, 3, 3),
        ``std_pos_ned`` (m, 3), ``status`` (m,), ``vel_t`` (k,), ``vel_n`` (k, 3) NED,
        ``vel_cov_ned`` (k, 3, 3), ``std_vel_ned`` (k, 3).
        ``truth``: ``t`` (p,), ``llh`` (p, 3) (from ``/ground_truth/fix``, exact),
        ``pos_enu`` (p, 3) map, ``vel_n`` (p, 3), ``quat`` (p, 4) C_n^b scalar last,
        ``euler`` (p, 3), ``rate_b`` (p, 3) FRD rate w.r.t. the map; ``datum`` (3,) or None.
        ``wheel``: ``t`` (k,), ``speed`` (k,) m/s, ``yaw_rate`` (k,) rad/s FRD, ``speed_std``,
        ``yaw_rate_std`` (k,) (NaN: the configured sigma), ``child_frame``
        (:func:`_wheel_arrays`).
        ``custom``: the custom data, JSON values decoded. ``topics``: ``{topic: (type,
        count)}`` of every topic in the bag.
        A section whose topics are missing from the bag is an empty dict.

    Messages of one layout (the same frame ids throughout, as the writer writes them) are
    parsed as arrays straight from the CDR bytes (checked against rosbags' deserializer on
    the first and last message); others are deserialized one by one.
    """
    given = (("IMU", imu_topic), ("fix", fix_topic), ("velocity", vel_topic),
             ("truth odometry", truth_odom_topic), ("truth fix", truth_fix_topic),
             ("wheel odometry", wheel_topic))
    roles = topic_roles(given, str(path))      # (None: not read, a calibration without GNSS)
    raw = read_topics(path, set(roles))
    for topic, data in raw.items():
        check_role(path, roles[topic], topic, data.msgtype)
    # a topic without messages is as good as missing (the callers say what is missing)
    fields = {topic: TopicFields(data) for topic, data in raw.items() if len(data)}
    custom = decode_custom_data(read_custom_data(path))
    reader = open_reader(path)
    try:
        inventory = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
    finally:
        reader.close()
    out = {"imu": {}, "gnss": {}, "truth": {}, "wheel": {}, "custom": custom,
           "topics": inventory}
    if imu_topic in fields:
        out["imu"] = _imu_arrays(fields[imu_topic])
    if fix_topic in fields:
        out["gnss"].update(_fix_arrays(fields[fix_topic]))
    if vel_topic in fields:
        out["gnss"].update(_velocity_arrays(fields[vel_topic]))
    if truth_odom_topic in fields:
        out["truth"] = _truth_arrays(fields[truth_odom_topic], fields.get(truth_fix_topic),
                                     _datum_of(custom))
    if wheel_topic in fields:
        out["wheel"] = _wheel_arrays(fields[wheel_topic], raw[wheel_topic])
    return out


def static_mount(path, imu_topic=TOPIC_IMU, base_frame="base_link"):
    """The IMU's mounting from the bag's ``/tf_static``.

    Returns ``(mount_rpy, parent, child)`` with ``mount_rpy`` (rad, REP-103, the
    ``imu.mount_rpy`` of the flu convention) of the transform
    ``base_frame -> <frame_id of the IMU messages>``; None when the bag has no such transform
    (or no IMU message, or the IMU's frame is ``base_frame`` itself).
    """
    from scipy.spatial.transform import Rotation
    from .cdr import typestore
    store = typestore()
    frame = None
    for _, msgtype, _, data in iter_bag(path, topics=[imu_topic]):
        frame = store.deserialize_cdr(data, msgtype).header.frame_id
        break
    if not frame or frame == base_frame:
        return None
    for _, msgtype, _, data in iter_bag(path, topics=["/tf_static"]):
        for tf in store.deserialize_cdr(data, msgtype).transforms:
            if tf.header.frame_id.lstrip("/") == base_frame and \
                    tf.child_frame_id.lstrip("/") == frame.lstrip("/"):
                q = tf.transform.rotation
                R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()   # v_base = R v_imu
                return euler_from_dcm(R.T), base_frame, frame
    return None
