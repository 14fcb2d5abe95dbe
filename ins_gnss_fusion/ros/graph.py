"""The live graph of ``ins-gnss-fusion replay``: four processes and a monitor.

The graph is four processes, each started with its own parameters and the same
``ROS_DOMAIN_ID`` (the caller's, or one derived from this process id) with discovery kept
on this machine::

    bag_player --/imu/data-----------------------------------> fusion_node --> bag_recorder
               --/gnss/fix_raw, /gnss/vel_raw--> outage_injector --/gnss/fix, /gnss/vel-->

Any rosbag2 with an IMU, a NavSatFix and optionally a twist topic plays, under the names the
user gives (the player remaps them onto the graph's). The player starts once every
subscription is seen in the graph; when it has published the bag and every reader has
acknowledged it, the node's ``sort_window`` is set to 0 (it processes what it holds at
once) and the graph is stopped once the node's next report after that has come. The
processes run with a Fast DDS profile of 20 ms heartbeats (``fastdds_replay.xml``): a
sample lost on the way is repaired within milliseconds instead of the default 3 s, which at
the replay's speed would be minutes of bag time; its participants announce themselves every
250 ms, so that the graph is seen within a second of its start. A fix that still reaches the node after the IMU has passed it is counted in its
diagnostics ('late fixes').
"""
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ..config import write_params_file

#: topics the player sends (the ground truth stays in the bag: the evaluation reads it); the
#: wheel odometry only with wheel.enabled, straight to the node's wheel/odometry input
PLAYED = ("/imu/data", "/gnss/fix_raw", "/gnss/vel_raw", "/wheel/odometry")
#: topics the recorder keeps: the node's outputs and what the injector let through
RECORDED = ("/odometry/filtered", "/fix/filtered", "/imu/bias/gyro", "/imu/bias/accel",
            "/diagnostics", "/gnss/outage", "/gnss/fix")


#: DiagnosticStatus levels by name
LEVEL_NAMES = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}

#: the fusion node's sort window in a replay (s: the injector may fall seconds behind when
#: the two cores are busy), the injector's queue depth (messages), the node's input queue
#: (s) and the IMU history it keeps for fixes that still come late (s)
SORT_WINDOW = 5.0
QUEUE_SIZE = 4000
QUEUE_TIME = 20.0
#: the player's rate (x real time) until the node's first output (bag_player docstring):
#: the sort window and the history then still give a relayed fix 1.2 s and 2.5 s of wall
#: time to come, and the input queue holds 20 s of IMU the node may fall behind by
PACE_INITIAL_RATE = 4.0
HISTORY = 10.0


#: the Fast DDS profile of the graph's processes (20 ms heartbeats: see the file)
FASTDDS_PROFILE = Path(__file__).resolve().parent / "fastdds_replay.xml"
PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


class ReplayError(RuntimeError):
    """A process of the graph failed or the replay did not complete."""


def ros_env(base=None):
    """Environment for every DDS process: localhost discovery, one domain, the profile.

    One domain for the graph, the replay's Fast DDS profile.
    """
    env = dict(os.environ if base is None else base)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    env.setdefault("PYTHONUNBUFFERED", "1")
    # fast repair of a lost sample (see the profile) unless the caller chose a profile of
    # their own: Fast DDS 2 (Jazzy) reads the first variable, Fast DDS 3 the second
    if not any(env.get(k) for k in PROFILE_VARIABLES):
        if not FASTDDS_PROFILE.is_file():
            raise ReplayError(f"{FASTDDS_PROFILE}: the replay's Fast DDS profile is missing "
                              f"(reinstall the package)")
        for k in PROFILE_VARIABLES:
            env[k] = str(FASTDDS_PROFILE)
    return env


def _exe(name):
    """The console script beside this interpreter (the venv's), else on PATH."""
    cand = Path(sys.executable).with_name(name)
    return str(cand) if cand.exists() else name


class Graph:
    """The four processes; logs go to ``out/logs``; always torn down on exit."""

    def __init__(self, out, env):
        self.out = Path(out)
        self.env = env
        self.logs = self.out / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs = {}
        self.cpu = {}          # name -> CPU seconds (user + system), last sampled

    def sample_cpu(self):
        """Note each live process's CPU time so far (from /proc; nothing elsewhere)."""
        tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        for name, (p, _) in self.procs.items():
            if p.poll() is not None:       # reaped: its pid may belong to another now
                continue
            try:
                with open(f"/proc/{p.pid}/stat", "rb") as fh:
                    fields = fh.read().rsplit(b")", 1)[1].split()
            except OSError:
                continue
            self.cpu[name] = (int(fields[11]) + int(fields[12])) / tick

    def start(self, name, argv):
        log = open(self.logs / f"{name}.log", "wb")
        self.procs[name] = (subprocess.Popen(argv, env=self.env, stdout=log,
                                             stderr=subprocess.STDOUT,
                                             start_new_session=True), log)

    def check_alive(self):
        for name, (p, _) in self.procs.items():
            if p.poll() is not None and name != "player":
                raise ReplayError(f"{name} exited early with status {p.returncode}; "
                                  f"see {self.logs / (name + '.log')}")

    def stop(self, *names, timeout=20.0):
        """SIGINT to each of ``names`` at once, then wait for them all.

        Each killed after ``timeout`` s in all; returns the exit status of the last one.
        """
        for name in names:
            p, _ = self.procs[name]
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        code = None
        for name in names:
            p, log = self.procs[name]
            try:
                p.wait(max(deadline - time.monotonic(), 0.0))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            log.close()
            code = p.returncode
        return code

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop(*self.procs, timeout=5.0)


#: subscriptions that must exist before the bag starts: (topic, how many)
READY = (("/imu/data", 1),            # fusion node
         ("/gnss/fix_raw", 1), ("/gnss/vel_raw", 1),      # injector
         ("/gnss/fix", 2), ("/gnss/vel", 1),              # fusion node (+ recorder)
         ("/odometry/filtered", 1), ("/fix/filtered", 1), ("/gnss/outage", 1))   # recorder


def _float_list(values):
    return "[" + ",".join(repr(float(v)) for v in values) + "]"


class Monitor:
    """A node of the replay's own in the graph's domain.

    It sees the graph (who subscribed) and asks the fusion node to finish when the bag is
    done. Its DDS participant lives from ``__enter__`` to ``__exit__``; the caller's
    environment is left as it was.
    """

    def __init__(self, env):
        self.env = env

    def __enter__(self):
        import rclpy
        # (Fast DDS reads the profile once per process: for the monitor's announcements it
        # applies when its participant is this process's first, as in the replay command)
        saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID",
                                                "ROS_AUTOMATIC_DISCOVERY_RANGE",
                                                *PROFILE_VARIABLES) if k in self.env}
        os.environ.update({k: self.env[k] for k in saved})
        try:
            self.ctx = rclpy.Context()
            rclpy.init(context=self.ctx)
            try:
                self._start_node()
            except BaseException:
                rclpy.try_shutdown(context=self.ctx)
                raise
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        return self

    def _start_node(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        self.node = rclpy.create_node("replay_monitor", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.node_diagnostics = {}
        self.diagnostics_time = None        # (monotonic s) when the last report came
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics,
                                      QoSProfile(depth=10,
                                                 reliability=ReliabilityPolicy.RELIABLE))

    def _on_diagnostics(self, msg):
        for st in msg.status:
            if st.name.startswith("ins_gnss_fusion"):
                self.node_diagnostics = {v.key: v.value for v in st.values}
                self.diagnostics_time = time.monotonic()

    def __exit__(self, *exc):
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)

    def wait_for_fixes(self, graph, expected, timeout=10.0):
        """Block until the fusion node reports that it received ``expected`` fixes.

        It reports in its 1 Hz diagnostics: the player's readers have acknowledged
        everything, but the injector's relay to the node is one more hop. Returns whether it
        did.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            graph.check_alive()
            got = self.node_diagnostics.get("gnss fixes received")
            if got is not None and int(got) >= expected:
                return True
            self.executor.spin_once(timeout_sec=0.1)
        return False

    def wait_for_graph(self, graph, ready=READY, timeout=60.0):
        """Block until the node, the injector and the recorder have all subscribed.

        Seen from the ROS graph, so that the first messages of the bag are not lost to
        discovery.
        """
        deadline = time.monotonic() + timeout
        while True:
            missing = [t for t, n in ready if self.node.count_subscribers(t) < n]
            if not missing:
                return
            graph.check_alive()
            if time.monotonic() > deadline:
                raise ReplayError("the graph did not come up within "
                                  f"{timeout:.0f} s (no subscriber on {', '.join(missing)})")
            time.sleep(0.1)

    def wait_for_final_report(self, graph, after, timeout):
        """Block until a report of the node comes later than ``after`` (monotonic s).

        At most ``timeout`` s; returns whether it came. Once the node has taken
        ``sort_window:=0`` it has processed all it held, so a report published after that is
        the final state the replay's counts are taken from (``after`` leaves out one still on
        its way).
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            graph.check_alive()
            t = self.diagnostics_time
            if t is not None and t > after:
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return False

    def finish_node(self, timeout=10.0):
        """Set the fusion node's ``sort_window`` to 0, so that it processes all it holds.

        It processes all its sort window holds in taking the parameter, instead of waiting
        for its input to be idle for twice the window. Returns whether the node accepted.
        """
        import rclpy
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient
        # (its service clients belong to the monitor's node and go with it)
        client = AsyncParameterClient(self.node, "ins_gnss_fusion")
        if not client.wait_for_services(timeout_sec=timeout):
            return False
        future = client.set_parameters([Parameter("sort_window", value=0.0)])
        rclpy.spin_until_future_complete(self.node, future, executor=self.executor,
                                         timeout_sec=timeout)
        res = future.result() if future.done() else None
        return bool(res is not None and all(r.successful for r in res.results))


def _forward_progress(path, seen, log):
    """Show the player's progress lines (it logs every 10 %) as they come."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return seen
    for line in lines[seen:]:
        if "%" in line and "messages" in line:
            log("replay: " + line.split("]: ", 1)[-1].strip() + " of the bag played")
    return len(lines)


def run_graph(bag, out, values, arrays, schedule_file=None, rate="max", topics=PLAYED,
              timeout=3600.0, log=print):
    """Play ``bag`` through the graph into ``out``; a dict with the run's figures.

    The fusion node runs with the parameters ``values`` (validated,
    :func:`ins_gnss_fusion.app.bag_run.replay_values`).

    ``arrays``: the bag's (``read_bag_arrays``); ``schedule_file``: outage YAML or None for
    no outage; ``rate``: 'max' (lossless, as fast as the graph keeps up) or a factor of real
    time; ``topics``: the bag's IMU, fix, velocity and wheel odometry topics (played under
    the graph's names :data:`PLAYED`; the wheel odometry only with ``wheel.enabled``).
    """
    out = Path(out)
    t_first = float(arrays["imu"]["t"][0])
    out.mkdir(parents=True, exist_ok=True)
    present = [(b, name) for b, name in zip(topics, PLAYED) if b in arrays["topics"]
               and (name != PLAYED[3] or values.get("wheel.enabled"))]
    ready = READY + tuple((name, 1) for _, name in present if name == PLAYED[3])
    env = ros_env()
    node_yaml = out / "fusion_node.params.yaml"
    write_params_file(node_yaml, values, ["the fusion node's parameters in this replay"])
    out_bag = out / "output_bag"
    player_rate = 0.0 if rate == "max" else float(rate)
    with Graph(out, env) as g, Monitor(env) as monitor:
        g.start("recorder", [_exe("bag_recorder"), "--ros-args",
                             "-p", f"output:={out_bag}",
                             "-p", f"topics:=[{','.join(RECORDED)}]",
                             "-p", "stop_after_idle:=0.0"])
        g.start("fusion_node", [_exe("fusion_node"), "--ros-args",
                                "--params-file", str(node_yaml)])
        # the schedule in the bag's own time base: the injector then needs no IMU stream
        inj = [_exe("outage_injector"), "--ros-args", "-p", "time_reference:=absolute",
               "-p", "reliable_inputs:=true", "-p", f"queue_size:={QUEUE_SIZE}"]
        if schedule_file:
            from ..data.outages import load_outages
            starts, ends = load_outages(schedule_file).absolute(t_first)
            inj += ["-p", f"outage_starts:={_float_list(starts)}",
                    "-p", f"outage_durations:={_float_list(ends - starts)}"]
        g.start("injector", inj)
        monitor.wait_for_graph(g, ready)
        t0 = time.monotonic()
        g.sample_cpu()
        cpu_at_start = dict(g.cpu)
        # the node's inputs are best effort with a finite queue: in the lossless mode the
        # player is paced by the node's own output stamps (at most 0.5 s of bag time ahead)
        player = [_exe("bag_player"), "--ros-args",
                  "-p", f"bag:={Path(bag).resolve()}",
                  "-p", f"rate:={player_rate}",
                  "-p", f"topics:=[{','.join(b for b, _ in present)}]",
                  "-p", f"wait_topics:=[{','.join(b for b, _ in present)}]",
                  "-p", "exit_when_done:=true"]
        for bag_topic, graph_topic in present:     # the bag's names onto the graph's
            if bag_topic != graph_topic:
                player += ["-r", f"{bag_topic}:={graph_topic}"]
        if rate == "max":
            # the node's outputs trail its input by the sort window: the lead allows for it
            lead = float(values["sort_window"]) + 0.5
            player += ["-p", "pace_topic:=/odometry/filtered", "-p", f"pace_max_lead:={lead}",
                       # until the node publishes (it may be initializing from the bag):
                       # 2x real time, so that relayed fixes keep within its sort window
                       "-p", f"pace_initial_rate:={PACE_INITIAL_RATE}",
                       # (the node's progress follows its IMU's stamps)
                       "-p", f"pace_input_topic:={topics[0]}"]
        g.start("player", player)
        player = g.procs["player"][0]
        seen = 0
        while player.poll() is None:
            g.check_alive()
            if time.monotonic() - t0 > timeout:
                raise ReplayError(f"replay did not finish within {timeout:.0f} s")
            seen = _forward_progress(g.logs / "player.log", seen, log)
            g.sample_cpu()
            time.sleep(0.2)
        _forward_progress(g.logs / "player.log", seen, log)
        wall = time.monotonic() - t0
        # CPU seconds each process spent while the bag played (start-up excluded)
        cpu = {n: c - cpu_at_start.get(n, 0.0) for n, c in g.cpu.items()}
        if player.returncode != 0:
            raise ReplayError(f"bag_player failed with status {player.returncode}; see "
                              f"{g.logs / 'player.log'}")
        if "all acknowledged NOT" in (g.logs / "player.log").read_text(errors="replace"):
            log("replay: warning: not every reader acknowledged every message the player "
                "sent (see logs/player.log); the counts below tell what arrived")
        # the player's readers have acknowledged every message; the fixes the injector
        # relays must reach the node too. Then the node processes its sort window at once
        # and reports (at diagnostics_rate): the first report after that, then stop
        from .fusion_node import IDLE_FLUSH
        relayed = _fixes_let_through(arrays, schedule_file, t_first)
        if not monitor.wait_for_fixes(g, relayed):
            log(f"replay: the fusion node did not report the {relayed} fixes the injector "
                f"lets through within 10 s")
        finished = monitor.finish_node()
        if finished:
            # the node processed its sort window in taking the parameter, and settles the
            # rest (the last gap, held-back fixes) at its idle flush, IDLE_FLUSH after its
            # last input and one idle timer period (IDLE_FLUSH / 2) at most later, which
            # reports; a report after that is the final state
            period = 1.0 / float(values.get("diagnostics_rate") or 1.0)
            settled = 1.5 * IDLE_FLUSH
            if not monitor.wait_for_final_report(g, time.monotonic() + settled,
                                                 settled + period + 0.5):
                log("replay: no report of the fusion node after it finished; the counts are "
                    "those of its last one")
        else:                       # it flushes by itself once idle for twice its window
            log("replay: the fusion node did not take sort_window:=0; waiting for its "
                "idle flush")
            time.sleep(max(IDLE_FLUSH, 2 * float(values["sort_window"])) + 1.5)
        g.stop("fusion_node", "injector")
        codes = {name: g.procs[name][0].returncode for name in ("fusion_node", "injector")}
        time.sleep(0.5)
        codes["recorder"] = g.stop("recorder")
    bad = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT, 130)}
    if bad:
        raise ReplayError(f"graph processes ended with errors: {bad}; logs in {out / 'logs'}")
    return {"output_bag": out_bag, "wall_time_s": wall, "node_params": values,
            "cpu_s": cpu, "finished_by_parameter": finished,
            "arrays": arrays, "t_first_imu": t_first, "counts": _counts(out_bag, arrays)}


def _fixes_let_through(arrays, schedule_file, t_first):
    """How many of the bag's fixes the injector passes on (outside the outages)."""
    t = np.asarray(arrays["gnss"]["t"], dtype=float)
    if not schedule_file:
        return int(len(t))
    from ..data.outages import load_outages
    return int(np.count_nonzero(~load_outages(schedule_file).in_outage(t, t_first)))


def message_pattern(message):
    """A diagnostics message, its figures as ``N``: the reports saying the same thing.

    ``no GNSS update for 52.8 s (over diagnostics_gnss_timeout, 10 s)`` and the same for
    27.3 s are one kind of report (a name's digits, ``imu_link_2``, ``/2d_pose``, stay).
    """
    return re.sub(r"(?<![\w/.])\d+(\.\d+)?", "N", message)


def _counts(out_bag, arrays):
    """Messages in (the bag) and out (the recorded graph), and what the node took.

    What the node says it took, in its last diagnostics.
    """
    from ..data.bag_read import iter_bag
    from ..data.cdr import typestore
    n_odom = n_relayed = 0
    last_diag = None
    levels, messages, waiting = {}, {}, 0
    for topic, msgtype, _, data in iter_bag(out_bag, topics=["/odometry/filtered",
                                                               "/diagnostics", "/gnss/fix"]):
        if topic == "/odometry/filtered":
            n_odom += 1
        elif topic == "/gnss/fix":
            n_relayed += 1
        else:
            msg = typestore().deserialize_cdr(data, msgtype)
            for st in msg.status:
                if st.name.endswith(": filter"):      # the fusion node's
                    last_diag = st
                    if {v.key: v.value for v in st.values}.get("state") != "running":
                        waiting += 1
                        continue
                    name = LEVEL_NAMES.get(int(st.level), "?")
                    levels[name] = levels.get(name, 0) + 1
                    if name != "OK":
                        said = message_pattern(st.message)
                        messages[said] = messages.get(said, 0) + 1
    kv = {}
    if last_diag is not None:
        kv = {v.key: v.value for v in last_diag.values}
    return {"imu_in": int(len(arrays["imu"]["t"])), "fix_in": int(len(arrays["gnss"]["t"])),
            "imu_node": int(kv.get("imu received", -1)),
            "fix_relayed": n_relayed, "fix_node": int(kv.get("gnss fixes received", -1)),
            "wheel_in": int(len((arrays.get("wheel") or {}).get("t", ()))),
            "wheel_node": int(kv.get("wheel received", 0)),
            "odometry_out": n_odom, "node_diagnostics": kv, "diagnostics_levels": levels,
            "diagnostics_initializing": waiting,
            "diagnostics_messages": dict(sorted(messages.items(), key=lambda m: -m[1])[:10])}
