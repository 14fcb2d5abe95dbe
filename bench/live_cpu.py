"""CPU of the fusion node per input message at the real rate, beside the batched figure.

Usage: ``.venv/bin/python bench/live_cpu.py [--seconds 20] [--output-rate 50]``

The node runs as its own process (``fusion_node``, as on a vehicle); this process is the
drivers: a seeded synthetic drive (test/synthetic_drive.py, Ekinox errors, 200 Hz IMU,
5 Hz NavSatFix + TwistWithCovarianceStamped), published

1. live: paced at 200 Hz real time, best-effort as a driver publishes;
2. batched: as fast as the node takes them (reliable, 100 messages then wait for the node's
   diagnostics count), as a bag replay feeds it;
3. idle: nothing, to show what the node's own timers cost.

The node's CPU time (user + system, ``/proc/<pid>/stat``) over each phase divided by the
messages of that phase. The two figures come from the same run on the same machine: their
ratio is what to compare across machines (they differ by up to 4x). Not part of the tests.
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "test"))
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))                     # node_latency's parameters

from synthetic_drive import make_drive, messages  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")


def _cpu(pid):
    """User + system CPU seconds of process ``pid``."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def _params(drive, output_rate, path):
    """node_latency.py's parameters (the drive's initial state), reliable inputs."""
    from ins_gnss_fusion import config
    from node_latency import _overrides
    values = {**_overrides(drive, 0.0, output_rate), "reliable_inputs": True}
    return config.write_params_file(path, values)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="seconds of drive per phase")
    ap.add_argument("--output-rate", type=float, default=50.0)
    args = ap.parse_args()
    import rclpy
    from geometry_msgs.msg import TwistWithCovarianceStamped
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, NavSatFix
    from diagnostic_msgs.msg import DiagnosticArray

    drive = make_drive(duration=2 * args.seconds + 5.0, rest=5.0, seed=21)
    imu, gnss = messages(drive)
    by_k = {k: (f, v) for k, f, v in gnss}
    ns = f"/livecpu{os.getpid()}"
    with tempfile.TemporaryDirectory() as tmp:
        params = _params(drive, args.output_rate, Path(tmp) / "p.yaml")
        node = subprocess.Popen([sys.executable, "-m", "ins_gnss_fusion.ros.fusion_node",
                                 "--ros-args", "--params-file", str(params), "-r",
                                 f"__ns:={ns}"], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        rclpy.init()
        drv = rclpy.create_node("drivers", namespace=ns)
        q = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE)
        p_imu = drv.create_publisher(Imu, "imu/data", q)
        p_fix = drv.create_publisher(NavSatFix, "gnss/fix", q)
        p_vel = drv.create_publisher(TwistWithCovarianceStamped, "gnss/vel", q)
        got = {"imu": 0}

        def on_diag(msg):
            for st in msg.status:
                for kv in st.values:
                    if kv.key == "imu received":
                        got["imu"] = int(kv.value)
        drv.create_subscription(DiagnosticArray, "diagnostics", on_diag, 10)
        try:
            deadline = time.monotonic() + 30.0
            while (min(p.get_subscription_count() for p in (p_imu, p_fix, p_vel)) < 1
                   and time.monotonic() < deadline):
                rclpy.spin_once(drv, timeout_sec=0.05)
            n = int(args.seconds * 200)

            def publish(k):
                if k in by_k:
                    p_fix.publish(by_k[k][0])
                    p_vel.publish(by_k[k][1])
                p_imu.publish(imu[k])
                return 3 if k in by_k else 1

            # live: paced at 200 Hz
            c0, t0, sent = _cpu(node.pid), time.perf_counter(), 0
            for k in range(n):
                while time.perf_counter() < t0 + k / 200.0:
                    time.sleep(0.0005)
                sent += publish(k)
            time.sleep(0.5)
            live = (_cpu(node.pid) - c0) / sent
            live_wall = time.perf_counter() - t0
            # batched: 100 at a time, as fast as the node takes them
            c0, t0, sent = _cpu(node.pid), time.perf_counter(), 0
            for k in range(n, 2 * n):
                sent += publish(k)
                if (k + 1) % 100 == 0:
                    for _ in range(200):
                        rclpy.spin_once(drv, timeout_sec=0.01)
                        if got["imu"] >= k - 100:
                            break
            time.sleep(0.5)
            batched = (_cpu(node.pid) - c0) / sent
            batched_wall = time.perf_counter() - t0
            # idle
            c0 = _cpu(node.pid)
            time.sleep(5.0)
            idle = (_cpu(node.pid) - c0) / 5.0
        finally:
            drv.destroy_node()
            rclpy.try_shutdown()
            node.terminate()
            node.wait(timeout=10)
    print(f"fusion_node in its own process, output_rate {args.output_rate:g} Hz, "
          f"{os.cpu_count()} CPUs, {args.seconds:g} s of drive per phase")
    print(f"live (200 Hz IMU + 5 Hz fix and velocity, real time, {live_wall:.1f} s): "
          f"{live * 1e6:.0f} us of CPU per input message ({live * 1e6 * 210 / 1e4:.1f} % of "
          f"a core)")
    print(f"batched (as fast as it takes them, {batched_wall:.1f} s): {batched * 1e6:.0f} "
          f"us per input message")
    print(f"live / batched: {live / batched:.2f}; idle (timers only): {idle * 100:.2f} % of "
          f"a core")
    return 0


if __name__ == "__main__":
    sys.exit(main())
