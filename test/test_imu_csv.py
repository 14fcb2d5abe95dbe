"""IMU CSV reader: column maps and units, round trip, sample-and-hold and stamps, errors, walk file."""
from pathlib import Path

import numpy as np
import pytest

from ins_gnss_fusion.data.imu_csv import ImuColumns, read_imu_csv, sample_report

WALK = Path(__file__).resolve().parents[1] / "bags" / "walk_0827" / "imu_1730_sf.csv"
WALK_MAP = {"time": {"column": 0, "unit": "s"}, "gyro": {"columns": [4, 5, 6], "unit": "rad/s"},
            "accel": {"columns": [1, 2, 3], "unit": "g"}}


def write_csv(path, rows, header=None, fmt="%.9g"):
    with open(path, "w") as f:
        if header:
            f.write(header + "\n")
        for row in rows:
            f.write(",".join(fmt % v for v in row) + "\n")


def test_round_trip_units_offset_and_column_order(tmp_path):
    rng = np.random.default_rng(1)
    n = 50
    t_ms = 1000.0 + 10.0 * np.arange(n)
    gyro = rng.normal(0.0, 0.1, (n, 3))                  # rad/s
    accel = rng.normal(0.0, 1.0, (n, 3)) + [0, 0, -9.8]   # m/s^2
    # file: accel in g at columns 5-7, gyro in deg/s at 1-3, time in ms at 4, an extra column 0
    rows = np.column_stack([np.zeros(n), np.degrees(gyro), t_ms, accel / 9.80665])
    write_csv(tmp_path / "imu.csv", rows, header="id,gx,gy,gz,t,ax,ay,az", fmt="%.12g")
    spec = {"time": {"column": 4, "unit": "ms", "offset": -0.25},
            "gyro": {"columns": [1, 2, 3], "unit": "deg/s"},
            "accel": {"columns": [5, 6, 7], "unit": "g"}, "header_lines": 1}
    rec = read_imu_csv(tmp_path / "imu.csv", spec)
    np.testing.assert_allclose(rec.t, t_ms * 1e-3 - 0.25, atol=1e-12)
    np.testing.assert_allclose(rec.gyro, gyro, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(rec.accel, accel, rtol=1e-10)
    assert rec.report.rate == pytest.approx(100.0)
    assert rec.report.n_repeated == 0 and rec.report.n_non_monotonic == 0
    assert ImuColumns.from_dict(ImuColumns.from_dict(spec).to_dict()) == ImuColumns.from_dict(spec)


def test_whitespace_delimiter(tmp_path):
    (tmp_path / "imu.txt").write_text("0.0 1 2 3 4 5 6\n0.01   1 2 3 4 5 7\n")
    rec = read_imu_csv(tmp_path / "imu.txt", {"delimiter": " "})
    np.testing.assert_allclose(rec.accel[1], [4, 5, 7])


def test_repeated_samples_and_stamps_counted():
    t = np.array([0.0, 0.01, 0.02, 0.02, 0.03, 0.025, 0.05, 0.10])
    gyro = np.arange(24, dtype=float).reshape(8, 3)
    accel = gyro + 100.0
    gyro[2], accel[2] = gyro[1], accel[1]           # held
    gyro[4], accel[4] = gyro[3], accel[3]           # held
    rep = sample_report(t, gyro, accel)
    assert list(np.flatnonzero(rep.repeated)) == [2, 4]
    assert list(np.flatnonzero(rep.non_monotonic)) == [3, 5]
    assert rep.dt_median == pytest.approx(0.01) and rep.dt_max == pytest.approx(0.05)
    assert rep.gaps == 2                                       # 0.025 and 0.05 > 1.5 * 0.01
    assert "2 repeated, 2 non-increasing" in rep.summary()


def test_bad_field_names_line_and_column(tmp_path):
    (tmp_path / "imu.csv").write_text("t,a\n0,1,2,3,4,5,6\n0.01,1,2,abc,4,5,6\n")
    with pytest.raises(ValueError, match=r"imu.csv:3: column 3 \(gyro z\): cannot read 'abc'"):
        read_imu_csv(tmp_path / "imu.csv", {"header_lines": 1})
    (tmp_path / "short.csv").write_text("0,1,2,3,4,5,6\n0.01,1,2,3\n")
    with pytest.raises(ValueError, match=r"short.csv:2: 4 fields, column 4 \(accel x\)"):
        read_imu_csv(tmp_path / "short.csv", {})


@pytest.mark.parametrize("spec, message", [
    ({"gyro": {"unit": "rpm"}}, "gyro unit"),
    ({"accel": {"columns": [0, 5, 6]}}, "used twice"),
    ({"gyros": {}}, "unknown IMU column map keys"),
    ({"time": {"unit": "min"}}, "time unit"),
])
def test_bad_maps_refused(spec, message):
    with pytest.raises(ValueError, match=message):
        ImuColumns.from_dict(spec)


def test_walk_file_rate_gaps_and_gravity():
    rec = read_imu_csv(WALK, WALK_MAP)
    rep = rec.report
    assert rec.t.size == 20455
    assert rec.t[0] == pytest.approx(1756402240.961) and rec.t[-1] == pytest.approx(1756402375.232)
    # not "about 166 Hz with a few 9 ms gaps": 152.3 Hz mean, dt of 6, 7, 8, 9 ms
    assert rep.rate == pytest.approx(152.33, abs=0.01)
    assert rep.dt_median == pytest.approx(0.006, abs=1e-5) and rep.dt_max == pytest.approx(0.009, abs=1e-5)
    dt_ms = np.round(np.diff(rec.t) * 1e3).astype(int)
    assert dict(zip(*np.unique(dt_ms, return_counts=True))) == {6: 13933, 7: 2330, 8: 3375, 9: 816}
    assert rep.gaps == 0 and rep.n_repeated == 0 and rep.n_non_monotonic == 0
    f0 = rec.accel[rec.t < rec.t[0] + 3.0].mean(axis=0)
    assert np.argmax(np.abs(f0)) == 2 and f0[2] > 9.8          # z reads +1.01 g: z points up
