"""The consumer car with a wheel odometer, a user's path: bag, calibrate, replay (the graph).

The consumer car (``data/vehicle_sim.py``) along the Turin drive with a 50 Hz odometer
(``data/wheel_sim.py``: 1 % scale error, 2 cm/s noise, 1 cm/s quantization, at the rear
axle) written as a bag with ``/wheel/odometry``; ``calibrate`` of that bag (its NHC, its
odometer's scale and time offset against the GNSS speed), the lever arms a user knows on
top (``gnss.lever_arm``, ``wheel.lever``), then ``replay`` through the live ROS 2 graph with
the paper's seven 60 s outages, auto-initialized. Prints the horizontal error at each
outage's end and its growth over the outage, as a share of the distance travelled, the
odometer figures calibrate wrote, the node's wheel counts and the replay against its
offline rebuild.

    ROS_DOMAIN_ID=77 .venv/bin/python bench/wheel_graph.py [--seed 0] [--keep DIR]
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from ins_gnss_fusion import config                                    # noqa: E402
from ins_gnss_fusion.analysis.outage_drift import end_drift           # noqa: E402
from ins_gnss_fusion.analysis.solution_io import read_solution        # noqa: E402
from ins_gnss_fusion.app.calibrate import calibrate_bag               # noqa: E402
from ins_gnss_fusion.app.replay import ReplayOptions, replay_bag      # noqa: E402
from ins_gnss_fusion.data.bag_read import read_bag_arrays             # noqa: E402
from ins_gnss_fusion.data.outages import load_outages                 # noqa: E402
from ins_gnss_fusion.data.turin import load_dataset                   # noqa: E402
from ins_gnss_fusion.data.vehicle_bag import write_profile_bag        # noqa: E402
from ins_gnss_fusion.data.vehicle_sim import consumer_car             # noqa: E402
from ins_gnss_fusion.data.wheel_sim import CAR_WHEEL, simulate_wheel  # noqa: E402


def measure(seed, work, outages, log):
    """The figures of one seed, its files in ``work``."""
    dataset = load_dataset(ROOT / "bags" / "turin")
    rec = consumer_car(dataset, seed=seed)
    wheel = simulate_wheel(rec.truth, CAR_WHEEL, seed=1000 + seed)
    bag = work / "bag"
    write_profile_bag(rec, bag, wheel=wheel)
    start = time.perf_counter()
    cal = calibrate_bag(bag, log=log)
    log(f"calibrate: {time.perf_counter() - start:.0f} s")
    values = dict(cal.values)
    values.update({"gnss.lever_arm": [float(v) for v in rec.profile.lever_arm_m],
                   "wheel.lever": [float(v) for v in CAR_WHEEL.lever_m]})
    params = work / "params.yaml"
    config.write_params_file(params, values, ["calibrate of the bag, the lever arms given"])
    start = time.perf_counter()
    outcome = replay_bag(ReplayOptions(bag=str(bag), out=str(work / "replay"), outages=outages,
                                       params=str(params), init="auto", figures=False),
                         log=log)
    if outcome.error:
        raise SystemExit(outcome.error)
    wall = time.perf_counter() - start
    arrays = read_bag_arrays(bag)
    sol = read_solution(work / "replay" / "solution.csv")
    rows = end_drift(sol, arrays["truth"], load_outages(outages),
                     float(arrays["imu"]["t"][0]))
    return cal, outcome, rows, wall


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--outages", default=str(ROOT / "config" / "outages_paper.yaml"))
    ap.add_argument("--keep", default=None, help="write the files here (default: a temp dir)")
    args = ap.parse_args(argv)
    log = lambda m: print(m, file=sys.stderr)      # noqa: E731
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.keep or tmp)
        work.mkdir(parents=True, exist_ok=True)
        cal, outcome, rows, wall = measure(args.seed, work, args.outages, log)
    v = cal.values
    print(f"\nconsumer car + odometer, seed {args.seed}: calibrate wrote wheel.enabled "
          f"{v.get('wheel.enabled')}, wheel.scale {v.get('wheel.scale')} (simulated "
          f"{CAR_WHEEL.scale_error}), wheel.time_offset {v.get('wheel.time_offset')}, "
          f"aids.nhc {v.get('aids.nhc')}")
    counts = outcome.graph["counts"]
    diag = counts["node_diagnostics"]
    print(f"replay {wall:.0f} s: wheel messages {counts['wheel_in']} in the bag, "
          f"{counts['wheel_node']} received by the node, "
          f"{diag.get('wheel_speed applied')} applied, {diag.get('wheel_speed gated')} gated; "
          f"replay vs offline {outcome.graph['replay_vs_offline']}")
    for key, unit in (("percent", "drift_m"), ("growth_percent", "growth_m")):
        pct = [r[key] for r in rows]
        print(f"  {'end error' if key == 'percent' else 'growth':<10} "
              + " ".join(f"{x:5.2f}" for x in pct)
              + f"  (max {max(pct):.2f} %)  [m: " + " ".join(f"{r[unit]:5.2f}" for r in rows)
              + "]")
    print(f"  {'distance':<10} " + " ".join(f"{r['distance_m']:5.0f}" for r in rows) + "  m")
    print(f"  mean end error {np.mean([r['percent'] for r in rows]):.2f} %")


if __name__ == "__main__":
    main()
