"""A vehicle that is not the Turin one: mounting, time offsets, other IMU rates, velocity
stamped apart from its fix, repeated samples, sigma floors, the gate's recovery and the
land-vehicle aids. All through :class:`ins_gnss_fusion.fusion.FusionEngine`, the code the node
runs, on the seeded synthetic drive of ``synthetic_drive.py``."""
import dataclasses
import math

import numpy as np
import pytest

from ins_gnss_fusion import config
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.aids import NonHolonomic, ZeroRate, ZeroVelocity
from ins_gnss_fusion.core.attitude import mount_matrix
from ins_gnss_fusion.core.error_state_ekf import ErrorStateEkf
from ins_gnss_fusion.core.estimator import NavState, initial_covariance
from ins_gnss_fusion.core.measurements import GnssPosition, GnssVelocity
from ins_gnss_fusion.fusion import FusionEngine
from ins_gnss_fusion.app.offline import drive as drive_engine

from synthetic_drive import LEVER_ARM, POS_STD, VEL_STD, make_drive, truth_parameters

#: an IMU somewhat worse than the drive's (so that the aids have something to do)
#: the drive's IMU and GNSS share one clock: no clock states here, so that two runs compare row
#: by row on the IMU stamps (test_clock_states.py estimates a clock that lags)
BASE = {"gnss.lever_arm": LEVER_ARM.tolist(), "aids.zupt": False, "aids.zaru": False,
        "gnss.pos_std_min": [0.0, 0.0, 0.0], "gnss.vel_std_min": [0.0, 0.0, 0.0],
        "filter.clock_states": False}


@pytest.fixture(scope="module")
def drive():
    return make_drive(duration=70.0, rest=12.0, seed=3)


def _gnss(d, keep=None, vel_shift=0.0, pos=True, vel=True):
    ms = []
    for j, k in enumerate(d.gnss_idx):
        t = float(d.t[k])
        if keep is not None and not keep(t - d.t[0]):
            continue
        if pos:
            ms.append(GnssPosition(t, d.gnss_llh[j], np.diag(POS_STD ** 2), LEVER_ARM))
        if vel:
            # a velocity stamped vel_shift from the fix is the velocity at its own stamp (the
            # lever-arm rate, under 1 cm/s here, left out of the shifted ones)
            v = d.gnss_vel[j]
            if vel_shift:
                k2 = k + int(round(vel_shift * 200.0))
                v = v - d.truth.vel_n[k] + d.truth.vel_n[k2]
                t2 = float(d.t[k2])
            else:
                t2 = t
            ms.append(GnssVelocity(t2, v, np.diag(VEL_STD ** 2), LEVER_ARM))
    ms.sort(key=lambda m: (m.t, m.order))
    return ms


def _start(d, params, llh_error=(0.0, 0.0, 0.0), pos_std=None):
    tr = d.truth
    p = params.imu
    nav = NavState(tr.quat[0].copy(), earth.ned_to_llh(np.asarray(llh_error), tr.llh[0]),
                   tr.vel_n[0].copy(), np.zeros(3), np.zeros(3))
    P0 = initial_covariance(tr.euler[0], np.full(3, 0.01), pos_std or POS_STD, VEL_STD, p)
    return nav, P0


def _run(d, values, t=None, gyro=None, accel=None, ms=None, start=True, **kw):
    params = config.validate({**BASE, **values})
    eng = FusionEngine(params, output_rate=10.0)
    t = d.t if t is None else t
    gyro = d.gyro if gyro is None else gyro
    accel = d.accel if accel is None else accel
    if start:
        nav, P0 = _start(d, params, **kw)
        eng.start(float(t[0]), nav, P0)
        t, gyro, accel = t[1:], gyro[1:], accel[1:]
    res = drive_engine(eng, t, gyro, accel, _gnss(d) if ms is None else ms)
    return res, eng


def _horizontal_error(d, sol, t_rel=None):
    """Horizontal error (m) of each solution row against the truth (rows on IMU stamps)."""
    tr = d.truth
    k = np.clip(np.searchsorted(d.t, sol["t"] - 1e-7), 0, len(d.t) - 1)
    llh = np.column_stack([sol["lat"], sol["lon"], sol["h"]])
    e = earth.llh_delta_to_ned(llh, tr.llh[k])
    return np.hypot(e[:, 0], e[:, 1])


def _same(a, b, tol=1e-6):
    ta, tb = np.round(a["t"], 6), np.round(b["t"], 6)
    common, ia, ib = np.intersect1d(ta, tb, return_indices=True)
    assert len(common) > 0.95 * len(ta)
    la = np.column_stack([a["lat"], a["lon"], a["h"]])[ia]
    lb = np.column_stack([b["lat"], b["lon"], b["h"]])[ib]
    return float(np.max(np.linalg.norm(earth.llh_delta_to_ned(la, lb), axis=1)))


def test_a_rotated_imu_with_its_mount_gives_the_aligned_solution(drive):
    d = drive
    ref, _ = _run(d, {})
    for conv in ("flu", "frd"):
        rpy = [math.radians(-0.5), math.radians(-6.4), math.radians(185.6)]
        M = mount_matrix(rpy, conv)
        # the sensor's FRD data: u_imu = M^T u_vehicle
        res, _ = _run(d, {"imu.mount_rpy": rpy, "imu_convention": conv},
                      gyro=d.gyro @ M, accel=d.accel @ M)
        assert _same(ref.solution, res.solution) < 1e-6
    # without the mount the same data go wrong (metres, though the gate keeps believing
    # the fixes, which agree with each other)
    res, _ = _run(d, {}, gyro=d.gyro @ M, accel=d.accel @ M)
    assert _same(ref.solution, res.solution) > 1.0


def test_imu_stamps_late_are_undone_by_the_time_offset(drive):
    d = drive
    ref, _ = _run(d, {})
    late = d.t + 0.25
    # the engine adds imu.time_offset to each stamp before anything else
    params = config.validate({**BASE, "imu.time_offset": -0.25})
    eng = FusionEngine(params, output_rate=10.0)
    nav, P0 = _start(d, params)
    eng.start(float(d.t[0]), nav, P0)
    res = drive_engine(eng, late[1:], d.gyro[1:], d.accel[1:], _gnss(d))
    assert _same(ref.solution, res.solution) < 1e-6
    # uncorrected, the 0.25 s shows: metres at 12 m/s
    eng = FusionEngine(config.validate(BASE), output_rate=10.0)
    nav, P0 = _start(d, config.validate(BASE))
    eng.start(float(late[0]), nav, P0)
    bad = drive_engine(eng, late[1:], d.gyro[1:], d.accel[1:], _gnss(d))
    assert np.max(_horizontal_error(d, bad.solution)) > 1.0
    # the GNSS offset shifts the measurements the same way (a receiver stamping 0.5 s early)
    shifted = [dataclasses.replace(m, t=m.t - 0.5) for m in _gnss(d)]
    res, _ = _run(d, {"gnss.time_offset": 0.5}, ms=shifted)
    assert _same(ref.solution, res.solution) < 1e-6


def _resampled(d, factor):
    """The drive's IMU at 200 Hz * factor: pairs averaged (factor 1/2) or each interval
    split in two with the same mean rate and force (factor 2): the same motion."""
    if factor == 0.5:
        n = (len(d.t) - 1) // 2 * 2
        t = d.t[0:n + 1:2]
        g = 0.5 * (d.gyro[1:n + 1:2] + d.gyro[2:n + 1:2])
        a = 0.5 * (d.accel[1:n + 1:2] + d.accel[2:n + 1:2])
        return t, np.vstack([d.gyro[:1], g]), np.vstack([d.accel[:1], a])
    mid = 0.5 * (d.t[:-1] + d.t[1:])
    t = np.empty(2 * len(d.t) - 1)
    t[0::2], t[1::2] = d.t, mid
    g = np.empty((len(t), 3))
    a = np.empty((len(t), 3))
    g[0::2], g[1::2] = d.gyro, d.gyro[1:]
    a[0::2], a[1::2] = d.accel, d.accel[1:]
    return t, g, a


@pytest.mark.parametrize("factor", [0.5, 2.0])
def test_100_and_400_hz_inputs_track_and_propagate_in_seconds(drive, factor):
    d = drive
    t, g, a = _resampled(d, factor)
    params = config.validate(BASE)
    eng = FusionEngine(params, output_rate=10.0, record=True)
    nav, P0 = _start(d, params)
    eng.start(float(t[0]), nav, P0)
    res = drive_engine(eng, t[1:], g[1:], a[1:], _gnss(d))
    err = _horizontal_error(d, res.solution)
    assert np.sqrt(np.mean(err ** 2)) < 0.5 and err.max() < 1.5
    # covariance steps every 0.05 s (filter.cov_interval) whatever the rate: about 20 per
    # second plus one at each GNSS stamp (5 Hz, position and velocity together)
    steps = len(eng.filter.estimator.record) / (t[-1] - t[0])
    assert 20.0 <= steps <= 26.0


def test_velocity_stamped_before_its_fix_is_used_and_initializes(drive):
    d = drive
    ms = _gnss(d, vel_shift=-0.125)
    res, eng = _run(d, {}, ms=ms)
    st = eng.stats
    n = len(d.gnss_idx)
    assert st.applied.get("gnss_vel", 0) >= n - 1 and st.applied.get("gnss_pos", 0) == n
    assert np.sqrt(np.mean(_horizontal_error(d, res.solution) ** 2)) < 0.5
    # auto-initialization pairs a velocity within 0.25 s of its fix
    res, eng = _run(d, {"initial_state.mode": "auto", "aids.zupt": True}, ms=ms, start=False)
    assert eng.filter is not None and len(res.solution["t"]) > 0
    err = _horizontal_error(d, res.solution)
    assert np.sqrt(np.mean(err[-200:] ** 2)) < 1.0


def test_position_only_and_velocity_only_sources(drive):
    d = drive
    res, eng = _run(d, {}, ms=_gnss(d, vel=False))
    assert eng.stats.applied.get("gnss_vel", 0) == 0
    assert np.sqrt(np.mean(_horizontal_error(d, res.solution) ** 2)) < 0.6
    res, eng = _run(d, {"initial_state.mode": "auto"}, ms=_gnss(d, vel=False), start=False)
    assert eng.filter is not None     # velocity from the difference of fixes
    # velocity only: the position is held by the initial state, its error grows slowly
    res, eng = _run(d, {}, ms=_gnss(d, pos=False))
    assert eng.stats.applied.get("gnss_pos", 0) == 0
    assert _horizontal_error(d, res.solution).max() < 5.0


def test_repeated_samples_are_counted_and_used(drive):
    d = drive
    g, a = d.gyro.copy(), d.accel.copy()
    rep = np.arange(100, len(d.t), 50)            # 2 %: sample-and-hold of the previous
    g[rep], a[rep] = g[rep - 1], a[rep - 1]
    res, eng = _run(d, {}, gyro=g, accel=a)
    assert eng.counts["imu repeated samples"] == len(rep)
    assert eng.stats.imu_accepted == len(d.t) - 1
    assert np.sqrt(np.mean(_horizontal_error(d, res.solution) ** 2)) < 0.6


def test_the_sigma_floor_raises_an_over_confident_receiver(drive):
    params = config.validate({"gnss.pos_std_min": [0.05, 0.05, 0.1]})
    eng = FusionEngine(params)
    t = float(drive.t[10])
    m = GnssPosition(t, drive.gnss_llh[0], np.diag([1e-4, 4e-4, 1e-4]), LEVER_ARM)
    seen = []
    eng._window._sink = lambda prio, item: seen.append(item)
    eng.push(m)
    assert np.allclose(np.diag(seen[0].cov_ned), [0.0025, 0.0025, 0.01])
    m = GnssPosition(t, drive.gnss_llh[0], np.diag([1.0, 1.0, 4.0]), LEVER_ARM)
    eng.push(m)
    assert seen[1] is m          # above the floor: untouched


def _jumped_fixes(d, start, end, north=200.0):
    out = []
    for m in _gnss(d):
        if isinstance(m, GnssPosition) and start <= m.t - d.t[0] < end:
            m = GnssPosition(m.t, earth.ned_to_llh(np.array([north, 0.0, 0.0]), m.llh),
                             m.cov_ned, LEVER_ARM)
        out.append(m)
    return out


@pytest.mark.parametrize("length", [3.0, 5.0, 8.0])
def test_a_gnss_jump_is_refused_as_a_jump_and_never_forced_in(drive, length):
    """200 m for 3, 5 and 8 s, also longer than gate_reset_time (5 s): the step between two
    fixes is beyond what the INS can drift in 0.2 s, so it is a jump of the GNSS, refused
    (not forced onto the state) until the good fixes return, which fit at once."""
    d = drive
    res, eng = _run(d, {}, ms=_jumped_fixes(d, 30.0, 30.0 + length))
    n = int(round(length * 5))
    assert eng.stats.rejected["gnss_pos"] == {"innovation gate (jump)": n}
    assert eng.stats.forced.get("gnss_pos", 0) == 0
    err = _horizontal_error(d, res.solution)
    t_rel = res.solution["t"] - d.t[0]
    assert err.max() < 1.5
    assert err[t_rel > 30.0 + length + 1.0].max() < 0.3     # on the good fixes again


def test_a_gnss_that_stays_moved_is_followed_after_jump_time(drive):
    """A jump that does not end (a new datum, a receiver re-initialized elsewhere) is held
    off for filter.jump_time, then re-anchored on: no lock-out."""
    d = drive
    res, eng = _run(d, {"filter.jump_time": 4.0}, ms=_jumped_fixes(d, 20.0, 1e9, north=50.0))
    assert eng.stats.forced.get("gnss_pos", 0) >= 1
    jumps = eng.stats.rejected["gnss_pos"]["innovation gate (jump)"]
    assert 19 <= jumps <= 20                           # 4 s of fixes at 5 Hz
    err = _horizontal_error(d, res.solution)
    t_rel = res.solution["t"] - d.t[0]
    assert err[(t_rel > 20.0) & (t_rel < 23.9)].max() < 1.5    # held off: on the truth
    moved = np.abs(err[t_rel > 30.0] - 50.0)
    assert moved.max() < 1.5                          # then on the moved GNSS


def test_a_drifted_state_is_brought_back_by_fixes_that_agree_with_each_other(drive):
    d = drive
    # an over-confident state 50 m off (a drifted INS): the first fix is refused, the next
    # ones moved as the receiver's own velocity says (they contradict the INS, not the
    # receiver's history), so they are believed at once and the state re-anchors
    res, eng = _run(d, {}, llh_error=(50.0, 0.0, 0.0), pos_std=[0.05, 0.05, 0.05])
    assert eng.stats.forced.get("gnss_pos", 0) >= 1
    err = _horizontal_error(d, res.solution)
    t_rel = res.solution["t"] - d.t[0]
    assert err[t_rel < 0.15].min() > 40.0          # the first fix has no history: refused
    assert err[t_rel > 2.0].max() < 1.5             # back on the GNSS within two seconds


def test_a_drifted_state_waits_for_the_gate_reset_when_the_fixes_jump(drive):
    # the same state 50 m off, but for 4 s each fix 3 m from the last against its own
    # velocity: the receiver contradicts itself, a jump, held off for jump_time (10 s) from
    # its step, then re-anchored
    d = drive
    ms = []
    for i, m in enumerate(_gnss(d)):
        if isinstance(m, GnssPosition) and d.t[0] + 0.0 <= m.t < d.t[0] + 4.0:
            north = 3.0 * (i // 2 % 2)
            m = dataclasses.replace(m, llh=earth.ned_to_llh(np.array([north, 0.0, 0.0]),
                                                            m.llh))
        ms.append(m)
    res, eng = _run(d, {}, ms=ms, llh_error=(50.0, 0.0, 0.0), pos_std=[0.05, 0.05, 0.05])
    err = _horizontal_error(d, res.solution)
    t_rel = res.solution["t"] - d.t[0]
    assert err[t_rel < 9.5].min() > 40.0
    assert err[t_rel > 11.0].max() < 1.5


def _aided(d, values, outage):
    keep = (lambda t: not (outage[0] <= t < outage[1]))
    res, eng = _run(d, {**values, "imu.accel_bias": [0.0, 0.0, 0.0]}, ms=_gnss(d, keep=keep),
                    gyro=d.gyro + np.radians([0.05, -0.05, 0.08]),
                    accel=d.accel + np.array([0.04, -0.03, 0.02]))
    t_rel = res.solution["t"] - d.t[0]
    inside = (t_rel >= outage[0]) & (t_rel < outage[1])
    return _horizontal_error(d, res.solution)[inside].max(), eng


def test_zupt_and_zaru_hold_a_vehicle_at_rest_through_an_outage(drive):
    noisy = {"imu.gyro_turn_on_std": [0.002] * 3, "imu.accel_turn_on_std": [0.05] * 3}
    off, _ = _aided(drive, noisy, (1.0, 11.0))
    on, eng = _aided(drive, {**noisy, "aids.zupt": True, "aids.zaru": True}, (1.0, 11.0))
    assert eng.stats.applied.get("zupt", 0) > 30 and eng.stats.applied.get("zaru", 0) >= 5
    assert eng.aids.counts["standstills"] >= 1
    assert on < 0.2 * off and on < 0.3, (on, off)


def test_zupts_taken_back_leave_the_filter_that_never_had_them(drive):
    """TimeOrderedFilter.retract: taking back the ZUPTs stamped after a time (one of them
    still pending, ahead of the IMU) leaves the state, covariance and applied counts of a
    filter that was never given them, and the measurements of other kinds at their stamps
    stay."""
    from ins_gnss_fusion.fusion import new_filter
    d = drive
    params = config.validate(BASE)
    nav, P0 = _start(d, params)
    since = float(d.t[1200])                     # the last 1.5 s of 7.5 s at rest

    def run(all_zupts):
        filt = new_filter(params, float(d.t[0]), nav, P0)
        for k in range(1, 1500):
            filt.push_imu(float(d.t[k]), d.gyro[k].tolist(), d.accel[k].tolist())
            if k % 20 == 0 and (all_zupts or d.t[k] <= since):
                filt.push(ZeroVelocity(float(d.t[k]), 0.02))
            if k % 40 == 0:                      # a fix at every other ZUPT's stamp
                filt.push(GnssPosition(float(d.t[k]), d.truth.llh[k], np.diag(POS_STD ** 2),
                                       np.zeros(3)))
        if all_zupts:
            filt.push(ZeroVelocity(float(d.t[1510]), 0.02))
        return filt

    a, b = run(True), run(False)
    assert a.stats.applied["zupt"] == b.stats.applied["zupt"] + 14
    assert a.retract(("zupt",), since) == 15
    assert a.stats.applied == b.stats.applied
    np.testing.assert_allclose(a.nav.llh[:2], b.nav.llh[:2], rtol=0, atol=1e-14)
    np.testing.assert_allclose(a.nav.vel_n, b.nav.vel_n, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.P, b.P, rtol=1e-9, atol=1e-18)
    assert a.retract(("zupt",), since) == 0
    # only those within the kept history (2 s: 10 ZUPTs, 5 of them taken back already)
    n = a.retract(("zupt",), float(d.t[0]))
    assert 4 <= n <= 6 and a.stats.applied["zupt"] == 60 - n, n


def test_moving_off_in_an_outage_takes_back_the_standstills_last_zupts():
    """A car moves off 2 s before the end of a GNSS outage that began at rest. The
    standstill detector sees the motion only once a block shows it, after the ZUPTs have
    held the INS still while it crept; the ZUPTs and ZARUs of the standstill's last window
    are taken back and the IMU alone follows the start. Without that the solution ended
    0.10 m off at the outage's end (0.08 m 2 s earlier), its sigma 0.16 m."""
    from ins_gnss_fusion.app.offline import InnovationLog
    d = make_drive(duration=40.0, rest=20.0, seed=3)
    params = config.validate({**BASE, "aids.zupt": True, "aids.zaru": True})
    t0 = d.t[0]
    log = InnovationLog()
    eng = FusionEngine(params, output_rate=10.0, on_update=log)
    eng.start(float(t0), *_start(d, params))
    res = drive_engine(eng, d.t[1:], d.gyro[1:], d.accel[1:],
                       _gnss(d, keep=lambda s: not (12.0 <= s < 24.0)))
    assert eng.counts["aids taken back as the vehicle moved off"] == 1
    # the log of the updates forgets those taken back (the report's outcome counts and NIS)
    outcomes = log.outcomes()
    for kind in ("zupt", "zaru", "gnss_pos"):
        assert outcomes[kind].get("applied", 0) == eng.stats.applied[kind], kind
    assert len(log.series()["zupt"]["t"]) == eng.stats.applied["zupt"]
    sol = res.solution
    k = np.searchsorted(np.asarray(sol["t"]) - t0, 24.0 - 1e-6) - 1
    err = _horizontal_error(d, sol)[k]
    sigma = math.hypot(sol["lat_std"][k], sol["lon_std"][k])
    assert err < 0.06 and err < sigma, (err, sigma)


def test_a_stop_whose_zupts_the_gate_refuses_is_brought_to_rest(drive):
    # a stop in an outage, the INS velocity 0.5 m/s off with a covariance that says 5 mm/s
    # (and an IMU said to be nearly perfect, so that it stays small): every ZUPT is refused
    # at first. A run of refusals gate_reset_time s long forces them in (the standstill is
    # not vetoed: 0.5 m/s is below aids.ins_speed_max), and the vehicle is held at rest for
    # the rest of the stop. Never forced, the refused ZUPTs let the velocity error carry the
    # position off (0.5 m/s for 11 s).
    d = drive
    values = {"aids.zupt": True, "aids.zaru": False, "imu.accel_turn_on_std": [1e-3] * 3,
              "imu.gyro_turn_on_std": [1e-5] * 3}
    keep = (lambda t: t >= 11.5)

    def run():
        params = config.validate({**BASE, **values})
        forced = []

        def watch(t, measurements, outcomes):
            for o in outcomes:
                if o.kind == "zupt" and o.status in ("gated", "forced"):
                    forced.append((t - d.t[0], o.status))

        eng = FusionEngine(params, output_rate=10.0, on_update=watch)
        nav, _ = _start(d, params)
        nav = dataclasses.replace(nav, vel_n=nav.vel_n + np.array([0.5, 0.0, 0.0]))
        P0 = initial_covariance(d.truth.euler[0], np.full(3, 1e-3), POS_STD, [0.005] * 3,
                                params.imu)
        eng.start(float(d.t[0]), nav, P0)
        res = drive_engine(eng, d.t[1:], d.gyro[1:], d.accel[1:], _gnss(d, keep=keep))
        return res, eng, forced

    res, eng, outcomes = run()
    assert eng.stats.forced.get("zupt", 0) >= 1
    # the node's diagnostics say so: the forced ZUPT (a degraded report) and the standstill
    from ins_gnss_fusion.ros.diagnostics import degraded, diagnostics_values
    kv, _ = diagnostics_values(eng, {"imu": 0, "fix": 0, "vel": 0}, {"imu": 200.0,
                               "gnss": 5.0}, {}, 0)
    diag = dict(kv)
    assert diag["zupt forced"] == eng.stats.forced["zupt"]
    assert diag["standstills"] >= 1 and diag["standstills vetoed by the filter speed"] == 0
    assert "ZUPT forced in" in degraded(kv, {})
    first_refused = outcomes[0][0]
    first_forced = next(t for t, status in outcomes if status == "forced")
    gate = config.validate({**BASE, **values}).filter.estimator.gate_reset_time
    # a run of refusals forces it, not the first refusal of the stop
    assert first_forced >= first_refused + gate - 0.25, outcomes[:3]
    t_rel = res.solution["t"] - d.t[0]
    err = _horizontal_error(d, res.solution)
    speed = np.hypot(res.solution["vn"], res.solution["ve"])
    late = (t_rel > first_forced + 1.0) & (t_rel < 11.0)
    assert late.sum() > 10
    assert speed[late].max() < 0.05, speed[late].max()
    # held: the position stops moving once forced (the error of the refused part stays)
    assert np.ptp(err[late]) < 0.3, np.ptp(err[late])
    # never forced (the gate's recovery off for the ZUPT): the drift goes on to the end
    from ins_gnss_fusion.core.aids import ZeroVelocity as Zupt
    try:
        Zupt.recover = False
        res0, eng0, _ = run()
    finally:
        del Zupt.recover
    assert eng0.stats.forced.get("zupt", 0) == 0
    speed0 = np.hypot(res0.solution["vn"], res0.solution["ve"])
    assert speed0[late].min() > 0.4
    assert _horizontal_error(d, res0.solution)[late].max() > err[late].max() + 1.0


def test_the_filter_speed_vetoes_a_standstill_the_imu_sees():
    # constant samples look still to the IMU detector whatever the vehicle does (a steady
    # speed on a straight road, an IMU without vibration): the filter's own speed vetoes
    # the standstill above aids.ins_speed_max, and nothing but the NHC is due then
    from ins_gnss_fusion.core.aids import AidsConfig, LandVehicleAids

    class Est:
        rate = (0.0, 0.0, 0.0)

        def __init__(self, v):
            self.vel_n = v

    cfg = AidsConfig(zupt=True, zaru=True, nhc=True, ins_speed_max=2.0)
    for v, still in (((10.0, 3.0, 0.0), False), ((1.2, -1.0, 0.3), True)):
        aids = LandVehicleAids(cfg)
        kinds, states = set(), []
        for k in range(1, 601):
            t = k * 0.005
            states.append(aids.push_imu(t, (1e-4, -2e-4, 1e-4), (0.01, -0.02, -9.80), v))
            kinds |= {m.kind for m in aids.due(t, Est(v))}
        assert any(states) is still
        if still:
            assert aids.counts["standstills"] == 1
            assert aids.counts["standstills vetoed by the filter speed"] == 0
            assert {"zupt", "zaru"} <= kinds and "nhc" not in kinds
        else:
            assert aids.counts["standstills"] == 0
            assert aids.counts["standstills vetoed by the filter speed"] == 1
            assert kinds == {"nhc"}
        # without the filter's speed the IMU alone says still in both cases
        alone = LandVehicleAids(cfg)
        assert any([alone.push_imu(k * 0.005, (1e-4, -2e-4, 1e-4), (0.01, -0.02, -9.80))
                    for k in range(1, 601)])


def test_the_filter_acceleration_vetoes_steady_braking():
    """Constant braking keeps the specific force constant: the IMU detector takes it for
    rest (and a ZUPT there stops the INS metres short). The window's mean specific force,
    rotated by the filter's attitude, shows 1.3 m/s^2 of horizontal acceleration: above
    aids.ins_accel_max the standstill is vetoed; a level vehicle at rest whose accelerometer
    reads 0.3 m/s^2 of bias and tilt is not, and without the estimator the IMU alone
    says still."""
    from ins_gnss_fusion.core.aids import AidsConfig, LandVehicleAids
    from ins_gnss_fusion.core.error_state import FilterConfig
    params = config.validate()
    nav = NavState(np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.7, 0.1, 100.0]),
                   np.zeros(3), np.zeros(3), np.zeros(3))
    ekf = ErrorStateEkf(FilterConfig(params.imu), 0.0, nav, np.eye(21) * 1e-6)
    cfg = AidsConfig(zupt=True, zaru=False, nhc=False, ins_accel_max=0.8)
    for force, still in (((-1.3, 0.0, -9.79), False), ((0.3, 0.0, -9.80), True)):
        aids = LandVehicleAids(cfg)
        states = [aids.push_imu(k * 0.005, (1e-4, -2e-4, 1e-4), force, (0.5, 0.0, 0.0), ekf)
                  for k in range(1, 601)]
        assert any(states) is still
        assert aids.counts["standstills vetoed by the filter acceleration"] == (not still)
        alone = LandVehicleAids(cfg)
        assert any([alone.push_imu(k * 0.005, (1e-4, -2e-4, 1e-4), force, (0.5, 0.0, 0.0))
                    for k in range(1, 601)])
    # the attitude matters: the same braking read by an IMU yawed 90 deg is still braking
    yawed = NavState(np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]),
                     np.array([0.7, 0.1, 100.0]), np.zeros(3), np.zeros(3), np.zeros(3))
    ekf = ErrorStateEkf(FilterConfig(params.imu), 0.0, yawed, np.eye(21) * 1e-6)
    aids = LandVehicleAids(cfg)
    assert not any(aids.push_imu(k * 0.005, (1e-4, -2e-4, 1e-4), (0.0, -1.3, -9.79),
                                 (0.5, 0.0, 0.0), ekf) for k in range(1, 601))


def test_nhc_reduces_the_drift_of_an_outage_while_driving(drive):
    noisy = {"imu.gyro_turn_on_std": [0.002] * 3, "imu.accel_turn_on_std": [0.05] * 3}
    off, _ = _aided(drive, noisy, (30.0, 50.0))
    # the drive's pitch does not follow its climb (0.36 m/s of body vertical velocity): only
    # the lateral constraint holds, the vertical one is given a sigma that says so
    on, eng = _aided(drive, {**noisy, "aids.nhc": True, "aids.nhc_std": [0.05, 1.0]},
                     (30.0, 50.0))
    assert eng.stats.applied.get("nhc", 0) > 50
    assert on < 0.7 * off, (on, off)


def _jacobian_check(m, nav, P_diag=1e-6):
    """H of ``m`` against finite differences of z through the filter's own injection."""
    from ins_gnss_fusion.core.error_state import FilterConfig
    params = config.validate()
    P0 = np.eye(21) * P_diag
    ekf = ErrorStateEkf(FilterConfig(params.imu), 0.0, nav, P0)
    ekf._rate = (0.05, -0.02, 0.3)
    z0, H, _ = m.matrices(ekf.linearization())
    num = np.zeros_like(H)
    for i in range(21):
        e = ErrorStateEkf(FilterConfig(params.imu), 0.0, nav, P0)
        dx = np.zeros(21)
        dx[i] = 1e-6
        e._inject(dx)
        # the same raw rate compensated with the perturbed bias (no scale factor here)
        e._rate = tuple(np.add(ekf._rate, ekf._bg) - e._bg)
        z1, _, _ = m.matrices(e.linearization())
        # z = y - h(x): the true state x = xhat + dx makes h grow by H dx, z shrink by it
        num[:, i] = (z0 - z1) / 1e-6
    return H, num


@pytest.mark.parametrize("kind", ["zupt", "zaru", "nhc", "nhc_rotated", "nhc_lever"])
def test_aid_jacobians_match_finite_differences(kind):
    from ins_gnss_fusion.core.attitude import quat_from_euler
    nav = NavState(quat_from_euler(np.array([0.1, -0.2, 2.0])),
                   np.array([0.8, 0.13, 250.0]), np.array([8.0, -5.0, 0.4]),
                   np.array([1e-3, -2e-3, 5e-4]), np.zeros(3))
    m = {"zupt": ZeroVelocity(0.0, 0.02), "zaru": ZeroRate(0.0, np.array([1e-3, 2e-3, 0.0]),
                                                           1e-3),
         "nhc": NonHolonomic(0.0, (0.1, 0.1)),
         "nhc_rotated": NonHolonomic(0.0, (0.1, 0.1), mount_matrix([0.01, -0.02, 0.03], "frd")),
         "nhc_lever": NonHolonomic(0.0, (0.1, 0.1), mount_matrix([0.01, -0.02, 0.03], "frd"),
                                   np.array([-1.2, 0.3, 0.5])),
         }[kind]
    H, num = _jacobian_check(m, nav)
    assert np.allclose(H, num, atol=2e-5 * max(1.0, np.abs(H).max())), np.abs(H - num).max()


def test_an_infinite_imu_stamp_is_refused_and_is_not_a_restart(drive):
    # a stamp of +inf or NaN (an API caller's, a converter's bug) is refused and counted: it
    # never becomes the timeline's newest stamp, which would make the good samples after it
    # look like a restart of the source, nor ends an IMU gap (a re-initialization)
    d = drive
    params = config.validate(BASE)
    eng = FusionEngine(params, output_rate=10.0)
    nav, P0 = _start(d, params)
    eng.start(float(d.t[0]), nav, P0)
    n = 400
    for k in range(1, n):
        if k in (100, 200):
            eng.push_imu(math.inf if k == 200 else math.nan, d.gyro[k].tolist(),
                         d.accel[k].tolist())
        eng.push_imu(float(d.t[k]), d.gyro[k].tolist(), d.accel[k].tolist())
    eng.flush()
    assert eng.counts == {"imu rejected: non-finite stamp": 2}, eng.counts
    st = eng.stats
    assert st.imu_rejected == {} and st.imu_accepted == n - 1
    assert eng.filter.t == float(d.t[n - 1])


def test_missing_samples_are_counted_from_the_stamp_gaps(drive):
    """Samples a queue or a driver dropped leave gaps in the stamps: counted against the
    measured interval, whatever the rate; an even rate counts none."""
    d = drive
    _, eng = _run(d, {})
    assert "imu missing samples (stamp gaps)" not in eng.counts
    keep = np.ones(len(d.t), dtype=bool)
    keep[3000:3025] = False                   # a burst of 25 lost
    keep[np.arange(5000, 9000, 400)] = False   # and 10 single ones
    res, eng = _run(d, {}, t=d.t[keep], gyro=d.gyro[keep], accel=d.accel[keep])
    assert eng.counts["imu missing samples (stamp gaps)"] == 35
    assert eng.stats.imu_accepted == keep.sum() - 1
    t, g, a = _resampled(d, 0.5)              # 100 Hz: the interval is measured, not assumed
    _, eng = _run(d, {}, t=t, gyro=g, accel=a)
    assert "imu missing samples (stamp gaps)" not in eng.counts


def _live(d, eng, imu_shift):
    """Feed ``eng`` the drive in arrival order (each fix and velocity before the IMU sample of
    its index), the IMU stamps plus ``imu_shift(k)``; the outputs' (t, llh) rows."""
    out = []
    eng.on_output = lambda t, _stamp: out.append((t, *eng.filter.nav.llh))
    gnss = {int(k): j for j, k in enumerate(d.gnss_idx)}
    cov_p, cov_v = np.diag(np.square(POS_STD)), np.diag(np.square(VEL_STD))
    for k in range(len(d.t)):
        t = float(d.t[k])
        if k in gnss:
            eng.push(eng.gnss_position(t, d.gnss_llh[gnss[k]], cov_p))
            eng.push(eng.gnss_velocity(t, d.gnss_vel[gnss[k]], cov_v))
        eng.push_imu(t + imu_shift(k), tuple(d.gyro[k]), tuple(d.accel[k]))
    eng.flush()
    rows = np.array(out)
    return {"t": rows[:, 0], "lat": rows[:, 1], "lon": rows[:, 2], "h": rows[:, 3]}


def test_gnss_on_another_clock_than_the_imu_is_named_while_waiting(drive):
    """The IMU's stamps 2.6 s behind the GNSS (its driver restarted on another clock): the
    fixes are refused as ahead of the IMU, and the state says so instead of 'waiting for a
    fix' alone (until the run is long enough to re-synchronize); a fix on the IMU's clock
    clears it."""
    from ins_gnss_fusion.fusion import RESYNC_RUN
    d = drive
    eng = FusionEngine(config.validate({**BASE, "initial_state.mode": "auto"}), output_rate=10.0)
    cov_p = np.diag(np.square(POS_STD))
    for k in range(2000):
        t = float(d.t[k])
        if k % 40 == 0 and 0 < k // 40 < RESYNC_RUN:
            eng.push(eng.gnss_position(t, d.gnss_llh[0], cov_p))
        eng.push_imu(t - 2.6, tuple(d.gyro[k]), tuple(d.accel[k]))
    assert eng.filter is None
    state = eng.state
    assert "waiting for a fix" in state
    assert f"refusing the GNSS: {RESYNC_RUN - 1} measurements in a row stamped 2.6 s ahead " \
        "of the IMU" in state
    assert eng.counts["gnss_pos rejected: ahead of the IMU by more than the history"] == \
        RESYNC_RUN - 1
    eng.push(eng.gnss_position(float(d.t[1990]) - 2.6, d.gnss_llh[0], cov_p))
    assert "refusing the GNSS" not in eng.state
    assert "imu clock re-synchronized to the GNSS" not in eng.counts


@pytest.mark.parametrize("jump_at", [0, 6000])
def test_an_imu_clock_jump_is_re_synchronized_to_the_gnss(drive, jump_at):
    """The IMU driver restarts on another clock, its stamps 2.6 s behind the GNSS from the
    start or mid-drive: after RESYNC_RUN refused GNSS measurements the IMU's stamps are
    put on the GNSS clock, the filter starts again and follows the truth (it once published
    nothing for the rest of the drive)."""
    d = drive
    eng = FusionEngine(config.validate({**BASE, "initial_state.mode": "auto"}), output_rate=10.0)
    restarts = []
    eng.on_restart = restarts.append
    sol = _live(d, eng, lambda k: -2.6 if k >= jump_at else 0.0)
    assert eng.counts["imu clock re-synchronized to the GNSS"] == 1
    # the lead less the usual one (from the start none is known yet: one IMU interval more)
    shift = float(restarts[-1].split("its stamps ")[1].split(" s")[0])
    assert shift == pytest.approx(2.6, abs=0.006), restarts
    assert eng.state == "running"
    # on the GNSS clock again: the rows' stamps are the truth's, and follow it
    t_sync = d.t[jump_at] + 2.6 + 2.5          # the jump, then RESYNC_RUN measurements
    late = sol["t"] > t_sync + 15.0
    assert late.sum() > 10 * (d.t[-1] - t_sync - 16.0)
    err = _horizontal_error(d, {k: v[late] for k, v in sol.items()})
    assert err.max() < 0.5, err.max()


def test_an_imu_that_stalls_is_not_re_synchronized(drive):
    """An IMU that stops while the GNSS goes on: the fixes' lead over it grows, it is no
    other clock; they are refused, and nothing is shifted."""
    d = drive
    eng = FusionEngine(config.validate({**BASE, "initial_state.mode": "auto"}), output_rate=10.0)
    stalled = (d.t >= d.t[0] + 30.0) & (d.t < d.t[0] + 45.0)
    cov_p, cov_v = np.diag(np.square(POS_STD)), np.diag(np.square(VEL_STD))
    gnss = {int(k): j for j, k in enumerate(d.gnss_idx)}
    for k in range(len(d.t)):
        t = float(d.t[k])
        if k in gnss:
            eng.push(eng.gnss_position(t, d.gnss_llh[gnss[k]], cov_p))
            eng.push(eng.gnss_velocity(t, d.gnss_vel[gnss[k]], cov_v))
        if not stalled[k]:
            eng.push_imu(t, tuple(d.gyro[k]), tuple(d.accel[k]))
    assert eng.counts["gnss_pos rejected: ahead of the IMU by more than the history"] > 50
    assert "imu clock re-synchronized to the GNSS" not in eng.counts


def test_a_jitter_as_large_as_the_interval_counts_no_loss():
    """The walk's IMU (steps of 6-9 ms) stamped on publish 0-5 ms late, as a live driver
    does (bench/live_walk.py): a late sample's step reaches twice the interval, and was
    counted as a loss in nearly every report. None is lost: none is counted; bursts of five
    lost samples, longer than the jitter, are counted."""
    from ins_gnss_fusion.fusion import MissingSamples
    rng = np.random.default_rng(8)
    n = 30000
    t_true = np.cumsum(rng.uniform(0.006, 0.009, n))
    t = t_true + rng.uniform(0.0, 0.005, n)

    def count(keep):
        found = []
        ms = MissingSamples(found.append)
        for dt in np.diff(t[keep]):
            ms.push(float(dt))
        ms.settle()
        return sum(found)

    keep = np.ones(n, dtype=bool)
    assert count(keep) == 0
    for k in range(2000, 22000, 2000):
        keep[k:k + 5] = False
    assert 45 <= count(keep) <= 55


def test_stamps_taken_on_publish_jitter_without_a_sample_counted_missing():
    """A 100 Hz driver that stamps on publish: each stamp 0-4 ms late (scheduling). A late
    sample's step exceeds 1.5 intervals now and then, the next one is short: no loss. Ten
    real single losses in the same jitter are ten."""
    from ins_gnss_fusion.fusion import MissingSamples
    rng = np.random.default_rng(5)
    late = rng.uniform(0.0, 0.004, 20000) ** 3 / 0.004 ** 2    # mostly on time, a few late

    def count(keep):
        t = (np.arange(20000) * 0.01 + late)[keep]
        found = []
        ms = MissingSamples(found.append)
        for dt in np.diff(t):
            ms.push(float(dt))
        ms.settle()
        return sum(found)

    keep = np.ones(20000, dtype=bool)
    late[np.arange(100, 20000, 97)] = 0.0065          # a sample 6.5 ms late every ~1 s
    assert count(keep) == 0
    keep[np.arange(1000, 11000, 1000) + 50] = False
    assert count(keep) == 10


@pytest.mark.parametrize("early", [1, 70])
def test_fixes_that_come_before_the_first_imu_sample_wait_for_it(drive, early):
    """From the parameters the filter starts at the first IMU sample. A fix that arrives
    before it (a GNSS driver a moment ahead; the EventsExecutor takes messages in their
    order of arrival) was refused as before the initial state: it waits for the IMU now,
    then goes in time order. Of more than HOLD_BEFORE_IMU waiting, the oldest are refused
    and counted."""
    from ins_gnss_fusion import fusion
    d = drive
    eng = FusionEngine(config.validate({**BASE, **truth_parameters(d)}), output_rate=10.0)
    ms = _gnss(d, vel=False)
    for _ in range(early):              # the drive's first fix (0.2 s in), ahead of the IMU
        eng.push(ms[0])
    # a node's idle flush (its input quiet for 0.5 s: a 1 Hz receiver up before the IMU)
    # does not release them: they wait on
    eng.flush()
    held = min(early, fusion.HOLD_BEFORE_IMU)
    assert not eng.unsettled
    assert eng.counts.get("gnss_pos rejected: before the initial state", 0) == early - held
    n = d.t.size // 2
    drive_engine(eng, d.t[:n], d.gyro[:n], d.accel[:n], [m for m in ms if m.t < d.t[n]])
    assert eng.counts.get("gnss_pos rejected: before the initial state", 0) == early - held
    # the first one held applied at its stamp; the others, and the drive's own, duplicates
    stats = eng.filter.stats
    assert stats.rejected["gnss_pos"] == {"duplicate stamp": held}
    assert stats.applied["gnss_pos"] == sum(1 for m in ms if m.t < d.t[n])
    # the end of the input with nothing but fixes: refused and counted, not lost unsaid
    eng = FusionEngine(config.validate({**BASE, **truth_parameters(d)}), output_rate=10.0)
    eng.push(ms[0])
    eng.flush(final=True)
    assert eng.counts == {"gnss_pos rejected: before the initial state": 1}


def test_a_zupt_that_joined_a_fix_by_a_rewind_and_is_taken_back_takes_its_count(drive):
    """A ZUPT at the stamp of a fix already applied joins it by a rewind (counted as
    rewound); taken back as the vehicle moves off, its rewound count goes with it, the
    fix's stays."""
    from ins_gnss_fusion.fusion import new_filter
    d = drive
    params = config.validate(BASE)
    nav, P0 = _start(d, params)
    filt = new_filter(params, float(d.t[0]), nav, P0)
    for k in range(1, 400):
        filt.push_imu(float(d.t[k]), d.gyro[k].tolist(), d.accel[k].tolist())
        if k % 40 == 0:
            filt.push(GnssPosition(float(d.t[k]), d.truth.llh[k], np.diag(POS_STD ** 2),
                                   np.zeros(3)))
            filt.push(ZeroVelocity(float(d.t[k]), 0.02))
    assert filt.stats.rewound == {"zupt": 9} and not filt.stats.late
    assert filt.retract(("zupt",), float(d.t[300])) == 2       # the last two (2 s history)
    assert filt.stats.rewound == {"zupt": 7}
    assert filt.stats.applied == {"gnss_pos": 9, "zupt": 7}
