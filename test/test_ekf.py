"""The EKF's analytic models against finite differences of the nonlinear ones, and the
Kalman steps against hand computations."""
import math

import numpy as np
import pytest

from ins_gnss_fusion.core import earth, ekf, measurements
from ins_gnss_fusion.core.attitude import (dcm_from_quat, gamma_matrix, omega_matrix, skew,
                                           quat_conj, quat_from_euler, quat_mult)
from ins_gnss_fusion.core.state import (ATT, BA_GM, BA_RW, BG_GM, BG_RW, N_STATES, POS,
                                        STATE_NAMES, VEL)

TAU_G = np.array([10.0, 12.0, 8.0])
TAU_A = np.array([0.5, 2.0, 1.0])
S_G = np.array([[1e-3, 2e-4, -1e-4], [3e-4, -2e-3, 1e-4], [-2e-4, 1e-4, 5e-4]])
S_A = np.array([[-1e-3, 1e-4, 2e-4], [-3e-4, 2e-3, -1e-4], [1e-4, 3e-4, -5e-4]])


# ---------------------------------------------------------------- the nonlinear model
LLH_BASE = np.array([math.radians(45.06), math.radians(7.66), 300.0])


def _derivative(x, gyro_meas, accel_meas):
    """Continuous-time derivative of the full state x = (q, llh, v, bias errors...).

    The position is held as ``x['dllh']``, an offset from ``LLH_BASE``, so that the
    finite differences are not drowned in the rounding of latitude (1e-16 rad = 0.6 nm).

    ``x['bg']``, ``x['ba']`` are the true total biases; ``x['bg_gm']``, ``x['ba_gm']`` the
    Gauss-Markov parts (decaying); the random-walk parts are constant without noise."""
    q, llh, v = x["q"], LLH_BASE + x["dllh"], x["v"]
    w = np.linalg.solve(np.eye(3) + S_G, gyro_meas - x["bg"])
    f = np.linalg.solve(np.eye(3) + S_A, accel_meas - x["ba"])
    lat, _, h = llh
    m, n = earth.radii(lat)
    wie = earth.rate_ie_n(lat)
    wen = earth.rate_en_n(lat, h, v)
    dq = 0.5 * (omega_matrix(w) - gamma_matrix(wie + wen)) @ q
    cbn = dcm_from_quat(q).T
    dv = cbn @ f + earth.gravity_n(lat, h) - np.cross(2 * wie + wen, v)
    dllh = np.array([v[0] / (m + h), v[1] / ((n + h) * math.cos(lat)), -v[2]])
    dbg_gm = -x["bg_gm"] / TAU_G
    dba_gm = -x["ba_gm"] / TAU_A
    return {"q": dq, "dllh": dllh, "v": dv, "bg": dbg_gm, "ba": dba_gm, "bg_gm": dbg_gm,
            "ba_gm": dba_gm}


def _rk4(x, gyro, accel, dt):
    def add(a, b, s):
        return {k: a[k] + s * b[k] for k in a}
    k1 = _derivative(x, gyro, accel)
    k2 = _derivative(add(x, k1, dt / 2), gyro, accel)
    k3 = _derivative(add(x, k2, dt / 2), gyro, accel)
    k4 = _derivative(add(x, k3, dt), gyro, accel)
    return {k: x[k] + dt / 6 * (k1[k] + 2 * k2[k] + 2 * k3[k] + k4[k]) for k in x}


def _retract(xhat, dx):
    """True state = estimate (+) error, with the error definitions of core.state."""
    dq = dx[ATT]
    dqbar = np.array([*dq, math.sqrt(1 - dq @ dq)])
    lat, lon, h = LLH_BASE + xhat["dllh"]
    m, n = earth.radii(lat)
    dllh = xhat["dllh"] + np.array([dx[3] / (m + h), dx[4] / ((n + h) * math.cos(lat)), -dx[5]])
    return {"q": quat_mult(dqbar, xhat["q"]), "dllh": dllh, "v": xhat["v"] + dx[VEL],
            "bg": xhat["bg"] + dx[BG_RW] + dx[BG_GM], "ba": xhat["ba"] + dx[BA_RW] + dx[BA_GM],
            "bg_gm": xhat["bg_gm"] + dx[BG_GM], "ba_gm": xhat["ba_gm"] + dx[BA_GM],
            "bg_rw": dx[BG_RW], "ba_rw": dx[BA_RW]}


def _error(x, xhat):
    dx = np.zeros(N_STATES)
    dqbar = quat_mult(x["q"], quat_conj(xhat["q"]))
    dx[ATT] = dqbar[:3] * np.sign(dqbar[3])
    lat, lon, h = LLH_BASE + xhat["dllh"]
    m, n = earth.radii(lat)
    d = x["dllh"] - xhat["dllh"]
    dx[POS] = [d[0] * (m + h), d[1] * (n + h) * math.cos(lat), -d[2]]
    dx[VEL] = x["v"] - xhat["v"]
    dx[BG_GM] = x["bg_gm"] - xhat["bg_gm"]
    dx[BA_GM] = x["ba_gm"] - xhat["ba_gm"]
    dx[BG_RW] = (x["bg"] - xhat["bg"]) - dx[BG_GM]
    dx[BA_RW] = (x["ba"] - xhat["ba"]) - dx[BA_GM]
    return dx


def _nominal():
    q = quat_from_euler(np.array([0.05, -0.03, 2.2]))
    return {"q": q, "dllh": np.zeros(3),
            "v": np.array([12.0, -7.0, 0.4]),
            "bg": np.array([1e-4, -2e-4, 5e-5]), "ba": np.array([0.02, -0.01, 0.005]),
            "bg_gm": np.zeros(3), "ba_gm": np.zeros(3)}


GYRO = np.array([0.15, -0.25, 0.4])
ACCEL = np.array([1.2, -0.7, -9.6])


def _error_rate(xhat, dx0, tau=1e-2):
    """d(dx)/dt at t = 0: central differences in time of both trajectories (RK4), with
    one Richardson step to remove the tau^2 truncation term."""
    x0 = _retract(xhat, dx0)
    x0 = {k: v for k, v in x0.items() if k in xhat}

    def central(h):
        fwd = _error(_rk4(x0, GYRO, ACCEL, h), _rk4(xhat, GYRO, ACCEL, h))
        bwd = _error(_rk4(x0, GYRO, ACCEL, -h), _rk4(xhat, GYRO, ACCEL, -h))
        return (fwd - bwd) / (2 * h)

    return (4.0 * central(tau / 2) - central(tau)) / 3.0


def test_F_matches_finite_differences_of_the_nonlinear_model():
    xhat = _nominal()
    w = np.linalg.solve(np.eye(3) + S_G, GYRO - xhat["bg"])
    f = np.linalg.solve(np.eye(3) + S_A, ACCEL - xhat["ba"])
    F, G = ekf.error_dynamics(dcm_from_quat(xhat["q"]).T, LLH_BASE, xhat["v"], w, f,
                              TAU_G, TAU_A, np.linalg.inv(np.eye(3) + S_G),
                              np.linalg.inv(np.eye(3) + S_A))
    # perturbation sizes per block: small enough to stay linear, large enough for precision
    # perturbations large enough that rounding of lat/lon/h (1e-16 relative) stays far
    # below the tiny entries, small enough that the model stays linear
    eps = np.array([1e-4] * 3 + [100.0] * 3 + [1.0] * 3 + [1e-4] * 6 + [1e-2] * 6)
    F_num = np.zeros_like(F)
    for i in range(N_STATES):
        e = np.zeros(N_STATES)
        e[i] = eps[i]
        F_num[:, i] = (_error_rate(xhat, e) - _error_rate(xhat, -e)) / (2 * eps[i])
    # every entry, including the tiny transport-rate and gravity-gradient terms (1e-7..1e-5)
    colmax = np.abs(F).max(axis=0, keepdims=True)
    bad = np.abs(F_num - F) > 1e-3 * np.abs(F) + 1e-6 * colmax + 1e-11
    where = [(STATE_NAMES[r], STATE_NAMES[c], F[r, c], F_num[r, c]) for r, c in zip(*np.nonzero(bad))]
    assert not where, where
    # the vertical-channel instability term is there with the right sign and size
    assert F[8, 5] == pytest.approx(-earth.G_A3 - earth.G_A4 * math.sin(LLH_BASE[0]) ** 2
                                    - 2 * earth.G_A5 * 300.0, rel=1e-4)
    assert F[8, 5] > 3e-6


def test_G_maps_each_noise_into_its_state():
    xhat = _nominal()
    F, G = ekf.error_dynamics(dcm_from_quat(xhat["q"]).T, LLH_BASE, xhat["v"], GYRO, ACCEL,
                              TAU_G, TAU_A)
    cbn = dcm_from_quat(xhat["q"]).T
    np.testing.assert_allclose(G[ATT, 0:3], -0.5 * np.eye(3))
    np.testing.assert_allclose(G[VEL, 9:12], -cbn)
    for rows, cols in ((BG_RW, slice(3, 6)), (BG_GM, slice(6, 9)), (BA_RW, slice(12, 15)),
                       (BA_GM, slice(15, 18))):
        np.testing.assert_array_equal(G[rows, cols], np.eye(3))
    assert np.count_nonzero(G) == 3 + 9 + 3 * 4


def _measure(x, lever):
    """Antenna position (llh) and NED velocity of the true state, with the compensated rate."""
    cbn = dcm_from_quat(x["q"]).T
    w = np.linalg.solve(np.eye(3) + S_G, GYRO - x["bg"])
    lat, _, h = (LLH_BASE + x["dllh"])
    w_in = earth.rate_ie_n(lat) + earth.rate_en_n(lat, h, x["v"])
    w_nb = w - cbn.T @ w_in
    return measurements.antenna_llh((LLH_BASE + x["dllh"]), cbn, lever), \
        measurements.antenna_velocity(x["v"], cbn, w_nb, lever)


def test_H_matches_finite_differences_with_the_lever_arm():
    xhat = _nominal()
    lever = np.array([0.8, -0.4, -1.2])
    cbn = dcm_from_quat(xhat["q"]).T
    w = np.linalg.solve(np.eye(3) + S_G, GYRO - xhat["bg"])
    lat, _, h = (LLH_BASE + xhat["dllh"])
    w_in_b = cbn.T @ (earth.rate_ie_n(lat) + earth.rate_en_n(lat, h, xhat["v"]))
    w_nb = w - w_in_b
    llh_hat, v_hat = _measure(xhat, lever)
    _, Hp, _ = measurements.gnss_position(llh_hat, (LLH_BASE + xhat["dllh"]), cbn, lever, np.eye(3))
    _, Hv, _ = measurements.gnss_velocity(v_hat, xhat["v"], cbn, w_nb, lever, np.eye(3),
                                          np.linalg.inv(np.eye(3) + S_G), w_in_b)
    # central differences: the model's curvature cancels; large steps keep the rounding of
    # latitude and longitude (0.6 nm) negligible
    eps = np.array([1e-3] * 3 + [10.0] * 3 + [1.0] * 3 + [1e-3] * 6 + [1e-1] * 6)
    for i in range(N_STATES):
        rows = []
        for s in (1, -1):
            e = np.zeros(N_STATES)
            e[i] = s * eps[i]
            llh_t, v_t = _measure(_retract(xhat, e), lever)
            zp, _, _ = measurements.gnss_position(llh_t, (LLH_BASE + xhat["dllh"]), cbn, lever, np.eye(3))
            zv, _, _ = measurements.gnss_velocity(v_t, xhat["v"], cbn, w_nb, lever, np.eye(3))
            rows.append(np.concatenate([zp, zv]))
        num = (rows[0] - rows[1]) / (2 * eps[i])
        np.testing.assert_allclose(num, np.concatenate([Hp[:, i], Hv[:, i]]), rtol=0,
                                   atol=1e-6 * max(1.0, np.abs(num).max()),
                                   err_msg=STATE_NAMES[i])


def test_innovation_is_zero_at_the_truth_and_lever_arm_matters():
    xhat = _nominal()
    lever = np.array([0.0, 0.0, -0.219])
    cbn = dcm_from_quat(xhat["q"]).T
    llh_ant, _ = _measure(xhat, lever)
    z, _, _ = measurements.gnss_position(llh_ant, (LLH_BASE + xhat["dllh"]), cbn, lever, np.eye(3))
    np.testing.assert_allclose(z, 0.0, atol=1e-6)
    z0, _, _ = measurements.gnss_position(llh_ant, (LLH_BASE + xhat["dllh"]), cbn, np.zeros(3), np.eye(3))
    # without the lever arm the antenna appears 0.219 m above the IMU (NED: -0.219 down)
    assert np.linalg.norm(z0) == pytest.approx(0.219, abs=1e-6)


def test_correct_against_a_hand_computation():
    # two states, one measurement of the first: the scalar Kalman filter by hand
    P = np.array([[4.0, 1.0], [1.0, 2.0]])
    H = np.array([[1.0, 0.0]])
    R = np.array([[1.0]])
    z = np.array([2.5])
    dx, P1, nis, nu = ekf.correct(P, z, H, R)
    S = 4.0 + 1.0
    K = np.array([4.0 / S, 1.0 / S])
    np.testing.assert_allclose(dx, K * 2.5, rtol=1e-14)
    np.testing.assert_allclose(P1, [[4 - 16 / S, 1 - 4 / S], [1 - 4 / S, 2 - 1 / S]], rtol=1e-14)
    assert nis == pytest.approx(2.5 ** 2 / S, rel=1e-14)
    assert nu[0] == pytest.approx(2.5 / math.sqrt(S), rel=1e-14)


def test_joseph_form_keeps_P_symmetric_positive_definite_for_a_suboptimal_gain_case():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(21, 21))
    P = A @ A.T * 1e-6 + np.diag(np.full(21, 1e-12))   # badly scaled, as in navigation
    H = rng.normal(size=(6, 21))
    R = np.diag([1.0, 1.0, 9.0, 0.0025, 0.0025, 0.0025])
    for _ in range(200):
        _, P, _, _ = ekf.correct(P, rng.normal(size=6) * 1e-3, H, R)
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0


def test_predict_and_discretize_against_closed_forms():
    # one GM state: exact discretization phi = e^{-T/tau}, q = s^2 (1 - e^{-2T/tau})
    tau, sig, T = 5.0, 2.0, 0.05
    F = np.array([[-1.0 / tau]])
    G = np.array([[1.0]])
    phi, qd = ekf.discretize(F, G, np.array([2 * sig ** 2 / tau]), T)
    assert phi[0, 0] == pytest.approx(math.exp(-T / tau), rel=1e-6)
    assert qd[0, 0] == pytest.approx(sig ** 2 * (1 - math.exp(-2 * T / tau)), rel=1e-4)
    # stationary: repeated prediction converges to sig^2
    P = np.array([[0.0]])
    for _ in range(4000):
        P = ekf.predict(P, phi, qd)
    assert P[0, 0] == pytest.approx(sig ** 2, rel=1e-3)
    # a double integrator (velocity driving position): Phi = [[1, T], [0, 1]] exactly
    F = np.array([[0.0, 1.0], [0.0, 0.0]])
    phi, qd = ekf.discretize(F, np.array([[0.0], [1.0]]), np.array([1.0]), T)
    np.testing.assert_allclose(phi, [[1, T], [0, 1]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(qd, [[T ** 3 / 3, T ** 2 / 2], [T ** 2 / 2, T]], rtol=1e-12)
    assert qd[1, 1] == pytest.approx(T, rel=1e-12)


def _error_dynamics_by_blocks(mat_nb, llh, vel_n, w, f, tau_g, tau_a, sg_inv, sa_inv):
    """F and G assembled from 3 x 3 matrix products, as the module docstring writes them
    (the reference for ekf.ErrorDynamics, which works them out entry by entry)."""
    lat, _, h = llh
    m, n = earth.radii(lat)
    mh, nh = m + h, n + h
    sl, cl = math.sin(lat), math.cos(lat)
    tl = sl / cl
    dn = n * earth.E2 * sl * cl / (1.0 - earth.E2 * sl * sl)
    vn, ve, vd = vel_n
    d_wie_dlat, d_wen_dlat, d_wen_dh, d_wen_dv, dg_dlat, dg_dh = (
        np.array(x, dtype=float) for x in ekf.rate_jacobians(lat, h, vel_n))
    d_win_dr = np.zeros((3, 3))
    d_win_dr[:, 0] = (d_wie_dlat + d_wen_dlat) / mh
    d_win_dr[:, 2] = -d_wen_dh
    d_cor_dr = np.zeros((3, 3))
    d_cor_dr[:, 0] = (2.0 * d_wie_dlat + d_wen_dlat) / mh
    d_cor_dr[:, 2] = -d_wen_dh
    cor = 2.0 * earth.rate_ie_n(lat) + earth.rate_en_n(lat, h, vel_n)
    sv = skew(vel_n)
    F = np.zeros((N_STATES, N_STATES))
    F[ATT, ATT] = -skew(w)
    F[ATT, POS] = -0.5 * mat_nb.T @ d_win_dr
    F[ATT, VEL] = -0.5 * mat_nb.T @ d_wen_dv
    F[ATT, BG_RW] = F[ATT, BG_GM] = -0.5 * sg_inv
    F[POS, VEL] = np.eye(3)
    F[3, 3], F[3, 5] = -vd / mh, vn / mh
    F[4, 3] = (ve * tl - ve * dn / nh) / mh
    F[4, 4] = dn * vn / (mh * nh) - vd / nh - vn * tl / mh
    F[4, 5] = ve / nh
    F[VEL, ATT] = -2.0 * mat_nb @ skew(f)
    F[VEL, POS] = sv @ d_cor_dr
    F[8, 3] += dg_dlat / mh
    F[8, 5] -= dg_dh
    F[VEL, VEL] = -skew(cor) + sv @ d_wen_dv
    F[VEL, BA_RW] = F[VEL, BA_GM] = -mat_nb @ sa_inv
    F[BG_GM, BG_GM] = np.diag(-1.0 / tau_g)
    F[BA_GM, BA_GM] = np.diag(-1.0 / tau_a)
    G = np.zeros((N_STATES, 18))
    G[ATT, 0:3] = -0.5 * sg_inv
    G[VEL, 9:12] = -mat_nb @ sa_inv
    for rows, cols in ((BG_RW, slice(3, 6)), (BG_GM, slice(6, 9)), (BA_RW, slice(12, 15)),
                       (BA_GM, slice(15, 18))):
        G[rows, cols] = np.eye(3)
    return F, G


def test_F_and_G_entry_by_entry_are_the_matrix_products():
    # ErrorDynamics writes the navigation blocks of F out in floats (the covariance step's
    # cost); the same matrices as the block products, to rounding, at any state
    rng = np.random.default_rng(11)
    for _ in range(200):
        q = rng.normal(size=4)
        mat_nb = dcm_from_quat(q / np.linalg.norm(q)).T
        llh = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-3.0, 3.0), rng.uniform(-400, 9e3)])
        vel = rng.normal(0.0, 30.0, 3)
        w, f = rng.normal(0.0, 0.5, 3), rng.normal(0.0, 3.0, 3) + [0.0, 0.0, -9.8]
        tau_g, tau_a = rng.uniform(1.0, 1e3, 3), rng.uniform(1.0, 1e3, 3)
        sg, sa = (np.linalg.inv(np.eye(3) + rng.normal(0.0, 1e-3, (3, 3))) for _ in range(2))
        want_F, want_G = _error_dynamics_by_blocks(mat_nb, llh, vel, w, f, tau_g, tau_a, sg, sa)
        model = ekf.ErrorDynamics(tau_g, tau_a, sg, sa)
        for F, G in (model.matrices(mat_nb, llh, vel, w, f),
                     model.matrices(mat_nb.tolist(), tuple(llh), list(vel), tuple(w), list(f)),
                     ekf.error_dynamics(mat_nb, llh, vel, w, f, tau_g, tau_a, sg, sa)):
            np.testing.assert_array_equal(G, want_G)
            np.testing.assert_array_equal(F == 0.0, want_F == 0.0)
            # each entry is a sum of products: rounding relative to the largest of its row
            scale = np.abs(want_F).max(axis=1, keepdims=True)
            assert np.all(np.abs(F - want_F) <= 4e-16 * scale)
    # matrices() gives new arrays: the model's own are not handed out
    F1, G1 = model.matrices(mat_nb, llh, vel, w, f)
    F1[:] = G1[:] = np.nan
    assert np.all(np.isfinite(model.matrices(mat_nb, llh, vel, w, f)[0]))


def test_nis_is_the_solve_of_numpy():
    # the same LAPACK routine as np.linalg.solve (scipy's build of it: equal to rounding)
    rng = np.random.default_rng(5)
    for dof in (1, 2, 3, 6):
        for _ in range(50):
            A = rng.normal(size=(dof, dof))
            S = A @ A.T + 0.1 * np.eye(dof) + rng.normal(0.0, 1e-9, (dof, dof))  # not symmetric
            z = rng.normal(size=dof)
            assert ekf.nis(S, z) == pytest.approx(float(z @ np.linalg.solve(S, z)), rel=1e-13)
    with pytest.raises(np.linalg.LinAlgError):
        ekf.nis(np.zeros((3, 3)), np.ones(3))
