"""The closed-loop filter on seeded simulations: consistency, bias convergence, time
handling, covariance rate, bad input."""
import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import chi2

from ins_gnss_fusion import config
from ins_gnss_fusion.app.measurements import gnss_measurements, turin_gnss
from ins_gnss_fusion.app.offline import drive
from ins_gnss_fusion.app.turin_run import nees_series, state_errors
from ins_gnss_fusion.profiles.turin import turin_parameters
from ins_gnss_fusion.fusion import FusionEngine, new_filter
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.attitude import quat_mult
from ins_gnss_fusion.core.estimator import NavState, initial_covariance
from ins_gnss_fusion.core.measurements import GnssPosition
from ins_gnss_fusion.core.state import ATT, BA_GM, BA_RW, BG_GM, BG_RW, POS, VEL
from ins_gnss_fusion.data.gnss_sim import simulate_gnss
from ins_gnss_fusion.data.synth import synthesize_imu
from ins_gnss_fusion.data.turin import load_reference

REF = "bags/turin/ref.mat"
LEVER = np.array([0.0, 0.0, -0.219])


def _params(**values):
    """The Turin profile (the synthesized IMU has the Ekinox errors) with some values set."""
    return config.validate({**turin_parameters(), **values})


def _epochs(measurements):
    """The measurements grouped by stamp: one list per GNSS epoch."""
    out = []
    for m in measurements:
        if out and out[-1][0].t == m.t:
            out[-1].append(m)
        else:
            out.append([m])
    return out


def _push(filt, epoch):
    """Push the measurements of one epoch; the result of its position measurement."""
    results = [filt.push(m) for m in epoch]
    return results[0]


def _fix(t, llh, cov):
    return [GnssPosition(t, np.asarray(llh, dtype=float), cov)]


def _moved(epoch, **changes):
    """An epoch with its position (or, for vel_n, its velocity) measurement changed."""
    out = []
    for m in epoch:
        fields = {k: v for k, v in changes.items() if k in m.__dataclass_fields__}
        out.append(dataclasses.replace(m, **fields) if fields else m)
    return out


def _x(filt):
    nav = filt.nav
    return np.concatenate([nav.quat, nav.llh, nav.vel_n])


@pytest.fixture(scope="module")
def ref():
    return load_reference(REF)


def _start(params, truth, seed):
    """Initial state drawn from the initial covariance around the truth (so that the
    initial error really has the covariance the filter is told)."""
    imu = params.imu
    P0 = initial_covariance(truth.euler[0], np.array(params["initial_state.att_std"]),
                            np.array(params["initial_state.pos_std"]),
                            np.array(params["initial_state.vel_std"]), imu)
    d = np.linalg.cholesky(P0) @ np.random.default_rng(seed).normal(size=21)
    dq = d[ATT]
    q = quat_mult(np.array([*-dq, math.sqrt(1 - dq @ dq)]), truth.quat[0])
    llh = earth.ned_to_llh(-d[POS], truth.llh[0])
    nav = NavState(q, llh, truth.vel_n[0] - d[VEL], np.array(params["imu.gyro_bias"]),
                   np.array(params["imu.accel_bias"]))
    return nav, P0


def _simulate(ref, seed, duration, params):
    sr = synthesize_imu(ref, seed=seed)
    gnss = simulate_gnss(sr.truth, sr.gyro_true, [1.0, 1.0, 3.0], [0.05] * 3, LEVER,
                         seed=seed, duration=duration)
    nav, P0 = _start(params, sr.truth, seed + 1000)
    return sr, gnss, nav, P0


@pytest.fixture(scope="module")
def sim600(ref):
    params = _params(**{"filter.gate_probability": 0.0})
    sr, gnss, nav, P0 = _simulate(ref, 1, 600.0, params)
    n200, n = int(200 * 200) + 1, int(600 * 200) + 1
    fixes = gnss_measurements(turin_gnss(gnss), params)
    engine = FusionEngine(params, output_rate=10.0)
    engine.start(sr.imu.t[0], nav, P0)
    filt = engine.filter
    first = drive(engine, sr.imu.t[1:n200], sr.imu.gyro[1:n200],
                                sr.imu.accel[1:n200], [f for f in fixes if f.t <= filt.t + 200])
    nav200 = filt.nav
    at200 = (filt.t, (nav200.gyro_bias, nav200.accel_bias), filt.P)
    rest = drive(engine, sr.imu.t[n200:n], sr.imu.gyro[n200:n],
                               sr.imu.accel[n200:n], [f for f in fixes if f.t > at200[0]])
    sol = {c: np.concatenate([first.solution[c], rest.solution[c]]) for c in first.solution}
    res = dataclasses.replace(rest, solution=sol,
                              cov_blocks=np.concatenate([first.cov_blocks, rest.cov_blocks]))
    return sr, res, filt, P0, at200


@pytest.mark.slow
def test_nees_of_position_velocity_attitude_lies_in_the_chi_square_band(sim600):
    sr, res, _, _, _ = sim600
    tr = sr.truth
    ok, dq, dr, dv, blocks = state_errors(res.solution, res.cov_blocks, tr.t, tr.llh,
                                                   tr.vel_n, tr.quat)
    assert ok.all()
    series = nees_series(dq, dr, dv, blocks)
    # one sample every 5 s: the errors decorrelate over seconds, so these are close to
    # independent and the 95 % band of their mean is chi2(3N)/N
    for name, values in series.items():
        x = values[::50]
        lo, hi = chi2.ppf([0.025, 0.975], 3 * len(x)) / len(x)
        assert lo <= x.mean() <= hi, (name, x.mean(), lo, hi)
    # and a filter told the wrong GNSS accuracy would fail it: scale the covariance by 4
    x = series["position"][::50] / 4.0
    assert not chi2.ppf(0.025, 3 * len(x)) / len(x) <= x.mean()


def _bias_sigma(P, rw, gm):
    return np.sqrt(np.diag(P[rw, rw]) + np.diag(P[gm, gm]) + 2 * np.diag(P[rw, gm]))


@pytest.mark.slow
def test_biases_end_within_three_sigma_and_converge_within_200_s(sim600):
    sr, res, filt, P0, at200 = sim600
    tg = sr.errors.total_gyro_bias()
    ta = sr.errors.total_accel_bias()
    for t, (bg, ba), P in ((filt.t, (filt.nav.gyro_bias, filt.nav.accel_bias), filt.P), at200):
        k = np.searchsorted(sr.truth.t, t)
        sg = _bias_sigma(P, BG_RW, BG_GM)
        sa = _bias_sigma(P, BA_RW, BA_GM)
        assert np.all(np.abs(tg[k] - bg) < 3 * sg), (t, tg[k] - bg, sg)
        assert np.all(np.abs(ta[k] - ba) < 3 * sa), (t, ta[k] - ba, sa)
    # convergence: by 200 s the horizontal gyro biases and all accelerometer biases are
    # known to better than half their prior sigma; the vertical gyro (heading) much less so
    P200 = at200[2]
    shrink_g = _bias_sigma(P200, BG_RW, BG_GM) / _bias_sigma(P0, BG_RW, BG_GM)
    shrink_a = _bias_sigma(P200, BA_RW, BA_GM) / _bias_sigma(P0, BA_RW, BA_GM)
    assert np.all(shrink_g[:2] < 0.5), shrink_g
    assert np.all(shrink_a < 0.5), shrink_a
    assert shrink_g[2] > shrink_g[:2].max()


def _short(ref, seconds=30.0, seed=5):
    params = _params(**{"filter.gate_probability": 0.0})
    sr, gnss, nav, P0 = _simulate(ref, seed, seconds, params)
    n = int(seconds * 200) + 1
    return params, sr, _epochs(gnss_measurements(turin_gnss(gnss), params)), nav, P0, n


def _feed(params, sr, fixes, nav, P0, n, lag=0, cov_steps=None):
    if cov_steps is not None:
        params = config.validate({**params.values, "filter.cov_interval": cov_steps * 0.005})
    filt = new_filter(params, sr.imu.t[0], nav, P0)
    t, g, a = (x[:n].tolist() for x in (sr.imu.t, sr.imu.gyro, sr.imu.accel))
    fi, results = 0, []
    for k in range(1, n):
        filt.push_imu(t[k], g[k], a[k])
        # deliver each fix `lag` IMU samples after its stamp (0: before the IMU reaches it)
        while fi < len(fixes) and fixes[fi][0].t <= t[max(k - lag, 0)] + (0.005 if lag == 0
                                                                          else 0):
            results.append(_push(filt, fixes[fi]))
            fi += 1
    for fix in fixes[fi:]:      # the last ones, late
        results.append(_push(filt, fix))
    return filt, results


@pytest.mark.parametrize("jitter", [0.0, 0.002])
def test_a_late_fix_gives_the_same_state_as_one_in_time(ref, jitter):
    # with imu.stamp_jitter the process noise depends on the samples of each interval: a
    # rewind must carry it as the first pass had it
    params, sr, fixes, nav, P0, n = _short(ref)
    params = config.validate({**params.values, "imu.stamp_jitter": jitter})
    a, ra = _feed(params, sr, fixes, nav, P0, n, lag=0)
    b, rb = _feed(params, sr, fixes, nav, P0, n, lag=40)   # 0.2 s late
    assert b.stats.late["gnss_pos"] > 100 and not a.stats.late, (a.stats, b.stats)
    assert a.stats.applied == b.stats.applied == {"gnss_pos": len(fixes), "gnss_vel": len(fixes)}
    np.testing.assert_allclose(_x(b), _x(a), rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.P, a.P, rtol=1e-10, atol=1e-18)
    if jitter:          # (and the jitter's noise is there to be carried)
        c, _ = _feed(config.validate({**params.values, "imu.stamp_jitter": 0.0}), sr, fixes,
                     nav, P0, n)
        assert np.trace(a.P[0:3, 0:3]) > 1.01 * np.trace(c.P[0:3, 0:3])


def test_a_fix_between_samples_is_applied_at_its_own_stamp(ref):
    # splitting the IMU interval at the fix equals an IMU record that has a sample there
    params, sr, fixes, nav, P0, n = _short(ref, seconds=2.0)
    # the Turin fixes fall on IMU stamps; a real receiver's do not
    fix = _moved(fixes[2], t=fixes[2][0].t + 0.0023)
    t_fix = fix[0].t
    assert not np.any(np.isclose(sr.imu.t, t_fix, atol=1e-6, rtol=0))
    k = int(np.searchsorted(sr.imu.t, t_fix))
    params = config.validate({**params.values, "filter.cov_interval": 0.0})
    split = new_filter(params, sr.imu.t[0], nav, P0)
    extra = new_filter(params, sr.imu.t[0], nav, P0)
    for j in range(1, k + 3):
        sample = (sr.imu.gyro[j].tolist(), sr.imu.accel[j].tolist())
        if j == k:
            _push(split, fix)
            split.push_imu(sr.imu.t[j], *sample)
            extra.push_imu(t_fix, *sample)
            _push(extra, fix)
            extra.push_imu(sr.imu.t[j], *sample)
        else:
            split.push_imu(sr.imu.t[j], *sample)
            extra.push_imu(sr.imu.t[j], *sample)
    np.testing.assert_allclose(_x(split), _x(extra), rtol=0, atol=1e-13)
    # and applying it at the nearest sample instead would differ measurably
    near = new_filter(params, sr.imu.t[0], nav, P0)
    for j in range(1, k + 3):
        sample = (sr.imu.gyro[j].tolist(), sr.imu.accel[j].tolist())
        near.push_imu(sr.imu.t[j], *sample)
        if j == k:
            _push(near, _moved(fix, t=float(sr.imu.t[j])))
    diff = np.abs(_x(near) - _x(split))
    assert diff[7:10].max() > 1e-7


@pytest.mark.slow
def test_covariance_every_10_steps_gives_the_same_solution_as_every_step(ref):
    params, sr, fixes, nav, P0, n = _short(ref, seconds=120.0, seed=7)
    a, _ = _feed(params, sr, fixes, nav, P0, n, cov_steps=1)
    b, _ = _feed(params, sr, fixes, nav, P0, n, cov_steps=10)
    xa, xb = _x(a), _x(b)
    dr = earth.llh_delta_to_ned(xb[4:7], xa[4:7])
    assert np.linalg.norm(dr) < 5e-3          # m, against a 1 m GNSS noise
    assert np.abs(xa[7:10] - xb[7:10]).max() < 1e-3
    sa, sb = np.sqrt(np.diag(a.P)), np.sqrt(np.diag(b.P))
    np.testing.assert_allclose(sb, sa, rtol=0.02)


def test_bad_input_is_refused_counted_and_loses_nothing(ref):
    params, sr, fixes, nav, P0, n = _short(ref, seconds=3.0)
    filt = new_filter(params, sr.imu.t[0], nav, P0)
    t, g, a = sr.imu.t, sr.imu.gyro[:101].tolist(), sr.imu.accel[:101].tolist()
    for k in range(1, 100):
        filt.push_imu(t[k], g[k], a[k])
    before = _x(filt)
    assert filt.push_imu(t[100], [math.nan, 0, 0], a[100]) == "non-finite value"
    assert filt.push_imu(t[100], g[100], [0, math.inf, 0]) == "non-finite value"
    assert filt.push_imu(t[99], g[99], a[99]) == "duplicate stamp"
    assert filt.push_imu(t[50], g[50], a[50]) == "stamp went backwards"
    assert np.array_equal(_x(filt), before)
    pos, vel = fixes[3]
    bad = [dataclasses.replace(pos, llh=np.array([math.nan, 0.1, 0.0])),
           dataclasses.replace(pos, cov_ned=np.zeros((3, 3))),
           dataclasses.replace(pos, cov_ned=-np.eye(3)),
           dataclasses.replace(vel, vel_n=np.array([0.0, math.inf, 0.0])),
           dataclasses.replace(pos, llh=np.array([2.0, 0.1, 0.0]))]
    for m in bad:
        assert filt.push(m).status == "rejected"
    assert filt.stats.rejected == {
        "gnss_pos": {"non-finite position": 1, "position covariance not positive definite": 2,
                     "latitude or longitude out of range": 1},
        "gnss_vel": {"non-finite velocity": 1}}
    r = filt.push(dataclasses.replace(pos, t=float(t[0]) - 10.0))
    assert r.status == "rejected" and "history" in r.reason
    assert np.array_equal(_x(filt), before)
    # the good samples still go through afterwards
    assert filt.push_imu(t[100], g[100], a[100]) == ""
    assert filt.stats.imu_rejected == {"non-finite value": 2, "duplicate stamp": 1,
                                       "stamp went backwards": 1}


def _gnss_jump_run(ref, **values):
    """40 s of the seeded drive, ``filter.gate_reset_time`` 2 s and ``values`` set, whose
    receiver position jumps 30 m north 20 s in and stays there: the jump's time, each
    epoch's ``(stamp, result)`` and the filter."""
    params = _params(**{"filter.gate_reset_time": 2.0, **values})
    sr, gnss, nav, P0 = _simulate(ref, 9, 40.0, params)
    fixes = _epochs(gnss_measurements(turin_gnss(gnss), params))
    filt = new_filter(params, sr.imu.t[0], nav, P0)
    jump_t = sr.imu.t[0] + 20.0
    t, g, a = (x[:40 * 200].tolist() for x in (sr.imu.t, sr.imu.gyro, sr.imu.accel))
    fi, out = 0, []
    for k in range(1, 40 * 200):
        filt.push_imu(t[k], g[k], a[k])
        # fixes delivered once the IMU has reached them, so each result is final
        while fi < len(fixes) and fixes[fi][0].t <= t[k]:
            fix = fixes[fi]
            if fix[0].t > jump_t:
                fix = _moved(fix, llh=earth.ned_to_llh([30.0, 0, 0], fix[0].llh))
            out.append((fix[0].t, _push(filt, fix)))
            fi += 1
    return jump_t, out, filt


def test_a_gnss_jump_is_gated_then_accepted_when_it_persists(ref):
    jump_t, out, filt = _gnss_jump_run(ref)
    bad = [(tt - jump_t, r) for tt, r in out if tt < jump_t and r.status != "applied"]
    assert not bad, bad
    # refused until 2 s after the last applied fix (0.2 s before the jump), then re-anchored
    after = [r for tt, r in out if jump_t < tt < jump_t + 1.75]
    assert after and all(r.status == "gated" for r in after), after
    assert filt.stats.forced.get("gnss_pos", 0) >= 1
    late = [r for tt, r in out if tt > jump_t + 10.0]
    assert late and all(r.status == "applied" for r in late[-10:])


def _still_filter(history=2.0):
    params = _params(**{"filter.history": history, "gnss.lever_arm": [0.0, 0.0, 0.0]})
    llh = np.array([0.7877, 0.1334, 250.0])
    euler = np.array([0.0, 0.0, 0.3])
    from ins_gnss_fusion.core.attitude import quat_from_euler
    nav = NavState(quat_from_euler(euler), llh, np.zeros(3), np.zeros(3), np.zeros(3))
    P0 = initial_covariance(euler, [0.01, 0.01, 0.05], [10, 10, 10], [0.1] * 3, params.imu)
    still = ((0.0, 0.0, 0.0), (0.0, 0.0, -float(earth.gravity(llh[0], llh[2]))))
    return new_filter(params, 0.0, nav, P0), llh, still


def _north(llh, metres):
    return earth.ned_to_llh([metres, 0.0, 0.0], llh)


def test_a_late_fix_retries_the_fixes_the_gate_refused_before_it():
    # B (loose, at 0.9 s) makes A (tight, at 1.0 s) acceptable; in stamp order both apply.
    # If A arrives first it is gated; when B comes late, A must be tried again.
    results = {}
    for order in ("stamp", "A first"):
        filt, llh, still = _still_filter()
        a = _fix(1.0, _north(llh, 50.0), np.eye(3) * 0.25)
        b = _fix(0.9, _north(llh, 50.0), np.eye(3) * 100.0)
        for k in range(1, 301):
            t = k * 0.005
            if order == "stamp" and abs(t - 0.9) < 1e-9:
                _push(filt, b)
            if order == "stamp" and abs(t - 1.0) < 1e-9:
                _push(filt, a)
            filt.push_imu(t, *still)
            if order == "A first" and abs(t - 1.05) < 1e-9:
                assert _push(filt, a).status == "gated"
                _push(filt, b)
        results[order] = (_x(filt), dict(filt.stats.rejected), dict(filt.stats.applied))
    (xs, rs, ns), (xa, ra, na) = results["stamp"], results["A first"]
    assert ns == na == {"gnss_pos": 2} and rs == ra == {}
    np.testing.assert_allclose(xa, xs, rtol=0, atol=1e-12)
    assert earth.llh_delta_to_ned(xs[4:7], llh)[0] > 45.0


def test_trimming_the_history_keeps_every_fix_a_rewind_can_undo():
    states = []
    for late in (False, True):
        filt, llh, still = _still_filter(history=2.0)
        a = _fix(1.0025, _north(llh, 3.0), np.eye(3) * 0.25)
        b = _fix(1.003, llh.copy(), np.eye(3) * 100.0)
        for k in range(1, 1000):
            if k == 200:
                _push(filt, a)
                if not late:
                    _push(filt, b)
            filt.push_imu(k * 0.005, *still)
            if late and k == 601:        # 2 s later: B is at the edge of the history
                assert _push(filt, b).status == "applied"
        assert filt.stats.applied == {"gnss_pos": 2}
        states.append(_x(filt))
    np.testing.assert_allclose(states[1], states[0], rtol=0, atol=1e-12)


def test_gauss_markov_bias_estimates_decay_with_their_correlation_time():
    filt, llh, still = _still_filter()
    dx = np.zeros(21)
    dx[BA_GM] = [1e-3, 0.0, 0.0]            # tau_x = 0.5 s for the Ekinox accelerometer
    filt.estimator._inject(dx)
    b0 = filt.nav.accel_bias[0]
    for k in range(1, 201):                   # 1 s
        filt.push_imu(k * 0.005, *still)
    assert filt.nav.accel_bias[0] == pytest.approx(b0 * math.exp(-1.0 / 0.5), rel=1e-9)


def test_a_snapshot_keeps_its_state_through_the_updates_after_it():
    # snapshots (one per IMU sample) share the gate's memory with the estimator, which
    # copies it before an update changes it: restoring one gives back the state, the
    # covariance and the gate's memory it was taken with
    filt, llh, still = _still_filter()
    est = filt.estimator
    for k in range(1, 41):
        filt.push_imu(k * 0.005, *still)
    snap = est.snapshot()
    memory = snap.gate.copy()
    before = (_x(filt), est.covariance.copy(), est.t)
    assert filt.push(GnssPosition(est.t, _north(llh, 0.5), np.eye(3))).status == "applied"
    for k in range(41, 81):
        filt.push_imu(k * 0.005, *still)
    assert filt.push(GnssPosition(est.t, _north(llh, 300.0), np.eye(3))).status == "gated"
    assert snap.gate == memory and snap.t == before[2]
    est.restore(snap)
    np.testing.assert_array_equal(_x(filt), before[0])
    np.testing.assert_array_equal(est.covariance, before[1])
    assert est.gate_memory == memory


def test_gauss_markov_decay_with_jittered_imu_intervals():
    # the decay factors are kept per IMU interval (a few at a steady rate); with more
    # distinct intervals than are kept, each step still decays by its own exp(-dt / tau)
    filt, llh, still = _still_filter()
    dx = np.zeros(21)
    dx[BA_GM] = [1e-3, 0.0, 0.0]            # tau_x = 0.5 s for the Ekinox accelerometer
    filt.estimator._inject(dx)
    tau = filt.estimator.config.imu.accel_gm_tau[0]
    rng = np.random.default_rng(4)
    t, want = 0.0, filt.nav.accel_bias[0]
    for dt in rng.choice(0.005 + 1e-6 * np.arange(-20, 21), 400).tolist():
        filt.push_imu(t + dt, *still)
        want *= math.exp(-(t + dt - t) / tau)
        t += dt
    assert filt.nav.accel_bias[0] == pytest.approx(want, rel=1e-12)


def test_a_solution_row_holds_the_state_and_its_sigmas():
    from ins_gnss_fusion.core.attitude import euler_from_quat
    from ins_gnss_fusion.core.estimator import sigmas
    from ins_gnss_fusion.fusion import solution_row
    from ins_gnss_fusion.solution import SOLUTION_COLUMNS
    filt, llh, still = _still_filter()
    for k in range(1, 41):
        filt.push_imu(k * 0.005, *still)
    filt.push(GnssPosition(filt.t, _north(llh, 0.5), np.eye(3)))
    row = dict(zip(SOLUTION_COLUMNS, solution_row(filt, True)))
    nav, s = filt.nav, sigmas(filt.nav.quat, filt.P)
    want = [filt.t, *nav.llh, *nav.vel_n, *euler_from_quat(nav.quat), *nav.gyro_bias,
            *nav.accel_bias, *s.pos_ned, *s.vel_ned, *s.euler, 1.0]
    # (the rows' Euler sigmas are computed for all rows at once: the last digit may differ)
    np.testing.assert_allclose(list(row.values()), want, rtol=1e-13, atol=0)
    assert all(type(v) is float for v in row.values())
