"""The frame maths (``ins_gnss_fusion.frames``), pure numpy: vector and covariance flips,
the ROS orientation against scipy, one-point and n-point forms against each other, the
output covariances against finite differences of the exact maps; and the stamp rule
(``ins_gnss_fusion.stamps``). No rclpy."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ins_gnss_fusion import frames as fr
from ins_gnss_fusion import stamps
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.attitude import dcm_from_quat, quat_from_euler, quat_mult
from ins_gnss_fusion.core.state import ATT, BG_GM, BG_RW, POS, VEL

T = earth.NED_ENU
D = np.diag([1.0, -1.0, -1.0])
LLH = np.array([math.radians(45.06), math.radians(7.66), 250.0])
DATUM = np.array([math.radians(45.02), math.radians(7.60), 240.0])


def _random_spd(rng, n, scale=1.0):
    a = rng.standard_normal((n, n)) * scale
    return a @ a.T + n * scale * scale * np.eye(n) * 0.1


# ---------------------------------------------------------------------------------- vectors
def test_flu_frd_and_enu_ned_vectors_round_trip():
    v = (1.5, -2.25, 3.125)
    assert fr.flu_frd(v) == (1.5, 2.25, -3.125)
    assert fr.flu_frd(fr.flu_frd(v)) == v
    assert fr.enu_ned(v) == (-2.25, 1.5, -3.125)
    assert fr.enu_ned(fr.enu_ned(v)) == v
    # the same as the matrices
    assert np.array_equal(np.array(fr.enu_ned(v)), T @ np.array(v))
    assert np.array_equal(np.array(fr.flu_frd(v)), D @ np.array(v))


def test_covariance_enu_ned_round_trip():
    rng = np.random.default_rng(2)
    c = _random_spd(rng, 3)
    c_ned = fr.cov_enu_ned(c)
    assert np.array_equal(c_ned, T @ c @ T.T)
    # variances swap E<->N and keep U=D; the EU and NU covariances change sign
    assert c_ned[0, 0] == c[1, 1] and c_ned[1, 1] == c[0, 0] and c_ned[2, 2] == c[2, 2]
    assert c_ned[0, 2] == -c[1, 2] and c_ned[0, 1] == c[0, 1]
    assert np.array_equal(fr.cov_enu_ned(c_ned), c)
    assert np.array_equal(fr.cov_flu_frd(fr.cov_flu_frd(c)), c)


# ---------------------------------------------------------------------------------- orientation
def _random_euler(rng):
    return np.array([rng.uniform(-math.pi, math.pi), rng.uniform(-1.4, 1.4),
                     rng.uniform(-math.pi, math.pi)])


def test_shuster_quaternion_is_the_hamilton_quaternion_of_the_transpose():
    rng = np.random.default_rng(4)
    for _ in range(50):
        q = quat_from_euler(_random_euler(rng))
        # scipy: Hamilton, scalar last; as_matrix() is the rotation v' = R v
        assert np.allclose(Rotation.from_quat(q).as_matrix(), dcm_from_quat(q).T,
                           rtol=0, atol=1e-14)


def test_ned_to_ecef_quaternion_matches_mat_ne():
    rng = np.random.default_rng(5)
    for lat, lon in zip(rng.uniform(-1.5, 1.5, 20), rng.uniform(-3.1, 3.1, 20)):
        h = fr._h_ned_to_ecef(lat, lon)
        assert np.allclose(fr.hamilton_matrix(h), earth.mat_ne(lat, lon).T, rtol=0, atol=1e-15)


def test_map_orientation_against_scipy():
    rng = np.random.default_rng(6)
    for _ in range(50):
        q = quat_from_euler(_random_euler(rng))
        r_expected = T @ dcm_from_quat(q).T @ D       # R_enu_flu = T C_b^n D
        ros = np.array(fr.map_orientation(q))
        ref = Rotation.from_matrix(r_expected).as_quat()
        assert ros[3] >= 0.0
        assert np.allclose(ros, ref if ref[3] >= 0 else -ref, rtol=0, atol=1e-12)
        assert np.allclose(Rotation.from_quat(ros).as_matrix(), r_expected, rtol=0, atol=1e-12)


def test_map_orientation_on_the_datum_axes_against_scipy():
    rng = np.random.default_rng(7)
    n = earth.mat_ne(DATUM[0], DATUM[1]) @ earth.mat_ne(LLH[0], LLH[1]).T   # C_n^n0
    h_map, a = fr.map_rotation(LLH, DATUM)
    assert np.allclose(a, T @ n, rtol=0, atol=1e-15)
    # a few km from the datum: about 1e-3 rad between the local and the datum axes
    assert 5e-4 < np.arccos((np.trace(n) - 1) / 2) < 2e-3
    for _ in range(20):
        q = quat_from_euler(_random_euler(rng))
        r_expected = T @ n @ dcm_from_quat(q).T @ D
        ros = np.array(fr.map_orientation(q, h_map))
        assert np.allclose(Rotation.from_quat(ros).as_matrix(), r_expected, rtol=0, atol=1e-12)
        back = fr.quat_from_map_orientation(ros, h_map)
        qn = q if q[3] >= 0 else -q
        assert np.allclose(back, qn, rtol=0, atol=1e-13)


def test_orientation_examples():
    # level, heading north (yaw 0): base_link x (forward) points north = map +y
    ros = fr.map_orientation(quat_from_euler([0.0, 0.0, 0.0]))
    r = Rotation.from_quat(ros).as_matrix()
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    assert np.allclose(r @ [0, 1, 0], [-1, 0, 0], atol=1e-15)   # left = west
    assert np.allclose(r @ [0, 0, 1], [0, 0, 1], atol=1e-15)    # up = up
    # heading east (yaw 90 deg NED) is the REP-103 yaw 0
    ros = fr.map_orientation(quat_from_euler([0.0, 0.0, math.pi / 2]))
    assert np.allclose(ros, [0, 0, 0, 1], atol=1e-15)


# ---------------------------------------------------------------------------------- covariances
def _inject(quat, llh, vel, dx):
    """The filter's closed-loop correction (filter._inject) for an error-state vector."""
    dq = dx[ATT]
    q = quat_mult(np.array([dq[0], dq[1], dq[2], math.sqrt(1 - dq @ dq)]), quat)
    q = q / np.linalg.norm(q)
    m, n = earth.radii(llh[0])
    dr = dx[POS]
    llh1 = np.array([llh[0] + dr[0] / (m + llh[2]),
                     llh[1] + dr[1] / ((n + llh[2]) * math.cos(llh[0])), llh[2] - dr[2]])
    return q, llh1, vel + dx[VEL]


def _pose(quat, llh):
    h_map, _ = fr.map_rotation(llh, DATUM)
    pos = earth.llh_to_enu(llh, DATUM)
    rot = Rotation.from_quat(fr.map_orientation(quat, h_map))
    return pos, rot


def _moving_state(seed):
    """A turning, moving state and a random 21 x 21 covariance (for the Jacobian tests)."""
    quat = quat_from_euler([0.05, -0.03, 1.1])
    vel = np.array([8.0, -3.0, 0.2])
    return quat, vel, _random_spd(np.random.default_rng(seed), 21, 1e-2)


def test_pose_covariance_matches_finite_differences_of_the_exact_map():
    quat, vel, P = _moving_state(8)
    jfd = np.zeros((6, 6))
    for i in range(6):
        # rad/2 and m; ECEF coordinates round at 1e-9 m, hence the metre step
        eps = 1e-5 if i < 3 else 1.0
        dx = np.zeros(21)
        dx[i] = eps
        pos1, rot1 = _pose(*_inject(quat, LLH, vel, dx)[0:2])
        pos2, rot2 = _pose(*_inject(quat, LLH, vel, -dx)[0:2])
        jfd[0:3, i] = (pos1 - pos2) / (2 * eps)
        jfd[3:6, i] = (rot1 * rot2.inv()).as_rotvec() / (2 * eps)   # small rotation, map axes
    _, a = fr.map_rotation(LLH, DATUM)
    J = np.zeros((6, 6))
    J[0:3, 3:6] = a
    J[3:6, 0:3] = 2.0 * a @ dcm_from_quat(quat).T
    assert np.allclose(jfd[0:3], J[0:3], rtol=0, atol=1e-9)
    assert np.allclose(jfd[3:6, 0:3], J[3:6, 0:3], rtol=0, atol=1e-9)
    # the local level frame turns by 1/R per metre of position error: 1.6e-7 rad/m, left out
    assert np.allclose(jfd[3:6, 3:6], 0.0, rtol=0, atol=2e-7)
    got = fr.pose_covariance(P, quat, a)
    assert np.allclose(got, J @ P[0:6, 0:6] @ J.T, rtol=1e-12, atol=1e-18)
    assert np.array_equal(got, got.T)
    assert np.all(np.linalg.eigvalsh(got) > 0)


def test_twist_covariance_matches_finite_differences():
    quat, vel, P = _moving_state(9)
    jfd = np.zeros((6, 21))
    eps = 1e-6
    for i in list(range(0, 3)) + list(range(6, 9)) + list(range(9, 15)):
        dx = np.zeros(21)
        dx[i] = eps
        q1, _, v1 = _inject(quat, LLH, vel, dx)
        q2, _, v2 = _inject(quat, LLH, vel, -dx)
        jfd[0:3, i] = (D @ dcm_from_quat(q1) @ v1 - D @ dcm_from_quat(q2) @ v2) / (2 * eps)
        # rate error: true minus estimate = -(total gyro bias error), FLU
        db = dx[BG_RW] + dx[BG_GM]
        jfd[3:6, i] = D @ (-db) / eps
    arw = np.array([1.5e-4, 1.6e-4, 1.8e-4])
    period = 0.02
    expected = jfd @ P @ jfd.T
    expected[3:6, 3:6] += np.diag(arw ** 2 / period)
    v_b_frd = dcm_from_quat(quat) @ vel
    got = fr.twist_covariance(P, quat, v_b_frd, arw, period)
    assert np.allclose(got, expected, rtol=1e-7, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(got) > 0)


def test_navsat_covariance_is_enu_of_the_position_block():
    rng = np.random.default_rng(10)
    P = _random_spd(rng, 21)
    assert np.allclose(fr.navsat_covariance(P), T @ P[POS, POS] @ T.T, rtol=0, atol=1e-15)


def test_orientation_examples_and_round_trip():
    # level, heading north: base_link x (forward) points north = ENU +y, yaw +90 deg
    q = fr.enu_flu_quaternion(quat_from_euler(np.array([0.0, 0.0, 0.0])))
    np.testing.assert_allclose(q, [0, 0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-15)
    # heading east: forward = ENU +x, identity
    q = fr.enu_flu_quaternion(quat_from_euler(np.array([0.0, 0.0, math.pi / 2])))
    np.testing.assert_allclose(q, [0, 0, 0, 1], atol=1e-15)
    # positive pitch (nose up) while heading east: forward points east and up
    q = fr.enu_flu_quaternion(quat_from_euler(np.array([0.0, 0.3, math.pi / 2])))
    from scipy.spatial.transform import Rotation
    fwd = Rotation.from_quat(q).apply([1.0, 0.0, 0.0])
    assert fwd[2] == pytest.approx(math.sin(0.3)) and fwd[0] == pytest.approx(math.cos(0.3))
    rng = np.random.default_rng(3)
    eul = np.column_stack([rng.uniform(-1, 1, 50), rng.uniform(-1.2, 1.2, 50),
                           rng.uniform(-3, 3, 50)])
    quat = quat_from_euler(eul)
    llh = np.column_stack([0.786 + rng.normal(0, 1e-3, 50), 0.1336 + rng.normal(0, 1e-3, 50),
                           np.full(50, 300.0)])
    datum = np.array([0.7865, 0.1336, 290.0])
    back = fr.quat_nb_from_enu_flu(fr.enu_flu_quaternion(quat, llh, datum), llh, datum)
    np.testing.assert_allclose(np.abs(np.sum(back * quat, axis=1)), 1.0, atol=1e-14)


def test_truth_orientation_matches_the_fusion_node_conversion():
    """The ground truth and the node's odometry use the same map axes (the datum's)."""
    rng = np.random.default_rng(5)
    datum = np.array([0.7865, 0.1336, 290.0])
    for _ in range(20):
        quat = quat_from_euler(rng.uniform([-0.5, -0.5, -3], [0.5, 0.5, 3]))
        llh = datum + np.array([rng.normal(0, 3e-4), rng.normal(0, 3e-4), 5.0])
        h_map, _ = fr.map_rotation(llh, datum)
        expect = np.array(fr.map_orientation(quat, h_map))
        got = fr.enu_flu_quaternion(quat, llh, datum)
        np.testing.assert_allclose(got * np.sign(got @ expect), expect, rtol=0, atol=1e-14)


# ---------------------------------------------------------------------------------- stamps
def test_stamps_carry():
    sec, ns = stamps.stamps_from_seconds(np.array([138001.005, 1.9999999999, 2.0, 0.0]))
    assert sec.tolist() == [138001, 2, 2, 0]
    assert ns.tolist() == [5_000_000, 0, 0, 0]
    assert stamps.seconds_from_stamps(138001, 5_000_000) == pytest.approx(138001.005, abs=1e-9)


def test_scalar_and_array_stamps_agree():
    rng = np.random.default_rng(8)
    t = np.r_[rng.uniform(-1e5, 7e5, 2000), 41.9999999998, -1.25, 0.0, 2.0 - 1e-10]
    sec, ns = stamps.stamps_from_seconds(t)
    assert [stamps.sec_to_sec_nsec(x) for x in t] == list(zip(sec.tolist(), ns.tolist()))
    assert np.all((ns >= 0) & (ns < 10**9))
    np.testing.assert_array_equal(stamps.seconds_from_ns(sec * 10**9 + ns),
                                  stamps.seconds_from_stamps(sec, ns))
    with pytest.raises(ValueError):
        stamps.stamps_from_seconds([1.0, np.nan])


# ---------------------------------------------------------------------------------- n points
def test_covariance_flips_of_n_rows_equal_the_one_matrix_form():
    rng = np.random.default_rng(9)
    covs = np.array([_random_spd(rng, 3) for _ in range(7)])
    for flip in (fr.cov_enu_ned, fr.cov_flu_frd):
        rows = flip(covs)
        assert rows.shape == (7, 3, 3)
        for k in range(7):
            assert np.array_equal(rows[k], flip(covs[k]))
            assert np.array_equal(flip(covs[k].ravel()), rows[k])     # 9 row-major values
        assert np.array_equal(flip(covs.reshape(7, 9)), rows)
        assert np.array_equal(flip(rows), covs)                         # its own inverse


def test_map_rotation_matrices_equal_the_one_point_form():
    rng = np.random.default_rng(10)
    llh = DATUM + np.column_stack([rng.normal(0, 1e-3, 20), rng.normal(0, 1e-3, 20),
                                   rng.normal(0, 50, 20)])
    mats = fr.map_rotation_matrices(llh, DATUM)
    for k in range(20):
        np.testing.assert_allclose(mats[k], fr.map_rotation(llh[k], DATUM)[1], rtol=0,
                                   atol=2e-16 * 8)
    np.testing.assert_array_equal(fr.map_rotation_matrices(llh, None),
                                  np.broadcast_to(T, (20, 3, 3)))
    assert fr.enu_flu_quaternion(np.zeros((0, 4))).shape == (0, 4)
    assert fr.quat_nb_from_enu_flu(np.zeros((0, 4))).shape == (0, 4)


def test_rate_wrt_map_recovers_a_constant_rate():
    w_b = np.array([0.02, -0.05, 0.3])                  # rad/s, body FRD
    t = np.linspace(0.0, 2.0, 201)
    rot0 = Rotation.from_euler("xyz", [0.1, -0.2, 0.7])
    mat_bn = (rot0 * Rotation.from_rotvec(t[:, None] * w_b)).as_matrix()   # C_b^n(t)
    mat_map = np.broadcast_to(T, (len(t), 3, 3))
    rate = fr.rate_wrt_map(t, np.swapaxes(mat_bn, -1, -2), mat_map)
    np.testing.assert_allclose(rate, np.broadcast_to(w_b, rate.shape), rtol=0, atol=1e-12)
    assert fr.rate_wrt_map(t[:1], mat_bn[:1], mat_map[:1]).shape == (1, 3)


def test_euler_covariance_is_the_linearization_of_a_map_axes_rotation():
    """d(euler)/d(theta_map) by finite differences of a small rotation about the map axes."""
    from ins_gnss_fusion.core.attitude import dcm_from_euler, euler_from_dcm
    rng = np.random.default_rng(11)
    llh = LLH
    mat_map = fr.map_rotation_matrices(llh, DATUM)
    for _ in range(5):
        euler = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-3, 3)])
        mat_nb = dcm_from_euler(euler)
        jac = np.zeros((3, 3))
        h = 1e-6
        for i in range(3):
            d_theta = np.zeros(3)
            d_theta[i] = h
            # the body turned by d_theta about the map axes: C_b^map' = exp([d x]) C_b^map
            turn = Rotation.from_rotvec(d_theta).as_matrix()
            mat_bn1 = mat_map[0].T @ turn @ mat_map[0] @ mat_nb.T
            jac[:, i] = (euler_from_dcm(mat_bn1.T) - euler) / h
        cov_map = _random_spd(rng, 3, 0.01)
        got = fr.euler_covariance_from_map_rotation(cov_map[None], mat_nb[None], mat_map,
                                                    euler[None])[0]
        np.testing.assert_allclose(got, jac @ cov_map @ jac.T, rtol=1e-5, atol=1e-12)
