"""Wheel odometry in the bag contract: ``/wheel/odometry`` written, read, replayed, batched.

A bag written with a :class:`~ins_gnss_fusion.data.bag_write.WheelSeries` reads back to the
same speeds, yaw rates (FRD sign) and sigmas, NaN where the message has no covariance (the
node then takes the configured sigma); a bag without the topic reads as no wheel. The
offline measurements take each message's own sigma and refuse an odometry of another
child frame, as the node does. Over a real graph, ``replay`` of a synthetic drive with its
odometer and a 20 s GNSS outage plays the wheel topic to the node (every message received)
and gives the offline rebuild's solution (the drift with and without it: test_wheel_node).
``calibrate`` measures the odometer's scale factor (the simulated 1 %) and time offset
against the GNSS speed, and turns it on.
"""
from pathlib import Path

import numpy as np
import pytest
import yaml

from ins_gnss_fusion import config
from ins_gnss_fusion.analysis.wheel_scale import fit_wheel_scale
from ins_gnss_fusion.app.ground_vehicle import wheel_odometer
from ins_gnss_fusion.app.measurements import wheel_measurements
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.data.bag_read import read_bag_arrays
from ins_gnss_fusion.data.bag_write import (FixSeries, ImuSeries, TruthSeries, VelocitySeries,
                                            WheelSeries, write_bag)
from ins_gnss_fusion.data.wheel_sim import CAR_WHEEL, simulate_wheel
from synthetic_drive import LEVER_ARM, POS_STD, VEL_STD, make_drive

#: the outage of the replay test: from this many s after the first IMU stamp, this long
OUTAGE_START, OUTAGE = 40.0, 20.0


def _small_bag(path, wheel):
    """A bag of 2 s of standstill IMU, one fix, and ``wheel``."""
    t = 100.0 + np.arange(200) * 0.01
    imu = ImuSeries(t=t, gyro=np.zeros((200, 3)),
                    accel=np.tile([0.0, 0.0, -9.8], (200, 1)),
                    gyro_cov=np.eye(3) * 1e-6, accel_cov=np.eye(3) * 1e-4)
    fixes = FixSeries(t=t[:1], llh=np.array([[0.8, 0.13, 250.0]]), cov_ned=np.eye(3))
    return write_bag(path, imu, fixes, wheel=wheel)


def test_the_wheel_topic_reads_back_as_written(tmp_path):
    t = 100.0 + np.arange(50) * 0.02
    speed = np.linspace(0.0, 5.0, 50)
    rate = np.linspace(-0.3, 0.3, 50)                   # FRD: about down
    res = _small_bag(tmp_path / "bag", WheelSeries(t, speed, rate, 0.04, 0.003))
    assert res.counts["/wheel/odometry"] == 50
    w = read_bag_arrays(tmp_path / "bag")["wheel"]
    np.testing.assert_allclose(w["t"], t, atol=1e-9)
    np.testing.assert_array_equal(w["speed"], speed)
    np.testing.assert_array_equal(w["yaw_rate"], rate)
    np.testing.assert_allclose(w["speed_std"], 0.04, rtol=1e-12)
    np.testing.assert_allclose(w["yaw_rate_std"], 0.003, rtol=1e-12)
    assert w["child_frame"] == "base_link"
    # the message itself: the yaw rate about up (FLU), as a base driver publishes it
    from ins_gnss_fusion.data.bag_read import iter_bag
    from ins_gnss_fusion.data.cdr import typestore
    _, msgtype, _, raw = next(iter_bag(tmp_path / "bag", ["/wheel/odometry"]))
    msg = typestore().deserialize_cdr(raw, msgtype)
    assert msg.header.frame_id == "odom" and msg.child_frame_id == "base_link"
    assert msg.twist.twist.angular.z == pytest.approx(0.3)
    assert msg.twist.covariance[0] == pytest.approx(0.04 ** 2)


def test_no_covariance_reads_as_the_configured_sigma_and_no_topic_as_no_wheel(tmp_path):
    t = 100.0 + np.arange(10) * 0.02
    _small_bag(tmp_path / "bag", WheelSeries(t, np.ones(10)))
    w = read_bag_arrays(tmp_path / "bag")["wheel"]
    assert np.all(np.isnan(w["speed_std"])) and np.all(np.isnan(w["yaw_rate_std"]))
    np.testing.assert_array_equal(w["yaw_rate"], 0.0)
    _small_bag(tmp_path / "none", None)
    arrays = read_bag_arrays(tmp_path / "none")
    assert arrays["wheel"] == {} and "/wheel/odometry" not in arrays["topics"]


def _params(**wheel):
    return config.validate({"wheel.enabled": True, **wheel})


def test_the_offline_measurements_take_each_messages_sigma():
    wheel = {"t": np.array([1.0, 2.0]), "speed": np.array([3.0, 4.0]),
             "yaw_rate": np.array([0.1, 0.2]), "speed_std": np.array([0.07, np.nan]),
             "yaw_rate_std": np.array([0.004, np.nan]), "child_frame": "base_link"}
    ms = wheel_measurements(wheel, _params(**{"wheel.yaw_rate": True,
                                               "wheel.speed_std": 0.05,
                                               "wheel.yaw_rate_std": 0.01}))
    sigmas = [(type(m).__name__, m.std) for m in ms]
    assert sigmas == [("WheelSpeed", pytest.approx(0.07)), ("WheelYawRate", pytest.approx(0.004)),
                      ("WheelSpeed", pytest.approx(0.05)), ("WheelYawRate", pytest.approx(0.01))]
    assert wheel_measurements(wheel, config.validate({})) == []


def test_an_odometry_of_another_child_frame_is_refused_offline_as_by_the_node():
    wheel = {"t": np.array([1.0]), "speed": np.array([3.0]), "child_frame": "base_footprint"}
    with pytest.raises(ValueError, match="child_frame_id 'base_footprint' is not base_frame"):
        wheel_measurements(wheel, _params())


# --------------------------------------------------------------------------------------
# The odometer's scale and time offset against the GNSS speed (calibrate)
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def drive():
    return make_drive(duration=70.0, rest=6.0, seed=31)


@pytest.mark.parametrize("delay", [0.0, 0.06, -0.1])
def test_the_scale_and_time_offset_are_found_against_the_gnss_speed(drive, delay):
    odo = simulate_wheel(drive.truth, CAR_WHEEL.replace(delay_s=delay), seed=5)
    k = drive.gnss_idx
    fit = fit_wheel_scale(odo.t, odo.speed, drive.t[k], drive.gnss_vel)
    assert fit.determined and fit.epochs > 200
    # the 1 % the tyre reads fast, within 0.1 %, and within 3 of its own sigmas (the drive's
    # body is a little tilted against its velocity: 0.06 % of the speed is not forward)
    assert fit.scale == pytest.approx(CAR_WHEEL.scale_error, abs=1e-3)
    assert abs(fit.scale - CAR_WHEEL.scale_error) < 3.0 * fit.scale_std + 6e-4
    # the stamps are late by the delay: the offset to add is minus it (the noise between
    # the 50 Hz samples does not pull it to half a sample, 10 ms)
    assert fit.time_offset_std is not None and fit.time_offset_std < 0.01
    assert fit.time_offset == pytest.approx(-delay, abs=max(0.01, 3.0 * fit.time_offset_std))


def test_a_standing_or_short_record_determines_no_scale(drive):
    odo = simulate_wheel(drive.truth, CAR_WHEEL, seed=5)
    k = drive.gnss_idx[:30]                       # the first 6 s of GNSS
    fit = fit_wheel_scale(odo.t, odo.speed, drive.t[k], drive.gnss_vel[:30])
    assert not fit.determined and fit.note.startswith("wheel.scale: not determined")
    assert wheel_odometer({"wheel": {"t": odo.t, "speed": odo.speed},
                           "gnss": {"vel_t": drive.t[k], "vel_n": drive.gnss_vel[:30]}},
                          {}) == ({}, fit.note)
    assert wheel_odometer({"wheel": {}, "gnss": {}}, {}) == ({}, "")


# --------------------------------------------------------------------------------------
# Over the graph
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def drive_bag(tmp_path_factory, drive):
    """A 70 s synthetic drive with its 50 Hz odometer, as a bag (with truth)."""
    odo = simulate_wheel(drive.truth, CAR_WHEEL, seed=5)
    k = drive.gnss_idx
    bag = tmp_path_factory.mktemp("wheel_bag") / "bag"
    tr = drive.truth
    write_bag(bag, ImuSeries(drive.t, drive.gyro, drive.accel, np.eye(3) * 1e-7,
                             np.eye(3) * 1e-5),
              FixSeries(drive.t[k], drive.gnss_llh, np.diag(POS_STD ** 2)),
              VelocitySeries(drive.t[k], drive.gnss_vel, np.diag(VEL_STD ** 2)),
              TruthSeries(tr.t[::20], tr.llh[::20], tr.vel_n[::20], tr.quat[::20]),
              wheel=WheelSeries(odo.t, odo.speed, odo.yaw_rate, CAR_WHEEL.noise_std_ms,
                                CAR_WHEEL.yaw_rate_std_rads))
    return drive, odo, bag


def _replay(drive_bag, tmp_path, wheel_on):
    from ins_gnss_fusion.app.replay import ReplayOptions, replay_bag
    drive, odo, bag = drive_bag
    tmp_path.mkdir(parents=True, exist_ok=True)
    params = {"gnss.lever_arm": [float(v) for v in LEVER_ARM],
              "gnss.pos_std": [float(v) for v in POS_STD],
              "gnss.vel_std": [float(v) for v in VEL_STD]}
    if wheel_on:
        params.update({"wheel.enabled": True, "wheel.lever": list(CAR_WHEEL.lever_m)})
    pfile = tmp_path / "params.yaml"
    pfile.write_text(yaml.safe_dump({"ins_gnss_fusion": {"ros__parameters": params}}))
    outages = tmp_path / "outages.yaml"
    outages.write_text(yaml.safe_dump({"time_reference": "first_imu", "outages": [
        {"start": OUTAGE_START, "duration": OUTAGE}]}))
    lines = []
    outcome = replay_bag(ReplayOptions(bag=str(bag), out=str(tmp_path / "out"),
                                       outages=str(outages), params=str(pfile), init="truth",
                                       figures=False), log=lines.append)
    assert not outcome.error, outcome.error
    return outcome, lines


def _end_error(out_dir, drive):
    """Horizontal error (m) of the replay's solution at the outage's end."""
    from ins_gnss_fusion.analysis.solution_io import read_solution
    sol = read_solution(out_dir / "solution.csv")
    i = int(np.argmin(np.abs(sol["t"] - (drive.t[0] + OUTAGE_START + OUTAGE))))
    k = int(np.argmin(np.abs(drive.truth.t - sol["t"][i])))
    llh = np.array([sol["lat"][i], sol["lon"][i], sol["h"][i]])
    return float(np.linalg.norm(earth.llh_delta_to_ned(llh, drive.truth.llh[k])[:2]))


@pytest.mark.graph
@pytest.mark.slow
def test_replay_plays_the_wheel_topic_and_agrees_with_the_offline_run(ros, drive_bag,
                                                                      tmp_path):
    drive, odo, _ = drive_bag
    on, _ = _replay(drive_bag, tmp_path / "on", True)
    cmp = on.graph["replay_vs_offline"]
    assert cmp["rows_compared"] > 600 and cmp["max_position_diff_m"] < 1e-3, cmp
    counts = on.graph["counts"]
    assert counts["wheel_node"] == counts["wheel_in"] == len(odo.t), counts
    diag = counts["node_diagnostics"]
    assert int(diag["wheel_speed applied"]) == len(odo.t), diag
    # the node's drift with and without the odometer: test_wheel_node.py; here the replay's
    e_on = _end_error(tmp_path / "on" / "out", drive)
    assert e_on < 0.3, e_on            # 1.2 m without it (test_wheel_node)
    print(f"horizontal error at the outage's end {e_on:.3f} m")


def test_replay_says_when_a_bags_odometry_is_not_fused():
    from ins_gnss_fusion.app.replay import _wheel_note
    some = {"wheel": {"t": [1.0]}}
    assert "is not fused (wheel.enabled is false)" in _wheel_note({}, some, "/w")
    assert "no wheel odometry on /w" in _wheel_note({"wheel.enabled": True}, {"wheel": {}}, "/w")
    assert _wheel_note({"wheel.enabled": True}, some, "/w") == ""


@pytest.mark.slow
def test_calibrate_turns_the_odometer_on_with_its_scale(drive_bag):
    from ins_gnss_fusion.app.calibrate import calibrate_bag
    cal = calibrate_bag(drive_bag[2])
    v = cal.values
    assert v["wheel.enabled"] is True and "wheel.scale" in cal.determined
    assert v["wheel.scale"] == pytest.approx(CAR_WHEEL.scale_error, abs=1e-3)
    assert 1e-3 <= v["wheel.scale_std"] < 2e-3
    assert v["wheel.time_offset"] == pytest.approx(0.0, abs=0.02)
    # a receiver whose velocity is true at its stamp: no velocity offset written (the
    # odometer's offset is measured against the velocity's validity time)
    assert "gnss.vel_time_offset" not in v
    # nor an IMU time offset: the drive's turns at one speed do not tell it from the
    # course's lead (its sideslip fit's sigma is large); the drive's IMU is on time
    assert "imu.time_offset" not in v
    assert any(n.startswith("wheel.enabled: wheel.scale") for n in cal.notes)
    config.validate(v)


# --------------------------------------------------------------------------------------
# A user's wheel log: convert --wheel-csv
# --------------------------------------------------------------------------------------

def _wheel_log(path, t, speed_kmh, rate_dps_up, header="stamp_ms,speed_kmh,yaw_dps\n"):
    rows = "".join(f"{a * 1000.0:.3f},{b:.6f},{c:.6f}\n"
                   for a, b, c in zip(t, speed_kmh, rate_dps_up))
    path.write_text(header + rows)
    return path


WHEEL_MAP = {"time": {"column": 0, "unit": "ms"}, "speed": {"column": 1, "unit": "km/h"},
             "yaw_rate": {"column": 2, "unit": "deg/s", "about": "up"}, "header_lines": 1}


def test_convert_takes_a_users_wheel_log_into_the_bag(tmp_path):
    from ins_gnss_fusion import cli
    walk = Path(__file__).resolve().parent.parent / "bags" / "walk_0827"
    cfg = Path(__file__).resolve().parent.parent / "config"
    from ins_gnss_fusion.data.rtklib import read_pos
    pos_t = read_pos(walk / "gnss_1730_sf.pos").t
    t = np.arange(pos_t[0], pos_t[0] + 60.0, 0.05)
    log = _wheel_log(tmp_path / "wheel.csv", t, np.full(t.size, 5.4), np.full(t.size, 9.0))
    (tmp_path / "wheel.yaml").write_text(yaml.safe_dump(WHEEL_MAP))
    assert cli.main(["convert", "--pos", str(walk / "gnss_1730_sf.pos"),
                     "--imu-csv", str(walk / "imu_1730_sf.csv"),
                     "--imu-columns", str(cfg / "walk_0827_imu_columns.yaml"),
                     "--wheel-csv", str(log), "--wheel-columns", str(tmp_path / "wheel.yaml"),
                     "--out", str(tmp_path / "bag")]) == 0
    w = read_bag_arrays(tmp_path / "bag")["wheel"]
    np.testing.assert_allclose(w["t"], t, atol=1e-6)
    np.testing.assert_allclose(w["speed"], 1.5, rtol=1e-9)           # 5.4 km/h
    np.testing.assert_allclose(w["yaw_rate"], -np.radians(9.0), rtol=1e-9)   # about down
    assert np.all(np.isnan(w["speed_std"]))          # no covariance: the configured sigma


def test_a_wheel_log_that_cannot_be_read_is_one_clear_error(tmp_path):
    from ins_gnss_fusion.data.wheel_csv import WheelColumns, read_wheel_csv
    t = np.arange(10) * 0.02
    good = _wheel_log(tmp_path / "w.csv", t, np.ones(10), np.zeros(10))
    w = read_wheel_csv(good, WHEEL_MAP)
    assert w["t"][1] == pytest.approx(0.02) and w["speed"][0] == pytest.approx(1.0 / 3.6)
    back = _wheel_log(tmp_path / "b.csv", t[::-1], np.ones(10), np.zeros(10))
    with pytest.raises(ValueError, match="do not increase at row 2"):
        read_wheel_csv(back, WHEEL_MAP)
    text = _wheel_log(tmp_path / "x.csv", t, np.ones(10), np.zeros(10),
                      header="").read_text().replace("1.000000", "fast", 1)
    (tmp_path / "x.csv").write_text(text)
    with pytest.raises(ValueError, match="not a table of numbers"):
        read_wheel_csv(tmp_path / "x.csv", dict(WHEEL_MAP, header_lines=0))
    with pytest.raises(ValueError, match="speed unit 'knots'"):
        WheelColumns.from_dict({"speed": {"column": 1, "unit": "knots"}})
    with pytest.raises(ValueError, match="unknown key"):
        WheelColumns.from_dict({"speed": {"column": 1}, "sped": 2})
    with pytest.raises(ValueError, match="no such wheel odometry file"):
        read_wheel_csv(tmp_path / "none.csv", WHEEL_MAP)
