"""The realistic consumer car end to end through the product's own path, as a user's drive:
its bag (data/vehicle_sim.REALISTIC_CAR: IMU stamps 0.2 s late on a clock 250 ppm fast, 1 %
gyro scale error, a 10 Hz zero-phase low-pass, 2 % repeats, the receiver's velocity the
backward difference of its 4 Hz RTK fixes), ``calibrate`` on it (timing, a car's
constraints), and the offline run a ``replay`` reproduces, with three 30 s outages, scored
against the bag's own fixes (and its truth, written at 10 Hz: the solution's rate; at the
IMU's 100 Hz the bag holds ten times the truth messages, for the same figures to 1 mm).
``bench/realistic_car.py`` runs the whole 1260 s drive with five outages."""
from pathlib import Path

import numpy as np
import pytest

from ins_gnss_fusion import config
from ins_gnss_fusion.app import smoothing
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.app.bag_run import bag_metrics, rebuild, replay_values, timing_summary
from ins_gnss_fusion.app.calibrate import calibrate_bag, write_params_yaml
from ins_gnss_fusion.app.offline import InnovationLog
from ins_gnss_fusion.data.bag_read import read_bag_arrays, static_mount
from ins_gnss_fusion.data.outages import OutageSchedule
from ins_gnss_fusion.data.turin import load_dataset
from ins_gnss_fusion.data.vehicle_bag import write_profile_bag
from ins_gnss_fusion.data.vehicle_sim import REALISTIC_CAR, consumer_car

pytestmark = pytest.mark.slow

DATASET = Path(__file__).resolve().parents[1] / "bags" / "turin"
DURATION = 600.0
OUTAGES = ([150.0, 300.0, 450.0], [30.0, 30.0, 30.0])


@pytest.fixture(scope="module")
def car(tmp_path_factory):
    rec = consumer_car(load_dataset(DATASET), seed=0, profile=REALISTIC_CAR,
                       duration=DURATION)
    d = tmp_path_factory.mktemp("realistic")
    bag = d / "bag"
    write_profile_bag(rec, bag, truth_rate=10.0)
    arrays = read_bag_arrays(bag)
    cal = calibrate_bag(bag)
    params = d / "car.yaml"
    write_params_yaml(cal, params)
    values = replay_values(arrays, params, "auto", 10.0, static_mount(bag)[0])
    schedule = OutageSchedule.from_params(*OUTAGES, "first_imu")
    t_first = float(arrays["imu"]["t"][0])
    log = InnovationLog()
    result = rebuild(arrays, values, schedule, t_first, 10.0, on_update=log, record=True)
    lever = config.validate(values).gnss.lever_arm_b
    metrics = bag_metrics(result.solution, arrays, schedule, t_first, lever, log.series())
    smoothed = smoothing.smooth_run(result, result.extras.pop("record"))
    metrics["smoothed"] = bag_metrics(smoothed.solution, arrays, schedule, t_first, lever)
    metrics["smoothed_solution"] = smoothed.solution
    return rec, cal, values, result, metrics


def test_calibrate_finds_the_timing_each_on_its_own(car):
    rec, cal, values, _, _ = car
    # the velocity half an epoch before its stamp, against the positions
    assert values["gnss.vel_time_offset"] == pytest.approx(-0.125, abs=0.01)
    # the IMU's offset against the positions' course: the sideslip of a car leaves ~0.05 s
    assert values["imu.time_offset"] == pytest.approx(rec.imu_time_offset, abs=0.08)
    assert {"gnss.vel_time_offset", "imu.time_offset"} <= set(cal.determined)
    text = " ".join(cal.notes)
    assert "gnss.vel_time_offset -0.12" in text and "positions' course" in text


def test_calibrate_recognizes_a_car_and_turns_its_constraints_on(car):
    _, cal, values, _, _ = car
    assert cal.vehicle.wheeled and values["aids.nhc"] is True
    assert values["aids.zupt"] and values["aids.zaru"]
    frame = cal.vehicle.frame
    assert frame.lateral_rms_lever < 0.25 and frame.vertical_rms < 0.25
    assert values["aids.nhc_std"][0] >= 0.1 and values["aids.nhc_std"][0] < 0.5
    # the reference car's lateral velocity grows 0.35-0.6 m per rad/s of yaw rate: a point
    # that does not slide behind the IMU
    assert -0.8 < values["aids.nhc_lever"][0] < -0.1
    config.validate(values)


def test_the_fixes_are_followed_and_believed(car):
    _, _, _, _, m = car
    # 1 cm RTK fixes: followed to the centimetre (0.20 m before the timing was measured)
    assert m["position_residuals"]["horizontal_rms_m"] < 0.03
    for kind in ("gnss_pos", "gnss_vel"):
        assert m["nis"][kind]["refused_share"] < 0.01, (kind, m["nis"][kind])
    # position NIS per dof: the simulated fix error is 80 % a 20 s Gauss-Markov process,
    # which a filter that takes it for white follows: (1 - 0.8^2) = 0.36 of the stated
    # variance is left in the innovations (0.39 per dof with the stated noise), and the
    # adaptive noise scales the covariance down to it (filter.adaptive_min): the innovations'
    # consistency, which is all a drive without truth can show
    assert 0.5 < m["nis"]["gnss_pos"]["mean_over_dof"] < 2.0
    assert 0.5 < m["nis"]["gnss_vel"]["mean_over_dof"] < 2.0
    assert m["truth"]["gnss_on"]["horizontal_rms_m"] < 0.05


def test_the_gnss_on_sigmas_against_the_truth(car):
    # the slow fix error the filter follows is in neither its sigmas nor its innovations:
    # against the truth the GNSS-on error is 1.18 / 1.41x its sigma (N / E, the mean error
    # taken out) with the stated noise (filter.adaptive_min 1), 1.47 / 1.79x with the scale
    # down to the innovations: the price of their consistency; a floor that shrank the
    # sigmas further would show here
    rec, _, _, result, _ = car
    sol = result.solution
    keep = (sol["gnss_on"] > 0) & (sol["t"] > sol["t"][0] + 100.0)
    truth = np.column_stack([np.interp(sol["t"][keep], rec.truth.t, rec.truth.llh[:, i])
                             for i in range(3)])
    got = np.column_stack([sol[c][keep] for c in ("lat", "lon", "h")])
    err = earth.llh_delta_to_ned(got, truth)[:, :2]
    sig = np.column_stack([sol["lat_std"][keep], sol["lon_std"][keep]])
    ratio = np.sqrt(np.mean(((err - err.mean(axis=0)) / sig) ** 2, axis=0))
    print(f"\nGNSS-on error over sigma against the truth, N / E: {ratio[0]:.2f} / "
          f"{ratio[1]:.2f}; error RMS {np.sqrt(np.mean(err ** 2, axis=0))} m")
    assert keep.sum() > 3000 and np.all(ratio < 2.0), ratio


def test_the_smoothed_rows_are_on_the_gnss_time_base(car):
    # the clock states move the filter's time: a smoothed state belongs to the smoothed
    # offset's GNSS time, not to the forward row's; taken at the forward row's it was 5 cm
    # off the truth with the GNSS on (the forward solution 2.3 cm)
    _, _, _, _, m = car
    fwd, smo = m["truth"]["gnss_on"], m["smoothed"]["truth"]["gnss_on"]
    assert smo["horizontal_rms_m"] < fwd["horizontal_rms_m"], (smo, fwd)
    assert m["smoothed"]["position_residuals"]["horizontal_rms_m"] < 0.02
    # at each outage's end (its last withheld fix) the smoothed solution is on the fixes
    # that follow: the rows between two covariance steps come from the smoothed states, not
    # from the forward row, which a velocity applied late (0.125 s, a rewind) had not yet
    # corrected when it was emitted (0.83 m off in the first outage of bench/realistic_car)
    ends = [o["last_horizontal_m"] for o in m["smoothed"]["outage_drift"]["outages"]]
    assert max(ends) < 0.1, ends
    # and continuous: from row to row it moves as its velocity says (to 5 cm at 10 Hz; 4.7 m
    # at the first outage's end when the rows between steps were the forward ones)
    sol = m["smoothed_solution"]
    ned = earth.llh_delta_to_ned(np.column_stack([sol["lat"], sol["lon"], sol["h"]])[1:],
                                 np.column_stack([sol["lat"], sol["lon"], sol["h"]])[:-1])
    vel = np.column_stack([sol["vn"], sol["ve"], sol["vd"]])
    step = ned - 0.5 * (vel[1:] + vel[:-1]) * np.diff(sol["t"])[:, None]
    jump = np.hypot(step[:, 0], step[:, 1])
    print("smoothed outage ends (m):", [round(e, 3) for e in ends], "largest jump",
          round(float(jump.max()), 4))
    assert jump.max() < 0.05, (jump.max(), sol["t"][int(np.argmax(jump))])


def test_the_clock_states_end_on_the_true_clock(car):
    rec, _, values, result, _ = car
    timing = timing_summary(values, result)
    assert timing["clock_states"] and timing["estimated"] is not None
    t_last = float(result.solution["t"][-1])
    # the total offset of the last row's IMU stamp: parameters plus what the states added
    stamp = t_last - (values["imu.time_offset"] + values.get("imu.time_drift", 0.0)
                      * (t_last - values.get("imu.time_epoch", rec.t[0])))
    given = values["imu.time_offset"] + values.get("imu.time_drift", 0.0) * (
        stamp - values.get("imu.time_epoch", rec.t[0]))
    total = given + timing["estimated"]["offset_last_s"]
    truth = rec.imu_time_offset + rec.imu_time_drift * (stamp - rec.imu_time_epoch)
    assert abs(total - truth) < 0.02, (total, truth)


def test_the_fixes_reach_the_filter_in_order_on_its_own_clock(car):
    # the replay's sort window releases a fix at its stamp less the clock states' offset:
    # before the IMU samples that follow it on the filter's time, so that no fix needs a
    # rewind (every one of them did, when the window released it at its own stamp)
    _, _, _, result, _ = car
    stats = result.stats
    for kind in ("gnss_pos", "gnss_vel"):
        assert stats.applied[kind] > 1000
        assert stats.rewound.get(kind, 0) < 0.01 * stats.applied[kind], (kind, stats.rewound)


def test_the_outages_drift_within_the_targets_and_reach_their_end(car):
    _, _, _, _, m = car
    d = m["outage_drift"]
    mean = dict(zip(d["drift_times_s"], d["mean_horizontal_m"]))
    # issue 24's forward targets on the held-out drive: 2 / 5 / 10 m at 10 / 20 / 30 s
    assert mean[10.0] < 2.0 and mean[20.0] < 5.0 and mean[30.0] < 10.0
    assert d["n_outages"][d["drift_times_s"].index(30.0)] == 3
    assert all(np.isfinite(r["end_horizontal_nees"]) for r in d["outages"])
    assert d["coverage"]["n"] == 3
