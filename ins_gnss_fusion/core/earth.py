"""WGS-84 Earth model: radii, normal gravity, Earth/transport rates, coordinates.

All functions take one point or n points alike (latitude arrays of shape ``(n,)``, vectors
``(n, 3)``); see the package docstring for frames and units.

Gravity
-------
``gravity(lat, h)`` is the paper's formula
``g = g0 (1 + a1 sin^2 phi + a2 sin^4 phi) + h (a3 + a4 sin^2 phi) + a5 h^2``
with the usual constants (Titterton and Weston, eq. 3.89 family; Somigliana's closed form
expanded to fourth order with the WGS-84 free-air gradient). These constants give *normal
gravity*: the gravitational attraction of the ellipsoid **plus** the centrifugal acceleration
of the Earth's rotation. It is therefore the paper's ``gbar^n = g^n - C_e^n Omega_ie^e
Omega_ie^e r^e`` as a whole, and the mechanization uses it directly without subtracting the
centrifugal term a second time. Its direction is taken along the local down axis (the
deflection of the normal-gravity vector from the ellipsoid normal above the surface is below
1e-8 rad at car heights and is neglected).
"""
import numpy as np

from .attitude import cross3

#: semi-major axis (m)
A = 6378137.0
#: flattening
F = 1.0 / 298.257223563
#: first eccentricity squared
E2 = F * (2.0 - F)
#: semi-minor axis (m)
B = A * (1.0 - F)
#: Earth rotation rate (rad/s)
OMEGA_IE = 7.292115e-5
#: gravitational constant GM (m^3/s^2)
GM = 3.986004418e14

# Normal gravity polynomial (m/s^2, 1/s^2 and 1/(m s^2)).
G0 = 9.7803267714
G_A1 = 0.0052790414
G_A2 = 0.0000232718
G_A3 = -3.087691089e-6
G_A4 = 4.397731e-9
G_A5 = 7.21e-13


def radii(lat):
    """Meridian (M) and prime-vertical (N) radii of curvature (m) at latitude ``lat``.

    ``lat`` in rad.
    """
    s2 = np.sin(lat) ** 2
    w = 1.0 - E2 * s2
    sw = np.sqrt(w)
    n = A / sw
    m = A * (1.0 - E2) / (w * sw)
    return m, n


def gravity(lat, h):
    """Normal gravity magnitude (m/s^2, positive down) at ``lat``, height ``h``.

    Latitude ``lat`` in rad, ``h`` in m. Includes the centrifugal term (see the module docstring).
    """
    s2 = np.sin(lat) ** 2
    return G0 * (1.0 + G_A1 * s2 + G_A2 * s2 * s2) + h * (G_A3 + G_A4 * s2) + G_A5 * h * h


def gravity_n(lat, h):
    """Normal gravity vector in NED (m/s^2): ``[0, 0, gravity(lat, h)]``.

    Shape ``(3,)`` or ``(n, 3)``.
    """
    g = np.asarray(gravity(lat, h), dtype=float)
    out = np.zeros(g.shape + (3,))
    out[..., 2] = g
    return out


def _earth_rate(lat):
    return OMEGA_IE * np.cos(lat), 0.0, -OMEGA_IE * np.sin(lat)


def rate_ie_n(lat):
    """Earth rate omega_ie^n in NED (rad/s)."""
    lat = np.asarray(lat, dtype=float)
    if lat.ndim == 0:
        # one point (the measurement models, at every GNSS fix): one array of the entries
        return np.array(_earth_rate(float(lat)))
    out = np.empty(lat.shape + (3,))
    out[..., 0], out[..., 1], out[..., 2] = _earth_rate(lat)
    return out


def _transport_rate(lat, h, vn, ve):
    m, n = radii(lat)
    return ve / (n + h), -vn / (m + h), -ve * np.tan(lat) / (n + h)


def rate_en_n(lat, h, vel_n):
    """Transport rate omega_en^n in NED (rad/s) of a point moving at ``vel_n``.

    The point is at ``lat``, ``h``.
    """
    lat = np.asarray(lat, dtype=float)
    vel_n = np.asarray(vel_n, dtype=float)
    if lat.ndim == 0 and vel_n.ndim == 1 and np.ndim(h) == 0:
        # one point (as rate_ie_n)
        vn, ve, _ = vel_n.tolist()
        return np.array(_transport_rate(float(lat), float(h), vn, ve))
    out = np.empty(np.broadcast_shapes(lat.shape + (3,), vel_n.shape))
    out[..., 0], out[..., 1], out[..., 2] = _transport_rate(lat, h, vel_n[..., 0], vel_n[..., 1])
    return out


def kinematic_acceleration(f_n, llh, vel_n):
    """NED acceleration ``dv/dt`` (m/s^2) of a point at ``llh`` moving at ``vel_n``.

    Its specific force is ``f_n`` (NED): ``f + g - (2 omega_ie + omega_en) x v``, eq. (1).
    """
    lat, h = float(llh[0]), float(llh[2])
    coriolis = 2.0 * rate_ie_n(lat) + rate_en_n(lat, h, vel_n)
    return np.asarray(f_n, dtype=float) + gravity_n(lat, h) - cross3(coriolis, vel_n)


def llh_to_ecef(llh):
    """Geodetic ``[lat, lon, h]`` (rad, rad, m), ``(3,)`` or ``(n, 3)``, to ECEF (m)."""
    llh = np.asarray(llh, dtype=float)
    lat, lon, h = llh[..., 0], llh[..., 1], llh[..., 2]
    _, n = radii(lat)
    cl = np.cos(lat)
    out = np.empty(llh.shape)
    out[..., 0] = (n + h) * cl * np.cos(lon)
    out[..., 1] = (n + h) * cl * np.sin(lon)
    out[..., 2] = (n * (1.0 - E2) + h) * np.sin(lat)
    return out


def ecef_to_llh(r_e):
    """ECEF (m), ``(3,)`` or ``(n, 3)``, to geodetic ``[lat, lon, h]``.

    Bowring's initial guess refined by Newton-like fixed-point iterations; accurate to
    well below 1e-12 rad and 1e-6 m for any terrestrial or orbital point.
    """
    r_e = np.asarray(r_e, dtype=float)
    x, y, z = r_e[..., 0], r_e[..., 1], r_e[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    # Bowring's initial guess
    theta = np.arctan2(z * A, p * B)
    ep2 = E2 / (1.0 - E2)
    lat = np.arctan2(z + ep2 * B * np.sin(theta) ** 3, p - E2 * A * np.cos(theta) ** 3)
    for _ in range(3):
        _, n = radii(lat)
        h = np.where(np.abs(np.cos(lat)) > 1e-9, p / np.maximum(np.abs(np.cos(lat)), 1e-300) - n,
                     np.abs(z) - n * (1.0 - E2))
        lat = np.arctan2(z, p * (1.0 - E2 * n / (n + h)))
    _, n = radii(lat)
    cl, sl = np.cos(lat), np.sin(lat)
    h = p * cl + z * sl - A * A / n
    out = np.empty(r_e.shape)
    out[..., 0], out[..., 1], out[..., 2] = lat, lon, h
    return out


def mat_ne(lat, lon):
    """C_e^n: projects ECEF vectors onto NED at ``lat``, ``lon``.

    Shape ``(3, 3)`` or ``(n, 3, 3)``.
    """
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    out = np.empty(np.broadcast_shapes(lat.shape, lon.shape) + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2] = -sl * co, -sl * so, cl
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2] = -so, co, 0.0
    out[..., 2, 0], out[..., 2, 1], out[..., 2, 2] = -cl * co, -cl * so, -sl
    return out


def llh_to_ned(llh, llh0):
    """Local NED coordinates (m) of ``llh`` on the tangent plane at the datum ``llh0``.

    ``llh0`` is one point, ``(3,)``.
    """
    llh0 = np.asarray(llh0, dtype=float)
    d = llh_to_ecef(llh) - llh_to_ecef(llh0)
    return d @ mat_ne(llh0[0], llh0[1]).T


def ned_to_llh(r_n, llh0):
    """Inverse of :func:`llh_to_ned`."""
    llh0 = np.asarray(llh0, dtype=float)
    r_e = np.asarray(r_n, dtype=float) @ mat_ne(llh0[0], llh0[1]) + llh_to_ecef(llh0)
    return ecef_to_llh(r_e)


#: NED <-> ENU axis swap (its own inverse): ``vec_enu = vec_ned @ NED_ENU``.
NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def llh_to_enu(llh, llh0):
    """Local ENU coordinates (m) of ``llh`` on the tangent plane at the datum ``llh0``."""
    return llh_to_ned(llh, llh0) @ NED_ENU


def enu_to_llh(r_enu, llh0):
    """Inverse of :func:`llh_to_enu`."""
    return ned_to_llh(np.asarray(r_enu, dtype=float) @ NED_ENU, llh0)


def _ned_of_delta(d_lat, d_lon, d_h, lat_ref, h_ref):
    """``[(M+h) dlat, (N+h) cos(lat) dlon, -dh]`` at ``lat_ref``, ``h_ref``.

    The longitude difference is wrapped (floats or arrays alike).
    """
    m, n = radii(lat_ref)
    d_lon = (d_lon + np.pi) % (2.0 * np.pi) - np.pi
    return d_lat * (m + h_ref), d_lon * (n + h_ref) * np.cos(lat_ref), -d_h


def llh_delta_to_ned(llh, llh_ref):
    """Curvilinear difference ``llh - llh_ref`` expressed in metres north, east, down.

    The small-difference map used by the filter: ``[(M+h) dlat, (N+h) cos(lat) dlon, -dh]``
    with the radii at ``llh_ref``. Exact to first order; for the metre-level differences
    of GNSS innovations the second-order error is below 1e-6 m.
    """
    llh = np.asarray(llh, dtype=float)
    llh_ref = np.asarray(llh_ref, dtype=float)
    if llh.ndim == 1 and llh_ref.ndim == 1:
        # one point (the innovation of each GNSS fix): floats, one array at the end
        (lat, lon, h), (lat_r, lon_r, h_r) = llh.tolist(), llh_ref.tolist()
        return np.array(_ned_of_delta(lat - lat_r, lon - lon_r, h - h_r, lat_r, h_r))
    d = llh - llh_ref
    out = np.empty(np.broadcast_shapes(llh.shape, llh_ref.shape))
    out[..., 0], out[..., 1], out[..., 2] = _ned_of_delta(d[..., 0], d[..., 1], d[..., 2],
                                                          llh_ref[..., 0], llh_ref[..., 2])
    return out
