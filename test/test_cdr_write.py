"""The bag writer's CDR rows from arrays (``data.cdr_write``, laid out by the table the
reader parses with, ``cdr.LAYOUTS``) are rosbags' bytes, message for message, for every
message type the writer serializes so, with frame ids of every length mod 8 (the alignment
after a string), negative zeros, NaN and infinities, a varying fix status and full
covariances; a layout that disagrees is not written."""
import math

import numpy as np
import pytest

from ins_gnss_fusion.data import bag_write, cdr_write
from ins_gnss_fusion.data.bag_write import _MessageBuilder
from ins_gnss_fusion.data.cdr_write import Layout, checked_rows

N = 57


def _values(rng, *shape):
    v = rng.normal(size=shape) * 10.0 ** rng.integers(-8, 8, size=shape)
    flat = v.reshape(-1)
    flat[:4] = (-0.0, math.nan, math.inf, -math.inf)
    return v


def _first_only(messages):
    """rosbags' first message; asked for more, the rows disagreed with it."""
    yield next(messages)
    raise AssertionError("the layout's rows differ from rosbags': fell back to its messages")


@pytest.fixture
def builder(monkeypatch):
    # rows of a few messages at a time: the chunks' seams are checked too
    monkeypatch.setattr(cdr_write, "CHUNK", 10)
    monkeypatch.setattr(bag_write, "checked_rows", lambda n, layout, messages: checked_rows(
        n, layout, _first_only(messages)))
    return _MessageBuilder()


def _stamps(rng):
    sec = np.sort(rng.integers(0, 2 ** 31 - 1, N))
    return sec, rng.integers(0, 10 ** 9, N)


def _unlike_rosbags(fast_generator, slow_generator):
    """The indices of the rows that are not rosbags' bytes (padded to 4), or a missing one."""
    fast, slow = list(fast_generator), list(slow_generator)
    bad = [k for k, (a, b) in enumerate(zip(fast, slow)) if a != b or len(a) % 4]
    return bad if len(fast) == len(slow) == N else bad + ["count"]


@pytest.mark.parametrize("frame", ["", "a", "ab", "imu", "imu_", "imu_l", "imu_li", "imu_lin",
                                   "imu_link"])
def test_imu_rows_are_rosbags_bytes(builder, frame):
    rng = np.random.default_rng(len(frame))
    sec, ns = _stamps(rng)
    gyro, accel = _values(rng, N, 3), _values(rng, N, 3)
    g_cov, a_cov = _values(rng, 9), _values(rng, 9)
    o_cov = np.zeros(9)
    o_cov[0] = -1.0
    assert _unlike_rosbags(
        builder.imu(sec, ns, gyro, accel, g_cov, a_cov, frame),
        builder._imu_messages(sec, ns, gyro, accel, g_cov, a_cov, o_cov, frame)) == []


@pytest.mark.parametrize("frame", ["gnss", "gnss_link", "x"])
def test_fix_twist_and_odometry_rows_are_rosbags_bytes(builder, frame):
    rng = np.random.default_rng(7)
    sec, ns = _stamps(rng)
    llh = np.column_stack([rng.uniform(-1.5, 1.5, N), rng.uniform(-3, 3, N),
                           _values(rng, N)])
    cov, status = _values(rng, N, 9), rng.integers(-1, 3, N)
    cov_type = rng.integers(0, 4, N)
    assert _unlike_rosbags(
        builder.navsatfix(sec, ns, frame, llh, cov, cov_type, status),
        builder._navsatfix_messages(sec, ns, frame, np.degrees(llh[:, 0]),
                                    np.degrees(llh[:, 1]), llh[:, 2], cov, cov_type,
                                    status)) == []
    vel, cov6 = _values(rng, N, 3), _values(rng, N, 36)
    assert _unlike_rosbags(builder.twist_enu(sec, ns, vel, cov6),
                           builder._twist_messages(sec, ns, vel, cov6)) == []
    args = (_values(rng, N, 3), _values(rng, N, 4), _values(rng, N, 3), _values(rng, N, 3))
    assert _unlike_rosbags(builder.odometry(sec, ns, *args),
                           builder._odometry_messages(sec, ns, *args)) == []


def test_a_layout_that_disagrees_with_rosbags_is_not_written(builder):
    rng = np.random.default_rng(3)
    sec, ns = _stamps(rng)
    vel, cov6 = _values(rng, N, 3), _values(rng, N, 36)

    def wrong(lo, hi):           # the angular block left out
        return (Layout(hi - lo).header(sec[lo:hi], ns[lo:hi], "gnss")
                .floats(vel[lo:hi], 3).floats(cov6[lo:hi], 36).rows())
    rows = wrong(0, N)
    assert rows[0].tobytes() != next(builder._twist_messages(sec, ns, vel, cov6))
    assert _unlike_rosbags(checked_rows(N, wrong, builder._twist_messages(sec, ns, vel, cov6)),
                           builder._twist_messages(sec, ns, vel, cov6)) == []


def test_the_layout_aligns_each_number_to_its_size():
    rows = (Layout(2).numbers("<i1", [1, 2]).numbers("<u2", 7).string("ab")
            .floats([0.5, -0.0]).numbers("<u1", 9).rows())
    # encapsulation 00 01 00 00, i1 at 0, u2 at 2, string length at 4, 'ab\0' at 8,
    # float64 at 16 (11 aligned to 8), u1 at 24; 25 + 4 bytes padded to 32
    assert rows.shape == (2, 32)
    assert rows[1, :4].tolist() == [0, 1, 0, 0]
    assert rows[1, 4] == 2 and rows[1, 6:8].tolist() == [7, 0]
    assert rows[1, 8:15].tobytes() == b"\x03\0\0\0ab\0"
    assert rows[1, 20:28].tobytes() == np.array([-0.0]).tobytes()
    assert rows[0, 20:28].tobytes() == np.array([0.5]).tobytes()
    assert rows[1, 28] == 9 and rows[1, 29:].tolist() == [0, 0, 0]
