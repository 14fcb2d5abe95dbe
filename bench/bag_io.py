"""Writing and reading a bag: the arrays' own CDR rows and MCAP records against rosbags'
message objects and reader, alternately in one run, on the same data.

The data: the consumer car (``data/vehicle_sim.py``, seed 0) for ``--duration`` s, written
as ``write_profile_bag`` writes it (IMU at 100 Hz, fixes and velocities, the truth at 100
Hz), then all its topics read back by ``read_topics``. The rosbags path is the same code
with ``checked_rows`` giving rosbags' serialization of every message and
``_read_mcap_fast`` declined. Prints seconds of each run and the ratios of the best.

    .venv/bin/python bench/bag_io.py [--duration 600] [--repeat 2]
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ins_gnss_fusion.data import bag_read, bag_write                  # noqa: E402
from ins_gnss_fusion.data.bag_read import open_reader, read_topics   # noqa: E402
from ins_gnss_fusion.data.turin import load_dataset                  # noqa: E402
from ins_gnss_fusion.data.vehicle_bag import write_profile_bag       # noqa: E402
from ins_gnss_fusion.data.vehicle_sim import consumer_car            # noqa: E402


def _rosbags_rows(n, layout, messages):
    """rosbags' serialization of every message (the path before the arrays' rows)."""
    yield from messages


def _timed(fn):
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args(argv)
    rec = consumer_car(load_dataset(ROOT / "bags" / "turin"), seed=0, duration=args.duration)
    fast_rows, fast_read = bag_write.checked_rows, bag_read._read_mcap_fast
    times = {"write": {"arrays": [], "rosbags": []}, "read": {"arrays": [], "rosbags": []}}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeat):
            for path in ("arrays", "rosbags"):
                bag = Path(tmp) / f"{path}{k}"
                bag_write.checked_rows = fast_rows if path == "arrays" else _rosbags_rows
                try:
                    times["write"][path].append(_timed(lambda: write_profile_bag(rec, bag)))
                finally:
                    bag_write.checked_rows = fast_rows
                reader = open_reader(bag)
                topics = {c.topic for c in reader.connections}
                reader.close()
                bag_read._read_mcap_fast = (fast_read if path == "arrays"
                                            else lambda reader, wanted: None)
                try:
                    times["read"][path].append(_timed(lambda: read_topics(bag, topics)))
                finally:
                    bag_read._read_mcap_fast = fast_read
                print(f"run {k + 1} {path:8s}: write {times['write'][path][-1]:6.2f} s, "
                      f"read {times['read'][path][-1]:6.2f} s", flush=True)
    for what in ("write", "read"):
        best = {p: min(v) for p, v in times[what].items()}
        print(f"{what}: arrays {best['arrays']:.2f} s, rosbags {best['rosbags']:.2f} s, "
              f"{best['rosbags'] / best['arrays']:.1f}x faster")


if __name__ == "__main__":
    main()
