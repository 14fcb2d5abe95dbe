"""Unit tests of ``ins_gnss_fusion.core.earth``: closed forms and round trips.

Reference values are written out here, not taken from the module: the WGS-84 defining
constants, Somigliana's closed-form normal gravity with the WGS-84 equatorial and polar
values, and the WGS-84 free-air gradient ``-2 gamma / a (1 + f + m - 2 f sin^2 phi)``.
"""
import numpy as np
import pytest

from ins_gnss_fusion.core import earth

# WGS-84 defining and derived constants (NIMA TR8350.2), written independently of the module.
WGS84_A = 6378137.0
WGS84_INV_F = 298.257223563
WGS84_E2 = 6.69437999014e-3
WGS84_B = 6356752.3142
WGS84_OMEGA = 7.292115e-5
WGS84_GM = 3.986004418e14
GAMMA_E = 9.7803253359  # normal gravity at the equator (m/s^2)
GAMMA_P = 9.8321849378  # normal gravity at the poles (m/s^2)
SOMIGLIANA_K = 0.00193185265241  # (b gamma_p) / (a gamma_e) - 1
M_RATIO = 0.00344978650684  # omega^2 a^2 b / GM

RNG_SEED = 20190401
TOL_M = 1e-8  # metre-level round trips through ECEF: about ten ulps of 6.4e6 m


def somigliana(lat):
    s2 = np.sin(lat) ** 2
    return GAMMA_E * (1.0 + SOMIGLIANA_K * s2) / np.sqrt(1.0 - WGS84_E2 * s2)


def free_air_gradient(lat):
    """d gamma / dh at h = 0 (1/s^2), WGS-84 TR8350.2 eq. (4-3)."""
    f = 1.0 / WGS84_INV_F
    return -2.0 * somigliana(lat) / WGS84_A * (1.0 + f + M_RATIO - 2.0 * f * np.sin(lat) ** 2)


def random_llh(rng, n):
    """Geodetic points: all latitudes up to +-89.9 deg, lon across +-pi, h in [-500, 20000] m."""
    lat = rng.uniform(-np.radians(89.9), np.radians(89.9), n)
    lon = rng.uniform(-np.pi, np.pi, n)
    h = rng.uniform(-500.0, 20000.0, n)
    extra = np.array([
        [np.radians(89.9), 0.3, 20000.0],
        [-np.radians(89.9), -2.0, -500.0],
        [np.radians(89.999), np.pi, 0.0],
        [0.0, -np.pi + 1e-12, -100.0],
        [0.0, 0.0, 0.0],
        [np.radians(45.0), np.pi - 1e-12, 20000.0],
    ])
    return np.vstack([np.c_[lat, lon, h], extra])


def wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


# --- constants -------------------------------------------------------------------------

def test_wgs84_constants():
    assert earth.A == WGS84_A
    assert earth.F == pytest.approx(1.0 / WGS84_INV_F, rel=1e-15)
    assert earth.E2 == pytest.approx(WGS84_E2, rel=1e-11)
    assert earth.B == pytest.approx(WGS84_B, abs=1e-4)
    assert earth.B == pytest.approx(earth.A * np.sqrt(1.0 - earth.E2), rel=1e-15)
    assert earth.OMEGA_IE == WGS84_OMEGA
    assert earth.GM == WGS84_GM


# --- radii ---------------------------------------------------------------------------

def test_radii_equator_and_pole():
    m_eq, n_eq = earth.radii(0.0)
    assert m_eq == pytest.approx(WGS84_A * (1.0 - WGS84_E2), rel=1e-12)
    assert n_eq == pytest.approx(WGS84_A, rel=1e-15)
    m_p, n_p = earth.radii(np.pi / 2)
    r_pole = WGS84_A / np.sqrt(1.0 - WGS84_E2)
    assert m_p == pytest.approx(r_pole, rel=1e-12)
    assert n_p == pytest.approx(r_pole, rel=1e-12)
    # symmetric in latitude
    m_s, n_s = earth.radii(-np.pi / 2)
    assert (m_s, n_s) == pytest.approx((m_p, n_p), rel=1e-15)


def test_radii_are_the_curvature_of_llh_to_ecef():
    """|d r_e / d lat| = M + h and |d r_e / d lon| = (N + h) cos(lat), by central differences."""
    rng = np.random.default_rng(RNG_SEED)
    llh = random_llh(rng, 50)
    llh = llh[np.abs(llh[:, 0]) < np.radians(89.0)]
    m, n = earth.radii(llh[:, 0])
    d = 1e-6
    e_lat = np.array([d, 0.0, 0.0])
    e_lon = np.array([0.0, d, 0.0])
    dr_dlat = (earth.llh_to_ecef(llh + e_lat) - earth.llh_to_ecef(llh - e_lat)) / (2 * d)
    dr_dlon = (earth.llh_to_ecef(llh + e_lon) - earth.llh_to_ecef(llh - e_lon)) / (2 * d)
    np.testing.assert_allclose(np.linalg.norm(dr_dlat, axis=1), m + llh[:, 2], rtol=1e-8)
    np.testing.assert_allclose(np.linalg.norm(dr_dlon, axis=1),
                               (n + llh[:, 2]) * np.cos(llh[:, 0]), rtol=1e-8)


# --- gravity -------------------------------------------------------------------------

def test_gravity_equator():
    assert earth.gravity(0.0, 0.0) == pytest.approx(GAMMA_E, rel=1e-6)


def test_gravity_pole():
    assert earth.gravity(np.pi / 2, 0.0) == pytest.approx(GAMMA_P, rel=1e-6)
    assert earth.gravity(-np.pi / 2, 0.0) == pytest.approx(GAMMA_P, rel=1e-6)


@pytest.mark.parametrize("lat_deg", [0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0])
def test_gravity_vs_somigliana(lat_deg):
    lat = np.radians(lat_deg)
    assert earth.gravity(lat, 0.0) == pytest.approx(somigliana(lat), rel=1e-6)


@pytest.mark.parametrize("lat_deg", [0.0, 45.0, 90.0])
def test_free_air_gradient(lat_deg):
    lat = np.radians(lat_deg)
    grad = (earth.gravity(lat, 1.0) - earth.gravity(lat, -1.0)) / 2.0
    assert grad == pytest.approx(free_air_gradient(lat), rel=2e-3)
    if lat_deg == 45.0:
        assert grad == pytest.approx(-3.086e-6, rel=1e-3)


def test_gravity_at_altitude_second_order():
    """gamma_h = gamma [1 - 2/a (1 + f + m - 2 f s^2) h + 3 h^2 / a^2] (TR8350.2 eq. 4-3)."""
    lat = np.radians(np.array([0.0, 30.0, 60.0, 90.0]))
    h = 20000.0
    g0 = somigliana(lat)
    expected = g0 + free_air_gradient(lat) * h + 3.0 * g0 * h * h / WGS84_A ** 2
    np.testing.assert_allclose(earth.gravity(lat, h), expected, rtol=1e-6)


def test_gravity_n_points_down():
    lat = np.radians(np.array([10.0, 45.0]))
    h = np.array([0.0, 300.0])
    gn = earth.gravity_n(lat, h)
    assert gn.shape == (2, 3)
    np.testing.assert_array_equal(gn[:, :2], 0.0)
    np.testing.assert_allclose(gn[:, 2], earth.gravity(lat, h), rtol=0, atol=0)
    assert np.all(gn[:, 2] > 9.7)
    assert earth.gravity_n(lat[0], h[0]).shape == (3,)


# --- rates ---------------------------------------------------------------------------

def test_rate_ie_n_closed_form():
    lat = np.radians(np.array([-60.0, 0.0, 45.0, 90.0]))
    w = earth.rate_ie_n(lat)
    np.testing.assert_allclose(w[:, 0], WGS84_OMEGA * np.cos(lat), rtol=0, atol=1e-20)
    np.testing.assert_array_equal(w[:, 1], 0.0)
    np.testing.assert_allclose(w[:, 2], -WGS84_OMEGA * np.sin(lat), rtol=0, atol=1e-20)
    # the Earth's axis [0, 0, omega] in ECEF, projected onto NED
    lon = np.array([0.1, -2.0, 3.0, 1.0])
    np.testing.assert_allclose(w, earth.mat_ne(lat, lon) @ [0.0, 0.0, WGS84_OMEGA],
                               atol=1e-20, rtol=0)


def _position_rate_fd(llh0, vel_n, dt=1e-3):
    """(dlat/dt, dlon/dt, dh/dt) of a point moving at ``vel_n`` (straight line in ECEF)."""
    r0 = earth.llh_to_ecef(llh0)
    v_e = earth.mat_ne(llh0[0], llh0[1]).T @ vel_n
    p = earth.ecef_to_llh(r0 + v_e * dt)
    m = earth.ecef_to_llh(r0 - v_e * dt)
    d = p - m
    d[1] = wrap(d[1])
    return d / (2.0 * dt)


@pytest.mark.parametrize("case", range(6))
def test_rate_en_n_vs_position_rate(case):
    rng = np.random.default_rng(RNG_SEED + case)
    llh0 = np.array([rng.uniform(-1.4, 1.4), rng.uniform(-np.pi, np.pi), rng.uniform(-100, 5000)])
    vel_n = rng.normal(0.0, 50.0, 3)
    dlat, dlon, dh = _position_rate_fd(llh0, vel_n)
    lat = llh0[0]
    expected = np.array([dlon * np.cos(lat), -dlat, -dlon * np.sin(lat)])
    got = earth.rate_en_n(lat, llh0[2], vel_n)
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-13)
    # and eq. (2): dP/dt = diag[1/(M+h), 1/((N+h) cos lat), -1] V
    m, n = earth.radii(lat)
    np.testing.assert_allclose([dlat, dlon, dh],
                               [vel_n[0] / (m + llh0[2]), vel_n[1] / ((n + llh0[2]) * np.cos(lat)),
                                -vel_n[2]], rtol=1e-6, atol=1e-13)


def test_rate_en_n_is_rotation_rate_of_ned_frame():
    """d C_n^e / dt = C_n^e [omega_en^n x] along the moving point (finite differences)."""
    llh0 = np.array([0.8, -1.2, 300.0])
    vel_n = np.array([20.0, -35.0, 3.0])
    dt = 1e-3
    r0 = earth.llh_to_ecef(llh0)
    v_e = earth.mat_ne(llh0[0], llh0[1]).T @ vel_n
    lp = earth.ecef_to_llh(r0 + v_e * dt)
    lm = earth.ecef_to_llh(r0 - v_e * dt)
    c_en_dot = (earth.mat_ne(lp[0], lp[1]).T - earth.mat_ne(lm[0], lm[1]).T) / (2 * dt)
    w_skew = earth.mat_ne(llh0[0], llh0[1]) @ c_en_dot
    w = np.array([w_skew[2, 1], w_skew[0, 2], w_skew[1, 0]])
    np.testing.assert_allclose(w_skew, -w_skew.T, atol=1e-12, rtol=0)
    np.testing.assert_allclose(earth.rate_en_n(llh0[0], llh0[2], vel_n), w, rtol=1e-6)


# --- ECEF <-> LLH ----------------------------------------------------------------------

def test_ecef_known_points():
    np.testing.assert_allclose(earth.llh_to_ecef([0.0, 0.0, 0.0]), [WGS84_A, 0.0, 0.0],
                               atol=1e-9, rtol=0)
    np.testing.assert_allclose(earth.llh_to_ecef([0.0, np.pi / 2, 100.0]),
                               [0.0, WGS84_A + 100.0, 0.0], atol=1e-8, rtol=0)
    np.testing.assert_allclose(earth.llh_to_ecef([np.pi / 2, 0.7, 0.0]), [0.0, 0.0, WGS84_B],
                               atol=1e-3, rtol=0)
    np.testing.assert_allclose(earth.llh_to_ecef([-np.pi / 2, 0.0, 50.0]),
                               [0.0, 0.0, -WGS84_B - 50.0], atol=1e-3, rtol=0)
    np.testing.assert_allclose(earth.ecef_to_llh([WGS84_A, 0.0, 0.0]), [0.0, 0.0, 0.0],
                               atol=1e-9, rtol=0)
    pole = earth.ecef_to_llh([0.0, 0.0, earth.B + 10.0])
    assert pole[0] == pytest.approx(np.pi / 2, abs=1e-15)
    assert pole[2] == pytest.approx(10.0, abs=1e-8)
    south = earth.ecef_to_llh([0.0, 0.0, -earth.B])
    assert south[0] == pytest.approx(-np.pi / 2, abs=1e-15)
    assert south[2] == pytest.approx(0.0, abs=1e-8)


def test_llh_ecef_round_trip():
    rng = np.random.default_rng(RNG_SEED)
    llh = random_llh(rng, 5000)
    r = earth.llh_to_ecef(llh)
    back = earth.ecef_to_llh(r)
    assert np.all(np.abs(back[:, 1]) <= np.pi)
    np.testing.assert_allclose(back[:, 0], llh[:, 0], rtol=0, atol=1e-13)
    np.testing.assert_allclose(wrap(back[:, 1] - llh[:, 1]), 0.0, atol=1e-13, rtol=0)
    np.testing.assert_allclose(back[:, 2], llh[:, 2], rtol=0, atol=1e-6)
    r2 = earth.llh_to_ecef(back)
    err = np.linalg.norm(r2 - r, axis=1) / np.linalg.norm(r, axis=1)
    assert err.max() < 1e-9


def test_ecef_to_llh_of_random_ecef_points():
    """ECEF -> LLH -> ECEF from points drawn in ECEF (shell from 6.35e6 to 6.4e6 m)."""
    rng = np.random.default_rng(RNG_SEED + 1)
    u = rng.normal(size=(3000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = u * rng.uniform(6.35e6, 6.40e6, (3000, 1))
    back = earth.llh_to_ecef(earth.ecef_to_llh(r))
    assert (np.linalg.norm(back - r, axis=1) / np.linalg.norm(r, axis=1)).max() < 1e-9
    assert np.abs(back - r).max() < 1e-6


# --- local frames --------------------------------------------------------------------

def test_mat_ne_orthonormal_and_axes():
    rng = np.random.default_rng(RNG_SEED)
    llh = random_llh(rng, 200)
    lat, lon = llh[:, 0], llh[:, 1]
    c = earth.mat_ne(lat, lon)
    assert c.shape == (lat.size, 3, 3)
    np.testing.assert_allclose(c @ np.swapaxes(c, 1, 2), np.broadcast_to(np.eye(3), c.shape),
                               atol=1e-15, rtol=0)
    np.testing.assert_allclose(np.linalg.det(c), 1.0, atol=1e-14, rtol=0)
    up_e = np.c_[np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)]
    np.testing.assert_allclose(np.einsum("nij,nj->ni", c, up_e),
                               np.broadcast_to([0.0, 0.0, -1.0], up_e.shape), atol=1e-15, rtol=0)
    # north is the direction of increasing latitude, east that of increasing longitude
    d = 1e-7
    dn = earth.llh_to_ecef(llh + [d, 0, 0]) - earth.llh_to_ecef(llh - [d, 0, 0])
    de = earth.llh_to_ecef(llh + [0, d, 0]) - earth.llh_to_ecef(llh - [0, d, 0])
    dn_n = np.einsum("nij,nj->ni", c, dn / np.linalg.norm(dn, axis=1, keepdims=True))
    de_n = np.einsum("nij,nj->ni", c, de / np.linalg.norm(de, axis=1, keepdims=True))
    np.testing.assert_allclose(dn_n, np.broadcast_to([1.0, 0.0, 0.0], dn_n.shape),
                               atol=1e-6, rtol=0)
    np.testing.assert_allclose(de_n, np.broadcast_to([0.0, 1.0, 0.0], de_n.shape),
                               atol=1e-6, rtol=0)


def _nearby(rng, llh0, n, spread_m=5000.0):
    m, nn = earth.radii(llh0[0])
    return np.c_[llh0[0] + rng.uniform(-1, 1, n) * spread_m / m,
                 llh0[1] + rng.uniform(-1, 1, n) * spread_m / (nn * np.cos(llh0[0])),
                 llh0[2] + rng.uniform(-300, 300, n)]


@pytest.mark.parametrize("llh0", [[0.7853, 0.1335, 250.0], [-0.3, np.pi - 1e-4, -20.0],
                                  [1.5, -2.0, 3000.0]])
def test_ned_and_enu_round_trips(llh0):
    """Round trips to 1e-8 m: the floating-point floor is a few ulps of an ECEF coordinate
    (one ulp of 6.4e6 m is 9.3e-10 m), every path goes through ECEF sums."""
    llh0 = np.array(llh0)
    rng = np.random.default_rng(RNG_SEED)
    llh = _nearby(rng, llh0, 300)
    ned = earth.llh_to_ned(llh, llh0)
    assert np.abs(ned[:, :2]).max() > 1000.0  # points really are km away
    back = earth.ned_to_llh(ned, llh0)
    # compare in metres through ECEF
    np.testing.assert_allclose(earth.llh_to_ecef(back), earth.llh_to_ecef(llh), rtol=0, atol=TOL_M)
    enu = earth.llh_to_enu(llh, llh0)
    np.testing.assert_array_equal(enu, np.c_[ned[:, 1], ned[:, 0], -ned[:, 2]])
    back = earth.enu_to_llh(enu, llh0)
    np.testing.assert_allclose(earth.llh_to_ecef(back), earth.llh_to_ecef(llh), rtol=0, atol=TOL_M)
    # NED -> LLH -> NED from metres
    r_n = rng.uniform(-5000, 5000, (100, 3))
    np.testing.assert_allclose(earth.llh_to_ned(earth.ned_to_llh(r_n, llh0), llh0), r_n,
                               rtol=0, atol=TOL_M)


def test_llh_to_ned_known_offsets():
    llh0 = np.array([0.8, 0.2, 100.0])
    np.testing.assert_allclose(earth.llh_to_ned(llh0, llh0), 0.0, atol=1e-12, rtol=0)
    np.testing.assert_allclose(earth.llh_to_ned(llh0 + [0, 0, 50.0], llh0), [0, 0, -50.0],
                               atol=1e-9, rtol=0)
    m, n = earth.radii(llh0[0])
    north = earth.llh_to_ned(llh0 + [10.0 / (m + 100.0), 0, 0], llh0)
    assert north[0] == pytest.approx(10.0, abs=1e-5)
    assert abs(north[1]) < 1e-9
    east = earth.llh_to_ned(llh0 + [0, 10.0 / ((n + 100.0) * np.cos(0.8)), 0], llh0)
    assert east[1] == pytest.approx(10.0, abs=1e-5)
    assert abs(east[0]) < 1e-5


def test_ned_enu_swap():
    s = earth.NED_ENU
    np.testing.assert_array_equal(s @ s, np.eye(3))
    np.testing.assert_array_equal(np.array([1.0, 2.0, 3.0]) @ s, [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(np.array([[1.0, 2.0, 3.0]]) @ s, [[2.0, 1.0, -3.0]])


def test_llh_delta_to_ned_first_order():
    rng = np.random.default_rng(RNG_SEED)
    for llh_ref in ([0.785, 0.13, 250.0], [-1.2, -3.0, 1500.0], [0.0, 1.0, -50.0]):
        llh_ref = np.array(llh_ref)
        m, n = earth.radii(llh_ref[0])
        off = rng.uniform(-10.0, 10.0, (200, 3))
        llh = np.c_[llh_ref[0] + off[:, 0] / (m + llh_ref[2]),
                    llh_ref[1] + off[:, 1] / ((n + llh_ref[2]) * np.cos(llh_ref[0])),
                    llh_ref[2] - off[:, 2]]
        delta = earth.llh_delta_to_ned(llh, llh_ref)
        # rounding floor: one ulp of a longitude near pi (4.4e-16 rad) is 3e-9 m
        np.testing.assert_allclose(delta, off, atol=TOL_M, rtol=0)
        exact = earth.llh_to_ned(llh, llh_ref)
        assert np.abs(delta - exact).max() < 1e-3
    # the longitude difference is wrapped across the antimeridian
    ref = np.array([0.5, np.pi - 1e-7, 0.0])
    d = earth.llh_delta_to_ned([0.5, -np.pi + 1e-7, 0.0], ref)
    _, n = earth.radii(0.5)
    assert d[1] == pytest.approx(2e-7 * n * np.cos(0.5), rel=1e-6)
    assert d[1] == pytest.approx(earth.llh_to_ned([0.5, -np.pi + 1e-7, 0.0], ref)[1], rel=1e-6)


# --- one point and n points ------------------------------------------------------------

def test_one_point_and_n_points_agree():
    rng = np.random.default_rng(RNG_SEED)
    llh = random_llh(rng, 20)
    vel = rng.normal(0, 20, (llh.shape[0], 3))
    llh0 = llh[0]
    r = earth.llh_to_ecef(llh)
    m, n = earth.radii(llh[:, 0])
    batch = {
        "radii_m": m, "radii_n": n,
        "gravity": earth.gravity(llh[:, 0], llh[:, 2]),
        "gravity_n": earth.gravity_n(llh[:, 0], llh[:, 2]),
        "rate_ie_n": earth.rate_ie_n(llh[:, 0]),
        "rate_en_n": earth.rate_en_n(llh[:, 0], llh[:, 2], vel),
        "llh_to_ecef": r,
        "ecef_to_llh": earth.ecef_to_llh(r),
        "mat_ne": earth.mat_ne(llh[:, 0], llh[:, 1]),
        "llh_to_ned": earth.llh_to_ned(llh, llh0),
        "ned_to_llh": earth.ned_to_llh(r - r[0], llh0),
        "llh_to_enu": earth.llh_to_enu(llh, llh0),
        "enu_to_llh": earth.enu_to_llh(r - r[0], llh0),
        "llh_delta_to_ned": earth.llh_delta_to_ned(llh, llh0),
    }
    for k in range(llh.shape[0]):
        p = llh[k]
        mk, nk = earth.radii(p[0])
        single = {
            "radii_m": mk, "radii_n": nk,
            "gravity": earth.gravity(p[0], p[2]),
            "gravity_n": earth.gravity_n(p[0], p[2]),
            "rate_ie_n": earth.rate_ie_n(p[0]),
            "rate_en_n": earth.rate_en_n(p[0], p[2], vel[k]),
            "llh_to_ecef": earth.llh_to_ecef(p),
            "ecef_to_llh": earth.ecef_to_llh(r[k]),
            "mat_ne": earth.mat_ne(p[0], p[1]),
            "llh_to_ned": earth.llh_to_ned(p, llh0),
            "ned_to_llh": earth.ned_to_llh(r[k] - r[0], llh0),
            "llh_to_enu": earth.llh_to_enu(p, llh0),
            "enu_to_llh": earth.enu_to_llh(r[k] - r[0], llh0),
            "llh_delta_to_ned": earth.llh_delta_to_ned(p, llh0),
        }
        for name, value in single.items():
            assert np.shape(value) == np.shape(batch[name])[1:], name
            # the same numbers, up to the rounding of a differently ordered product
            np.testing.assert_allclose(value, batch[name][k], rtol=1e-13,
                                       atol=1e-13 * np.abs(batch[name]).max(), err_msg=name)


def test_one_point_takes_the_scalar_form_and_gets_the_array_forms_numbers_exactly():
    # the Earth rate, the transport rate and the curvilinear difference of one point are
    # computed in Python floats (the measurement models at every fix): the numbers of the
    # array form bit for bit, the longitude wrapped across the antimeridian alike
    rng = np.random.default_rng(RNG_SEED)
    llh = random_llh(rng, 300)
    ref = llh + rng.normal(size=llh.shape) * [1e-5, 1e-5, 10.0]
    ref[:3, 1] = [np.pi - 1e-9, -np.pi + 1e-9, np.pi]
    llh[:3, 1] = [-np.pi + 1e-9, np.pi - 1e-9, -np.pi]
    vel = rng.normal(0, 20, llh.shape)
    lat, h = llh[:, 0], llh[:, 2]
    many = {"rate_ie_n": earth.rate_ie_n(lat), "rate_en_n": earth.rate_en_n(lat, h, vel),
            "llh_delta_to_ned": earth.llh_delta_to_ned(llh, ref)}
    for k in range(llh.shape[0]):
        for one, kind in ((lambda p, r, v: earth.rate_ie_n(p[0]), "rate_ie_n"),
                          (lambda p, r, v: earth.rate_en_n(p[0], p[2], v), "rate_en_n"),
                          (lambda p, r, v: earth.llh_delta_to_ned(p, r), "llh_delta_to_ned")):
            for args in ((llh[k], ref[k], vel[k]),
                         (llh[k].tolist(), ref[k].tolist(), vel[k].tolist())):
                np.testing.assert_array_equal(one(*args), many[kind][k], err_msg=kind)
