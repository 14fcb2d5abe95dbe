"""Strapdown mechanization in NED: the paper's equations (1)-(3).

One IMU sample ``k`` holds the mean angular rate ``omega_ib_b`` and mean specific force
``f_b`` over the interval ``(t_{k-1}, t_k]`` that ends at its time stamp. One step carries
the state from ``t_{k-1}`` to ``t_k`` by one set of equations, written twice: :func:`step` for
one state, :func:`step_points` for n states at once (the sigma-point filter's points).

1. ``omega_in_n = omega_ie_n + omega_en_n`` at the state at ``t_{k-1}``;
2. attitude, eq. (3): ``dq/dt = 1/2 [Omega(omega_ib_b) - Gamma(omega_in_n)] q``. ``Omega`` is
   left multiplication by ``[omega_ib_b, 0]`` and ``Gamma`` right multiplication by
   ``[omega_in_n, 0]``; the two commute, so for rates held constant over the step the
   solution is exactly ``q_k = r (x) q_{k-1} (x) s`` with ``r = quat(omega_ib_b dt)`` and
   ``s = quat(-omega_in_n dt)`` (closed form, no first-order truncation);
3. velocity, eq. (1): ``v_k = v_{k-1} + dt (C_b^n f_b + gbar^n - (2 omega_ie_n + omega_en_n) x v)``,
   with ``C_b^n`` the mean of its values at both ends of the step (second order in the
   rotation over the step) and gravity and Coriolis at ``t_{k-1}``;
4. position, eq. (2): trapezoidal in the velocity, radii at the mean height and latitude.

The state is ``(q1, q2, q3, q4, lat, lon, h, vn, ve, vd)``. :func:`step` takes it as ten
Python floats and runs on scalars with the ``math`` module, because at 200 Hz the cost of one
step is Python overhead, not arithmetic (it is the filter's hot path); :func:`step_points`
takes ten rows of n values and runs the same terms on numpy arrays, equal to :func:`step`
point by point to rounding but for two places where it may differ by more, both far below the
differences between points (see :func:`step_points`, and docs/notes/core.md,
"ins_gnss_fusion.core.mechanization"). :func:`inverse_steps` inverts steps 2 and 3 for whole
arrays (used to synthesize an IMU from a known trajectory).
"""
import math

import numpy as np

from . import earth
from .attitude import dcm_from_quat, quat_conj, quat_mult, rotvec_from_quat, quat_from_rotvec

_A = earth.A
_E2 = earth.E2
_W = earth.OMEGA_IE
_AM = _A * (1.0 - _E2)


def _gravity(s2, h):
    return (earth.G0 * (1.0 + earth.G_A1 * s2 + earth.G_A2 * s2 * s2)
            + h * (earth.G_A3 + earth.G_A4 * s2) + earth.G_A5 * h * h)


def _rotation_quat(x, y, z, small):
    """The quaternion of the rotation vector ``(x, y, z)`` (rad).

    Below ``small`` (its squared norm) the series of sin and cos, exact to rounding there.
    """
    a2 = x * x + y * y + z * z
    if a2 > small:
        a = math.sqrt(a2)
        k = math.sin(0.5 * a) / a
        c = math.cos(0.5 * a)
    else:
        k = 0.5 - a2 / 48.0
        c = 1.0 - a2 / 8.0
    return x * k, y * k, z * k, c


def step(state, gyro, accel, dt):
    """Advance the navigation state over one IMU interval.

    See the module docstring; :func:`step_points` is the same step for n states.

    Parameters
    ----------
    state : sequence of 10 floats
        ``(q1, q2, q3, q4, lat, lon, h, vn, ve, vd)``: quaternion of C_n^b, rad, rad, m, m/s.
    gyro, accel : sequence of 3 floats
        Compensated ``omega_ib_b`` (rad/s) and ``f_b`` (m/s^2) of the interval.
    dt : float
        Interval length (s), positive.

    Returns
    -------
    tuple of 10 floats, and the mean specific force in NED ``(fn, fe, fd)`` of the step.
    """
    q1, q2, q3, q4, lat, lon, h, vn, ve, vd = state
    sl = math.sin(lat)
    cl = math.cos(lat)
    s2 = sl * sl
    w = 1.0 - _E2 * s2
    sw = math.sqrt(w)
    rn = _A / sw
    rm = _A * (1.0 - _E2) / (w * sw)
    # omega_ie^n, omega_en^n
    wie_n, wie_d = _W * cl, -_W * sl
    inv_nh = 1.0 / (rn + h)
    wen_n = ve * inv_nh
    wen_e = -vn / (rm + h)
    wen_d = -ve * sl / cl * inv_nh
    # attitude: q_k = r (x) q (x) s, r = quat(omega_ib_b dt), s = quat(-omega_in_n dt)
    r1, r2, r3, r4 = _rotation_quat(gyro[0] * dt, gyro[1] * dt, gyro[2] * dt, 1e-16)
    # |omega_in dt| < 1e-6 rad (any car at 200 Hz): the series is exact to rounding
    s1, s2_, s3, s4 = _rotation_quat(-(wie_n + wen_n) * dt, -wen_e * dt,
                                     -(wie_d + wen_d) * dt, 1e-12)
    # p = q (x) s
    p1 = q4 * s1 + s4 * q1 - (q2 * s3 - q3 * s2_)
    p2 = q4 * s2_ + s4 * q2 - (q3 * s1 - q1 * s3)
    p3 = q4 * s3 + s4 * q3 - (q1 * s2_ - q2 * s1)
    p4 = q4 * s4 - (q1 * s1 + q2 * s2_ + q3 * s3)
    # n = r (x) p
    n1 = r4 * p1 + p4 * r1 - (r2 * p3 - r3 * p2)
    n2 = r4 * p2 + p4 * r2 - (r3 * p1 - r1 * p3)
    n3 = r4 * p3 + p4 * r3 - (r1 * p2 - r2 * p1)
    n4 = r4 * p4 - (r1 * p1 + r2 * p2 + r3 * p3)
    inv = 1.0 / math.sqrt(n1 * n1 + n2 * n2 + n3 * n3 + n4 * n4)
    n1, n2, n3, n4 = n1 * inv, n2 * inv, n3 * inv, n4 * inv
    # mean C_b^n over the step applied to f_b: 0.5 (A(q)^T + A(n)^T) f, A as in attitude.py
    fx, fy, fz = accel
    xx, yy, zz, ww = q1 * q1 + n1 * n1, q2 * q2 + n2 * n2, q3 * q3 + n3 * n3, q4 * q4 + n4 * n4
    xy, xz, yz = q1 * q2 + n1 * n2, q1 * q3 + n1 * n3, q2 * q3 + n2 * n3
    wx, wy, wz = q4 * q1 + n4 * n1, q4 * q2 + n4 * n2, q4 * q3 + n4 * n3
    fn = 0.5 * (ww + xx - yy - zz) * fx + (xy - wz) * fy + (xz + wy) * fz
    fe = (xy + wz) * fx + 0.5 * (ww - xx + yy - zz) * fy + (yz - wx) * fz
    fd = (xz - wy) * fx + (yz + wx) * fy + 0.5 * (ww - xx - yy + zz) * fz
    # velocity
    g = _gravity(s2, h)
    cx, cy, cz = 2.0 * wie_n + wen_n, wen_e, 2.0 * wie_d + wen_d
    an = fn - (cy * vd - cz * ve)
    ae = fe - (cz * vn - cx * vd)
    ad = fd + g - (cx * ve - cy * vn)
    vn1 = vn + an * dt
    ve1 = ve + ae * dt
    vd1 = vd + ad * dt
    # position
    h1 = h - 0.5 * dt * (vd + vd1)
    hm = 0.5 * (h + h1)
    lat1 = lat + 0.5 * dt * (vn + vn1) / (rm + hm)
    latm = 0.5 * (lat + lat1)
    slm = math.sin(latm)
    rnm = _A / math.sqrt(1.0 - _E2 * slm * slm)
    lon1 = lon + 0.5 * dt * (ve + ve1) / ((rnm + hm) * math.cos(latm))
    if lon1 > math.pi:
        lon1 -= 2.0 * math.pi
    elif lon1 <= -math.pi:
        lon1 += 2.0 * math.pi
    return (n1, n2, n3, n4, lat1, lon1, h1, vn1, ve1, vd1), (fn, fe, fd)


def step_points(states, gyro, accel, dt):
    """:func:`step` for n states at once: the same equations, term for term, on arrays.

    Parameters
    ----------
    states : (10, n) array
        The states as rows ``(q1, q2, q3, q4, lat, lon, h, vn, ve, vd)``, a column each.
    gyro, accel : (3, n) arrays
        Compensated ``omega_ib_b`` (rad/s) and ``f_b`` (m/s^2) of each state's interval.
    dt : float
        Interval length (s), positive, the same for all.

    Returns
    -------
    (10, n) array: the states at the end of the interval.

    Two details differ from :func:`step`, below rounding for the differences between
    points: the longitude is not wrapped (differences between points are wrapped by their
    user, as :func:`~ins_gnss_fusion.core.ukf.local_errors` does), and the tiny rotation of
    the navigation frame ``s`` is taken as ``[-omega_in dt / 2, 1]``, which the
    normalization makes exact to ``|omega_in dt|^3`` (below 1e-17 rad at 20 Hz).
    """
    q1, q2, q3, q4, lat, lon, h, vn, ve, vd = states
    sl = np.sin(lat)
    cl = np.cos(lat)
    s2 = sl * sl
    w = 1.0 - _E2 * s2
    sw = np.sqrt(w)
    rm = _AM / (w * sw)
    inv_nh = sw / (_A + h * sw)                       # 1 / (N + h)
    wie_n = _W * cl
    wie_d = -_W * sl
    wen_n = ve * inv_nh
    wen_e = vn / (-(rm + h))
    wen_d = -wen_n * (sl / cl)
    hdt = -0.5 * dt
    n1, n2, n3, n4 = _rotate_points((q1, q2, q3, q4), gyro * dt, (
        (wie_n + wen_n) * hdt, wen_e * hdt, (wie_d + wen_d) * hdt))
    fn, fe, fd = _mean_force((q1, q2, q3, q4), (n1, n2, n3, n4), accel)
    # velocity
    g = _gravity(s2, h)
    cx, cz = 2.0 * wie_n + wen_n, 2.0 * wie_d + wen_d
    vn1 = vn + (fn - (wen_e * vd - cz * ve)) * dt
    ve1 = ve + (fe - (cz * vn - cx * vd)) * dt
    vd1 = vd + (fd + g - (cx * ve - wen_e * vn)) * dt
    # position
    h1 = h - (0.5 * dt) * (vd + vd1)
    hm = 0.5 * (h + h1)
    lat1 = lat + (0.5 * dt) * (vn + vn1) / (rm + hm)
    latm = 0.5 * (lat + lat1)
    slm = np.sin(latm)
    rnm = _A / np.sqrt(1.0 - _E2 * slm * slm)
    lon1 = lon + (0.5 * dt) * (ve + ve1) / ((rnm + hm) * np.cos(latm))
    return np.array([n1, n2, n3, n4, lat1, lon1, h1, vn1, ve1, vd1])


def _rotate_points(q, angle, s):
    """``r (x) q (x) s`` normalized, for arrays.

    ``r`` is the quaternion of the body rotation vectors ``angle`` (3, n), ``s = [s_v, 1]``
    the navigation frame's (vector parts ``s``).
    """
    q1, q2, q3, q4 = q
    gx, gy, gz = angle
    a = np.sqrt(gx * gx + gy * gy + gz * gz)
    k = np.sin(0.5 * a) / np.maximum(a, 1e-300)
    r1, r2, r3, r4 = gx * k, gy * k, gz * k, np.cos(0.5 * a)
    s1, s2, s3 = s
    p1 = q4 * s1 + q1 - (q2 * s3 - q3 * s2)
    p2 = q4 * s2 + q2 - (q3 * s1 - q1 * s3)
    p3 = q4 * s3 + q3 - (q1 * s2 - q2 * s1)
    p4 = q4 - (q1 * s1 + q2 * s2 + q3 * s3)
    n1 = r4 * p1 + p4 * r1 - (r2 * p3 - r3 * p2)
    n2 = r4 * p2 + p4 * r2 - (r3 * p1 - r1 * p3)
    n3 = r4 * p3 + p4 * r3 - (r1 * p2 - r2 * p1)
    n4 = r4 * p4 - (r1 * p1 + r2 * p2 + r3 * p3)
    inv = 1.0 / np.sqrt(n1 * n1 + n2 * n2 + n3 * n3 + n4 * n4)
    return n1 * inv, n2 * inv, n3 * inv, n4 * inv


def _mean_force(q, n, accel):
    """``0.5 (A(q)^T + A(n)^T) f``: the specific force (3, n) in NED.

    With the mean C_b^n of the step's two ends (A as in :mod:`~ins_gnss_fusion.core.attitude`).
    """
    q1, q2, q3, q4 = q
    n1, n2, n3, n4 = n
    fx, fy, fz = accel
    xx, yy, zz, ww = q1 * q1 + n1 * n1, q2 * q2 + n2 * n2, q3 * q3 + n3 * n3, q4 * q4 + n4 * n4
    xy, xz, yz = q1 * q2 + n1 * n2, q1 * q3 + n1 * n3, q2 * q3 + n2 * n3
    wx, wy, wz = q4 * q1 + n4 * n1, q4 * q2 + n4 * n2, q4 * q3 + n4 * n3
    return ((0.5 * (ww + xx - yy - zz)) * fx + (xy - wz) * fy + (xz + wy) * fz,
            (xy + wz) * fx + (0.5 * (ww - xx + yy - zz)) * fy + (yz - wx) * fz,
            (xz - wy) * fx + (yz + wx) * fy + (0.5 * (ww - xx - yy + zz)) * fz)

def integrate(state0, t, gyro, accel):
    """Run :func:`step` over a whole record; the states ``(n, 10)`` at every ``t``.

    ``gyro[k]``, ``accel[k]`` cover ``(t[k-1], t[k]]``; the first sample only fixes the time.
    """
    t = np.asarray(t, dtype=float)
    out = np.empty((t.size, 10))
    state = tuple(float(v) for v in state0)
    out[0] = state
    g = np.asarray(gyro, dtype=float).tolist()
    a = np.asarray(accel, dtype=float).tolist()
    tl = t.tolist()
    for k in range(1, t.size):
        state, _ = step(state, g[k], a[k], tl[k] - tl[k - 1])
        out[k] = state
    return out


def inverse_steps(t, quat, llh, vel_n):
    """Mean rates and specific forces that make :func:`step` follow a given trajectory.

    Parameters
    ----------
    t : (n,) s;  quat : (n, 4) C_n^b;  llh : (n, 3);  vel_n : (n, 3) NED m/s.

    Returns
    -------
    gyro, accel : (n, 3) ``omega_ib_b`` and ``f_b`` per interval; row 0 repeats row 1.

    The attitude step is inverted exactly: ``r = q_k (x) s^-1 (x) q_{k-1}^-1``. The
    velocity step is solved for ``f_b`` with the same mean ``C_b^n``, gravity and Coriolis
    terms as the forward step, so integrating the result reproduces ``quat`` and ``vel_n``
    to rounding; position follows from the trapezoidal rule in the velocity.
    """
    t = np.asarray(t, dtype=float)
    dt = np.diff(t)[:, None]
    lat, h = llh[:-1, 0], llh[:-1, 2]
    v0 = vel_n[:-1]
    wie = earth.rate_ie_n(lat)
    wen = earth.rate_en_n(lat, h, v0)
    s = quat_from_rotvec(-(wie + wen) * dt)
    r = quat_mult(quat_mult(quat[1:], quat_conj(s)), quat_conj(quat[:-1]))
    gyro = rotvec_from_quat(r) / dt
    cor = np.cross(2.0 * wie + wen, v0)
    acc_n = (vel_n[1:] - v0) / dt - earth.gravity_n(lat, h) + cor
    cbn_mean = 0.5 * (np.swapaxes(dcm_from_quat(quat[:-1]), -1, -2)
                      + np.swapaxes(dcm_from_quat(quat[1:]), -1, -2))
    accel = np.linalg.solve(cbn_mean, acc_n[..., None])[..., 0]
    gyro = np.vstack([gyro[:1], gyro])
    accel = np.vstack([accel[:1], accel])
    return gyro, accel
