"""The rigid transforms of ``ins_gnss_fusion.transforms`` (pure numpy, no rclpy): closed-form
cases, the homogeneous matrices of scipy as an independent reference, REP-105's round trip
``map -> odom (x) odom -> base_link == map -> base_link`` over random poses, slerp
midpoints, and the stamped pose buffer of the map -> odom output."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from ins_gnss_fusion import transforms as tr


def _yaw(deg):
    return Rotation.from_euler("z", deg, degrees=True).as_quat()      # (x, y, z, w)


def _matrix(t):
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(t.quat).as_matrix()
    m[:3, 3] = t.pos
    return m


def _random_poses(rng, n, spread=1e4):
    return tr.Transform(rng.uniform(-spread, spread, (n, 3)),
                        Rotation.random(n, random_state=rng).as_quat())


# ---------------------------------------------------------------------------------- closed form
def test_compose_and_invert_closed_form():
    # base_link 1 m ahead of odom's origin, turned 90 deg left; a point 1 m ahead of base_link
    t_ab = tr.Transform(np.array([1.0, 0.0, 0.0]), _yaw(90.0))
    t_bc = tr.Transform(np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    t_ac = tr.compose(t_ab, t_bc)
    assert np.allclose(t_ac.pos, [1.0, 1.0, 0.0], rtol=0, atol=1e-15)
    assert tr.rotation_angle(t_ac.quat, _yaw(90.0)) < 1e-15
    # the inverse of (1, 2, 3) turned 90 deg: -R^T p = (-2, 1, -3), turned -90 deg
    inv = tr.invert(tr.Transform(np.array([1.0, 2.0, 3.0]), _yaw(90.0)))
    assert np.allclose(inv.pos, [-2.0, 1.0, -3.0], rtol=0, atol=1e-15)
    assert tr.rotation_angle(inv.quat, _yaw(-90.0)) < 1e-15
    # the order matters: T_bc (x) T_ab is another transform
    assert not np.allclose(tr.compose(t_bc, t_ab).pos, t_ac.pos)


def test_map_to_odom_of_a_pure_offset():
    # odom -> base_link at (2, 0), map -> base_link at (12, 5), both headed 30 deg: map ->
    # odom is p_map - R_map R_odom^T p_odom = (10, 5), with no rotation
    q = _yaw(30.0)
    m_o = tr.map_to_odom(tr.Transform(np.array([12.0, 5.0, 0.0]), q),
                         tr.Transform(np.array([2.0, 0.0, 0.0]), q))
    assert tr.rotation_angle(m_o.quat, [0.0, 0.0, 0.0, 1.0]) < 1e-12
    assert np.allclose(m_o.pos, [10.0, 5.0, 0.0], rtol=0, atol=1e-12)
    # odom turned 90 deg against map: a base_link at odom (1, 0) is at map (0, 1) + offset
    m_o = tr.map_to_odom(tr.Transform(np.array([3.0, 4.0, 0.0]), _yaw(90.0)),
                         tr.Transform(np.array([1.0, 0.0, 0.0]), _yaw(0.0)))
    assert tr.rotation_angle(m_o.quat, _yaw(90.0)) < 1e-12
    assert np.allclose(m_o.pos, [3.0, 3.0, 0.0], rtol=0, atol=1e-12)


def test_quaternion_product_and_rotation_against_scipy():
    rng = np.random.default_rng(1)
    a = Rotation.random(50, random_state=rng)
    b = Rotation.random(50, random_state=rng)
    v = rng.standard_normal((50, 3))
    prod = tr.quat_mult(a.as_quat(), b.as_quat())
    assert np.all(tr.rotation_angle(prod, (a * b).as_quat()) < 1e-12)
    assert np.allclose(tr.quat_rotate(a.as_quat(), v), a.apply(v), rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------- random
def test_compose_and_invert_equal_the_homogeneous_matrices():
    rng = np.random.default_rng(2)
    t_ab, t_bc = _random_poses(rng, 200), _random_poses(rng, 200)
    t_ac = tr.compose(t_ab, t_bc)
    inv = tr.invert(t_ab)
    for k in range(200):
        one = lambda t: tr.Transform(t.pos[k], t.quat[k])      # noqa: E731
        m = _matrix(one(t_ab)) @ _matrix(one(t_bc))
        assert np.allclose(_matrix(one(t_ac)), m, rtol=0, atol=1e-8)
        assert np.allclose(_matrix(one(inv)), np.linalg.inv(_matrix(one(t_ab))), rtol=0,
                           atol=1e-8)
    # one transform and n transforms give the same answer
    single = tr.compose(tr.Transform(t_ab.pos[7], t_ab.quat[7]),
                        tr.Transform(t_bc.pos[7], t_bc.quat[7]))
    assert single.pos.shape == (3,) and single.quat.shape == (4,)
    assert np.allclose(single.pos, t_ac.pos[7], rtol=0, atol=1e-9)


def test_map_to_odom_round_trip_to_1_mm_and_0_01_deg():
    """REP-105: map -> odom (x) odom -> base_link is the fused map -> base_link."""
    rng = np.random.default_rng(3)
    map_base, odom_base = _random_poses(rng, 1000), _random_poses(rng, 1000)
    map_odom = tr.map_to_odom(map_base, odom_base)
    back = tr.compose(map_odom, odom_base)
    err_m = np.linalg.norm(back.pos - map_base.pos, axis=-1).max()
    err_deg = math.degrees(tr.rotation_angle(back.quat, map_base.quat).max())
    print(f"\nround trip over 1000 random poses (10 km): {err_m * 1e3:.2e} mm, "
          f"{err_deg:.2e} deg")
    assert err_m < 1e-3 and err_deg < 0.01
    # far tighter than the target: rounding only
    assert err_m < 1e-8 and err_deg < 1e-9
    # and map -> odom is not map -> base_link itself (the odom pose is taken out)
    assert np.linalg.norm(map_odom.pos - map_base.pos, axis=-1).min() > 1.0


# ---------------------------------------------------------------------------------- interpolation
def test_interpolation_midpoints():
    t0 = tr.Transform(np.array([0.0, 0.0, 0.0]), _yaw(0.0))
    t1 = tr.Transform(np.array([2.0, -4.0, 1.0]), _yaw(90.0))
    mid = tr.interpolate(t0, t1, 0.5)
    assert np.allclose(mid.pos, [1.0, -2.0, 0.5], rtol=0, atol=1e-15)
    assert tr.rotation_angle(mid.quat, _yaw(45.0)) < 1e-12
    quarter = tr.interpolate(t0, t1, 0.25)
    assert tr.rotation_angle(quarter.quat, _yaw(22.5)) < 1e-12
    # the ends are the poses themselves
    assert tr.rotation_angle(tr.interpolate(t0, t1, 1.0).quat, t1.quat) < 1e-12
    # -q is the same rotation: slerp takes the short way (45 deg, not 45 + 180)
    flipped = tr.Transform(t1.pos, -t1.quat)
    assert tr.rotation_angle(tr.interpolate(t0, flipped, 0.5).quat, _yaw(45.0)) < 1e-12


def test_slerp_against_scipy_and_for_nearly_equal_rotations():
    rng = np.random.default_rng(4)
    q = Rotation.random(2, random_state=rng)
    s = np.linspace(0.0, 1.0, 11)
    ref = Slerp([0.0, 1.0], q)(s).as_quat()
    got = tr.slerp(np.broadcast_to(q[0].as_quat(), (11, 4)),
                   np.broadcast_to(q[1].as_quat(), (11, 4)), s)
    assert np.all(tr.rotation_angle(got, ref) < 1e-12)
    # 1e-9 rad apart: the linear branch, still a unit quaternion between the two
    q0 = _yaw(10.0)
    q1 = Rotation.from_euler("z", math.radians(10.0) + 1e-9).as_quat()
    mid = tr.slerp(q0, q1, 0.5)
    assert abs(np.linalg.norm(mid) - 1.0) < 1e-15
    assert abs(tr.rotation_angle(q0, mid) - 0.5e-9) < 1e-12


# ---------------------------------------------------------------------------------- buffer
def _pose_at(t):
    """A pose moving at 1 m/s along x while turning at 0.1 rad/s (exactly linear in t)."""
    return tr.Transform(np.array([t, 0.0, 0.0]),
                        Rotation.from_euler("z", 0.1 * t).as_quat())


def test_the_buffer_interpolates_holds_and_refuses():
    buf = tr.PoseBuffer(span=1.0)
    assert buf.at(0.0, 0.5) == (None, "no pose yet")
    for k in range(11):
        assert buf.push(0.1 * k, _pose_at(0.1 * k)) == ""
    pose, how = buf.at(0.55, 0.5)
    assert how == "interpolated"
    assert np.allclose(pose.pos, [0.55, 0.0, 0.0], rtol=0, atol=1e-12)
    assert tr.rotation_angle(pose.quat, _pose_at(0.55).quat) < 1e-12
    pose, how = buf.at(0.3, 0.5)                    # on a sample itself
    assert how == "interpolated" and np.allclose(pose.pos, [0.3, 0.0, 0.0])
    # after the newest: held (robot_localization takes the latest) up to max_hold
    pose, how = buf.at(1.2, 0.5)
    assert how == "held" and np.allclose(pose.pos, [1.0, 0.0, 0.0])
    pose, how = buf.at(1.7, 0.5)
    assert pose is None and "0.700 s older than the solution" in how
    # stamps going backwards or repeated: refused, the buffer unchanged
    assert buf.push(0.95, _pose_at(0.95)) == "stamp went backwards"
    assert buf.push(1.0, _pose_at(1.0)) == "duplicate stamp"
    assert buf.newest == 1.0
    assert buf.at(0.05, 0.5)[1] == "interpolated"
    # only the last span (1 s) is kept: after 1.1, the pose at 0.0 is gone
    assert buf.push(1.1, _pose_at(1.1)) == ""
    pose, how = buf.at(0.05, 0.5)
    assert pose is None and "older than the oldest pose kept" in how
    assert buf.at(0.25, 0.5)[1] == "interpolated"


def test_the_buffer_restarts_after_five_stamps_in_a_row_going_back():
    buf = tr.PoseBuffer(span=10.0, restart_after=5)
    for k in range(5):
        buf.push(100.0 + k, _pose_at(k))
    for k in range(4):                               # a source restarted at t = 0
        assert buf.push(float(k), _pose_at(k)) == "stamp went backwards"
    assert buf.restarts == 0 and buf.newest == 104.0
    assert buf.push(4.0, _pose_at(4.0)) == ""       # the fifth in a row: taken, afresh
    assert buf.restarts == 1 and buf.newest == 4.0 and len(buf) == 1


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_interpolation_of_non_finite_input_is_not_finite(bad):
    # the buffer's input is checked at the node's edge; the maths propagates, never hides
    t1 = tr.Transform(np.array([bad, 0.0, 0.0]), _yaw(10.0))
    assert not np.isfinite(tr.interpolate(_pose_at(0.0), t1, 0.5).pos).all()
