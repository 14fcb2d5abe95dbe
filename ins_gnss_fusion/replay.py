"""``ins-gnss-fusion replay``: a bag through the live ROS 2 graph, then the evaluation.

The graph is four processes, each started with its own parameters and the same
``ROS_DOMAIN_ID`` (the caller's, or one derived from this process id) with discovery kept
on this machine::

    bag_player --/imu/data-----------------------------------> fusion_node --> bag_recorder
               --/gnss/fix_raw, /gnss/vel_raw--> outage_injector --/gnss/fix, /gnss/vel-->

Any rosbag2 with an IMU, a NavSatFix and optionally a twist topic plays, under the names the
user gives (the player remaps them onto the graph's). The fusion node either initializes
itself from the bag (``init="auto"``: levelling at a standstill, heading from the GNSS
course; the default when the bag has no ground truth) or starts from the bag's first
ground-truth state (``init="truth"``, as the paper does: initial alignment is not treated).
A bag converted from the Turin dataset gets the paper's profile
(:func:`ins_gnss_fusion.data.turin.turin_parameters`) under the user's parameters; any other
bag only the user's. The node runs with ``sort_window`` so that it processes the messages in
stamp order, and the solution rate of the offline run; so a lossless replay gives the
offline numbers (:func:`offline_solution`). The recorder writes ``DIR/output_bag`` (MCAP); the solution rebuilt from it is
``DIR/solution.csv``, evaluated like ``run``'s; with ``--smooth`` the offline run, recorded,
is also smoothed (post-processing: :mod:`ins_gnss_fusion.smoothing`).

The player starts once every subscription is seen in the graph; when it has published the
bag and every reader has acknowledged it, the replay sets the node's ``sort_window`` to 0
(it processes what it holds at once) and stops the graph 2 s later. The processes run with
a Fast DDS profile of 20 ms heartbeats (``ros/fastdds_replay.xml``): a sample lost on the
way is repaired within milliseconds instead of the default 3 s, which at the replay's speed
would be minutes of bag time. A fix that still reaches the node after the IMU has passed
it is counted in its diagnostics ('late fixes'), and ``replay`` warns about it.
"""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from .frames import fix_status_usable

#: topics the player sends (the ground truth stays in the bag: the evaluation reads it)
PLAYED = ("/imu/data", "/gnss/fix_raw", "/gnss/vel_raw")
#: topics the recorder keeps: the node's outputs and what the injector let through
RECORDED = ("/odometry/filtered", "/fix/filtered", "/imu/bias/gyro", "/imu/bias/accel",
            "/diagnostics", "/gnss/outage", "/gnss/fix")


#: the fusion node's sort window in a replay (s: the injector may fall seconds behind when
#: the two cores are busy), the injector's queue depth (messages), the node's input queue
#: (s) and the IMU history it keeps for fixes that still come late (s)
SORT_WINDOW = 5.0
QUEUE_SIZE = 4000
QUEUE_TIME = 20.0
#: the player's rate (x real time) until the node's first output (bag_player docstring)
PACE_INITIAL_RATE = 2.0
HISTORY = 10.0


#: the Fast DDS profile of the graph's processes (20 ms heartbeats: see the file)
FASTDDS_PROFILE = Path(__file__).resolve().parent / "ros" / "fastdds_replay.xml"
PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


class ReplayError(RuntimeError):
    """A process of the graph failed or the replay did not complete."""


class ReplayInputError(ReplayError):
    """The replay's parameters or choices are refused (nothing was made or started)."""


def ros_env(base=None):
    """Environment for every DDS process: localhost discovery, one domain for the graph,
    the replay's Fast DDS profile."""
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


def node_parameters(truth0, t_first_imu, user_values, output_rate):
    """The fusion node's parameters for a replay: the user's, plus the initial state
    (``truth0`` = (llh, vel_n, quat) at ``t_first_imu``; None: ``initial_state.mode: auto``)."""
    values = replay_settings(user_values, output_rate)
    if truth0 is None:
        values["initial_state.mode"] = "auto"
        return values
    from .core.attitude import euler_from_quat
    llh, vel, quat = truth0
    euler = euler_from_quat(np.asarray(quat, dtype=float))
    values.update({
        "initial_state.mode": "parameters",
        "initial_state.t": float(t_first_imu),
        "initial_state.lat": float(np.degrees(llh[0])),
        "initial_state.lon": float(np.degrees(llh[1])),
        "initial_state.h": float(llh[2]),
        "initial_state.vel_ned": [float(v) for v in vel],
        "initial_state.rpy": [float(v) for v in euler],
        "datum": [float(np.degrees(llh[0])), float(np.degrees(llh[1])), float(llh[2])],
    })
    return values


def replay_settings(user_values, output_rate):
    """The user's values with what a lossless replay needs of the node (rate, window,
    queues, history, reliable inputs)."""
    values = dict(user_values)
    values.update({
        "output_rate": float(output_rate),
        # long enough that a fix relayed by the injector reaches the node before the IMU
        # has passed it, even while the graph is still connecting
        "sort_window": max(float(values.get("sort_window", 0.0)), SORT_WINDOW),
        # the player may lead by sort_window + 0.5 s: the input queues must hold that much
        # so that nothing is dropped
        "queue_time": max(float(values.get("queue_time", 0.0)), QUEUE_TIME),
        "filter.history": max(float(values.get("filter.history", 0.0)), HISTORY),
        "reliable_inputs": True,
    })
    return values


def _params_file(path, node, values):
    from .config import nest
    with open(path, "w", encoding="utf-8") as fh:
        yaml.safe_dump({node: {"ros__parameters": nest(values)}}, fh, sort_keys=False)
    return path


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

    def stop(self, name, timeout=20.0):
        p, log = self.procs[name]
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        log.close()
        return p.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        for name in list(self.procs):
            self.stop(name, timeout=5.0)


#: subscriptions that must exist before the bag starts: (topic, how many)
READY = (("/imu/data", 1),            # fusion node
         ("/gnss/fix_raw", 1), ("/gnss/vel_raw", 1),      # injector
         ("/gnss/fix", 2), ("/gnss/vel", 1),              # fusion node (+ recorder)
         ("/odometry/filtered", 1), ("/fix/filtered", 1), ("/gnss/outage", 1))   # recorder


def _float_list(values):
    return "[" + ",".join(repr(float(v)) for v in values) + "]"


class Monitor:
    """A node of the replay's own in the graph's domain: it sees the graph (who subscribed)
    and asks the fusion node to finish when the bag is done. Its DDS participant lives from
    ``__enter__`` to ``__exit__``; the caller's environment is left as it was."""

    def __init__(self, env):
        self.env = env

    def __enter__(self):
        import rclpy
        saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID",
                                                "ROS_AUTOMATIC_DISCOVERY_RANGE")}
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
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics,
                                      QoSProfile(depth=10,
                                                 reliability=ReliabilityPolicy.RELIABLE))

    def _on_diagnostics(self, msg):
        for st in msg.status:
            if st.name.startswith("ins_gnss_fusion"):
                self.node_diagnostics = {v.key: v.value for v in st.values}

    def __exit__(self, *exc):
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)

    def wait_for_fixes(self, graph, expected, timeout=10.0):
        """Block until the fusion node reports (in its 1 Hz diagnostics) that it received
        ``expected`` fixes: the player's readers have acknowledged everything, but the
        injector's relay to the node is one more hop. Returns whether it did."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            graph.check_alive()
            got = self.node_diagnostics.get("gnss fixes received")
            if got is not None and int(got) >= expected:
                return True
            self.executor.spin_once(timeout_sec=0.1)
        return False

    def wait_for_graph(self, graph, timeout=60.0):
        """Block until the node, the injector and the recorder have all subscribed (seen
        from the ROS graph), so that the first messages of the bag are not lost to
        discovery."""
        deadline = time.monotonic() + timeout
        while True:
            missing = [t for t, n in READY if self.node.count_subscribers(t) < n]
            if not missing:
                return
            graph.check_alive()
            if time.monotonic() > deadline:
                raise ReplayError("the graph did not come up within "
                                  f"{timeout:.0f} s (no subscriber on {', '.join(missing)})")
            time.sleep(0.1)

    def finish_node(self, timeout=10.0):
        """Set the fusion node's ``sort_window`` to 0: it processes all it holds at once
        (and the fixes still waiting for a velocity at its idle flush, IDLE_FLUSH s later)
        instead of waiting for its input to be idle for twice the window. Returns whether
        the node accepted."""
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


#: the graph's names of the played topics, in the order of PLAYED
GRAPH_TOPICS = PLAYED


def is_turin_bag(arrays):
    """Whether the bag is the Turin dataset converted by ``convert`` (its custom data says so:
    written by ``convert_dataset``; a vehicle profile along the Turin trajectory is not)."""
    custom = arrays.get("custom") or {}
    return "ins_gnss_fusion.dataset" in custom and \
        str(custom.get("ins_gnss_fusion.created_by", "")).endswith("convert_dataset")


def truth_state_at(truth, t, sampled=True):
    """(llh, vel_n, quat) of the bag's truth at ``t``: with ``sampled``, the truth's own sample
    when it has one at ``t`` (the trajectory a synthesized IMU was made from); else the state
    ``run`` starts from, the cubic spline of
    :func:`ins_gnss_fusion.pipeline.reference_state` through the truth's epochs (a 1 Hz
    reference, whose own velocity ``run`` does not use): so ``replay --init truth`` starts
    where ``run`` does."""
    from types import SimpleNamespace
    from .core.attitude import quat_from_euler
    from .pipeline import reference_state
    k = int(np.argmin(np.abs(truth["t"] - t)))
    if sampled and abs(truth["t"][k] - t) < 1e-9:
        return truth["llh"][k], truth["vel_n"][k], truth["quat"][k]
    e = truth["euler"]
    ref = SimpleNamespace(t=truth["t"], lat=truth["llh"][:, 0], lon=truth["llh"][:, 1],
                          h=truth["llh"][:, 2], roll=e[:, 0], pitch=e[:, 1], yaw=e[:, 2])
    llh, vel, euler = reference_state(ref, t)
    return llh, vel, quat_from_euler(euler)


def replay_values(arrays, params_file, init, output_rate, mount=None):
    """The node's parameters for a replay of ``arrays`` (read_bag_arrays) with ``init``
    'truth' or 'auto': the Turin profile for a Turin bag, the user's file, the replay's
    settings and, for 'truth', the initial state; ``mount`` (rad, the bag's ``/tf_static``,
    :func:`~ins_gnss_fusion.data.bag_read.static_mount`) is ``imu.mount_rpy`` unless the
    user's file gives it. ValueError for a bad choice or value."""
    from . import config
    from .data.turin import turin_parameters
    user = dict(turin_parameters()) if is_turin_bag(arrays) else {}
    user.update(config.load_params_file(params_file) if params_file else {})
    t_first = float(arrays["imu"]["t"][0])
    truth0 = None
    if init == "truth":
        truth = arrays.get("truth") or {}
        if not len(truth.get("t", ())) or not np.all(np.isfinite(truth["llh"][0])):
            raise ValueError("--init truth: the bag has no usable ground-truth topic "
                             "(/ground_truth/odometry with /ground_truth/fix); use --init auto")
        # a Turin bag of an IMU file carries the 1 Hz reference as its truth: run starts from
        # its spline; one of a synthesized IMU carries the trajectory itself
        custom = arrays.get("custom") or {}
        sampled = not is_turin_bag(arrays) or \
            str(custom.get("ins_gnss_fusion.imu_synthesized", "")).lower() == "true"
        truth0 = truth_state_at(truth, t_first, sampled)
    elif init != "auto":
        raise ValueError(f"--init {init}: expected auto or truth")
    if mount is not None and "imu.mount_rpy" not in user:
        user["imu.mount_rpy"] = [float(v) for v in mount]
    values = node_parameters(truth0, t_first, user, output_rate)
    config.validate(values)     # refuse bad parameters before starting anything
    return values


def run_replay(bag, out, schedule_file=None, rate="max", params_file=None, output_rate=10.0,
               timeout=3600.0, log=print, arrays=None, init="truth", topics=PLAYED):
    """Replay ``bag`` through the graph into ``out``; returns a dict with the run's figures.

    ``schedule_file``: outage YAML or None for no outage; ``rate``: 'max' (lossless, as fast
    as the graph keeps up) or a factor of real time; ``init``: 'truth' or 'auto'
    (:func:`replay_values`); ``topics``: the bag's IMU, fix and velocity topics (played
    under the graph's names /imu/data, /gnss/fix_raw, /gnss/vel_raw).
    """
    from .data.bag_read import read_bag_arrays, static_mount
    out = Path(out)
    if arrays is None:
        arrays = read_bag_arrays(bag, imu_topic=topics[0], fix_topic=topics[1],
                                 vel_topic=topics[2])
    t_first = float(arrays["imu"]["t"][0])
    tf = static_mount(bag, topics[0])
    try:
        values = replay_values(arrays, params_file, init, output_rate,
                               None if tf is None else tf[0])
    except ValueError as exc:
        raise ReplayInputError(str(exc)) from None
    if tf is not None:
        log(f"replay: {tf[1]} -> {tf[2]} in the bag's /tf_static: imu.mount_rpy "
            f"{np.degrees(tf[0]).round(2).tolist()} deg (unless the parameters give it)")
    out.mkdir(parents=True, exist_ok=True)     # (after the checks: nothing made for bad input)
    present = [(b, name) for b, name in zip(topics, GRAPH_TOPICS) if b in arrays["topics"]]
    env = ros_env()
    node_yaml = _params_file(out / "fusion_node.params.yaml", "ins_gnss_fusion", values)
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
            from .data.outages import load_outages
            starts, ends = load_outages(schedule_file).absolute(t_first)
            inj += ["-p", f"outage_starts:={_float_list(starts)}",
                    "-p", f"outage_durations:={_float_list(ends - starts)}"]
        g.start("injector", inj)
        monitor.wait_for_graph(g)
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
                       "-p", f"pace_initial_rate:={PACE_INITIAL_RATE}"]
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
        # relays must reach the node too. Then the node processes its sort window at once,
        # flushes the held fixes once idle for IDLE_FLUSH s and publishes its diagnostics
        # (also at 1 Hz): give it that long, then stop the graph
        from .ros.fusion_node import IDLE_FLUSH
        relayed = _fixes_let_through(arrays, schedule_file, t_first)
        if not monitor.wait_for_fixes(g, relayed):
            log(f"replay: the fusion node did not report the {relayed} fixes the injector "
                f"lets through within 10 s")
        finished = monitor.finish_node()
        if finished:
            time.sleep(IDLE_FLUSH + 1.5)
        else:                       # it flushes by itself once idle for twice its window
            log("replay: the fusion node did not take sort_window:=0; waiting for its "
                "idle flush")
            time.sleep(max(IDLE_FLUSH, 2 * float(values["sort_window"])) + 1.5)
        codes = {name: g.stop(name) for name in ("fusion_node", "injector")}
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
    from .data.outages import load_outages
    return int(np.count_nonzero(~load_outages(schedule_file).in_outage(t, t_first)))


def _counts(out_bag, arrays):
    """Messages in (the bag) and out (the recorded graph), and what the node says it took
    (its last diagnostics)."""
    from .data.bag_read import iter_bag
    from .data.cdr import typestore
    n_odom = n_relayed = 0
    last_diag = None
    for topic, msgtype, _, data in iter_bag(out_bag, topics=["/odometry/filtered",
                                                               "/diagnostics", "/gnss/fix"]):
        if topic == "/odometry/filtered":
            n_odom += 1
        elif topic == "/gnss/fix":
            n_relayed += 1
        else:
            last_diag = (msgtype, data)
    if last_diag is not None:
        last_diag = typestore().deserialize_cdr(last_diag[1], last_diag[0])
    kv = {}
    if last_diag is not None and last_diag.status:
        kv = {v.key: v.value for v in last_diag.status[0].values}
    return {"imu_in": int(len(arrays["imu"]["t"])), "fix_in": int(len(arrays["gnss"]["t"])),
            "imu_node": int(kv.get("imu received", -1)),
            "fix_relayed": n_relayed, "fix_node": int(kv.get("gnss fixes received", -1)),
            "odometry_out": n_odom, "node_diagnostics": kv}


def offline_solution(arrays, values, schedule, t_first, output_rate):
    """The solution of :func:`offline_run`: what the replay must reproduce."""
    return offline_run(arrays, values, schedule, t_first, output_rate).solution


def offline_run(arrays, values, schedule, t_first, output_rate, record=False,
                engine_factory=None):
    """The offline run on the bag's own arrays with the node's parameters, as the pipeline's
    :class:`~ins_gnss_fusion.pipeline.RunResult`. With ``initial_state.mode: parameters`` it
    starts at ``t_first`` from the stated state; with ``auto`` the engine initializes itself
    from the same samples as the node. A fix the node would refuse (STATUS_NO_FIX, or a
    status below STATUS_UNKNOWN: :func:`ins_gnss_fusion.frames.fix_status_problem`) is left
    out here too, and a fix or velocity without covariance gets the configured one, as at
    the node's edge.

    ``record``: ``extras['record']`` holds the step record of the filter running at the end
    (as :func:`ins_gnss_fusion.pipeline.run_filter`); ``engine_factory(params)`` builds the
    :class:`~ins_gnss_fusion.fusion.FusionEngine` (default: one at ``output_rate`` that
    records when ``record``; a factory's must record for ``record`` to give one)."""
    from . import config, pipeline
    from .core.initialization import from_parameters
    from .fusion import FusionEngine
    params = config.validate(values)
    imu = arrays["imu"]
    ms = bag_measurements(arrays["gnss"], params, schedule, t_first)
    engine = FusionEngine(params, output_rate=output_rate, record=record) \
        if engine_factory is None else engine_factory(params)
    if params.init.mode == "parameters":
        _, nav, P0 = from_parameters(params.init, params.imu)
        engine.start(t_first, nav, P0)
    result = pipeline.run_engine(engine, imu["t"], imu["gyro"], imu["accel"], ms)
    if record:
        result.extras["record"] = pipeline.step_record(engine)
    return result


def outages_not_aided(sol, schedule, t_first):
    """``sol`` with ``gnss_on`` 0 inside the scheduled outages, as in ``run``: not GNSS-aided
    even in the second after the outage's last fix (in place; returns ``sol``)."""
    if len(schedule) and len(sol["t"]):
        sol["gnss_on"] = np.where(schedule.in_outage(sol["t"], t_first), 0.0, sol["gnss_on"])
    return sol


def bag_measurements(gnss, params, schedule, t_first):
    """The bag's GNSS as measurements (position and velocity, each at its own stamp, outside
    the outages), in (stamp, kind) order."""
    from .core.measurements import GnssPosition, GnssVelocity
    lever = params.gnss.lever_arm_b
    ms = []
    for key, tk, cls, std, use in (("llh", "t", GnssPosition, params.gnss.pos_std, True),
                                   ("vel_n", "vel_t", GnssVelocity, params.gnss.vel_std,
                                    params.gnss.use_velocity)):
        if not use or key not in gnss:
            continue
        t = np.asarray(gnss[tk], dtype=float)
        keep = ~schedule.in_outage(t, t_first) if len(schedule) else np.ones(len(t), bool)
        if key == "llh":
            keep &= fix_status_usable(gnss["status"])       # the node's rule
        covs = gnss["pos_cov_ned" if key == "llh" else "vel_cov_ned"]
        default = np.diag(np.square(std))
        for i in np.flatnonzero(keep):
            cov = covs[i] if np.any(covs[i]) else default
            ms.append(cls(float(t[i]), gnss[key][i], cov, lever))
    ms.sort(key=lambda m: (m.t, m.order))
    return ms


def compare_solutions(replayed, offline):
    """Largest differences on the common stamps: position (m), attitude (rad)."""
    from .core import earth
    from .core.attitude import quat_conj, quat_from_euler, quat_mult, rotvec_from_quat
    ta, tb = np.round(replayed["t"], 6), np.round(offline["t"], 6)
    common, ia, ib = np.intersect1d(ta, tb, return_indices=True)
    if not len(common):
        return {"rows_compared": 0, "rows_replay": int(len(ta)), "rows_offline": int(len(tb))}

    def llh(s, i):
        return np.column_stack([s["lat"][i], s["lon"][i], s["h"][i]])

    def quat(s, i):
        return quat_from_euler(np.column_stack([s["roll"][i], s["pitch"][i], s["yaw"][i]]))
    dpos = np.linalg.norm(earth.llh_delta_to_ned(llh(replayed, ia), llh(offline, ib)), axis=1)
    datt = np.linalg.norm(rotvec_from_quat(quat_mult(quat(replayed, ia),
                                                     quat_conj(quat(offline, ib)))), axis=1)
    return {"rows_compared": int(len(common)), "rows_replay": int(len(ta)),
            "rows_offline": int(len(tb)), "max_position_diff_m": float(dpos.max()),
            "max_attitude_diff_rad": float(datt.max())}


def recorded_stamps(bag, topic):
    """Header stamps (s, sorted) of the messages of ``topic`` in a bag, read straight from
    the CDR bytes (:func:`ins_gnss_fusion.data.cdr.header_stamp`; deserialized when not
    plain CDR)."""
    from .data.bag_read import iter_bag
    from .data.cdr import header_stamp, typestore
    out = []
    for _, msgtype, _, data in iter_bag(bag, topics=[topic]):
        stamp = header_stamp(data)
        if stamp is None:
            header = typestore().deserialize_cdr(data, msgtype).header
            stamp = (header.stamp.sec, header.stamp.nanosec)
        out.append(stamp[0] + stamp[1] * 1e-9)
    return np.sort(np.array(out, dtype=float))
