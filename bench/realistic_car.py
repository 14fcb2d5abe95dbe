"""The realistic consumer car (``data/vehicle_sim.REALISTIC_CAR``: IMU stamps 0.2 s late on
a clock 250 ppm fast, 1 % gyro scale error, a 10 Hz zero-phase low-pass, 2 % repeats, 30 Hz
vibration, the receiver's velocity the backward difference of its 4 Hz RTK fixes) through
the product's own path: the bag written, ``calibrate`` on it, and the offline rebuild a
``replay`` reproduces, with five 30 s GNSS outages. Prints what calibrate measured against
what was simulated, and the figures of issue 24: GNSS-on horizontal RMS against the fixes,
share of fixes refused, position NIS per dof, drift at 10 / 20 / 30 s against the withheld
fixes, the forward sigma's coverage at the outages' ends, and the errors against the truth.

    .venv/bin/python bench/realistic_car.py [--seeds 0 1] [--params extra.yaml] [--smooth]
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ins_gnss_fusion import config                                  # noqa: E402
from ins_gnss_fusion.app.bag_run import bag_metrics, rebuild, replay_values  # noqa: E402
from ins_gnss_fusion.app.calibrate import calibrate_bag, write_params_yaml   # noqa: E402
from ins_gnss_fusion.app import smoothing                            # noqa: E402
from ins_gnss_fusion.app.offline import InnovationLog               # noqa: E402
from ins_gnss_fusion.data.bag_read import read_bag_arrays, static_mount  # noqa: E402
from ins_gnss_fusion.data.outages import OutageSchedule              # noqa: E402
from ins_gnss_fusion.data.turin import load_dataset                 # noqa: E402
from ins_gnss_fusion.data.vehicle_bag import write_profile_bag       # noqa: E402
from ins_gnss_fusion.data.vehicle_sim import REALISTIC_CAR, consumer_car  # noqa: E402

#: five 30 s outages, s after the first IMU sample
OUTAGES = ([150.0, 350.0, 550.0, 750.0, 950.0], [30.0] * 5)


def run(seed, dataset, extra=None, log=print, profile=REALISTIC_CAR, smooth=False):
    rec = consumer_car(dataset, seed=seed, profile=profile)
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        write_profile_bag(rec, bag)
        arrays = read_bag_arrays(bag)
        start = time.perf_counter()
        cal = calibrate_bag(bag)
        log(f"seed {seed}: calibrate {time.perf_counter() - start:.1f} s")
        if cal.vehicle is not None:
            log(f"  vehicle: {cal.vehicle.note}")
        params = Path(tmp) / "car.yaml"
        write_params_yaml(cal, params)
        files = str(params) + ("," + extra if extra else "")
        tf = static_mount(bag)
        values = replay_values(arrays, files, "auto", 10.0, None if tf is None else tf[0])
    schedule = OutageSchedule.from_params(*OUTAGES, "first_imu")
    t_first = float(arrays["imu"]["t"][0])
    log_nis = InnovationLog()
    start = time.perf_counter()
    result = rebuild(arrays, values, schedule, t_first, 10.0, on_update=log_nis, record=smooth)
    wall = time.perf_counter() - start
    lever = config.validate(values).gnss.lever_arm_b
    metrics = bag_metrics(result.solution, arrays, schedule, t_first, lever, log_nis.series())
    if smooth:
        smoothed = smoothing.smooth_run(result, result.extras.pop("record"))
        metrics["smoothed"] = bag_metrics(smoothed.solution, arrays, schedule, t_first, lever)
    return rec, cal, values, metrics, result, wall


def _drift_lines(m, what):
    d = m["outage_drift"]
    cells = "  ".join(f"{t:g}s {v:.2f}" for t, v in zip(d["drift_times_s"],
                                                        d["mean_horizontal_m"])
                      if v is not None)
    truth = m.get("truth") or {}
    against = (f" (against the truth {truth['gnss_on']['horizontal_rms_m']:.4f} m)"
               if truth else "")
    return [f"  {what} GNSS-on horizontal RMS {m['position_residuals']['horizontal_rms_m']:.4f}"
            f" m{against}; drift (mean over outages): {cells}"]


def _timing_lines(rec, values, result):
    sol = result.solution
    lag = np.asarray(sol["t"]) - np.asarray(result.extras.get("filter_t", sol["t"]))
    return [f"  simulated: imu.time_offset {rec.imu_time_offset:+.3f} s, imu.time_drift "
            f"{rec.imu_time_drift * 1e6:+.0f} ppm, velocity valid -0.125 s",
            f"  calibrate: imu.time_offset {values.get('imu.time_offset', 0.0):+.3f} s, "
            f"imu.time_drift {values.get('imu.time_drift', 0.0) * 1e6:+.0f} ppm, "
            f"gnss.vel_time_offset {values.get('gnss.vel_time_offset', 0.0):+.3f} s, "
            f"aids.nhc {values.get('aids.nhc', False)}",
            f"  clock states' residual offset: first {lag[0]:+.3f} s, last {lag[-1]:+.3f} s"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--params", default=None, help="a parameters file layered on calibrate's")
    ap.add_argument("--smooth", action="store_true",
                    help="also the RTS-smoothed rebuild's GNSS-on RMS and drift")
    args = ap.parse_args(argv)
    dataset = load_dataset(ROOT / "bags" / "turin")
    for seed in args.seeds:
        rec, cal, values, m, result, wall = run(seed, dataset, args.params,
                                                log=lambda s: print(s, file=sys.stderr),
                                                smooth=args.smooth)
        print(f"\nseed {seed}: realistic car, calibrate -> rebuild, 5 x 30 s outages "
              f"({wall:.1f} s)")
        print("\n".join(_timing_lines(rec, values, result)))
        pos = m["position_residuals"]
        nis = m["nis"]
        print(f"  GNSS-on horizontal RMS {pos['horizontal_rms_m']:.4f} m")
        for kind, s in nis.items():
            print(f"  {kind}: NIS/dof {s['mean_over_dof']:.2f}, refused "
                  f"{100 * s.get('refused_share', float('nan')):.2f} % {s.get('outcomes')}")
        d = m["outage_drift"]
        times = d["drift_times_s"]
        cells = "  ".join(f"{t:g}s {v:.2f}" for t, v in zip(times, d["mean_horizontal_m"])
                          if v is not None)
        print(f"  drift (mean over outages): {cells}")
        cov = d["coverage"]
        print("  forward sigma covers the drift at the outages' ends: " + ", ".join(
            f"{k} sigma {100 * a:.0f} % (expected {100 * e:.1f} %)"
            for k, a, e in zip(cov["levels"], cov["share"], cov["expected"])))
        tr = m.get("truth") or {}
        if tr:
            print(f"  truth: GNSS-on horizontal RMS {tr['gnss_on']['horizontal_rms_m']:.4f} m")
        if "smoothed" in m:
            print("\n".join(_drift_lines(m["smoothed"], "smoothed:")))


if __name__ == "__main__":
    main()
