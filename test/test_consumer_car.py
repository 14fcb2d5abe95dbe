"""The Turin trajectory through the consumer-car profile (``data/vehicle_sim.py``), as
a user with that car would run it: the bag written with the profile, the parameters a user
would give (``profile_parameters``: mount, 0.25 s IMU delay, datasheet noise), the node's
engine initialized from the bag itself, scored against the bag's truth. ``bench/
consumer_car.py`` runs the whole drive with the paper's seven outages."""
from types import SimpleNamespace

import numpy as np
import pytest

from ins_gnss_fusion.analysis.metrics import solution_errors
from ins_gnss_fusion.data.bag_read import read_bag_arrays
from ins_gnss_fusion.data.outages import OutageSchedule
from ins_gnss_fusion.data.turin import load_dataset
from ins_gnss_fusion.data.vehicle_bag import write_profile_bag
from ins_gnss_fusion.data.vehicle_sim import consumer_car
from ins_gnss_fusion.profiles.consumer_car import profile_parameters
from ins_gnss_fusion.app.bag_run import rebuild

pytestmark = pytest.mark.slow

#: the first 420 s of the drive, one outage of 60 s from 300 s (as the paper's)
DURATION, OUTAGE = 420.0, (300.0, 60.0)


@pytest.fixture(scope="module")
def car(tmp_path_factory):
    rec = consumer_car(load_dataset("bags/turin"), seed=0, duration=DURATION)
    bag = tmp_path_factory.mktemp("car") / "bag"
    write_profile_bag(rec, bag)
    arrays = read_bag_arrays(bag)
    schedule = OutageSchedule.from_params([OUTAGE[0]], [OUTAGE[1]], "first_imu")
    t_first = float(arrays["imu"]["t"][0])
    base = dict(profile_parameters(rec), **{"initial_state.mode": "auto"})
    tr = arrays["truth"]
    ref = SimpleNamespace(t=tr["t"], lat=tr["llh"][:, 0], lon=tr["llh"][:, 1],
                          h=tr["llh"][:, 2], vel_n=tr["vel_n"], roll=tr["euler"][:, 0],
                          pitch=tr["euler"][:, 1], yaw=tr["euler"][:, 2])

    def run(aids):
        sol = rebuild(arrays, {**base, **aids}, schedule, t_first, 10.0).solution
        return solution_errors(sol, ref)
    off = run({"aids.zupt": False, "aids.zaru": False, "aids.nhc": False})
    on = run({"aids.zupt": True, "aids.zaru": True, "aids.nhc": True})
    return rec, t_first, off, on, bag


def test_the_mount_is_taken_from_the_bags_tf_static(car, tmp_path):
    from ins_gnss_fusion.data.bag_read import static_mount
    from ins_gnss_fusion.app.bag_run import replay_values
    rec, bag = car[0], car[4]
    rpy, parent, child = static_mount(bag)
    assert (parent, child) == ("base_link", "imu_link")
    assert np.allclose(rpy, rec.mount_rpy, atol=1e-9)
    arrays = read_bag_arrays(bag)
    values = replay_values(arrays, None, "auto", 10.0, rpy)
    assert np.allclose(values["imu.mount_rpy"], rec.mount_rpy)
    # the user's own value wins
    own = tmp_path / "p.yaml"
    own.write_text("imu:\n  mount_rpy: [0.0, 0.0, 0.1]\n")
    assert replay_values(arrays, own, "auto", 10.0, rpy)["imu.mount_rpy"] == [0.0, 0.0, 0.1]


def test_gnss_on_accuracy_within_three_stated_sigmas(car):
    rec, _, off, on, _ = car
    stated = float(np.hypot(*rec.profile.gnss_pos_std_m[:2]))      # 1.4 cm horizontal
    for e in (off, on):
        h = e["horizontal"][e["gnss_on"] == 1]
        assert len(h) > 10000
        assert np.sqrt(np.mean(h ** 2)) < 3.0 * stated


def test_the_aids_reduce_the_outage_drift(car):
    _, t_first, off, on, _ = car
    drift = []
    for e in (off, on):
        t = e["t"] - t_first
        inside = (t >= OUTAGE[0]) & (t < OUTAGE[0] + OUTAGE[1])
        drift.append(float(np.max(e["horizontal"][inside])))
    assert drift[1] < 0.7 * drift[0], drift


@pytest.mark.graph
def test_replay_of_the_car_takes_its_mount_from_tf_and_scores_its_truth(tmp_path):
    """The graph end to end on 100 s of the car: the user's file gives the IMU noise and the
    0.25 s delay but no mount (the bag's /tf_static has it), the node initializes itself, and
    the bag's truth is scored beside the GNSS."""
    import json

    import yaml

    from ins_gnss_fusion import cli, config
    rec = consumer_car(load_dataset("bags/turin"), seed=1, duration=100.0)
    bag = tmp_path / "bag"
    write_profile_bag(rec, bag)
    values = profile_parameters(rec)
    del values["imu.mount_rpy"]
    params = tmp_path / "car.yaml"
    params.write_text(yaml.safe_dump({"ins_gnss_fusion": {"ros__parameters":
                                                          config.nest(values)}}))
    outages = tmp_path / "o.yaml"
    outages.write_text("time_reference: first_imu\noutages:\n  - {start: 60.0, duration: 20.0}\n")
    out = tmp_path / "replay"
    assert cli.main(["replay", str(bag), "--init", "auto", "--params", str(params),
                     "--outages", str(outages), "--no-figures", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    node = config.load_params_file(out / "fusion_node.params.yaml")
    assert np.allclose(node["imu.mount_rpy"], rec.mount_rpy, atol=1e-9)
    assert m["meta"]["replay_vs_offline"]["max_position_diff_m"] < 1e-6
    truth = m["truth"]
    assert truth["gnss_on"]["horizontal_rms_m"] < 0.05
    assert "Against the bag's ground truth" in (out / "report.md").read_text()
