"""Speed reference: KF-GINS beside our whole ``run``, on the same Turin input.

KF-GINS (i2Nav-WHU, C++, a 21-state loosely coupled GNSS/INS EKF) is an external program
here: this script only writes its input files and runs the binary the user built; none of
its code is in this repository. The input is the one ``ins-gnss-fusion run`` sees on the
Turin drive: the 200 Hz IMU synthesized from ``ref.mat`` with the Ekinox errors (seed 0),
as angle and velocity increments; the dataset's GNSS fixes with their stated sigmas
(floored as our filter floors them), the paper's seven 60 s outages withheld; the Turin
lever arm; the initial state of our run at the first IMU stamp; the noise figures of
``turin_parameters()`` converted to KF-GINS's model and units.

It then times, alternately ``--repeat`` times each, the KF-GINS process and our whole
``run`` process (``ins-gnss-fusion run --outages config/outages_paper.yaml``: loading, IMU
synthesis, filter, CSV, report, figures), as wall time of each process (``perf_counter``
around ``subprocess.run``), and prints the ratio ours / KF-GINS per repeat and the medians.
Last, a check that both filters saw the same input: the horizontal distance between
KF-GINS's solution and ours (and each against the reference) with GNSS on and at the end of
each outage, ours both as the timed run (GNSS position and velocity) and as one more
(untimed) run with GNSS position only, as KF-GINS (the like-for-like one).

    .venv/bin/python bench/kf_gins.py --kf-gins PATH/TO/KF-GINS [--repeat N] [--work DIR]
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OUTAGES = "config/outages_paper.yaml"
DATASET = "bags/turin"
SEED = 0
#: KF-GINS has one correlation time for all its bias and scale states; ours are random
#: walks (plus short Gauss-Markov terms), so a time long beside the drive (h)
CORR_TIME_H = 1000.0
RAD2DEG = 180.0 / np.pi
#: m/s^2 per mGal
MGAL = 1e-5
#: name of KF-GINS's navigation output in its output folder
NAV_FILE = "KF_GINS_Navresult.nav"


@dataclass
class TurinInput:
    """What ``ins-gnss-fusion run`` on Turin works from (the filter's side of it)."""

    dataset: object
    imu: object
    synth: object
    params: object
    schedule: object
    t0: float


def load_input():
    """The Turin dataset, synthesized IMU, parameters and outages of our ``run``.

    Returns
    -------
    TurinInput
    """
    from ins_gnss_fusion import config
    from ins_gnss_fusion.app.turin_run import imu_source
    from ins_gnss_fusion.data.outages import load_outages
    from ins_gnss_fusion.data.turin import load_dataset
    from ins_gnss_fusion.profiles.turin import turin_parameters
    dataset = load_dataset(DATASET)
    # as ``run`` makes it (``--imu-errors ekinox --seed 0``; Turin ships no IMU record)
    imu, synth = imu_source(dataset, "ekinox", SEED)
    params = config.validate(turin_parameters())
    return TurinInput(dataset, imu, synth, params, load_outages(OUTAGES), float(imu.t[0]))


# ----------------------------------------------------------------------------- inputs
def write_imu_increments(path, imu):
    """Write the IMU as KF-GINS's text file of increments.

    Our samples are means over ``(t[k-1], t[k]]`` (rad/s, m/s^2, FRD); KF-GINS wants the
    angle (rad) and velocity (m/s) increments over that interval, stamped ``t[k]``, in the
    same forward-right-down axes. Sample 0 is given the interval ``t[1] - t[0]``.

    Parameters
    ----------
    path : path-like
    imu : ImuData
        ``t`` (n,), ``gyro`` and ``accel`` (n, 3).
    """
    dt = np.diff(imu.t)
    dt = np.concatenate([dt[:1], dt])[:, None]
    rows = np.column_stack([imu.t, imu.gyro * dt, imu.accel * dt])
    np.savetxt(path, rows, fmt=["%.6f"] + ["%.15e"] * 6)


def write_gnss_fixes(path, gnss, keep, std_floor):
    """Write the kept GNSS fixes as KF-GINS's position file (7 columns).

    Parameters
    ----------
    path : path-like
    gnss : GnssData
        ``t``, ``lat``, ``lon`` (rad), ``h`` (m), ``std_pos_ned`` ((3,) or (n, 3), m).
    keep : ndarray of bool, shape (n,)
        Fixes outside the outages.
    std_floor : array_like, shape (3,)
        Our filter's floor of the N, E, D sigmas (``gnss.pos_std_min``).
    """
    n = len(gnss.t)
    std = np.maximum(np.broadcast_to(gnss.std_pos_ned, (n, 3)), std_floor)
    rows = np.column_stack([gnss.t, np.degrees(gnss.lat), np.degrees(gnss.lon), gnss.h, std])
    np.savetxt(path, rows[keep], fmt=["%.6f", "%.12f", "%.12f", "%.4f", "%.4f", "%.4f", "%.4f"])


def _white_psd(white, gm_std, gm_tau):
    """White-noise density (unit/sqrt(s)) of white noise plus a short Gauss-Markov.

    KF-GINS has no Gauss-Markov state of its own time constant: a term with a correlation
    time of seconds is folded into the white noise through its low-frequency density
    ``2 sigma^2 tau``.
    """
    return np.sqrt(np.square(white) + 2.0 * np.square(gm_std) * np.asarray(gm_tau))


def kf_gins_noise(p):
    """Our Turin IMU error model in KF-GINS's noise block and initial bias sigmas.

    The random-walk bias (rate ``rrw``) becomes a first-order Gauss-Markov bias of
    ``CORR_TIME_H`` whose driving noise equals it, ``sigma = rrw sqrt(T / 2)``; its initial
    sigma is our initial one (turn-on and Gauss-Markov parts); there are no scale factors.

    Parameters
    ----------
    p : Params
        The validated Turin parameters (``imu.*`` by name, SI units).

    Returns
    -------
    noise, init_std : dict
        KF-GINS's ``imunoise`` (deg/sqrt(h), m/s/sqrt(h), deg/h, mGal, ppm, h) and the
        ``initbgstd``, ``initbastd``, ``initsgstd``, ``initsastd`` entries.
    """
    v = {name: np.asarray(p[f"imu.{name}"], dtype=float) for name in (
        "gyro_arw", "accel_vrw", "gyro_rrw", "accel_rrw", "gyro_gm_std", "gyro_gm_tau",
        "accel_gm_std", "accel_gm_tau", "gyro_turn_on_std", "accel_turn_on_std")}
    half_t = np.sqrt(CORR_TIME_H * 3600.0 / 2.0)
    arw = _white_psd(v["gyro_arw"], v["gyro_gm_std"], v["gyro_gm_tau"])
    vrw = _white_psd(v["accel_vrw"], v["accel_gm_std"], v["accel_gm_tau"])
    noise = {"arw": _vec(arw * RAD2DEG * 60.0), "vrw": _vec(vrw * 60.0),
             "gbstd": _vec(v["gyro_rrw"] * half_t * RAD2DEG * 3600.0),
             "abstd": _vec(v["accel_rrw"] * half_t / MGAL),
             "gsstd": [0.0] * 3, "asstd": [0.0] * 3, "corrtime": CORR_TIME_H}
    bg0 = np.hypot(v["gyro_turn_on_std"], v["gyro_gm_std"])
    ba0 = np.hypot(v["accel_turn_on_std"], v["accel_gm_std"])
    init_std = {"initbgstd": _vec(bg0 * RAD2DEG * 3600.0), "initbastd": _vec(ba0 / MGAL),
                "initsgstd": [0.0] * 3, "initsastd": [0.0] * 3}
    return noise, init_std


def _vec(x):
    return [float(v) for v in np.ravel(x)]


def kf_gins_config(inp, imu_path, gnss_path, out_dir):
    """KF-GINS's YAML configuration for the Turin run, as a dict.

    The initial state is our run's: the synthesized truth at the first IMU stamp (where
    the IMU was made from) and the calibrated biases; its sigmas are ours, the attitude ones
    (roll, pitch, yaw) taken as KF-GINS's phi-angle sigmas.
    """
    p, truth = inp.params, inp.synth.truth
    lat, lon, h = truth.llh[0]
    noise, init_std = kf_gins_noise(p)
    return {
        "imupath": str(imu_path), "gnsspath": str(gnss_path), "outputpath": str(out_dir),
        "imudatalen": 7, "imudatarate": int(round(inp.imu.freq)),
        "starttime": inp.t0, "endtime": -1,
        "initpos": [float(np.degrees(lat)), float(np.degrees(lon)), float(h)],
        "initvel": _vec(truth.vel_n[0]), "initatt": _vec(np.degrees(truth.euler[0])),
        "initgyrbias": _vec(np.asarray(p["imu.gyro_bias"]) * RAD2DEG * 3600.0),
        "initaccbias": _vec(np.asarray(p["imu.accel_bias"]) / MGAL),
        "initgyrscale": [0.0] * 3, "initaccscale": [0.0] * 3,
        "initposstd": _vec(p["initial_state.pos_std"]),
        "initvelstd": _vec(p["initial_state.vel_std"]),
        "initattstd": _vec(np.degrees(p["initial_state.att_std"])),
        **init_std, "imunoise": noise, "antlever": _vec(p["gnss.lever_arm"])}


def write_inputs(inp, work):
    """Write KF-GINS's IMU, GNSS and configuration files under ``work``.

    Returns
    -------
    config_path, out_dir : Path
        The YAML to give the binary and the folder its outputs go to.
    """
    work = Path(work)
    out_dir = work / "kf_gins_out"
    out_dir.mkdir(parents=True, exist_ok=True)
    imu_path, gnss_path = work / "imu_increments.txt", work / "gnss_fixes.txt"
    write_imu_increments(imu_path, inp.imu)
    keep = ~inp.schedule.in_outage(inp.dataset.gnss.t, inp.t0)
    write_gnss_fixes(gnss_path, inp.dataset.gnss, keep, inp.params["gnss.pos_std_min"])
    config_path = work / "kf_gins.yaml"
    cfg = kf_gins_config(inp, imu_path, gnss_path, out_dir)
    config_path.write_text(yaml.safe_dump(cfg, sort_keys=False, default_flow_style=None))
    print(f"inputs in {work}: {len(inp.imu.t)} IMU samples, {int(keep.sum())} of "
          f"{keep.size} GNSS fixes (outages withheld)")
    return config_path, out_dir


# ----------------------------------------------------------------------------- timing
def our_run_command(out):
    """``ins-gnss-fusion run`` of the paper's experiment on Turin, into ``out``."""
    exe = os.path.join(os.path.dirname(sys.executable), "ins-gnss-fusion")
    return [exe, "run", "--outages", OUTAGES, "--out", str(out), "--force"]


def run_process(cmd, cwd):
    """Run one process (stdout discarded); exit with its stderr if it fails."""
    done = subprocess.run(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                          text=True)
    if done.returncode != 0:
        tail = "\n".join(done.stderr.strip().splitlines()[-5:])
        sys.exit(f"{' '.join(cmd)}: exit status {done.returncode}\n{tail}")


def wall_time(cmd, cwd):
    """Wall time (s) of one process, start to exit (:func:`run_process`)."""
    t = time.perf_counter()
    run_process(cmd, cwd)
    return time.perf_counter() - t


def time_alternately(kf_cmd, ours_cmd, repeat):
    """Time KF-GINS and our ``run``, one after the other, ``repeat`` times each.

    Returns
    -------
    kf, ours : ndarray, shape (repeat,)
        Wall times, s.
    """
    kf, ours = [], []
    for i in range(repeat):
        kf.append(wall_time(kf_cmd, ROOT))
        ours.append(wall_time(ours_cmd, ROOT))
        print(f"  repeat {i + 1}: KF-GINS {kf[-1]:6.2f} s   ours {ours[-1]:6.2f} s   "
              f"ours / KF-GINS {ours[-1] / kf[-1]:5.2f}")
    return np.array(kf), np.array(ours)


def print_timing(kf, ours, out_dir, duration):
    """The medians, the ratio and KF-GINS's output size."""
    size = sum(f.stat().st_size for f in Path(out_dir).iterdir() if f.is_file())
    print(f"  median: KF-GINS {np.median(kf):.2f} s ({duration / np.median(kf):.0f}x real "
          f"time), ours {np.median(ours):.2f} s ({duration / np.median(ours):.0f}x)")
    print(f"  ratio ours / KF-GINS: median {np.median(ours / kf):.2f} "
          f"(per repeat {', '.join(f'{r:.2f}' for r in ours / kf)}); "
          f"target of the issue <= 0.5")
    print(f"  KF-GINS output: {size / 1e6:.0f} MB in {len(list(Path(out_dir).iterdir()))} "
          f"files (navigation, IMU errors, sigmas at every IMU step)")


# ----------------------------------------------------------------------------- check
def read_kf_gins_nav(path):
    """KF-GINS's navigation result: times (s, (n,)) and llh (rad, rad, m; (n, 3))."""
    data = np.loadtxt(path, usecols=(1, 2, 3, 4))
    return data[:, 0], np.column_stack([np.radians(data[:, 1]), np.radians(data[:, 2]),
                                        data[:, 3]])


def read_our_solution(path):
    """Our solution.csv: times (s), llh (rad, rad, m) and the ``gnss_on`` flags."""
    with open(path, encoding="utf-8") as fh:
        names = fh.readline().strip().split(",")
    cols = [names.index(c) for c in ("t", "lat", "lon", "h", "gnss_on")]
    data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=cols)
    return data[:, 0], data[:, 1:4], data[:, 4] > 0.5


def horizontal(llh, llh_ref):
    """Horizontal distance (m) between two (n, 3) llh arrays."""
    from ins_gnss_fusion.core.earth import llh_delta_to_ned
    d = llh_delta_to_ned(np.atleast_2d(llh), np.atleast_2d(llh_ref))
    return np.hypot(d[:, 0], d[:, 1])


def at_times(t_src, values, t, rate=200.0):
    """Rows of ``values`` at times ``t``, matched on the ``rate`` grid (else NaN)."""
    k_src = np.rint(t_src * rate).astype(np.int64)
    k = np.rint(np.asarray(t) * rate).astype(np.int64)
    i = np.clip(np.searchsorted(k_src, k), 0, len(k_src) - 1)
    out = values[i].astype(float)
    out[k_src[i] != k] = np.nan
    return out


def _rms(x):
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def position_only_run(work):
    """Our ``run`` with the GNSS velocity off, as KF-GINS (one more, untimed).

    Returns
    -------
    Path
        Its solution.csv.
    """
    from ins_gnss_fusion import config
    params = config.write_params_file(Path(work) / "position_only.yaml",
                                      {"gnss.use_velocity": False})
    out = Path(work) / "ours_position_only"
    run_process(our_run_command(out) + ["--params", str(params)], ROOT)
    return out / "solution.csv"


def print_agreement(inp, kf_nav_path, solution_path, position_only_path):
    """KF-GINS vs ours vs the reference, horizontally, with GNSS on and at outage ends.

    "ours" is the solution.csv of the timed ``run`` (GNSS position and velocity);
    "pos-only" is the same with the GNSS velocity off, the like-for-like comparison.
    """
    ref = inp.dataset.ref
    t_us, llh_us, on = read_our_solution(solution_path)
    sols = {"KF-GINS": read_kf_gins_nav(kf_nav_path), "ours": (t_us, llh_us),
            "pos-only": read_our_solution(position_only_path)[:2],
            "ref": (ref.t, np.column_stack([ref.lat, ref.lon, ref.h]))}
    print("sanity check, horizontal position difference (m); ours = the timed run (GNSS "
          "position and velocity), pos-only = our filter with GNSS position only:")
    t_on = t_us[on]
    t_on_ref = ref.t[at_times(t_us, on.astype(float), ref.t) > 0.5]
    for a, b in (("KF-GINS", "ours"), ("KF-GINS", "pos-only"), ("KF-GINS", "ref"),
                 ("ours", "ref"), ("pos-only", "ref")):
        t = t_on_ref if b == "ref" else t_on
        d = horizontal(at_times(*sols[a], t), at_times(*sols[b], t))
        print(f"  GNSS on, {a + ' vs ' + b:<20} RMS {_rms(d):6.2f} over {t.size} epochs")
    _print_outage_ends(inp, sols)


def _print_outage_ends(inp, sols):
    """The differences at the last instant of each outage (no fix used after it yet)."""
    _, ends = inp.schedule.absolute(inp.t0)
    at_end = {name: at_times(t, llh, ends) for name, (t, llh) in sols.items()}
    pairs = (("KF-GINS", "ours"), ("KF-GINS", "pos-only"), ("KF-GINS", "ref"),
             ("ours", "ref"), ("pos-only", "ref"))
    diffs = [horizontal(at_end[a], at_end[b]) for a, b in pairs]
    print("  at the end of each 60 s outage:")
    print("    outage end   " + "".join(f"{a + '-' + b:>18}" for a, b in pairs))
    for i, end in enumerate(ends):
        print(f"    t0 + {end - inp.t0:5.0f} s " + "".join(f"{d[i]:18.2f}" for d in diffs))
    print("    RMS          " + "".join(f"{_rms(d):18.2f}" for d in diffs))


# ----------------------------------------------------------------------------- main
def parse_args(argv=None):
    """The command line (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kf-gins", required=True, type=Path, help="the built KF-GINS binary")
    ap.add_argument("--repeat", type=int, default=2, help="timed runs of each (default 2)")
    ap.add_argument("--work", type=Path, default=None,
                    help="scratch folder for inputs and outputs (default: a temporary one)")
    return ap.parse_args(argv)


def bench(args, work):
    """Write the inputs, time both processes alternately, check the agreement."""
    inp = load_input()
    config_path, out_dir = write_inputs(inp, work)
    ours_out = Path(work) / "ours"
    kf_cmd = [str(args.kf_gins.resolve()), str(config_path)]
    ours_cmd = our_run_command(ours_out)
    duration = float(inp.imu.t[-1] - inp.imu.t[0])
    print(f"whole Turin drive ({duration:.0f} s, {inp.imu.freq:.0f} Hz IMU, "
          f"{len(inp.schedule)} outages), wall time per process, {args.repeat} alternating "
          f"runs each:")
    kf, ours = time_alternately(kf_cmd, ours_cmd, args.repeat)
    print_timing(kf, ours, out_dir, duration)
    print_agreement(inp, out_dir / NAV_FILE, ours_out / "solution.csv",
                    position_only_run(work))


def main(argv=None):
    args = parse_args(argv)
    os.chdir(ROOT)
    if args.work is not None:
        args.work.mkdir(parents=True, exist_ok=True)
        bench(args, args.work.resolve())
        return
    with tempfile.TemporaryDirectory(prefix="kf_gins_bench_") as work:
        bench(args, Path(work))


if __name__ == "__main__":
    main()
