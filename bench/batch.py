"""Wall time of ``ins-gnss-fusion batch`` over 8 pairs on a local cluster of 1 worker and of
2 workers, and the ratio (the speed-up of the second worker on this 2-core machine).

The pairs are 4 bags x 2 parameter sets: 4 copies of the 90 s sample bag (each pair is a
full offline run and its scoring: the filter, the bag reading and the evaluation; copies, so
that every pair reads its own files) with one 20 s GNSS outage, and the parameter sets
``A`` (the Turin profile) and ``B`` (a GNSS sigma floor of 2 m). Each batch is its own
command (``--force``, into a fresh folder), timed from start to exit (cluster start-up
included) and in its run phase (the line ``batch: N pairs in T s``, from the first task
submitted to the last result). Also printed: the pairs' mean run time (read, filter, score,
write) and CPU, from summary.csv; the cores the pairs had on average (their CPU over the run
phase: up to the workers' count on an idle machine); and the load average (others' work on
the machine slows both runs). Not part of the pass/fail test suite.

    .venv/bin/python bench/batch.py [--repeat N]
"""
import argparse
import csv
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "bags" / "turin_sample"
N_BAGS = 4
PARAMS = {"A": "", "B": "gnss:\n  pos_std_min: [2.0, 2.0, 4.0]\n"}
OUTAGES = "time_reference: first_imu\noutages:\n  - {start: 30.0, duration: 20.0}\n"
RUN_PHASE = re.compile(r"batch: (\d+) pairs in ([\d.]+) s")


def _inputs(d):
    bags = [d / f"drive_{i + 1}" for i in range(N_BAGS)]
    for b in bags:
        shutil.copytree(SAMPLE, b)
    params = []
    for name, text in PARAMS.items():
        (d / f"{name}.yaml").write_text(text)
        params.append(str(d / f"{name}.yaml"))
    (d / "outages.yaml").write_text(OUTAGES)
    return [str(b) for b in bags], params, str(d / "outages.yaml")


def _batch(workers, bags, params, outages, out):
    exe = Path(sys.executable).with_name("ins-gnss-fusion")
    argv = [str(exe), "batch", *bags, "--params", *params, "--outages", outages,
            "--workers", str(workers), "--force", "--out", str(out)]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"batch with {workers} worker(s) failed ({proc.returncode}):\n{proc.stderr}")
    m = RUN_PHASE.search(proc.stderr)
    with open(out / "summary.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    run_times = [float(r["run_time_s"]) for r in rows]
    cpu = [float(r["cpu_s"]) for r in rows]
    return {"wall": wall, "run": float(m.group(2)), "pairs": len(rows),
            "pair_run": sum(run_times) / len(rows), "pair_cpu": sum(cpu) / len(rows)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=1, choices=range(1, 11), metavar="N")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        d = Path(tmp)
        bags, params, outages = _inputs(d)
        results = {1: [], 2: []}
        for k in range(args.repeat):
            for workers in (1, 2):
                r = _batch(workers, bags, params, outages, d / f"out_{workers}_{k}")
                results[workers].append(r)
                print(f"{r['pairs']} pairs on {workers} worker{'s' if workers > 1 else ''}: "
                      f"{r['wall']:.1f} s from start to exit, run phase {r['run']:.1f} s; "
                      f"per pair {r['pair_run']:.2f} s ({r['pair_cpu']:.2f} s CPU); the "
                      f"pairs had {r['pairs'] * r['pair_cpu'] / r['run']:.2f} cores on "
                      f"average; load average {os.getloadavg()[0]:.2f}", flush=True)
        best = {w: min(rs, key=lambda r: r["wall"]) for w, rs in results.items()}
        print(f"ratio 1 worker / 2 workers: {best[1]['wall'] / best[2]['wall']:.2f} from "
              f"start to exit, {best[1]['run'] / best[2]['run']:.2f} in the run phase "
              f"(best of {args.repeat}; {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
