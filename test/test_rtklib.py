"""RTKLIB .pos reader: closed-form covariances, round trips (llh, xyz, week/tow), errors, walk file."""
from pathlib import Path

import numpy as np
import pytest

from ins_gnss_fusion.core.earth import llh_to_ecef, mat_ne
from ins_gnss_fusion.data.rtklib import GPS_EPOCH_UNIX, cov_from_signed_sqrt, parse_pos, read_pos

WALK = Path(__file__).resolve().parents[1] / "bags" / "walk_0827" / "gnss_1730_sf.pos"
LLH_HEADER = ("%  GPST                  latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m)"
              "   sde(m)   sdu(m)  sdne(m)  sdeu(m)  sdun(m) age(s)  ratio    vn(m/s)    ve(m/s)"
              "    vu(m/s)      sdvn     sdve     sdvu    sdvne    sdveu    sdvun")


def signed_sqrt(c):
    return np.sign(c) * np.sqrt(np.abs(c))


def test_signed_sqrt_cross_terms_closed_form():
    sd = np.array([[0.3, 0.2, 0.5]])
    cross = signed_sqrt(np.array([[0.01, -0.004, 0.02]]))    # ne, eu, un of ENU (e, n, u)
    cov = cov_from_signed_sqrt(sd, cross, ((1, 0), (0, 2), (2, 1)))[0]
    assert cov[0, 0] == pytest.approx(0.09) and cov[2, 2] == pytest.approx(0.25)
    assert cov[1, 0] == cov[0, 1] == pytest.approx(0.01)
    assert cov[0, 2] == cov[2, 0] == pytest.approx(-0.004)
    assert cov[2, 1] == cov[1, 2] == pytest.approx(0.02)


def llh_line(date, lat, lon, h, q, sd_neu, c_ne, c_eu, c_un, vel_neu=None, sdv=None):
    cells = [date, f"{lat:.9f}", f"{lon:.9f}", f"{h:.4f}", str(q), "12",
             *(f"{s:.4f}" for s in sd_neu),
             *(f"{signed_sqrt(c):.6f}" for c in (c_ne, c_eu, c_un)), "1.00", "3.2"]
    if vel_neu is not None:
        cells += [f"{v:.5f}" for v in vel_neu] + [f"{s:.5f}" for s in sdv] + ["0", "0", "0"]
    return " ".join(cells)


def test_llh_round_trip_time_covariance_and_up_velocity():
    lines = ["% program   : RTKLIB ver.demo5", LLH_HEADER,
             llh_line("2025/08/28 17:30:39.749", 40.1, -105.2, 1601.4, 1, (0.02, 0.03, 0.05),
                      1e-4, -2e-4, 3e-4, vel_neu=(1.0, 2.0, 0.5), sdv=(0.1, 0.2, 0.3)),
             llh_line("2025/08/28 17:30:39.999", -33.5, 151.25, -12.0, 2, (0.1, 0.1, 0.2),
                      0.0, 0.0, 0.0, vel_neu=(-1.0, 0.0, -0.25), sdv=(0.1, 0.1, 0.1))]
    sol = parse_pos(lines)
    assert sol.time_system == "GPST" and len(sol) == 2
    assert sol.t[0] == pytest.approx(1756402239.749, abs=1e-6)     # the NOTICE's count
    assert sol.t[1] - sol.t[0] == pytest.approx(0.25, abs=1e-9)
    np.testing.assert_allclose(np.degrees(sol.llh[:, :2]), [[40.1, -105.2], [-33.5, 151.25]],
                               atol=1e-9)
    np.testing.assert_allclose(sol.llh[:, 2], [1601.4, -12.0])
    assert list(sol.quality) == [1, 2] and list(sol.num_sats) == [12, 12]
    cov = sol.cov_ned[0]
    np.testing.assert_allclose(np.diag(cov), [0.02 ** 2, 0.03 ** 2, 0.05 ** 2], rtol=1e-6)
    assert cov[0, 1] == pytest.approx(1e-4, rel=1e-4)          # ne
    assert cov[1, 2] == pytest.approx(2e-4, rel=1e-4)          # ed = -eu
    assert cov[0, 2] == pytest.approx(-3e-4, rel=1e-4)         # nd = -un
    np.testing.assert_allclose(cov, cov.T)
    np.testing.assert_allclose(sol.vel_ned, [[1.0, 2.0, -0.5], [-1.0, 0.0, 0.25]])   # vu is up
    np.testing.assert_allclose(np.diag(sol.vel_cov_ned[0]), [0.01, 0.04, 0.09], rtol=1e-6)
    assert sol.age[0] == 1.0 and sol.ratio[0] == pytest.approx(3.2)


def test_xyz_output_week_tow_matches_llh():
    llh = np.array([np.radians(40.0966916), np.radians(-105.1471665), 1601.435])
    r_e = llh_to_ecef(llh)
    cov_e = np.array([[4e-4, 1e-4, -5e-5], [1e-4, 9e-4, 2e-4], [-5e-5, 2e-4, 1.6e-3]])
    vel_e = np.array([0.3, -1.2, 0.7])
    week, tow = 2381, 322239.749
    header = ("%  GPST          x-ecef(m)      y-ecef(m)      z-ecef(m)   Q  ns   sdx(m)   sdy(m)"
              "   sdz(m)  sdxy(m)  sdyz(m)  sdzx(m) age(s)  ratio   vx(m/s)   vy(m/s)   vz(m/s)"
              "      sdvx     sdvy     sdvz    sdvxy    sdvyz    sdvzx")
    cells = [str(week), f"{tow:.3f}", *(f"{x:.4f}" for x in r_e), "1", "20",
             *(f"{np.sqrt(cov_e[i, i]):.6f}" for i in range(3)),
             *(f"{signed_sqrt(cov_e[i, j]):.6f}" for i, j in ((0, 1), (1, 2), (2, 0))),
             "0.0", "0.0", *(f"{v:.5f}" for v in vel_e), "0.1", "0.1", "0.1", "0", "0", "0"]
    sol = parse_pos([header, " ".join(cells)])
    assert sol.t[0] == pytest.approx(GPS_EPOCH_UNIX + week * 604800 + tow, abs=1e-6)
    np.testing.assert_allclose(sol.llh[0, :2], llh[:2], atol=1e-10)
    assert sol.llh[0, 2] == pytest.approx(llh[2], abs=1e-3)
    c = mat_ne(llh[0], llh[1])
    np.testing.assert_allclose(sol.cov_ned[0], c @ cov_e @ c.T, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(sol.vel_ned[0], c @ vel_e, atol=1e-5)
    np.testing.assert_allclose(sol.vel_cov_ned[0], 0.01 * np.eye(3), atol=1e-9)


def test_dms_latitude_and_no_velocity():
    header = "%  UTC                   latitude(d'\")   longitude(d'\")  height(m)   Q  ns   sdn(m)" \
             "   sde(m)   sdu(m)  sdne(m)  sdeu(m)  sdun(m) age(s)  ratio"
    row = "2025/08/28 17:30:21.749  40 05 48.08976 -105 08 49.79940 1601.4350 5 9 1.0 1.0 2.0 " \
          "0 0 0 0.00 0.0"
    sol = parse_pos([header, row])
    assert sol.time_system == "UTC" and sol.vel_ned is None and sol.vel_cov_ned is None
    assert np.degrees(sol.llh[0, 0]) == pytest.approx(40 + 5 / 60 + 48.08976 / 3600, abs=1e-12)
    assert np.degrees(sol.llh[0, 1]) == pytest.approx(-(105 + 8 / 60 + 49.7994 / 3600), abs=1e-12)


@pytest.mark.parametrize("bad, message", [
    ("2025/08/28 17:30:39.749 40.1 -105.2 1601.4 1 25 0.01 0.01 x 0 0 0 0 0 0 0 0 0 0 0 0 0 0",
     r"<pos>:2: column 10 \(sdu\)"),
    ("2025/08/28 17:30:39.749 40.1 -105.2 1601.4 1 25", r"<pos>:2: 7 fields, the header names 24"),
    ("2025/13/28 17:30:39.749 40.1 -105.2 1601.4 1 25 0.01 0.01 0.01 0 0 0 0 0 0 0 0 0 0 0 0 0 0",
     r"<pos>:2: columns 1-2 \(time\)"),
])
def test_malformed_rows_name_line_and_column(bad, message):
    with pytest.raises(ValueError, match=message):
        parse_pos([LLH_HEADER, bad])


def test_missing_header_and_baseline_refused():
    with pytest.raises(ValueError, match="<pos>:1: data before the column header"):
        parse_pos(["2025/08/28 17:30:39.749 40.1 -105.2 1601.4 1 25"])
    with pytest.raises(ValueError, match="baseline"):
        parse_pos(["%  GPST  e-baseline(m) n-baseline(m) u-baseline(m) Q ns"])


def test_walk_file_figures():
    sol = read_pos(WALK)
    assert len(sol) == 536 and sol.time_system == "GPST"
    assert sol.t[0] == pytest.approx(1756402239.749, abs=1e-6)
    assert sol.t[-1] == pytest.approx(1756402373.499, abs=1e-6)
    np.testing.assert_allclose(np.diff(sol.t), 0.25, atol=1e-6)              # 4 Hz, no gaps
    assert np.count_nonzero(sol.quality == 1) == 349
    assert np.count_nonzero(sol.quality == 2) == 187
    sd = np.sqrt(np.einsum("nii->ni", sol.cov_ned))
    # stated sigmas: 1.0-1.1 cm horizontal, 1.0-2.6 cm vertical, float as small as fixed
    assert 0.0098 < sd[:, :2].min() and sd[:, :2].max() < 0.0114
    assert 0.0099 < sd[:, 2].min() and sd[:, 2].max() < 0.027
    assert np.all(sol.cov_ned[:, 0, 1] == 0.0) and np.all(sol.vel_cov_ned[:, 0, 2] == 0.0)
    speed = np.hypot(sol.vel_ned[:, 0], sol.vel_ned[:, 1])
    assert 1.0 < np.median(speed) < 1.4 and speed.max() < 2.0               # a walk
    assert np.all(np.abs(sol.vel_ned[:, 2]) < 0.5)
    assert np.degrees(sol.llh[0, 0]) == pytest.approx(40.0966916, abs=1e-7)
    assert sol.llh[0, 2] == pytest.approx(1601.435, abs=1e-3)
