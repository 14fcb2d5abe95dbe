"""The sigma-point filter (core/ukf.py): its pieces against the mechanization and the EKF's
conventions, first-order equality with the EKF, NEES in the seeded simulation, the gate
and the time ordering, the parameter, the command line and the node."""
import math
import types

import numpy as np
import pytest
from scipy.stats import chi2

from ins_gnss_fusion import config
from ins_gnss_fusion.app.measurements import gnss_measurements, turin_gnss
from ins_gnss_fusion.app.offline import drive
from ins_gnss_fusion.app.turin_run import nees_series, state_errors
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core import ekf as ekf_model
from ins_gnss_fusion.core.aids import NonHolonomic
from ins_gnss_fusion.core.attitude import dcm_from_quat, quat_conj, quat_from_euler, quat_mult
from ins_gnss_fusion.core.error_state import FilterConfig
from ins_gnss_fusion.core.error_state_ekf import ErrorStateEkf
from ins_gnss_fusion.core.estimator import NavState, initial_covariance
from ins_gnss_fusion.core.measurements import GnssPosition, GnssVelocity, LinearizationPoints
from ins_gnss_fusion.core.mechanization import step
from ins_gnss_fusion.core.state import BA_GM, BA_RW, BG_GM, BG_RW, N_STATES
from ins_gnss_fusion.core.ukf import ErrorStateUkf, cubature_points, local_errors, retract
from ins_gnss_fusion.fusion import FusionEngine, new_filter
from test_filter import _feed, _gnss_jump_run, _params, _short, _simulate, _x
from test_mechanization import car_states

UKF = {"filter.type": "ukf"}


# ---------------------------------------------------------------------------------- pieces
def test_retract_and_local_errors_are_inverse_and_match_the_injection():
    rng = np.random.default_rng(4)
    x = tuple(car_states(rng, 1)[:, 0].tolist())
    d = rng.normal(size=(9, 6)) * np.array([3e-2] * 3 + [5.0] * 3 + [0.5] * 3)[:, None]
    d[:, 0] = 0.0                                    # the first point is the reference
    states = retract(x, d[0:3], d[3:6], d[6:9])
    np.testing.assert_allclose(local_errors(states), d, rtol=0, atol=1e-8)
    # the same map as the EKF's closed-loop injection of a correction
    nav = NavState(np.array(x[0:4]), np.array(x[4:7]), np.array(x[7:10]), np.zeros(3),
                   np.zeros(3))
    ekf = ErrorStateEkf(FilterConfig(_params().imu), 0.0, nav, np.eye(N_STATES))
    dx = np.zeros(N_STATES)
    dx[0:9] = d[:, 3]
    ekf._inject(dx)
    got = states[:, 3]
    np.testing.assert_allclose(got, np.array(ekf.nominal.x), rtol=0, atol=1e-12)


def test_the_innovations_at_all_points_equal_each_points_model():
    # the sigma-point update asks each kind for z at up to 36 points at once: the GNSS kinds
    # give it vectorized, the others (here the NHC with a lever) through the base class;
    # either must be the first element of matrices() at each point
    rng = np.random.default_rng(9)
    n = 7
    states = car_states(rng, n)
    mat_nb = np.swapaxes(dcm_from_quat(states[0:4].T), 1, 2)
    points = LinearizationPoints(mat_nb, states[4:7].T.copy(), states[7:10].T.copy(),
                                 rng.normal(scale=0.3, size=(n, 3)),
                                 np.eye(3) + rng.normal(scale=1e-3, size=(3, 3)),
                                 rng.normal(scale=1e-4, size=(n, 3)))
    lever = np.array([0.8, -0.3, -1.2])
    llh_fix = states[4:7, 0] + np.array([2e-6, -3e-6, 4.0])
    kinds = [GnssPosition(0.0, llh_fix, np.eye(3), lever),
             GnssVelocity(0.0, np.array([3.0, -1.0, 0.2]), np.eye(3) * 0.01, lever),
             NonHolonomic(0.0, (0.1, 0.1), np.eye(3), np.array([-0.4, 0.0, 0.3]))]
    for m in kinds:
        got = m.innovations(points)
        want = np.column_stack([m.matrices(points.point(i))[0] for i in range(n)])
        assert got.shape == (m.dof, n)
        scale = np.abs(want).max()
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * scale + 1e-12)
        # and not a copy of the first point: the points differ
        assert np.ptp(got, axis=1).max() > 1e-3 * scale


def test_cubature_points_have_zero_mean_and_the_covariance():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(21, 21))
    P = A @ A.T + 0.1 * np.eye(21)
    D, S = cubature_points(P)
    assert D.shape == (21, 42)
    np.testing.assert_allclose(S @ S.T, P, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(D.mean(axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(D @ D.T / 42, P, rtol=1e-12, atol=1e-12)
    # a singular (semi-definite) covariance still has points, from its eigenvectors
    Ps = P.copy()
    Ps[:, 5] = Ps[5, :] = 0.0
    Ds, _ = cubature_points(Ps)
    np.testing.assert_allclose(Ds @ Ds.T / 42, Ps, rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------------------------- first order
_TURN = ((0.02, -0.01, 0.3), (1.5, 0.8, -9.7))     # rate (rad/s) and force (m/s^2), raw


def _start_state(scale):
    """A turning, accelerating car, and a covariance ``scale`` times a typical one."""
    params = _params()
    euler = np.array([0.05, -0.03, 1.2])
    nav = NavState(quat_from_euler(euler), np.array([0.7877, 0.1334, 250.0]),
                   np.array([8.0, 6.0, -0.2]), np.array(params["imu.gyro_bias"]),
                   np.array(params["imu.accel_bias"]))
    P0 = scale * initial_covariance(euler, [0.01, 0.01, 0.03], [1.0, 1.0, 2.0], [0.1] * 3,
                                    params.imu)
    return FilterConfig(params.imu, cov_interval=0.0, gate_probability=None), nav, P0


def _one_step(cls, scale, predict=True):
    """(One IMU step and) one GNSS epoch, position and velocity with a lever arm, a sigma or
    so off. Returns the covariance and state before the update, the filter after it and
    the outcomes."""
    cfg, nav, P0 = _start_state(scale)
    f = cls(cfg, 0.0, nav, P0)
    if predict:
        f.predict(0.005, *_TURN)
    P_pred, x_pred = f.covariance.copy(), f.nav
    s = math.sqrt(scale)
    lever = np.array([0.3, -0.2, -0.5])
    pos = GnssPosition(f.t, earth.ned_to_llh(np.array([0.5, -0.3, 0.4]) * s, x_pred.llh),
                       0.25 * scale * np.eye(3), lever)
    vel = GnssVelocity(f.t, x_pred.vel_n + np.array([0.02, -0.03, 0.01]) * s,
                       0.01 * scale * np.eye(3), lever)
    outcomes = f.update([pos, vel])
    return P_pred, x_pred, f, outcomes


def _normalized(A, B):
    """max |A - B| element by element, in units of B's sigmas: sqrt(B_ii B_jj)."""
    d = np.sqrt(np.diag(B))
    return np.abs((A - B) / np.outer(d, d)).max()


def _difference(a, b, P):
    """The state ``a`` less ``b`` (NavStates) as [dq, dr, dv], in sigmas of ``P``."""
    dq = quat_mult(a.quat, quat_conj(b.quat))[:3]
    d = np.concatenate([dq, earth.llh_delta_to_ned(a.llh, b.llh), a.vel_n - b.vel_n])
    return d / np.sqrt(np.diag(P)[0:9])


def _mechanization_phi(cfg, nav, P0, dt):
    """Central differences (one sigma) of one mechanization step in the error coordinates:
    the transition matrix of the mechanization itself."""
    x0 = tuple(np.concatenate([nav.quat, nav.llh, nav.vel_n]).tolist())
    w0 = np.array(_TURN[0]) - nav.gyro_bias
    f0 = np.array(_TURN[1]) - nav.accel_bias
    gm_g = np.exp(-dt / np.asarray(cfg.imu.gyro_gm_tau))
    gm_a = np.exp(-dt / np.asarray(cfg.imu.accel_gm_tau))
    x_ref = np.array(step(x0, tuple(w0), tuple(f0), dt)[0])
    eps = np.sqrt(np.diag(P0))
    phi = np.zeros((N_STATES, N_STATES))
    for j in range(N_STATES):
        cols = []
        for sign in (1.0, -1.0):
            d = np.zeros(N_STATES)
            d[j] = sign * eps[j]
            start = tuple(retract(x0, d[0:3, None], d[3:6, None], d[6:9, None])[:, 0].tolist())
            bg, ba = d[BG_RW] + d[BG_GM] * gm_g, d[BA_RW] + d[BA_GM] * gm_a
            x1 = step(start, tuple(w0 - bg), tuple(f0 - ba), dt)[0]
            e = np.concatenate([local_errors(np.column_stack([x_ref, x1]))[:, 1],
                                d[BG_RW], d[BG_GM] * gm_g, d[BA_RW], d[BA_GM] * gm_a])
            cols.append(e)
        phi[:, j] = (cols[0] - cols[1]) / (2.0 * eps[j])
    return phi


def test_ukf_update_equals_the_ekf_update_to_first_order_on_a_near_linear_case():
    # the same prior, a covariance 1e-4 of a typical one (1 cm, 1e-4 rad): the measurement
    # models are linear over it, and the sigma-point update is the EKF's
    _, _, ekf, oe = _one_step(ErrorStateEkf, 1e-4, predict=False)
    _, _, ukf, ou = _one_step(ErrorStateUkf, 1e-4, predict=False)
    assert [o.status for o in ou] == [o.status for o in oe] == ["applied", "applied"]
    np.testing.assert_allclose([o.nis for o in ou], [o.nis for o in oe], rtol=1e-6)
    assert _normalized(ukf.covariance, ekf.covariance) < 1e-6
    assert np.abs(_difference(ukf.nav, ekf.nav, ekf.covariance)).max() < 2e-5
    np.testing.assert_allclose(ukf.nav.gyro_bias, ekf.nav.gyro_bias, rtol=0,
                               atol=2e-5 * np.sqrt(np.diag(ekf.covariance)[BG_RW]).min())


def test_ukf_prediction_is_the_mechanization_linearized_and_the_ekf_to_first_order():
    cfg, nav, P0 = _start_state(1e-4)
    ekf, ukf = ErrorStateEkf(cfg, 0.0, nav, P0), ErrorStateUkf(cfg, 0.0, nav, P0)
    for f in (ekf, ukf):
        f.predict(0.005, *_TURN)
    assert np.array_equal(ukf.nav.quat, ekf.nav.quat) and np.array_equal(ukf.nav.llh,
                                                                         ekf.nav.llh)
    # the process noise both add: the EKF's discretization at the step's end
    x = ukf.nav
    F, G = ekf_model.error_dynamics(x.mat_nb, x.llh, x.vel_n,
                                    np.array(_TURN[0]) - nav.gyro_bias,
                                    np.array(_TURN[1]) - nav.accel_bias,
                                    np.asarray(cfg.imu.gyro_gm_tau),
                                    np.asarray(cfg.imu.accel_gm_tau))
    _, qd = ekf_model.discretize(F, G, np.asarray(cfg.imu.noise_psd()), 0.005)
    phi = _mechanization_phi(cfg, nav, P0, 0.005)
    lin = phi @ P0 @ phi.T + qd
    # the points through the mechanization give its own first-order propagation ...
    assert _normalized(ukf.covariance, lin) < 3e-7
    # ... which the EKF's second-order series in F (at the step's end) matches to 4e-6
    assert _normalized(ukf.covariance, ekf.covariance) < 2e-5


def test_ukf_equals_ekf_after_one_predict_and_update_on_a_near_linear_case():
    Pe, xe, ekf, oe = _one_step(ErrorStateEkf, 1e-4)
    Pu, xu, ukf, ou = _one_step(ErrorStateUkf, 1e-4)
    assert [o.status for o in ou] == [o.status for o in oe] == ["applied", "applied"]
    np.testing.assert_allclose([o.nis for o in ou], [o.nis for o in oe], rtol=1e-5)
    assert _normalized(ukf.covariance, ekf.covariance) < 2e-5
    diff = np.abs(_difference(ukf.nav, ekf.nav, ekf.covariance))
    # position and velocity as tight as the update alone; the attitude, corrected through
    # its small correlations with them, carries the EKF's discretization (above): 1e-3 of
    # a correction of a fifth of a sigma
    assert diff[3:9].max() < 2e-5 and diff[0:3].max() < 1e-3, diff
    # and both corrections are real ones: the covariance shrinks, the state moves
    assert np.abs(_difference(ekf.nav, xe, ekf.covariance))[3:9].max() > 1.0
    assert np.trace(ekf.covariance[3:9, 3:9]) < 0.5 * np.trace(Pe[3:9, 3:9])


def test_the_ukf_departs_from_the_ekf_as_the_spread_grows():
    # with larger covariances the filters differ (the nonlinearity of the lever arm's
    # rotation and of the attitude over the points' spread), in sigmas far more than in
    # the near-linear case: the agreement above is of first order, not an identity
    diffs = []
    for scale in (1e-4, 1e-2, 1.0):
        _, _, ekf, _ = _one_step(ErrorStateEkf, scale, predict=False)
        _, _, ukf, _ = _one_step(ErrorStateUkf, scale, predict=False)
        diffs.append(np.abs(_difference(ukf.nav, ekf.nav, ekf.covariance)).max())
    assert diffs[0] < diffs[1] < diffs[2], diffs
    assert diffs[2] > 30.0 * diffs[0], diffs


# ---------------------------------------------------------------------------------- simulation
@pytest.fixture(scope="module")
def ref():
    from ins_gnss_fusion.data.turin import load_reference
    from test_filter import REF
    return load_reference(REF)


@pytest.fixture(scope="module")
def sim600_ukf(ref):
    """test_filter's sim600 (the seeded 600 s simulation, gate off) through the UKF."""
    params = _params(**{"filter.gate_probability": 0.0, **UKF})
    sr, gnss, nav, P0 = _simulate(ref, 1, 600.0, params)
    n = int(600 * 200) + 1
    engine = FusionEngine(params, output_rate=10.0)
    engine.start(sr.imu.t[0], nav, P0)
    assert isinstance(engine.filter.estimator, ErrorStateUkf)
    res = drive(engine, sr.imu.t[1:n], sr.imu.gyro[1:n], sr.imu.accel[1:n],
                              gnss_measurements(turin_gnss(gnss), params))
    return sr, res, engine.filter


@pytest.mark.slow
def test_ukf_nees_of_position_velocity_attitude_lies_in_the_chi_square_band(sim600_ukf):
    sr, res, _ = sim600_ukf
    tr = sr.truth
    ok, dq, dr, dv, blocks = state_errors(res.solution, res.cov_blocks, tr.t, tr.llh,
                                                   tr.vel_n, tr.quat)
    assert ok.all()
    series = nees_series(dq, dr, dv, blocks)
    for name, values in series.items():      # one sample every 5 s, as for the EKF
        x = values[::50]
        lo, hi = chi2.ppf([0.025, 0.975], 3 * len(x)) / len(x)
        assert lo <= x.mean() <= hi, (name, x.mean(), lo, hi)
    x = series["position"][::50] / 4.0
    assert not chi2.ppf(0.025, 3 * len(x)) / len(x) <= x.mean()


@pytest.mark.slow
def test_ukf_biases_end_within_three_sigma(sim600_ukf):
    sr, _, filt = sim600_ukf
    k = np.searchsorted(sr.truth.t, filt.t)
    P = filt.P
    for true, est, rw, gm in ((sr.errors.total_gyro_bias()[k], filt.nav.gyro_bias, BG_RW, BG_GM),
                              (sr.errors.total_accel_bias()[k], filt.nav.accel_bias, BA_RW,
                               BA_GM)):
        sigma = np.sqrt(np.diag(P[rw, rw]) + np.diag(P[gm, gm]) + 2 * np.diag(P[rw, gm]))
        assert np.all(np.abs(true - est) < 3 * sigma), (true - est, sigma)


@pytest.mark.slow
def test_covariance_over_the_interval_gives_the_solution_of_every_sample(ref):
    # the points carried with the interval's mean rate and force, or through every sample
    # (20 s: every sample is 4000 batched mechanizations)
    params, sr, fixes, nav, P0, n = _short(ref, seconds=20.0, seed=7)
    params = config.validate({**params.values, **UKF})
    a, _ = _feed(params, sr, fixes, nav, P0, n, cov_steps=1)
    b, _ = _feed(params, sr, fixes, nav, P0, n, cov_steps=10)
    xa, xb = _x(a), _x(b)
    assert np.linalg.norm(earth.llh_delta_to_ned(xb[4:7], xa[4:7])) < 5e-3
    assert np.abs(xa[7:10] - xb[7:10]).max() < 1e-3
    np.testing.assert_allclose(np.sqrt(np.diag(b.P)), np.sqrt(np.diag(a.P)), rtol=0.02)


# ---------------------------------------------------------------------------------- ordering, gate
@pytest.mark.slow
def test_a_late_fix_gives_the_ukf_the_same_state_as_one_in_time(ref):
    params, sr, fixes, nav, P0, n = _short(ref, seconds=10.0)
    params = config.validate({**params.values, **UKF})
    a, _ = _feed(params, sr, fixes, nav, P0, n, lag=0)
    b, _ = _feed(params, sr, fixes, nav, P0, n, lag=40)      # 0.2 s late: rewinds
    assert isinstance(b.estimator, ErrorStateUkf)
    assert b.stats.late["gnss_pos"] > 30 and not a.stats.late
    assert a.stats.applied == b.stats.applied == {"gnss_pos": len(fixes), "gnss_vel": len(fixes)}
    np.testing.assert_allclose(_x(b), _x(a), rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.P, a.P, rtol=1e-10, atol=1e-18)


def test_snapshot_and_restore_in_the_middle_of_a_covariance_interval(ref):
    params, sr, fixes, nav, P0, n = _short(ref, seconds=2.0)
    filt = ErrorStateUkf(config.validate(params.values).filter.estimator, sr.imu.t[0], nav, P0)
    t, g, a = (x[:60].tolist() for x in (sr.imu.t, sr.imu.gyro, sr.imu.accel))
    for k in range(1, 24):          # 23 samples: two propagations and 3 samples into a third
        filt.predict(t[k], g[k], a[k])
    snap = filt.snapshot()
    assert snap[0] == filt.t        # the sequencer reads the time there

    def run_on():
        for k in range(24, 60):
            filt.predict(t[k], g[k], a[k])
        return _x(filt), filt.covariance.copy()

    x1, P1 = run_on()
    filt.restore(snap)
    x2, P2 = run_on()
    assert np.array_equal(x1, x2) and np.array_equal(P1, P2)


def _jump_run(ref, filter_type):
    """test_filter's GNSS jump run with this estimator: ``(time from the jump, status)`` of
    each epoch, and the filter."""
    jump_t, out, filt = _gnss_jump_run(ref, **{"filter.type": filter_type})
    return [(tt - jump_t, r.status) for tt, r in out], filt


@pytest.mark.slow
def test_the_ukf_gate_refuses_a_gnss_jump_and_recovers_as_the_ekf_does(ref):
    out_u, ukf = _jump_run(ref, "ukf")
    out_e, ekf = _jump_run(ref, "ekf")
    assert isinstance(ukf.estimator, ErrorStateUkf)
    before = [s for d, s in out_u if d < 0]
    assert before and all(s == "applied" for s in before)
    after = [s for d, s in out_u if 0 < d < 1.75]
    assert after and all(s == "gated" for s in after), after
    assert ukf.stats.forced.get("gnss_pos", 0) >= 1
    assert all(s == "applied" for _, s in out_u[-10:])
    # the same decisions as the EKF, fix by fix
    assert [s for _, s in out_u] == [s for _, s in out_e]
    assert ukf.stats.applied == ekf.stats.applied and ukf.stats.forced == ekf.stats.forced


# ---------------------------------------------------------------------------------- selection
def test_filter_type_parameter_selects_the_estimator():
    nav = NavState(quat_from_euler([0.0, 0.0, 0.3]), np.array([0.7877, 0.1334, 250.0]),
                   np.zeros(3), np.zeros(3), np.zeros(3))
    params = config.validate()
    P0 = initial_covariance(np.array([0.0, 0.0, 0.3]), [0.01] * 3, [1.0] * 3, [0.1] * 3,
                            params.imu)
    assert params["filter.type"] == "ekf"
    assert type(new_filter(params, 0.0, nav, P0).estimator) is ErrorStateEkf
    ukf = config.validate(UKF)
    assert type(new_filter(ukf, 0.0, nav, P0, record=True).estimator) is ErrorStateUkf
    with pytest.raises(ValueError, match="filter.type"):
        config.validate({"filter.type": "pf"})


def test_run_filter_option_maps_to_the_parameter(monkeypatch, tmp_path):
    from ins_gnss_fusion import cli
    from ins_gnss_fusion.app import run as app_run
    seen = {}

    def fake_run_turin(dataset, imu, synth, schedule, params, *args, **kwargs):
        seen["type"] = params["filter.type"]
        raise SystemExit(0)

    monkeypatch.setattr(app_run, "run_turin", fake_run_turin)
    monkeypatch.setattr(app_run, "imu_source",
                        lambda *a: (types.SimpleNamespace(source="-"), None))
    params_file = tmp_path / "p.yaml"
    params_file.write_text("filter:\n  type: ukf\n")
    for flag, want in ((["--filter", "ukf"], "ukf"), ([], "ekf"),
                       (["--params", str(params_file)], "ukf"),
                       (["--params", str(params_file), "--filter", "ekf"], "ekf")):
        with pytest.raises(SystemExit):
            cli.main(["run", "--out", str(tmp_path / "out"), *flag])
        assert seen.pop("type") == want, flag
    assert cli.main(["run", "--filter", "pf", "--out", str(tmp_path / "x")]) == 2


def test_the_node_runs_the_ukf_and_equals_the_offline_run(ros):
    from synthetic_drive import make_drive, messages, offline_inputs
    from test_fusion_node import Harness, _param_init

    from ins_gnss_fusion.core.initialization import from_parameters
    from ins_gnss_fusion.profiles.turin import turin_parameters
    from ins_gnss_fusion.app.offline import OfflineInputs, run_offline
    from ins_gnss_fusion.ros import conversions as cv
    d = make_drive(duration=12.0, rest=4.0, seed=13)
    imu, gnss = messages(d)
    overrides = dict(_param_init(d), sort_window=0.05, output_rate=10.0, **UKF)
    params = config.validate({**turin_parameters(), **overrides})
    h = Harness(overrides)
    try:
        h.feed(imu, gnss)
        h.node.flush()
        h.settle()
        estimator = h.node.engine.filter.estimator
        out = list(h.out["fix"])
    finally:
        h.close()
    assert isinstance(estimator, ErrorStateUkf)
    t, gyro, accel, fixes = offline_inputs(imu, gnss, params)
    _, nav0, P0 = from_parameters(params.init, params.imu)
    res = run_offline(OfflineInputs(params, t, gyro, accel, fixes, (t[0], nav0, P0)), 10.0)
    sol = res.solution
    assert res.stats.applied["gnss_pos"] == len(gnss) and len(out) == len(sol["t"])
    llh = np.array([cv.llh_from_degrees(m.latitude, m.longitude, m.altitude) for m in out])
    ned = earth.llh_delta_to_ned(llh, np.column_stack([sol["lat"], sol["lon"], sol["h"]]))
    assert np.abs(ned).max() < 1e-6


@pytest.mark.parametrize("cls", [ErrorStateEkf, ErrorStateUkf])
def test_the_jump_test_reads_the_receivers_own_velocity_of_the_same_stamp(cls):
    """A refused fix that moved as the same stamp's GNSS velocity says is not a jump of the
    receiver, in both filters: the receiver agrees with itself, so the fix is believed.
    With the previous epoch's velocity (0 m/s) the same fix would be a jump."""
    params = _params()
    nav = NavState(quat_from_euler([0.0, 0.0, 1.2]), np.array([0.7877, 0.1334, 250.0]),
                   np.zeros(3), np.zeros(3), np.zeros(3))
    P0 = initial_covariance([0.0, 0.0, 1.2], [0.01, 0.01, 0.03], [0.1] * 3, [0.1] * 3,
                            params.imu)
    f = cls(FilterConfig(params.imu, cov_interval=0.0), 0.0, nav, P0)
    zero = np.zeros(3)
    f.update([GnssPosition(0.0, nav.llh, 0.25 * np.eye(3), zero),
              GnssVelocity(0.0, zero, 0.01 * np.eye(3), zero)])
    g = earth.gravity(nav.llh[0], nav.llh[2])
    for k in range(1, 201):                                    # 1 s at rest
        f.predict(0.005 * k, (0.0, 0.0, 0.0), (0.0, 0.0, -g))
    # the receiver moved 5 m north in the second and says 5 m/s (with a wide covariance,
    # so the velocity is applied); the INS did not move, so the fix contradicts the INS but
    # not the receiver's own history: it is believed (forced in at once), not a jump
    pos = GnssPosition(f.t, earth.ned_to_llh(np.array([5.0, 0.0, 0.0]), nav.llh),
                       0.25 * np.eye(3), zero)
    vel = GnssVelocity(f.t, np.array([5.0, 0.0, 0.0]), 4.0 * np.eye(3), zero)
    by_kind = {o.kind: o for o in f.update([pos, vel])}
    assert by_kind["gnss_vel"].status == "applied"
    assert by_kind["gnss_pos"].status == "forced"
    assert by_kind["gnss_pos"].reason != "jump" and "gnss_pos" not in f.gate_memory.jumped
    assert np.linalg.norm(earth.llh_delta_to_ned(f.nav.llh, nav.llh)) > 4.0


def test_the_adaptive_noise_scales_the_stated_r_not_the_linearization_error(monkeypatch):
    """The sigma-point filter's R' is the stated R plus the linearization's error; the
    adaptive noise (a scale k on a kind's covariance) multiplies the stated part only:
    S = H P H^T + R' + (k - 1) R. Before, it scaled the whole R'. The model's own split
    first, then the update's use of it, with an error term made large enough to tell."""
    from ins_gnss_fusion.core import gate as gate_module
    from ins_gnss_fusion.core.ukf import CubatureModel
    cfg, nav, P0 = _start_state(100.0)
    f = ErrorStateUkf(cfg, 0.0, nav, P0)
    pos = GnssPosition(0.0, earth.ned_to_llh(np.array([5.0, -3.0, 4.0]), nav.llh),
                       0.25 * np.eye(3), np.array([0.6, -0.4, -0.7]))
    model = f.measurement_model
    model.begin(f)
    try:
        z, H, R_eff, R = model.matrices(f, pos, f.linearization())
    finally:
        model.end(f)
    assert np.array_equal(R, pos.cov_ned)                    # the stated one, apart
    assert np.linalg.eigvalsh(R_eff - R).min() > -1e-12      # the error term: PSD
    # the update with a large error term L and the scale k
    L = 50.0 * np.diag(np.diag(H @ P0[:H.shape[1], :H.shape[1]] @ H.T))
    monkeypatch.setattr(CubatureModel, "matrices",
                        lambda self, filt, m, lin: (z, H, R + L, R))
    k = 4.0
    monkeypatch.setattr(gate_module.InnovationGate, "noise_scale", lambda self, mem, kind: k)
    outcome = f.update([pos])[0]
    P = P0[:H.shape[1], :H.shape[1]]
    S = H @ P @ H.T + L + k * R
    assert outcome.nis == pytest.approx(float(z @ np.linalg.solve(S, z)), rel=1e-9)
    S_whole = H @ P @ H.T + k * (R + L)
    assert outcome.nis > 1.5 * float(z @ np.linalg.solve(S_whole, z))
