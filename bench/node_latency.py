"""Per-IMU-message processing time of the fusion node, and the publisher -> odometry latency.

Usage: ``.venv/bin/python bench/node_latency.py [--seconds 30] [--output-rate 50]``

1. Callback cost: the node's ``imu/data`` callback is timed with ``time.perf_counter`` from
   its entry to the end of its publishing (``FusionNode.latency_log``): conversion, filter
   step, the GNSS update when a fix waits for that sample, the output messages when the
   output clock is due. A seeded synthetic drive (test/synthetic_drive.py: rest, accelerate,
   turn; Ekinox errors, 5 Hz GNSS with velocity) at 200 Hz, published in batches and
   consumed before the next batch, sort_window 0 and 0.1 s.
2. End to end: the node spins in a thread of its own; the IMU messages are published at
   200 Hz real time from the main thread; each ``odometry/filtered`` message is matched to
   the publication time of the IMU message with its stamp (publisher -> odometry latency,
   through Fast DDS in one process).

Target: p99 of the callback below 1 ms. Not part of the pass/fail test suite.
"""
import argparse
import os
import sys
import threading
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))

import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "test"))      # the synthetic drive helper

from synthetic_drive import make_drive, messages, truth_parameters  # noqa: E402


def _overrides(drive, sort_window, output_rate):
    return {**truth_parameters(drive), "sort_window": sort_window, "output_rate": output_rate}


def _setup(overrides, ns):
    import rclpy
    from geometry_msgs.msg import TwistWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from rclpy.parameter import Parameter
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, NavSatFix

    from ins_gnss_fusion.ros.fusion_node import FusionNode
    node = FusionNode(namespace=ns, parameter_overrides=[Parameter(k, value=v)
                                                         for k, v in overrides.items()])
    tester = rclpy.create_node("bench", namespace=ns)
    q = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                   reliability=ReliabilityPolicy.RELIABLE)
    pubs = (tester.create_publisher(Imu, "imu/data", q),
            tester.create_publisher(NavSatFix, "gnss/fix", q),
            tester.create_publisher(TwistWithCovarianceStamped, "gnss/vel", q))
    return node, tester, pubs, Odometry, q


def _spin_until(ex, cond, timeout=20.0):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.01)
    return cond()


def callback_cost(drive, imu, gnss, sort_window, output_rate, ns):
    from rclpy.executors import SingleThreadedExecutor
    node, tester, (p_imu, p_fix, p_vel), _, _ = _setup(
        _overrides(drive, sort_window, output_rate), ns)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    ex.add_node(tester)
    try:
        assert _spin_until(ex, lambda: min(p.get_subscription_count() for p in
                                           (p_imu, p_fix, p_vel)) >= 1)
        node.latency_log = []
        by_k = {k: (f, v) for k, f, v in gnss}
        sent = 0
        for k, m in enumerate(imu):
            if k in by_k:
                p_fix.publish(by_k[k][0])
                p_vel.publish(by_k[k][1])
            p_imu.publish(m)
            sent += 1
            if sent % 100 == 0:
                assert _spin_until(ex, lambda: node.received["imu"] == sent)
        assert _spin_until(ex, lambda: node.received["imu"] == sent)
        lat = np.array(node.latency_log) * 1e6
        return lat, dict(node.counts)
    finally:
        ex.shutdown()
        node.destroy_node()
        tester.destroy_node()


def end_to_end(drive, imu, gnss, output_rate, ns):
    from rclpy.executors import SingleThreadedExecutor
    node, tester, (p_imu, p_fix, p_vel), Odometry, q = _setup(
        _overrides(drive, 0.0, output_rate), ns)
    sent_at = {}
    lat = []

    def on_odom(m):
        now = time.perf_counter()
        key = (m.header.stamp.sec, m.header.stamp.nanosec)
        if key in sent_at:
            lat.append(now - sent_at[key])

    sub = tester.create_subscription(Odometry, "odometry/filtered", on_odom, q)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    ex.add_node(tester)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    th = threading.Thread(target=spin, daemon=True)
    try:
        assert _spin_until(ex, lambda: min(p.get_subscription_count() for p in
                                           (p_imu, p_fix, p_vel)) >= 1
                           and sub.get_publisher_count() >= 1)
        th.start()
        by_k = {k: (f, v) for k, f, v in gnss}
        t_start = time.perf_counter()
        for k, m in enumerate(imu):
            due = t_start + k / 200.0
            while True:                      # pace at 200 Hz (a benchmark: sleeping is fine)
                rest = due - time.perf_counter()
                if rest <= 0:
                    break
                time.sleep(min(rest, 0.002))
            if k in by_k:
                p_fix.publish(by_k[k][0])
                p_vel.publish(by_k[k][1])
            sent_at[(m.header.stamp.sec, m.header.stamp.nanosec)] = time.perf_counter()
            p_imu.publish(m)
        deadline = time.monotonic() + 5.0
        n_out = len(imu) * output_rate / 200.0
        while ((len(lat) < n_out - 2 or node.received["imu"] < len(imu))
               and time.monotonic() < deadline):
            time.sleep(0.01)
        return np.array(lat) * 1e6, node.received["imu"]
    finally:
        stop.set()
        if th.is_alive():
            th.join()
        ex.shutdown()
        node.destroy_node()
        tester.destroy_node()


def _pct(a):
    return f"p50 {np.percentile(a, 50):7.1f} us  p99 {np.percentile(a, 99):7.1f} us  " \
           f"max {a.max():7.1f} us  (n = {a.size})"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="length of the drive (s)")
    ap.add_argument("--output-rate", type=float, default=50.0, help="output_rate (Hz)")
    ap.add_argument("--e2e-seconds", type=float, default=10.0,
                    help="real-time seconds of the end-to-end run")
    args = ap.parse_args()
    import rclpy
    drive = make_drive(duration=args.seconds, rest=5.0, seed=21)
    imu, gnss = messages(drive)
    rclpy.init()
    try:
        print(f"fusion node, {len(imu)} IMU messages at 200 Hz + {len(gnss)} GNSS epochs "
              f"(5 Hz), output_rate {args.output_rate:g} Hz, rmw "
              f"{rclpy.get_rmw_implementation_identifier()}, {os.cpu_count()} CPUs")
        for i, window in enumerate((0.0, 0.1)):
            lat, counts = callback_cost(drive, imu, gnss, window, args.output_rate,
                                        f"/bench{os.getpid()}_{i}")
            print(f"imu callback, sort_window {window:g} s: {_pct(lat)}; "
                  f"{counts.get('outputs published', 0)} outputs")
        n = int(args.e2e_seconds * 200)
        lat, got = end_to_end(drive, imu[:n], [g for g in gnss if g[0] < n],
                              args.output_rate, f"/bench{os.getpid()}_e2e")
        print(f"publisher -> odometry/filtered, paced at 200 Hz ({got}/{n} IMU taken): "
              f"{_pct(lat)}")
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
