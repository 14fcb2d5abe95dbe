"""The walk of bags/walk_0827 republished live at 1x, scored against its own fixes.

Usage: ``.venv/bin/python bench/live_walk.py [--runs 10] [--yaw 0 [90 ...]] [--parallel 2] [--calibrate-live]``

Issue 25's targets on a live graph, as a robotics engineer would set it up:

- the recording is converted and calibrated by the product's commands (``convert``, then
  ``calibrate`` of that bag: its parameters file, as written, is the node's; with ``--yaw``
  the CSV's accelerometer and gyro axes are first turned about z by that angle, and
  calibrated as such: no mount is given to the node);
- two driver processes publish it at 1x, best effort (``qos_profile_sensor_data``): the IMU
  on ``/imu/data_raw`` (``imu_link``, FLU, at the recording's own rate, 6-9 ms), the
  NavSatFix on ``/fix`` and the TwistWithCovarianceStamped on ``/fix_velocity`` at the
  receiver's 4 Hz; each message stamped on publish: the recording's time mapped to now plus a
  seeded uniform jitter of 0-5 ms. The GNSS driver withholds fixes and velocities inside
  ``config/outages_walk.yaml`` (one 15 s gap);
- ``fusion_node`` started as the README says (``--params-file`` and three remaps);
- this process records ``odometry/filtered``, ``fix/filtered`` and ``diagnostics`` with the
  package's recorder (subscriptions in this process), and scores the solution, its stamps
  mapped back, against the recording's fixes with the package's functions (the antenna lever
  arm applied, as ``replay`` scores): the GNSS-on horizontal RMS, the horizontal error at the
  gap's last withheld fix, the share of fix stamps at which the horizontal error exceeds 3x
  the output's own horizontal sigma (``hypot`` of its N and E sigmas; in brackets with the
  fix's stated sigma added, the reference's own error), and the share of the
  node's diagnostics reports at each level while running (as ``replay`` counts them).

Each run has its own ``ROS_DOMAIN_ID`` (``--domain``, then one more per run). Writes
``report.md``, ``runs.json`` and ``live_walk.png`` into ``--out`` (results/, not tracked).
Not part of the tests.
"""
import argparse
import json
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

WALK = ROOT / "bags" / "walk_0827"
CONFIG = ROOT / "config"
OUTAGES = CONFIG / "outages_walk.yaml"
IMU_TOPIC, FIX_TOPIC, VEL_TOPIC = "/imu/data_raw", "/fix", "/fix_velocity"
RECORDED = ("/odometry/filtered", "/fix/filtered", "/diagnostics")
JITTER_S = 0.005
#: the targets of issue 25
TARGET_RMS_M, TARGET_DRIFT_M, TARGET_WRONG, TARGET_OK = 0.08, 2.0, 0.01, 0.90


# --------------------------------------------------------------------------------------
# The recording: converted and calibrated per yaw, once
# --------------------------------------------------------------------------------------

#: the seed of the jitter on the recording that --calibrate-live calibrates
CALIBRATION_SEED = 1000


def _walk_csv(yaw_deg, path, jitter=False):
    """The walk's IMU CSV, its axes turned about z by yaw_deg, its stamps jittered or not.

    The sensor turned by +yaw about its z axis measures ``R_z(yaw)^T v``; ``jitter``: the
    stamps plus a uniform 0-JITTER_S (seed CALIBRATION_SEED), as a recording of the live
    drivers' topics has them.
    """
    data = np.loadtxt(WALK / "imu_1730_sf.csv", delimiter=",")
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    rot_t = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    for cols in ((1, 2, 3), (4, 5, 6)):
        data[:, cols] = data[:, cols] @ rot_t.T
    if jitter:
        data[:, 0] += np.random.default_rng(CALIBRATION_SEED).uniform(0.0, JITTER_S,
                                                                      len(data))
    np.savetxt(path, data, fmt="%.7f", delimiter=",")
    return path


def _convert(csv, bag, yaw_deg):
    from ins_gnss_fusion import cli
    if cli.main(["convert", "--pos", str(WALK / "gnss_1730_sf.pos"), "--imu-csv", str(csv),
                 "--imu-columns", str(CONFIG / "walk_0827_imu_columns.yaml"),
                 "--out", str(bag), "--force"]) != 0:
        raise SystemExit(f"convert failed for yaw {yaw_deg:g}")


def prepare(work, yaw_deg, log, live=False):
    """(bag, params file) of the walk turned by ``yaw_deg``: ``convert``, ``calibrate``.

    ``live``: calibrate a recording of the live topics (the IMU stamps jittered as the
    drivers stamp them) rather than the bag itself; the bag played stays the recording's.
    """
    from ins_gnss_fusion import cli
    d = work / (f"yaw{yaw_deg:g}" + ("_live" if live else ""))
    bag, params = d / "bag", d / "params.yaml"
    if bag.is_dir() and params.is_file():
        return bag, params
    d.mkdir(parents=True, exist_ok=True)
    csv = WALK / "imu_1730_sf.csv" if yaw_deg == 0 else _walk_csv(yaw_deg, d / "imu.csv")
    log(f"yaw {yaw_deg:g} deg: convert and calibrate into {d}")
    _convert(csv, bag, yaw_deg)
    calibrated = bag
    if live:
        calibrated = d / "recorded"
        _convert(_walk_csv(yaw_deg, d / "imu_recorded.csv", jitter=True), calibrated, yaw_deg)
    if cli.main(["calibrate", str(calibrated), "--out", str(params)]) != 0:
        raise SystemExit(f"calibrate failed for yaw {yaw_deg:g}")
    return bag, params


def recording_times(bag):
    """(t0_ns, t_first_imu): the recording's first stamp on any topic (ns), first IMU (s)."""
    from ins_gnss_fusion.data.bag_read import read_bag_arrays
    arrays = read_bag_arrays(bag)
    t0 = min(arrays["imu"]["t"][0], arrays["gnss"]["t"][0], arrays["gnss"]["vel_t"][0])
    return int(round(t0 * 1e9)), float(arrays["imu"]["t"][0]), arrays


# --------------------------------------------------------------------------------------
# A driver process: one sensor of the recording at 1x, stamped on publish
# --------------------------------------------------------------------------------------

def _driver_messages(bag, kind, t_first_imu):
    """(topic, message, recording stamp ns) of one driver, in order; outages withheld."""
    from geometry_msgs.msg import TwistWithCovarianceStamped
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Imu, NavSatFix
    from ins_gnss_fusion.data.bag_read import iter_bag
    from ins_gnss_fusion.data.outages import load_outages
    source = {"/imu/data": (IMU_TOPIC, Imu), "/gnss/fix_raw": (FIX_TOPIC, NavSatFix),
              "/gnss/vel_raw": (VEL_TOPIC, TwistWithCovarianceStamped)}
    wanted = ["/imu/data"] if kind == "imu" else ["/gnss/fix_raw", "/gnss/vel_raw"]
    schedule = load_outages(OUTAGES)
    out = []
    for topic, _, _, data in iter_bag(bag, topics=wanted):
        name, cls = source[topic]
        msg = deserialize_message(data, cls)
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if kind == "gnss" and schedule.in_outage(np.array([ns * 1e-9]), t_first_imu)[0]:
            continue
        if kind == "imu":
            msg.header.frame_id = "imu_link"
        out.append((name, msg, ns))
    out.sort(key=lambda m: m[2])
    return out


def _wait_for_readers(node, pubs, timeout=30.0):
    """Spin until every publisher has a subscription (the node), at most ``timeout`` s."""
    import rclpy
    deadline = time.monotonic() + timeout
    while (min(p.get_subscription_count() for p in pubs) < 1
           and time.monotonic() < deadline):
        rclpy.spin_once(node, timeout_sec=0.05)


def _publish_at_stamps(msgs, pubs, shift_ns, jitter_ns):
    """Each message when the wall clock reaches its stamp; the lateness of each (s)."""
    late = np.zeros(len(msgs))
    for k, ((name, msg, ns), dj) in enumerate(zip(msgs, jitter_ns)):
        stamp = ns + shift_ns + int(dj)
        while True:
            wait = (stamp - time.time_ns()) * 1e-9
            if wait <= 0:
                break
            time.sleep(min(wait, 0.05))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        pubs[name].publish(msg)
        late[k] = (time.time_ns() - stamp) * 1e-9
    return late


def run_driver(args):
    """``--role driver``: publish one sensor of ``args.bag`` at 1x.

    Says ``ready`` on stdout once its messages are loaded and the node reads them, then
    reads the wall time (ns) of the recording's first stamp from stdin; at the end prints
    its lateness (publish time less stamp) as JSON.
    """
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    msgs = _driver_messages(Path(args.bag), args.kind, args.t_first_imu)
    rng = np.random.default_rng([args.seed, 0 if args.kind == "imu" else 1])
    jitter = rng.uniform(0.0, JITTER_S * 1e9, len(msgs)).astype(np.int64)
    rclpy.init()
    node = rclpy.create_node(f"{args.kind}_driver")
    kinds = {name: type(m) for name, m, _ in msgs}
    pubs = {name: node.create_publisher(cls, name, qos_profile_sensor_data)
            for name, cls in kinds.items()}
    try:
        t = time.monotonic()
        _wait_for_readers(node, pubs.values())
        print(f"{len(msgs)} messages loaded; the node's subscriptions matched in "
              f"{time.monotonic() - t:.1f} s", file=sys.stderr, flush=True)
        print("ready", flush=True)
        start_ns = int(sys.stdin.readline())
        late = _publish_at_stamps(msgs, pubs, start_ns - args.t0_ns, jitter)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps({"kind": args.kind, "sent": len(msgs),
                      "late_p50_ms": 1e3 * float(np.median(late)),
                      "late_p99_ms": 1e3 * float(np.percentile(late, 99)),
                      "late_max_ms": 1e3 * float(late.max())}), flush=True)
    return 0


# --------------------------------------------------------------------------------------
# One run: the node, two drivers, the recorder here, the scores
# --------------------------------------------------------------------------------------

def _start_node(params, log_path):
    exe = Path(sys.executable).with_name("fusion_node")
    argv = [str(exe) if exe.exists() else "fusion_node", "--ros-args", "--params-file",
            str(params), "-r", f"imu/data:={IMU_TOPIC}", "-r", f"gnss/fix:={FIX_TOPIC}",
            "-r", f"gnss/vel:={VEL_TOPIC}"]
    return subprocess.Popen(argv, stdout=log_path.open("w"), stderr=subprocess.STDOUT)


def _start_drivers(args, t0_ns, t_first_imu, out):
    """The two driver processes, each once it says it is ready."""
    procs = []
    for kind in ("imu", "gnss"):
        argv = [sys.executable, __file__, "--role", "driver", "--kind", kind,
                "--bag", args.bag, "--seed", str(args.seed), "--t0-ns", str(t0_ns),
                "--t-first-imu", repr(t_first_imu)]
        procs.append(subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=(out / f"{kind}_driver.log").open("w"),
                                      text=True))
    for p in procs:
        if p.stdout.readline().strip() != "ready":
            raise RuntimeError("a driver did not start")
    return procs


def _go(drivers):
    """Tell the drivers the wall time of the recording's first stamp: 1 s from now."""
    start_ns = time.time_ns() + 1_000_000_000
    for p in drivers:
        p.stdin.write(f"{start_ns}\n")
        p.stdin.flush()
    return start_ns


def _stop(proc, timeout=10.0):
    """SIGINT, then SIGKILL after ``timeout`` s; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def record_live(args, out, t0_ns, t_first_imu):
    """Node and drivers running, the outputs recorded here; returns the drivers' shift (ns)."""
    import rclpy
    from ins_gnss_fusion.ros.bag_recorder import BagRecorder
    from ins_gnss_fusion.ros.runner import make_executor
    from rclpy.parameter import Parameter
    t_start = time.monotonic()

    def stage(what):
        with (out / "stages.log").open("a") as f:
            f.write(f"{time.monotonic() - t_start:7.1f} s  {what}\n")
    node = _start_node(Path(args.params), out / "fusion_node.log")
    drivers = []
    rclpy.init()
    rec = BagRecorder(parameter_overrides=[
        Parameter("output", value=str(out / "outputs")),
        Parameter("topics", value=list(RECORDED)), Parameter("force", value=True)])
    executor = make_executor(rec.context)
    executor.add_node(rec)
    try:
        deadline = time.monotonic() + 60.0
        while rec.count_subscribers(IMU_TOPIC) < 1 or rec.discover():
            if time.monotonic() > deadline or node.poll() is not None:
                raise RuntimeError(f"the node did not come up; see {out / 'fusion_node.log'}")
            executor.spin_once(timeout_sec=0.1)
        stage("the node's subscriptions and outputs seen")
        drivers = _start_drivers(args, t0_ns, t_first_imu, out)
        stage("drivers ready")
        start_ns = _go(drivers)
        ended = {}

        def finished():
            if all(p.poll() is not None for p in drivers):
                ended.setdefault("t", time.monotonic())
            return "t" in ended and time.monotonic() - ended["t"] > 3.0
        rec.run(executor, should_stop=finished)
        stage("drivers done")
        lateness = [json.loads(p.stdout.read().strip().splitlines()[-1]) for p in drivers]
    finally:
        for p in drivers:
            _stop(p)
        _stop(node)
        executor.shutdown()
        rec.destroy_node()
        rclpy.try_shutdown()
    return start_ns - t0_ns, lateness


def _diagnostics(out_bag, arrays):
    """The node's reports by level while running and the non-OK messages (replay's count)."""
    from ins_gnss_fusion.ros.graph import _counts
    counts = _counts(out_bag, arrays)
    return {k: counts[k] for k in ("diagnostics_levels", "diagnostics_messages",
                                   "diagnostics_initializing", "imu_node", "fix_node")}


def score(out_bag, arrays, params, shift_ns, t_first_imu):
    """The run's figures against the recording's fixes, and the series for the figure."""
    from ins_gnss_fusion import config
    from ins_gnss_fusion.analysis.gnss_metrics import outage_windows, position_residuals
    from ins_gnss_fusion.app.bag_run import bag_metrics, gnss_on_rows
    from ins_gnss_fusion.data.bag_solution import odometry_bag_to_solution
    from ins_gnss_fusion.data.outages import load_outages
    sol = odometry_bag_to_solution(out_bag)
    if len(sol["t"]) < 2:
        return {"rows": int(len(sol["t"]))}, None
    sol["t"] = sol["t"] - shift_ns * 1e-9
    schedule = load_outages(OUTAGES)
    fix_t = np.asarray(arrays["gnss"]["t"], dtype=float)
    sol["gnss_on"] = gnss_on_rows(sol["t"], fix_t[~schedule.in_outage(fix_t, t_first_imu)],
                                  schedule, t_first_imu)
    lever = config.validate(config.load_params_file(params)).gnss.lever_arm_b
    metrics = bag_metrics(sol, arrays, schedule, t_first_imu, lever)
    res = position_residuals(sol, arrays["gnss"], lever, outage_windows(schedule, t_first_imu))
    sel = res["ok"] & res["covered"]
    err = np.hypot(res["ned"][sel, 0], res["ned"][sel, 1])
    sigma = np.hypot(res["sol_std"][sel, 0], res["sol_std"][sel, 1])
    # the fix is a reference with its own error: its stated sigma beside the output's
    with_fix = np.hypot(sigma, np.hypot(res["std"][sel, 0], res["std"][sel, 1]))
    drift = metrics["outage_drift"]["outages"][0]
    fig = {"rows": int(len(sol["t"])),
           "gnss_on_rms_m": metrics["position_residuals"]["horizontal_rms_m"],
           "gap_end_m": drift["last_horizontal_m"],
           "gap_end_sigma_m": drift["sol_sigma_horizontal_last_m"],
           "wrong_share": float(np.mean(err > 3.0 * sigma)),
           "wrong_share_with_fix_sigma": float(np.mean(err > 3.0 * with_fix)),
           "n_scored": int(err.size),
           "max_error_m": float(err.max())}
    series = {"t": res["t"][sel] - t_first_imu, "error": err, "sigma": sigma}
    return fig, series


def run_one(args):
    """``--role run``: one live run; its figures as a JSON line on stdout."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0_ns, t_first_imu, arrays = recording_times(Path(args.bag))
    shift_ns, lateness = record_live(args, out, t0_ns, t_first_imu)
    fig, series = score(out / "outputs", arrays, args.params, shift_ns, t_first_imu)
    fig["diagnostics"] = _diagnostics(out / "outputs", arrays)
    fig["drivers"] = lateness
    if series is not None:
        np.savez(out / "series.npz", **series)
    (out / "figures.json").write_text(json.dumps(fig, indent=1))
    print(json.dumps(fig))
    return 0


# --------------------------------------------------------------------------------------
# The bench: runs in parallel, the table, the report and the figure
# --------------------------------------------------------------------------------------

def _launch(job, out, domain):
    """One run as a child process on its own domain; its figures (or the failure)."""
    yaw, seed, bag, params = job
    d = out / f"yaw{yaw:g}_seed{seed}"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    argv = [sys.executable, __file__, "--role", "run", "--bag", str(bag), "--params",
            str(params), "--seed", str(seed), "--out", str(d)]
    t = time.monotonic()
    proc = subprocess.run(argv, env=env, capture_output=True, text=True)
    lines = proc.stdout.strip().splitlines()
    try:
        fig = json.loads(lines[-1])
    except (IndexError, json.JSONDecodeError):
        fig = {"failed": (proc.stderr.strip().splitlines() or ["no output"])[-1]}
    fig.update(yaw=yaw, seed=seed, domain=domain, dir=str(d), wall_s=time.monotonic() - t)
    return fig


def _levels(fig):
    lv = fig.get("diagnostics", {}).get("diagnostics_levels", {})
    n = sum(lv.values())
    return {k: lv.get(k, 0) / n if n else float("nan") for k in ("OK", "WARN", "ERROR")}, n


def _meets(fig):
    if "gnss_on_rms_m" not in fig:
        return False
    return (fig["gnss_on_rms_m"] <= TARGET_RMS_M and fig["gap_end_m"] <= TARGET_DRIFT_M
            and fig["wrong_share"] <= TARGET_WRONG)


def table(figs):
    """The markdown table of the runs, one row each."""
    rows = ["| yaw, deg | seed | GNSS-on RMS, m | gap end, m (1 sigma) | error > 3 sigma "
            "(with the fix's sigma) | diagnostics OK / WARN / ERROR | targets |",
            "|---|---|---|---|---|---|---|"]
    for f in figs:
        if "gnss_on_rms_m" not in f:
            rows.append(f"| {f['yaw']:g} | {f['seed']} | failed: {f.get('failed', '?')} "
                        "| | | | no |")
            continue
        lv, n = _levels(f)
        rows.append(f"| {f['yaw']:g} | {f['seed']} | {f['gnss_on_rms_m']:.3f} | "
                    f"{f['gap_end_m']:.2f} ({f['gap_end_sigma_m']:.2f}) | "
                    f"{100 * f['wrong_share']:.1f} % "
                    f"({100 * f['wrong_share_with_fix_sigma']:.1f} %) | {100 * lv['OK']:.0f} / "
                    f"{100 * lv['WARN']:.0f} / {100 * lv['ERROR']:.0f} % of {n} | "
                    f"{'met' if _meets(f) else 'missed'} |")
    return "\n".join(rows)


def _messages(figs):
    """The non-OK diagnostics messages over all runs, with their counts."""
    total = {}
    for f in figs:
        for msg, n in f.get("diagnostics", {}).get("diagnostics_messages", {}).items():
            total[msg] = total.get(msg, 0) + n
    return sorted(total.items(), key=lambda m: -m[1])


def plot(figs, path):
    """Horizontal error and 3 sigma against time, one panel per run."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ins_gnss_fusion.data.outages import load_outages
    start, end = load_outages(OUTAGES).absolute(0.0)
    cols = min(4, len(figs))
    rows = -(-len(figs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.6 * rows), squeeze=False,
                             sharex=True)
    for ax, f in zip(axes.flat, figs):
        ax.set_title(f"yaw {f['yaw']:g} deg, seed {f['seed']}", fontsize=9)
        npz = Path(f["dir"]) / "series.npz"
        if npz.is_file():
            s = np.load(npz)
            ax.semilogy(s["t"], np.maximum(s["error"], 1e-4), lw=0.8, label="error")
            ax.semilogy(s["t"], 3 * s["sigma"], lw=0.8, label="3 sigma")
        for a, b in zip(start, end):
            ax.axvspan(a, b, color="0.85")
        ax.grid(True, which="both", lw=0.3)
    for ax in axes.flat[len(figs):]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("s from the first IMU sample")
    for ax in axes[:, 0]:
        ax.set_ylabel("horizontal, m")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(out, figs, command):
    """report.md: the command, the table, the targets, the diagnostics messages."""
    ok = [_levels(f)[0]["OK"] for f in figs if "gnss_on_rms_m" in f]
    lines = ["# The walk live at 1x (bench/live_walk.py)", "", f"`{command}`", "",
             table(figs), "",
             f"Targets (issue 25): GNSS-on RMS <= {TARGET_RMS_M} m, gap end <= "
             f"{TARGET_DRIFT_M} m, error > 3 sigma at <= {100 * TARGET_WRONG:g} % of the fix "
             f"stamps, diagnostics OK >= {100 * TARGET_OK:g} % of a healthy run's reports.",
             f"Runs meeting the first three: {sum(map(_meets, figs))} of {len(figs)}; "
             f"diagnostics OK share {min(ok, default=float('nan')):.2f}-"
             f"{max(ok, default=float('nan')):.2f}.", "", "Non-OK diagnostics messages:", ""]
    lines += [f"- {n} x {msg}" for msg, n in _messages(figs)] or ["- none"]
    lines += ["", "![error and 3 sigma](live_walk.png)", ""]
    (out / "report.md").write_text("\n".join(lines))


def run_bench(args):
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "python bench/live_walk.py " + " ".join(sys.argv[1:])
    prepared = {yaw: prepare(out / "work", yaw, print, args.calibrate_live) for yaw in args.yaw}
    jobs = [(yaw, seed, *prepared[yaw]) for yaw in args.yaw for seed in range(args.runs)]
    print(f"{len(jobs)} live runs of {Path(WALK).name} (135 s each), {args.parallel} at once, "
          f"domains {args.domain}-{args.domain + len(jobs) - 1}", flush=True)
    figs = []
    with ThreadPoolExecutor(max_workers=args.parallel) as pool:
        futures = [pool.submit(_launch, job, out, args.domain + i) for i, job in enumerate(jobs)]
        for fut in futures:
            f = fut.result()
            figs.append(f)
            if "gnss_on_rms_m" in f:
                print(f"yaw {f['yaw']:g} seed {f['seed']}: RMS {f['gnss_on_rms_m']:.3f} m, gap "
                      f"end {f['gap_end_m']:.2f} m, >3 sigma {100 * f['wrong_share']:.1f} %, "
                      f"OK {100 * _levels(f)[0]['OK']:.0f} % ({f['wall_s']:.0f} s)", flush=True)
            else:
                print(f"yaw {f['yaw']:g} seed {f['seed']}: failed: {f['failed']}", flush=True)
    print(table(figs))
    (out / "runs.json").write_text(json.dumps(figs, indent=1))
    plot(figs, out / "live_walk.png")
    write_report(out, figs, command)
    print(f"wrote {out / 'report.md'}, {out / 'live_walk.png'}")
    return 0 if all(map(_meets, figs)) else 1


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10, help="runs per yaw, seeds 0..N-1")
    ap.add_argument("--yaw", type=float, nargs="+", default=[0.0],
                    help="IMU turned about z, deg (no mount given to the node)")
    ap.add_argument("--parallel", type=int, default=2)
    ap.add_argument("--domain", type=int, default=150, help="ROS_DOMAIN_ID of the first run")
    ap.add_argument("--out", default=str(ROOT / "results" / "live_walk"))
    ap.add_argument("--calibrate-live", action="store_true",
                    help="calibrate a recording of the live topics (the IMU stamps jittered "
                    "as the drivers stamp them: calibrate measures imu.stamp_jitter) instead "
                    "of the bag")
    # the child processes (not for the user)
    ap.add_argument("--role", choices=("bench", "run", "driver"), default="bench",
                    help=argparse.SUPPRESS)
    for name, kind in (("--kind", str), ("--bag", str), ("--params", str), ("--seed", int),
                       ("--t0-ns", int), ("--start-ns", int), ("--t-first-imu", float)):
        ap.add_argument(name, type=kind, help=argparse.SUPPRESS)
    args = ap.parse_args()
    return {"bench": run_bench, "run": run_one, "driver": run_driver}[args.role](args)


if __name__ == "__main__":
    sys.exit(main())
