"""The smoother across a gate recovery (:func:`ins_gnss_fusion.core.smoother.spread_recoveries`):
an outage the INS drifts through much further than its covariance says (an accelerometer
bias the filter does not model comes on for the outage), the first fixes after it forced in,
and the smoothed outage with that recovery spread over the outage and without."""
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import chi2

from ins_gnss_fusion.app import smoothing
from ins_gnss_fusion.app.measurements import gnss_measurements, turin_gnss
from ins_gnss_fusion.app.offline import OfflineInputs, run_offline
from ins_gnss_fusion.app.turin_run import state_errors
from ins_gnss_fusion.core import smoother
from ins_gnss_fusion.core.state import POS, VEL
from ins_gnss_fusion.data.gnss_sim import simulate_gnss
from ins_gnss_fusion.data.synth import synthesize_imu
from ins_gnss_fusion.data.turin import load_reference

from test_filter import LEVER, REF, _params, _start

pytestmark = pytest.mark.slow

SEED = 11
DURATION = 340.0
OUTAGE = (250.0, 60.0)           # s after the first IMU sample
BIAS = 0.05                      # m/s^2 on the body x axis during the outage: ~90 m of drift


def _in_outage(t_rel):
    s, d = OUTAGE
    return (t_rel >= s) & (t_rel < s + d)


@pytest.fixture(scope="module")
def drift():
    params = _params()
    sr = synthesize_imu(load_reference(REF), seed=SEED)
    gnss = simulate_gnss(sr.truth, sr.gyro_true, [1.0, 1.0, 3.0], [0.05] * 3, LEVER,
                         seed=SEED, duration=DURATION)
    t0 = float(sr.imu.t[0])
    n = int(DURATION * 200) + 1
    accel = np.array(sr.imu.accel[:n])
    accel[_in_outage(sr.imu.t[:n] - t0), 0] += BIAS
    fixes = gnss_measurements(turin_gnss(gnss, ~_in_outage(gnss.t - t0)), params)
    nav, P0 = _start(params, sr.truth, SEED)
    fwd = run_offline(OfflineInputs(params, sr.imu.t[:n], sr.imu.gyro[:n], accel, fixes,
                                    (t0, nav, P0)), 10.0, record=True)
    records = fwd.extras.pop("record")
    return SimpleNamespace(truth=sr.truth, t0=t0, fwd=fwd, records=records,
                           spread=smoother.spread_recoveries(records))


def _recovery(records):
    """(k, j, e, states) of the position recovery after the outage."""
    t = np.array([r.t for r in records])
    for k, r in enumerate(records):
        for kind, e, states, _ in r.recoveries:
            if kind == "gnss_pos" and t[k] - t[0] > OUTAGE[0] + OUTAGE[1] - 1.0:
                j = max(i for i in range(k) if kind in records[i].seen)
                return k, j, e, states
    raise AssertionError("no forced position fix after the outage")


def test_the_drift_is_forced_in_and_spread_over_the_outage(drift):
    assert drift.fwd.stats.forced.get("gnss_pos", 0) >= 1
    records, spread = drift.records, drift.spread
    k, j, e, states = _recovery(records)
    t = np.array([r.t for r in records])
    tau = t[k] - t[j]
    # the last fix presented before the recovery is the last one before the outage
    assert abs(t[j] - t[0] - OUTAGE[0]) < 0.25 and abs(tau - OUTAGE[1]) < 0.25
    assert e[states].max() > 30.0 ** 2                   # tens of metres of innovation
    # before the outage nothing changes; over it the noise added to the velocity sums to
    # the integrated random walk's 3 e_pos / tau^2 and the inflation is out of step k
    assert all(spread[i] is records[i] for i in range(j + 1))
    added = sum(np.diagonal(spread[i].qd) - np.diagonal(records[i].qd)
                for i in range(j + 1, k + 1))
    want = np.zeros(21)
    for kind, e_k, s_k, r_k in records[k].recoveries:   # the velocity's may be forced too
        jj = max(i for i in range(k) if kind in records[i].seen)
        assert jj == j                                   # the same last fix
        if r_k is not None:
            want[r_k] += 3.0 * e_k[s_k] / tau ** 2       # PSD 3 e_pos / tau^3 over tau
        else:
            want[s_k] += e_k[s_k]                        # PSD e / tau over tau
        want -= e_k
    np.testing.assert_allclose(added, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
    # each re-run prior is its transition of the previous re-run posterior plus its noise
    for a, b in zip(spread[j:k + 40], spread[j + 1:k + 41]):
        want_p = b.phi @ a.p_post @ b.phi.T + b.qd
        np.testing.assert_allclose(b.p_prior, want_p, rtol=1e-8,
                                   atol=1e-11 * np.abs(want_p).max())
    # after the recovery the re-run comes back to the filter's covariance
    def apart(i):
        d = np.sqrt(np.diagonal(records[i].p_post))
        return float(np.max(np.abs(spread[i].p_post - records[i].p_post) / np.outer(d, d)))

    print(f"\nre-run against the record, correlation units: {apart(k):.2g} at the "
          f"recovery, {apart(k + 200):.2g} 10 s after, {apart(len(records) - 1):.2g} at the end")
    assert apart(len(records) - 1) < apart(k + 200) < 0.2 * apart(k)


def test_a_rerun_without_a_change_gives_the_record_back(drift):
    """The re-run through the stored updates (H, R) reproduces the filter's covariances."""
    records = list(drift.records)
    k, j, *_ = _recovery(records)
    lo = j - 400                                   # 20 s of fixes before the outage
    out = list(records)
    smoother._rerun(out, [(lo, k, np.zeros(21), np.zeros(21))])
    changed = [i for i in range(len(out)) if out[i] is not records[i]]
    assert changed and changed[0] == lo + 1
    assert sum(bool(records[i].updates) for i in changed) > 50
    for i in changed:
        np.testing.assert_allclose(out[i].p_post, records[i].p_post, rtol=1e-7,
                                   atol=1e-12 * np.abs(records[i].p_post).max())


def _outage_error(run, truth, t0):
    ok, _, dr, _, blocks = state_errors(run.solution, run.cov_blocks, truth.t,
                                                  truth.llh, truth.vel_n, truth.quat)
    t_rel = run.solution["t"][ok] - t0
    m = _in_outage(t_rel)
    return dr[m], blocks[m][:, POS, POS]


def test_the_smoother_reaches_back_across_the_recovery(drift):
    sm = smoothing.smooth_run(drift.fwd, drift.records)
    one_step_sm = smoother.rts(drift.records, spread=False)
    rows, blocks = smoothing.smoothed_solution(drift.fwd.solution, drift.fwd.cov_blocks,
                                               drift.records, one_step_sm)
    one_step = SimpleNamespace(solution=rows, cov_blocks=blocks)
    dr_f, _ = _outage_error(drift.fwd, drift.truth, drift.t0)
    dr_s, cov_s = _outage_error(sm, drift.truth, drift.t0)
    dr_1, _ = _outage_error(one_step, drift.truth, drift.t0)

    def rms(d):
        return float(np.sqrt(np.mean(np.sum(d[:, :2] ** 2, axis=1))))

    print(f"\nhorizontal RMS over the outage: forward {rms(dr_f):.1f} m, smoothed with the "
          f"recovery in one step {rms(dr_1):.1f} m, spread {rms(dr_s):.2f} m")
    assert rms(dr_f) > 30.0
    assert rms(dr_s) < 0.1 * rms(dr_f) and rms(dr_s) < 0.25 * rms(dr_1)
    # the smoothed sigmas cover the error at every row (the forward ones, 14 m at the end
    # for 90 m of drift, did not): conservative, as the inflation by the innovation is
    # (a constant force error drifts as a parabola, which the spread fits closely)
    nees = np.einsum("ni,nij,nj->n", dr_s[:, :2], np.linalg.inv(cov_s[:, :2, :2]),
                     dr_s[:, :2])
    print(f"smoothed horizontal NEES over the outage: mean {nees.mean():.2f}, "
          f"largest {nees.max():.2f} (2 dof)")
    assert nees.max() < chi2.ppf(0.99, 2)
    # below the re-run forward pass everywhere (the smoother's own invariant)
    fwd_var = np.array([np.diagonal(r.p_post) for r in drift.spread])
    assert np.all(sm.extras["smoothed"].var <= fwd_var * (1 + 1e-9))
