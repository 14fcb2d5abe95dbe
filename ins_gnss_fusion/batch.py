"""``ins-gnss-fusion batch``: every (bag, parameter set) pair offline, on Dask distributed.

Each pair is the replay's offline run of the bag (no ROS graph): the node's parameters of
:func:`ins_gnss_fusion.replay.replay_values` (the Turin profile for a Turin bag, the user's
file, the initial state from the bag's truth or ``auto``, the mount of its ``/tf_static``),
the bag's GNSS as measurements (:func:`ins_gnss_fusion.replay.bag_measurements`) and the
one driver of the package (:func:`ins_gnss_fusion.pipeline.run_engine`), through the
replay's own :func:`ins_gnss_fusion.replay.offline_run`; so its solution is the one
:func:`ins_gnss_fusion.replay.offline_solution` gives, with the innovation of every update
kept for the NIS. It is scored like ``replay`` and ``evaluate --bag`` score a user's
bag: against the bag's own GNSS, and against its truth when it has one. Each pair writes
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
import csv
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


#: the marker of a finished pair (its summary row and the fingerprint of its inputs)
DONE_FILE = "done.json"
#: the traceback of a failed pair
ERROR_FILE = "error.txt"
#: the batch's own files in DIR
SUMMARY_FILES = ("summary.csv", "summary.md", "summary.png")
#: the name of the parameter set when no --params is given (the bag's own profile)
DEFAULT_PARAMS = "default"
#: the bag topics, as in replay
TOPICS = ("/imu/data", "/gnss/fix_raw", "/gnss/vel_raw")
#: the first columns of summary.csv (then a(T_OFF) vs truth, then status and error)
COLUMNS = ("bag", "params", "pair", "rows", "data_s", "gnss_h_rms_m", "gnss_v_rms_m",
           "gnss_drift_end_m", "truth_h_rms_m", "truth_v_rms_m", "nis_pos_mean_dof",
           "nis_pos_in_band", "nis_vel_mean_dof", "nis_vel_in_band", "gnss_gated",
           "run_time_s", "cpu_s")
#: the measurement kinds of the NIS columns
NIS_KINDS = (("pos", "gnss_pos"), ("vel", "gnss_vel"))
#: a panel of summary.png whose bars span more than this ratio is drawn on a log scale
LOG_SCALE_RATIO = 30.0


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


class InnovationLog:
    """The NIS of every update of the estimators it watches, per measurement kind. A
    measurement re-applied by a rewind keeps its last value (one per kind and stamp)."""

    def __init__(self):
        self._nis = {}          # (kind, t) -> nis
        self._dof = {}          # kind -> dof

    def watch(self, estimator):
        """Keep the innovations of ``estimator.update`` (wrapped on this instance only)."""
        update = estimator.update

        def observed(measurements):
            outcomes = update(measurements)
            dof = {m.kind: m.dof for m in measurements}
            for o in outcomes:
                if math.isfinite(o.nis):
                    self._nis[(o.kind, estimator.t)] = o.nis
                    self._dof[o.kind] = dof[o.kind]
            return outcomes
        estimator.update = observed

    def series(self):
        """kind -> {'t', 'values', 'dof'} in stamp order (the input of
        :func:`ins_gnss_fusion.analysis.gnss_evaluation.nis_summary`)."""
        out = {}
        for kind, dof in self._dof.items():
            items = sorted((t, v) for (k, t), v in self._nis.items() if k == kind)
            out[kind] = {"t": np.array([t for t, _ in items]),
                         "values": np.array([v for _, v in items]), "dof": dof}
        return out


def _observed_engine(params, log, output_rate):
    """A fusion engine whose every filter (the first and any after a reset) has its
    innovations kept in ``log``."""
    from .fusion import FusionEngine

    class ObservedEngine(FusionEngine):
        def start(self, t0, nav, P0):
            super().start(t0, nav, P0)
            log.watch(self.filter.estimator)
    return ObservedEngine(params, output_rate=output_rate)


def offline_run(arrays, values, schedule, t_first, output_rate):
    """:func:`ins_gnss_fusion.replay.offline_run` of the bag's ``arrays`` with the node's
    ``values``, returning the pipeline's RunResult and the NIS series
    (:meth:`InnovationLog.series`). Like ``run``, a row inside a scheduled outage is not
    GNSS-aided, even in the second after its last fix."""
    from functools import partial
    from . import replay
    log = InnovationLog()
    observed = partial(_observed_engine, log=log, output_rate=output_rate)
    result = replay.offline_run(arrays, values, schedule, t_first, output_rate,
                                engine_factory=observed)
    replay.outages_not_aided(result.solution, schedule, t_first)
    return result, log.series()


def _read_bag(pair):
    from .data.bag_read import read_bag_arrays
    imu_topic, fix_topic, vel_topic = pair.topics
    arrays = read_bag_arrays(pair.bag, imu_topic=imu_topic, fix_topic=fix_topic,
                             vel_topic=vel_topic)
    if not arrays["imu"]:
        raise BatchError(f"no IMU topic {imu_topic} in the bag (has "
                         f"{', '.join(sorted(arrays['topics'])) or 'no topics'})")
    if not arrays["gnss"]:
        raise BatchError(f"neither {fix_topic} nor {vel_topic} is in the bag")
    return arrays


def solve_pair(pair, out):
    """Run one pair into ``out`` (solution, report, metrics); returns metrics.json's
    content."""
    from . import config
    from .analysis.solution_io import write_meta, write_solution
    from .analysis.solution_io import stats_json
    from .data.bag_read import static_mount
    from .data.outages import OutageSchedule, load_outages
    from .replay import replay_values
    t_start = time.perf_counter()
    arrays = _read_bag(pair)
    init = pair.init or ("truth" if arrays["truth"] else "auto")
    tf = static_mount(pair.bag, pair.topics[0])
    values = replay_values(arrays, pair.params_path, init, pair.output_rate,
                           None if tf is None else tf[0])
    schedule = load_outages(pair.outages) if pair.outages else OutageSchedule.none()
    t_first = float(arrays["imu"]["t"][0])
    result, nis = offline_run(arrays, values, schedule, t_first, pair.output_rate)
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
    lever = params.gnss.lever_arm_b
    score(out, sol, arrays, schedule, t_first, lever, nis, meta, pair.figures)
    return json.loads((out / "metrics.json").read_text(encoding="utf-8"))


def score(out, sol, arrays, schedule, t_first, lever_arm_b, nis, meta, figures=False):
    """report.md and metrics.json of ``sol`` against the bag's GNSS and its truth (the
    scoring of ``replay`` and ``evaluate --bag``), with the NIS of the updates; the GNSS
    figures too when ``figures``."""
    from .analysis.gnss_evaluation import (evaluate_against_gnss, gnss_figures,
                                           write_gnss_report)
    from .analysis.truth_scores import append_truth_section, truth_scores
    metrics = evaluate_against_gnss(sol, arrays["gnss"], schedule if len(schedule) else None,
                                    t_first, lever_arm_b, nis)
    if arrays["truth"]:
        metrics["truth"] = truth_scores(sol, arrays["truth"], schedule, t_first)
    paths = gnss_figures(out, sol, arrays["gnss"], metrics, nis=nis) if figures else []
    write_gnss_report(out, metrics, paths, meta)
    append_truth_section(out, metrics.get("truth"))
    return metrics


def _mean(values):
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else None


def summary_row(doc):
    """The summary's figures of one pair from its metrics.json content ``doc``: GNSS-on
    residual RMS against the fixes, drift from the withheld fixes at each outage's end
    (mean over the outages), GNSS-on error RMS and E_XYZ a(T_OFF) against the truth (when
    the bag has one), NIS per GNSS kind (mean over dof, fraction in the per-update 95 %
    band), GNSS updates refused by the gate. None where a figure does not apply."""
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
    from .analysis.solution_io import clear_outputs
    for name in (DONE_FILE, ERROR_FILE):     # the marker first: a half-written pair is not done
        (out / name).unlink(missing_ok=True)
    if out.is_dir():
        clear_outputs(out)


def run_pair(pair):
    """The task of one pair (on a worker): run it into its folder and return its summary
    row, ``status`` 'ok' or 'error' (with ``error``, the traceback in ``error.txt``)."""
    out = Path(pair.out)
    t0, c0 = time.perf_counter(), time.process_time()
    head = {"bag": pair.bag_name, "params": pair.params_name, "pair": pair.name}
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
    """Bag directories (absolute, in the order given, each once) of the command line: a
    bag (a directory with metadata.yaml), a directory holding bags (found at any depth), or
    a glob of either. ValueError naming what matches no bag."""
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


def make_pairs(bags, params_files, outages, out, init=None, topics=TOPICS, output_rate=10.0,
               figures=False):
    """Every (bag, parameter set) pair, bags first; a parameter set is named by its file's
    stem (``default``: no file, the bag's own profile)."""
    files = [str(Path(p).resolve()) for p in params_files] or [None]
    pnames = _unique_names([Path(p).stem if p else DEFAULT_PARAMS for p in files])
    bnames = _unique_names([b.name for b in bags])
    outages = str(Path(outages).resolve()) if outages else None
    fixed = _digest(Path(outages).read_bytes() if outages else b"", init, topics,
                    output_rate, figures)
    pairs = []
    for bag, bname in zip(bags, bnames):
        bag_key = _digest((bag / "metadata.yaml").read_bytes(), bag)
        for path, pname in zip(files, pnames):
            key = _digest(fixed, bag_key, Path(path).read_bytes() if path else b"")
            pairs.append(Pair(str(bag), bname, pname, path, outages,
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
    """A LocalCluster of ``workers`` processes of one thread each, listening on 127.0.0.1
    only, without a dashboard."""
    import warnings
    from dask.distributed import LocalCluster
    with warnings.catch_warnings():
        # without a dashboard the scheduler still serves its health routes (on 127.0.0.1),
        # on another port when a cluster already has the default one: nothing to warn about
        warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            host="127.0.0.1", dashboard_address=None, scheduler_port=0)


def _import_on_worker():
    """Import what a pair needs (numpy, scipy, matplotlib, rosbags: seconds) before the first
    task, so that its run time is its own."""
    from .analysis import gnss_evaluation  # noqa: F401
    from .data import bag_read  # noqa: F401
    from . import cli, fusion, replay  # noqa: F401


def run_on(client, pairs, progress=None):
    """Run ``pairs`` on the Dask ``client``; returns their rows in the order of ``pairs``.
    A task that fails (its worker died, the cluster lost it) is a row with its error."""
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
                   "status": "error", "error": "task failed: " + _one_line(exc)}
        rows[i] = row
        future.release()
        if progress is not None:
            progress(row)
    return rows


# ----------------------------------------------------------------------------- the summary
def _columns(rows):
    extra = list(dict.fromkeys(k for r in rows for k in r if k.startswith("exyz_a")))
    return list(COLUMNS) + extra + ["status", "reused", "error"]


def _csv_value(v):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return repr(v) if isinstance(v, float) else str(v)


def write_summary(out, rows):
    """DIR/summary.csv (full precision), summary.md and summary.png; returns the paths."""
    out = Path(out)
    cols = _columns(rows)
    with open(out / "summary.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow([_csv_value(r.get(c)) for c in cols])
    (out / "summary.md").write_text(summary_markdown(rows, cols), encoding="utf-8")
    paths = [out / "summary.csv", out / "summary.md"]
    if any(r["status"] == "ok" for r in rows):
        paths.append(plot_summary(out / "summary.png", rows))
    return paths


def _md(v, fmt=".3g"):
    if v is None or v == "" or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, fmt) if isinstance(v, float) else str(v)


_MD_COLUMNS = (("bag", "bag"), ("params", "parameters"), ("gnss_h_rms_m", "GNSS-on h RMS vs "
               "fixes (m)"), ("gnss_drift_end_m", "drift at outage end vs fixes (m)"),
               ("truth_h_rms_m", "GNSS-on h RMS vs truth (m)"),
               ("nis_pos_mean_dof", "NIS pos / dof"), ("nis_pos_in_band", "NIS pos in 95 %"),
               ("nis_vel_mean_dof", "NIS vel / dof"), ("gnss_gated", "gated"),
               ("run_time_s", "run time (s)"), ("status", "status"))


def summary_markdown(rows, cols):
    """The summary as a Markdown table (E_XYZ a(T_OFF) vs truth in its own columns), and
    the failed pairs with their errors."""
    drift_cols = [c for c in cols if c.startswith("exyz_a")]
    head = [label for _, label in _MD_COLUMNS[:-2]] + \
        [f"E_XYZ a({c[6:-3]} s) (m)" for c in drift_cols] + [label for _, label in
                                                              _MD_COLUMNS[-2:]]
    keys = [k for k, _ in _MD_COLUMNS[:-2]] + drift_cols + [k for k, _ in _MD_COLUMNS[-2:]]
    ok = sum(r["status"] == "ok" for r in rows)
    lines = ["# Batch summary", "",
             f"{len(rows)} pairs (bag x parameter set): {ok} ok, {len(rows) - ok} failed. "
             "Residuals and drift are against the bag's own GNSS fixes (the receiver's "
             "solution, with its own error); the truth columns against the bag's ground "
             "truth where it has one (E_XYZ a(T_OFF): RMS from each outage start to T_OFF, "
             "mean over the outages). NIS: mean normalized innovation squared over its "
             "dof (1 for a consistent filter) and the fraction inside the per-update 95 % "
             "band. Each pair's folder holds its report.md and metrics.json.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join(_md(r.get(k), ".1f" if k == "run_time_s" else ".3g")
                                       for k in keys) + " |")
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        lines += ["", "## Failed pairs", ""]
        lines += [f"- `{r['pair']}`: {r.get('error')}" for r in failed]
    return "\n".join(lines) + "\n"


def plot_summary(path, rows):
    """One figure: per bag, a bar per parameter set for the GNSS-on residual RMS, the
    outage drift (E_XYZ a at the longest T_OFF vs truth where the bag has one, else the
    drift from the withheld fixes) and the position NIS over its dof."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    ok = [r for r in rows if r["status"] == "ok"]
    bags = list(dict.fromkeys(r["bag"] for r in ok))
    sets = list(dict.fromkeys(r["params"] for r in ok))
    by = {(r["bag"], r["params"]): r for r in ok}
    t_offs = sorted({k for r in ok for k in r if k.startswith("exyz_a")},
                    key=lambda k: float(k[6:-3]))
    drift_key = t_offs[-1] if t_offs else "gnss_drift_end_m"
    drift_label = (f"E_XYZ a({drift_key[6:-3]} s) vs truth (m)" if t_offs
                   else "drift at outage end vs fixes (m)")
    panels = (("gnss_h_rms_m", "GNSS-on horizontal RMS vs fixes (m)"),
              (drift_key, drift_label), ("nis_pos_mean_dof", "position NIS / dof"))
    fig = Figure(figsize=(max(6.0, 1.2 * len(bags) * max(1, len(sets)) / 2 + 3), 9.0))
    width = 0.8 / max(1, len(sets))
    x = np.arange(len(bags))
    for k, (key, label) in enumerate(panels):
        ax = fig.add_subplot(len(panels), 1, k + 1)
        shown = []
        for j, name in enumerate(sets):
            v = [by.get((b, name), {}).get(key) for b in bags]
            v = [np.nan if y is None else float(y) for y in v]
            ax.bar(x - 0.4 + width * (j + 0.5), v, width, label=name)
            shown += [y for y in v if y > 0.0]
        if shown and max(shown) > LOG_SCALE_RATIO * min(shown):
            ax.set_yscale("log")        # a bag far off does not flatten the others
        ax.set_ylabel(label, fontsize=8)
        ax.set_xticks(x, bags if k == len(panels) - 1 else [""] * len(bags), fontsize=8,
                      rotation=20 if len(bags) > 4 else 0)
        ax.grid(axis="y", alpha=0.3)
        if key == "nis_pos_mean_dof":
            ax.axhline(1.0, color="k", lw=0.8, ls="--")
        if k == 0:
            ax.legend(title="parameter set", fontsize=8)
    fig.suptitle("Parameter sets compared, bag by bag")
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110)
    return Path(path)


# ----------------------------------------------------------------------------- command
def cmd_batch(args):
    from .cli import UsageError
    pairs = _pairs_of(args, UsageError)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [None] * len(pairs)
    if not args.force:
        rows = [done_row(p) for p in pairs]
        for r in rows:
            if r is not None:
                r["reused"] = "yes"
    todo = [i for i, r in enumerate(rows) if r is None]
    print(f"batch: {len(pairs)} pairs ({len({p.bag for p in pairs})} bags x "
          f"{len({p.params_name for p in pairs})} parameter sets), {len(todo)} to run, "
          f"{len(pairs) - len(todo)} done before (--force reruns them)", file=sys.stderr)
    if todo:
        t0 = time.perf_counter()
        progress = ProgressLine(len(pairs), len(pairs) - len(todo))
        with _client(args, UsageError) as client:
            for i, row in zip(todo, run_on(client, [pairs[i] for i in todo], progress)):
                rows[i] = row
        print(f"batch: {len(todo)} pairs in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr)
    written = write_summary(out, rows)
    failed = [r for r in rows if r["status"] != "ok"]
    print(f"wrote {', '.join(str(p) for p in written)}: {len(rows) - len(failed)} pairs ok, "
          f"{len(failed)} failed" + "".join(f"\n  {r['pair']}: {r['error']}" for r in failed))
    return 1 if failed else 0


def _pairs_of(args, usage_error):
    """The pairs of the command line; usage_error for what cannot be read."""
    from . import config
    from .data.outages import load_outages
    if args.workers < 1:
        raise usage_error("--workers must be at least 1")
    if not args.output_rate > 0:
        raise usage_error("--output-rate must be positive (Hz)")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise usage_error(f"--out {out}: exists and is not a directory")
    try:
        bags = find_bags(args.bags)
        for p in args.params or []:
            try:
                config.validate(config.load_params_file(p))
            except ValueError as exc:
                msg = str(exc)
                raise ValueError(msg if msg.startswith(str(p)) else f"{p}: {msg}") from None
        if args.outages:
            load_outages(args.outages)
        _check_topics(bags, (args.imu_topic, args.fix_topic, args.vel_topic))
    except ValueError as exc:
        raise usage_error(str(exc)) from None
    return make_pairs(bags, args.params or [], args.outages, out, args.init,
                      (args.imu_topic, args.fix_topic, args.vel_topic), args.output_rate,
                      args.figures)


def _check_topics(bags, topics):
    """ValueError when one topic is given two roles, or when no bag that can be opened has
    the IMU topic and one of the GNSS topics, of their types (a topic named wrong for the
    whole batch; the bags' metadata only, before any pair starts). A bag that cannot be
    opened, or one without them among others that have them, fails alone as its pairs
    run."""
    from .data.bag_contract import BagError
    from .data.bag_read import check_role, missing_topic, open_reader, topic_roles
    imu_topic, fix_topic, vel_topic = topics
    roles = topic_roles(zip(("IMU", "fix", "velocity"), topics))     # (BagError: ValueError)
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


class _client:
    """The Dask client of the batch: at ``--scheduler``, else on a LocalCluster that lives
    as long as the client."""

    def __init__(self, args, usage_error):
        self.args, self.usage_error = args, usage_error
        self.cluster = None

    def __enter__(self):
        from dask.distributed import Client
        if self.args.scheduler:
            try:
                self.client = Client(self.args.scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise self.usage_error(f"--scheduler {self.args.scheduler}: {exc}") from None
            print(f"batch: on the cluster at {self.args.scheduler}", file=sys.stderr)
        else:
            self.cluster = local_cluster(self.args.workers)
            self.client = Client(self.cluster)
            n = self.args.workers
            print(f"batch: on a local cluster of {n} worker process{'es' if n > 1 else ''} "
                  f"({self.cluster.scheduler_address})", file=sys.stderr)
        return self.client

    def __exit__(self, *exc):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def register(subparsers):
    """Add the ``batch`` subcommand to ``subparsers`` (cli.build_parser)."""
    b = subparsers.add_parser(
        "batch", help="every (bag, parameter set) pair offline on Dask: a folder each, "
        "DIR/summary.csv + summary.md + summary.png",
        description="Run every (bag, parameter set) pair offline (the replay's offline run, "
        "no ROS graph) on a Dask cluster and summarize. A rerun skips the pairs already "
        "done with the same inputs (their done.json), unless --force. Exit status 1 when a "
        "pair failed (its error is in the summary), 2 for bad arguments.")
    b.add_argument("bags", nargs="+", help="bags: a rosbag2 directory, a directory holding "
                   "bags (at any depth) or a glob (quoted) of either; read where they lie")
    b.add_argument("--params", nargs="+", default=None, metavar="YAML",
                   help="parameter sets (the node's parameters files), each named by its "
                   "file's stem; default: one set, the bag's own profile")
    b.add_argument("--outages", default=None, help="outage schedule YAML (default: none)")
    b.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler (tcp://host:8786) whose workers see the "
                   "bags and --out at the same paths; default: a local cluster")
    b.add_argument("--workers", type=int, default=2,
                   help="worker processes of the local cluster (default 2)")
    b.add_argument("--init", choices=("auto", "truth"), default=None,
                   help="as replay: truth when the bag has a ground truth, else auto")
    b.add_argument("--imu-topic", default=TOPICS[0])
    b.add_argument("--fix-topic", default=TOPICS[1])
    b.add_argument("--vel-topic", default=TOPICS[2])
    b.add_argument("--output-rate", type=float, default=10.0, help="solution rate (Hz)")
    b.add_argument("--figures", action="store_true",
                   help="also write each pair's GNSS figures (PNG)")
    b.add_argument("--force", action="store_true", help="rerun the pairs already done")
    b.add_argument("--out", required=True, help="the batch's directory")
    b.set_defaults(func=cmd_batch)
    return b


__all__ = ["Pair", "InnovationLog", "offline_run", "solve_pair", "score", "summary_row",
           "run_pair", "done_row", "find_bags", "make_pairs", "local_cluster", "run_on",
           "write_summary", "summary_markdown", "plot_summary", "cmd_batch", "register"]
