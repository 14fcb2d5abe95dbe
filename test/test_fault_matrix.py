"""The fault matrix (docs/fault_matrix.md): each fault fed to the live node over a real rclpy
graph while the vehicle drives and turns, one case each. For every case: no crash, every
message taken (received = sent, or the loss counted), no NaN out, outputs up to the last
IMU stamp, the counters and the diagnostics level the matrix states, and the solution
back within the stated time (horizontal error against the truth below 1 m, and staying
there). The faults of the other rows are in test_fusion_node.py (one malformed message of
each kind at rest), test_vehicle_inputs.py (GNSS jumps, drifted state) and the file rows
at the end of this file.

Run alone: ``.venv/bin/python -m pytest -q -s test/test_fault_matrix.py`` (``-s`` prints the
recovery time of each case, the figures of the matrix).
"""
import math

import numpy as np
import pytest

from ins_gnss_fusion import cli
from ins_gnss_fusion.core import earth
from synthetic_drive import LEVER_ARM, at_half_rate, make_drive, messages
from test_fusion_node import EventsHarness as Harness
from test_fusion_node import _copy, _finite_outputs, _param_init, _stamp, _with_stamp

pytestmark = pytest.mark.graph

#: the fault begins here (s after the first IMU sample): driving at 12 m/s into a 90 deg turn
FAULT_T = 24.0
RATE = 200
K = int(FAULT_T * RATE)
#: "back": the horizontal error against the truth below this and staying there (m)
BACK_M = 1.5


@pytest.fixture(scope="module")
def moving():
    d = make_drive(duration=48.0, rest=8.0, seed=21)
    imu, gnss = messages(d)
    return d, imu, gnss


def _errors(d, h, rate=RATE):
    """(t relative to the start, horizontal error m) of each fix/filtered output."""
    t0 = d.t[0]
    out_t, err = [], []
    for m in h.out["fix"]:
        t = _stamp(m)
        k = int(round((t - t0) * rate))
        if not 0 <= k < d.t.size or abs(d.t[k] - t) > 1e-6:
            continue
        llh = np.radians([m.latitude, m.longitude, 0.0])
        llh[2] = m.altitude
        ned = earth.llh_to_ned(llh[None, :], d.truth.llh[k])[0]
        out_t.append(t - t0)
        err.append(math.hypot(ned[0], ned[1]))
    return np.array(out_t), np.array(err)


def _back_after(t, err, t_end):
    """Seconds after ``t_end`` from which the error stays below BACK_M (inf: never)."""
    bad = np.nonzero((t >= t_end) & (err >= BACK_M))[0]
    if bad.size == 0:
        return 0.0
    last = t[bad[-1]]
    return math.inf if last >= t[-1] - 0.5 else last - t_end


def _remap(gnss, keep):
    """GNSS (index, fix, vel) onto the kept IMU indices: before the first kept index >= k."""
    keep = np.asarray(keep)
    return [(int(np.searchsorted(keep, k)), f, v) for k, f, v in gnss]


# ------------------------------------------------------------------------------ the cases
def _insert(imu, gnss, k, msgs):
    return (list(imu[:k]) + msgs + list(imu[k:]),
            [(i + len(msgs) * (i >= k), f, v) for i, f, v in gnss])


def zero_values(imu, gnss):
    m = _with_stamp(imu[K], _stamp(imu[K - 1]) + 0.001)
    for vec in (m.angular_velocity, m.linear_acceleration):
        vec.x = vec.y = vec.z = 0.0
    return (*_insert(imu, gnss, K, [m]), FAULT_T)


def zero_message(imu, gnss):
    from sensor_msgs.msg import Imu
    m = Imu()                                   # stamp 0, frame '', every value 0
    return (*_insert(imu, gnss, K, [m]), FAULT_T)


def saturated(imu, gnss):
    """0.2 s clipped at a consumer IMU's ranges: 16 g on x, 2000 deg/s on z (a pothole)."""
    imu = list(imu)
    for k in range(K, K + 40):
        m = _copy(imu[k])
        m.linear_acceleration.x = 16 * 9.80665
        m.angular_velocity.z = math.radians(2000.0)
        imu[k] = m
    return imu, gnss, FAULT_T + 0.2


def jump_forward(seconds):
    def f(imu, gnss):
        """No IMU for ``seconds`` (a driver stalled; the stamps jump), GNSS goes on."""
        n = int(seconds * RATE)
        keep = [k for k in range(len(imu)) if not K <= k < K + n]
        return [imu[k] for k in keep], _remap(gnss, keep), FAULT_T + seconds
    return f


def imu_clock_back(imu, gnss):
    """From the fault on, the IMU's stamps 2.6 s behind the GNSS (its driver restarted on
    another clock); the GNSS goes on."""
    return (imu[:K] + [_with_stamp(m, _stamp(m) - 2.6) for m in imu[K:]], gnss, FAULT_T)


def lost_in_bursts(imu, gnss):
    """For 2 s: 7 samples lost after every 20 (a driver's queue overflowing in bursts; 100
    in all), the stamps jittered by up to a fifth of the interval (seeded)."""
    span = range(K, K + 2 * RATE)
    keep = [k for k in range(len(imu)) if k not in span or (k - K) % 27 < 20]
    rng = np.random.default_rng(5)
    out = [_with_stamp(imu[k], _stamp(imu[k]) + rng.uniform(-0.2, 0.2) / RATE)
           if k in span else imu[k] for k in keep]
    return out, _remap(gnss, keep), FAULT_T + 2.0


def rate_change(imu, gnss):
    """200 Hz, then 100 Hz (every other sample) from the fault on."""
    keep = [k for k in range(len(imu)) if k < K or (k - K) % 2 == 0]
    return [imu[k] for k in keep], _remap(gnss, keep), FAULT_T


def frame_change(imu, gnss):
    imu = list(imu)
    for k in range(K, len(imu)):
        m = _copy(imu[k])
        m.header.frame_id = "imu_link_2"
        imu[k] = m
    return imu, gnss, FAULT_T


def gnss_jump(imu, gnss):
    """Every fix 200 m north for 5 s."""
    out = []
    for k, f, v in gnss:
        if K <= k < K + 5 * RATE:
            f = _copy(f)
            f.latitude += 200.0 / 111_000.0
        out.append((k, f, v))
    return imu, out, FAULT_T + 5.0


def gnss_late(imu, gnss):
    """One fix published 10 s after its stamp (a receiver's buffered epoch)."""
    gnss = list(gnss)
    j = next(i for i, g in enumerate(gnss) if g[0] >= K - 10 * RATE)
    k, f, v = gnss[j]
    gnss.append((K, _copy(f), None))
    return imu, gnss, FAULT_T


def gnss_future(imu, gnss):
    """One fix stamped 20 s ahead (a receiver's clock from the future), before the good one
    of that stamp arrives."""
    gnss = list(gnss)
    j = next(i for i, g in enumerate(gnss) if g[0] >= K + 20 * RATE)
    f = _copy(gnss[j][1])
    f.latitude += 50.0 / 111_000.0
    gnss.append((K, f, None))
    return imu, gnss, FAULT_T


def cov_nan(imu, gnss):
    from sensor_msgs.msg import NavSatFix
    gnss = list(gnss)
    j = next(i for i, g in enumerate(gnss) if g[0] >= K)
    k, f, v = gnss[j]
    f = _copy(f)
    f.position_covariance = [math.nan] * 9
    f.position_covariance_type = NavSatFix.COVARIANCE_TYPE_KNOWN
    gnss[j] = (k, f, v)
    return imu, gnss, FAULT_T


def cov_unknown(imu, gnss):
    from sensor_msgs.msg import NavSatFix
    out = []
    for k, f, v in gnss:
        if k >= K:
            f = _copy(f)
            f.position_covariance = [0.0] * 9
            f.position_covariance_type = NavSatFix.COVARIANCE_TYPE_UNKNOWN
        out.append((k, f, v))
    return imu, out, FAULT_T


#: name -> (mutation, {diagnostics key: value (-1: some)}, diagnostics level once recovered,
#: seconds within which the solution is back, feed batch)
CASES = {
    "imu_zero_values": (zero_values, {"imu rejected: all values zero": 1}, "OK", 0.0, 100),
    "imu_zero_message": (zero_message, {"imu rejected: stamp went backwards": 1,
                                        "source restarts": 0}, "OK", 0.0, 100),
    "imu_saturated": (saturated, {"imu rejected: saturated (at imu.*_range)": 40}, "OK",
                      1.0, 100),
    # unrefused, the clipped 2000 deg/s turn the heading 400 deg: forced back at 30 s, the
    # filter diverges again (26 m at 47 s) and is forced back once more; the health says so
    "imu_saturated_range_not_stated": (saturated, {"imu rejected": 0,
                                                   "gnss_pos recoveries in 60 s": 2},
                                       "ERROR", 30.0, 100),
    "imu_jump_1s": (jump_forward(1.0), {"imu gaps": 1, "re-initialized after an IMU gap": 0},
                    "OK", 1.0, 100),
    # the fixes ahead of the IMU re-synchronize its clock to the GNSS, then a new filter
    "imu_clock_back_2_6s": (imu_clock_back, {"imu clock re-synchronized to the GNSS": 1,
                                             "source restarts": 2}, "OK", 15.0, 100),
    "imu_burst_1000": (lambda i, g: (i, g, FAULT_T), {"imu rejected": 0}, "OK", 0.0, 1000),
    "imu_lost_in_bursts": (lost_in_bursts, {"imu missing samples (stamp gaps)": 100,
                                            "imu rejected": 0}, "OK", 0.0, 100),
    # a lower rate is not every other sample lost
    "imu_rate_200_to_100": (rate_change, {"imu rejected": 0,
                                          "imu missing samples (stamp gaps)": 0}, "OK", 0.0, 100),
    "imu_frame_id_change": (frame_change, {"imu frame_id changed (first one kept)": -1},
                            "OK", 0.0, 100),
    "gnss_jump_200m_5s": (gnss_jump, {"gnss_pos gated as a jump": 25, "gnss_pos forced": 0},
                          "OK", 0.0, 100),
    "gnss_fix_10s_late": (gnss_late, {
        "gnss_pos rejected: older than the kept IMU history": 1}, "OK", 0.0, 100),
    "gnss_fix_from_future": (gnss_future, {
        "gnss_pos rejected: ahead of the IMU by more than the history": 1,
        "gnss_pos rejected: duplicate stamp": 0}, "OK", 0.0, 100),
    "gnss_cov_nan": (cov_nan, {"bad covariance replaced": 1, "gnss_pos rejected": 0},
                     "OK", 0.0, 100),
    "gnss_cov_unknown": (cov_unknown, {"gnss_pos rejected": 0}, "OK", 0.0, 100),
}


#: parameters of a case besides the drive's
EXTRA = {"imu_saturated": {"imu.gyro_range": math.radians(2000.0), "imu.accel_range": 16 * 9.80665}}


@pytest.mark.parametrize("case", sorted(CASES))
def test_fault_while_driving(ros, moving, case):
    from diagnostic_msgs.msg import DiagnosticStatus
    d, imu, gnss = moving
    mutate, expected, level, within, batch = CASES[case]
    imu2, gnss2, t_end = mutate(imu, gnss)
    h = Harness(dict(_param_init(d), output_rate=20.0, queue_time=1.0, **EXTRA.get(case, {})))
    try:
        h.feed(imu2, gnss2, batch=batch)
        h.settle()
        # the first report takes what grew since the timer's last one; the second is the
        # state after the recovery (WARN only if the solution is still degraded)
        h.diagnostics()
        st, kv = h.diagnostics()
        for key, val in expected.items():
            n = int(kv.get(key, 0))
            assert (n > 0 if val == -1 else n == val), (key, n, st.message)
        # nothing lost: every message received, or its loss counted from the stamp gaps
        received = int(kv["imu received"])
        missing = int(kv.get("imu missing samples (stamp gaps)", 0))
        if case == "imu_burst_1000":
            assert received + missing == len(imu2), (received, missing)
        else:
            assert received == len(imu2), (received, len(imu2))
        # (after the re-synchronization the samples go to the auto-initializer a while)
        if case not in ("imu_zero_values", "imu_zero_message", "imu_saturated",
                        "imu_clock_back_2_6s"):
            # (the first sample only fixes the time of the initial state)
            assert int(kv["imu accepted"]) == received - 1
        if case == "imu_rate_200_to_100":
            assert float(kv["imu rate [Hz]"]) < 200.0
        assert _finite_outputs(h)
        # (on the GNSS clock: the IMU's stamps re-synchronized to it)
        shift = 2.6 if case == "imu_clock_back_2_6s" else 0.0
        assert abs(_stamp(h.out["odom"][-1]) - (_stamp(imu2[-1]) + shift)) < 0.06
        want = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN,
                "ERROR": DiagnosticStatus.ERROR}[level]
        assert st.level == want, (st.message, kv)
        t, err = _errors(d, h)
        back = _back_after(t, err, t_end)
        before = err[t < FAULT_T]
        print(f"\n{case}: max error before {before.max():.3f} m, during and after "
              f"{err[t >= FAULT_T].max():.3f} m, back below {BACK_M} m "
              f"{back:.2f} s after the fault; {st.message or 'OK'}")
        assert before.max() < 1.0
        assert back <= within, (back, err[t >= FAULT_T].max())
    finally:
        h.close()


def test_an_imu_stall_of_60_s_reinitializes_from_the_gnss(ros):
    """60 s without IMU while GNSS goes on: the INS cannot bridge it; the filter is
    auto-initialized again from the GNSS once the IMU is back (whatever the mode), and
    converges."""
    from diagnostic_msgs.msg import DiagnosticStatus
    d = make_drive(duration=120.0, rest=8.0, seed=22)
    imu, gnss = messages(d)
    f = jump_forward(60.0)
    imu2, gnss2, t_end = f(imu, gnss)
    h = Harness(dict(_param_init(d), output_rate=20.0))
    try:
        # the GNSS of the stall arrives as it would, an epoch at a time
        h.feed(imu2[:K], [g for g in gnss2 if g[0] < K])
        for _, f_, v in (g for g in gnss2 if g[0] == K):
            h.publish("fix", f_)
            h.publish("vel", v)
            assert h.spin_until(h.consumed, 10.0)
        h.feed(imu2[K:], [(k - K, f_, v) for k, f_, v in gnss2 if k > K])
        h.settle()
        st, kv = h.diagnostics()
        assert int(kv["re-initialized after an IMU gap"]) == 1
        assert int(kv["imu received"]) == len(imu2) and _finite_outputs(h)
        # the fixes that came during the stall are refused (no IMU to put them on) and
        # counted; the ones after it initialize the new filter
        assert int(kv["gnss_pos rejected: ahead of the IMU by more than the history"]) > 250
        t, err = _errors(d, h)
        back = _back_after(t, err, t_end)
        print(f"\n60 s IMU stall: re-initialized, back below {BACK_M} m {back:.2f} s after "
              f"the IMU returned; max error after 10 s {err[t > t_end + 10].max():.3f} m")
        assert back < 10.0
        assert st.level in (DiagnosticStatus.OK, DiagnosticStatus.WARN)
    finally:
        h.close()


def test_a_10_minute_gnss_outage_is_bridged_and_reanchored(ros):
    """GNSS off for 10 minutes while driving (the node keeps dead-reckoning and says so);
    the first fixes after it are accepted (the covariance grew with the drift) and the
    solution is back within seconds."""
    from diagnostic_msgs.msg import DiagnosticStatus
    # at 100 Hz (each sample the mean of two of the 200 Hz drive's): 70,000 messages
    rate = RATE // 2
    d = at_half_rate(make_drive(duration=700.0, rest=8.0, seed=23))
    imu, gnss = messages(d)
    start, end = 40.0, 640.0
    gnss2 = [g for g in gnss if not start <= d.t[g[0]] - d.t[0] < end]
    h = Harness(dict(_param_init(d), output_rate=5.0, diagnostics_rate=0.01))
    try:
        cut = int(600 * rate)
        h.feed(imu[:cut], [g for g in gnss2 if g[0] < cut], batch=1000)
        st, kv = h.diagnostics()
        assert st.level == DiagnosticStatus.WARN and "no GNSS update for" in st.message
        h.feed(imu[cut:], [(k - cut, f, v) for k, f, v in gnss2 if k >= cut], batch=1000)
        h.settle()
        st, kv = h.diagnostics()
        assert int(kv["gnss_pos forced"]) == 0 and _finite_outputs(h)
        t, err = _errors(d, h, rate)
        drift = err[(t >= start) & (t < end)].max()
        back = _back_after(t, err, end)
        print(f"\n10 min GNSS outage: drift {drift:.1f} m at most, back below {BACK_M} m "
              f"{back:.2f} s after the GNSS returned")
        assert drift > 10.0 and back < 5.0
    finally:
        h.close()


# ---------------------------------------------------------------------------------- the graph
def test_the_node_killed_and_restarted_mid_drive_reinitializes_and_converges(ros, moving):
    """The node dies at 30 s (auto-initialization, the default); a new one in its place
    initializes from the GNSS while the vehicle drives, and converges."""
    d, imu, gnss = moving
    cut = int(30.0 * RATE)
    auto = {"gnss.lever_arm": LEVER_ARM.tolist(), "output_rate": 20.0}
    first = Harness(auto)
    try:
        first.feed(imu[:cut], [g for g in gnss if g[0] < cut])
        first.settle()
        assert first.out["fix"], "the first node never initialized"
    finally:
        first.close()
    second = Harness(auto)
    try:
        second.feed(imu[cut:], [(k - cut, f, v) for k, f, v in gnss if k >= cut])
        second.settle()
        st, kv = second.diagnostics()
        t, err = _errors(d, second)
        assert t[0] >= 30.0 and t[0] < 31.0          # initialized within 1 s of driving data
        back = _back_after(t, err, 30.0)
        print(f"\nnode restarted at 30 s: first output {t[0] - 30.0:.2f} s after, back "
              f"below {BACK_M} m {back:.2f} s after; end error {err[-1]:.3f} m")
        assert back < 10.0 and err[-1] < 0.3 and _finite_outputs(second)
    finally:
        second.close()


def test_an_incompatible_qos_peer_is_reported(ros):
    """A reliable-inputs node and a best-effort IMU publisher cannot be matched (no message
    would ever flow); nor can a subscriber asking the odometry for TRANSIENT_LOCAL. Both
    are counted, logged and make the diagnostics WARN."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from nav_msgs.msg import Odometry
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu
    h = Harness({"reliable_inputs": True})
    try:
        best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        h.tester.create_publisher(Imu, "imu/data", best_effort)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        h.tester.create_subscription(Odometry, "odometry/filtered", lambda m: None, latched)
        # named as the graph names them (the namespace and any remap applied)
        keys = (f"incompatible qos: {h.ns}/imu/data (RELIABILITY)",
                f"incompatible qos: {h.ns}/odometry/filtered (DURABILITY)")
        assert h.spin_until(lambda: all(h.node.counts.get(k) for k in keys), 10.0), \
            h.node.counts
        st, kv = h.diagnostics()
        assert st.level == DiagnosticStatus.WARN
        assert all(k in st.message for k in keys), st.message
    finally:
        h.close()


# ---------------------------------------------------------------------------------- files
@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """A good bag and its damaged variants: truncated, empty, without IMU, the IMU topic
    carrying another type."""
    import shutil

    from ins_gnss_fusion.data import bag_write
    from short_bags import copy_bag
    root = tmp_path_factory.mktemp("bags")
    rng = np.random.default_rng(2)
    n = 400
    t = 1000.0 + np.arange(n) * 0.005
    imu = bag_write.ImuSeries(t=t, gyro=rng.normal(0, 1e-3, (n, 3)),
                              accel=np.tile([0.0, 0.0, 9.8], (n, 1)) + rng.normal(0, 1e-2, (n, 3)),
                              gyro_cov=np.eye(3) * 1e-6, accel_cov=np.eye(3) * 1e-4)
    fixes = bag_write.FixSeries(t=1000.0 + np.arange(10) * 0.2,
                                llh=np.tile([0.786, 0.1336, 300.0], (10, 1)), cov_ned=np.eye(3))
    bag_write.write_bag(root / "ok", imu, fixes, None)
    shutil.copytree(root / "ok", root / "truncated")
    f = next((root / "truncated").glob("*.mcap"))
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])

    def copy(dst, **how):
        copy_bag(root / "ok", root / dst, **how)
    copy("no_imu", keep=lambda topic: topic != "/imu/data")
    copy("empty", empty=True)
    copy("wrong_type", keep=lambda topic: topic != "/imu/data",
         rename={"/gnss/fix_raw": "/imu/data"})
    return root


@pytest.mark.parametrize("bag, words", [
    ("truncated", "cannot open the bag"),
    ("empty", "no messages on /imu/data"),
    ("no_imu", "no IMU topic /imu/data (has /gnss/fix_raw"),
    ("wrong_type", "/imu/data carries sensor_msgs/msg/NavSatFix, not an IMU message"),
])
@pytest.mark.parametrize("command", ["replay", "calibrate"])
def test_a_damaged_bag_gives_one_line_and_status_2(bags, bag, words, command, tmp_path,
                                                   capsys):
    out = tmp_path / "out"
    argv = ([command, str(bags / bag), "--out", str(out)] if command == "replay" else
            [command, str(bags / bag), "--out", str(out) + ".yaml"])
    if command == "calibrate" and bag == "empty":
        words = "no IMU messages on /imu/data"
    if command == "calibrate" and bag == "no_imu":
        words = "no IMU topic /imu/data (--imu-topic); it has no IMU topic; its topics: " \
                "/gnss/fix_raw"
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    assert "Traceback" not in err[0] and err[0].count(str(bags / bag)) == 1
    assert not out.exists() and not (tmp_path / "out.yaml").exists()


@pytest.mark.parametrize("text, words", [
    ("outages:\n  - start: 10\n    duration: [60\n", "invalid YAML (line 4)"),
    ("outages:\n  - start: ten\n    duration: 60\n", "missing key 'time_reference'"),
    ("time_reference: first_imu\noutages:\n  - {start: 10, duration: -5}\n",
     "duration must be positive"),
])
def test_a_malformed_outage_file_gives_one_line(text, words, tmp_path, capsys):
    f = tmp_path / "outages.yaml"
    f.write_text(text)
    assert cli.main(["run", "--outages", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err


@pytest.mark.parametrize("body, words", [
    ("    imu:\n      gyro_arww: [0.1, 0.1, 0.1]\n", "unknown parameter(s): imu.gyro_arww"),
    ("    output_rate: \"10 Hz\"\n", "output_rate: invalid value '10 Hz' (expected a number, "
                                   "unit Hz)"),
    ("    filter:\n      max_imu_gap: 100ms\n", "filter.max_imu_gap: invalid value '100ms'"),
])
def test_a_bad_parameters_file_is_refused_offline_and_by_the_node(body, words, tmp_path,
                                                                  capsys):
    import subprocess
    import sys
    f = tmp_path / "params.yaml"
    f.write_text("ins_gnss_fusion:\n  ros__parameters:\n" + body)
    assert cli.main(["run", "--params", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    r = subprocess.run([sys.executable, "-m", "ins_gnss_fusion.ros.fusion_node", "--ros-args",
                        "--params-file", str(f)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1, r.stderr
    lines = [ln for ln in (r.stderr + r.stdout).splitlines() if "[ins_gnss_fusion]" in ln]
    assert len(lines) == 1 and "[ERROR]" in lines[0], lines
    assert words.split(":")[0] in lines[0], lines
