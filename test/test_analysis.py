"""Tests of the analysis layer: outage schedules, solution files, metrics, figures, report."""
import json
import re
from pathlib import Path

import numpy as np
import pytest

from ins_gnss_fusion.analysis import metrics as M
from ins_gnss_fusion.analysis import report, solution_io
from ins_gnss_fusion.analysis.solution_io import COLUMNS, read_solution, write_solution
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.data.outages import OutageSchedule, load_outages
from ins_gnss_fusion.data.turin import GnssData, Reference

ROOT = Path(__file__).resolve().parents[1]
PAPER_YAML = ROOT / "config" / "outages_paper.yaml"
PAPER_SUMMARY = Path("/work/shared/docs/paper_summary.md")

LAT0, LON0, H0 = np.radians(45.06), np.radians(7.66), 250.0


# --------------------------------------------------------------------------------------
# helpers: a small synthetic drive
# --------------------------------------------------------------------------------------

def make_reference(duration=300.0, t0=1000.0):
    """A 1 Hz reference on a circle of 200 m radius at 10 m/s, heading along the track."""
    t = t0 + np.arange(0.0, duration + 0.5, 1.0)
    w = 10.0 / 200.0
    ang = w * (t - t0)
    enu = np.column_stack((200.0 * np.sin(ang), 200.0 * (1 - np.cos(ang)), np.zeros(t.size)))
    llh = earth.enu_to_llh(enu, np.array([LAT0, LON0, H0]))
    vel_n = np.column_stack((10.0 * np.sin(ang), 10.0 * np.cos(ang), np.zeros(t.size)))
    yaw = M._wrap_rad(np.pi / 2 - ang)  # heading of the velocity, from north
    return Reference(t=t, lat=llh[:, 0], lon=llh[:, 1], h=llh[:, 2], vel_n=vel_n,
                     roll=np.full(t.size, 0.01), pitch=np.full(t.size, -0.02), yaw=yaw)


def solution_from_reference(ref, rate=10.0, dh=0.0):
    """A solution on the reference itself (sampled at ``rate``), height offset ``dh``."""
    t = np.arange(ref.t[0], ref.t[-1] + 1e-9, 1.0 / rate)
    sol = {"t": t}
    for c in ("lat", "lon", "h", "roll", "pitch"):
        sol[c] = np.interp(t, ref.t, getattr(ref, c))
    sol["h"] = sol["h"] + dh
    sol["yaw"] = M._wrap_rad(np.interp(t, ref.t, np.unwrap(ref.yaw)))
    for j, c in enumerate(("vn", "ve", "vd")):
        sol[c] = np.interp(t, ref.t, ref.vel_n[:, j])
    for c in ("bgx", "bgy", "bgz"):
        sol[c] = np.full(t.size, np.radians(10.0) / 3600.0)  # 10 deg/h
    for c in ("bax", "bay", "baz"):
        sol[c] = np.full(t.size, 2e-3 * M.G_STANDARD)  # 2 mg
    for c in solution_io.STD_COLUMNS:
        sol[c] = np.full(t.size, 1.0 if c in ("lat_std", "lon_std", "h_std") else 0.05)
    sol["gnss_on"] = np.ones(t.size, dtype=int)
    return sol


def errors_from_series(t, series):
    """An errors dict with every parameter set (zeros unless given)."""
    e = {"t": np.asarray(t, dtype=float), "gnss_on": np.ones(len(t), dtype=np.int8)}
    for key in ("lat", "lon", "h", "north", "east", "down", "horizontal", "e_xyz", "vn", "ve",
                "vd", "roll", "pitch", "yaw"):
        e[key] = np.asarray(series.get(key, np.zeros(len(t))), dtype=float)
    return e


# --------------------------------------------------------------------------------------
# the outage table
# --------------------------------------------------------------------------------------

def rms_of_ramp(slope, t_off):
    """RMS of e = slope * k over the 1 Hz samples k = 0 .. t_off: sqrt(T (2T + 1) / 6)."""
    return slope * np.sqrt(t_off * (2 * t_off + 1) / 6.0)


def test_outage_table_linear_growth_closed_form():
    t = np.arange(0.0, 400.0, 1.0)
    starts = [100.0, 250.0]
    slopes = [1.0, 3.0]
    e = np.zeros(t.size)
    for s, k in zip(starts, slopes):
        m = (t >= s) & (t <= s + 60.0)
        e[m] = k * (t[m] - s)
    errors = errors_from_series(t, {"e_xyz": e, "lat": np.full(t.size, 2e-7)})
    table = M.outage_table(errors, starts)
    # by hand for T_OFF = 10: e = 0, 1, ..., 10 -> sum k^2 = 385 over 11 samples
    assert table["rmse"]["E_XYZ"][0, 0] == pytest.approx(np.sqrt(385.0 / 11.0), rel=1e-12)
    assert np.sqrt(385.0 / 11.0) == pytest.approx(rms_of_ramp(1.0, 10.0))
    for j, off in enumerate(M.PAPER_T_OFFS):
        assert table["n_samples"][0, j] == off + 1
        for i, k in enumerate(slopes):
            assert table["rmse"]["E_XYZ"][i, j] == pytest.approx(rms_of_ramp(k, off), rel=1e-12)
        assert table["a"]["E_XYZ"][j] == pytest.approx(2.0 * rms_of_ramp(1.0, off), rel=1e-12)
        assert table["a"]["phi"][j] == pytest.approx(2e-7, rel=1e-12)
        assert table["a"]["yaw"][j] == 0.0
    assert table["params"] == M.PARAMS
    assert set(table["a"]) == set(M.PARAMS)


def test_outage_table_window_is_inclusive_and_outage_past_the_data_is_skipped():
    t = np.arange(0.0, 100.0, 1.0)
    e = np.where(t == 20.0, 10.0, 0.0)  # one spike exactly at start + 10
    errors = errors_from_series(t, {"h": e})
    table = M.outage_table(errors, [10.0, 500.0], t_offs=(9.0, 10.0))
    assert table["rmse"]["h"][0, 0] == 0.0          # t <= start + 9 excludes the spike
    assert table["rmse"]["h"][0, 1] == pytest.approx(10.0 / np.sqrt(11.0))
    assert np.all(np.isnan(table["rmse"]["h"][1]))  # no sample for the second outage
    assert list(table["n_outages_used"]) == [1, 1]
    assert table["a"]["h"][1] == pytest.approx(10.0 / np.sqrt(11.0))


def test_paper_table_values():
    assert M.PAPER_T_OFFS == (10.0, 20.0, 30.0, 40.0, 50.0, 60.0)
    assert tuple(M.PAPER_TABLE) == M.PARAMS
    assert M.PAPER_TABLE["E_XYZ"] == (3.01, 5.67, 8.82, 12.74, 17.71, 24.02)
    assert M.PAPER_TABLE["lambda"] == (4.8e-7, 1.0e-6, 1.8e-6, 2.6e-6, 3.7e-6, 4.9e-6)
    assert M.PAPER_TABLE["phi"][0] == 2.0e-7 and M.PAPER_TABLE["phi"][-1] == 2.0e-6
    assert M.PAPER_TABLE["h"] == (2.00, 2.40, 2.60, 2.68, 2.74, 2.86)
    assert M.PAPER_TABLE["v_D"][-1] == 0.044
    assert M.PAPER_TABLE["yaw"] == (1.613, 1.670, 1.720, 1.777, 1.840, 1.898)
    assert M.PAPER_TABLE_TEXT["lambda"][1] == "10e-7"


def test_paper_table_matches_the_paper_summary():
    if not PAPER_SUMMARY.exists():
        pytest.skip("docs/paper_summary.md not available here")
    names = {"phi, rad": "phi", "lambda, rad": "lambda", "h, m": "h", "E_XYZ, m": "E_XYZ",
             "v_N, m/s": "v_N", "v_E, m/s": "v_E", "v_D, m/s": "v_D", "roll, deg": "roll",
             "pitch, deg": "pitch", "yaw, deg": "yaw"}
    found = {}
    for line in PAPER_SUMMARY.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells and cells[0] in names:
            found[names[cells[0]]] = tuple(cells[1:])
    assert found == M.PAPER_TABLE_TEXT


# --------------------------------------------------------------------------------------
# errors against the reference
# --------------------------------------------------------------------------------------

def test_e_xyz_of_a_known_ecef_offset():
    ref = make_reference(60.0)
    offset = np.array([2.0, -3.0, 6.0])  # |offset| = 7 m
    sol = solution_from_reference(ref, rate=1.0)
    llh = earth.ecef_to_llh(earth.llh_to_ecef(np.column_stack((sol["lat"], sol["lon"],
                                                                sol["h"]))) + offset)
    sol["lat"], sol["lon"], sol["h"] = llh[:, 0], llh[:, 1], llh[:, 2]
    err = M.solution_errors(sol, ref)
    np.testing.assert_allclose(err["e_xyz"], 7.0, atol=1e-6)


def test_height_offset_and_horizontal_offset_errors():
    ref = make_reference(60.0)
    sol = solution_from_reference(ref, dh=1.5)
    err = M.solution_errors(sol, ref)
    assert err["t"].size == ref.t.size
    np.testing.assert_allclose(err["h"], 1.5, atol=1e-9)
    np.testing.assert_allclose(err["down"], -1.5, atol=1e-9)
    np.testing.assert_allclose(err["e_xyz"], 1.5, atol=1e-6)
    # 3 m north, 4 m east: horizontal 5 m
    ned = np.tile([3.0, 4.0, 0.0], (sol["t"].size, 1))
    llh = np.column_stack((sol["lat"], sol["lon"], sol["h"] - 1.5))
    m, n = earth.radii(llh[:, 0])
    sol["lat"] = llh[:, 0] + ned[:, 0] / (m + llh[:, 2])
    sol["lon"] = llh[:, 1] + ned[:, 1] / ((n + llh[:, 2]) * np.cos(llh[:, 0]))
    sol["h"] = llh[:, 2]
    err = M.solution_errors(sol, ref)
    np.testing.assert_allclose(err["north"], 3.0, atol=1e-3)
    np.testing.assert_allclose(err["east"], 4.0, atol=1e-3)
    np.testing.assert_allclose(err["horizontal"], 5.0, atol=1e-3)
    np.testing.assert_allclose(err["e_xyz"], 5.0, atol=1e-3)
    stats = M.gnss_on_stats(err)
    assert stats["gnss_on"]["horizontal_rms_m"] == pytest.approx(5.0, abs=1e-3)
    assert stats["gnss_on"]["vertical_rms_m"] == pytest.approx(0.0, abs=1e-6)


def test_yaw_error_is_wrapped_and_solution_yaw_unwrapped_before_interpolation():
    t_ref = np.array([0.0, 1.0, 2.0])
    ref = {"t": t_ref, "lat": np.full(3, LAT0), "lon": np.full(3, LON0), "h": np.full(3, H0),
           "vel_n": np.zeros((3, 3)), "roll": np.zeros(3), "pitch": np.zeros(3),
           "yaw": np.radians([179.0, 180.0, -179.0])}
    # solution at 0, 0.5, ..., 2 crossing +-180 deg between 0.5 and 1.5
    t = np.arange(0.0, 2.01, 0.5)
    yaw_deg = np.array([-179.0, 179.5, 180.0, -179.5, -178.0])  # first sample 2 deg off
    sol = {"t": t, "lat": np.full(5, LAT0), "lon": np.full(5, LON0), "h": np.full(5, H0),
           "vn": np.zeros(5), "ve": np.zeros(5), "vd": np.zeros(5), "roll": np.zeros(5),
           "pitch": np.zeros(5), "yaw": np.radians(yaw_deg)}
    err = M.solution_errors(sol, ref)
    np.testing.assert_allclose(err["yaw"], [2.0, 0.0, 1.0], atol=1e-9)
    assert M.wrap_deg(190.0) == pytest.approx(-170.0)
    assert M.wrap_deg(-180.0) == pytest.approx(180.0)


def test_gnss_on_at_reference_epochs_needs_both_neighbours_on():
    ref = make_reference(20.0)
    sol = solution_from_reference(ref, rate=10.0)
    t = sol["t"]
    sol["gnss_on"] = ((t < ref.t[5] + 0.05) | (t > ref.t[10] + 0.05)).astype(int)
    err = M.solution_errors(sol, ref)
    assert list(err["gnss_on"][:6]) == [1] * 6
    assert list(err["gnss_on"][6:11]) == [0] * 5
    assert err["gnss_on"][11] == 1


def test_gnss_errors_lever_arm_and_offset():
    ref = make_reference(100.0)
    larm = np.array([0.0, 0.0, -0.219])
    # the antenna sits 0.219 m above the IMU (roll, pitch small) plus a 2 m height bias
    tg = np.arange(ref.t[0], ref.t[-1] + 1e-9, 0.2) + 0.005
    tg = tg[tg <= ref.t[-1]]
    lat = np.interp(tg, ref.t, ref.lat)
    lon = np.interp(tg, ref.t, ref.lon)
    h = np.interp(tg, ref.t, ref.h)
    vel = np.column_stack([np.interp(tg, ref.t, ref.vel_n[:, j]) for j in range(3)])
    roll, pitch = 0.01, -0.02
    up = 0.219 * np.cos(roll) * np.cos(pitch)
    gnss = GnssData(t=tg, lat=lat, lon=lon, h=h + up + 2.0, vel_n=vel,
                    std_pos_ned=np.array([1.0, 1.0, 3.0]), std_vel_ned=np.full(3, 0.05),
                    lever_arm_b=larm, freq=5.0)
    g = M.gnss_errors(gnss, ref)
    assert g["lever_arm_corrected"] is True
    assert g["h_mean_m"] == pytest.approx(2.0, abs=2e-3)
    assert g["vertical_rms_m"] == pytest.approx(2.0, abs=2e-3)
    # the circle at 1 Hz is interpolated linearly: chord error below 0.07 m
    assert g["horizontal_rms_m"] < 0.1
    # the first epoch precedes the first fix, the last follows the last one
    assert g["n_samples"] == ref.t.size - 2
    g0 = M.gnss_errors(gnss, ref, lever_arm=False)
    assert g0["h_mean_m"] == pytest.approx(2.0 + up, abs=2e-3)


def test_receiver_bridge_carries_the_receiver_error_across_each_outage():
    ref = make_reference(100.0)
    tg = np.arange(ref.t[0], ref.t[-1] + 1e-9, 0.2)
    t_rel = tg - ref.t[0]
    # the receiver 3 m high until 40 s, then 4 m north: across an outage over 30 .. 50 s
    # the bridge goes from (0, 0, -3) to (4, 0, 0), |e| = 5 x sqrt((1-x)^2 (9/25) + x^2 16/25)
    north = np.where(t_rel < 40.0, 0.0, 4.0)
    up = np.where(t_rel < 40.0, 3.0, 0.0)
    m, _ = earth.radii(ref.lat[0])
    gnss = GnssData(t=tg, lat=np.interp(tg, ref.t, ref.lat) + north / (m + H0),
                    lon=np.interp(tg, ref.t, ref.lon), h=np.interp(tg, ref.t, ref.h) + up,
                    vel_n=np.column_stack([np.interp(tg, ref.t, ref.vel_n[:, j])
                                           for j in range(3)]),
                    std_pos_ned=np.array([1.0, 1.0, 3.0]), std_vel_ned=np.full(3, 0.05),
                    lever_arm_b=np.zeros(3), freq=5.0)
    b = M.receiver_bridge(gnss, ref, [ref.t[0] + 30.0], [20.0], t_offs=(10.0, 20.0))
    np.testing.assert_allclose(b["ends"][0], [3.0, 4.0], atol=0.02)
    for off, a in zip((10.0, 20.0), b["a"]):
        x = np.arange(0.0, off + 0.5, 1.0) / 20.0          # the 1 Hz reference epochs
        e = np.sqrt((1 - x) ** 2 * 9.0 + x ** 2 * 16.0)
        assert a == pytest.approx(np.sqrt(np.mean(e * e)), abs=0.02)
    # an outage without fixes on one side is left out
    late = M.receiver_bridge(gnss, ref, [ref.t[-1] - 5.0], [20.0])
    assert np.isnan(late["a"]).all()


# --------------------------------------------------------------------------------------
# NEES
# --------------------------------------------------------------------------------------

def test_nees_gaussian_sample_in_band_and_inflated_error_not():
    rng = np.random.default_rng(12345)
    n, k = 2000, 3
    a = rng.normal(size=(n, k, k))
    cov = a @ np.swapaxes(a, 1, 2) + 0.5 * np.eye(k)
    err = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(size=(n, k)))
    s = M.nees_summary(M.nees(err, cov), k)
    assert s["n"] == n and s["dof"] == k
    assert s["band_low"] < k < s["band_high"]
    assert s["mean_in_band"], s
    assert abs(s["fraction_in_sample_band"] - 0.95) < 0.02
    s2 = M.nees_summary(M.nees(2.0 * err, cov), k)
    assert not s2["mean_in_band"]
    assert s2["mean"] == pytest.approx(4 * s["mean"])
    # one-sigma form equals the diagonal covariance form
    std = rng.uniform(0.5, 2.0, size=(n, k))
    e = std * rng.normal(size=(n, k))
    np.testing.assert_allclose(M.nees(e, std),
                               M.nees(e, np.einsum("ni,ij->nij", std ** 2, np.eye(k))))
    assert M.nees_summary(M.nees(e, std), k)["mean_in_band"]
    with pytest.raises(ValueError):
        M.nees(e, np.ones((n, 2)))


def test_nees_is_nan_only_where_the_covariance_is_unusable():
    rng = np.random.default_rng(7)
    n, k = 8, 3
    a = rng.normal(size=(n, k, k))
    cov = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(k)
    err = rng.normal(size=(n, k))
    expect = np.array([e @ np.linalg.solve(c, e) for e, c in zip(err, cov)])
    cov[1] = np.diag([1.0, 0.0, 1.0])                 # singular
    cov[3] = np.diag([1.0, -2.0, 1.0])                # indefinite (not a covariance)
    cov[5, 0, 0] = np.nan
    err[6, 2] = np.inf
    got = M.nees(err, cov)
    bad = np.isin(np.arange(n), [1, 3, 5, 6])
    assert np.all(np.isnan(got[bad]))
    np.testing.assert_allclose(got[~bad], expect[~bad], rtol=1e-12)
    assert M.nees(err[0], cov[0]) == pytest.approx(expect[0], rel=1e-12)
    assert np.isnan(M.nees(err[1], cov[1]))


# --------------------------------------------------------------------------------------
# biases
# --------------------------------------------------------------------------------------

def test_final_bias_errors_constant_and_series():
    ref = make_reference(50.0)
    sol = solution_from_reference(ref)
    b = M.final_bias_errors(sol)
    np.testing.assert_allclose(b["gyro_est_deg_h"], 10.0)
    np.testing.assert_allclose(b["accel_est_mg"], 2.0)
    assert "gyro_err_deg_h" not in b
    truth = {"gyro": np.full(3, np.radians(8.0) / 3600.0), "accel": np.zeros(3)}
    b = M.final_bias_errors(sol, truth)
    np.testing.assert_allclose(b["gyro_err_deg_h"], 2.0)
    np.testing.assert_allclose(b["accel_err_mg"], 2.0)
    assert b["truth_kind"] == "constant"
    tt = np.array([ref.t[0], ref.t[-1]])
    series = {"t": tt, "gyro": np.zeros((2, 3)),
              "accel": np.array([[0.0] * 3, [1e-3 * M.G_STANDARD] * 3])}
    b = M.final_bias_errors(sol, series)
    np.testing.assert_allclose(b["accel_err_mg"], 1.0)
    assert b["truth_kind"] == "series"


# --------------------------------------------------------------------------------------
# solution.csv
# --------------------------------------------------------------------------------------

def random_solution(n=50, seed=1):
    rng = np.random.default_rng(seed)
    sol = {c: rng.normal(size=n) for c in COLUMNS}
    sol["t"] = 138001.0 + np.cumsum(rng.uniform(0.05, 0.15, n))
    sol["lat"] = LAT0 + 1e-4 * rng.normal(size=n)
    sol["lon"] = LON0 + 1e-4 * rng.normal(size=n)
    sol["h"] = H0 + rng.normal(size=n)
    for c in solution_io.STD_COLUMNS:
        sol[c] = np.abs(sol[c])
    for c in ("bgx", "bgy", "bgz"):
        sol[c] = 1e-5 * sol[c]
    sol["gnss_on"] = (rng.uniform(size=n) > 0.3).astype(int)
    return sol


def test_solution_csv_round_trip(tmp_path):
    sol = random_solution()
    path = write_solution(tmp_path / "solution.csv", sol)
    header = path.read_text().splitlines()[0]
    assert header == ",".join(COLUMNS)
    back = read_solution(path)
    assert tuple(back) == COLUMNS
    np.testing.assert_allclose(back["t"], sol["t"], rtol=0, atol=1e-9)
    for c in ("lat", "lon"):
        np.testing.assert_allclose(back[c], sol[c], rtol=0, atol=1e-12)  # << 1e-9 rad
    ned = earth.llh_delta_to_ned(np.column_stack([back[c] for c in ("lat", "lon", "h")]),
                                 np.column_stack([sol[c] for c in ("lat", "lon", "h")]))
    assert np.max(np.abs(ned)) < 1e-6  # metres
    for c in COLUMNS:
        np.testing.assert_allclose(back[c], sol[c], rtol=1e-11, atol=1e-9)
    assert back["gnss_on"].dtype == np.int8


def test_solution_csv_columns_in_any_order_extra_ignored(tmp_path):
    sol = random_solution(5)
    order = list(reversed(COLUMNS)) + ["extra"]
    lines = [",".join(order)]
    for i in range(5):
        lines.append(",".join(repr(float(sol[c][i])) if c != "extra" else "7" for c in order))
    p = tmp_path / "s.csv"
    p.write_text("\n".join(lines) + "\n")
    back = read_solution(p)
    np.testing.assert_allclose(back["lat"], sol["lat"])


@pytest.mark.parametrize("case", ["missing_column", "non_numeric", "unsorted", "short_row",
                                  "empty", "no_rows", "nan", "gnss_on_2", "duplicate"])
def test_malformed_solution_files_are_rejected(tmp_path, case):
    sol = random_solution(6)
    p = write_solution(tmp_path / "solution.csv", sol)
    lines = p.read_text().splitlines()
    cells = [ln.split(",") for ln in lines]
    if case == "missing_column":
        j = COLUMNS.index("yaw_std")
        cells = [row[:j] + row[j + 1:] for row in cells]
    elif case == "non_numeric":
        cells[3][2] = "abc"
    elif case == "unsorted":
        cells[2][0], cells[3][0] = cells[3][0], cells[2][0]
    elif case == "short_row":
        cells[4] = cells[4][:-1]
    elif case == "empty":
        cells = []
    elif case == "no_rows":
        cells = cells[:1]
    elif case == "nan":
        cells[2][4] = "nan"
    elif case == "gnss_on_2":
        cells[2][-1] = "2"
    elif case == "duplicate":
        cells[0][5] = "t"
    p.write_text("\n".join(",".join(row) for row in cells) + ("\n" if cells else ""))
    with pytest.raises(ValueError) as info:
        read_solution(p)
    msg = str(info.value)
    assert str(p) in msg and "\n" not in msg
    expected = {"missing_column": "yaw_std", "non_numeric": "line 4", "unsorted": "increasing",
                "short_row": "line 5", "empty": "empty", "no_rows": "no data",
                "nan": "non-finite", "gnss_on_2": "gnss_on", "duplicate": "duplicated"}[case]
    assert expected in msg


def test_write_solution_validates(tmp_path):
    sol = random_solution(5)
    bad = dict(sol)
    del bad["gnss_on"]
    with pytest.raises(ValueError, match="gnss_on"):
        write_solution(tmp_path / "a.csv", bad)
    bad = dict(sol, h=sol["h"][:4])
    with pytest.raises(ValueError, match="rows"):
        write_solution(tmp_path / "a.csv", bad)
    bad = dict(sol, vn=np.where(np.arange(5) == 2, np.nan, sol["vn"]))
    with pytest.raises(ValueError, match="non-finite"):
        write_solution(tmp_path / "a.csv", bad)
    bad = dict(sol, t=sol["t"][::-1])
    with pytest.raises(ValueError, match="increasing"):
        write_solution(tmp_path / "a.csv", bad)
    assert not any(tmp_path.iterdir())  # nothing written


def test_meta_round_trip(tmp_path):
    meta = {"imu": {"synthesized": True, "seed": np.int64(7), "errors": "ekinox"},
            "outages": OutageSchedule.none().to_dict(), "run_time_s": np.float64(1.5),
            "x": float("nan"), "path": tmp_path}
    solution_io.write_meta(tmp_path, meta)
    back = solution_io.read_meta(tmp_path)
    assert back["imu"] == {"synthesized": True, "seed": 7, "errors": "ekinox"}
    assert back["run_time_s"] == 1.5 and back["x"] is None and back["path"] == str(tmp_path)
    assert solution_io.read_meta(tmp_path / "nowhere", missing_ok=True) is None
    (tmp_path / solution_io.META_FILE).write_text("{not json")
    with pytest.raises(ValueError, match="invalid JSON"):
        solution_io.read_meta(tmp_path)


# --------------------------------------------------------------------------------------
# outage schedules
# --------------------------------------------------------------------------------------

def test_paper_outage_file():
    s = load_outages(PAPER_YAML)
    assert s.time_reference == "first_imu"
    assert len(s) == 7
    np.testing.assert_array_equal(s.starts, [200, 350, 500, 650, 800, 950, 1100])
    np.testing.assert_array_equal(s.durations, [60.0] * 7)
    t0 = 138001.0
    starts, ends = s.absolute(t0)
    np.testing.assert_array_equal(starts, t0 + s.starts)
    np.testing.assert_array_equal(ends, t0 + s.starts + 60.0)
    t = t0 + np.array([0.0, 199.999, 200.0, 259.999, 260.0, 1100.0, 1160.0, 5000.0])
    np.testing.assert_array_equal(s.in_outage(t, t0),
                                  [False, False, True, True, False, True, False, False])
    assert s.in_outage(t0 + 230.0, t0).shape == ()
    with pytest.raises(ValueError, match="first IMU"):
        s.absolute(None)


def test_schedule_constructors():
    s = OutageSchedule.from_params([50.0, 10.0], [5.0, 5.0], "absolute")
    np.testing.assert_array_equal(s.starts, [10.0, 50.0])  # sorted
    np.testing.assert_array_equal(s.absolute(None)[0], [10.0, 50.0])
    assert s.in_outage([12.0, 20.0], None).tolist() == [True, False]
    none = OutageSchedule.none()
    assert len(none) == 0 and not none.in_outage(np.arange(5.0), 0.0).any()
    assert OutageSchedule.from_params([], [], "first_imu").to_dict() == {
        "time_reference": "first_imu", "starts": [], "durations": []}
    with pytest.raises(ValueError, match="pair up"):
        OutageSchedule.from_params([1.0], [], "first_imu")
    with pytest.raises(ValueError, match="time_reference"):
        OutageSchedule.from_params([1.0], [1.0], "gps")
    with pytest.raises(ValueError, match="overlap"):
        OutageSchedule.from_params([0.0, 5.0], [10.0, 1.0], "first_imu")
    # touching outages are allowed
    assert len(OutageSchedule.from_params([0.0, 10.0], [10.0, 1.0], "first_imu")) == 2


BAD_YAMLS = {
    "negative_duration": ("time_reference: first_imu\noutages:\n"
                          "  - {start: 10.0, duration: -5.0}\n", "duration must be positive"),
    "overlap": ("time_reference: first_imu\noutages:\n  - {start: 10.0, duration: 60.0}\n"
                "  - {start: 50.0, duration: 60.0}\n", "overlap"),
    "unknown_reference": ("time_reference: gps_epoch\noutages: []\n", "time_reference"),
    "syntax": ("time_reference: first_imu\noutages: [\n", "invalid YAML"),
    "not_mapping": ("- 1\n- 2\n", "expected a mapping"),
    "empty": ("", "empty"),
    "missing_key": ("outages: []\n", "missing key 'time_reference'"),
    "unknown_key": ("time_reference: first_imu\noutage: []\n", "unknown key"),
    "item_keys": ("time_reference: first_imu\noutages:\n  - {start: 1.0, length: 5.0}\n",
                  "missing duration"),
    "item_not_number": ("time_reference: first_imu\noutages:\n"
                        "  - {start: soon, duration: 5.0}\n", "start must be a number"),
    "outages_not_list": ("time_reference: first_imu\noutages: 5\n", "must be a list"),
    "negative_start": ("time_reference: first_imu\noutages:\n  - {start: -1, duration: 5}\n",
                       "before the first IMU"),
}


@pytest.mark.parametrize("case", sorted(BAD_YAMLS))
def test_bad_outage_yaml_refused(tmp_path, case):
    text, expected = BAD_YAMLS[case]
    p = tmp_path / f"{case}.yaml"
    p.write_text(text)
    with pytest.raises(ValueError) as info:
        load_outages(p)
    msg = str(info.value)
    assert expected in msg and str(p) in msg and "\n" not in msg


def test_missing_outage_file(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        load_outages(tmp_path / "nope.yaml")


def test_absolute_outage_yaml_and_empty_list(tmp_path):
    p = tmp_path / "a.yaml"
    p.write_text("time_reference: absolute\noutages:\n  - {start: 138201, duration: 30}\n")
    s = load_outages(p)
    assert s.absolute(None)[1][0] == 138231.0
    p.write_text("time_reference: first_imu\noutages: []\n")
    assert len(load_outages(p)) == 0


# --------------------------------------------------------------------------------------
# figures and report on a small synthetic run
# --------------------------------------------------------------------------------------

def synthetic_run():
    """A 300 s drive, two 30 s outages with an error growing at 0.5 m/s north."""
    ref = make_reference(300.0)
    sol = solution_from_reference(ref, rate=10.0)
    t = sol["t"]
    t0 = float(t[0])
    schedule = OutageSchedule.from_params([100.0, 200.0], [30.0, 30.0], "first_imu")
    inside = schedule.in_outage(t, t0)
    starts, _ = schedule.absolute(t0)
    drift = np.zeros(t.size)
    for s in starts:
        m = (t >= s) & (t < s + 30.0)
        drift[m] = 0.5 * (t[m] - s)
    m_rad, _ = earth.radii(sol["lat"])
    sol["lat"] = sol["lat"] + drift / (m_rad + sol["h"])
    sol["gnss_on"] = (~inside).astype(int)
    sol["lat_std"] = 1.0 + drift
    gnss = GnssData(t=ref.t + 0.005, lat=ref.lat, lon=ref.lon, h=ref.h + 2.0, vel_n=ref.vel_n,
                    std_pos_ned=np.array([1.0, 1.0, 3.0]), std_vel_ned=np.full(3, 0.05),
                    lever_arm_b=np.zeros(3), freq=1.0)
    imu_t = np.arange(t0, ref.t[-1], 0.005)
    imu_accel = np.tile([0.0, 0.0, -M.G_STANDARD], (imu_t.size, 1))
    imu_accel[:, 1] = 0.5  # centripetal 10^2 / 200
    extras = {"imu_t": imu_t, "imu_accel": imu_accel,
              "true_bias": {"gyro": np.full(3, np.radians(9.0) / 3600.0),
                            "accel": np.full(3, 1.9e-3 * M.G_STANDARD)},
              "nees": {"t": ref.t, "values": np.random.default_rng(3).chisquare(3, ref.t.size),
                       "dof": 3, "label": "truth"},
              "run_time_s": 2.0, "data_duration_s": 300.0}
    return ref, sol, gnss, schedule, t0, extras


@pytest.mark.slow
def test_evaluate_figures_and_report(tmp_path):
    ref, sol, gnss, schedule, t0, extras = synthetic_run()
    metrics = report.evaluate_solution(sol, ref, gnss, schedule, t0, extras)
    json.dumps(metrics, allow_nan=False)  # JSON-ready, no NaN
    o = metrics["outages"]
    # T_OFF = 10 s: e = 0, 0.5, ..., 5 m at 1 Hz
    assert o["a"]["E_XYZ"][0] == pytest.approx(rms_of_ramp(0.5, 10.0), rel=1e-3)
    assert o["a"]["phi"][0] > 0 and o["a"]["h"][0] == pytest.approx(0.0, abs=1e-6)
    assert o["starts_abs"] == [t0 + 100.0, t0 + 200.0]
    assert len(o["rmse"]["E_XYZ"]) == 2 and len(o["rmse"]["E_XYZ"][0]) == 6
    on = metrics["accuracy"]["gnss_on"]
    assert on["horizontal_rms_m"] < 1e-3 and metrics["accuracy"]["whole_run"][
        "horizontal_rms_m"] > 1.0
    assert metrics["gnss_vs_ref"]["vertical_rms_m"] == pytest.approx(2.0, abs=1e-3)
    np.testing.assert_allclose(metrics["final_bias"]["gyro_err_deg_h"], 1.0, atol=1e-9)
    assert metrics["nees"]["truth"]["dof"] == 3
    assert set(metrics["nees"]) >= {"position", "velocity", "attitude", "truth"}
    assert metrics["run"]["real_time_factor"] == pytest.approx(150.0)

    figures = report.make_figures(tmp_path, sol, ref, metrics, extras)
    assert set(figures) == set(report.FIGURE_FILES)
    for key, path in figures.items():
        path = Path(path)
        assert path.exists() and path.stat().st_size > 1000, key
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    meta = {"imu": {"synthesized": True, "seed": 42, "errors": "ekinox", "freq": 200},
            "filter": "ekf", "mode": "offline", "run_time_s": 2.0}
    rpath = report.write_report(tmp_path, metrics, figures, meta)
    text = rpath.read_text()
    assert "24.02" in text and "3.01" in text  # the paper's values
    ours = f"{o['a']['E_XYZ'][-1]:.2f}"
    row = next(ln for ln in text.splitlines() if ln.startswith("| E_XYZ, m"))
    assert ours in row and "24.02" in row
    assert "synthesized 200 Hz IMU from ref.mat with the Ekinox error model, seed 42" in text
    assert "easier than the real one" in text
    for name in report.FIGURE_FILES.values():
        assert f"]({name})" in text  # relative links
    assert "150.0x real time" in text
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["outages"]["a"]["E_XYZ"] == o["a"]["E_XYZ"]
    assert doc["imu"]["seed"] == 42 and doc["figures"]["fig7_trajectory"] == "fig7_trajectory.png"
    assert re.search(r"horizontal position RMS, m \| 0\.00 \|", text)


@pytest.mark.slow
def test_report_real_imu_and_no_outages(tmp_path):
    ref = make_reference(120.0)
    sol = solution_from_reference(ref)
    metrics = report.evaluate_solution(sol, ref, None, OutageSchedule.none())
    assert metrics["outages"] is None and metrics["gnss_vs_ref"] is None
    assert metrics["span"]["t_first_imu_source"].startswith("solution start")
    figures = report.make_figures(tmp_path, sol, ref, metrics)
    assert "outage_table" not in figures and figures["fig5_heading_specific_force"].exists()
    sha = "b49466ed36c5b7de343e555ecd5822ce0cc47896911224d23ee6226f0ef526c5"
    meta = {"imu": {"synthesized": False, "path": "ekinox_imu.mat", "sha256": sha,
                    "original": True}, "run_time_s": 4.0, "data_duration_s": 120.0}
    text = report.write_report(tmp_path, metrics, figures, meta).read_text()
    assert "the real IMU file `ekinox_imu.mat`" in text and sha in text
    assert "matches NaveGo's original" in text
    assert "GNSS outages: none" in text and "30.0x real time" in text
