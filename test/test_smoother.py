"""The RTS smoother (:mod:`ins_gnss_fusion.core.smoother`) and the record it runs over: the
closed form on a linear-Gaussian model, the filter's own correction, the record under
rewinds and gate recoveries, the smoothed sigmas against the forward ones and the outage
drift and consistency on a seeded INS/GNSS simulation, and ``run --smooth``."""
import dataclasses
import json
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.io
from scipy.stats import chi2

from ins_gnss_fusion import cli
from ins_gnss_fusion.app import smoothing
from ins_gnss_fusion.app.measurements import gnss_measurements, turin_gnss
from ins_gnss_fusion.app.offline import OfflineInputs, run_offline
from ins_gnss_fusion.app.turin_run import nees_series, state_errors
from ins_gnss_fusion.analysis.solution_io import COLUMNS, STD_COLUMNS, read_solution
from ins_gnss_fusion.core import earth, smoother
from ins_gnss_fusion.core.attitude import quat_from_euler
from ins_gnss_fusion.core.error_state import FilterConfig
from ins_gnss_fusion.core.error_state_ekf import ErrorStateEkf
from ins_gnss_fusion.core.estimator import NavState, StepRecord
from ins_gnss_fusion.core.imu_model import ImuErrorModel
from ins_gnss_fusion.core.measurements import GnssPosition
from ins_gnss_fusion.core.state import POS
from ins_gnss_fusion.data.gnss_sim import simulate_gnss
from ins_gnss_fusion.data.synth import synthesize_imu
from ins_gnss_fusion.data.turin import EKINOX, ekinox_model, load_reference
from ins_gnss_fusion.fusion import new_filter
from test_filter import LEVER, REF, _params, _start



# ------------------------------------------------------------------ linear-Gaussian model
def _toy(seed=0, n=80, dt=0.5):
    """Two axes of a constant-velocity model with a time-varying transition, position
    measured on some steps (none over a gap). Returns the model and its true run."""
    rng = np.random.default_rng(seed)
    base = np.eye(4)
    base[0, 1] = base[2, 3] = dt
    phis = [np.eye(4)] + [base + 0.03 * rng.normal(size=(4, 4)) for _ in range(n - 1)]
    g = rng.normal(size=(4, 4))
    q = 0.05 * g @ g.T + 0.01 * np.eye(4)
    h = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    r = np.diag([0.5, 2.0])
    mu0, p0 = np.array([1.0, 0.3, -2.0, 0.1]), np.diag([4.0, 1.0, 9.0, 0.5])
    measured = [k for k in range(n) if k % 2 == 0 and not 30 <= k < 55]
    x = [mu0 + np.linalg.cholesky(p0) @ rng.normal(size=4)]
    for k in range(1, n):
        x.append(phis[k] @ x[-1] + np.linalg.cholesky(q) @ rng.normal(size=4))
    z = {k: h @ x[k] + np.sqrt(np.diag(r)) * rng.normal(size=2) for k in measured}
    return SimpleNamespace(n=n, dt=dt, phis=phis, q=q, h=h, r=r, mu0=mu0, p0=p0, z=z)


def _closed_loop(toy):
    """The closed-loop error-state filter on the toy model: its records and nominals."""
    x_nom, p = toy.mu0.copy(), toy.p0
    records, nominal = [], []
    for k in range(toy.n):
        if k > 0:
            x_nom = toy.phis[k] @ x_nom
            p = toy.phis[k] @ p @ toy.phis[k].T + toy.q
        prior, dx = p, np.zeros(4)
        if k in toy.z:
            s = toy.h @ p @ toy.h.T + toy.r
            gain = np.linalg.solve(s, toy.h @ p).T
            dx = gain @ (toy.z[k] - toy.h @ x_nom)
            ikh = np.eye(4) - gain @ toy.h
            p = ikh @ p @ ikh.T + gain @ toy.r @ gain.T
            x_nom = x_nom + dx
        records.append(StepRecord(k * toy.dt, toy.phis[k], toy.q if k else 0 * toy.q, prior,
                                  p, None, dx))
        nominal.append(x_nom)
    return records, np.array(nominal)


def _full_information(toy):
    """The batch least-squares estimate of every state from all the data and its
    covariance: the information matrix of the prior, the dynamics and the measurements."""
    n, d = toy.n, 4
    info = np.zeros((n * d, n * d))
    vec = np.zeros(n * d)
    p0i = np.linalg.inv(toy.p0)
    info[:d, :d] += p0i
    vec[:d] += p0i @ toy.mu0
    qi = np.linalg.inv(toy.q)
    for k in range(1, n):
        g = np.zeros((d, n * d))
        g[:, k * d:(k + 1) * d] = np.eye(d)
        g[:, (k - 1) * d:k * d] = -toy.phis[k]
        info += g.T @ qi @ g
    ri = np.linalg.inv(toy.r)
    for k, z in toy.z.items():
        sl = slice(k * d, (k + 1) * d)
        info[sl, sl] += toy.h.T @ ri @ toy.h
        vec[sl] += toy.h.T @ ri @ z
    cov = np.linalg.inv(info)
    x = np.linalg.solve(info, vec).reshape(n, d)
    return x, np.array([cov[k * d:(k + 1) * d, k * d:(k + 1) * d] for k in range(n)])


def test_on_a_linear_gaussian_model_the_smoother_is_the_full_information_estimate():
    toy = _toy()
    records, nominal = _closed_loop(toy)
    sm = smoother.rts(records, block_states=slice(0, 4), chunk=7)   # several batches
    x_batch, cov_batch = _full_information(toy)
    np.testing.assert_allclose(nominal + sm.dx, x_batch, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sm.block, cov_batch, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sm.var, np.einsum("kii->ki", cov_batch), rtol=0, atol=1e-9)
    # and the forward estimate is not it (the test would see a smoother that did nothing)
    assert np.abs(nominal - x_batch).max() > 0.1
    # the last step has no later data: smoothed = filtered
    np.testing.assert_array_equal(sm.dx[-1], 0.0)


def test_at_times_is_exact_at_the_records_and_continuous_between_them():
    toy = _toy(seed=1)
    records, _ = _closed_loop(toy)
    sm = smoother.rts(records, block_states=slice(0, 4))
    at = smoother.at_times(sm, sm.t)
    np.testing.assert_array_equal(at.dx, sm.dx)
    np.testing.assert_array_equal(at.record, np.arange(toy.n))
    # just before a record with an update the correction approaches dx_prior, not dx
    k = next(k for k in range(1, toy.n) if np.any(records[k].dx))
    before = smoother.at_times(sm, [sm.t[k] - 1e-6])
    np.testing.assert_allclose(before.dx[0], sm.dx_prior[k], atol=1e-5)
    assert np.abs(sm.dx_prior[k] - sm.dx[k]).max() > 1e-3
    assert before.record[0] == -1
    np.testing.assert_array_equal(before.block[0], sm.block[k - 1])
    outside = smoother.at_times(sm, [sm.t[0] - 1.0, sm.t[-1] + 1.0])
    assert not outside.covered.any() and not np.any(outside.dx)


def test_the_injection_is_the_filters_own_correction():
    rng = np.random.default_rng(3)
    nav = NavState(quat_from_euler([0.1, -0.05, 2.0]), np.array([0.78, 0.13, 250.0]),
                   np.array([10.0, -3.0, 0.2]), np.array([1e-5, -2e-5, 3e-6]),
                   np.array([0.01, -0.02, 0.005]))
    dxs = rng.normal(size=(5, 21)) * np.r_[[1e-3] * 3, [2.0] * 3, [0.1] * 3, [1e-5] * 6,
                                           [1e-3] * 6]
    ekf_navs = []
    for dx in dxs:
        ekf = ErrorStateEkf(FilterConfig(ImuErrorModel.error_free()), 0.0, nav, np.eye(21))
        ekf._inject(dx)
        ekf_navs.append(ekf.nav)
    many = smoother.inject(nav, dxs)              # (5, 21) against one state: broadcast
    for i, want in enumerate(ekf_navs):
        one = smoother.inject(nav, dxs[i])
        for f in ("quat", "llh", "vel_n", "gyro_bias", "accel_bias"):
            np.testing.assert_allclose(getattr(one, f), getattr(want, f), rtol=1e-14,
                                       atol=1e-15)
            np.testing.assert_allclose(getattr(many, f)[i], getattr(want, f), rtol=1e-14,
                                       atol=1e-15)


# ------------------------------------------------------------------ the record of the EKF
@pytest.fixture(scope="module")
def ref():
    return load_reference(REF)


def _epochs(measurements):
    out = []
    for m in measurements:
        if out and out[-1][0].t == m.t:
            out[-1].append(m)
        else:
            out.append([m])
    return out


def _check_chain(records):
    """Each record's prior is its transition of the previous posterior plus its noise."""
    for a, b in zip(records, records[1:]):
        want = b.phi @ a.p_post @ b.phi.T + b.qd
        np.testing.assert_allclose(b.p_prior, want, rtol=1e-9,
                                   atol=1e-12 * np.abs(want).max())


@pytest.mark.slow
def test_the_record_is_the_same_when_fixes_come_late_and_rewind_the_filter(ref):
    params = _params(**{"filter.gate_probability": 0.0})
    sr = synthesize_imu(ref, seed=5)
    gnss = simulate_gnss(sr.truth, sr.gyro_true, [1.0, 1.0, 3.0], [0.05] * 3, LEVER, seed=5,
                         duration=20.0)
    t, g, a = (x[:20 * 200].tolist() for x in (sr.imu.t, sr.imu.gyro, sr.imu.accel))
    # (the late run gets every fix before its last IMU sample too)
    fixes = [f for f in _epochs(gnss_measurements(turin_gnss(gnss), params))
             if f[0].t < t[20 * 200 - 1] - 0.5]
    nav, P0 = _start(params, sr.truth, 6)
    runs = []
    for lag in (0, 40):                       # in time, and 0.2 s late
        filt = new_filter(params, t[0], nav, P0, record=True)
        # a fix at the initial stamp lands on record 0
        filt.push(GnssPosition(t[0], sr.truth.llh[0], np.eye(3), np.zeros(3)))
        fi = 0
        for k in range(1, 20 * 200):
            filt.push_imu(t[k], g[k], a[k])
            while fi < len(fixes) and fixes[fi][0].t <= t[max(k - lag, 0)] + (
                    0.005 if lag == 0 else 0.0):
                for m in fixes[fi]:
                    filt.push(m)
                fi += 1
        runs.append(filt)
    on_time, late = runs
    assert late.stats.late.get("gnss_pos", 0) > 50 and not on_time.stats.late
    ra, rb = on_time.estimator.record, late.estimator.record
    assert len(ra) == len(rb) > 20 * 20
    assert ra[0].t == t[0] and np.any(ra[0].dx) and np.all(ra[0].phi == np.eye(21))
    for x, y in zip(ra, rb):
        assert x.t == y.t
        for f in ("phi", "qd", "p_prior", "p_post"):
            np.testing.assert_allclose(getattr(y, f), getattr(x, f), rtol=1e-9, atol=1e-18)
        np.testing.assert_allclose(y.dx, x.dx, rtol=1e-8, atol=1e-15)
        np.testing.assert_allclose(y.nav.llh, x.nav.llh, rtol=0, atol=1e-12)
    _check_chain(rb)
    # the covariance changes only at a record: the last one's posterior is the filter's
    np.testing.assert_array_equal(rb[-1].p_post, late.P)
    # one record with a correction per epoch, the one at the initial stamp included
    assert sum(bool(np.any(r.dx)) for r in rb) == len(fixes) + 1


def test_a_velocity_after_its_fix_at_the_same_stamp_joins_it_as_if_they_came_together(ref):
    """A node takes the fix and the velocity of one epoch as two messages, after the IMU
    sample of their stamp: the second goes back over that sample (a rewind) to join the
    first's update. The same state, covariance and smoother records as both pushed before
    the IMU reached them."""
    params = _params(**{"filter.gate_probability": 0.0})
    sr = synthesize_imu(ref, seed=6)
    gnss = simulate_gnss(sr.truth, sr.gyro_true, [1.0, 1.0, 3.0], [0.05] * 3, LEVER, seed=6,
                         duration=20.0)
    t, g, a = (x[:20 * 200].tolist() for x in (sr.imu.t, sr.imu.gyro, sr.imu.accel))
    epochs = []
    for e in _epochs(gnss_measurements(turin_gnss(gnss), params)):
        k = int(np.searchsorted(t, e[0].t))
        if 0 < k < len(t) - 100:            # (onto the nearest IMU stamp after it)
            epochs.append([dataclasses.replace(m, t=t[k]) for m in e])
    assert len(epochs) > 90 and all(len(e) == 2 for e in epochs)
    nav, P0 = _start(params, sr.truth, 6)
    runs = []
    for after in (False, True):
        filt = new_filter(params, t[0], nav, P0, record=True)
        by_t = {e[0].t: e for e in epochs}
        for k in range(1, len(t)):
            epoch = by_t.get(t[k], ())
            if not after:
                for m in epoch:
                    filt.push(m)
            filt.push_imu(t[k], g[k], a[k])
            if after:
                for m in epoch:
                    assert filt.push(m).status == "applied"
        runs.append(filt)
    together, joined = runs
    assert together.stats.applied == joined.stats.applied == {
        "gnss_pos": len(epochs), "gnss_vel": len(epochs)}
    assert joined.stats.rewound == {"gnss_vel": len(epochs)} and not together.stats.rewound
    np.testing.assert_allclose(joined.P, together.P, rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(joined.nav.llh, together.nav.llh, rtol=0, atol=1e-13)
    ra, rb = together.estimator.record, joined.estimator.record
    assert len(ra) == len(rb)
    for x, y in zip(ra, rb):
        assert x.t == y.t and x.seen == y.seen and len(x.updates) == len(y.updates)
        for f in ("phi", "qd", "p_prior", "p_post", "dx"):
            np.testing.assert_allclose(getattr(y, f), getattr(x, f), rtol=1e-12, atol=1e-20)
    _check_chain(rb)


def test_a_gate_recovery_is_recorded_as_process_noise_and_the_smoother_stays_below(ref):
    params = _params(**{"filter.gate_reset_time": 2.0})
    sr = synthesize_imu(ref, seed=9)
    gnss = simulate_gnss(sr.truth, sr.gyro_true, [1.0, 1.0, 3.0], [0.05] * 3, LEVER, seed=9,
                         duration=40.0)
    fixes = _epochs(gnss_measurements(turin_gnss(gnss), params))
    nav, P0 = _start(params, sr.truth, 10)
    filt = new_filter(params, sr.imu.t[0], nav, P0, record=True)
    jump_t = sr.imu.t[0] + 20.0
    t, g, a = (x[:40 * 200].tolist() for x in (sr.imu.t, sr.imu.gyro, sr.imu.accel))
    fi = 0
    for k in range(1, 40 * 200):
        filt.push_imu(t[k], g[k], a[k])
        while fi < len(fixes) and fixes[fi][0].t <= t[k]:
            for m in fixes[fi]:
                if m.t > jump_t and m.kind == "gnss_pos":     # 30 m north, for good
                    m = dataclasses.replace(m, llh=earth.ned_to_llh([30.0, 0, 0], m.llh))
                filt.push(m)
            fi += 1
    assert filt.stats.forced.get("gnss_pos", 0) >= 1
    records = filt.estimator.record
    _check_chain(records)
    # the inflation by the innovation (about 30 m) is in that step's noise
    q_pos = np.array([np.trace(r.qd[POS, POS]) for r in records])
    assert q_pos.max() > 100.0 and np.median(q_pos) < 1e-6
    # an update never raises a variance above the prior the record states for it
    for r in records:
        assert np.all(np.diag(r.p_post) <= np.diag(r.p_prior) * (1 + 1e-9))
    sm = smoother.rts(records)
    forward = np.array([np.diag(r.p_post) for r in records])
    assert np.all(sm.var <= forward * (1 + 1e-9))


# ------------------------------------------------------------------ a seeded simulation
SEED = 3
DURATION = 460.0
OUTAGES = ((100.0, 60.0), (220.0, 60.0), (340.0, 60.0))     # s after the first IMU sample


def _in_outage(t_rel):
    t_rel = np.asarray(t_rel)
    return np.any([(t_rel >= s) & (t_rel < s + d) for s, d in OUTAGES], axis=0)


@pytest.fixture(scope="module")
def sim(ref):
    """The Turin trajectory, a synthesized Ekinox IMU and GNSS simulated from the truth
    (5 Hz, 1/1/3 m), three 60 s outages; the forward run with its record, and the
    smoothed run."""
    params = _params()
    sr = synthesize_imu(ref, seed=SEED)
    gnss = simulate_gnss(sr.truth, sr.gyro_true, [1.0, 1.0, 3.0], [0.05] * 3, LEVER,
                         seed=SEED, duration=DURATION)
    t0 = float(sr.imu.t[0])
    fixes = gnss_measurements(turin_gnss(gnss, ~_in_outage(gnss.t - t0)), params)
    nav, P0 = _start(params, sr.truth, SEED + 1000)
    n = int(DURATION * 200) + 1
    fwd = run_offline(OfflineInputs(params, sr.imu.t[:n], sr.imu.gyro[:n], sr.imu.accel[:n],
                                    fixes, (t0, nav, P0)), 10.0, record=True)
    records = fwd.extras.pop("record")
    return SimpleNamespace(truth=sr.truth, t0=t0, fwd=fwd, records=records,
                           sm=smoothing.smooth_run(fwd, records))


@pytest.mark.slow
def test_the_smoothed_sigmas_are_never_above_the_forward_ones(sim):
    forward = np.array([np.diag(r.p_post) for r in sim.records])
    smoothed = sim.sm.extras["smoothed"].var
    assert smoothed.shape == forward.shape == (len(sim.records), 21)
    ratio = smoothed / forward
    worst = np.unravel_index(np.argmax(ratio), ratio.shape)
    assert ratio.max() <= 1.0 + 1e-9, (worst, ratio[worst])
    # and they shrink where later data tells more: mid-outage, the horizontal position's
    # by far (the height is held by the vertical velocity's fixes already)
    t_rel = sim.sm.extras["smoothed"].t - sim.t0
    mid = np.argmin(np.abs(t_rel - 130.0))
    assert ratio[mid, POS][:2].max() < 0.05 and ratio[mid, POS][2] < 0.5, ratio[mid, POS]
    # the written rows too, every sigma column
    for c in STD_COLUMNS:
        assert np.all(sim.sm.solution[c] <= sim.fwd.solution[c] * (1 + 1e-9)), c
    assert sim.sm.solution["t"].size == sim.fwd.solution["t"].size


def _errors(run, truth):
    ok, dq, dr, dv, blocks = state_errors(run.solution, run.cov_blocks, truth.t,
                                                   truth.llh, truth.vel_n, truth.quat)
    assert ok.all()
    return dr, nees_series(dq, dr, dv, blocks)


@pytest.mark.slow
def test_in_an_outage_the_smoothed_error_is_far_below_the_forward_and_consistent(sim):
    t_rel = sim.fwd.solution["t"] - sim.t0
    dr_f, _ = _errors(sim.fwd, sim.truth)
    dr_s, nees = _errors(sim.sm, sim.truth)
    for s, d in OUTAGES:
        m = (t_rel >= s) & (t_rel < s + d)
        rms_f = np.sqrt(np.mean(np.sum(dr_f[m] ** 2, axis=1)))
        rms_s = np.sqrt(np.mean(np.sum(dr_s[m] ** 2, axis=1)))
        assert rms_s < 0.25 * rms_f, (s, rms_s, rms_f)
    # NEES at 10, 30 and 50 s into each outage: nine samples 20 s apart of each of position,
    # velocity and attitude, whose mean (3 dof) must lie in the 99 % chi-square band
    samples = [np.argmin(np.abs(t_rel - (s + x))) for s, _ in OUTAGES for x in (10, 30, 50)]
    n = len(samples)
    lo, hi = chi2.ppf([0.005, 0.995], 3 * n) / n
    for name, values in nees.items():
        x = values[samples]
        assert lo <= x.mean() <= hi, (name, x.mean(), lo, hi)
    # a smoother claiming half its sigmas, or reporting the forward sigmas, would fail it
    assert nees["position"][samples].mean() * 4.0 > hi
    _, nees_fwd_cov = _errors(SimpleNamespace(solution=sim.sm.solution,
                                              cov_blocks=sim.fwd.cov_blocks), sim.truth)
    assert nees_fwd_cov["position"][samples].mean() < lo


# ------------------------------------------------------------------ the command
SPAN = 120.0


def _navego_file(path, seed):
    """A NaveGo-format IMU file: the first SPAN s of the Turin trajectory, Ekinox errors."""
    ds_ref = load_reference(REF)
    s = synthesize_imu(ds_ref, ekinox_model(), seed=seed)
    n = int(SPAN * 200) + 1
    fields = {"t": s.imu.t[:n], "wb": s.imu.gyro[:n], "fb": s.imu.accel[:n], "freq": 200.0}
    fields.update({k: np.asarray(v, dtype=float) for k, v in EKINOX.as_dict().items()})
    scipy.io.savemat(path, {"ekinox_imu": fields})
    return path


@pytest.mark.slow
def test_run_smooth_writes_the_smoothed_solution_beside_the_forward_one(tmp_path, capsys):
    imu = _navego_file(tmp_path / "imu.mat", 4)
    outages = tmp_path / "o.yaml"
    outages.write_text("time_reference: first_imu\noutages:\n  - {start: 40.0, duration: 60.0}\n")
    out = tmp_path / "run"
    assert cli.main(["run", "--imu", str(imu), "--outages", str(outages), "--smooth",
                     "--out", str(out)]) == 0
    fwd = read_solution(out / "solution.csv")
    sm = read_solution(out / "solution_smoothed.csv")
    assert tuple(sm) == tuple(fwd) == COLUMNS
    np.testing.assert_array_equal(sm["t"], fwd["t"])
    np.testing.assert_array_equal(sm["gnss_on"], fwd["gnss_on"])
    assert np.abs(sm["lat"] - fwd["lat"]).max() > 0.0
    report = (out / "report.md").read_text()
    section = report[report.index("## Smoothed solution (post-processing)"):]
    assert section.index("(post-processing)") < section.index("## Accuracy against")
    assert "| E_XYZ, m |" in section
    metrics = json.loads((out / "metrics.json").read_text())
    a_f = metrics["outages"]["a"]["E_XYZ"]
    a_s = metrics["smoothed"]["outages"]["a"]["E_XYZ"]
    assert "post-processing" in metrics["smoothed"]["what"]
    assert a_s[-1] < a_f[-1]
    assert "post-processing" in capsys.readouterr().out
    # --force takes the smoothed file away with the rest of our outputs
    assert cli.main(["run", "--imu", str(imu), "--force", "--no-figures", "--out",
                     str(out)]) == 0
    assert not (out / "solution_smoothed.csv").exists()
