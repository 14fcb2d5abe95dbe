"""The offline run's IMU runs give what the samples one by one give, faults and all.

:func:`ins_gnss_fusion.app.offline.drive` hands the engine the IMU in runs up to each
measurement (:meth:`~ins_gnss_fusion.fusion.FusionEngine.push_imu_run`); the node pushes
every sample on its own (:meth:`~ins_gnss_fusion.fusion.FusionEngine.push_imu`). On a record
with every input fault the engine knows (stamps NaN, going back, repeated, a restart, a gap
that re-initializes, values NaN, zero, saturated, repeated), with the vehicle's conventions
on (mount, time offset and drift, aids), the two give the same rows, counts and statistics,
to the bit: the same arithmetic in the same order.
"""
import math

import numpy as np
import pytest

from ins_gnss_fusion import config
from ins_gnss_fusion.app.offline import _firsts, drive as drive_engine
from ins_gnss_fusion.fusion import FusionEngine

from synthetic_drive import LEVER_ARM, make_drive
from test_vehicle_inputs import _gnss, _start

BASE = {"gnss.lever_arm": LEVER_ARM.tolist(), "gnss.pos_std_min": [0.0, 0.0, 0.0],
        "gnss.vel_std_min": [0.0, 0.0, 0.0], "filter.clock_states": False}


@pytest.fixture(scope="module")
def faulty():
    """A 40 s drive and its IMU record with one of each fault."""
    d = make_drive(duration=40.0, rest=8.0, seed=5)
    t, gyro, accel = d.t.copy(), d.gyro.copy(), d.accel.copy()
    t[1500] = math.nan                       # a NaN stamp
    t[1700] = t[1699] - 0.002                # a small step back
    t[1900] = t[1899]                        # a duplicate stamp
    gyro[2100] = math.nan                    # a NaN value
    gyro[2300], accel[2300] = 0.0, 0.0       # an empty message
    gyro[2500, 2] = 9.0                      # saturated at imu.gyro_range 8 rad/s
    gyro[2700:2704], accel[2700:2704] = gyro[2699], accel[2699]   # sample-and-hold
    t[3000:3012] = t[3000:3012] - 2.6        # a driver restarted on another clock (12 samples)
    t[3200] = t[3199] - 1.5                  # one stray old stamp
    keep = np.ones(len(t), bool)
    keep[4000:5300] = False                  # a 6.5 s gap: the filter is re-initialized
    keep[5800:5806] = False                  # a few samples lost
    return d, t[keep], gyro[keep], accel[keep]


def _one_by_one(eng, t, gyro, accel, ms):
    """The node's way: each measurement before the first sample at or after its stamp."""
    rows = []
    eng.on_output = lambda t_out, _stamp: rows.append((t_out, *eng.filter.nav.llh,
                                                       *eng.filter.nav.vel_n,
                                                       *np.diag(eng.filter.P)))
    j = 0
    for k in range(len(t)):
        while j < len(ms) and ms[j].t <= t[k]:
            eng.push(ms[j])
            j += 1
        eng.push_imu(float(t[k]), gyro[k].tolist(), accel[k].tolist())
    eng.flush()
    return np.array(rows)


@pytest.mark.parametrize("values", [
    {},
    {"imu.mount_rpy": [0.01, -0.02, 1.6], "imu.time_offset": -0.01, "imu.time_drift": 2e-4,
     "imu.gyro_range": 8.0, "aids.nhc": True, "aids.zupt": True, "aids.zaru": True},
], ids=["plain", "conventions_and_aids"])
def test_runs_and_single_samples_give_the_same_rows_counts_and_statistics(faulty, values):
    d, t, gyro, accel = faulty
    params = config.validate({**BASE, **values})
    ms = _gnss(d)
    runs = []
    for how in ("one_by_one", "runs"):
        eng = FusionEngine(params, output_rate=10.0)
        nav, P0 = _start(d, params)
        eng.start(float(t[0]), nav, P0)
        if how == "one_by_one":
            rows = _one_by_one(eng, t[1:], gyro[1:], accel[1:], ms)
        else:
            res = drive_engine(eng, t[1:], gyro[1:], accel[1:], ms)
            sol = res.solution
            rows = np.column_stack([sol["t"], sol["lat"], sol["lon"], sol["h"], sol["vn"],
                                    sol["ve"], sol["vd"]])
        runs.append((rows, dict(eng.counts), eng.stats))
    (rows_a, counts_a, stats_a), (rows_b, counts_b, stats_b) = runs
    assert len(rows_a) > 300
    np.testing.assert_array_equal(rows_a[:, :7], rows_b)
    assert counts_a == counts_b
    assert stats_a == stats_b
    # every fault was met (so that each of them went through both paths)
    for key in ("imu rejected: saturated (at imu.*_range)", "imu repeated samples",
                "source restarts", "re-initialized after an IMU gap",
                "imu missing samples (stamp gaps)"):
        if key.startswith("imu rejected: saturated") and "imu.gyro_range" not in values:
            continue
        assert counts_b.get(key, 0) > 0, key
    rejected = stats_b.imu_rejected
    assert rejected.get("non-finite value", 0) > 0 and rejected.get("all values zero", 0) > 0


def test_each_measurement_goes_before_the_first_sample_at_or_after_it():
    times = np.array([0.0, 1.0, 2.0, 3.0])
    assert _firsts(times, [0.5, 1.0, 1.0, 2.5]) == [1, 1, 1, 3]
    # one out of order waits for the one before it; none after the last sample, nor after
    assert _firsts(times, [2.5, 0.5, 3.5, 1.0]) == [3, 3]
    assert _firsts(times, [0.5, math.nan, 0.5]) == [1]
    # the same rules on a record whose stamps go back or are not numbers
    back = np.array([0.0, 2.0, 1.0, math.nan, 3.0])
    assert _firsts(back, [0.5, 1.5, 2.5, 2.6]) == [1, 1, 4, 4]
    assert _firsts(np.array([]), [1.0]) == []
