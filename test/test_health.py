"""The consistency monitor (``ins_gnss_fusion.health``): the verdict from windowed rates,
closed-form on given outcomes, and on an engine: a healthy drive stays OK through its turns,
a filter started 90 deg off in heading with a confident sigma is an ERROR within 10 s of
moving, naming the innovations."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from ins_gnss_fusion import config, health
from ins_gnss_fusion.core.attitude import quat_from_euler
from ins_gnss_fusion.core.estimator import NavState, initial_covariance
from ins_gnss_fusion.fusion import FusionEngine
from ins_gnss_fusion.profiles.turin import turin_parameters
from synthetic_drive import LEVER_ARM, POS_STD, VEL_STD, make_drive


def _feed(mon, t, kind, nis, status="applied", dof=3):
    mon(t, [SimpleNamespace(kind=kind, dof=dof)],
        [SimpleNamespace(kind=kind, status=status, nis=nis)])


def test_ratio_is_the_rms_normalized_innovation():
    mon = health.Consistency()
    for k in range(50):
        _feed(mon, 0.2 * k, "gnss_pos", 3.0 * (1.0 if k % 2 else 3.0))   # NIS/dof 1 and 3
    s = mon.summary()["gnss_pos"]
    assert s["updates"] == 50 and s["ratio"] == pytest.approx(math.sqrt(2.0), rel=1e-12)
    assert mon.verdict() == (health.OK, "")


def test_large_innovations_are_an_error_naming_the_kind():
    mon = health.Consistency()
    for k in range(20):
        _feed(mon, 0.2 * k, "gnss_vel", 3.0 * 36.0)                    # 6 sigma
    level, why = mon.verdict()
    assert level == health.ERROR
    assert why == "GNSS velocity innovations 6.0x their sigma over 20 s"
    # 4 sigma: a WARN
    mon = health.Consistency()
    for k in range(20):
        _feed(mon, 0.2 * k, "gnss_vel", 3.0 * 16.0)
    assert mon.verdict()[0] == health.WARN


def test_a_few_refusals_are_ok_a_rate_is_not():
    mon = health.Consistency()
    for k in range(100):
        _feed(mon, 0.2 * k, "gnss_vel", 3.0, "gated" if k % 50 == 7 else "applied")
    assert mon.verdict()[0] == health.OK          # 2 % refused: a tight turn
    mon = health.Consistency()
    for k in range(100):
        _feed(mon, 0.2 * k, "gnss_pos", 3.0, "gated" if k % 4 == 0 else "applied")
    level, why = mon.verdict()
    assert level == health.WARN
    assert why == "25% of the GNSS positions refused by the gate over 20 s"


def test_fixes_forced_in_at_once_most_of_the_time_are_an_error():
    """A solution that keeps leaving the fixes, each forced back at once (the gate takes a
    fix the receiver's own history vouches for), has no refusal and no recovery from one
    to count (found by review: a gyro axis of the wrong sign, 243 of 416 fixes forced, never
    an ERROR). More than half of a kind forced in over the window is an ERROR; a recovery's
    5 s of forced fixes after an outage (a quarter of the window) is not."""
    mon = health.Consistency()
    for k in range(100):
        _feed(mon, 0.2 * k, "gnss_pos", 3.0 * (400.0 if k % 5 < 3 else 4.0),
              "forced" if k % 5 < 3 else "applied")
    level, why = mon.verdict()
    assert level == health.ERROR and mon.summary()["gnss_pos"]["recoveries"] == 0
    assert why == "60% of the GNSS positions forced in over 20 s: the solution keeps leaving them"
    mon = health.Consistency()
    for k in range(100):
        _feed(mon, 0.2 * k, "gnss_pos", 3.0, "forced" if k < 25 else "applied")
    assert mon.verdict() == (health.OK, "")
    assert dict(mon.values())["gnss_pos window forced share"] == 0.25
    # after an outage longer than the window, the recovery's 5 s of forced fixes are all the
    # window holds at first (found by review: an ERROR for 20 s after every long tunnel)
    mon = health.Consistency()
    for k in range(200):                          # 40 s of fixes
        _feed(mon, 0.2 * k, "gnss_pos", 3.0)
    worst = health.OK
    for k in range(200):                          # a 30 s outage, then 5 s forced back
        t = 70.0 + 0.2 * k
        _feed(mon, t, "gnss_pos", 3.0 * 400.0 if k < 25 else 3.0,
              "forced" if k < 25 else "applied")
        worst = max(worst, mon.verdict()[0])
    assert worst == health.OK


def test_one_jump_refused_or_one_recovery_does_not_swamp_the_mean():
    mon = health.Consistency()
    for k in range(50):
        _feed(mon, 0.2 * k, "gnss_pos", 3.0)
    _feed(mon, 10.0, "gnss_pos", 3.0 * 160000.0, "gated")     # 200 m on a 0.5 m sigma
    _feed(mon, 10.2, "gnss_pos", 3.0 * 900.0, "forced")
    s = mon.summary()["gnss_pos"]
    assert s["ratio"] == pytest.approx(1.0) and s["recoveries"] == 1
    assert mon.verdict() == (health.OK, "")


def test_the_window_forgets_and_a_rewind_counts_once():
    mon = health.Consistency()
    for k in range(20):
        _feed(mon, 0.2 * k, "gnss_pos", 3.0 * 100.0)
    assert mon.verdict()[0] == health.ERROR
    # a rewind applies the same stamps again: one entry each, the last outcome
    for k in range(20):
        _feed(mon, 0.2 * k, "gnss_pos", 3.0)
    assert mon.summary()["gnss_pos"]["updates"] == 20 and mon.verdict()[0] == health.OK
    for k in range(20):
        _feed(mon, 30.0 + 0.2 * k, "gnss_pos", 3.0 * 100.0)
    for k in range(60):
        _feed(mon, 60.0 + 0.2 * k, "gnss_pos", 3.0)
    s = mon.summary()["gnss_pos"]
    assert s["updates"] == 60 and s["ratio"] == pytest.approx(1.0)


def test_forced_back_twice_in_a_minute_is_divergence():
    mon = health.Consistency()

    def refused_then_forced(t0):
        for k in range(25):                      # 5 s refused, then forced for 5 s
            _feed(mon, t0 + 0.2 * k, "gnss_pos", 3.0 * 400.0, "gated")
        for k in range(25):
            _feed(mon, t0 + 5.0 + 0.2 * k, "gnss_pos", 3.0 * 400.0, "forced")

    refused_then_forced(10.0)
    assert mon.summary()["gnss_pos"]["recoveries"] == 1   # once: what the gate is there for
    assert "forced back" not in mon.verdict()[1]
    refused_then_forced(40.0)
    level, why = mon.verdict()
    assert level == health.ERROR
    assert "forced back onto the GNSS positions it refused 2 times in 60 s" in why
    _feed(mon, 66.0, "gnss_pos", 3.0, "applied")
    # 21 s since the last recovery: no longer a divergence, but the window holds the 4 s of
    # forced fixes that followed it (and nothing else: no fix came for 16 s)
    assert mon.verdict() == (health.ERROR, "95% of the GNSS positions forced in over 20 s: "
                                           "the solution keeps leaving them")
    for k in range(100):
        _feed(mon, 66.2 + 0.2 * k, "gnss_pos", 3.0, "applied")
    assert mon.verdict() == (health.OK, "")
    _feed(mon, 100.0, "gnss_pos", 3.0, "applied")              # the first is 85 s old
    assert mon.summary()["gnss_pos"]["recoveries"] == 1


def test_the_forced_fix_after_an_outage_or_vouched_for_is_no_divergence():
    mon = health.Consistency()
    for t0 in (0.0, 40.0, 80.0):                 # 20 s of fixes, a 20 s outage, forced back
        _feed(mon, t0 + 20.0, "gnss_pos", 3.0 * 400.0, "forced")
        for k in range(1, 100):
            _feed(mon, t0 + 20.0 + 0.2 * k, "gnss_pos", 3.0)
    # a fix just above the gate that the receiver's own steps vouch for, every 15 s
    for t in (125.1, 140.1):
        _feed(mon, t, "gnss_pos", 3.0 * 9.0, "forced")
    assert mon.summary()["gnss_pos"]["recoveries"] == 0
    assert mon.verdict() == (health.OK, "")


# --------------------------------------------------------------------------- on an engine
PARAMS = config.validate({**turin_parameters(), "gnss.lever_arm": LEVER_ARM.tolist(),
                          "gnss.pos_std": POS_STD.tolist(), "gnss.vel_std": VEL_STD.tolist()})


@pytest.fixture(scope="module")
def drive():
    return make_drive(duration=70.0, rest=10.0, seed=3)


def _run(d, start=None, params=PARAMS):
    """``(verdicts, engine)``: the verdict each 0.5 s of stamps, [(t, level, message)], of
    the drive fed from the first sample after ``start`` (``(t0, nav, P0)``; None: auto)."""
    verdicts = []
    engine = FusionEngine(params, output_rate=2.0,
                          on_output=lambda t, _: verdicts.append((t, *engine.health.verdict())))
    first = 0
    if start is not None:
        engine.start(*start)
        first = int(np.searchsorted(d.t, start[0], side="right"))
    gnss = {int(k): j for j, k in enumerate(d.gnss_idx)}
    cp, cv = np.diag(np.square(POS_STD)), np.diag(np.square(VEL_STD))
    for k in range(first, d.t.size):
        t = float(d.t[k])
        if k in gnss:
            j = gnss[k]
            engine.push(engine.gnss_position(t, d.gnss_llh[j], cp))
            engine.push(engine.gnss_velocity(t, d.gnss_vel[j], cv))
        engine.push_imu(t, tuple(d.gyro[k]), tuple(d.accel[k]))
    engine.flush()
    return verdicts, engine


def _wrong_heading(d):
    """The start 2 s before moving, 90 deg off in heading with a 0.5 deg sigma."""
    k0 = int(np.searchsorted(d.t, d.move_t - 2.0))
    euler = d.truth.euler[k0] + np.array([0.0, 0.0, math.radians(90.0)])
    nav = NavState(quat_from_euler(euler), d.truth.llh[k0].copy(), d.truth.vel_n[k0].copy(),
                   np.zeros(3), np.zeros(3))
    P0 = initial_covariance(euler, np.radians([0.1, 0.1, 0.5]), POS_STD, VEL_STD,
                            PARAMS.imu)
    return float(d.t[k0]), nav, P0


def test_a_healthy_drive_stays_ok_through_its_turns(drive):
    verdicts, _ = _run(drive)
    assert len(verdicts) > 100
    ok = sum(level == health.OK for _, level, _ in verdicts)
    assert ok >= 0.95 * len(verdicts), [v for v in verdicts if v[1]]
    assert all(level != health.ERROR for _, level, _ in verdicts)


def test_a_confident_wrong_heading_is_an_error_within_10_s_of_moving(drive):
    verdicts, _ = _run(drive, _wrong_heading(drive))
    errors = [(t, why) for t, level, why in verdicts if level == health.ERROR]
    assert errors, verdicts[-5:]
    assert errors[0][0] - drive.move_t < 10.0, errors[0]
    assert "innovations" in errors[0][1] or "refused by the gate" in errors[0][1]


def test_an_inconsistent_solution_is_ended_and_started_again_from_the_gnss(drive):
    """The same confident wrong heading: after filter.reinit_inconsistent s of ERROR the
    engine re-initializes from the GNSS (once), and the solution is consistent again."""
    d = drive
    params = config.validate({**PARAMS.values, "filter.reinit_inconsistent": 10.0})
    verdicts, engine = _run(d, _wrong_heading(d), params)
    assert engine.counts.get("re-initialized: inconsistent") == 1, engine.counts
    first_error = next(t for t, level, _ in verdicts if level == health.ERROR)
    assert verdicts[-1][1] == health.OK
    # ERROR for 10 s, then a new start: the last 20 s are OK and follow the truth
    assert all(level == health.OK for t, level, _ in verdicts if t > first_error + 35.0)
    yaw = engine.filter.nav.euler[2]
    truth = d.truth.euler[np.searchsorted(d.t, engine.filter.t), 2]
    assert abs(math.degrees(math.remainder(yaw - truth, 2 * math.pi))) < 2.0
    # off (the default): the wrong state lives on, ERROR nearly to the end (59 s after
    # moving, against 30 s re-initialized)
    assert not FusionEngine(PARAMS)._reinit_inconsistent
    last_on = max(t for t, level, _ in verdicts if level == health.ERROR)
    off, _ = _run(d, _wrong_heading(d))
    last_off = max(t for t, level, _ in off if level == health.ERROR)
    assert last_off > last_on + 20.0
