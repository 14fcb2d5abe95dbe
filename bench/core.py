"""Benchmark of the offline run on the whole Turin drive with the paper's seven outages.

Prints the wall time of ``ins-gnss-fusion run`` (loading, IMU synthesis, filter, writing the
solution, metrics and figures), its real-time factor, and the cost of one IMU step in the
filter (microseconds), split into mechanization only, filter without GNSS, and the full
loop. Target: the whole 1260 s drive in under 12.6 s (100x real time).

Then where the loop's time goes: the same loop with the EKF's numerics taken out (its
``predict`` only moves the clock: no mechanization, no covariance), and with its updates
taken out too. What is left is the cost of the layers around the filter (vehicle inputs,
time ordering and history, output rows), the floor of any speed-up of the numerics.

    .venv/bin/python bench/core.py [--repeat N]
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    os.chdir(ROOT)
    from ins_gnss_fusion import config
    from ins_gnss_fusion.app.offline import OfflineInputs, run_offline
    from ins_gnss_fusion.app.turin_run import imu_source, initial_state, run_turin
    from ins_gnss_fusion.core import mechanization
    from ins_gnss_fusion.data.outages import load_outages
    from ins_gnss_fusion.data.turin import load_dataset
    from ins_gnss_fusion.profiles.turin import turin_parameters

    exe = os.path.join(os.path.dirname(sys.executable), "ins-gnss-fusion")
    walls = []
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            subprocess.run([exe, "run", "--outages", "config/outages_paper.yaml", "--out",
                            os.path.join(tmp, "out")], check=True, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
            walls.append(time.perf_counter() - t0)
    ds = load_dataset("bags/turin")
    duration = float(ds.ref.t[-1] - ds.ref.t[0])
    best = min(walls)
    print(f"ins-gnss-fusion run, whole Turin drive ({duration:.0f} s) with 7 outages:")
    print(f"  wall time  best {best:.2f} s, median {np.median(walls):.2f} s over {len(walls)} runs"
          f" (process start, loading, synthesis, filter, CSV, report, 7 figures)")
    print(f"  real-time factor {duration / best:.0f}x (target >= 100x, i.e. < {duration / 100:.1f} s)")

    imu, synth = imu_source(ds, "ekinox", 0)
    params = config.validate(turin_parameters())
    sched = load_outages("config/outages_paper.yaml")
    n = len(imu.t) - 1
    t = time.perf_counter()
    res = run_turin(ds, imu, synth, sched, params, 10.0)
    full = time.perf_counter() - t
    # Python floats, as the filter's own state (numpy float64 scalars would make the
    # scalar mechanization two to four times slower than it is in the filter)
    state = tuple(synth.truth.state(0).tolist())
    g, a, tl = imu.gyro.tolist(), imu.accel.tolist(), imu.t.tolist()
    t = time.perf_counter()
    for k in range(1, len(tl)):
        state, _ = mechanization.step(state, g[k], a[k], tl[k] - tl[k - 1])
    mech = time.perf_counter() - t
    nav, P0 = initial_state(ds.ref, imu.t[0], params)
    t = time.perf_counter()
    run_offline(OfflineInputs(params, imu.t[1:], imu.gyro[1:], imu.accel[1:], [],
                              (imu.t[0], nav, P0)), 10.0)
    ins = time.perf_counter() - t
    print(f"per IMU step ({n} steps):")
    print(f"  mechanization alone          {mech / n * 1e6:6.1f} us")
    print(f"  filter, no GNSS (cov 20 Hz)  {ins / n * 1e6:6.1f} us")
    print(f"  filter with GNSS and outages {res.wall_time / n * 1e6:6.1f} us "
          f"({res.stats.applied.get('gnss_pos', 0)} updates; loop {res.wall_time:.2f} s, "
          f"run_offline {full:.2f} s)")
    clock_only = _loop_without_numerics(ds, imu, synth, sched, params, updates=True)
    layers = _loop_without_numerics(ds, imu, synth, sched, params, updates=False)
    print("where the loop's time goes (the same loop, the EKF's numerics taken out):")
    print(f"  without mechanization and covariance   {clock_only / n * 1e6:6.1f} us "
          f"({duration / clock_only:.0f}x real time)")
    print(f"  and without the updates (layers, rows)  {layers / n * 1e6:6.1f} us "
          f"({duration / layers:.0f}x real time)")
    print(f"  150x real time needs under {duration / 150 / n * 1e6:.1f} us per IMU step")


def _loop_without_numerics(ds, imu, synth, sched, params, updates):
    """The loop time of the Turin run with an EKF whose ``predict`` only moves its clock
    (and, without ``updates``, whose updates apply nothing): the cost of everything but the
    filter's numerics."""
    from ins_gnss_fusion.app.offline import run_offline
    from ins_gnss_fusion.app.turin_run import turin_inputs
    from ins_gnss_fusion.core.error_state_ekf import ErrorStateEkf
    from ins_gnss_fusion.core.estimator import KindOutcome

    class ClockOnly(ErrorStateEkf):
        def predict(self, t_to, gyro, accel):
            self.t = t_to
            self._rate = tuple(gyro)

        if not updates:
            def update(self, measurements):
                return [KindOutcome(m.kind, "applied", 0.0) for m in measurements]

    inputs = turin_inputs(ds, imu, synth, sched, params)
    return run_offline(inputs, 10.0, estimator=ClockOnly).wall_time


if __name__ == "__main__":
    main()
