"""The gate that cannot cascade on honest fixes: the adaptive noise of the GNSS kinds
(``filter.adaptive_window``) and the belief in a receiver that agrees with itself
(``filter.gate_believes_receiver``), on a drive whose receiver is noisier than it says."""
import numpy as np
import pytest

from ins_gnss_fusion import config
from ins_gnss_fusion.app.offline import OfflineInputs, run_offline
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.estimator import NavState, initial_covariance
from ins_gnss_fusion.core.measurements import GnssPosition, GnssVelocity
from synthetic_drive import LEVER_ARM, POS_STD, VEL_STD, make_drive

#: the receiver's real noise is this many times what it states
UNDERSTATED = 5.0


@pytest.fixture(scope="module")
def drive():
    return make_drive(duration=120.0, rest=10.0, seed=17)


def _measurements(d, factor, gap=None):
    """The drive's fixes with ``factor`` times more noise than their stated covariance
    (the drive's own noise is POS_STD, VEL_STD); none inside ``gap`` (s from the start)."""
    rng = np.random.default_rng(5)
    out = []
    for j, k in enumerate(d.gnss_idx):
        t = float(d.t[k])
        if gap is not None and gap[0] <= t - d.t[0] < gap[1]:
            continue
        extra = (factor - 1.0) * POS_STD * rng.standard_normal(3)
        llh = earth.ned_to_llh(extra, d.gnss_llh[j])
        vel = d.gnss_vel[j] + (factor - 1.0) * VEL_STD * rng.standard_normal(3)
        out.append(GnssPosition(t, llh, np.diag(POS_STD ** 2), LEVER_ARM))
        out.append(GnssVelocity(t, vel, np.diag(VEL_STD ** 2), LEVER_ARM))
    return out


def _run(d, ms, **values):
    params = config.validate({"gnss.lever_arm": LEVER_ARM.tolist(), "aids.zupt": False,
                              "aids.zaru": False, "filter.clock_states": False,
                              "gnss.pos_std_min": [0.0] * 3, "gnss.vel_std_min": [0.0] * 3,
                              **values})
    tr = d.truth
    nav = NavState(tr.quat[0].copy(), tr.llh[0].copy(), tr.vel_n[0].copy(), np.zeros(3),
                   np.zeros(3))
    P0 = initial_covariance(tr.euler[0], np.full(3, 0.01), POS_STD, VEL_STD, params.imu)
    outcomes = []
    result = run_offline(OfflineInputs(params, d.t, d.gyro, d.accel, ms,
                                       (float(d.t[0]), nav, P0)), 10.0,
                         on_update=lambda t, group, out: outcomes.extend(out))
    return result, outcomes


def _share_refused(outcomes, kind="gnss_pos"):
    mine = [o for o in outcomes if o.kind == kind]
    return sum(o.status not in ("applied", "forced") for o in mine) / len(mine)


def test_a_receiver_noisier_than_it_says_is_weighted_as_noisy_not_refused(drive):
    d = drive
    ms = _measurements(d, UNDERSTATED)
    fixed, out_fixed = _run(d, ms, **{"filter.adaptive_window": 0.0,
                                      "filter.gate_believes_receiver": False})
    adaptive, out_adaptive = _run(d, ms)
    late = [o for o in out_adaptive if o.kind == "gnss_pos"][-50:]
    scale = np.median([o.noise_scale for o in late])
    nis = np.mean([o.nis for o in late]) / 3.0
    print(f"\nrefused fixes: {_share_refused(out_fixed):.1%} with the stated noise, "
          f"{_share_refused(out_adaptive):.1%} adaptive; the covariance scale at the end "
          f"{scale:.1f} (the true one {UNDERSTATED ** 2:.0f}), NIS per dof {nis:.2f}")
    assert _share_refused(out_fixed) > 0.05
    assert _share_refused(out_adaptive) < 0.01
    # the scale learnt is of the order of the noise's variance ratio (less: the stated
    # covariance's NIS also holds the INS's part of S, which the scale does not touch)
    assert 0.3 * UNDERSTATED ** 2 < scale < 1.5 * UNDERSTATED ** 2
    assert 0.5 < nis < 2.0


def test_a_receiver_that_states_twice_its_noise_is_believed_more_down_to_the_floor(drive):
    # the fixes' own noise is POS_STD, VEL_STD; they state twice that (4x the variance):
    # with the stated noise the NIS per dof is about a quarter, with the adaptive noise's
    # floor below 1 the covariance is scaled down to what the innovations hold, never below
    # adaptive_min
    d = drive
    ms = []
    for j, k in enumerate(d.gnss_idx):
        t = float(d.t[k])
        ms.append(GnssPosition(t, d.gnss_llh[j], np.diag((2.0 * POS_STD) ** 2), LEVER_ARM))
        ms.append(GnssVelocity(t, d.gnss_vel[j], np.diag((2.0 * VEL_STD) ** 2), LEVER_ARM))

    def late(**values):
        _, outcomes = _run(d, ms, **values)
        pos = [o for o in outcomes if o.kind == "gnss_pos"]
        tail = pos[len(pos) // 2:]
        return (np.mean([o.nis for o in tail]) / 3.0, np.array([o.noise_scale for o in pos]),
                _share_refused(outcomes))

    stated_nis, stated_scale, _ = late(**{"filter.adaptive_min": 1.0})
    nis, scale, refused = late()
    floor_nis, floor_scale, _ = late(**{"filter.adaptive_min": 0.6})
    print(f"\nposition NIS per dof: {stated_nis:.2f} with the stated noise, {nis:.2f} "
          f"adaptive (scale {np.median(scale[len(scale) // 2:]):.2f}), {floor_nis:.2f} with "
          f"the floor at 0.6")
    assert stated_scale.min() == 1.0 and stated_nis < 0.45
    assert 0.25 <= scale.min() and np.median(scale[len(scale) // 2:]) < 0.5
    assert 0.5 < nis < 2.0 and refused < 0.01
    assert floor_scale.min() == pytest.approx(0.6) and stated_nis < floor_nis < nis
    for bad in (0.0, 1.5, -0.1):
        with pytest.raises(ValueError, match="adaptive_min"):
            config.validate({"filter.adaptive_min": bad})
    # (a largest factor under 1 was raised to 1 without a word)
    with pytest.raises(ValueError, match="adaptive_max: must be at least 1"):
        config.validate({"filter.adaptive_max": 0.5})


def test_the_scale_goes_below_one_only_on_twenty_samples_of_evidence():
    # the running mean's first sample is the mean: one quiet fix would have set the scale
    # to the floor, and the gate with it; above 1 it follows at once (a receiver off by far)
    from ins_gnss_fusion.core.gate import DOWN_AFTER, GateMemory, InnovationGate
    cfg = config.validate({"filter.adaptive_window": 20.0}).filter.estimator
    gate = InnovationGate(cfg, 0.0)
    memory = GateMemory()
    for n in range(1, DOWN_AFTER + 1):
        memory.nis_mean["gnss_pos"] = (0.1, float(n), n)
        assert gate.noise_scale(memory, "gnss_pos") == (0.25 if n >= DOWN_AFTER else 1.0), n
    memory.nis_mean["gnss_pos"] = (9.0, 1.0, 1)
    assert gate.noise_scale(memory, "gnss_pos") == 9.0
    assert gate.noise_scale(memory, "gnss_vel") == 1.0        # (nothing learnt of it)


def test_the_first_fixes_after_an_outage_do_not_teach_the_gate(drive):
    # the drift an outage leaves is the INS's, not the receiver's: the scale after the
    # outage is the one before it, and the fixes after it re-anchor
    d = drive
    ms = _measurements(d, 1.0, gap=(60.0, 90.0))
    result, outcomes = _run(d, ms, **{"imu.gyro_bias": [0.001, -0.001, 0.002]})
    pos = [(o, m) for o, m in zip(outcomes, [None] * len(outcomes)) if o.kind == "gnss_pos"]
    scales = np.array([o.noise_scale for o, _ in pos])
    assert scales.max() < 2.0
    sol = result.solution
    t_rel = sol["t"] - d.t[0]
    tr = d.truth
    llh = np.column_stack([np.interp(sol["t"], tr.t, tr.llh[:, i]) for i in range(3)])
    got = np.column_stack([sol["lat"], sol["lon"], sol["h"]])
    err = np.linalg.norm(earth.llh_delta_to_ned(got, llh)[:, :2], axis=1)
    assert err[(t_rel > 89.0) & (t_rel < 90.0)].max() > 1.0      # it drifted in the outage
    assert err[t_rel > 95.0].max() < 1.0                          # and is back


def test_a_consistent_receiver_is_believed_at_once_a_jumping_one_is_not(drive):
    # an INS 50 m off: fixes that agree with each other are applied (forced) within a
    # second; the same with the belief off wait gate_reset_time
    d = drive
    tr = d.truth
    nav_off = earth.ned_to_llh(np.array([50.0, 0.0, 0.0]), tr.llh[0])
    results = {}
    for believe in (True, False):
        params = config.validate({"gnss.lever_arm": LEVER_ARM.tolist(), "aids.zupt": False,
                                  "aids.zaru": False, "filter.clock_states": False,
                                  "filter.gate_believes_receiver": believe})
        nav = NavState(tr.quat[0].copy(), nav_off, tr.vel_n[0].copy(), np.zeros(3),
                       np.zeros(3))
        P0 = initial_covariance(tr.euler[0], np.full(3, 0.01), [0.05] * 3, VEL_STD,
                                params.imu)
        res = run_offline(OfflineInputs(params, d.t, d.gyro, d.accel, _measurements(d, 1.0),
                                        (float(d.t[0]), nav, P0)), 10.0)
        sol = res.solution
        llh = np.column_stack([np.interp(sol["t"], tr.t, tr.llh[:, i]) for i in range(3)])
        got = np.column_stack([sol["lat"], sol["lon"], sol["h"]])
        err = np.linalg.norm(earth.llh_delta_to_ned(got, llh)[:, :2], axis=1)
        results[believe] = (sol["t"] - d.t[0])[np.argmax(err < 2.0)]
    assert results[True] < 1.0 and results[False] > 4.0


@pytest.mark.parametrize("probability", [0.5, 0.99, 0.999, 0.9999, 0.999999])
def test_the_gate_threshold_is_the_chi_square_quantile(probability):
    """scipy.special's inverse survival function gives scipy.stats' quantile: the gate
    thresholds do not move with the lighter import."""
    from scipy.stats import chi2

    from ins_gnss_fusion.core.gate import ChiSquareGate
    gate = ChiSquareGate(probability)
    for dof in range(1, 7):
        assert gate.threshold(dof) == pytest.approx(chi2.ppf(probability, dof), rel=1e-12)
    assert ChiSquareGate(None).threshold(3) == np.inf
