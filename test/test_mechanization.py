"""Unit tests of ``ins_gnss_fusion.core.mechanization`` against closed forms.

- one attitude step against a fine numerical integration of the paper's eq. (3);
- a vehicle at rest on the rotating Earth, and one driving east along a parallel, with the
  IMU signals written in closed form here;
- ``inverse_steps`` then ``integrate`` on a smooth manoeuvring trajectory built here with
  analytic velocities, and ``inverse_steps`` against the analytic IMU signals;
- the vertical channel's exponential instability;
- non-uniform time stamps;
- ``step_points`` (n states at once) against ``step`` point by point.
"""
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from ins_gnss_fusion.core import attitude as att
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core import mechanization as mech

RATE = 200.0  # Hz
LAT0, LON0, H0 = np.radians(45.06), np.radians(7.66), 250.0  # Turin


def make_state(quat, llh, vel_n):
    return tuple(float(v) for v in np.concatenate([quat, llh, vel_n]))


def ecef_distance(llh_a, llh_b):
    return np.linalg.norm(earth.llh_to_ecef(llh_a) - earth.llh_to_ecef(llh_b), axis=-1)


def rotation_angle(q_a, q_b):
    """Angle (rad) of the rotation between two attitude quaternions (sign-insensitive)."""
    dq = att.quat_mult(q_a, att.quat_conj(q_b))
    return np.linalg.norm(att.rotvec_from_quat(dq), axis=-1)


def rate_in_n(lat, h, vel_n):
    return earth.rate_ie_n(lat) + earth.rate_en_n(lat, h, vel_n)


# --- one attitude step against eq. (3) --------------------------------------------------

def _eq3_reference(q0, w_ib_b, w_in_n, dt):
    """Solve dq/dt = 1/2 [Omega(w_ib) - Gamma(w_in)] q with constant rates, to 1e-13."""
    mat = 0.5 * (att.omega_matrix(w_ib_b) - att.gamma_matrix(w_in_n))
    sol = solve_ivp(lambda _t, q: mat @ q, (0.0, dt), q0, method="DOP853",
                    rtol=1e-13, atol=1e-15)
    return sol.y[:, -1], mat


ATTITUDE_CASES = [
    # (euler0, llh0, vel_n, gyro): 1 rad/s class body rates, dt = 0.1 s
    ([0.1, -0.3, 2.0], [LAT0, LON0, H0], [15.0, -20.0, 0.5], [1.0, -0.7, 0.9]),
    ([-1.0, 0.6, -2.5], [-0.4, -2.9, 1000.0], [0.0, 0.0, 0.0], [-0.3, 1.2, -1.0]),
    # near the pole at aircraft speed: |omega_in dt| ~ 3e-3 rad, so that a first-order
    # s = quat(-omega_in dt) (error ~ |omega_in dt|^2 / 8 ~ 1e-6) would fail too
    ([0.3, 0.2, 0.1], [np.radians(89.9), 0.5, 100.0], [40.0, 300.0, 0.0], [0.8, 0.9, -1.1]),
]


@pytest.mark.parametrize("case", ATTITUDE_CASES)
def test_attitude_step_is_exact_for_constant_rates(case):
    euler0, llh0, vel_n, gyro = (np.asarray(x, dtype=float) for x in case)
    dt = 0.1
    q0 = att.quat_from_euler(euler0)
    state = make_state(q0, llh0, vel_n)
    w_in = rate_in_n(llh0[0], llh0[2], vel_n)
    q_ref, mat = _eq3_reference(q0, gyro, w_in, dt)
    # the reference itself: two independent solutions agree
    np.testing.assert_allclose(q_ref, expm(mat * dt) @ q0, atol=1e-13, rtol=0)
    new, _ = mech.step(state, gyro, [0.0, 0.0, -9.8], dt)
    q1 = np.array(new[:4])
    assert np.linalg.norm(q1) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(q1, q_ref, atol=1e-10, rtol=0)
    # a first-order update would not meet this tolerance: the test discriminates
    q_euler = q0 + dt * (mat @ q0)
    q_euler /= np.linalg.norm(q_euler)
    assert np.abs(q_euler - q_ref).max() > 1e-4


def test_attitude_step_stays_put_when_body_follows_ned():
    """gyro = C_n^b omega_in^n: the body turns with the navigation frame, q does not change."""
    q0 = att.quat_from_euler([0.2, -0.1, -2.0])
    llh0 = np.array([LAT0, LON0, H0])
    vel = np.array([10.0, 25.0, -1.0])
    gyro = att.dcm_from_quat(q0) @ rate_in_n(llh0[0], llh0[2], vel)
    new, _ = mech.step(make_state(q0, llh0, vel), gyro, [0.0, 0.0, -9.8], 0.005)
    np.testing.assert_allclose(new[:4], q0, atol=1e-15, rtol=0)


# --- stationary on the rotating Earth ---------------------------------------------------

def stationary_imu(quat, lat, h):
    c_nb = att.dcm_from_quat(quat)
    return c_nb @ earth.rate_ie_n(lat), -c_nb @ earth.gravity_n(lat, h)


def test_stationary_ten_minutes():
    q0 = att.quat_from_euler([0.05, -0.03, 2.2])
    llh0 = np.array([LAT0, LON0, H0])
    gyro, accel = stationary_imu(q0, LAT0, H0)
    n = int(600 * RATE)
    t = 1000.0 + np.arange(n + 1) / RATE
    out = mech.integrate(make_state(q0, llh0, np.zeros(3)), t, np.tile(gyro, (n + 1, 1)),
                         np.tile(accel, (n + 1, 1)))
    assert out.shape == (n + 1, 10)
    np.testing.assert_array_equal(out[0], make_state(q0, llh0, np.zeros(3)))
    assert ecef_distance(out[:, 4:7], llh0).max() < 1e-6
    assert np.abs(out[:, 7:10]).max() < 1e-7
    assert rotation_angle(out[:, :4], q0).max() < 1e-9


def test_step_returns_mean_specific_force_in_ned():
    q0 = att.quat_from_euler([0.3, 0.2, -1.0])
    gyro, accel = stationary_imu(q0, LAT0, H0)
    _, f_n = mech.step(make_state(q0, [LAT0, LON0, H0], np.zeros(3)), gyro, accel, 0.005)
    np.testing.assert_allclose(f_n, -earth.gravity_n(LAT0, H0), atol=1e-12, rtol=0)


def test_inverse_steps_stationary_is_analytic():
    q0 = att.quat_from_euler([-0.4, 0.25, 0.7])
    n = 400
    t = np.arange(n) / RATE
    quat = np.tile(q0, (n, 1))
    llh = np.tile([LAT0, LON0, H0], (n, 1))
    gyro, accel = mech.inverse_steps(t, quat, llh, np.zeros((n, 3)))
    g_ref, a_ref = stationary_imu(q0, LAT0, H0)
    assert gyro.shape == accel.shape == (n, 3)
    np.testing.assert_allclose(gyro, np.broadcast_to(g_ref, gyro.shape), rtol=0, atol=1e-12)
    np.testing.assert_allclose(accel, np.broadcast_to(a_ref, accel.shape), rtol=0, atol=1e-9)


# --- constant eastward velocity along a parallel ---------------------------------------

def eastward_case(lat, h, ve, lon0):
    """Level, heading east, v = [0, ve, 0]: closed-form IMU and longitude rate."""
    q = att.quat_from_euler([0.0, 0.0, np.pi / 2])
    c_nb = att.dcm_from_quat(q)
    vel = np.array([0.0, ve, 0.0])
    w_ie = earth.rate_ie_n(lat)
    w_en = earth.rate_en_n(lat, h, vel)
    # 0 = dv/dt = f^n + g^n - (2 omega_ie + omega_en) x v
    f_n = np.cross(2.0 * w_ie + w_en, vel) - earth.gravity_n(lat, h)
    gyro = c_nb @ (w_ie + w_en)
    accel = c_nb @ f_n
    _, n = earth.radii(lat)
    lon_rate = ve / ((n + h) * np.cos(lat))
    return make_state(q, [lat, lon0, h], vel), gyro, accel, lon_rate


def _check_eastward(t, out, state0, lon_rate, lon0):
    lat, h = state0[4], state0[6]
    lon = att.wrap_angle(lon0 + lon_rate * (t - t[0]))
    truth = np.c_[np.full_like(t, lat), lon, np.full_like(t, h)]
    assert ecef_distance(out[:, 4:7], truth).max() < 1e-3
    assert np.all(np.abs(out[:, 5]) <= np.pi)
    np.testing.assert_allclose(out[:, 7:10], np.broadcast_to(state0[7:10], (t.size, 3)),
                               atol=1e-6, rtol=0)
    assert rotation_angle(out[:, :4], np.array(state0[:4])).max() < 1e-9


def test_eastward_along_parallel_crossing_antimeridian():
    lon0 = np.pi - 3e-4  # 100 s at 30 m/s crosses lon = +-pi
    state0, gyro, accel, lon_rate = eastward_case(LAT0, H0, 30.0, lon0)
    # the horizontal (Coriolis and transport) specific force is far from negligible
    assert np.hypot(accel[0], accel[1]) > 1e-3
    n = int(100 * RATE)
    t = np.arange(n + 1) / RATE
    out = mech.integrate(state0, t, np.tile(gyro, (n + 1, 1)), np.tile(accel, (n + 1, 1)))
    assert out[-1, 5] < 0.0 < out[0, 5]  # it did cross
    _check_eastward(t, out, state0, lon_rate, lon0)


def test_eastward_specific_force_terms_matter():
    """Dropping the Coriolis/transport term from the IMU makes the track leave the parallel."""
    state0, gyro, accel, lon_rate = eastward_case(LAT0, H0, 30.0, LON0)
    c_nb = att.dcm_from_quat(np.array(state0[:4]))
    accel_wrong = -c_nb @ earth.gravity_n(LAT0, H0)
    n = int(100 * RATE)
    t = np.arange(n + 1) / RATE
    out = mech.integrate(state0, t, np.tile(gyro, (n + 1, 1)), np.tile(accel_wrong, (n + 1, 1)))
    truth = np.c_[np.full_like(t, LAT0), LON0 + lon_rate * t, np.full_like(t, H0)]
    assert ecef_distance(out[:, 4:7], truth).max() > 1.0


def test_nonuniform_time_stamps():
    rng = np.random.default_rng(3)
    dt = rng.uniform(0.002, 0.008, 8000)
    t = 5000.0 + np.concatenate([[0.0], np.cumsum(dt)])
    state0, gyro, accel, lon_rate = eastward_case(np.radians(-33.9), 20.0, 25.0, LON0)
    out = mech.integrate(state0, t, np.tile(gyro, (t.size, 1)), np.tile(accel, (t.size, 1)))
    _check_eastward(t, out, state0, lon_rate, LON0)
    # the same run stepped by hand with the same intervals gives the same numbers
    s = state0
    for k in range(1, 50):
        s, _ = mech.step(s, gyro, accel, t[k] - t[k - 1])
    np.testing.assert_array_equal(out[49], s)



# --- the n-point form: step for n states at once ----------------------------------------

def car_states(rng, n):
    """n navigation states about a car near Turin (quaternions unit), as 10 rows."""
    q = rng.normal(size=(4, n))
    q /= np.linalg.norm(q, axis=0)
    base = np.array([0.7877, 0.1334, 250.0, 8.0, 6.0, -0.2])
    scale = np.array([1e-5, 1e-5, 5.0, 3.0, 3.0, 0.5])
    rest = base[:, None] + scale[:, None] * rng.normal(size=(6, n))
    return np.vstack([q, rest])


def test_step_points_is_step_point_by_point():
    rng = np.random.default_rng(3)
    n = 43
    X = car_states(rng, n)
    gyro = np.array([0.02, -0.01, 0.3])[:, None] + 1e-2 * rng.normal(size=(3, n))
    accel = np.array([1.5, 0.8, -9.7])[:, None] + 0.5 * rng.normal(size=(3, n))
    for dt in (0.005, 0.05):
        out = mech.step_points(X, gyro, accel, dt)
        ref = np.array([mech.step(tuple(X[:, i]), tuple(gyro[:, i]), tuple(accel[:, i]),
                                  dt)[0] for i in range(n)]).T
        # quaternion, then lat/lon as metres, height, velocity
        np.testing.assert_allclose(out[0:4], ref[0:4], rtol=0, atol=1e-15)
        np.testing.assert_allclose((out[4:6] - ref[4:6]) * earth.A, 0.0, atol=1e-8)
        np.testing.assert_allclose(out[6:10], ref[6:10], rtol=0, atol=1e-11)
    # and the step does move the states (the comparison is not of two copies of the input)
    assert np.abs(out[7:10] - X[7:10]).max() > 0.1

# --- inverse_steps then integrate on a manoeuvring trajectory -------------------------------

R0 = 6.37e6  # scale from metres to angles in the trajectory definition (any constant works)


def manoeuvre(t):
    """A smooth trajectory with varying speed, heading and pitch, and its analytic velocity.

    Returns quat (n, 4), llh (n, 3), vel_n (n, 3), euler (n, 3).
    """
    north = 12.0 * t + 40.0 * np.sin(0.21 * t)
    east = 8.0 * t + 60.0 * (1.0 - np.cos(0.13 * t))
    up = 4.0 * np.sin(0.07 * t) + 0.05 * t
    d_north = 12.0 + 40.0 * 0.21 * np.cos(0.21 * t)
    d_east = 8.0 + 60.0 * 0.13 * np.sin(0.13 * t)
    d_up = 4.0 * 0.07 * np.cos(0.07 * t) + 0.05
    lat = LAT0 + north / R0
    lon = LON0 + east / (R0 * np.cos(LAT0))
    h = H0 + up
    m, n = earth.radii(lat)
    # eq. (2) inverted: V = diag[M + h, (N + h) cos lat, -1] dP/dt
    vel_n = np.c_[(m + h) * d_north / R0, (n + h) * np.cos(lat) * d_east / (R0 * np.cos(LAT0)),
                  -d_up]
    euler = np.c_[0.2 * np.sin(0.5 * t),
                  0.15 * np.sin(0.3 * t + 0.4),
                  0.6 + 0.8 * np.sin(0.1 * t) + 0.02 * t]
    return att.quat_from_euler(euler), np.c_[lat, lon, h], vel_n, euler


def _time_grid(uniform, seconds=60.0):
    if uniform:
        return np.arange(int(seconds * RATE) + 1) / RATE
    rng = np.random.default_rng(11)
    dt = rng.uniform(0.6, 1.4, int(seconds * RATE)) / RATE
    return np.concatenate([[0.0], np.cumsum(dt)])


@pytest.mark.parametrize("uniform", [True, False])
def test_inverse_then_integrate_reproduces_trajectory(uniform):
    t = _time_grid(uniform)
    quat, llh, vel, _ = manoeuvre(t)
    speed = np.linalg.norm(vel, axis=1)
    assert speed.max() - speed.min() > 5.0  # speed really varies
    gyro, accel = mech.inverse_steps(t, quat, llh, vel)
    assert gyro.shape == accel.shape == (t.size, 3)
    np.testing.assert_array_equal(gyro[0], gyro[1])
    np.testing.assert_array_equal(accel[0], accel[1])
    out = mech.integrate(make_state(quat[0], llh[0], vel[0]), t, gyro, accel)
    # attitude and velocity steps are inverted exactly (only rounding and the tiny effect of
    # the position error on omega_in and gravity remain); the position follows by the
    # trapezoidal rule, whose truncation over T is below T dt^2 / 12 max|d^2V/dt^2| ~ 5e-5 m
    assert rotation_angle(out[:, :4], quat).max() < 1e-9
    assert np.abs(out[:, 7:10] - vel).max() < 1e-8
    assert ecef_distance(out[:, 4:7], llh).max() < 1e-4


def test_inverse_steps_matches_analytic_imu():
    """The synthesized IMU is the physical one: body rate from Euler rates plus
    C_n^b omega_in^n, and f_b = C_n^b (dV/dt - g + (2 omega_ie + omega_en) x V), at mid-step."""
    t = _time_grid(True, seconds=20.0)
    quat, llh, vel, _ = manoeuvre(t)
    gyro, accel = mech.inverse_steps(t, quat, llh, vel)
    tm = 0.5 * (t[1:] + t[:-1])
    qm, llhm, vm, em = manoeuvre(tm)
    eps = 1e-4
    _, _, vp, ep = manoeuvre(tm + eps)
    _, _, vmm, emm = manoeuvre(tm - eps)
    de = (ep - emm) / (2 * eps)
    dv = (vp - vmm) / (2 * eps)
    roll, pitch = em[:, 0], em[:, 1]
    dr, dp, dy = de.T
    w_nb_b = np.c_[dr - dy * np.sin(pitch),
                   dp * np.cos(roll) + dy * np.sin(roll) * np.cos(pitch),
                   -dp * np.sin(roll) + dy * np.cos(roll) * np.cos(pitch)]
    c_nb = att.dcm_from_quat(qm)
    lat, h = llhm[:, 0], llhm[:, 2]
    w_ie = earth.rate_ie_n(lat)
    w_en = earth.rate_en_n(lat, h, vm)
    w_ib_b = w_nb_b + np.einsum("nij,nj->ni", c_nb, w_ie + w_en)
    f_n = dv - earth.gravity_n(lat, h) + np.cross(2.0 * w_ie + w_en, vm)
    f_b = np.einsum("nij,nj->ni", c_nb, f_n)
    assert np.abs(w_nb_b).max() > 0.05  # a real manoeuvre
    np.testing.assert_allclose(gyro[1:], w_ib_b, rtol=0, atol=1e-5)
    np.testing.assert_allclose(accel[1:], f_b, rtol=0, atol=1e-3)


# --- vertical channel -------------------------------------------------------------------

@pytest.mark.parametrize("dh0", [1.0, -1.0])
def test_vertical_channel_instability(dh0):
    """A height error dh obeys dh'' = -(dg/dh) dh, so dh(t) = dh0 cosh(k t), k ~ sqrt(2 g / R)."""
    q0 = att.quat_from_euler([0.0, 0.0, 0.4])
    gyro, accel = stationary_imu(q0, LAT0, H0)
    seconds = 600.0
    n = int(seconds * RATE)
    t = np.arange(n + 1) / RATE
    state0 = make_state(q0, [LAT0, LON0, H0 + dh0], np.zeros(3))
    out = mech.integrate(state0, t, np.tile(gyro, (n + 1, 1)), np.tile(accel, (n + 1, 1)))
    err = out[:, 6] - H0
    # sign: the error grows away from zero, monotonically, and the vertical velocity follows it
    assert np.all(np.sign(err) == np.sign(dh0))
    assert np.all(np.diff(np.abs(err)) >= 0.0)
    assert np.sign(-out[-1, 9]) == np.sign(dh0)
    # rate
    k2 = -(earth.gravity(LAT0, H0 + 1.0) - earth.gravity(LAT0, H0 - 1.0)) / 2.0
    _, n_rad = earth.radii(LAT0)
    k_nominal = np.sqrt(2.0 * earth.gravity(LAT0, H0) / n_rad)
    assert np.sqrt(k2) == pytest.approx(k_nominal, rel=0.01)
    expected = dh0 * np.cosh(np.sqrt(k2) * seconds)
    assert err[-1] == pytest.approx(expected, rel=1e-3)
    assert 1.5 < abs(err[-1]) < 1.7  # cosh(1.05): the order of magnitude at 600 s
    # Coriolis on the vertical velocity: rising deflects west, falling east, by
    # east(t) = -2 omega cos(lat) dh0 (sinh(k t) / k - t) (about 1.2 cm here)
    k = np.sqrt(k2)
    east_expected = (-2.0 * earth.OMEGA_IE * np.cos(LAT0) * dh0
                     * (np.sinh(k * seconds) / k - seconds))
    east = earth.llh_to_ned(out[-1, 4:7], [LAT0, LON0, H0])[1]
    assert east == pytest.approx(east_expected, rel=0.05)
    north = earth.llh_to_ned(out[-1, 4:7], [LAT0, LON0, H0])[0]
    assert abs(north) < 1e-3
