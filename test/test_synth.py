"""Tests of ``ins_gnss_fusion.data.synth``: truth interpolation, IMU synthesis, and the
strapdown mechanization run on the synthesized IMU (error-free and with the Ekinox errors).

Figures are printed (``pytest -s``) as well as asserted.
"""
import time
from pathlib import Path

import numpy as np

from ins_gnss_fusion.data.turin import ekinox_model
import pytest

from ins_gnss_fusion.core import attitude, earth, mechanization
from ins_gnss_fusion.core.imu_model import ImuErrorModel
from ins_gnss_fusion.data.synth import synthesize_imu
from ins_gnss_fusion.data.turin import Reference, load_reference

REF_PATH = Path(__file__).resolve().parents[1] / "bags" / "turin" / "ref.mat"
RATE = 200.0
K60 = int(60 * RATE)  # sample index 60 s after the start
K_SIGMA = 4.0


@pytest.fixture(scope="module")
def ref():
    return load_reference(REF_PATH)


@pytest.fixture(scope="module")
def clean(ref):
    start = time.perf_counter()
    result = synthesize_imu(ref, None)
    print(f"\nsynthesize_imu (error-free, whole drive): {time.perf_counter() - start:.2f} s")
    return result


@pytest.fixture(scope="module")
def ekinox(ref):
    start = time.perf_counter()
    result = synthesize_imu(ref, seed=0)
    print(f"\nsynthesize_imu (Ekinox errors, whole drive): {time.perf_counter() - start:.2f} s")
    return result


def _integrate(truth, gyro, accel):
    start = time.perf_counter()
    states = mechanization.integrate(truth.state(0), truth.t, gyro, accel)
    print(f"mechanization.integrate over {truth.t.size} samples: "
          f"{time.perf_counter() - start:.2f} s")
    return states


def _position_error(states, truth):
    """3-D distance in ECEF (m), the paper's E_XYZ."""
    return np.linalg.norm(earth.llh_to_ecef(states[:, 4:7]) - earth.llh_to_ecef(truth.llh),
                          axis=1)


def _attitude_error_n(states, truth):
    """psi in NED (rad): C_b^n(estimated) = (I - [psi x]) C_b^n(true) to first order.

    ``A(conj(q_est) (x) q_true) = C_b^n(est) C_n^b(true) = I - [psi x]``, and
    ``A(quat_from_rotvec(r)) = I - [r x]`` to first order, so psi = rotvec(conj(q_est) q_true).
    """
    dq = attitude.quat_mult(attitude.quat_conj(states[:, :4]), truth.quat)
    return attitude.rotvec_from_quat(dq)


# ------------------------------------------------------------------------------------------
# Truth interpolation
# ------------------------------------------------------------------------------------------

def test_truth_passes_through_the_reference(ref, clean):
    truth = clean.truth
    assert truth.t.size == int(round((ref.t[-1] - ref.t[0]) * RATE)) + 1
    np.testing.assert_allclose(np.diff(truth.t), 1.0 / RATE, rtol=1e-6)
    k = np.searchsorted(truth.t, ref.t)
    np.testing.assert_array_equal(truth.t[k], ref.t)
    np.testing.assert_allclose(truth.llh[k, :2], ref.llh[:, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(truth.llh[k, 2], ref.h, rtol=0, atol=1e-6)
    d_euler = attitude.wrap_angle(truth.euler[k] - ref.euler)
    assert np.max(np.abs(d_euler)) < 1e-9
    # the quaternion is the one of those angles
    d_q = attitude.wrap_angle(attitude.euler_from_quat(truth.quat[k]) - ref.euler)
    assert np.max(np.abs(d_q)) < 1e-9


def test_truth_velocity_is_the_derivative_of_the_position(ref, clean):
    truth = clean.truth
    # Central differences of the interpolated position, mapped to NED, agree with vel_n to
    # the differencing error (dt^2/6 x the third derivative: well below 1 mm/s).
    llh = truth.llh
    m, n = earth.radii(llh[1:-1, 0])
    d = (llh[2:] - llh[:-2]) * (RATE / 2.0)
    v_fd = np.column_stack([(m + llh[1:-1, 2]) * d[:, 0],
                            (n + llh[1:-1, 2]) * np.cos(llh[1:-1, 0]) * d[:, 1], -d[:, 2]])
    err = np.max(np.abs(v_fd - truth.vel_n[1:-1]))
    print(f"\nmax |finite-difference velocity - truth velocity| = {err:.2e} m/s")
    assert err < 1e-3
    # ref.vel is not the derivative of ref's positions (NOTICE.md): ~0.1 m/s RMS apart.
    k = np.searchsorted(truth.t, ref.t)
    diff = truth.vel_n[k] - ref.vel_n
    rms_axes = np.sqrt(np.mean(diff ** 2, axis=0))
    rms_3d = np.sqrt(np.mean(np.sum(diff ** 2, axis=1)))
    print(f"RMS(ref.vel - derivative of positions): N E D = {rms_axes} m/s, 3-D {rms_3d:.3f}")
    assert 0.05 < rms_3d < 0.3


def test_synthesized_imu_describes_itself(ref, clean, ekinox):
    imu = ekinox.imu
    assert imu.synthesized and imu.sha256 is None and imu.original is None
    assert imu.freq == RATE
    assert "synthesized from ref.mat at 200 Hz" in imu.source
    assert "Ekinox" in imu.source and "seed 0" in imu.source
    assert "error-free" in clean.imu.source and clean.errors is None and clean.model is None
    assert ekinox.model == ekinox_model()
    np.testing.assert_array_equal(imu.t, clean.truth.t)
    assert imu.gyro.shape == imu.accel.shape == (imu.t.size, 3)
    assert not imu.gyro.flags.writeable
    # the noisy IMU is the clean one plus exactly the recorded errors
    np.testing.assert_array_equal(ekinox.gyro_true, clean.imu.gyro)
    e = ekinox.errors
    np.testing.assert_allclose(imu.gyro - clean.imu.gyro, e.total_gyro_bias() + e.gyro_white,
                               atol=1e-15)
    np.testing.assert_allclose(imu.accel - clean.imu.accel,
                               e.total_accel_bias() + e.accel_white, atol=1e-12)
    # reproducible; another seed differs
    again = synthesize_imu(ref, seed=0)
    np.testing.assert_array_equal(again.imu.gyro, imu.gyro)
    other = synthesize_imu(ref, seed=1)
    assert not np.allclose(other.imu.gyro, imu.gyro)
    assert "seed 1" in other.imu.source
    custom = synthesize_imu(ref, ekinox_model().with_(arw=0.0), seed=2)
    assert "custom" in custom.imu.source


# ------------------------------------------------------------------------------------------
# Closed forms, independent of inverse_steps
# ------------------------------------------------------------------------------------------

def _synthetic_reference(seconds, lat, lon_of_t, h, euler):
    t = 138001.0 + np.arange(seconds + 1.0)
    z = np.zeros(t.size)
    return Reference(t=t, lat=z + lat, lon=lon_of_t(t - t[0]), h=z + h,
                     vel_n=np.zeros((t.size, 3)), roll=z + euler[0], pitch=z + euler[1],
                     yaw=z + euler[2])


def test_stationary_imu_is_earth_rate_and_gravity():
    # The Turin reference stands still in position (e.g. 69 s from t = 138265 s) but its
    # attitude jitters by ~0.05 deg, so the synthesized rate there is not the Earth rate
    # (up to 5e-4 rad/s away): the closed form is checked on a built stationary trajectory.
    lat, lon, h = np.radians(45.06), np.radians(7.66), 240.0
    euler = np.array([0.02, -0.04, 1.2])
    ref = _synthetic_reference(30, lat, lambda s: lon + 0.0 * s, h, euler)
    result = synthesize_imu(ref, None)
    gyro, accel = result.imu.gyro, result.imu.accel
    w_norm_err = np.max(np.abs(np.linalg.norm(gyro, axis=1) - earth.OMEGA_IE))
    f_norm_err = np.max(np.abs(np.linalg.norm(accel, axis=1) - earth.gravity(lat, h)))
    print(f"\nstationary: max ||w| - OMEGA_IE| = {w_norm_err:.1e} rad/s, "
          f"max ||f| - g| = {f_norm_err:.1e} m/s^2")
    assert w_norm_err < 1e-9
    assert f_norm_err < 1e-9
    # and the vectors: C_n^b omega_ie^n, -C_n^b g^n
    mat_bn = attitude.dcm_from_euler(euler)
    np.testing.assert_allclose(gyro, np.broadcast_to(mat_bn @ earth.rate_ie_n(lat), gyro.shape),
                               atol=1e-12)
    np.testing.assert_allclose(accel,
                               np.broadcast_to(-mat_bn @ earth.gravity_n(lat, h), accel.shape),
                               atol=1e-9)


def test_constant_east_velocity_imu_closed_form():
    # Along a parallel at constant speed, heading east, level: position linear in longitude
    # (the spline reproduces it), body rate C_n^b (omega_ie + omega_en), specific force
    # -g + (2 omega_ie + omega_en) x v, all constant.
    lat, lon0, h, ve = np.radians(45.06), np.radians(7.66), 240.0, 12.0
    _, rn = earth.radii(lat)
    ref = _synthetic_reference(30, lat, lambda s: lon0 + ve * s / ((rn + h) * np.cos(lat)), h,
                               [0.0, 0.0, np.pi / 2])
    result = synthesize_imu(ref, None)
    v = np.array([0.0, ve, 0.0])
    np.testing.assert_allclose(result.truth.vel_n, np.broadcast_to(v, (result.truth.t.size, 3)),
                               atol=1e-9)
    mat_bn = attitude.dcm_from_euler([0.0, 0.0, np.pi / 2])
    w_ie, w_en = earth.rate_ie_n(lat), earth.rate_en_n(lat, h, v)
    w_expected = mat_bn @ (w_ie + w_en)
    f_expected = mat_bn @ (-earth.gravity_n(lat, h) + np.cross(2 * w_ie + w_en, v))
    np.testing.assert_allclose(result.imu.gyro,
                               np.broadcast_to(w_expected, result.imu.gyro.shape), atol=1e-12)
    # the velocity of the spline derivative carries ~1e-10 m/s rounding, which the
    # differences over 5 ms turn into ~3e-10 m/s^2
    np.testing.assert_allclose(result.imu.accel,
                               np.broadcast_to(f_expected, result.imu.accel.shape), atol=1e-9)
    # x body axis points east, so the transport rate ve/(N+h) shows on the -y body axis
    assert w_expected[1] < 0 and abs(w_expected[1] + (w_ie + w_en)[0]) < 1e-15


# ------------------------------------------------------------------------------------------
# Error-free IMU through the mechanization reproduces the truth
# ------------------------------------------------------------------------------------------

def test_error_free_imu_reproduces_the_truth(clean):
    truth = clean.truth
    states = _integrate(truth, clean.imu.gyro, clean.imu.accel)
    pos = _position_error(states, truth)
    att = np.linalg.norm(_attitude_error_n(states, truth), axis=1)
    vel = np.linalg.norm(states[:, 7:] - truth.vel_n, axis=1)
    print(f"error-free: position error {pos[K60]:.2e} m at 60 s, {pos[-1]:.2e} m at the end "
          f"({truth.t[-1] - truth.t[0]:.0f} s), max {pos.max():.2e} m; attitude "
          f"{np.degrees(att[K60]):.1e} deg at 60 s, max {np.degrees(att.max()):.1e} deg; "
          f"velocity max {vel.max():.1e} m/s")
    assert pos[K60] < 0.1
    assert pos[-1] < 10.0
    assert np.degrees(att[K60]) < 0.01


# ------------------------------------------------------------------------------------------
# Ekinox errors: INS-only drift within a bound derived from the noise levels
# ------------------------------------------------------------------------------------------
#
# Linearized INS errors (psi-angle form; psi in NED, dv, dp the velocity and position
# errors, d_w, d_f the residual gyro and accelerometer errors in the body frame):
#
#     psi' = -omega_in x psi - C_b^n d_w + d_omega_in,    |d_omega_in| <= |dv|/R + w_ie |dp|/R
#     dv'  = -psi x f^n + C_b^n d_f - (2 w_ie + w_en) x dv - (d w_en) x v + d_g
#     |(2 w_ie + w_en) x dv + d w_en x v| <= (2 w_ie + 2 v_max/R) |dv|,  |d_g| <= 2 g/R |dp|
#
# The rotation terms (omega_in x psi, the body rotation in C_b^n) do not change norms, so
# with norms the errors are bounded by the solution of the comparison system (all
# coefficients non-negative, zero initial errors because the run starts from the truth):
#
#     Psi' = |b_g| + V/R + w_ie P/R,          Psi = Psi_d + k psi_noise(t)
#     Z'   = |f(t)| Psi + |b_a| + c1 V + c2 P,  V = Z + k v_noise(t),  P' = V
#     c1 = 2 w_ie + 2 v_max / R,   c2 = 2 g / R + w_ie v_max / R
#
# |b_g|, |b_a|: the residual constant biases after compensating the calibrated values,
# i.e. the turn-on draws of this seed (|b_g| = 9.3e-5 rad/s, |b_a| = 4.3e-3 m/s^2 for
# seed 0). The random parts enter as k-sigma envelopes (k = 4) of their integrals, summed
# over the three axes in quadrature:
#
#     psi_noise^2 = sum_axes arw^2 t + 2 s_g^2 tau_g (t - tau_g (1 - e^{-t/tau_g})) + K_g^2 t^3/3
#     v_noise^2   = sum_axes vrw^2 t + 2 s_a^2 tau_a (t - tau_a (1 - e^{-t/tau_a})) + K_a^2 t^3/3
#
# (white: variance of the integral N^2 t; stationary Gauss-Markov: 2 s^2 tau (t - tau (1 -
# e^{-t/tau})); random walk: K^2 t^3 / 3). For a short time and |f| = g this is the familiar
# |dp| ~ 0.5 |b_a| t^2 + g |b_g| t^3 / 6 + g k psi_noise-driven t^2.5 / sqrt(20) terms; over
# the whole drive the Coriolis and gravity-gradient feedbacks add to it. The system is
# integrated with forward Euler on a 0.05 s grid, |f| the maximum over each step.
#
# On top of the bound, psi at 60 s is checked against its first-order prediction
# psi(t) = -int C_b^n d_w dt (the omega_in x psi term is w_ie t = 0.4 % of it).

def _noise_envelope(t, white, gm_std, gm_tau, rw):
    var = (white[None, :] ** 2 * t[:, None]
           + 2.0 * gm_std ** 2 * gm_tau * (t[:, None] - gm_tau * -np.expm1(-t[:, None] / gm_tau))
           + rw[None, :] ** 2 * t[:, None] ** 3 / 3.0)
    return np.sqrt(np.sum(var, axis=1))


def _drift_bound(result, k_sigma=K_SIGMA, step=0.05):
    model, errors, truth = result.model, result.errors, result.truth
    b_g = np.linalg.norm(errors.gyro_turn_on)
    b_a = np.linalg.norm(errors.accel_turn_on)
    f_norm = np.linalg.norm(result.accel_true, axis=1)
    per_step = int(round(step * RATE))
    n_steps = (f_norm.size - 1) // per_step
    f_env = f_norm[1:1 + n_steps * per_step].reshape(n_steps, per_step).max(axis=1)
    t = step * np.arange(n_steps + 1)
    psi_n = k_sigma * _noise_envelope(t, model.arw, model.gyro_gm_std, model.gyro_gm_tau,
                                      model.gyro_rrw)
    v_n = k_sigma * _noise_envelope(t, model.vrw, model.accel_gm_std, model.accel_gm_tau,
                                    model.accel_rrw)
    radius = float(np.min(earth.radii(truth.llh[:, 0])[0]))
    v_max = float(np.max(np.linalg.norm(truth.vel_n, axis=1)))
    g = float(np.max(earth.gravity(truth.llh[:, 0], truth.llh[:, 2])))
    w_ie = earth.OMEGA_IE
    c1 = 2.0 * w_ie + 2.0 * v_max / radius
    c2 = 2.0 * g / radius + w_ie * v_max / radius
    psi_d = z = p = 0.0
    psi_b, pos_b = np.zeros(n_steps + 1), np.zeros(n_steps + 1)
    psi_b[0], pos_b[0] = psi_n[0], 0.0
    for i in range(n_steps):
        big_psi = psi_d + psi_n[i]
        v = z + v_n[i]
        psi_d += step * (b_g + v / radius + w_ie * p / radius)
        z += step * (f_env[i] * big_psi + b_a + c1 * v + c2 * p)
        p += step * v
        psi_b[i + 1] = psi_d + psi_n[i + 1]
        pos_b[i + 1] = p
    return t, psi_b, pos_b


def test_ekinox_errors_ins_only_drift_within_derived_bound(clean, ekinox):
    truth, model, errors = ekinox.truth, ekinox.model, ekinox.errors
    # The INS knows the calibrated constant biases (and S = 0); what remains is the turn-on
    # part, the random walk, the Gauss-Markov part and the white noise.
    gyro, accel = model.compensate(ekinox.imu.gyro, ekinox.imu.accel, model.gyro_bias,
                                   model.accel_bias)
    states = _integrate(truth, gyro, accel)
    pos = _position_error(states, truth)
    psi = _attitude_error_n(states, truth)
    att = np.linalg.norm(psi, axis=1)
    t_b, psi_b, pos_b = _drift_bound(ekinox)
    i60 = int(round(60.0 / (t_b[1] - t_b[0])))
    end = truth.t.size - 1
    i_end = int(round((truth.t[end] - truth.t[0]) / (t_b[1] - t_b[0])))
    i_end = min(i_end, t_b.size - 1)
    print(f"\nEkinox errors, seed 0, INS only (calibrated biases removed): residual constant "
          f"biases |b_g| = {np.linalg.norm(errors.gyro_turn_on):.2e} rad/s, "
          f"|b_a| = {np.linalg.norm(errors.accel_turn_on):.2e} m/s^2")
    print(f"  60 s: position {pos[K60]:.1f} m (bound {pos_b[i60]:.1f}), attitude "
          f"{np.degrees(att[K60]):.3f} deg (bound {np.degrees(psi_b[i60]):.3f})")
    print(f"  end ({truth.t[end] - truth.t[0]:.0f} s): position {pos[end]:.4g} m (bound "
          f"{pos_b[i_end]:.4g}), attitude {np.degrees(att[end]):.2f} deg "
          f"(bound {np.degrees(psi_b[i_end]):.2f})")
    assert pos[K60] < pos_b[i60]
    assert att[K60] < psi_b[i60]
    assert pos[end] < pos_b[i_end]
    assert att[end] < psi_b[i_end]

    # First-order prediction of psi at 60 s from the true residual gyro error.
    d_w = gyro - ekinox.gyro_true
    np.testing.assert_allclose(d_w, errors.total_gyro_bias() - model.gyro_bias
                               + errors.gyro_white, atol=1e-15)
    mat_nb = np.swapaxes(attitude.dcm_from_quat(truth.quat[:K60 + 1]), -1, -2)
    mat_mid = 0.5 * (mat_nb[1:] + mat_nb[:-1])
    dt = np.diff(truth.t[:K60 + 1])[:, None]
    psi_pred = -np.sum(np.einsum("kij,kj->ki", mat_mid, d_w[1:K60 + 1]) * dt, axis=0)
    rel = np.linalg.norm(psi[K60] - psi_pred) / np.linalg.norm(psi_pred)
    print(f"  psi at 60 s {psi[K60]} rad, first-order prediction {psi_pred} "
          f"(relative difference {rel:.2%})")
    assert rel < 0.02
    # and the drift is the errors' doing: the error-free run is 1e7 times closer
    assert pos[K60] > 1.0 and np.degrees(att[K60]) > 0.05
