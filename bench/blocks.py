"""The offline run in compiled blocks against sample by sample, alternately, same tree.

Three records, each run in a process of its own per way, the ways alternating
(``--repeat N`` rounds, the best of each printed with the ratio):

* ``turin``: the Turin EKF run with the paper's seven outages (``app.turin_run``, no sort
  window, no aids, 200 Hz);
* ``turin_bag``: the rebuild of ``bags/turin_bag`` (written by ``make demo``; skipped
  without it), as ``replay`` makes it: a 5 s sort window, the clock states;
* ``car``: the rebuild of a 300 s realistic consumer car (100 Hz, the aids, the clock
  states; a bag written to a temporary folder and calibrated first).

``blocks`` takes every run in blocks from the first sample (``fusion_run.BLOCKS_AFTER`` 0,
the gauge told to choose them); ``samples`` takes them one by one; ``auto`` is the
default (an engine's first 60 000 samples one by one, then the cheaper way). numba and the
kernels' module are imported before the clock starts (printed apart); the first call,
which loads their cached machine code (about 0.35 s), is inside the timed run. Each run's
last solution row must agree across the ways to 1e-9 rad.

    .venv/bin/python bench/blocks.py [--records turin car] [--repeat 3]
"""
import argparse
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CHILD = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
record, way, folder = sys.argv[2], sys.argv[3], sys.argv[4]
from ins_gnss_fusion import fusion_run
t = time.perf_counter()
from ins_gnss_fusion.core import sample_block
sample_block._kernels()
load = time.perf_counter() - t
if way == "blocks":
    fusion_run.BLOCKS_AFTER = 0
    fusion_run._Gauge.choose = lambda gauge, n: True
elif way == "samples":
    fusion_run.MIN_BLOCK = 10 ** 9
if record == "turin":
    from ins_gnss_fusion import config
    from ins_gnss_fusion.app.turin_run import imu_source, run_turin
    from ins_gnss_fusion.data.outages import load_outages
    from ins_gnss_fusion.data.turin import load_dataset
    from ins_gnss_fusion.profiles.turin import turin_parameters
    ds = load_dataset("bags/turin")
    imu, synth = imu_source(ds, "ekinox", 0)
    sched = load_outages("config/outages_paper.yaml")
    params = config.validate(turin_parameters())
    t = time.perf_counter()
    res = run_turin(ds, imu, synth, sched, params, 10.0)
    wall, n = time.perf_counter() - t, len(imu.t)
else:
    from pathlib import Path
    from ins_gnss_fusion.app.bag_run import rebuild, replay_values
    from ins_gnss_fusion.data.bag_read import read_bag_arrays, static_mount
    from ins_gnss_fusion.data.outages import OutageSchedule, load_outages
    bag = Path(folder) / "bag" if record == "car" else Path("bags/turin_bag")
    arrays = read_bag_arrays(bag)
    if record == "car":
        tf = static_mount(bag)
        values = replay_values(arrays, str(Path(folder) / "car.yaml"), "auto", 10.0,
                               None if tf is None else tf[0])
        sched = OutageSchedule.from_params([150.0], [30.0], "first_imu")
    else:
        values = replay_values(arrays, None, "truth", 10.0)
        sched = load_outages("config/outages_paper.yaml")
    t_first = float(arrays["imu"]["t"][0])
    t = time.perf_counter()
    res = rebuild(arrays, values, sched, t_first, 10.0)
    wall, n = time.perf_counter() - t, len(arrays["imu"]["t"])
print(wall, n, load, repr(float(res.solution["lat"][-1])), repr(float(res.solution["lon"][-1])))
"""

WAYS = ("blocks", "samples", "auto")


def _car_bag(folder):
    """A 300 s realistic consumer car's bag and its calibrate file in ``folder``."""
    sys.path.insert(0, ROOT)
    from pathlib import Path
    from ins_gnss_fusion.app.calibrate import calibrate_bag, write_params_yaml
    from ins_gnss_fusion.data.turin import load_dataset
    from ins_gnss_fusion.data.vehicle_bag import write_profile_bag
    from ins_gnss_fusion.data.vehicle_sim import REALISTIC_CAR, consumer_car
    rec = consumer_car(load_dataset(os.path.join(ROOT, "bags", "turin")), seed=0,
                       profile=REALISTIC_CAR, duration=300.0)
    bag = Path(folder) / "bag"
    write_profile_bag(rec, bag)
    write_params_yaml(calibrate_bag(bag), Path(folder) / "car.yaml")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--records", nargs="+", choices=("turin", "turin_bag", "car"),
                    default=["turin", "turin_bag", "car"])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    records = [r for r in args.records
               if r != "turin_bag" or os.path.isdir(os.path.join(ROOT, "bags", "turin_bag"))]
    if len(records) < len(args.records):
        print("bags/turin_bag not found (make demo writes it): turin_bag skipped")
    with tempfile.TemporaryDirectory() as folder:
        if "car" in records:
            print("writing and calibrating the car's bag ...", flush=True)
            _car_bag(folder)
        best, ends = {}, {}
        for i in range(args.repeat):
            for record in records:
                for way in WAYS:
                    out = subprocess.run([sys.executable, "-c", CHILD, ROOT, record, way,
                                          folder], check=True, capture_output=True,
                                         text=True, cwd=ROOT).stdout.split()
                    wall, n, load = float(out[0]), int(out[1]), float(out[2])
                    us = wall / n * 1e6
                    ends.setdefault(record, []).append((float(out[3]), float(out[4])))
                    best[record, way] = min(best.get((record, way), us), us)
                    print(f"round {i + 1} {record:>9} {way:>7}: {us:6.1f} us per IMU sample "
                          f"({wall:5.2f} s; kernels loaded in {load:4.2f} s)", flush=True)
        print("best:")
        for record in records:
            ratio = best[record, "samples"] / best[record, "blocks"]
            lat = [e[0] for e in ends[record]]
            lon = [e[1] for e in ends[record]]
            spread = max(max(lat) - min(lat), max(lon) - min(lon))
            print(f"  {record:>9}: blocks {best[record, 'blocks']:6.1f}, samples "
                  f"{best[record, 'samples']:6.1f}, auto {best[record, 'auto']:6.1f} us; "
                  f"one by one / blocks {ratio:4.2f}; last row's spread {spread:.1e} rad")
            if spread > 1e-9:
                raise SystemExit(f"{record}: the ways disagree by {spread:.1e} rad")


if __name__ == "__main__":
    main()
