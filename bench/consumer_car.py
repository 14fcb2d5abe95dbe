"""The Turin drive through the consumer-car profile (``data/vehicle_sim.py``: a 100 Hz
roof MEMS IMU mounted at (-0.5, -6.4, 5.6) deg, stamps 0.25 s late, 2 % repeated samples, a
30 Hz engine line, 4 Hz RTK fixes of 1-2 cm with the velocity stamped 0.125 s early), with the
paper's seven 60 s outages: auto-initialized, with the aids off and on, scored against the
truth. Prints the horizontal and E_XYZ drift a(10..60 s) of each and the GNSS-on horizontal
RMS against the receiver's stated sigma.

    .venv/bin/python bench/consumer_car.py [--seeds 0 1 2]
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ins_gnss_fusion.analysis.truth_scores import truth_scores     # noqa: E402
from ins_gnss_fusion.data.bag_read import read_bag_arrays           # noqa: E402
from ins_gnss_fusion.data.outages import load_outages               # noqa: E402
from ins_gnss_fusion.data.turin import load_dataset                 # noqa: E402
from ins_gnss_fusion.data.vehicle_bag import write_profile_bag        # noqa: E402
from ins_gnss_fusion.data.vehicle_sim import consumer_car            # noqa: E402
from ins_gnss_fusion.profiles.consumer_car import profile_parameters  # noqa: E402
from ins_gnss_fusion.app.bag_run import rebuild                     # noqa: E402

CONFIGS = {
    "aids off": {"aids.zupt": False, "aids.zaru": False, "aids.nhc": False},
    "aids on": {"aids.zupt": True, "aids.zaru": True, "aids.nhc": True},
}


def run(seed, dataset, schedule_file, log=print):
    rec = consumer_car(dataset, seed=seed)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        write_profile_bag(rec, bag)
        arrays = read_bag_arrays(bag)
    schedule = load_outages(schedule_file)
    t_first = float(arrays["imu"]["t"][0])
    base = dict(profile_parameters(rec), **{"initial_state.mode": "auto"})
    for name, aids in CONFIGS.items():
        start = time.perf_counter()
        sol = rebuild(arrays, {**base, **aids}, schedule, t_first, 10.0).solution
        wall = time.perf_counter() - start
        # the solution is in the corrected (GNSS) time base; the truth too
        out[name] = dict(truth_scores(sol, arrays["truth"], schedule, t_first), wall=wall,
                         t0=float(sol["t"][0]) - t_first)
        log(f"seed {seed} {name}: {wall:.1f} s")
    return out, rec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--outages", default=str(ROOT / "config" / "outages_paper.yaml"))
    args = ap.parse_args(argv)
    dataset = load_dataset(ROOT / "bags" / "turin")
    for seed in args.seeds:
        res, rec = run(seed, dataset, args.outages, log=lambda m: print(m, file=sys.stderr))
        stated = float(np.hypot(*rec.profile.gnss_pos_std_m[:2]))
        print(f"\nseed {seed}: consumer-car profile, auto-initialized, paper's 7 outages")
        for name, r in res.items():
            o = r["outages"]
            acc = r["gnss_on"]
            print(f"  {name}: initialized {r['t0']:.1f} s after the first sample; GNSS-on "
                  f"horizontal RMS {acc['horizontal_rms_m'] * 100:.1f} cm (stated sigma "
                  f"{stated * 100:.1f} cm, ratio {acc['horizontal_rms_m'] / stated:.1f}); "
                  f"run {r['wall']:.1f} s")
            for row in ("horizontal", "E_XYZ", "h", "yaw"):
                cells = " ".join(f"{a:8.3f}" for a in o["a"][row])
                print(f"    a({row:<10}) " + cells + "   (T_OFF " +
                      " ".join(f"{int(t)}" for t in o["t_offs"]) + " s)")


if __name__ == "__main__":
    main()
