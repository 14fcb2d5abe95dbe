"""The receiver's position-error random walk: measured from its own fixes and velocities
(analysis/receiver_drift.py, ``ins-gnss-fusion gnss-drift``) and stated to the filter as
position process noise (``gnss.pos_rw``)."""
import numpy as np
import pytest

from ins_gnss_fusion import cli, config
from ins_gnss_fusion.analysis.receiver_drift import receiver_drift
from ins_gnss_fusion.core import earth, ekf
from ins_gnss_fusion.core.error_state import FilterConfig
from ins_gnss_fusion.core.error_state_ekf import ErrorStateEkf
from ins_gnss_fusion.core.estimator import NavState
from ins_gnss_fusion.core.state import N_NOISE, N_STATES, POS
from ins_gnss_fusion.core.ukf import ErrorStateUkf

LLH0 = np.array([0.7877, 0.1334, 250.0])


def _receiver(rng, q, sigma, seconds=3000.0, rate=5.0, gap=None):
    """Fixes and velocities of a car driving a wavy course: the fixes carry a random walk
    of PSD ``q`` (N, E, D, m^2/s) and white noise ``sigma`` (m), the velocities 5 cm/s."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    if gap is not None:
        t = t[(t < gap[0]) | (t >= gap[1])]
    vel = np.column_stack([12.0 * np.cos(t / 40.0), 12.0 * np.sin(t / 55.0),
                           0.3 * np.sin(t / 9.0)])
    # the truth's position: the velocity integrated exactly (analytic), in metres NED
    ned = np.column_stack([480.0 * np.sin(t / 40.0), 660.0 * (1.0 - np.cos(t / 55.0)),
                           -2.7 * np.cos(t / 9.0)])
    dt = np.diff(t, prepend=t[0])
    walk = np.cumsum(rng.normal(size=(t.size, 3)) * np.sqrt(dt[:, None] * q), axis=0)
    fixes = ned + walk + rng.normal(size=(t.size, 3)) * sigma
    llh = earth.ned_to_llh(fixes, LLH0)
    return {"t": t, "llh": llh, "vel_t": t.copy(),
            "vel_n": vel + rng.normal(size=vel.shape) * 0.05}


def test_the_random_walk_of_the_fixes_is_recovered_from_the_receiver_alone():
    q = np.array([0.08, 0.04, 0.12])
    got = receiver_drift(_receiver(np.random.default_rng(1), q, sigma=0.3))
    # 3000 s at 5 Hz: 50 independent 60 s lags, about 20 % scatter at the longest; the
    # intercept is the white part, 2 sigma^2
    np.testing.assert_allclose(got["psd_m2_s"], q, rtol=0.3)
    np.testing.assert_allclose(got["white_m2"], 2 * 0.3 ** 2, atol=0.6)
    np.testing.assert_allclose(got["pos_rw"], np.sqrt(got["psd_m2_s"]))
    assert got["gaps"] == 0 and got["steps"] == 3000 * 5 - 1
    # white fix noise alone: next to nothing (the velocity noise integrated, 0.0005 m^2/s)
    white = receiver_drift(_receiver(np.random.default_rng(2), np.zeros(3), sigma=0.3))
    assert np.all(white["psd_m2_s"] < 0.1 * q)


def test_a_gap_in_the_fixes_breaks_the_sum_and_no_lag_spans_it():
    q = np.array([0.08, 0.04, 0.12])
    data = _receiver(np.random.default_rng(3), q, sigma=0.3, gap=(1000.0, 1500.0))
    plain = receiver_drift(data)
    # a jump of the receiver inside the gap (a new datum): not a wander of the error, and
    # the figure does not see it
    after = data["t"] >= 1500.0
    data["llh"][after] = earth.ned_to_llh(
        earth.llh_delta_to_ned(data["llh"][after], LLH0) + np.array([50.0, -30.0, 8.0]),
        LLH0)
    got = receiver_drift(data)
    assert got["gaps"] == plain["gaps"] == 1
    # (the same to 1 %: the jump was put in through a tangent plane 2 km away; spanned, a
    # 50 m jump would add tens of m^2 to every variance)
    np.testing.assert_allclose(got["var_m2"], plain["var_m2"], rtol=1e-2)
    np.testing.assert_allclose(got["psd_m2_s"], plain["psd_m2_s"], rtol=2e-2)
    # the 60 s pairs: within 0-1000 s and within 1500-3000 s only, none across the gap
    assert got["pairs"][-1] == ((1000 - 60) + (1500 - 60)) * 5


def test_fixes_the_node_refuses_are_left_out():
    # a fix without a solution (STATUS_NO_FIX) that reports garbage, as the node refuses it
    data = _receiver(np.random.default_rng(5), np.array([0.08, 0.04, 0.12]), sigma=0.3,
                     seconds=600.0)
    plain = receiver_drift({k: v.copy() for k, v in data.items()})
    bad = np.zeros(data["t"].size, dtype=bool)
    bad[::7] = True
    data["status"] = np.where(bad, -1, 0)
    data["llh"][bad] += np.array([1e-4, -1e-4, 30.0])
    got = receiver_drift(data)
    np.testing.assert_allclose(got["psd_m2_s"], plain["psd_m2_s"], rtol=0.1)
    data["status"][:] = 0                   # used, the garbage would dominate
    assert np.all(receiver_drift(data)["var_m2"] > 10 * plain["var_m2"])


def test_the_receiver_drift_refuses_what_it_cannot_measure():
    with pytest.raises(ValueError, match="fewer than three usable fixes"):
        receiver_drift({"t": np.array([0.0, 1.0]), "llh": np.zeros((2, 3)),
                        "vel_n": np.zeros((2, 3))})
    short = _receiver(np.random.default_rng(4), np.zeros(3), 0.3, seconds=8.0)
    with pytest.raises(ValueError, match="fewer than two lags"):
        receiver_drift(short)


def test_pos_rw_is_white_noise_on_the_position_states():
    T = 0.05
    F, G = np.zeros((N_STATES, N_STATES)), np.zeros((N_STATES, N_NOISE))
    q = np.array([0.07, 0.04, 0.12])
    _, qd = ekf.discretize(F, G, np.zeros(N_NOISE), T, q)
    want = np.zeros((N_STATES, N_STATES))
    want[POS, POS] = np.diag(q) * T
    np.testing.assert_allclose(qd, want, rtol=1e-15, atol=0.0)
    # in both filters: over 2 s at rest the position variance grows by q * 2 s more
    params = config.validate({"gnss.pos_rw": np.sqrt(q).tolist()})
    for estimator in (ErrorStateEkf, ErrorStateUkf):
        grown = []
        for cfg in (FilterConfig(params.imu), params.filter.estimator):
            nav = NavState(np.array([0.0, 0.0, 0.0, 1.0]), LLH0.copy(), np.zeros(3),
                           np.zeros(3), np.zeros(3))
            est = estimator(cfg, 0.0, nav, np.eye(N_STATES) * 1e-6)
            g = -float(earth.gravity(LLH0[0], LLH0[2]))
            for k in range(1, 401):
                est.predict(k * 0.005, (0.0, 0.0, 0.0), (0.0, 0.0, g))
            grown.append(np.diag(est.covariance)[POS])
        np.testing.assert_allclose(grown[1] - grown[0], q * 2.0, rtol=1e-3)
    with pytest.raises(ValueError, match="gnss.pos_rw"):
        config.validate({"gnss.pos_rw": [0.1, -0.1, 0.1]})


def test_gnss_drift_command_writes_the_parameter(tmp_path, capsys):
    out = tmp_path / "drift.yaml"
    assert cli.main(["gnss-drift", "--dataset", "bags/turin", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "gnss.pos_rw" in text and "var / lag" in text
    values = config.load_params_file(out)
    from ins_gnss_fusion.data.turin import load_dataset
    g = load_dataset("bags/turin").gnss
    want = receiver_drift({"t": g.t, "llh": g.llh, "vel_n": g.vel_n})["pos_rw"]
    np.testing.assert_allclose(values["gnss.pos_rw"], want, atol=5e-4)
    assert config.validate(values)["gnss.pos_rw"] == values["gnss.pos_rw"]
    # the file is not overwritten without --force; a source is needed, one only
    assert cli.main(["gnss-drift", "--dataset", "bags/turin", "--out", str(out)]) == 2
    assert cli.main(["gnss-drift"]) == 2
    assert "give a bag or --dataset" in capsys.readouterr().err
