"""Tests of ``ins_gnss_fusion.core.imu_model`` (and ``analysis.allan``).

Statistical checks run on long static synthetic records with fixed seeds; each bound is a
multiple ``K_SIGMA`` of the one-sigma sampling error stated next to it, so a correct
simulator passes with a wide margin and a wrong density, discretization or unit (a factor
sqrt(2), sqrt(dt), a missing square root) fails.
"""
import dataclasses

import numpy as np

from ins_gnss_fusion.data.turin import ekinox_model
import pytest

from ins_gnss_fusion.analysis.allan import adev_relative_sigma, allan_deviation
from ins_gnss_fusion.core.imu_model import ImuErrorModel
from ins_gnss_fusion.data.turin import EKINOX

K_SIGMA = 4.0
RATE = 100.0  # Hz
HOURS = 4.0
SEED = 20190401


@pytest.fixture(scope="module")
def static_t():
    n = int(HOURS * 3600 * RATE)
    return np.arange(n) / RATE


def _simulate_static(model, t, seed=SEED):
    zeros = np.zeros((t.size, 3))
    return model.simulate(t, zeros, zeros, seed=seed)


# ------------------------------------------------------------------------------------------
# Allan deviation helper
# ------------------------------------------------------------------------------------------

def test_allan_deviation_closed_forms():
    # A constant has zero ADEV; a linear ramp y = c t has ADEV c tau / sqrt(2).
    dt = 0.01
    t = np.arange(10000) * dt
    tau, adev = allan_deviation(np.full(t.size, 3.0), dt, m=[1, 10, 100])
    np.testing.assert_allclose(adev, 0.0, atol=1e-12)
    tau, adev = allan_deviation(2.0 * t, dt, m=[1, 10, 100])
    np.testing.assert_allclose(tau, [0.01, 0.1, 1.0])
    np.testing.assert_allclose(adev, 2.0 * tau / np.sqrt(2.0), rtol=1e-9)
    # A square wave of period 2 tau0 (+a, -a): the m = 1 cluster differences are 2a.
    y = np.where(np.arange(1000) % 2 == 0, 1.0, -1.0)
    _, adev = allan_deviation(y, 1.0, m=[1])
    np.testing.assert_allclose(adev, np.sqrt(2.0), rtol=1e-12)


# ------------------------------------------------------------------------------------------
# (a) white noise: ADEV(tau) = N / sqrt(tau), so ADEV(1 s) = arw
# ------------------------------------------------------------------------------------------

def test_white_noise_adev_equals_density(static_t):
    model = ImuErrorModel.error_free().with_(arw=EKINOX.arw, vrw=EKINOX.vrw)
    gyro, accel, errors = _simulate_static(model, static_t)
    n = static_t.size
    m = np.array([1, 10, 100, 1000])
    for meas, density in ((gyro, EKINOX.arw), (accel, EKINOX.vrw)):
        tau, adev = allan_deviation(meas, 1.0 / RATE, m=m)
        expected = density[None, :] / np.sqrt(tau[:, None])
        # Bound: K_SIGMA x the one-sigma relative error 1/sqrt(2 edf) of an ADEV estimate,
        # edf of the overlapping estimator for white rate noise (NIST SP 1065, Table 5):
        # 0.48 % at tau = 1 s for 4 h of data.
        bound = K_SIGMA * adev_relative_sigma(n, m, "white")[:, None]
        rel = adev / expected - 1.0
        print(f"white: ADEV(1 s) / density - 1 = {rel[2]} (bound {bound[2, 0]:.4f})")
        assert np.all(np.abs(rel) < bound)
    np.testing.assert_array_equal(gyro, errors.gyro_white)


# ------------------------------------------------------------------------------------------
# (b) rate random walk: ADEV = K sqrt(tau / 3), slope +1/2
# ------------------------------------------------------------------------------------------

def test_random_walk_adev_slope_and_level(static_t):
    k_gyro = np.array([1e-6, 2e-6, 4e-6])
    k_accel = np.array([1e-4, 3e-4, 2e-4])
    model = ImuErrorModel.error_free().with_(gyro_rrw=k_gyro, accel_rrw=k_accel)
    gyro, accel, errors = _simulate_static(model, static_t)
    n = static_t.size
    m = np.array([100, 300, 1000, 3000, 10000, 30000])  # tau = 1 .. 300 s
    for meas, k in ((gyro, k_gyro), (accel, k_accel)):
        tau, adev = allan_deviation(meas, 1.0 / RATE, m=m)
        expected = k[None, :] * np.sqrt(tau[:, None] / 3.0)
        # edf for random-walk rate noise is about T / tau (NIST SP 1065, Table 5):
        # one-sigma 1/sqrt(2 edf) = 0.6 % at 1 s, 10 % at 300 s.
        sigma = adev_relative_sigma(n, m, "random_walk")[:, None]
        rel = adev / expected - 1.0
        print(f"random walk: ADEV / (K sqrt(tau/3)) - 1 =\n{rel}\nsigma {sigma[:, 0]}")
        assert np.all(np.abs(rel) < K_SIGMA * sigma)
        slope = np.polyfit(np.log(tau), np.log(adev), 1)[0]
        # The slope is fixed mostly by the two ends: its error is about the relative error
        # at the top, over the log span of tau.
        slope_bound = K_SIGMA * sigma[-1, 0] / np.log(tau[-1] / tau[0])
        print(f"random walk slopes {slope} (bound +-{slope_bound:.3f})")
        assert np.all(np.abs(slope - 0.5) < slope_bound)
    np.testing.assert_array_equal(gyro, errors.gyro_rw)
    np.testing.assert_array_equal(errors.gyro_rw[0], 0.0)


# ------------------------------------------------------------------------------------------
# (c) Gauss-Markov: std, autocorrelation at lag tau = 1/e, driving PSD = 2 std^2 / tau
# ------------------------------------------------------------------------------------------

def test_gauss_markov_std_autocorrelation_and_psd(static_t):
    model = ekinox_model().with_(
        gyro_bias=0.0, accel_bias=0.0, arw=0.0, vrw=0.0, gyro_rrw=0.0, accel_rrw=0.0,
        gyro_turn_on_std=0.0, accel_turn_on_std=0.0)
    gyro, accel, errors = _simulate_static(model, static_t)
    np.testing.assert_array_equal(gyro, errors.gyro_gm)
    np.testing.assert_array_equal(accel, errors.accel_gm)
    dt = 1.0 / RATE
    duration = static_t[-1] - static_t[0] + dt
    n = static_t.size
    for b, std, tau, psd in ((gyro, model.gyro_gm_std, model.gyro_gm_tau, model.gyro_gm_psd),
                             (accel, model.accel_gm_std, model.accel_gm_tau,
                              model.accel_gm_psd)):
        # Sample std (known zero mean): effective number of independent samples
        # T / (2 tau), relative one-sigma error of a std 1/sqrt(2 n_eff) (2.6 % for the
        # gyros' 10 s over 4 h).
        s = np.sqrt(np.mean(b * b, axis=0))
        n_eff = duration / (2.0 * tau)
        rel = s / std - 1.0
        print(f"GM std / std - 1 = {rel}, bound {K_SIGMA / np.sqrt(2.0 * n_eff)}")
        assert np.all(np.abs(rel) < K_SIGMA / np.sqrt(2.0 * n_eff))
        # Autocorrelation at lag tau: e^-1. Bartlett's variance of a sample autocorrelation
        # of an AR(1) process with phi = e^(-dt/tau) at lag L:
        # (1/n) [(1 + phi^2)(1 - phi^(2L)) / (1 - phi^2) - 2 L phi^(2L)].
        lag = np.rint(tau / dt).astype(int)
        phi = np.exp(-dt / tau)
        for j in range(3):
            r = np.sum(b[:-lag[j], j] * b[lag[j]:, j]) / np.sum(b[:, j] ** 2)
            p2 = phi[j] ** 2
            var = ((1 + p2) * (1 - p2 ** lag[j]) / (1 - p2) - 2 * lag[j] * p2 ** lag[j]) / n
            print(f"GM axis {j}: r(tau) = {r:.4f}, e^-1 = {np.exp(-1):.4f}, "
                  f"sigma {np.sqrt(var):.4f}")
            assert abs(r - np.exp(-1.0)) < K_SIGMA * np.sqrt(var)
        # Driving noise: w_k = b_k - phi b_{k-1} has variance std^2 (1 - phi^2) ~ psd dt;
        # its sample variance over n samples has relative error sqrt(2/n).
        w = b[1:] - phi * b[:-1]
        q_hat = np.mean(w * w, axis=0) / dt
        np.testing.assert_allclose(psd, 2.0 * std ** 2 / tau, rtol=1e-15)
        rel = q_hat / (std ** 2 * -np.expm1(-2 * dt / tau) / dt) - 1.0
        assert np.all(np.abs(rel) < K_SIGMA * np.sqrt(2.0 / n))
        assert np.all(np.abs(q_hat / psd - 1.0) < K_SIGMA * np.sqrt(2.0 / n) + dt / tau)
    # First value stationary: b_0 / std over many seeds is N(0, 1).
    t2 = np.arange(2) * dt
    first = np.array([_simulate_static(model, t2, seed=s)[2].gyro_gm[0] for s in range(400)])
    z = first / model.gyro_gm_std
    assert abs(np.std(z) - 1.0) < K_SIGMA / np.sqrt(2 * z.size)


def test_gauss_markov_nonuniform_time_matches_the_filter_path():
    # The loop used for a non-constant step and lfilter for a constant one discretize the
    # same process: on a time grid jittered by 1e-5 of a step (beyond the 1e-6 tolerance)
    # with the same normal draws, the results differ only at the 1e-5 level.
    model = ImuErrorModel.error_free().with_(gyro_gm_std=[1e-5, 2e-5, 3e-5],
                                             gyro_gm_tau=[0.5, 2.0, 10.0])
    t = np.arange(20000) / 200.0
    t_jit = t + 1e-5 / 200.0 * np.sin(np.arange(t.size))
    _, _, e_uni = _simulate_static(model, t, seed=3)
    _, _, e_jit = _simulate_static(model, t_jit, seed=3)
    assert not np.array_equal(e_uni.gyro_gm, e_jit.gyro_gm)
    np.testing.assert_allclose(e_jit.gyro_gm, e_uni.gyro_gm, atol=1e-4 * 3e-5)


# ------------------------------------------------------------------------------------------
# (d) constant bias and turn-on
# ------------------------------------------------------------------------------------------

def test_constant_bias_with_turn_on_over_seeds():
    model = ekinox_model().with_(arw=0.0, vrw=0.0, gyro_rrw=0.0, accel_rrw=0.0,
                                         gyro_gm_std=0.0, accel_gm_std=0.0)
    t = np.arange(5) / 200.0
    n_seeds = 500
    g_bias, a_bias = [], []
    for seed in range(n_seeds):
        gyro, accel, errors = _simulate_static(model, t, seed=seed)
        # constant over the record, and what the errors say
        np.testing.assert_array_equal(gyro, np.broadcast_to(gyro[0], gyro.shape))
        np.testing.assert_allclose(gyro[0], EKINOX.gb_sta + errors.gyro_turn_on, rtol=1e-15)
        np.testing.assert_allclose(accel[0], EKINOX.ab_sta + errors.accel_turn_on,
                                   rtol=1e-15)
        g_bias.append(gyro[0])
        a_bias.append(accel[0])
    for draws, centre, std in ((np.array(g_bias), EKINOX.gb_sta, 5e-5),
                               (np.array(a_bias), EKINOX.ab_sta, 5e-3)):
        # mean: one-sigma std/sqrt(n); sample std: one-sigma relative 1/sqrt(2 n)
        assert np.all(np.abs(draws.mean(axis=0) - centre) < K_SIGMA * std / np.sqrt(n_seeds))
        assert np.all(np.abs(draws.std(axis=0) / std - 1.0)
                      < K_SIGMA / np.sqrt(2.0 * n_seeds))
    # the draws of different axes and of gyro vs accel are uncorrelated
    corr = np.corrcoef(np.hstack([g_bias, a_bias]).T)
    assert np.all(np.abs(corr - np.eye(6)) < K_SIGMA / np.sqrt(n_seeds))


def test_seeds_reproducible_and_components_independent():
    model = ekinox_model()
    t = np.arange(2000) / 200.0
    rng = np.random.default_rng(5)
    w = rng.normal(0.0, 0.3, (t.size, 3))
    f = rng.normal(0.0, 2.0, (t.size, 3)) + [0.0, 0.0, -9.8]
    g1, a1, e1 = model.simulate(t, w, f, seed=7)
    g2, a2, e2 = model.simulate(t, w, f, seed=7)
    np.testing.assert_array_equal(g1, g2)
    np.testing.assert_array_equal(a1, a2)
    g3, _, _ = model.simulate(t, w, f, seed=8)
    assert not np.allclose(g1, g3)
    # A generator works too and is reproducible from its own seed.
    g4, _, _ = model.simulate(t, w, f, rng=np.random.default_rng(11))
    g5, _, _ = model.simulate(t, w, f, rng=np.random.default_rng(11))
    np.testing.assert_array_equal(g4, g5)
    # Switching the white noise off leaves the other components' realization unchanged.
    _, _, e6 = model.with_(arw=0.0, vrw=0.0).simulate(t, w, f, seed=7)
    np.testing.assert_array_equal(e6.gyro_gm, e1.gyro_gm)
    np.testing.assert_array_equal(e6.accel_rw, e1.accel_rw)
    np.testing.assert_array_equal(e6.gyro_turn_on, e1.gyro_turn_on)
    # measurement = truth + every component
    np.testing.assert_allclose(g1, w + e1.total_gyro_bias() + e1.gyro_white, atol=1e-15)
    np.testing.assert_allclose(a1, f + e1.total_accel_bias() + e1.accel_white, atol=1e-14)


# ------------------------------------------------------------------------------------------
# (e) scale factor and non-orthogonality, (f) compensation
# ------------------------------------------------------------------------------------------

SCALE_G = np.array([[1e-3, 2e-4, -3e-4],
                    [1e-4, -2e-3, 5e-4],
                    [-4e-4, 3e-4, 5e-4]])
SCALE_A = np.array([[-5e-4, 1e-4, 2e-4],
                    [-3e-4, 1.5e-3, -1e-4],
                    [2e-4, 4e-4, -1e-3]])


def _deterministic_model():
    return ImuErrorModel.error_free().with_(gyro_bias=EKINOX.gb_sta, accel_bias=EKINOX.ab_sta,
                                            gyro_scale=SCALE_G, accel_scale=SCALE_A)


def test_scale_and_nonorthogonality_closed_form():
    model = _deterministic_model()
    rng = np.random.default_rng(2)
    t = np.arange(100) / 200.0
    w = rng.normal(0.0, 1.0, (t.size, 3))
    f = rng.normal(0.0, 5.0, (t.size, 3))
    gyro, accel, _ = model.simulate(t, w, f, seed=0)
    for meas, true, s, b in ((gyro, w, SCALE_G, EKINOX.gb_sta),
                             (accel, f, SCALE_A, EKINOX.ab_sta)):
        # written out per axis: x~ = (1 + K_x) x + G_xy y + G_xz z + b_x, and so on
        x, y, z = true.T
        expected = np.column_stack([
            (1 + s[0, 0]) * x + s[0, 1] * y + s[0, 2] * z + b[0],
            s[1, 0] * x + (1 + s[1, 1]) * y + s[1, 2] * z + b[1],
            s[2, 0] * x + s[2, 1] * y + (1 + s[2, 2]) * z + b[2],
        ])
        np.testing.assert_allclose(meas, expected, rtol=0, atol=1e-14)
    # A (3,) scale is the diagonal K alone.
    diag = ImuErrorModel(gyro_scale=[1e-3, 2e-3, 3e-3])
    np.testing.assert_array_equal(diag.gyro_scale, np.diag([1e-3, 2e-3, 3e-3]))


def test_compensate_inverts_the_deterministic_part():
    model = _deterministic_model()
    rng = np.random.default_rng(4)
    t = np.arange(100) / 200.0
    w = rng.normal(0.0, 1.0, (t.size, 3))
    f = rng.normal(0.0, 5.0, (t.size, 3))
    gyro, accel, _ = model.simulate(t, w, f, seed=0)
    g, a = model.compensate(gyro, accel, EKINOX.gb_sta, EKINOX.ab_sta)
    np.testing.assert_allclose(g, w, rtol=0, atol=1e-14)
    np.testing.assert_allclose(a, f, rtol=0, atol=1e-13)
    g1, a1 = model.compensate(gyro[7], accel[7], EKINOX.gb_sta, EKINOX.ab_sta)
    assert g1.shape == (3,) and a1.shape == (3,)
    np.testing.assert_allclose(g1, w[7], atol=1e-14)
    np.testing.assert_allclose(a1, f[7], atol=1e-13)
    # With time-varying biases (random walk and Gauss-Markov, white noise off), the
    # per-sample true bias of the errors record compensates exactly.
    noisy = model.with_(gyro_rrw=1e-5, accel_rrw=1e-3, gyro_gm_std=1e-4, accel_gm_std=1e-2,
                        gyro_turn_on_std=5e-5, accel_turn_on_std=5e-3)
    gyro, accel, errors = noisy.simulate(t, w, f, seed=1)
    g, a = noisy.compensate(gyro, accel, errors.total_gyro_bias(), errors.total_accel_bias())
    np.testing.assert_allclose(g, w, atol=1e-14)
    np.testing.assert_allclose(a, f, atol=1e-13)
    # compensation with a wrong scale leaves a residual of the size of S x
    g_wrong, _ = ImuErrorModel.error_free().compensate(gyro, accel, errors.total_gyro_bias(),
                                                       errors.total_accel_bias())
    assert np.max(np.abs(g_wrong - w)) > 1e-3


# ------------------------------------------------------------------------------------------
# (g) the filter's noise intensities; Ekinox mapping; validation
# ------------------------------------------------------------------------------------------

def test_noise_psd_order_and_values():
    model = ekinox_model()
    psd = model.noise_psd()
    assert psd.shape == (18,)
    hour = 3600.0
    np.testing.assert_allclose(psd[0:3], np.array(EKINOX.arw) ** 2, rtol=1e-15)
    np.testing.assert_allclose(psd[3:6], np.array(EKINOX.gb_dyn) ** 2 / hour, rtol=1e-14)
    np.testing.assert_allclose(psd[6:9], 2 * np.array(EKINOX.gb_dyn) ** 2 / 10.0, rtol=1e-14)
    np.testing.assert_allclose(psd[9:12], np.array(EKINOX.vrw) ** 2, rtol=1e-15)
    np.testing.assert_allclose(psd[12:15], np.array(EKINOX.ab_dyn) ** 2 / hour, rtol=1e-14)
    np.testing.assert_allclose(psd[15:18],
                               2 * np.array(EKINOX.ab_dyn) ** 2 / np.array([0.5, 2.0, 1.0]),
                               rtol=1e-14)
    # ... and not NaveGo's *_psd fields squared (they disagree with dyn and corr)
    assert not np.allclose(psd[6:9], np.array(EKINOX.gb_psd) ** 2, rtol=0.5)
    # distinguishable slots: a model with only one non-zero figure fills only its slot
    for i, name in enumerate(["arw", "gyro_rrw", None, "vrw", "accel_rrw", None]):
        if name is None:
            continue
        one = ImuErrorModel.error_free().with_(**{name: [1.0, 2.0, 3.0]}).noise_psd()
        expected = np.zeros(18)
        expected[3 * i:3 * i + 3] = [1.0, 4.0, 9.0]
        np.testing.assert_array_equal(one, expected)
    gm = ImuErrorModel.error_free().with_(gyro_gm_std=2.0, gyro_gm_tau=4.0).noise_psd()
    np.testing.assert_array_equal(gm[6:9], 2.0)  # 2 * 2^2 / 4
    np.testing.assert_array_equal(np.delete(gm, [6, 7, 8]), 0.0)
    gm = ImuErrorModel.error_free().with_(accel_gm_std=3.0, accel_gm_tau=2.0).noise_psd()
    np.testing.assert_array_equal(gm[15:18], 9.0)  # 2 * 3^2 / 2
    np.testing.assert_array_equal(gm[:15], 0.0)


def test_ekinox_mapping_and_choices():
    model = ekinox_model()
    np.testing.assert_array_equal(model.gyro_bias, EKINOX.gb_sta)
    np.testing.assert_array_equal(model.accel_bias, EKINOX.ab_sta)
    np.testing.assert_array_equal(model.gyro_gm_std, EKINOX.gb_dyn)
    np.testing.assert_array_equal(model.accel_gm_tau, EKINOX.ab_corr)
    np.testing.assert_allclose(model.gyro_rrw * 60.0, EKINOX.gb_dyn, rtol=1e-15)
    np.testing.assert_allclose(model.accel_rrw * 60.0, EKINOX.ab_dyn, rtol=1e-15)
    np.testing.assert_array_equal(model.gyro_turn_on_std, 5e-5)
    np.testing.assert_array_equal(model.accel_turn_on_std, 5e-3)
    np.testing.assert_array_equal(model.gyro_scale, np.zeros((3, 3)))
    assert model == ImuErrorModel.from_navego(EKINOX)
    assert model != ImuErrorModel.error_free()
    assert model.with_(arw=0.0) != model
    with pytest.raises(ValueError):  # read-only arrays
        model.arw[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.arw = np.zeros(3)


@pytest.mark.parametrize("bad", [dict(arw=-1.0), dict(gyro_gm_tau=0.0), dict(vrw=[1.0, 2.0]),
                                 dict(gyro_scale=-np.eye(3)), dict(accel_bias=np.nan)])
def test_invalid_parameters_are_rejected(bad):
    with pytest.raises(ValueError):
        ImuErrorModel(**bad)


def test_simulate_rejects_bad_input():
    model = ekinox_model()
    with pytest.raises(ValueError):
        model.simulate(np.array([0.0, 0.0, 0.1]), np.zeros((3, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError):
        model.simulate(np.arange(4.0), np.zeros((3, 3)), np.zeros((4, 3)))
