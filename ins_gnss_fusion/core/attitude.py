"""Quaternions, direction cosine matrices and ZYX Euler angles.

Quaternion convention (the paper's, after Crassidis and Junkins, stated in the package
docstring): ``q = [q1, q2, q3, q4]`` with the scalar last, representing C_n^b, and
``A(quat_mult(p, q)) = A(p) A(q)``. A rotation by angle ``a`` about unit axis ``u`` of the
*frame* is ``[u sin(a/2), cos(a/2)]`` and has ``A = I cos a - sin a [u x] + (1 - cos a) u u^T``.

All functions take one ``(4,)``/``(3,)``/``(3, 3)`` value or stacks ``(n, 4)``/``(n, 3)``/
``(n, 3, 3)`` alike. The matrices are written once, as nested row tuples of their entries
(``_*_entries``, for floats and arrays alike); one value takes them in Python floats and
makes one array: the filter works on one state at a time, where numpy's per-call cost
outweighs the arithmetic (see docs/notes/core.md, "One value in Python floats").
"""
import numpy as np


def _stack_rows(rows, shape):
    """The ``shape + (3, 3)`` array of nested row tuples of (broadcast) entries."""
    out = np.empty(shape + (3, 3))
    for i, row in enumerate(rows):
        for j, entry in enumerate(row):
            out[..., i, j] = entry
    return out


def _skew_entries(x, y, z):
    return (0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0)


def skew(v):
    """Cross-product matrix ``[v x]`` with ``skew(a) @ b == cross(a, b)``."""
    v = np.asarray(v, dtype=float)
    if v.ndim == 1:
        return np.array(_skew_entries(*v.tolist()))
    return _stack_rows(_skew_entries(v[..., 0], v[..., 1], v[..., 2]), v.shape[:-1])


def cross3(a, b):
    """Cross product of two 3-vectors (the cheap form for single vectors)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def quat_mult(p, q):
    """Quaternion product ``p (x) q`` such that ``A(p (x) q) = A(p) A(q)``."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    if p.ndim == 1 and q.ndim == 1:           # one product: the cheap scalar form
        p0, p1, p2, p3 = p.tolist()
        q0, q1, q2, q3 = q.tolist()
        return np.array([p3 * q0 + q3 * p0 - (p1 * q2 - p2 * q1),
                         p3 * q1 + q3 * p1 - (p2 * q0 - p0 * q2),
                         p3 * q2 + q3 * p2 - (p0 * q1 - p1 * q0),
                         p3 * q3 - (p0 * q0 + p1 * q1 + p2 * q2)])
    pv, p4 = p[..., :3], p[..., 3:4]
    qv, q4 = q[..., :3], q[..., 3:4]
    vec = p4 * qv + q4 * pv - np.cross(pv, qv)
    sca = p4 * q4 - np.sum(pv * qv, axis=-1, keepdims=True)
    return np.concatenate([vec, sca], axis=-1)


def quat_conj(q):
    """Conjugate (the inverse of a unit quaternion)."""
    q = np.array(q, dtype=float)
    q[..., :3] *= -1.0
    return q


def quat_normalize(q):
    """Unit quaternion with a non-negative scalar part.

    The sign is the double-cover choice.
    """
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def _dcm_entries(x, y, z, w):
    """The nine entries of ``A(q)``, row by row, from the components of ``q``.

    The components may be floats or arrays alike.
    """
    return ((w * w + x * x - y * y - z * z, 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
            (2.0 * (x * y - w * z), w * w - x * x + y * y - z * z, 2.0 * (y * z + w * x)),
            (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z))


def dcm_from_quat(q):
    """Attitude matrix ``A(q)`` (C_n^b for the navigation attitude)."""
    q = np.asarray(q, dtype=float)
    if q.ndim == 1:
        return np.array(_dcm_entries(*q.tolist()))
    return _stack_rows(_dcm_entries(q[..., 0], q[..., 1], q[..., 2], q[..., 3]), q.shape[:-1])


def quat_from_dcm(mat):
    """Unit quaternion (scalar part >= 0) whose attitude matrix is ``mat``.

    By Shepperd's method.
    """
    mat = np.asarray(mat, dtype=float)
    tr = np.trace(mat, axis1=-2, axis2=-1)
    d = np.stack([mat[..., 0, 0], mat[..., 1, 1], mat[..., 2, 2], tr], axis=-1)
    k = np.argmax(d, axis=-1)
    q = np.empty(mat.shape[:-2] + (4,))
    m = mat
    # candidate quaternions (unnormalized) for each choice of the largest component
    c0 = np.stack([1 + 2 * m[..., 0, 0] - tr, m[..., 0, 1] + m[..., 1, 0],
                   m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] - m[..., 2, 1]], axis=-1)
    c1 = np.stack([m[..., 1, 0] + m[..., 0, 1], 1 + 2 * m[..., 1, 1] - tr,
                   m[..., 1, 2] + m[..., 2, 1], m[..., 2, 0] - m[..., 0, 2]], axis=-1)
    c2 = np.stack([m[..., 2, 0] + m[..., 0, 2], m[..., 2, 1] + m[..., 1, 2],
                   1 + 2 * m[..., 2, 2] - tr, m[..., 0, 1] - m[..., 1, 0]], axis=-1)
    c3 = np.stack([m[..., 1, 2] - m[..., 2, 1], m[..., 2, 0] - m[..., 0, 2],
                   m[..., 0, 1] - m[..., 1, 0], 1 + tr], axis=-1)
    cands = np.stack([c0, c1, c2, c3], axis=-2)
    q = np.take_along_axis(cands, k[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize(q)


def dcm_from_euler(euler):
    """C_n^b from ``[roll, pitch, yaw]`` (rad, ZYX order)."""
    euler = np.asarray(euler, dtype=float)
    r, p, y = euler[..., 0], euler[..., 1], euler[..., 2]
    cr, sr = np.cos(r), np.sin(r)
    cp, sp = np.cos(p), np.sin(p)
    cy, sy = np.cos(y), np.sin(y)
    out = np.empty(euler.shape[:-1] + (3, 3))
    out[..., 0, 0] = cp * cy
    out[..., 0, 1] = cp * sy
    out[..., 0, 2] = -sp
    out[..., 1, 0] = sr * sp * cy - cr * sy
    out[..., 1, 1] = sr * sp * sy + cr * cy
    out[..., 1, 2] = sr * cp
    out[..., 2, 0] = cr * sp * cy + sr * sy
    out[..., 2, 1] = cr * sp * sy - sr * cy
    out[..., 2, 2] = cr * cp
    return out


def _euler_entries(m00, m01, m02, m12, m22):
    """Roll, pitch, yaw from five entries of C_n^b (floats or arrays alike)."""
    return (np.arctan2(m12, m22), -np.arcsin(np.minimum(np.maximum(m02, -1.0), 1.0)),
            np.arctan2(m01, m00))


def euler_from_dcm(mat):
    """``[roll, pitch, yaw]`` (rad, ZYX) of C_n^b; yaw in (-pi, pi]."""
    mat = np.asarray(mat, dtype=float)
    if mat.ndim == 2:
        # (numpy's arctan2 and arcsin on floats: the same values as on arrays)
        (m00, m01, m02), (_, _, m12), (_, _, m22) = mat.tolist()
        return np.array(_euler_entries(m00, m01, m02, m12, m22))
    return np.stack(_euler_entries(mat[..., 0, 0], mat[..., 0, 1], mat[..., 0, 2],
                                   mat[..., 1, 2], mat[..., 2, 2]), axis=-1)


def quat_from_euler(euler):
    """Quaternion (C_n^b) from ``[roll, pitch, yaw]`` (rad, ZYX)."""
    euler = np.asarray(euler, dtype=float)
    hr, hp, hy = euler[..., 0] / 2, euler[..., 1] / 2, euler[..., 2] / 2
    cr, sr = np.cos(hr), np.sin(hr)
    cp, sp = np.cos(hp), np.sin(hp)
    cy, sy = np.cos(hy), np.sin(hy)
    q = np.stack([sr * cp * cy - cr * sp * sy,
                  cr * sp * cy + sr * cp * sy,
                  cr * cp * sy - sr * sp * cy,
                  cr * cp * cy + sr * sp * sy], axis=-1)
    return quat_normalize(q)


def euler_from_quat(q):
    """``[roll, pitch, yaw]`` (rad, ZYX) of the quaternion ``q`` (C_n^b)."""
    return euler_from_dcm(dcm_from_quat(q))


def quat_from_rotvec(rv):
    """Quaternion ``[u sin(a/2), cos(a/2)]`` of the rotation vector ``rv = a u`` (rad)."""
    rv = np.asarray(rv, dtype=float)
    a = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * a
    # sin(a/2)/a, with its series near zero
    k = np.where(a > 1e-8, np.sin(half) / np.where(a > 1e-8, a, 1.0), 0.5 - a * a / 48.0)
    return np.concatenate([rv * k, np.cos(half)], axis=-1)


def rotvec_from_quat(q):
    """Rotation vector of the unit quaternion ``q``.

    The inverse of :func:`quat_from_rotvec`.
    """
    q = quat_normalize(q)
    s = np.linalg.norm(q[..., :3], axis=-1, keepdims=True)
    a = 2.0 * np.arctan2(s, q[..., 3:4])
    k = np.where(s > 1e-12, a / np.where(s > 1e-12, s, 1.0), 2.0)
    return q[..., :3] * k


def omega_matrix(w):
    """The paper's ``Omega(w) = [[-[w x], w], [-w^T, 0]]`` (4x4)."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (4, 4))
    out[..., :3, :3] = -skew(w)
    out[..., :3, 3] = w
    out[..., 3, :3] = -w
    return out


def gamma_matrix(w):
    """The paper's ``Gamma(w) = [[[w x], w], [-w^T, 0]]`` (4x4)."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (4, 4))
    out[..., :3, :3] = skew(w)
    out[..., :3, 3] = w
    out[..., 3, :3] = -w
    return out


def wrap_angle(a):
    """Wrap angles to (-pi, pi]."""
    return np.pi - (np.pi - np.asarray(a, dtype=float)) % (2.0 * np.pi)


def _euler_rate_entries(r, p):
    """The rows of :func:`euler_rate_matrix` at roll ``r``, pitch ``p``.

    ``r`` and ``p`` may be floats or arrays.
    """
    sr, cr, tp, cp = np.sin(r), np.cos(r), np.tan(p), np.cos(p)
    return ((1.0, sr * tp, cr * tp), (0.0, cr, -sr), (0.0, sr / cp, cr / cp))


def euler_rate_matrix(euler):
    """``E`` with ``d[roll, pitch, yaw] = E dphi`` for a small body-frame rotation.

    ``dphi`` is the small rotation. One ``(3,)`` Euler triple gives ``(3, 3)``; ``(n, 3)``
    gives ``(n, 3, 3)``.
    """
    euler = np.asarray(euler, dtype=float)
    if euler.ndim == 1:
        r, p, _ = euler.tolist()
        return np.array(_euler_rate_entries(r, p))
    return _stack_rows(_euler_rate_entries(euler[..., 0], euler[..., 1]), euler.shape[:-1])


#: FRD <-> FLU body axes (pi about x)
_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def mount_matrix(rpy, convention="flu"):
    """``M`` (3 x 3) taking the IMU's FRD vectors to the vehicle's FRD.

    ``rpy``: ``imu.mount_rpy``, the IMU frame's roll, pitch, yaw in ``base_link`` (rad,
    REP-103 fixed axes, ``v_base = R v_imu`` with ``R = Rz Ry Rx``), stated in ``convention``:
    'flu' (both REP-103 frames, as in tf: ``M = D R D``) or 'frd' (``M = R``); see
    ``ins_gnss_fusion.frames``, "Mounting of the IMU"."""
    R = dcm_from_euler(np.asarray(rpy, dtype=float)).T
    if convention == "flu":
        return _FLU_FRD @ R @ _FLU_FRD
    if convention == "frd":
        return R
    raise ValueError(f"unknown body convention {convention!r} (expected flu or frd)")


def mount_rpy(mat, convention="flu"):
    """The ``imu.mount_rpy`` (rad) of a mounting matrix ``M`` (:func:`mount_matrix`)."""
    mat = np.asarray(mat, dtype=float)
    R = _FLU_FRD @ mat @ _FLU_FRD if convention == "flu" else mat
    return euler_from_dcm(R.T)
