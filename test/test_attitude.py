"""Unit tests of ``ins_gnss_fusion.core.attitude``: algebra, closed forms and round trips.

The references written here are the package's stated convention (scalar-last quaternion of
C_n^b, ``A(q) = (q4^2 - |q|^2) I + 2 q q^T - 2 q4 [q x]``, ``A(p (x) q) = A(p) A(q)``, ZYX
Euler angles ``C_n^b = R1(roll) R2(pitch) R3(yaw)``) and scipy's ``Rotation``, whose active
matrix is the transpose of the attitude (passive) matrix used here.
"""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ins_gnss_fusion.core import attitude as att

RNG_SEED = 7
N = 500


def random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def random_euler(rng, n):
    return np.c_[rng.uniform(-np.pi, np.pi, n),
                 rng.uniform(-np.radians(85.0), np.radians(85.0), n),
                 rng.uniform(-np.pi, np.pi, n)]


def cross_matrix(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def attitude_matrix(q):
    """A(q) written out from the package docstring."""
    qv, q4 = q[:3], q[3]
    return (q4 * q4 - qv @ qv) * np.eye(3) + 2.0 * np.outer(qv, qv) - 2.0 * q4 * cross_matrix(qv)


def r1(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def r2(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def r3(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def assert_same_rotation(q, p, atol=1e-14):
    """q == +-p, row by row."""
    q = np.atleast_2d(q)
    p = np.atleast_2d(p)
    sign = np.where(np.sum(q * p, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    np.testing.assert_allclose(q, sign * p, atol=atol, rtol=0)


# --- skew and quaternion algebra ----------------------------------------------------------

def test_skew():
    rng = np.random.default_rng(RNG_SEED)
    a, b = rng.normal(size=(2, N, 3))
    s = att.skew(a)
    assert s.shape == (N, 3, 3)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", s, b), np.cross(a, b), atol=1e-14, rtol=0)
    np.testing.assert_array_equal(s, -np.swapaxes(s, 1, 2))
    np.testing.assert_array_equal(att.skew([1.0, 2.0, 3.0]), cross_matrix([1.0, 2.0, 3.0]))


def test_quat_mult_identity_and_inverse():
    rng = np.random.default_rng(RNG_SEED)
    q = random_quats(rng, N)
    one = np.array([0.0, 0.0, 0.0, 1.0])
    np.testing.assert_array_equal(att.quat_mult(one, q), q)
    np.testing.assert_array_equal(att.quat_mult(q, one), q)
    np.testing.assert_allclose(att.quat_mult(q, att.quat_conj(q)), np.tile(one, (N, 1)),
                               atol=1e-15, rtol=0)
    np.testing.assert_allclose(att.quat_mult(att.quat_conj(q), q), np.tile(one, (N, 1)),
                               atol=1e-15, rtol=0)


def test_quat_conj_does_not_modify_input():
    q = np.array([0.1, 0.2, 0.3, 0.9])
    c = att.quat_conj(q)
    np.testing.assert_array_equal(q, [0.1, 0.2, 0.3, 0.9])
    np.testing.assert_array_equal(c, [-0.1, -0.2, -0.3, 0.9])


def test_quat_mult_associative_and_norm_preserving():
    rng = np.random.default_rng(RNG_SEED)
    p, q, r = random_quats(rng, N), random_quats(rng, N), random_quats(rng, N)
    np.testing.assert_allclose(att.quat_mult(att.quat_mult(p, q), r),
                               att.quat_mult(p, att.quat_mult(q, r)), atol=1e-15, rtol=0)
    # not commutative in general (else the order test below would be empty)
    assert np.abs(att.quat_mult(p, q) - att.quat_mult(q, p)).max() > 0.1
    s = rng.normal(size=(N, 4)) * 3.0
    t = rng.normal(size=(N, 4)) * 0.5
    np.testing.assert_allclose(np.linalg.norm(att.quat_mult(s, t), axis=1),
                               np.linalg.norm(s, axis=1) * np.linalg.norm(t, axis=1), rtol=1e-14)


def test_quat_mult_composes_attitude_matrices():
    rng = np.random.default_rng(RNG_SEED)
    p, q = random_quats(rng, N), random_quats(rng, N)
    lhs = att.dcm_from_quat(att.quat_mult(p, q))
    rhs = att.dcm_from_quat(p) @ att.dcm_from_quat(q)
    np.testing.assert_allclose(lhs, rhs, atol=1e-14, rtol=0)


def test_quat_mult_broadcasts_one_against_many():
    rng = np.random.default_rng(RNG_SEED)
    p = random_quats(rng, 1)[0]
    q = random_quats(rng, 10)
    many = att.quat_mult(p, q)
    for k in range(10):
        np.testing.assert_allclose(many[k], att.quat_mult(p, q[k]), atol=1e-16, rtol=0)


# --- DCM <-> quaternion ---------------------------------------------------------------

def test_dcm_from_quat_formula_and_scipy():
    rng = np.random.default_rng(RNG_SEED)
    q = random_quats(rng, N)
    a = att.dcm_from_quat(q)
    for k in range(0, N, 25):
        np.testing.assert_allclose(a[k], attitude_matrix(q[k]), atol=1e-15, rtol=0)
    np.testing.assert_allclose(a, np.swapaxes(Rotation.from_quat(q).as_matrix(), 1, 2),
                               atol=1e-14, rtol=0)


def test_dcm_from_quat_orthonormal():
    rng = np.random.default_rng(RNG_SEED)
    a = att.dcm_from_quat(random_quats(rng, N))
    np.testing.assert_allclose(a @ np.swapaxes(a, 1, 2), np.broadcast_to(np.eye(3), a.shape),
                               atol=1e-14, rtol=0)
    np.testing.assert_allclose(np.linalg.det(a), 1.0, atol=1e-14, rtol=0)


def test_quat_from_dcm_round_trip_all_branches():
    rng = np.random.default_rng(RNG_SEED)
    q = random_quats(rng, N)
    # quaternions dominated by each component, and half turns (q4 = 0)
    special = np.array([
        [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0],
        [0.9, 0.1, -0.2, 0.05], [0.1, -0.9, 0.2, 0.05], [-0.1, 0.2, 0.9, -0.05],
        [0.1, 0.2, 0.3, -0.9], [0.6, 0.8, 0.0, 0.0], [0.0, 0.6, -0.8, 0.0],
    ])
    special /= np.linalg.norm(special, axis=1, keepdims=True)
    q = np.vstack([q, special])
    back = att.quat_from_dcm(att.dcm_from_quat(q))
    assert np.all(back[:, 3] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), 1.0, atol=1e-15, rtol=0)
    assert_same_rotation(back, q, atol=1e-14)


def test_quat_normalize():
    q = att.quat_normalize([0.0, 0.0, 0.6, -0.8] * np.array(5.0))
    np.testing.assert_allclose(q, [0.0, 0.0, -0.6, 0.8], atol=1e-16, rtol=0)


# --- Euler angles -------------------------------------------------------------------

def test_dcm_from_euler_is_r1_r2_r3():
    rng = np.random.default_rng(RNG_SEED)
    e = random_euler(rng, 50)
    a = att.dcm_from_euler(e)
    for k in range(e.shape[0]):
        roll, pitch, yaw = e[k]
        np.testing.assert_allclose(a[k], r1(roll) @ r2(pitch) @ r3(yaw), atol=1e-15, rtol=0)
    # scipy: body-from-NED is the transpose of the intrinsic ZYX rotation by yaw, pitch, roll
    ref = Rotation.from_euler("ZYX", e[:, ::-1]).as_matrix()
    np.testing.assert_allclose(a, np.swapaxes(ref, 1, 2), atol=1e-14, rtol=0)


def test_euler_dcm_quat_round_trips():
    rng = np.random.default_rng(RNG_SEED)
    e = random_euler(rng, N)
    np.testing.assert_allclose(att.euler_from_dcm(att.dcm_from_euler(e)), e, atol=1e-12, rtol=0)
    q = att.quat_from_euler(e)
    assert np.all(q[:, 3] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15, rtol=0)
    assert_same_rotation(q, att.quat_from_dcm(att.dcm_from_euler(e)), atol=1e-14)
    np.testing.assert_allclose(att.dcm_from_quat(q), att.dcm_from_euler(e), atol=1e-14, rtol=0)
    np.testing.assert_allclose(att.euler_from_quat(q), e, atol=1e-12, rtol=0)


def test_euler_named_angles():
    """Each angle alone is the elementary frame rotation about its axis."""
    a = 0.3
    np.testing.assert_allclose(att.dcm_from_euler([a, 0, 0]), r1(a), atol=1e-16, rtol=0)
    np.testing.assert_allclose(att.dcm_from_euler([0, a, 0]), r2(a), atol=1e-16, rtol=0)
    np.testing.assert_allclose(att.dcm_from_euler([0, 0, a]), r3(a), atol=1e-16, rtol=0)
    # nose up: the body x axis (forward) points up, i.e. has a negative NED down component
    c_bn = att.dcm_from_euler([0.0, 0.2, 0.0]).T
    assert c_bn[2, 0] == pytest.approx(-np.sin(0.2))
    # heading east: body x axis along NED east
    c_bn = att.dcm_from_euler([0.0, 0.0, np.pi / 2]).T
    np.testing.assert_allclose(c_bn[:, 0], [0.0, 1.0, 0.0], atol=1e-16, rtol=0)
    # right wing down: body y axis has a positive down component
    c_bn = att.dcm_from_euler([0.25, 0.0, 0.0]).T
    assert c_bn[2, 1] == pytest.approx(np.sin(0.25))


def test_yaw_wrap():
    for yaw_in, yaw_out in [(1.5 * np.pi, -0.5 * np.pi), (-1.5 * np.pi, 0.5 * np.pi),
                            (np.pi, np.pi), (3.0, 3.0), (-3.0, -3.0), (2 * np.pi + 0.1, 0.1)]:
        e = att.euler_from_dcm(att.dcm_from_euler([0.1, -0.2, yaw_in]))
        assert e[2] == pytest.approx(yaw_out, abs=1e-12)
        assert -np.pi < e[2] <= np.pi
        e = att.euler_from_quat(att.quat_from_euler([0.1, -0.2, yaw_in]))
        assert e[2] == pytest.approx(yaw_out, abs=1e-12)


def test_frame_rotation_about_z():
    for a in (0.0, 0.3, -1.2, 2.9):
        c, s = np.cos(a), np.sin(a)
        expected = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        q = att.quat_from_rotvec([0.0, 0.0, a])
        np.testing.assert_allclose(q, [0.0, 0.0, np.sin(a / 2), np.cos(a / 2)], atol=1e-15,
                                   rtol=0)
        np.testing.assert_allclose(att.dcm_from_quat(q), expected, atol=1e-15, rtol=0)
        np.testing.assert_allclose(att.dcm_from_euler([0.0, 0.0, a]), expected, atol=1e-15, rtol=0)
        assert_same_rotation(att.quat_from_euler([0.0, 0.0, a]), q, atol=1e-15)


# --- rotation vectors ---------------------------------------------------------------

def test_rotvec_round_trip_incl_tiny_and_near_pi():
    rng = np.random.default_rng(RNG_SEED)
    axes = rng.normal(size=(N, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0.0, np.pi, N - 12),
                             [0.0, 1e-14, 1e-10, 1e-9, 9.99e-9, 1.001e-8, 1e-7, 1e-4,
                              np.pi - 1e-4, np.pi - 1e-7, np.pi - 1e-9, np.pi - 1e-12]])
    rv = axes * angles[:, None]
    q = att.quat_from_rotvec(rv)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15, rtol=0)
    np.testing.assert_allclose(q[:, 3], np.cos(angles / 2), atol=1e-15, rtol=0)
    np.testing.assert_allclose(q[:, :3], axes * np.sin(angles / 2)[:, None], atol=1e-15, rtol=0)
    back = att.rotvec_from_quat(q)
    np.testing.assert_allclose(back, rv, rtol=1e-12, atol=1e-15)
    # relative accuracy on the tiny ones too
    tiny = angles < 1e-6
    np.testing.assert_allclose(back[tiny], rv[tiny], rtol=1e-12, atol=1e-300)


def test_rotvec_attitude_matrix_and_beyond_pi():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(20):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        a = rng.uniform(0.0, np.pi)
        expected = (np.eye(3) * np.cos(a) - np.sin(a) * cross_matrix(u)
                    + (1.0 - np.cos(a)) * np.outer(u, u))
        np.testing.assert_allclose(att.dcm_from_quat(att.quat_from_rotvec(a * u)), expected,
                                   atol=1e-15, rtol=0)
        # an angle beyond pi comes back as the equivalent one below pi
        b = 2.0 * np.pi - a
        back = att.rotvec_from_quat(att.quat_from_rotvec(b * u))
        np.testing.assert_allclose(back, -a * u, atol=1e-12, rtol=0)


def test_left_multiplication_is_body_rate():
    """q(t + dt) = quat(w dt) (x) q(t) gives dA/dt = -[w x] A: w is a body-frame rate."""
    rng = np.random.default_rng(RNG_SEED)
    q = random_quats(rng, 1)[0]
    w = np.array([0.3, -0.5, 0.8])
    dt = 1e-6
    a0 = att.dcm_from_quat(q)
    a1 = att.dcm_from_quat(att.quat_mult(att.quat_from_rotvec(w * dt), q))
    np.testing.assert_allclose((a1 - a0) / dt, -cross_matrix(w) @ a0, atol=1e-5, rtol=0)


# --- Omega and Gamma ----------------------------------------------------------------

def test_omega_gamma_are_left_and_right_products():
    rng = np.random.default_rng(RNG_SEED)
    w = rng.normal(size=(N, 3))
    v = rng.normal(size=(N, 3))
    q = random_quats(rng, N)
    w0 = np.c_[w, np.zeros(N)]
    om = att.omega_matrix(w)
    ga = att.gamma_matrix(w)
    assert om.shape == ga.shape == (N, 4, 4)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", om, q), att.quat_mult(w0, q),
                               atol=1e-14, rtol=0)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", ga, q), att.quat_mult(q, w0),
                               atol=1e-14, rtol=0)
    # the two commute, for the same and for different vectors
    np.testing.assert_allclose(om @ ga, ga @ om, atol=1e-14, rtol=0)
    gv = att.gamma_matrix(v)
    np.testing.assert_allclose(om @ gv, gv @ om, atol=1e-14, rtol=0)
    # the paper's block forms
    k = 3
    np.testing.assert_allclose(om[k, :3, :3], -cross_matrix(w[k]), atol=0, rtol=0)
    np.testing.assert_allclose(ga[k, :3, :3], cross_matrix(w[k]), atol=0, rtol=0)
    for m in (om[k], ga[k]):
        np.testing.assert_array_equal(m[:3, 3], w[k])
        np.testing.assert_array_equal(m[3, :3], -w[k])
        assert m[3, 3] == 0.0
    # skew-symmetric: they preserve the quaternion norm under d q / dt = 1/2 M q
    np.testing.assert_allclose(om, -np.swapaxes(om, 1, 2), atol=0, rtol=0)
    np.testing.assert_allclose(ga, -np.swapaxes(ga, 1, 2), atol=0, rtol=0)


# --- angle wrapping -----------------------------------------------------------------

def test_wrap_angle():
    rng = np.random.default_rng(RNG_SEED)
    a = rng.uniform(-50.0, 50.0, N)
    w = att.wrap_angle(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    k = (a - w) / (2.0 * np.pi)
    np.testing.assert_allclose(k, np.round(k), atol=1e-12, rtol=0)
    np.testing.assert_allclose(att.wrap_angle([np.pi, -np.pi, 0.0, 3 * np.pi, 0.5, -0.5]),
                               [np.pi, np.pi, 0.0, np.pi, 0.5, -0.5], atol=1e-15, rtol=0)
    assert float(att.wrap_angle(2 * np.pi + 0.1)) == pytest.approx(0.1, abs=1e-15)


# --- one and many -------------------------------------------------------------------

def test_one_and_many_agree():
    rng = np.random.default_rng(RNG_SEED)
    q = random_quats(rng, 8)
    e = random_euler(rng, 8)
    rv = rng.normal(size=(8, 3))
    funcs = {
        "dcm_from_quat": (att.dcm_from_quat, q),
        "quat_from_dcm": (att.quat_from_dcm, att.dcm_from_quat(q)),
        "dcm_from_euler": (att.dcm_from_euler, e),
        "euler_from_dcm": (att.euler_from_dcm, att.dcm_from_euler(e)),
        "quat_from_euler": (att.quat_from_euler, e),
        "euler_from_quat": (att.euler_from_quat, q),
        "quat_from_rotvec": (att.quat_from_rotvec, rv),
        "rotvec_from_quat": (att.rotvec_from_quat, q),
        "quat_normalize": (att.quat_normalize, q * 3.0),
        "quat_conj": (att.quat_conj, q),
        "skew": (att.skew, rv),
        "omega_matrix": (att.omega_matrix, rv),
        "gamma_matrix": (att.gamma_matrix, rv),
    }
    for name, (f, x) in funcs.items():
        many = f(x)
        assert many.shape[0] == 8, name
        for k in range(8):
            one = f(x[k])
            assert one.shape == many.shape[1:], name
            np.testing.assert_allclose(one, many[k], atol=1e-15, err_msg=name, rtol=0)


def test_one_value_takes_the_scalar_form_and_gets_the_array_forms_numbers_exactly():
    # one quaternion, vector, matrix or Euler triple is computed in Python floats (the
    # filter's per-step path); it must give the stack's numbers bit for bit, signs of
    # zeros included, and clip the sine of the pitch as the stack does
    rng = np.random.default_rng(RNG_SEED)
    q = random_quats(rng, N)
    e = random_euler(rng, N)
    v = rng.normal(size=(N, 3))
    v[0] = [0.0, -0.0, 2.0]
    mats = att.dcm_from_quat(q)
    mats[0, 0, 2], mats[1, 0, 2] = 1.0 + 2e-16, -1.0 - 2e-16
    funcs = {"dcm_from_quat": (att.dcm_from_quat, q), "skew": (att.skew, v),
             "euler_from_dcm": (att.euler_from_dcm, mats),
             "euler_from_quat": (att.euler_from_quat, q),
             "euler_rate_matrix": (att.euler_rate_matrix, e)}
    for name, (f, x) in funcs.items():
        many = f(x)
        np.testing.assert_array_equal(f(x.reshape((20, -1) + x.shape[1:])),
                                      many.reshape((20, -1) + many.shape[1:]), err_msg=name)
        for k in range(N):
            for one in (f(x[k]), f(x[k].tolist())):
                assert one.shape == many.shape[1:], name
                np.testing.assert_array_equal(one, many[k], err_msg=name)
                np.testing.assert_array_equal(np.signbit(one), np.signbit(many[k]), err_msg=name)
    assert att.euler_from_dcm(mats[0])[1] == -np.pi / 2
    assert np.isnan(att.euler_from_dcm(np.full((3, 3), np.nan))).all()


def test_one_quaternion_product_equals_the_batched_one():
    """quat_mult has a scalar form for one product (the filter's per-update path) beside the
    batched one: they agree, and with the DCM product A(p q) = A(p) A(q)."""
    from ins_gnss_fusion.core.attitude import dcm_from_quat, quat_mult
    rng = np.random.default_rng(11)
    p = rng.normal(size=(200, 4))
    q = rng.normal(size=(200, 4))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    batched = quat_mult(p, q)
    for k in range(200):
        one = quat_mult(p[k], q[k])
        np.testing.assert_allclose(one, batched[k], rtol=0.0, atol=1e-15)
        np.testing.assert_allclose(dcm_from_quat(one), dcm_from_quat(p[k]) @ dcm_from_quat(q[k]),
                                   rtol=0.0, atol=1e-12)
