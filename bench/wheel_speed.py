"""Wheel speed through the paper's seven 60 s GNSS outages: the drift at each outage's end
as a share of the distance travelled in it, and the odometer's scale factor estimate.

Two cars along the Turin drive, each with a 50 Hz odometer simulated from its truth
(``data/wheel_sim.py``: 1 % scale error, 1 cm/s quantization, 2 cm/s noise, at the rear
axle): the consumer car (``data/vehicle_sim.py``, auto-initialized from its bag) and the
paper's Turin run (synthesized Ekinox IMU, the real GNSS). Each without and with the wheel
speed, without and with the aids (ZUPT, ZARU, NHC); Turin also with the odometer's scale and
time offset as ``calibrate`` measures them against the receiver's speed.

    .venv/bin/python bench/wheel_speed.py [--seeds 0] [--cars consumer turin]
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ins_gnss_fusion import config                                    # noqa: E402
from ins_gnss_fusion.analysis.outage_drift import end_drift           # noqa: E402
from ins_gnss_fusion.analysis.wheel_scale import fit_wheel_scale      # noqa: E402
from ins_gnss_fusion.app.bag_run import rebuild                       # noqa: E402
from ins_gnss_fusion.app.measurements import merged, wheel_measurements  # noqa: E402
from ins_gnss_fusion.app.offline import run_offline                   # noqa: E402
from ins_gnss_fusion.app.turin_run import imu_source, turin_inputs    # noqa: E402
from ins_gnss_fusion.data.bag_read import read_bag_arrays             # noqa: E402
from ins_gnss_fusion.data.outages import load_outages                 # noqa: E402
from ins_gnss_fusion.data.turin import load_dataset                   # noqa: E402
from ins_gnss_fusion.data.vehicle_bag import write_profile_bag        # noqa: E402
from ins_gnss_fusion.data.vehicle_sim import consumer_car             # noqa: E402
from ins_gnss_fusion.data.wheel_sim import CAR_WHEEL, simulate_wheel  # noqa: E402
from ins_gnss_fusion.profiles.consumer_car import profile_parameters  # noqa: E402
from ins_gnss_fusion.profiles.turin import (TURIN_NHC_LEVER, turin_aids_parameters,  # noqa: E402
                                            turin_parameters)

AIDS_OFF = {"aids.zupt": False, "aids.zaru": False, "aids.nhc": False}
AIDS_ON = {"aids.zupt": True, "aids.zaru": True, "aids.nhc": True}


def wheel_values(lever):
    """The wheel.* parameters a user gives for the simulated odometer at ``lever``."""
    return {"wheel.enabled": True, "wheel.lever": [float(v) for v in lever],
            "wheel.speed_std": 0.03, "wheel.scale_std": 0.02, "wheel.scale_rw": 1e-6}


def consumer_runs(dataset, seed, schedule, log):
    """The consumer car: (name -> (solution, final scale estimate)), the truth, t_first."""
    rec = consumer_car(dataset, seed=seed)
    wheel = simulate_wheel(rec.truth, CAR_WHEEL, seed=1000 + seed)
    with tempfile.TemporaryDirectory() as tmp:
        write_profile_bag(rec, Path(tmp) / "bag")
        arrays = read_bag_arrays(Path(tmp) / "bag")
    arrays["wheel"] = wheel.arrays()
    t_first = float(arrays["imu"]["t"][0])
    base = dict(profile_parameters(rec), **{"initial_state.mode": "auto"})
    out = {}
    for name, values in configurations(base, CAR_WHEEL.lever_m).items():
        start = time.perf_counter()
        result = rebuild(arrays, values, schedule, t_first, 10.0)
        log(f"consumer seed {seed} {name}: {time.perf_counter() - start:.1f} s")
        out[name] = (result.solution, result.extras.get("wheel_scale"))
    return out, arrays["truth"], t_first


def turin_runs(dataset, seed, schedule, log):
    """The paper's Turin run with a simulated odometer, as :func:`consumer_runs`."""
    imu, synth = imu_source(dataset, "ekinox", seed)
    profile = CAR_WHEEL.replace(lever_m=(TURIN_NHC_LEVER[0], 0.0, 0.3))
    wheel = simulate_wheel(synth.truth, profile, seed=1000 + seed)
    out = {}
    plain, aided = turin_parameters(), turin_aids_parameters()
    runs = configurations(plain, profile.lever_m, aided)
    # calibrate's figures of the odometer against the receiver's speed (its scale, and its
    # time offset against that velocity), as a user's calibrate file gives them
    fit = fit_wheel_scale(wheel.t, wheel.speed, dataset.gnss.t, dataset.gnss.vel_n)
    log(f"turin seed {seed}: {fit.note}")
    runs["+ wheel (calibrated) + aids"] = {
        **runs["+ wheel + aids"], "wheel.scale": round(fit.scale, 6),
        "wheel.scale_std": max(2.0 * fit.scale_std, 1e-3),
        "wheel.time_offset": round(fit.time_offset, 4)}
    for name, values in runs.items():
        params = config.validate(values)
        inputs = turin_inputs(dataset, imu, synth, schedule, params)
        inputs.measurements = merged(inputs.measurements,
                                     wheel_measurements(wheel.arrays(), params))
        start = time.perf_counter()
        result = run_offline(inputs, 10.0)
        log(f"turin seed {seed} {name}: {time.perf_counter() - start:.1f} s")
        out[name] = (result.solution, result.extras.get("wheel_scale"))
    truth = {"t": synth.truth.t, "llh": synth.truth.llh}
    return out, truth, float(imu.t[0])


def configurations(base, lever, aided=None):
    """The four runs: without and with the wheel speed, without and with the aids."""
    aided = {**base, **AIDS_ON} if aided is None else aided
    plain = {**base, **AIDS_OFF}
    return {"GNSS/INS": plain, "+ aids": aided, "+ wheel": {**plain, **wheel_values(lever)},
            "+ wheel + aids": {**aided, **wheel_values(lever)}}


def print_table(car, seed, runs, truth, schedule, t_first):
    print(f"\n{car}, seed {seed}: horizontal error at the end of each 60 s outage, and its "
          f"growth over the outage, % of the distance travelled in it (and m)")
    for name, (sol, scale) in runs.items():
        rows = end_drift(sol, truth, schedule, t_first)
        scale_txt = "" if scale is None else f"; scale error {(scale - 0.01) * 100:+.3f} %"
        for key, unit in (("percent", "drift_m"), ("growth_percent", "growth_m")):
            pct = [r[key] for r in rows]
            cells = " ".join(f"{v:5.2f}" for v in pct)
            metres = " ".join(f"{r[unit]:5.1f}" for r in rows)
            label = name if key == "percent" else "  growth"
            print(f"  {label:<15} {cells}  (max {max(pct):.2f} %, mean {np.mean(pct):.2f} %)"
                  f"  [m: {metres}]{scale_txt if key == 'percent' else ''}")
    dist = " ".join(f"{r['distance_m']:5.0f}" for r in end_drift(
        next(iter(runs.values()))[0], truth, schedule, t_first))
    print(f"  {'distance, m':<15} {dist}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--cars", nargs="+", default=["consumer", "turin"],
                    choices=["consumer", "turin"])
    ap.add_argument("--outages", default=str(ROOT / "config" / "outages_paper.yaml"))
    args = ap.parse_args(argv)
    dataset = load_dataset(ROOT / "bags" / "turin")
    schedule = load_outages(args.outages)
    log = lambda m: print(m, file=sys.stderr)      # noqa: E731
    for seed in args.seeds:
        for car in args.cars:
            make = consumer_runs if car == "consumer" else turin_runs
            runs, truth, t_first = make(dataset, seed, schedule, log)
            print_table(car, seed, runs, truth, schedule, t_first)


if __name__ == "__main__":
    main()
