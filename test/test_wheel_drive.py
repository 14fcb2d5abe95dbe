"""Wheel speed through a 60 s GNSS outage of the consumer car (``data/vehicle_sim.py``) with
a simulated 50 Hz odometer (``data/wheel_sim.py``: 1 % scale error, 1 cm/s quantization,
2 cm/s noise, at the rear axle), seeded, scored against the truth: the drift at the end of
the outage within 1 % of the distance travelled in it with the NHC (and with the ZUPT and
ZARU too), several times less than without the wheel speed; the scale factor found within
0.1 %. Without the NHC the lateral velocity of this IMU is free: the wheel speed alone
still drifts 3.8 % here (bench/wheel_speed.py). The bag's truth is written at 10 Hz (the
drift is the same to the millimetre as against the 100 Hz truth; the distance it is a share
of, measured on the truth between the outage's first and last row, 0.2 % shorter: a
stricter share): 48,600 fewer messages to write and read.
``bench/wheel_speed.py`` runs the whole drive with the paper's seven outages."""
import pytest

from ins_gnss_fusion.analysis.outage_drift import end_drift
from ins_gnss_fusion.app.bag_run import rebuild
from ins_gnss_fusion.data.bag_read import read_bag_arrays
from ins_gnss_fusion.data.outages import OutageSchedule
from ins_gnss_fusion.data.turin import load_dataset
from ins_gnss_fusion.data.vehicle_bag import write_profile_bag
from ins_gnss_fusion.data.vehicle_sim import consumer_car
from ins_gnss_fusion.data.wheel_sim import CAR_WHEEL, simulate_wheel
from ins_gnss_fusion.profiles.consumer_car import profile_parameters

pytestmark = pytest.mark.slow

#: the first 270 s of the drive, the paper's first outage (60 s from 200 s; 132 m driven)
DURATION, OUTAGE = 270.0, (200.0, 60.0)
AIDS_OFF = {"aids.zupt": False, "aids.zaru": False, "aids.nhc": False}
AIDS_ON = {"aids.zupt": True, "aids.zaru": True, "aids.nhc": True}
WHEEL = {"wheel.enabled": True, "wheel.lever": list(CAR_WHEEL.lever_m),
         "wheel.speed_std": 0.03, "wheel.scale_rw": 1e-6}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    rec = consumer_car(load_dataset("bags/turin"), seed=0, duration=DURATION)
    bag = tmp_path_factory.mktemp("car") / "bag"
    write_profile_bag(rec, bag, truth_rate=10.0)
    arrays = read_bag_arrays(bag)
    arrays["wheel"] = simulate_wheel(rec.truth, CAR_WHEEL, seed=7).arrays()
    schedule = OutageSchedule.from_params([OUTAGE[0]], [OUTAGE[1]], "first_imu")
    t_first = float(arrays["imu"]["t"][0])
    base = dict(profile_parameters(rec), **{"initial_state.mode": "auto"}, **AIDS_OFF)
    out = {}
    for name, values in (("off", {}), ("wheel", WHEEL),
                         ("wheel + nhc", {**WHEEL, "aids.nhc": True}),
                         ("wheel + aids", {**WHEEL, **AIDS_ON})):
        result = rebuild(arrays, {**base, **values}, schedule, t_first, 10.0)
        drift, = end_drift(result.solution, arrays["truth"], schedule, t_first)
        out[name] = (drift, result.extras.get("wheel_scale"), result.stats)
    return out


def test_the_wheel_speed_holds_the_outage_drift_within_one_percent(runs):
    drift = {k: v[0] for k, v in runs.items()}
    print({k: (round(d["drift_m"], 3), round(d["percent"], 3), runs[k][1])
           for k, d in drift.items()})
    assert drift["off"]["distance_m"] > 100.0
    for name in ("wheel + nhc", "wheel + aids"):
        assert drift[name]["percent"] <= 1.0, (name, drift[name])
        assert drift["off"]["drift_m"] > 20.0 * drift[name]["drift_m"], drift
    # the forward speed alone halves the drift at least
    assert drift["off"]["drift_m"] > 2.0 * drift["wheel"]["drift_m"], drift


def test_the_scale_factor_is_found_within_a_tenth_of_a_percent(runs):
    for name in ("wheel", "wheel + nhc", "wheel + aids"):
        _, scale, stats = runs[name]
        assert abs(scale - CAR_WHEEL.scale_error) < 1e-3, (name, scale)
        assert stats.applied["wheel_speed"] > 0.9 * 50 * (DURATION - 20.0)
    assert runs["off"][1] is None and "wheel_speed" not in runs["off"][2].applied
