"""The fusion node under load (a 1,000 Hz IMU in real time) and in a soak (the Turin bag looped
for an hour of bag time): callback cost, CPU, resident memory, messages in and out.

Usage: ``.venv/bin/python bench/soak.py [--part load|soak|both] [--load-seconds 600]
[--soak-bag-seconds 3600] [--loop processes|player] [--bag BAG] [--out /tmp/soak]``

1. Load (``--part load``, ``--load-seconds`` of wall time, default 600): the node, in a process
   of its own (this script with ``--serve-node``: a ``FusionNode`` on the
   SingleThreadedExecutor, as ``fusion_node`` ran it before it took the EventsExecutor, with
   ``FusionNode.latency_log`` set),
   is fed a seeded synthetic drive synthesized at 1,000 Hz (rest, then 8 m/s with slow
   S-bends; Ekinox errors through ``ins_gnss_fusion.data.synth.synthesize_imu``) and 5 Hz GNSS
   fix + velocity of the antenna from the same truth (test/synthetic_drive.py's messages and
   noise), published in real time by a thread of this process on the node's default input
   QoS (best effort, depth ``queue_time`` x 1000 = 1000), the node at its defaults otherwise
   (``sort_window`` 0, ``output_rate`` 50 Hz). Printed: the per-IMU-message callback time
   (``latency_log``: from the entry of the ``imu/data`` handler to the end of its publishing;
   not the executor's wake nor DDS) p50/p99/max; the node process's CPU time over the wall
   time of the run (all its threads, from /proc/<pid>/stat; the executor thread and the
   other (DDS, rclpy) threads separately); IMU, fixes and velocities sent / received by the
   node / accepted by its filter, dropped (sent - received) and the IMU samples the node
   counts as missing in stamp gaps; the diagnostics levels over the run (they must stay OK)
   and the error of ``fix/filtered`` against the truth (the filter must track the drive);
   the publisher's lateness against its 1 kHz schedule (the machine's 2 cores are shared).
2. Soak (``--part soak``, ``--soak-bag-seconds`` of bag time, default 3600): the whole Turin
   bag (``--bag``, default ``bags/turin_bag``, converted first when missing) played as many
   whole passes as make that much bag time, by ``bag_player`` in its fastest lossless mode
   (``rate max``, paced on the node's ``odometry/filtered`` as ``ins-gnss-fusion replay
   --rate max`` does) into ``fusion_node`` (its own process, the replay's parameters:
   initial state from the truth, ``sort_window`` 5 s, reliable inputs, 10 Hz output; no
   outage injector, no outages: the player's GNSS topics go straight to the node). The
   passes are made by one player process per pass (``--loop processes``, the default), each
   started once the node has processed its sort window (idle for twice the window, about
   11 s), or by the player's own ``loop`` option (``--loop player``; the player is stopped
   after its last pass's "done" line, and how many messages of one more pass it sent by
   then is not known). Each pass is paced on the node's progress in that pass
   (``bag_player`` ignores progress stamps ahead of what the pass has published, so the
   previous pass's tail does not unpace it); unpaced, the node would take its IMU in
   batches and the GNSS a message per wake, the GNSS would run more than the IMU history
   ahead and be refused (as measured with ``--loop player`` before the player paced every
   pass: the second pass at 1.9x real time, 99 % of its fixes refused "ahead of the IMU by
   more than the history"; ``test_bags.py::test_every_pass_of_a_loop_is_paced_on_the_consumer``
   now checks it).
   The node's resident memory (VmRSS of /proc/<pid>/status) is
   sampled every 10 s of wall time; printed: RSS at the start, after the first minute and at
   the end, the growth after the first minute (target: under 20 MB), the passes, messages the
   player sent vs what the node received and accepted (its diagnostics) vs outputs published
   and received here, the error of ``fix/filtered`` against the bag's truth for each pass,
   the processes' CPU. The samples go to ``OUT/soak_rss.csv`` and ``OUT/soak_rss.png``.

Every DDS process keeps discovery on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) on
this run's own ROS_DOMAIN_ID, and this run's topics are under a namespace of its own. Not
part of the pass/fail test suite: figures, no verdict.
"""
import argparse
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from array import array
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "test"))      # the synthetic drive helpers

from bench.replay import turin_bag  # noqa: E402  (the Turin bag, converted when missing)

LOAD_RATE = 1000.0           # Hz of the IMU in the load part
GNSS_RATE = 5.0              # Hz of the fixes and velocities
SAMPLE_PERIOD = 10.0         # s of wall time between two memory samples
TICK = os.sysconf("SC_CLK_TCK")


# ---------------------------------------------------------------------------------- /proc
def proc_cpu(pid, tid=None):
    """CPU seconds (user + system) of a process, or of one of its threads."""
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    try:
        with open(path, "rb") as fh:
            fields = fh.read().rsplit(b")", 1)[1].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) / TICK


def thread_cpu(pid):
    """{tid: CPU seconds} of every thread of ``pid``."""
    out = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        c = proc_cpu(pid, tid)
        if math.isfinite(c):
            out[int(tid)] = c
    return out


def rss_mb(pid):
    """Resident memory of ``pid`` (VmRSS, MB = 2**20 bytes), nan when it is gone."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def load_average():
    try:
        return open("/proc/loadavg").read().split()[0]
    except OSError:
        return "?"


# ---------------------------------------------------------------------------------- watching
class Watch:
    """A node of this process in the run's namespace: the fusion node's diagnostics (levels,
    the latest values), its ``odometry/filtered`` (counted) and ``fix/filtered`` (kept, to
    score against the truth)."""

    def __init__(self, ns):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import NavSatFix
        self.node = rclpy.create_node("soak_watch", namespace=ns)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        q = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE)
        self.kv = {}
        self.levels = [0, 0, 0, 0]       # OK, WARN, ERROR, STALE reports
        self.not_ok = {}                 # message -> reports
        self.reports = 0
        self.last_report = -math.inf     # monotonic time of the latest report
        self.odometry = 0
        self.fixes = array("d")          # t, lat, lon, h (rad, m) ... flat
        self.node.create_subscription(DiagnosticArray, "diagnostics", self._on_diag, q)
        self.sub_odom = self.node.create_subscription(Odometry, "odometry/filtered",
                                                      self._on_odom, q)
        self.node.create_subscription(NavSatFix, "fix/filtered", self._on_fix, q)

    def _on_diag(self, msg):
        for st in msg.status:
            if not st.name.startswith("ins_gnss_fusion"):
                continue
            self.reports += 1
            self.levels[min(level_int(st.level), 3)] += 1
            if st.message != "running":
                self.not_ok[st.message] = self.not_ok.get(st.message, 0) + 1
            self.kv = {v.key: v.value for v in st.values}
            self.last_report = time.monotonic()

    def reset_levels(self):
        """Count the reports from now on (not those of the idle start-up)."""
        self.levels = [0, 0, 0, 0]
        self.not_ok = {}
        self.reports = 0

    def _on_odom(self, msg):
        self.odometry += 1

    def _on_fix(self, msg):
        st = msg.header.stamp
        self.fixes.extend((st.sec + st.nanosec * 1e-9, math.radians(msg.latitude),
                           math.radians(msg.longitude), msg.altitude))

    def value(self, key, default=-1):
        try:
            return int(self.kv.get(key, default))
        except ValueError:
            return default

    def spin(self, seconds):
        deadline = time.monotonic() + seconds
        while True:
            rest = deadline - time.monotonic()
            if rest <= 0:
                return
            self.executor.spin_once(timeout_sec=min(rest, 0.05))

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


def level_int(level):
    """A DiagnosticStatus level (a ``byte``: bytes of length 1 in rclpy) as an int."""
    return int.from_bytes(level, "little") if isinstance(level, bytes) else int(level)


def horizontal_errors(fixes, t_truth, llh_truth):
    """(t, horizontal error m) of the kept ``fix/filtered`` stamps found in the truth."""
    from ins_gnss_fusion.core import earth
    f = np.frombuffer(fixes, dtype=float).reshape(-1, 4)
    if not len(f):
        return np.zeros(0), np.zeros(0)
    k = np.clip(np.searchsorted(t_truth, f[:, 0] - 1e-6), 0, len(t_truth) - 1)
    found = np.abs(t_truth[k] - f[:, 0]) < 1e-6
    d = earth.llh_delta_to_ned(f[found, 1:4], llh_truth[k[found]])
    return f[found, 0], np.hypot(d[:, 0], d[:, 1])


def _pct(a, unit="us"):
    if not len(a):
        return "no samples"
    return (f"p50 {np.percentile(a, 50):.1f} {unit}, p99 {np.percentile(a, 99):.1f} {unit}, "
            f"max {np.max(a):.1f} {unit} (n = {len(a)})")


# ---------------------------------------------------------------------------------- load
def load_drive(seconds, seed=11, speed=8.0, rest=10.0):
    """A drive of ``seconds`` s at LOAD_RATE: at rest for ``rest`` s (slightly tilted), then
    up to ``speed`` m/s in 10 s, then slow S-bends (heading +-46 deg over 120 s) and a gentle
    climb and descent; IMU with the Ekinox errors (seed ``seed``), GNSS at GNSS_RATE: the
    antenna (test/synthetic_drive.py's lever arm) position and velocity from the truth plus
    white noise of synthetic_drive's sigmas. Returns a dict of arrays."""
    from ins_gnss_fusion.core import earth, measurements
    from ins_gnss_fusion.core.attitude import dcm_from_quat
    from ins_gnss_fusion.data.synth import synthesize_imu
    from ins_gnss_fusion.data.turin import Reference, ekinox_model
    from synthetic_drive import LEVER_ARM, LLH0, POS_STD, T_BASE, VEL_STD

    fine = np.arange(0.0, seconds + 1.0 + 1e-9, 1e-3)         # 1 ms grid, 10 Hz epochs
    moving = np.clip((fine - rest) / 10.0, 0.0, 1.0)
    v = speed * 0.5 * (1.0 - np.cos(np.pi * moving))
    psi = math.radians(40.0) + 0.8 * np.sin(2.0 * np.pi * (fine - rest) / 120.0) * moving
    dt = np.diff(fine)
    north = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] * np.cos(psi[1:])
                                                    + v[:-1] * np.cos(psi[:-1])) * dt)])
    east = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] * np.sin(psi[1:])
                                                   + v[:-1] * np.sin(psi[:-1])) * dt)])
    down = -1.5 * np.sin(2.0 * np.pi * fine / 60.0) * moving
    sel = slice(0, None, 100)
    tr = fine[sel]
    llh = earth.ned_to_llh(np.column_stack([north[sel], east[sel], down[sel]]), LLH0)
    ref = Reference(t=T_BASE + tr, lat=llh[:, 0], lon=llh[:, 1], h=llh[:, 2],
                    vel_n=np.zeros((tr.size, 3)),
                    roll=-0.02 + 0.01 * np.sin(2.0 * np.pi * tr / 17.0) * moving[sel],
                    pitch=0.03 + 0.008 * np.sin(2.0 * np.pi * tr / 23.0) * moving[sel],
                    yaw=psi[sel])
    res = synthesize_imu(ref, ekinox_model(), seed=seed, rate=LOAD_RATE)
    truth = res.truth
    ns = np.round((truth.t - T_BASE) * 1e9).astype(np.int64) + int(T_BASE) * 10**9
    rng = np.random.default_rng(seed + 1000)
    step = int(round(LOAD_RATE / GNSS_RATE))
    idx = np.arange(step, truth.t.size, step)
    g_llh, g_vel = [], []
    for k in idx:
        mat_nb = dcm_from_quat(truth.quat[k]).T
        w_in = earth.rate_ie_n(truth.llh[k, 0]) + earth.rate_en_n(
            truth.llh[k, 0], truth.llh[k, 2], truth.vel_n[k])
        omega_nb = res.gyro_true[k] - mat_nb.T @ w_in
        la = measurements.antenna_llh(truth.llh[k], mat_nb, LEVER_ARM)
        va = measurements.antenna_velocity(truth.vel_n[k], mat_nb, omega_nb, LEVER_ARM)
        dn = POS_STD * rng.standard_normal(3)
        m, n = earth.radii(la[0])
        g_llh.append(la + np.array([dn[0] / (m + la[2]),
                                    dn[1] / ((n + la[2]) * math.cos(la[0])), -dn[2]]))
        g_vel.append(va + VEL_STD * rng.standard_normal(3))
    return {"ns": ns, "t": ns * 1e-9, "gyro": np.asarray(res.imu.gyro),
            "accel": np.asarray(res.imu.accel), "truth": truth, "gnss_idx": idx,
            "gnss_llh": np.array(g_llh), "gnss_vel": np.array(g_vel), "lever_arm": LEVER_ARM}


def serve_node(config_path):
    """The node process of the load part (``--serve-node CONFIG``): a FusionNode with
    ``latency_log`` spun until SIGINT/SIGTERM; then its sort window flushed and its callback
    times, counts and diagnostics written beside CONFIG."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    from ins_gnss_fusion.ros import diagnostics as diag
    from ins_gnss_fusion.ros.fusion_node import FusionNode
    cfg = json.loads(Path(config_path).read_text())
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = FusionNode(namespace=cfg["namespace"], parameter_overrides=[
        Parameter(k, value=v) for k, v in cfg["params"].items()])
    node.latency_log = array("d")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.1)
        node.flush()
        kv, level, message = node.diagnostics_values()
        out = Path(cfg["out"])
        np.save(out.with_suffix(".latency.npy"), np.frombuffer(node.latency_log, dtype=float))
        out.with_suffix(".result.json").write_text(json.dumps({
            "kv": {k: diag.fmt(v) for k, v in kv}, "level": level_int(level), "message": message,
            "received": node.received, "counts": node.counts}, indent=1))
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


class Publisher(threading.Thread):
    """The 1 kHz publisher: IMU sample k (and the GNSS epoch at it, fix and velocity first)
    at ``start + k / LOAD_RATE`` of the wall clock; a sample due in the past goes at once."""

    def __init__(self, node, drive, n):
        super().__init__(daemon=True)
        from geometry_msgs.msg import TwistWithCovarianceStamped
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import Imu, NavSatFix

        from ins_gnss_fusion import frames
        from synthetic_drive import fix_msg, imu_msg, vel_msg
        self.pub_imu = node.create_publisher(Imu, "imu/data", qos_profile_sensor_data)
        self.pub_fix = node.create_publisher(NavSatFix, "gnss/fix", qos_profile_sensor_data)
        self.pub_vel = node.create_publisher(TwistWithCovarianceStamped, "gnss/vel",
                                             qos_profile_sensor_data)
        self.n = n
        self.ns = drive["ns"]
        self.gyro = drive["gyro"][:n] @ frames.FLU_FRD           # the message's FLU axes
        self.accel = drive["accel"][:n] @ frames.FLU_FRD
        t = drive["t"]
        self.gnss = {int(k): (fix_msg(t[k], drive["gnss_llh"][j]),
                              vel_msg(t[k], drive["gnss_vel"][j]))
                     for j, k in enumerate(drive["gnss_idx"]) if k < n}
        self.msg = imu_msg(t[0], drive["gyro"][0], drive["accel"][0])
        self.late = np.zeros(n, dtype=np.float32)
        self.sent = {"imu": 0, "fix": 0, "vel": 0}
        self.start_time = None
        self.end_time = None
        self.stop = threading.Event()
        self.error = None

    def run(self):
        try:
            self._run()
        except BaseException as exc:  # noqa: BLE001 - reported by the main thread
            self.error = exc
            raise

    def _run(self):
        m = self.msg
        stamp, w, f = m.header.stamp, m.angular_velocity, m.linear_acceleration
        gyro, accel, ns, gnss, late = self.gyro, self.accel, self.ns, self.gnss, self.late
        period = 1.0 / LOAD_RATE
        clock = time.perf_counter
        t0 = self.start_time = clock()
        for k in range(self.n):
            if self.stop.is_set():
                break
            due = t0 + k * period
            while True:
                rest = due - clock()
                if rest <= 0.0:
                    break
                time.sleep(rest)
            g = gnss.get(k)
            if g is not None:
                self.pub_fix.publish(g[0])
                self.pub_vel.publish(g[1])
                self.sent["fix"] += 1
                self.sent["vel"] += 1
            stamp.sec, stamp.nanosec = divmod(int(ns[k]), 1_000_000_000)
            w.x, w.y, w.z = float(gyro[k, 0]), float(gyro[k, 1]), float(gyro[k, 2])
            f.x, f.y, f.z = float(accel[k, 0]), float(accel[k, 1]), float(accel[k, 2])
            late[k] = clock() - due
            self.pub_imu.publish(m)
            self.sent["imu"] += 1
        self.end_time = clock()


def _wait(cond, watch, timeout):
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        watch.spin(0.05)
    return True


def run_load(args, out):
    import rclpy
    from synthetic_drive import T_BASE
    ns = f"/soak{os.getpid()}_load"
    n = int(round(args.load_seconds * LOAD_RATE))
    t_gen = time.perf_counter()
    drive = load_drive(args.load_seconds, seed=args.seed)
    tr = drive["truth"]
    print(f"load: {n} IMU messages at {LOAD_RATE:.0f} Hz ({args.load_seconds:g} s of wall time) "
          f"+ {GNSS_RATE:g} Hz fixes and velocities, a seeded synthetic drive (seed "
          f"{args.seed}: 10 s at rest, then 8 m/s S-bends, Ekinox errors; synthesized in "
          f"{time.perf_counter() - t_gen:.0f} s); sort_window {args.sort_window:g} s, "
          f"output_rate {args.output_rate:g} Hz; rmw {rclpy.get_rmw_implementation_identifier()}"
          f", {os.cpu_count()} CPUs shared with other work (load average {load_average()})",
          flush=True)
    params = {"initial_state.mode": "parameters",
              "initial_state.lat": math.degrees(tr.llh[0, 0]),
              "initial_state.lon": math.degrees(tr.llh[0, 1]),
              "initial_state.h": float(tr.llh[0, 2]),
              "initial_state.rpy": [float(v) for v in tr.euler[0]],
              "initial_state.vel_ned": [float(v) for v in tr.vel_n[0]],
              "gnss.lever_arm": drive["lever_arm"].tolist(),
              "sort_window": args.sort_window, "output_rate": args.output_rate}
    cfg = out / "load_node.json"
    cfg.write_text(json.dumps({"namespace": ns, "params": params, "out": str(out / "load_node")}))
    for suffix in (".latency.npy", ".result.json"):
        (out / ("load_node" + suffix)).unlink(missing_ok=True)
    log = open(out / "load_node.log", "wb")
    proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--serve-node",
                             str(cfg)], env=dict(os.environ), stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)
    watch = Watch(ns)
    bench = rclpy.create_node("soak_load", namespace=ns)
    pub = Publisher(bench, drive, n)
    samples = []
    try:
        ok = _wait(lambda: proc.poll() is None and pub.pub_imu.get_subscription_count() >= 1
                   and pub.pub_fix.get_subscription_count() >= 1
                   and pub.pub_vel.get_subscription_count() >= 1
                   and watch.sub_odom.get_publisher_count() >= 1 and watch.reports >= 1,
                   watch, 60.0)
        if not ok:
            raise RuntimeError(f"the node did not come up in 60 s; see {out / 'load_node.log'}")
        watch.spin(0.5)
        sys.setswitchinterval(0.0005)        # the publisher thread gets the GIL back quickly
        rss0 = rss_mb(proc.pid)
        cpu0, threads0 = proc_cpu(proc.pid), thread_cpu(proc.pid)
        watch.reset_levels()
        wall0 = time.monotonic()
        pub.start()
        next_sample = wall0 + SAMPLE_PERIOD
        last_cpu, last_t = cpu0, wall0
        while pub.is_alive():
            watch.spin(min(0.2, max(0.0, next_sample - time.monotonic())))
            now = time.monotonic()
            if proc.poll() is not None:
                pub.stop.set()
                raise RuntimeError(f"the node exited ({proc.returncode}); see "
                                   f"{out / 'load_node.log'}")
            if now >= next_sample:
                c = proc_cpu(proc.pid)
                samples.append((now - wall0, rss_mb(proc.pid), 100 * (c - last_cpu)
                                / (now - last_t), pub.sent["imu"], watch.value("imu received"),
                                watch.kv.get("imu rate [Hz]", "")))
                last_cpu, last_t = c, now
                next_sample += SAMPLE_PERIOD
                if len(samples) % 6 == 0:
                    s = samples[-1]
                    print(f"  {s[0]:5.0f} s: {s[3]} sent, node received {s[4]} (last report), "
                          f"node CPU {s[2]:.0f} % over the last {SAMPLE_PERIOD:g} s, RSS "
                          f"{s[1]:.1f} MB", flush=True)
        sys.setswitchinterval(0.005)
        if pub.error is not None:
            raise RuntimeError(f"the publisher failed: {pub.error!r}")
        # everything sent taken by the node (its 1 Hz diagnostics), at most 5 s more
        _wait(lambda: watch.value("imu received") >= pub.sent["imu"], watch, 5.0)
        wall = time.monotonic() - wall0
        cpu1, threads1 = proc_cpu(proc.pid), thread_cpu(proc.pid)
        rss1 = rss_mb(proc.pid)
        watch.spin(1.5)
    finally:
        pub.stop.set()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()
        bench.destroy_node()
        watch.close()
    res = json.loads((out / "load_node.result.json").read_text())
    lat = np.load(out / "load_node.latency.npy") * 1e6
    kv = res["kv"]
    sent, rec = pub.sent, res["received"]
    pub_wall = pub.end_time - pub.start_time
    late = pub.late[:sent["imu"]] * 1e3
    print(f"  publisher: {sent['imu']} IMU, {sent['fix']} fixes, {sent['vel']} velocities in "
          f"{pub_wall:.1f} s ({sent['imu'] / pub_wall:.1f} IMU/s); lateness against the 1 kHz "
          f"schedule {_pct(late, 'ms')}; {int(np.sum(late > 5.0))} IMU messages sent more "
          f"than 5 ms late")
    print(f"  IMU: sent {sent['imu']}, received by the node {rec['imu']}, accepted by the "
          f"filter {kv.get('imu accepted')}, rejected {kv.get('imu rejected')}; dropped on the "
          f"way (sent - received) {sent['imu'] - rec['imu']}; the node's 'imu missing samples "
          f"(stamp gaps)' {kv.get('imu missing samples (stamp gaps)', 0)}, 'imu gaps' "
          f"{kv.get('imu gaps')}")
    print(f"  GNSS: fixes sent {sent['fix']}, received {rec['fix']}, applied "
          f"{kv.get('gnss_pos applied')} (rejected {kv.get('gnss_pos rejected')}, late "
          f"{kv.get('gnss_pos late')}); velocities sent {sent['vel']}, received {rec['vel']}, "
          f"applied {kv.get('gnss_vel applied')} (rejected {kv.get('gnss_vel rejected')})")
    print(f"  imu callback (FusionNode.latency_log): {_pct(lat)}; {int(np.sum(lat > 1000))} "
          f"above 1 ms")
    dt_cpu = cpu1 - cpu0
    main = threads1.get(proc.pid, math.nan) - threads0.get(proc.pid, math.nan)
    print(f"  CPU of the node process: {dt_cpu:.1f} s in {wall:.1f} s of wall time = "
          f"{100 * dt_cpu / wall:.1f} % of one core (executor thread {100 * main / wall:.1f} %,"
          f" the {len(threads1) - 1} other threads (DDS, rclpy) {100 * (dt_cpu - main) / wall:.1f}"
          f" %); {1e6 * dt_cpu / max(rec['imu'], 1):.0f} us of CPU per IMU message")
    t_err, err = horizontal_errors(watch.fixes, drive["t"], tr.llh)
    print(f"  outputs: the node published {kv.get('outputs published')}, received here "
          f"{watch.odometry} odometry; fix/filtered vs truth: horizontal error "
          + (f"median {np.median(err):.2f} m, max {err.max():.2f} m over {len(err)} epochs"
             if len(err) else "(none received)"))
    lv = watch.levels
    print(f"  diagnostics: {watch.reports} reports: OK {lv[0]}, WARN {lv[1]}, ERROR {lv[2]}; "
          f"final: {res['message']}; "
          + ("not OK: " + "; ".join(f"'{m}' x{c}" for m, c in sorted(
              watch.not_ok.items(), key=lambda x: -x[1])[:6]) if watch.not_ok else
             "OK throughout"))
    print(f"  RSS of the node process: {rss0:.1f} MB at the start, {rss1:.1f} MB at the end "
          f"(latency_log alone holds {8 * len(lat) / 2**20:.1f} MB)")
    with open(out / "load_samples.csv", "w") as fh:
        fh.write("wall_s,rss_mb,node_cpu_percent,imu_sent,imu_received_reported,"
                 "imu_rate_hz\n")
        for s in samples:
            fh.write(f"{s[0]:.1f},{s[1]:.2f},{s[2]:.1f},{s[3]},{s[4]},{s[5]}\n")
    print(f"  samples every {SAMPLE_PERIOD:g} s: {out / 'load_samples.csv'}; node log "
          f"{out / 'load_node.log'}")


# ---------------------------------------------------------------------------------- soak
PLAYER_DONE = re.compile(r"done: (\d+) messages in ([\d.]+) s .*?(\d+) publish retries.*"
                         r"all acknowledged (NOT )?after")
PLAYED = ("/imu/data", "/gnss/fix_raw", "/gnss/vel_raw")


class PlayerLog:
    """The new lines of a player's log: its 'done' lines and pace releases."""

    def __init__(self, path):
        self.path = path
        self.pos = 0
        self.done = []                  # (messages, seconds, retries, acknowledged)
        self.releases = 0
        self.warnings = []

    def poll(self):
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.pos)
                chunk = fh.read()
        except OSError:
            return
        end = chunk.rfind(b"\n") + 1
        self.pos += end
        for line in chunk[:end].decode(errors="replace").splitlines():
            m = PLAYER_DONE.search(line)
            if m:
                self.done.append((int(m.group(1)), float(m.group(2)), int(m.group(3)),
                                  m.group(4) is None))
            elif "no progress for" in line:
                self.releases += 1
            elif "WARN" in line or "ERROR" in line:
                self.warnings.append(line.split("]: ", 1)[-1].strip())


def run_soak(args, out):
    import yaml

    from ins_gnss_fusion import config
    from ins_gnss_fusion.data.bag_read import read_bag_arrays
    from ins_gnss_fusion.app.bag_run import replay_values
    from ins_gnss_fusion.ros.graph import PACE_INITIAL_RATE, Graph, ros_env

    bag = turin_bag(args.bag)
    t_read = time.perf_counter()
    arrays = read_bag_arrays(bag)
    t_imu = arrays["imu"]["t"]
    span = float(t_imu[-1] - t_imu[0])
    per_pass = {"imu": len(t_imu), "fix": len(arrays["gnss"]["t"]),
                "vel": len(arrays["gnss"].get("vel_t", ()))}
    passes = max(1, math.ceil(args.soak_bag_seconds / span - 1e-9))
    values = replay_values(arrays, None, "truth", args.soak_output_rate)
    ns = f"/soak{os.getpid()}"
    print(f"soak: {bag.name} ({span:.0f} s of bag time a pass: {per_pass['imu']} IMU + "
          f"{per_pass['fix']} fixes + {per_pass['vel']} velocities; read in "
          f"{time.perf_counter() - t_read:.0f} s), {passes} passes = {passes * span:.0f} s of bag "
          f"time (asked {args.soak_bag_seconds:g} s), looped by "
          f"{'the player (loop:=true)' if args.loop == 'player' else 'one player process a pass'}"
          f"; rate max (paced on odometry/filtered), node in its own process with the replay's "
          f"parameters (sort_window {values['sort_window']:g} s, output_rate "
          f"{values['output_rate']:g} Hz, reliable inputs, initial state from the truth), no "
          f"outages; {os.cpu_count()} CPUs shared with other work (load average "
          f"{load_average()})", flush=True)
    env = ros_env(os.environ)
    params = out / "soak_node.params.yaml"
    with open(params, "w") as fh:
        yaml.safe_dump({"/**": {"ros__parameters": config.nest(values)}}, fh, sort_keys=False)
    exe = Path(sys.executable).parent
    player_argv = [str(exe / "bag_player"), "--ros-args",
                   "-p", f"bag:={bag.resolve()}", "-p", "rate:=0.0",
                   "-p", f"topics:=[{','.join(PLAYED)}]",
                   "-p", f"wait_topics:=[{','.join(PLAYED)}]",
                   "-p", "publish_clock:=false", "-p", "exit_when_done:=true",
                   "-p", f"loop:={'true' if args.loop == 'player' else 'false'}",
                   "-p", f"pace_topic:={ns}/odometry/filtered",
                   "-p", f"pace_max_lead:={float(values['sort_window']) + 0.5}",
                   "-p", f"pace_initial_rate:={PACE_INITIAL_RATE}",
                   "-r", f"/imu/data:={ns}/imu/data", "-r", f"/gnss/fix_raw:={ns}/gnss/fix",
                   "-r", f"/gnss/vel_raw:={ns}/gnss/vel"]
    watch = Watch(ns)
    samples = []                 # (wall s, rss MB, pass, imu received, outputs published)
    with Graph(out / "soak", env) as g:
        g.start("fusion_node", [str(exe / "fusion_node"), "--ros-args", "-r", f"__ns:={ns}",
                                "--params-file", str(params)])
        node = g.procs["fusion_node"][0]
        if not _wait(lambda: node.poll() is None and watch.reports >= 1
                     and watch.node.count_subscribers(f"{ns}/imu/data") >= 1
                     and watch.node.count_subscribers(f"{ns}/gnss/vel") >= 1, watch, 60.0):
            raise RuntimeError(f"the node did not come up; see {g.logs}")
        rss_startup = rss_mb(node.pid)
        cpu_mark, cpu = {}, {}          # CPU s at the start of a pass; summed while playing
        watch.reset_levels()
        wall0 = time.monotonic()
        next_sample = wall0
        logs = []

        def start_player():
            name = "player" if args.loop == "player" else f"player{len(logs) + 1}"
            g.sample_cpu()
            cpu_mark.clear()
            cpu_mark.update(g.cpu)
            g.start(name, player_argv)
            logs.append((name, PlayerLog(g.logs / f"{name}.log")))

        def sample():
            samples.append((time.monotonic() - wall0, rss_mb(node.pid), done_passes(),
                            watch.value("imu received"), watch.value("outputs published")))

        def done_passes():
            return sum(len(lg.done) for _, lg in logs)

        sort_window = float(values["sort_window"])
        start_player()
        pass_walls = [0.0]
        play_wall = 0.0          # wall time with a player publishing (not the drains)
        state, since = "playing", time.monotonic()
        while state != "finished":
            now = time.monotonic()
            if now >= next_sample:
                sample()
                next_sample += SAMPLE_PERIOD
            before = done_passes()
            for _, lg in logs:
                lg.poll()
            if done_passes() > before:
                pass_walls.append(now - wall0)
                print(f"  pass {done_passes()} of {passes} done at {now - wall0:.0f} s of wall "
                      f"time; node RSS {rss_mb(node.pid):.1f} MB", flush=True)
            if node.poll() is not None:
                raise RuntimeError(f"the node exited ({node.returncode}); see {g.logs}")
            name, lg = logs[-1]
            player = g.procs[name][0]
            if state == "playing":
                if args.loop == "player" and done_passes() >= passes:
                    g.stop(name)             # it would go on with one more pass
                elif player.poll() is None:
                    g.sample_cpu()
                    watch.spin(0.05)
                    continue
                lg.poll()
                if args.loop == "processes" and (player.returncode != 0 or len(lg.done) != 1):
                    raise RuntimeError(f"{name} ended with {player.returncode}; see {g.logs}")
                if args.loop == "player" and done_passes() < passes:
                    raise RuntimeError(f"the player exited ({player.returncode}); see {g.logs}")
                for n, c in g.cpu.items():
                    cpu[n] = cpu.get(n, 0.0) + c - cpu_mark.get(n, 0.0)
                play_wall += now - since
                state, since = "draining", now
            elif state == "draining":
                # the node processes its sort window once its input has been quiet for twice
                # the window, then reports: wait for a report after that. A new pass before
                # then would get the tail of this one on the pace topic (newer stamps than
                # its own: bag_player would play unpaced)
                if (watch.last_report > since + 2 * sort_window + 0.5
                        and watch.kv.get("sort buffer") == "0") or now - since > 60.0:
                    if done_passes() >= passes:
                        state = "finished"
                    else:
                        start_player()
                        state, since = "playing", time.monotonic()
            watch.spin(0.05)
        wall_total = time.monotonic() - wall0
        watch.spin(1.5)
        sample()
        rss_end = samples[-1][1]
    watch.close()
    kv = watch.kv
    sent = sum(d[0] for _, lg in logs for d in lg.done)
    done = [d for _, lg in logs for d in lg.done]
    print(f"  {len(done)} passes in {wall_total:.1f} s of wall time, {play_wall:.1f} s of it "
          f"playing ({len(done) * span / play_wall:.1f}x real time while playing); passes done at "
          + ", ".join(f"{t:.0f} s" for t in pass_walls[1:]) + "; the players' publishing times "
          + ", ".join(f"{d[1]:.0f} s" for d in done)
          + f"; publish retries {sum(d[2] for d in done)}; pace releases "
          f"{sum(lg.releases for _, lg in logs)}; every pass acknowledged: "
          f"{all(d[3] for d in done)}")
    warns = sorted({w for _, lg in logs for w in lg.warnings})
    if warns:
        print("  player warnings: " + "; ".join(warns[:4]))
    rec = {k: watch.value(key) for k, key in (("imu", "imu received"),
                                               ("fix", "gnss fixes received"),
                                               ("vel", "gnss velocities received"))}
    expected = {k: v * len(done) for k, v in per_pass.items()}
    print(f"  messages in: the player sent {sent} ({len(done)} x {sum(per_pass.values())}: "
          f"{expected['imu']} IMU + {expected['fix']} fixes + {expected['vel']} velocities); the "
          f"node received {rec['imu']} IMU + {rec['fix']} fixes + {rec['vel']} velocities = "
          f"{sum(rec.values())} (received - sent {sum(rec.values()) - sent:+d})")
    print(f"  the node accepted {kv.get('imu accepted')} IMU (rejected {kv.get('imu rejected')}), "
          f"applied {kv.get('gnss_pos applied')} fixes (rejected {kv.get('gnss_pos rejected')}, "
          f"late {kv.get('gnss_pos late')}) and {kv.get('gnss_vel applied')} velocities "
          f"(rejected {kv.get('gnss_vel rejected')}); IMU missing in stamp gaps "
          f"{kv.get('imu missing samples (stamp gaps)', 0)}; imu gaps {kv.get('imu gaps')}; "
          f"source restarts {kv.get('source restarts', 0)}")
    rejected = {k: v for k, v in kv.items() if " rejected: " in k and v not in ("0", "")}
    if rejected:
        print("  rejections by reason: " + ", ".join(f"{k} {v}" for k, v in rejected.items()))
    print(f"  messages out: the node published {kv.get('outputs published')} outputs "
          f"({watch.value('outputs published') / max(len(done), 1):.0f} a pass); received here "
          f"{watch.odometry} odometry/filtered")
    truth = arrays["truth"]
    t_err, err = horizontal_errors(watch.fixes, np.asarray(truth["t"], float),
                                   np.asarray(truth["llh"], float))
    if len(err):
        cuts = np.flatnonzero(np.diff(t_err) < -1.0) + 1
        parts = np.split(err, cuts)
        print("  fix/filtered vs truth, horizontal error by pass: " + "; ".join(
            f"median {np.median(p):.2f} m, max {p.max():.2f} m ({len(p)} epochs)"
            for p in parts if len(p)))
    lv = watch.levels
    print(f"  diagnostics: {watch.reports} reports: OK {lv[0]}, WARN {lv[1]}, ERROR {lv[2]}"
          + (("; not OK: " + "; ".join(f"'{m}' x{c}" for m, c in sorted(
              watch.not_ok.items(), key=lambda x: -x[1])[:6])) if watch.not_ok else ""))
    t_s = np.array([s[0] for s in samples])
    rss = np.array([s[1] for s in samples])
    after = rss[t_s >= 60.0]
    at_min = after[0] if len(after) else math.nan
    print(f"  RSS of the node: {rss_startup:.1f} MB after start-up (idle), {rss[0]:.1f} MB when "
          f"the player started, {at_min:.1f} MB after the first minute, {rss_end:.1f} MB at the "
          f"end ({t_s[-1]:.0f} s); growth after the first minute {rss_end - at_min:+.1f} MB "
          f"(largest {np.max(after) - at_min if len(after) else math.nan:+.1f} MB; target "
          f"< 20 MB)")
    from ins_gnss_fusion.analysis.resources import cpu_shares
    n_in = max(sum(rec.values()), 1)
    print(f"  CPU while playing (share of one core): {cpu_shares(cpu, play_wall)}; the node "
          f"{1e6 * cpu.get('fusion_node', 0.0) / n_in:.0f} us of CPU per input message")
    print("   wall s   RSS MB  passes done  imu received  outputs")
    for s in samples:
        print(f"  {s[0]:7.0f} {s[1]:8.1f} {s[2]:12d} {s[3]:13d} {s[4]:8d}")
    with open(out / "soak_rss.csv", "w") as fh:
        fh.write("wall_s,rss_mb,passes_done,imu_received_reported,outputs_published_reported\n")
        for s in samples:
            fh.write(f"{s[0]:.1f},{s[1]:.2f},{s[2]},{s[3]},{s[4]}\n")
    _plot(out / "soak_rss.png", t_s, rss, pass_walls[1:], at_min)
    print(f"  samples: {out / 'soak_rss.csv'}, {out / 'soak_rss.png'}; logs "
          f"{out / 'soak' / 'logs'}")


def _plot(path, t, rss, pass_ends, at_min):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(7, 3.2), dpi=110)
    ax.plot(t, rss, "o-", ms=3, lw=1, label="fusion node VmRSS")
    for i, te in enumerate(pass_ends):
        ax.axvline(te, color="0.6", lw=0.8, ls="--", label="end of a pass" if i == 0 else None)
    if math.isfinite(at_min):
        ax.axhspan(at_min, at_min + 20.0, color="tab:green", alpha=0.1,
                   label="after 1 min + 20 MB")
    ax.set_xlabel("wall time since the player started (s)")
    ax.set_ylabel("RSS (MB)")
    ax.set_title("fusion node memory, Turin bag looped at rate max")
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", choices=("load", "soak", "both"), default="both")
    ap.add_argument("--load-seconds", type=float, default=600.0,
                    help="wall time of the 1 kHz load (s)")
    ap.add_argument("--soak-bag-seconds", type=float, default=3600.0,
                    help="bag time of the soak (s; whole passes of the bag)")
    ap.add_argument("--loop", choices=("processes", "player"), default="processes",
                    help="the soak's passes: a player process a pass, or the player's loop "
                    "option (module docstring)")
    ap.add_argument("--bag", help="the soak's bag (default bags/turin_bag)")
    ap.add_argument("--out", default="/tmp/soak", help="directory of the CSV, PNG and logs")
    ap.add_argument("--seed", type=int, default=11, help="seed of the load's drive")
    ap.add_argument("--sort-window", type=float, default=0.0, help="load: sort_window (s)")
    ap.add_argument("--output-rate", type=float, default=50.0, help="load: output_rate (Hz)")
    ap.add_argument("--soak-output-rate", type=float, default=10.0,
                    help="soak: output_rate (Hz; the replay's)")
    ap.add_argument("--serve-node", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve_node:
        return serve_node(args.serve_node)
    import rclpy
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}, discovery "
          f"{os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}", flush=True)
    rclpy.init()
    try:
        if args.part in ("load", "both"):
            run_load(args, out)
        if args.part in ("soak", "both"):
            run_soak(args, out)
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
