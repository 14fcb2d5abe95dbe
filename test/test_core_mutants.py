"""Four behaviours of the core that a mutation run found no other test sees.

* the Joseph-form covariance update (core/ekf.py, ``correct``): on a very precise fix the
  posterior variance is ``P R / (P + R)`` to round-off; ``(I - K H) P`` is 1e-7 to 1e-6 off;
* the sigma-point filter's recorded transition (core/ukf.py, ``CubaturePropagation``): over
  one IMU step it is the EKF's, and with the recorded noise it carries the posterior to the
  prior, as the smoother assumes;
* the online standstill detector (core/standstill.py): the rate or the specific force alone
  says motion;
* the bias estimates (core/error_state.py, ``_inject`` and ``_decay_gm``): a random-walk
  correction stays, a Gauss-Markov one decays with ``exp(-t / tau)``.
"""
import math

import numpy as np
import pytest

from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.aids import ZeroRate
from ins_gnss_fusion.core.attitude import dcm_from_quat, quat_from_euler
from ins_gnss_fusion.core.error_state import FilterConfig
from ins_gnss_fusion.core.error_state_ekf import ErrorStateEkf
from ins_gnss_fusion.core.estimator import NavState, initial_covariance
from ins_gnss_fusion.core.imu_model import ImuErrorModel
from ins_gnss_fusion.core.measurements import GnssPosition
from ins_gnss_fusion.core.standstill import StandstillConfig, StandstillDetector, \
    window_statistics
from ins_gnss_fusion.core.state import BG_GM, BG_RW, POS
from ins_gnss_fusion.core.ukf import ErrorStateUkf

#: a tactical-grade IMU; the gyro Gauss-Markov time is short so that its decay shows in 100 s
IMU = ImuErrorModel(arw=1e-4, vrw=1e-3, gyro_rrw=1e-6, accel_rrw=1e-5, gyro_gm_std=1e-4,
                    gyro_gm_tau=50.0, accel_gm_std=1e-3, accel_gm_tau=200.0,
                    gyro_turn_on_std=1e-4, accel_turn_on_std=1e-3)
#: a turning, accelerating car: raw rate (rad/s) and specific force (m/s^2), body FRD
TURN = ((0.02, -0.01, 0.3), (1.5, 0.8, -9.7))
EULER = np.array([0.05, -0.03, 1.2])
NAV = NavState(quat_from_euler(EULER), np.array([0.7877, 0.1334, 250.0]),
               np.array([8.0, 6.0, -0.2]), np.array([2e-4, -1e-4, 5e-5]),
               np.array([0.02, -0.01, 0.03]))


def _in_sigmas(phi, sigma_from, sigma_to):
    """``phi`` in sigmas: entry (i, j) is what one sigma of state j makes of state i."""
    return phi * sigma_from[None, :] / sigma_to[:, None]


# ---------------------------------------------------------------------------------- Joseph
def test_a_precise_fix_leaves_the_variance_p_r_over_p_plus_r_to_round_off():
    # uncorrelated prior, a fix 1e-10 of the position variance: the closed form is exact
    # to an ulp; (I - K H) P loses the digits of 1 - K (1e-7 to 1e-6 here), the Joseph form not
    sigma = np.array([5e-3] * 3 + [3.0, 4.0, 7.0] + [0.1] * 3 + [1e-4] * 6 + [1e-3] * 6)
    P0 = np.diag(sigma ** 2)
    filt = ErrorStateEkf(FilterConfig(IMU, gate_probability=None), 0.0, NAV, P0)
    p = sigma[POS] ** 2
    r = 1e-10 * p
    fix = GnssPosition(0.0, earth.ned_to_llh(np.array([0.5, -0.3, 0.4]), NAV.llh), np.diag(r))
    (outcome,) = filt.update([fix])
    assert outcome.status == "applied", outcome
    P = filt.covariance
    want = p * r / (p + r)
    error = np.abs(np.diag(P)[POS] - want) / want
    assert error.max() < 1e-12, f"posterior variance off P R / (P + R) by {error} (relative)"
    # the other states see nothing of it, and the posterior is a covariance
    others = np.ones(P0.shape[0], dtype=bool)
    others[POS] = False
    np.testing.assert_allclose(P[np.ix_(others, others)], P0[np.ix_(others, others)],
                               rtol=1e-12, atol=0)
    assert np.array_equal(P, P.T)
    np.linalg.cholesky(P)
    assert np.linalg.eigvalsh(P).min() > 0.5 * want.min()


# ---------------------------------------------------------------------------------- UKF phi
def _typical_covariance():
    """Roll, pitch 0.01 rad, yaw 0.03 rad; 1, 1, 2 m; 0.1 m/s; the IMU's bias priors."""
    return initial_covariance(EULER, [0.01, 0.01, 0.03], [1.0, 1.0, 2.0], [0.1] * 3, IMU)


def _one_imu_step(cls, P0):
    """The record of one IMU step (the covariance at every sample) of a filter ``cls``."""
    cfg = FilterConfig(IMU, cov_interval=0.0, gate_probability=None)
    filt = cls(cfg, 0.0, NAV, P0, record=True)
    filt.predict(0.005, *TURN)
    assert len(filt.record) == 2, filt.record
    return filt.record


def test_the_ukf_records_the_ekfs_transition_over_one_imu_step():
    # the same state and step; the UKF's phi is the regression of its propagated points,
    # the EKF's the series of F: they agree to first order, ~5e-6 sigma per sigma here
    # (the EKF's F at the step's end), where a phi 1 % off is 1e-2
    P0 = _typical_covariance()
    ekf = _one_imu_step(ErrorStateEkf, P0)[1]
    ukf = _one_imu_step(ErrorStateUkf, P0)[1]
    sigma_from, sigma_to = np.sqrt(np.diag(P0)), np.sqrt(np.diag(ukf.p_prior))
    diff = np.abs(_in_sigmas(ukf.phi, sigma_from, sigma_to)
                  - _in_sigmas(ekf.phi, sigma_from, sigma_to))
    worst = tuple(int(k) for k in np.unravel_index(diff.argmax(), diff.shape))
    assert diff.max() < 1e-4, f"UKF phi off the EKF's by {diff.max():.3g} sigma at {worst}"


def test_the_ukf_records_a_transition_that_carries_the_posterior_to_the_prior():
    # the smoother's model of a step: p_prior = phi p_post phi^T + qd. For the UKF it holds
    # to the nonlinearity over the points' spread (3e-8 of a sigma^2 here); a phi 1 % off
    # breaks it by 2e-2
    start, step = _one_imu_step(ErrorStateUkf, _typical_covariance())
    model = step.phi @ start.p_post @ step.phi.T + step.qd
    sigma = np.sqrt(np.diag(step.p_prior))
    off = np.abs(model - step.p_prior) / np.outer(sigma, sigma)
    assert off.max() < 1e-6, f"phi P phi^T + qd off the UKF's prior by {off.max():.3g}"


# ---------------------------------------------------------------------------------- standstill
RATE = 100.0                  # Hz
GRAVITY = StandstillConfig().gravity


def _samples(seconds, gyro_z, sway):
    """Samples of a sensor turning at ``gyro_z`` rad/s and swaying by ``sway`` m/s^2.

    Stamps (s), rates (rad/s) and specific forces (m/s^2, FRD): the yaw rate constant, the
    sway forward at 1 Hz, gravity down.
    """
    t = np.arange(int(seconds * RATE)) / RATE
    gyro = np.zeros((t.size, 3))
    gyro[:, 2] = gyro_z
    accel = np.zeros((t.size, 3))
    accel[:, 0] = sway * np.sin(2.0 * math.pi * t)
    accel[:, 2] = -GRAVITY
    return t, gyro, accel


@pytest.mark.parametrize("gyro_z, sway, moving", [
    (0.0, 0.0, "nothing"),
    (0.05, 0.0, "the rate only"),
    (0.0, 1.0, "the specific force only"),
], ids=["still", "rate", "force"])
def test_either_criterion_alone_means_motion(gyro_z, sway, moving):
    cfg = StandstillConfig()
    t, gyro, accel = _samples(4.0, gyro_z, sway)
    # the premise, in the detector's own statistics: one criterion says motion, and only it
    stats = window_statistics(t, gyro, accel, cfg)
    assert (stats.accel_norm <= cfg.accel_norm_max).all()
    np.testing.assert_array_equal(stats.gyro_rate > cfg.gyro_rate_max, gyro_z != 0.0)
    np.testing.assert_array_equal(stats.accel_dev > cfg.accel_dev_max, sway != 0.0)
    det = StandstillDetector(cfg)
    still = np.array([det.update(tk, g, a) for tk, g, a in zip(t, gyro, accel)])
    assert det.decisions >= 3 * cfg.blocks
    decided = t >= cfg.window + cfg.block
    if moving == "nothing":
        assert still[decided].all()
    else:
        assert not still.any(), f"{moving} moving, yet still at {t[still][:3]} s"


# ---------------------------------------------------------------------------------- biases
def test_a_random_walk_bias_correction_stays_and_a_gauss_markov_one_decays():
    # at rest, level, north: a ZARU that sees the gyro two sigma off its prior bias corrects
    # both bias states (equal priors: about half each); then 100 s of prediction without
    # updates: the random-walk part of the estimate stays, the Gauss-Markov part decays
    lat = 0.7877
    nav = NavState(quat_from_euler(np.zeros(3)), np.array([lat, 0.1334, 250.0]), np.zeros(3),
                   NAV.gyro_bias, NAV.accel_bias)
    P0 = initial_covariance(np.zeros(3), [0.01, 0.01, 0.03], [1.0, 1.0, 2.0], [0.1] * 3, IMU)
    filt = ErrorStateEkf(FilterConfig(IMU, gate_probability=None), 0.0, nav, P0, record=True)
    w_ie_b = dcm_from_quat(nav.quat) @ earth.rate_ie_n(lat)
    raw = w_ie_b + nav.gyro_bias + np.array([3e-4, -3e-4, 3e-4])
    (outcome,) = filt.update([ZeroRate(0.0, raw, 1e-6)])
    assert outcome.status == "applied", outcome
    dx = filt.record[-1].dx
    d_rw, d_gm = dx[BG_RW], dx[BG_GM]
    assert (np.abs(d_rw) > 1e-4).all() and (np.abs(d_gm) > 1e-4).all(), dx
    after = filt.nominal
    np.testing.assert_allclose(after.gyro_bias, nav.gyro_bias + d_rw + d_gm, rtol=0,
                               atol=1e-15, err_msg="both corrections go into the total")
    np.testing.assert_allclose(after.gyro_gm, d_gm, rtol=0, atol=1e-15,
                               err_msg="only the Gauss-Markov correction is its part")
    accel = dcm_from_quat(nav.quat) @ np.array([0.0, 0.0, -earth.gravity(lat, 250.0)]) \
        + nav.accel_bias
    t = np.arange(1, int(100.0 * RATE) + 1) / RATE
    for tk in t.tolist():
        filt.predict(tk, raw.tolist(), accel.tolist())
    later = filt.nominal
    rw_part = np.array(later.gyro_bias) - np.array(later.gyro_gm)
    drift = np.abs(rw_part - (nav.gyro_bias + d_rw)).max()
    assert drift <= 1e-12 * np.abs(d_rw).min(), f"the random-walk estimate moved by {drift}"
    decay = np.exp(-t[-1] / IMU.gyro_gm_tau)
    np.testing.assert_allclose(later.gyro_gm, d_gm * decay, rtol=1e-10, atol=0,
                               err_msg="the Gauss-Markov estimate decays with exp(-t / tau)")
    np.testing.assert_allclose(later.gyro_bias, nav.gyro_bias + d_rw + d_gm * decay,
                               rtol=1e-12, atol=0, err_msg="the total gyro bias estimate")
