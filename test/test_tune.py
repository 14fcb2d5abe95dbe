"""``ins-gnss-fusion tune``: its windows, its refusal, its objective, its profile.

The windows on a synthetic GNSS track with a standstill, turns and straights; the refusal
of a recording too short; the objective on a seeded simulated car (a setting far from the
car's noise scores worse than the car's own); the profile through the parameters loader,
layered over a calibrate file; and (slow) a small end-to-end tune on one worker.
"""
import math

import numpy as np
import pytest

from ins_gnss_fusion import cli, config
from ins_gnss_fusion.analysis.tune_objective import FAILED, objective
from ins_gnss_fusion.analysis.tune_windows import (MAX_LENGTH_S, MIN_LENGTH_S, SETTLE_S,
                                                   TooShort, Window, gnss_motion,
                                                   pick_windows, split_windows)
from ins_gnss_fusion.app.parameters import load_layered
from ins_gnss_fusion.app.tune import Recording, Trial, TuneResult, load_recording, \
    run_candidate, until
from ins_gnss_fusion.app.tune_report import tuned_values, write_profile
from ins_gnss_fusion.app.tune_space import overrides_of, search_space, start_point

STILL = (100.0, 130.0)


def _track(duration=300.0, rate=4.0):
    """A 4 Hz GNSS track: 5 m/s, turning at 0.3 rad/s in 40-60 s and 160-190 s, still in
    STILL."""
    t = np.arange(0.0, duration, 1.0 / rate)
    yaw_rate = np.where(((t > 40) & (t < 60)) | ((t > 160) & (t < 190)), 0.3, 0.0)
    course = np.cumsum(yaw_rate) / rate
    speed = np.where((t >= STILL[0]) & (t < STILL[1]), 0.0, 5.0)
    vel = np.column_stack([speed * np.cos(course), speed * np.sin(course), np.zeros(t.size)])
    llh = np.column_stack([np.full(t.size, 0.8), np.full(t.size, 0.13), np.zeros(t.size)])
    return {"t": t, "llh": llh, "vel_t": t.copy(), "vel_n": vel}


def test_the_windows_are_in_motion_in_range_and_apart():
    gnss = _track()
    windows = pick_windows(gnss, n=6, guard=10.0)
    assert len(windows) == 6
    t, speed, _ = gnss_motion(gnss)
    for w in windows:
        assert MIN_LENGTH_S <= w.duration <= MAX_LENGTH_S
        assert w.start >= t[0] + SETTLE_S and w.end <= t[-1]
        inside = (t >= w.start) & (t < w.end)
        assert inside.any() and np.all(speed[inside] >= 0.5), w
        assert w.end <= STILL[0] or w.start >= STILL[1], w      # never over the stop
    for a, b in zip(windows, windows[1:]):
        assert b.start >= a.end + 10.0, (a, b)                  # apart by the guard
    kinds = {w.kind for w in windows}
    assert kinds == {"turn", "straight"}
    # the first pick is the turning-most window: it lies in a turn
    assert max(w.turn_deg for w in windows) > 100.0


def test_the_split_holds_every_third_out():
    windows = split_windows([Window(10.0 * i, 10.0 * i + 5, 0.0, 5.0) for i in range(7)])
    assert [w.role for w in windows] == ["tune", "held-out", "tune", "tune", "held-out",
                                         "tune", "tune"]


def test_a_recording_too_short_is_refused():
    with pytest.raises(TooShort, match="too short to tune on"):
        pick_windows(_track(duration=70.0), n=6)
    # a long one that never moves is refused too
    gnss = _track()
    gnss["vel_n"] = gnss["vel_n"] * 0.0
    with pytest.raises(TooShort):
        pick_windows(gnss, n=3)


@pytest.fixture(scope="module")
def car(tmp_path_factory):
    """A seeded consumer car of 150 s: its bag and its true parameters file."""
    from ins_gnss_fusion.data.turin import load_dataset
    from ins_gnss_fusion.data.vehicle_bag import write_profile_bag
    from ins_gnss_fusion.data.vehicle_sim import consumer_car
    from ins_gnss_fusion.profiles.consumer_car import profile_parameters
    d = tmp_path_factory.mktemp("tune_car")
    rec = consumer_car(load_dataset("bags/turin"), seed=3, duration=150.0)
    true = profile_parameters(rec)
    write_profile_bag(rec, d / "car", truth_rate=10.0)
    config.write_params_file(d / "true.yaml", true)
    return {"dir": d, "bag": str(d / "car"), "params": str(d / "true.yaml"), "true": true}


def test_a_short_bag_is_refused_by_the_command(car, tmp_path, capsys):
    from ins_gnss_fusion.data.turin import load_dataset
    from ins_gnss_fusion.data.vehicle_bag import write_profile_bag
    from ins_gnss_fusion.data.vehicle_sim import consumer_car
    write_profile_bag(consumer_car(load_dataset("bags/turin"), seed=1, duration=50.0),
                      tmp_path / "short")
    out = tmp_path / "TUNED.yaml"
    code = cli.main(["tune", str(tmp_path / "short"), "--params", car["params"], "--out",
                     str(out), "--budget", "2", "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 2 and "too short to tune on" in err
    assert not out.exists() and not (tmp_path / "report.md").exists()


def test_the_objective_prefers_the_cars_own_noise(car):
    rec = load_recording(car["bag"], car["params"], 3)
    spans = rec.spans("tune")
    held = rec.spans("held-out")
    true = {}
    wrong = {"imu.gyro_arw": [x / 10.0 for x in car["true"]["imu.gyro_arw"]],
             "imu.accel_vrw": [x / 10.0 for x in car["true"]["imu.accel_vrw"]]}
    loud = {"imu.gyro_arw": [x * 10.0 for x in car["true"]["imu.gyro_arw"]],
            "imu.accel_vrw": [x * 10.0 for x in car["true"]["imu.accel_vrw"]]}
    value = {}
    for name, over in (("true", true), ("wrong", wrong), ("loud", loud)):
        scores = run_candidate(rec.arrays, rec.values, over, spans, held)
        assert "error" not in scores
        value[name], parts = objective([scores])
        assert all(w["n_fixes"] > 20 for w in scores["windows"])
        if name == "wrong":      # ten times too confident: the outage sigma far too small
            assert parts["rho_out"] > 2.0
    assert value["true"] < value["wrong"] - 0.5, value
    assert value["true"] < value["loud"] - 0.5, value


def test_a_trial_runs_only_up_to_the_last_window():
    gnss = _track(duration=50.0)
    gnss["vel_t"] = gnss["t"] - 0.125
    t = np.arange(0.0, 50.0, 0.01)
    arrays = {"imu": {"t": t, "gyro": np.zeros((t.size, 3)), "accel": np.ones((t.size, 3))},
              "gnss": gnss, "truth": {}}
    cut = until(arrays, 20.0)
    assert cut["imu"]["t"][-1] < 20.0 and len(cut["imu"]["gyro"]) == len(cut["imu"]["t"])
    g = cut["gnss"]
    assert g["t"][-1] < 20.0 and len(g["llh"]) == len(g["t"])
    assert g["vel_t"][-1] < 20.0 and len(g["vel_n"]) == len(g["vel_t"]) == len(g["t"]) + 1
    assert len(arrays["imu"]["t"]) == t.size        # the original untouched


def test_a_run_without_a_score_fails_the_objective():
    window = {"rms_m": float("nan"), "nees": 1.0}
    assert objective([{"windows": [window], "nis": {}}])[0] == FAILED
    ok = {"rms_m": 1.0, "nees": 1.0}
    value, parts = objective([{"windows": [ok], "nis": {"gnss_pos": 4.0}}])
    assert value == pytest.approx(0.5 * math.log(2.0))     # |ln sqrt(4)| / 2


def _result(tmp_path, knobs, point):
    w = split_windows([Window(10.0 + 30 * i, 25.0 + 30 * i, 60.0 * (i % 2), 5.0)
                       for i in range(3)])
    rec = Recording(str(tmp_path / "bag"), "bag", {}, {}, 0.0, w)
    start = Trial(0, start_point(knobs), overrides_of(start_point(knobs), knobs), 0.3)
    best = Trial(1, point, overrides_of(point, knobs), -0.2)
    held = {k: {"value": v, "parts": {}, "scores": [], "error": ""}
            for k, v in (("start", 0.1), ("best", -0.1))}
    return TuneResult([rec], knobs, [start, best], best, held, 12.0, 1, 0)


def test_the_profile_round_trips_through_the_loader(tmp_path):
    cal = {"imu.gyro_arw": [7e-4, 7e-4, 2e-4], "imu.accel_vrw": [0.01] * 3,
           "imu.gyro_bias": [1e-3, 0.0, 0.0], "aids.nhc": True}
    config.write_params_file(tmp_path / "cal.yaml", cal)
    knobs = search_space(config.validate(cal).values, tuple(cal))
    point = {k.label: (k.low * k.high) ** 0.5 if k.log else 0.5 * (k.low + k.high)
             for k in knobs}
    result = _result(tmp_path, knobs, point)
    path = write_profile(tmp_path / "TUNED.yaml", result, str(tmp_path / "cal.yaml"))
    text = path.read_text(encoding="utf-8")
    assert text.splitlines()[0].startswith("# ins_gnss_fusion vehicle profile")
    assert "candidates: 2" in text and "held-out windows 0.100 -> -0.100" in text
    assert "/**/ins_gnss_fusion:\n  ros__parameters:" in text
    loaded = config.load_params_file(path)
    tuned = tuned_values(result)
    assert set(loaded) == set(tuned)             # only the tuned settings
    for name, value in tuned.items():
        assert np.allclose(loaded[name], value, rtol=1e-12), name
    # layered over the calibrate file: the tuned values win, the others stay
    layered = config.validate(load_layered(f"{tmp_path / 'cal.yaml'},{path}"))
    assert np.allclose(layered["imu.gyro_arw"], tuned["imu.gyro_arw"])
    assert layered["imu.gyro_bias"] == cal["imu.gyro_bias"]
    assert layered["aids.nhc"] is True
    # every scale knob the calibrate file's ARW was scaled by the point's factor
    assert np.allclose(np.array(loaded["imu.gyro_arw"]) / cal["imu.gyro_arw"],
                       point["imu.gyro_arw x"])


def test_the_timing_is_tuned_only_where_the_files_leave_it():
    names = {k.name for k in search_space({}, ())}
    assert {"imu.time_offset", "gnss.vel_time_offset"} <= names
    names = {k.name for k in search_space({"imu.time_offset": -0.2}, ("imu.time_offset",))}
    assert "imu.time_offset" not in names and "gnss.vel_time_offset" in names
    assert "aids.nhc_std" not in names
    assert "aids.nhc_std" in {k.name for k in search_space({"aids.nhc": True})}


@pytest.mark.slow
def test_a_small_tune_writes_the_profile_report_and_plot(car, tmp_path, capsys):
    out = tmp_path / "prof" / "TUNED.yaml"
    code = cli.main(["tune", car["bag"], "--params", car["params"], "--out", str(out),
                     "--budget", "3", "--workers", "1", "--windows", "3"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    lines = [x for x in captured.err.splitlines() if x.startswith("tune: [")]
    assert len(lines) == 3 and lines[-1].startswith("tune: [3/3]")
    assert out.is_file() and (out.parent / "report.md").is_file()
    png = out.parent / "tune_objective.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    loaded = config.load_params_file(out)
    assert loaded and set(loaded) <= {k for k in config.BY_NAME}
    config.validate(load_layered(f"{car['params']},{out}"))
    report = (out.parent / "report.md").read_text(encoding="utf-8")
    assert "## Held-out windows" in report and report.count("| held-out |") == 0
    assert "| start | car |" in report and "| best | car |" in report
    # not overwritten without --force
    assert cli.main(["tune", car["bag"], "--params", car["params"], "--out", str(out),
                     "--budget", "2", "--workers", "1"]) == 2
