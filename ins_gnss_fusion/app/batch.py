"""``ins-gnss-fusion batch``: every (bag, parameter set) pair offline, on Dask.

The pairs run on Dask distributed. Each pair is the replay's offline run of the bag (no ROS
graph): the node's parameters of :func:`ins_gnss_fusion.app.bag_run.replay_values` (the Turin
profile for a Turin bag, the user's file, the initial state from the bag's truth or ``auto``,
the mount of its ``/tf_static``), the bag's GNSS as measurements
(:func:`ins_gnss_fusion.app.measurements.gnss_measurements`) and the one driver of the
package (:func:`ins_gnss_fusion.app.offline.run_offline`), through the replay's own offline
rebuild :func:`ins_gnss_fusion.app.bag_run.rebuild`; so its solution is the one the replay's
rebuild gives, with the innovation of every update kept for the NIS. It is scored like
``replay`` and ``evaluate --bag`` score a user's bag: against the bag's own GNSS, and against
its truth when it has one. Each pair writes
``DIR/<bag>__<params>/``: ``solution.csv``, ``solution.meta.json``, ``report.md``,
``metrics.json`` (and the figures with ``--figures``), then ``done.json`` last: the marker
that a rerun skips (unless ``--force``, or the bag, the parameters, the outages or the
options changed). A pair that fails writes ``error.txt`` (its traceback) instead and is a
row of the summary with its error; the other pairs go on.

The pairs run as Dask tasks: a ``LocalCluster`` on this machine by default (``--workers``
processes of one thread, on 127.0.0.1 only, no dashboard), or the cluster at
``--scheduler ADDRESS``. Workers read the bags and write the pair folders at the paths the
client gives them (absolute), so on a cluster of several machines the bags and ``--out``
must be at the same paths on every worker. The client collects the rows as the tasks
finish (one progress line each) and writes ``DIR/summary.csv``, ``DIR/summary.md`` and
``DIR/summary.png`` (the parameter sets compared, bag by bag).
"""
import glob
import hashlib
import json
import math
import os
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import config
from ..analysis.solution_io import clear_outputs, stats_json, write_meta, write_solution
from ..data.bag_contract import BagError
from ..data.bag_read import (check_role, missing_topic, open_reader, read_bag_arrays,
                             static_mount, topic_roles)
from ..data.outages import OutageSchedule, load_outages
from .bag_run import bag_report, rebuild, replay_values
from .offline import InnovationLog
from .parameters import load_layered, params_paths

#: the marker of a finished pair (its summary row and the fingerprint of its inputs)
DONE_FILE = "done.json"
#: the traceback of a failed pair
ERROR_FILE = "error.txt"
#: the batch's own files in DIR
SUMMARY_FILES = ("summary.csv", "summary.md", "summary.png")
#: the name of the parameter set when no --params is given (the bag's own profile)
DEFAULT_PARAMS = "default"
#: the bag topics, as in replay
TOPICS = ("/imu/data", "/gnss/fix_raw", "/gnss/vel_raw", "/wheel/odometry")
#: the measurement kinds of the NIS columns
NIS_KINDS = (("pos", "gnss_pos"), ("vel", "gnss_vel"))


class BatchError(RuntimeError):
    """A pair that cannot be run (its bag lacks a topic, the filter gave nothing)."""


# ----------------------------------------------------------------------------- a pair
@dataclass(frozen=True)
class Pair:
    """One (bag, parameter set) of the batch, as handed to a worker (paths absolute)."""

    bag: str
    bag_name: str
    params_name: str
    params_path: str | None
    outages: str | None
    out: str                    # the pair's folder
    init: str | None            # None: truth when the bag has one, else auto
    topics: tuple
    output_rate: float
    figures: bool
    fingerprint: str

    @property
    def name(self):
        return Path(self.out).name


def _read_bag(pair):
    imu_topic, fix_topic, vel_topic, wheel_topic = pair.topics
    arrays = read_bag_arrays(pair.bag, imu_topic=imu_topic, fix_topic=fix_topic,
                             vel_topic=vel_topic, wheel_topic=wheel_topic)
    if not arrays["imu"]:
        raise BatchError(f"no IMU topic {imu_topic} in the bag (has "
                         f"{', '.join(sorted(arrays['topics'])) or 'no topics'})")
    if not arrays["gnss"]:
        raise BatchError(f"neither {fix_topic} nor {vel_topic} is in the bag")
    return arrays


def solve_pair(pair, out):
    """Run one pair into ``out`` (solution, report, metrics).

    Returns metrics.json's content.
    """
    t_start = time.perf_counter()
    arrays = _read_bag(pair)
    init = pair.init or ("truth" if arrays["truth"] else "auto")
    tf = static_mount(pair.bag, pair.topics[0])
    values = replay_values(arrays, pair.params_path, init, pair.output_rate,
                           None if tf is None else tf[0])
    schedule = load_outages(pair.outages) if pair.outages else OutageSchedule.none()
    t_first = float(arrays["imu"]["t"][0])
    log = InnovationLog()
    result = rebuild(arrays, values, schedule, t_first, pair.output_rate, on_update=log)
    nis = log.series()
    sol = result.solution
    if not len(sol["t"]):
        state = result.extras.get("engine_state", "")
        why = (f"it never initialized: {state.removeprefix('initializing: ')}"
               if init == "auto" else "no IMU after t0")
        raise BatchError(f"the filter gave no solution (init {init}: {why})")
    imu_t = arrays["imu"]["t"]
    params = config.validate(values)
    meta = {"mode": "batch: the offline run of a bag (no ROS graph)",
            "filter": params["filter.type"],
            "bag": pair.bag, "params": pair.params_path or DEFAULT_PARAMS,
            "params_file": pair.params_path, "init": init, "outages": schedule.to_dict(),
            "t_first_imu": t_first, "filter_time_s": result.wall_time,
            "data_duration_s": float(imu_t[-1] - imu_t[0]),
            "stats": stats_json(result.stats), "node_params": values,
            "run_time_s": time.perf_counter() - t_start}
    out.mkdir(parents=True, exist_ok=True)
    write_solution(out / "solution.csv", sol)
    write_meta(out, meta)
    bag_report(out, sol, arrays, schedule, t_first, params.gnss.lever_arm_b, meta, nis,
               figures=pair.figures)
    return json.loads((out / "metrics.json").read_text(encoding="utf-8"))


def _mean(values):
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else None


def summary_row(doc):
    """The summary's figures of one pair from its metrics.json content ``doc``.

    GNSS-on residual RMS against the fixes, drift from the withheld fixes at each outage's end
    (mean over the outages), GNSS-on error RMS and E_XYZ a(T_OFF) against the truth (when the
    bag has one), NIS per GNSS kind (mean over dof, fraction in the per-update 95 % band),
    GNSS updates refused by the gate. None where a figure does not apply.
    """
    res = doc.get("position_residuals") or {}
    drift = doc.get("outage_drift") or {}
    truth = doc.get("truth") or {}
    acc = truth.get("gnss_on") or {}
    span = doc.get("span") or {}
    stats = (doc.get("meta") or {}).get("stats") or {}
    row = {"rows": span.get("n_solution_rows"), "data_s": span.get("duration_s"),
           "gnss_h_rms_m": res.get("horizontal_rms_m"),
           "gnss_v_rms_m": res.get("vertical_rms_m"),
           "gnss_drift_end_m": _mean([o.get("last_horizontal_m")
                                      for o in drift.get("outages") or []]),
           "truth_h_rms_m": acc.get("horizontal_rms_m"),
           "truth_v_rms_m": acc.get("vertical_rms_m")}
    nis = doc.get("nis") or {}
    for short, kind in NIS_KINDS:
        s = nis.get(kind) or {}
        row[f"nis_{short}_mean_dof"] = s.get("mean_over_dof")
        row[f"nis_{short}_in_band"] = s.get("fraction_in_sample_band")
    row["gnss_gated"] = sum(n for kind, reasons in (stats.get("rejected") or {}).items()
                            if kind.startswith("gnss") for r, n in reasons.items()
                            if r.startswith("innovation gate"))
    o = truth.get("outages") or {}
    for t_off, a in zip(o.get("t_offs") or [], (o.get("a") or {}).get("E_XYZ") or []):
        row[f"exyz_a{t_off:g}s_m"] = a
    return row


def _clear_pair(out):
    for name in (DONE_FILE, ERROR_FILE):     # the marker first: a half-written pair is not done
        (out / name).unlink(missing_ok=True)
    if out.is_dir():
        clear_outputs(out)


def run_pair(pair):
    """The task of one pair (on a worker): run it into its folder, return its row.

    The row's ``status`` is 'ok' or 'error' (with ``error``, the traceback in
    ``error.txt``).
    """
    out = Path(pair.out)
    t0, c0 = time.perf_counter(), time.process_time()
    head = {"bag": pair.bag_name, "params": pair.params_name, "pair": pair.name,
            "bag_path": pair.bag}
    try:
        _clear_pair(out)
        row = dict(head, **summary_row(solve_pair(pair, out)))
    except Exception as exc:      # noqa: BLE001 - a failed pair is a result of the batch
        out.mkdir(parents=True, exist_ok=True)
        (out / ERROR_FILE).write_text(traceback.format_exc(), encoding="utf-8")
        return dict(head, status="error", error=_one_line(exc),
                    run_time_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0)
    row.update(run_time_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0,
               status="ok", error="")
    tmp = out / (DONE_FILE + ".part")
    tmp.write_text(json.dumps({"fingerprint": pair.fingerprint, "row": row}, indent=1),
                   encoding="utf-8")
    os.replace(tmp, out / DONE_FILE)
    return row


def _one_line(exc):
    text = " ".join(str(exc).split()) or "(no message)"
    return f"{type(exc).__name__}: {text[:400]}"


def done_row(pair):
    """The row of a pair finished by an earlier run with the same inputs, else None."""
    try:
        doc = json.loads((Path(pair.out) / DONE_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if doc.get("fingerprint") != pair.fingerprint or not (Path(pair.out) /
                                                           "metrics.json").is_file():
        return None
    return doc.get("row")


# ----------------------------------------------------------------------------- the pairs
def find_bags(specs):
    """Bag directories (absolute, in the order given, each once) of the command line.

    Each spec is a bag (a directory with metadata.yaml), a directory holding bags (found at
    any depth), or a glob of either. ValueError naming what matches no bag.
    """
    bags = []
    for spec in specs:
        is_glob = any(ch in spec for ch in "*?[")
        paths = sorted(glob.glob(spec, recursive=True)) if is_glob else [spec]
        found = []
        for p in map(Path, paths):
            if (p / "metadata.yaml").is_file():
                found.append(p)
            elif p.is_dir():
                found += sorted(m.parent for m in p.glob("**/metadata.yaml"))
        if not found:
            raise ValueError(f"{spec}: no bag there (a rosbag2 directory has a metadata.yaml)")
        bags += [p.resolve() for p in found]
    return list(dict.fromkeys(bags))


def _bag_names(bags):
    """Each bag's name: its folder's, and the parents that tell it apart.

    Bags of one folder name (each converted into its drive's ``bag``) are named by as many of
    their parent folders as tell them from the others (``walk_bag``, ``half_bag``), so that a
    pair's folder stays that bag's when the bags are given in another order.
    """
    parts = [[x for x in Path(b).parts if x not in ("/", "\\")] for b in bags]
    names = []
    for i, p in enumerate(parts):
        k = 1
        while k < len(p) and any(q[-k:] == p[-k:] for j, q in enumerate(parts) if j != i):
            k += 1
        names.append("_".join(p[-k:]))
    return _unique_names(names)


def _unique_names(names):
    """The names, with -2, -3, ... added to repeats (in order)."""
    seen, out = {}, []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}-{seen[n]}")
    return out


def _digest(*parts):
    h = hashlib.sha256()
    for part in parts:
        h.update(part if isinstance(part, bytes) else str(part).encode())
        h.update(b"\0")
    return h.hexdigest()[:16]


def make_pairs(bags, params_specs, outages, out, init=None, topics=TOPICS, output_rate=10.0,
               figures=False):
    """Every (bag, parameter set) pair, bags first.

    A parameter set (a file, or layered files, :func:`~.parameters.params_paths`) is named by
    the stem of its last file (``default``: no file, the bag's own profile).
    """
    sets = [[str(Path(f).resolve()) for f in params_paths(spec)] for spec in params_specs]
    sets = sets or [[]]
    pnames = _unique_names([Path(files[-1]).stem if files else DEFAULT_PARAMS
                            for files in sets])
    bnames = _bag_names(bags)
    outages = str(Path(outages).resolve()) if outages else None
    fixed = _digest(Path(outages).read_bytes() if outages else b"", init, topics,
                    output_rate, figures)
    pairs = []
    for bag, bname in zip(bags, bnames):
        bag_key = _digest((bag / "metadata.yaml").read_bytes(), bag)
        for files, pname in zip(sets, pnames):
            contents = [Path(f).read_bytes() for f in files] or [b""]
            key = _digest(fixed, bag_key, *contents)
            pairs.append(Pair(str(bag), bname, pname, ",".join(files) or None, outages,
                              str(Path(out).resolve() / f"{bname}__{pname}"), init,
                              tuple(topics), float(output_rate), bool(figures), key))
    return pairs


# ----------------------------------------------------------------------------- the cluster
class ProgressLine:
    """One line on stderr per finished pair: count, failures, reused, elapsed time."""

    def __init__(self, total, reused, stream=None):
        self.total, self.done, self.failed, self.reused = total, reused, 0, reused
        self.stream = sys.stderr if stream is None else stream
        self._t0 = time.perf_counter()

    def __call__(self, row):
        self.done += 1
        self.failed += row["status"] != "ok"
        what = f"{row['status']} {row.get('run_time_s') or 0.0:.1f} s" + \
            (f" ({row['error']})" if row["status"] != "ok" else "")
        self.stream.write(f"batch: [{self.done:{len(str(self.total))}d}/{self.total}] "
                          f"{row['pair']}: {what}; {self.failed} failed, {self.reused} "
                          f"reused, {time.perf_counter() - self._t0:.1f} s\n")
        self.stream.flush()


def local_cluster(workers):
    """A LocalCluster of ``workers`` processes of one thread each.

    It listens on 127.0.0.1 only, without a dashboard.
    """
    import warnings
    from dask.distributed import LocalCluster
    with warnings.catch_warnings():
        # without a dashboard the scheduler still serves its health routes (on 127.0.0.1),
        # on another port when a cluster already has the default one: nothing to warn about
        warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            host="127.0.0.1", dashboard_address=None, scheduler_port=0)


def _import_on_worker():
    """Import what a pair needs before the first task, so that its run time is its own.

    That is numpy, scipy, matplotlib, rosbags: seconds.
    """
    from ..analysis import gnss_figures, gnss_report  # noqa: F401 (imported to warm up)


def run_on(client, pairs, progress=None):
    """Run ``pairs`` on the Dask ``client``; their rows in the order of ``pairs``.

    A task that fails (its worker died, the cluster lost it) is a row with its error.
    """
    from dask.distributed import as_completed
    # (a task on each worker, not client.run: that would block the worker's event loop)
    client.gather([client.submit(_import_on_worker, workers=[w], allow_other_workers=False,
                                 pure=False) for w in client.scheduler_info()["workers"]])
    futures = {client.submit(run_pair, p, key=f"ins-gnss-fusion-batch-{p.name}-{p.fingerprint}",
                             pure=False): i for i, p in enumerate(pairs)}
    rows = [None] * len(pairs)
    for future in as_completed(futures):
        i = futures[future]
        try:
            row = future.result()
        except Exception as exc:          # noqa: BLE001 - reported, the others go on
            p = pairs[i]
            row = {"bag": p.bag_name, "params": p.params_name, "pair": p.name,
                   "bag_path": p.bag, "status": "error",
                   "error": "task failed: " + _one_line(exc)}
        rows[i] = row
        future.release()
        if progress is not None:
            progress(row)
    return rows


def check_topics(bags, topics):
    """ValueError for a topic of two roles, or one no bag that can be opened has.

    That is, when one topic is given two roles, or when no bag that can be opened has the IMU
    topic and one of the GNSS topics, of their types (a topic named wrong for the whole batch;
    the bags' metadata only, before any pair starts). A bag that cannot be opened, or one
    without them among others that have them, fails alone as its pairs run.
    """
    imu_topic, fix_topic, vel_topic, _ = topics
    roles = topic_roles(zip(("IMU", "fix", "velocity", "wheel odometry"), topics))
    problem = ""
    for bag in bags:
        try:
            reader = open_reader(bag)
        except (BagError, OSError):
            continue
        try:
            inventory = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        finally:
            reader.close()
        try:
            for topic, role in roles.items():
                if topic in inventory:
                    check_role(bag, role, topic, inventory[topic][0])
        except BagError as exc:         # (a topic of another type)
            problem = str(exc)
            continue
        problem = missing_topic(bag, inventory, "IMU", imu_topic, "--imu-topic")
        if not problem and fix_topic not in inventory and vel_topic not in inventory:
            problem = missing_topic(bag, inventory, "fix", fix_topic, "--fix-topic")
        if not problem:
            return
    if problem:
        raise ValueError(problem + (" (no other bag of the batch has them either)"
                                    if len(bags) > 1 else ""))


class DaskClient:
    """The Dask client of a batch, at a scheduler or on a LocalCluster.

    At ``scheduler`` (an address), else on a LocalCluster of ``workers`` processes that lives
    as long as the client. ConnectionError when the scheduler cannot be reached.
    """

    def __init__(self, scheduler=None, workers=2, log=print):
        self.scheduler, self.workers, self.log = scheduler, workers, log
        self.cluster = None

    def __enter__(self):
        from dask.distributed import Client
        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise ConnectionError(f"--scheduler {self.scheduler}: {exc}") from None
            self.log(f"batch: on the cluster at {self.scheduler}")
        else:
            self.cluster = local_cluster(self.workers)
            self.client = Client(self.cluster)
            n = self.workers
            self.log(f"batch: on a local cluster of {n} worker process{'es' if n > 1 else ''} "
                     f"({self.cluster.scheduler_address})")
        return self.client

    def __exit__(self, *exc):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def batch_pairs(bag_specs, params_specs, outages, out, init=None, topics=TOPICS,
                output_rate=10.0, figures=False):
    """The pairs of a batch, after checking what can be checked before any runs.

    That is the parameter files, the schedule, the topics of the bags; ValueError names the
    problem. ``params_specs``: parameter sets, each a file or a comma-separated list of layered
    files (:func:`~.parameters.load_layered`), named by the stem of its last file.
    """
    if not output_rate > 0:
        raise ValueError("--output-rate must be positive (Hz)")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a directory")
    bags = find_bags(bag_specs)
    for spec in params_specs or []:
        try:
            config.validate(load_layered(spec))
        except ValueError as exc:
            msg = str(exc)
            raise ValueError(msg if msg.startswith(str(spec)) else f"{spec}: {msg}") from None
    if outages:
        load_outages(outages)
    check_topics(bags, topics)
    return make_pairs(bags, params_specs or [], outages, out, init, topics, output_rate,
                      figures)


def run_batch(pairs, out, force=False, scheduler=None, workers=2, log=print):
    """Every pair not done before (all with ``force``) on Dask, then the summary files.

    Returns ``(rows, written paths)``. ConnectionError when the scheduler cannot be reached.
    """
    from .batch_summary import write_summary
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [None] * len(pairs)
    if not force:
        rows = [done_row(p) for p in pairs]
        for r in rows:
            if r is not None:
                r["reused"] = "yes"
    todo = [i for i, r in enumerate(rows) if r is None]
    log(f"batch: {len(pairs)} pairs ({len({p.bag for p in pairs})} bags x "
        f"{len({p.params_name for p in pairs})} parameter sets), {len(todo)} to run, "
        f"{len(pairs) - len(todo)} done before (--force reruns them)")
    if todo:
        t0 = time.perf_counter()
        progress = ProgressLine(len(pairs), len(pairs) - len(todo))
        with DaskClient(scheduler, workers, log) as client:
            for i, row in zip(todo, run_on(client, [pairs[i] for i in todo], progress)):
                rows[i] = row
        log(f"batch: {len(todo)} pairs in {time.perf_counter() - t0:.1f} s")
    return rows, write_summary(out, rows)
