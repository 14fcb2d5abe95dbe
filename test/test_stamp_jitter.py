"""The IMU stamps' jitter: measured from the stamps, and modelled as process noise.

A driver that stamps on receipt or publish moves each stamp by a jitter ``d_k``; the
mechanization then integrates each sample over an interval wrong by ``d_k - d_(k-1)``.
:func:`ins_gnss_fusion.analysis.timing.stamp_jitter` finds the jitter's sigma from the
intervals alone (calibrate writes it as ``imu.stamp_jitter``), and the filter adds the noise
it makes (:meth:`~ins_gnss_fusion.core.error_state.ErrorStateFilter.jitter_psd`). On the
real walk with 0-5 ms of jitter on its IMU stamps, the solution's sigmas then cover its
errors: what they did not without it.
"""
import math
from pathlib import Path

import numpy as np
import pytest

from ins_gnss_fusion import config
from ins_gnss_fusion.analysis.gnss_metrics import outage_windows, position_residuals
from ins_gnss_fusion.analysis.timing import STAMP_JITTER_MIN, stamp_jitter
from ins_gnss_fusion.core.error_state_ekf import ErrorStateEkf
from ins_gnss_fusion.core.estimator import NavState, initial_covariance

REPO = Path(__file__).resolve().parent.parent
UNIFORM_5MS = 0.005 / math.sqrt(12.0)       # the sigma of a uniform 0-5 ms jitter


def test_the_jitter_is_found_from_the_stamps_alone():
    t = 100.0 + np.arange(40000) * 0.005                     # 200 Hz, exact
    assert stamp_jitter(t) < 1e-9
    for seed in range(3):
        d = np.random.default_rng(seed).uniform(0.0, 0.005, t.size)
        assert stamp_jitter(t + d) == pytest.approx(UNIFORM_5MS, rel=0.05)
    # the sample times' own pattern (a sensor at 6 ms that now and then takes 8 or 9) is not
    # jitter: its intervals are alike at lags 1 and 2
    steps = np.tile([0.006] * 5 + [0.008] + [0.006] * 4 + [0.009], 2000)
    own = np.concatenate([[0.0], np.cumsum(steps)])
    assert stamp_jitter(own) < STAMP_JITTER_MIN
    # lost samples (one in 50) leave the jitter's figure
    keep = np.ones(t.size, bool)
    keep[::50] = False
    d = np.random.default_rng(7).normal(0.0, 0.001, t.size)
    assert stamp_jitter((t + d)[keep]) == pytest.approx(0.001, rel=0.1)
    assert math.isnan(stamp_jitter(t[:50]))


def _filter(jitter):
    cfg = config.validate({"imu.stamp_jitter": jitter, "filter.cov_interval": 1.0,
                           "filter.clock_states": False}).filter.estimator
    nav = NavState(np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.8, 0.1, 100.0]), np.zeros(3),
                   np.zeros(3), np.zeros(3))
    P0 = initial_covariance(np.zeros(3), np.full(3, 0.01), np.ones(3), np.full(3, 0.1),
                            cfg.imu)
    return ErrorStateEkf(cfg, 0.0, nav, P0)


def test_the_jitter_noise_is_its_variance_times_the_squared_changes_over_the_time():
    a, b = 0.02, 0.5
    filt = _filter(0.001)
    for k in range(1, 11):              # 10 samples at 100 Hz; the rate z and force x swing
        s = 1.0 if k % 2 else -1.0
        filt.predict(k * 0.01, (0.0, 0.0, s * a), (s * b, 0.0, -9.8))
    # nine changes of 2a and 2b after the first sample, over the interval's 0.1 s
    want = 1e-6 * 9 * np.array([0.0, 0.0, 4 * a * a, 4 * b * b, 0.0, 0.0]) / 0.1
    np.testing.assert_allclose(filt.jitter_psd(), want, rtol=1e-12, atol=1e-30)
    # what it adds over a 1 s interval of 100 samples: 99 changes of 2a about z, an angle
    # random walk of PSD 1e-6 * 99 * 4a^2 / 1 s on the half-angle error (a quarter of it)
    plain, filt = _filter(0.0), _filter(0.001)
    for k in range(1, 101):
        s = 1.0 if k % 2 else -1.0
        for f in (plain, filt):
            f.predict(k * 0.01, (0.0, 0.0, s * a), (s * b, 0.0, -9.8))
    assert plain.jitter_psd() is None
    added = filt.covariance[2, 2] - plain.covariance[2, 2]
    assert added == pytest.approx(0.25 * 1e-6 * 99 * 4 * a * a, rel=0.02)


@pytest.mark.slow
def test_on_the_jittered_walk_the_sigmas_cover_the_errors(walk_bag):
    """The walk, its IMU stamps plus a uniform 0-5 ms: > 3 sigma at 1 % of the fixes at most."""
    from ins_gnss_fusion.app import bag_run
    from ins_gnss_fusion.data.bag_read import read_bag_arrays
    from ins_gnss_fusion.data.outages import load_outages
    arrays = read_bag_arrays(walk_bag)
    imu = dict(arrays["imu"])
    imu["t"] = imu["t"] + np.random.default_rng(3).uniform(0.0, 0.005, imu["t"].size)
    arrays = {**arrays, "imu": imu}
    jitter = stamp_jitter(imu["t"])
    assert jitter == pytest.approx(UNIFORM_5MS, rel=0.05)
    schedule = load_outages(REPO / "config" / "outages_walk.yaml")
    t_first = float(imu["t"][0])
    shares = {}
    for stated in (0.0, jitter):
        values = bag_run.replay_values(arrays, str(REPO / "config" / "walk_0827.yaml"), "auto",
                                        10.0)
        values["imu.stamp_jitter"] = stated
        sol = bag_run.rebuild(arrays, values, schedule, t_first, 10.0).solution
        lever = config.validate(values).gnss.lever_arm_b
        res = position_residuals(sol, arrays["gnss"], lever, outage_windows(schedule, t_first))
        sel = res["ok"] & res["covered"]
        err = np.hypot(res["ned"][sel, 0], res["ned"][sel, 1])
        sigma = np.hypot(res["sol_std"][sel, 0], res["sol_std"][sel, 1])
        shares[stated] = float(np.mean(err > 3.0 * sigma))
    assert shares[jitter] <= 0.01 < shares[0.0], shares


@pytest.mark.slow
def test_calibrate_writes_the_jitter_of_a_recording_of_live_topics(tmp_path, walk_bag):
    """The walk as a driver stamping on publish records it: calibrate writes its jitter."""
    from ins_gnss_fusion import cli
    data = np.loadtxt(REPO / "bags" / "walk_0827" / "imu_1730_sf.csv", delimiter=",")
    data[:, 0] += np.random.default_rng(11).uniform(0.0, 0.005, len(data))
    csv = tmp_path / "imu.csv"
    np.savetxt(csv, data, fmt="%.7f", delimiter=",")
    walk = REPO / "bags" / "walk_0827"
    assert cli.main(["convert", "--pos", str(walk / "gnss_1730_sf.pos"), "--imu-csv",
                     str(csv), "--imu-columns",
                     str(REPO / "config" / "walk_0827_imu_columns.yaml"),
                     "--out", str(tmp_path / "bag")]) == 0
    for bag, out in ((tmp_path / "bag", tmp_path / "live.yaml"), (walk_bag,
                                                                   tmp_path / "own.yaml")):
        assert cli.main(["calibrate", str(bag), "--out", str(out)]) == 0
    live = config.load_params_file(tmp_path / "live.yaml")
    own = config.load_params_file(tmp_path / "own.yaml")
    assert live["imu.stamp_jitter"] == pytest.approx(UNIFORM_5MS, rel=0.05)
    # the walk's own stamps (a logger's 6 ms with 8-9 ms steps) are taken as they are
    assert "imu.stamp_jitter" not in own
    assert "imu.stamp_jitter: under 0.2 ms" in (tmp_path / "own.yaml").read_text()
