"""``ins-gnss-fusion tune``: a vehicle's settings learned from its own recording.

The recording's own GNSS is withheld in windows it picks
(:func:`ins_gnss_fusion.analysis.tune_windows.pick_windows`: 10-60 s, in motion, turns and
straights, none overlapping), split into windows to tune on and windows held out (every
third). Each candidate setting is the offline run of ``batch`` (the node's parameters of
:func:`~.bag_run.replay_values`, the one engine through :func:`~.bag_run.rebuild`, the
innovations kept by :class:`~.offline.InnovationLog`) with the tune windows withheld, scored
by :func:`ins_gnss_fusion.analysis.tune_objective.objective`: the drift from the withheld
fixes and the filter's consistency in the outages and with the GNSS on. The held-out
windows' fixes are given to the filter in every trial, and the NIS leaves their spans out:
no score of a trial sees them. At the end the starting and the best settings run once more
with the held-out windows withheld, and that drift is the figure reported.

The optimizer is optuna's TPE sampler (seeded, multivariate, with the constant liar so that
trials in flight are not proposed twice), driven by ask and tell from this process while
the runs are Dask tasks: the study stays in memory here, and a worker only runs the engine
(a few seconds a trial), so nothing of optuna needs to reach the workers; optuna's Dask
storage would move the sampler onto the workers, for studies whose sampling is the cost.
TPE suits a budget of tens of trials over about ten dimensions of mixed scales and noisy
scores, where a grid is too coarse and a Gaussian process costs more than the runs it
saves. The first trial is the starting setting; with one worker the study is
reproducible trial by trial (with several, the order in which runs finish changes what the
sampler has seen when it is asked).
"""
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import config
from ..analysis.tune_objective import FAILED, objective, window_scores
from ..analysis.tune_windows import pick_windows, split_windows
from ..data.bag_read import read_bag_arrays, static_mount
from ..data.outages import OutageSchedule
from .bag_run import rebuild, replay_values
from .batch import TOPICS, DaskClient, find_bags
from .offline import InnovationLog
from .parameters import load_layered
from .tune_space import search_space, start_point, suggest

#: the solution rate of a trial's run (Hz), as batch's default
OUTPUT_RATE = 10.0
#: the recording a trial runs ends this long after the last window (s)
TAIL_S = 2.0


class TuneError(ValueError):
    """A tune that cannot start (a recording too short, a bag without GNSS)."""


@dataclass
class Recording:
    """One bag of a tune: its arrays, starting node parameters and windows."""

    bag: str
    name: str
    arrays: dict
    values: dict
    t_first: float
    windows: list

    def spans(self, role):
        """[(start, end)] abs s of the windows of ``role`` ('tune' or 'held-out')."""
        return [(w.start, w.end) for w in self.windows if w.role == role]


@dataclass
class Trial:
    """One candidate: its search point, the parameters it set, its objective."""

    number: int
    point: dict
    overrides: dict
    value: float = math.nan
    parts: dict = field(default_factory=dict)
    run_time_s: float = 0.0
    error: str = ""


@dataclass
class TuneResult:
    """What a tune found: the trials, the best, and both on the held-out windows."""

    recordings: list
    knobs: list
    trials: list
    best: Trial
    held_out: dict              # 'start' / 'best' -> {'value', 'parts', 'scores'}
    wall_time_s: float
    workers: int
    seed: int


def load_recording(bag, params, n_windows, min_speed=0.5, topics=TOPICS):
    """A bag's :class:`Recording`: arrays, the starting parameters, split windows.

    TuneError for a bag without IMU or GNSS, or too short for the windows.
    """
    imu_topic, fix_topic, vel_topic, wheel_topic = topics
    arrays = read_bag_arrays(bag, imu_topic=imu_topic, fix_topic=fix_topic,
                             vel_topic=vel_topic, wheel_topic=wheel_topic)
    if not arrays["imu"] or not arrays["gnss"] or not len(arrays["gnss"].get("t", ())):
        raise TuneError(f"{bag}: a tune needs the IMU ({imu_topic}) and the fixes "
                        f"({fix_topic})")
    tf = static_mount(bag, imu_topic)
    values = replay_values(arrays, params, "auto", OUTPUT_RATE, None if tf is None else tf[0])
    try:
        windows = split_windows(pick_windows(arrays["gnss"], n_windows, min_speed))
    except ValueError as exc:
        raise TuneError(f"{bag}: {exc}") from None
    t_end = max(w.end for w in windows) + TAIL_S
    return Recording(str(bag), Path(bag).name, until(arrays, t_end), values,
                     float(arrays["imu"]["t"][0]), windows)


def _cut(series, stamps, keep):
    n = len(stamps)
    return {k: v[keep] if isinstance(v, np.ndarray) and v.ndim and len(v) == n else v
            for k, v in series.items()}


def until(arrays, t_end):
    """``arrays`` with the IMU and the GNSS stamped before ``t_end`` (s) only.

    What follows the last window scores nothing: a trial need not run it.
    """
    out = dict(arrays)
    imu_t = np.asarray(arrays["imu"]["t"])
    out["imu"] = _cut(arrays["imu"], imu_t, imu_t < t_end)
    gnss = arrays["gnss"]
    vel = {k: v for k, v in gnss.items() if k.startswith(("vel", "std_vel"))}
    pos = {k: v for k, v in gnss.items() if k not in vel}
    fix_t = np.asarray(gnss.get("t", ()))
    out["gnss"] = _cut(pos, fix_t, fix_t < t_end)
    if "vel_t" in vel:
        vel_t = np.asarray(vel["vel_t"])
        out["gnss"].update(_cut(vel, vel_t, vel_t < t_end))
    return out


def run_candidate(arrays, values, overrides, spans, excluded):
    """The task of one (candidate, recording): the offline run, its window scores.

    ``spans`` the windows withheld, ``excluded`` the spans the NIS leaves out (abs s).
    Returns :func:`~ins_gnss_fusion.analysis.tune_objective.window_scores`' dict with
    ``run_time_s``, or ``{'error': ...}`` when the filter gave no solution.
    """
    t0 = time.perf_counter()
    values = dict(values, **overrides)
    params = config.validate(values)
    schedule = OutageSchedule.from_params([s for s, _ in spans], [e - s for s, e in spans],
                                          "absolute")
    log = InnovationLog()
    t_first = float(arrays["imu"]["t"][0])
    result = rebuild(arrays, values, schedule, t_first, OUTPUT_RATE, on_update=log)
    if not len(result.solution["t"]):
        return {"error": f"no solution ({result.extras.get('engine_state', '')})",
                "run_time_s": time.perf_counter() - t0}
    scores = window_scores(result.solution, arrays["gnss"], spans, params.gnss.lever_arm_b,
                           log.series(), excluded)
    scores["run_time_s"] = time.perf_counter() - t0
    return scores


def _score(parts_list):
    """The objective of a trial's per-recording results (FAILED if one failed)."""
    errors = [p["error"] for p in parts_list if "error" in p]
    if errors:
        return FAILED, {"failed": True}, errors[0]
    value, parts = objective(parts_list)
    return value, parts, ""


class _Runner:
    """Submits a candidate's runs (one per recording) and collects them."""

    def __init__(self, client, recordings):
        self.client, self.recordings = client, recordings
        self.arrays = [client.scatter(r.arrays, broadcast=True) for r in recordings]

    def submit(self, overrides, role="tune"):
        """The futures of ``overrides`` on every recording, windows of ``role`` withheld."""
        out = []
        for rec, arrays in zip(self.recordings, self.arrays):
            excluded = rec.spans("held-out") if role == "tune" else []
            out.append(self.client.submit(run_candidate, arrays, rec.values, overrides,
                                          rec.spans(role), excluded, pure=False))
        return out


def _study(seed, budget):
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True,
                                         n_startup_trials=max(5, min(10, budget // 4)))
    return optuna.create_study(direction="minimize", sampler=sampler)


def _search(runner, knobs, budget, in_flight, seed, progress):
    """The trials of the study (ask/tell, ``in_flight`` candidates at a time)."""
    from dask.distributed import as_completed
    study = _study(seed, budget)
    study.enqueue_trial(start_point(knobs))
    trials, pending, where, done = [], {}, {}, as_completed()

    def ask():
        t = study.ask()
        trial = Trial(t.number, {}, suggest(t, knobs))
        trial.point = dict(t.params)
        futures = runner.submit(trial.overrides)
        pending[t.number] = (t, trial, futures, [None] * len(futures))
        for i, f in enumerate(futures):
            where[f.key] = (t.number, i)
            done.add(f)

    for _ in range(min(in_flight, budget)):
        ask()
    asked = len(pending)
    for future in done:
        number, i = where.pop(future.key)
        t, trial, futures, parts = pending[number]
        try:
            parts[i] = future.result()
        except Exception as exc:       # noqa: BLE001 - a failed run is a failed candidate
            parts[i] = {"error": f"task failed: {type(exc).__name__}: {exc}"}
        future.release()
        if any(p is None for p in parts):
            continue
        del pending[number]
        trial.value, trial.parts, trial.error = _score(parts)
        trial.run_time_s = max(p.get("run_time_s", 0.0) for p in parts)
        trial.parts["scores"] = parts
        study.tell(t, trial.value)
        trials.append(trial)
        if progress is not None:
            progress(trial, min(trials, key=lambda x: x.value), budget)
        if asked < budget:
            ask()
            asked += 1
    return sorted(trials, key=lambda x: x.number)


def _held_out(runner, start, best):
    """The objective and scores of the start and the best on the held-out windows."""
    futures = {"start": runner.submit(start.overrides, "held-out"),
               "best": runner.submit(best.overrides, "held-out")}
    out = {}
    for name, fs in futures.items():
        parts = runner.client.gather(fs)
        value, detail, error = _score(parts)
        out[name] = {"value": value, "parts": detail, "scores": parts, "error": error}
    return out


class ProgressLine:
    """One line per finished trial: its objective, the best so far, elapsed time."""

    def __init__(self, log):
        self.log, self.t0, self.done = log, time.perf_counter(), 0

    def __call__(self, trial, best, budget):
        self.done += 1
        parts = trial.parts
        what = (f"J {trial.value:.3f}" if not trial.error else f"failed ({trial.error})")
        if "drift" in parts:
            what += (f" (drift RMS {math.exp(parts['drift']):.2f} m, sigma ratio "
                     f"{parts['rho_out']:.2f})")
        self.log(f"tune: [{self.done:{len(str(budget))}d}/{budget}] trial {trial.number} "
                 f"{trial.run_time_s:.1f} s: {what}; best {best.value:.3f} (trial "
                 f"{best.number}); {time.perf_counter() - self.t0:.1f} s")


def prepare(bag_specs, params, n_windows=9, min_speed=0.5, topics=TOPICS):
    """The recordings of a tune and its knobs, before any run; TuneError/ValueError."""
    if n_windows < 3:
        raise TuneError("--windows must be at least 3 (2 to tune on, 1 held out)")
    bags = find_bags(bag_specs)
    recordings = [load_recording(b, params, n_windows, min_speed, topics) for b in bags]
    user = load_layered(params) if params else {}
    knobs = search_space(recordings[0].values, tuple(user))
    return recordings, knobs


def run_tune(recordings, knobs, budget=60, workers=2, scheduler=None, seed=0, log=print):
    """The study over ``knobs`` on Dask, then the held-out check.

    Returns a :class:`TuneResult`.
    """
    if budget < 2:
        raise TuneError("--budget must be at least 2 (the starting setting and one more)")
    t0 = time.perf_counter()
    with DaskClient(scheduler, workers, lambda m: log(m.replace("batch:", "tune:"))) as client:
        n_workers = max(1, len(client.scheduler_info()["workers"]))
        runner = _Runner(client, recordings)
        in_flight = max(1, math.ceil(n_workers / len(recordings)))
        trials = _search(runner, knobs, budget, in_flight, seed, ProgressLine(log))
        best = min(trials, key=lambda x: x.value)
        held = _held_out(runner, trials[0], best)
    return TuneResult(recordings, knobs, trials, best, held, time.perf_counter() - t0,
                      n_workers, seed)


def tune_to_file(bag_specs, params, out, n_windows=9, budget=60, workers=2, scheduler=None,
                 seed=0, min_speed=0.5, topics=TOPICS, force=False, log=print):
    """Tune on ``bag_specs`` from ``params``; write the profile ``out`` and its report.

    Returns ``(result, written paths)``. TuneError (or ValueError) before anything runs for
    arguments or recordings that cannot be used; ConnectionError for a scheduler that cannot
    be reached.
    """
    from .tune_report import REPORT_FILE, write_profile, write_report
    out = Path(out)
    if out.exists() and not force:
        raise TuneError(f"--out {out}: exists (--force replaces it)")
    if (out.parent / REPORT_FILE).exists() and not force:
        raise TuneError(f"{out.parent / REPORT_FILE}: exists (--force replaces it)")
    if budget < 2 or workers < 1:
        raise TuneError("--budget must be at least 2 and --workers at least 1")
    recordings, knobs = prepare(bag_specs, params, n_windows, min_speed, topics)
    for rec in recordings:
        kinds = ", ".join(f"{w.kind} {w.duration:.0f} s ({w.role})" for w in rec.windows)
        log(f"tune: {rec.name}: {len(rec.windows)} windows: {kinds}")
    log(f"tune: {len(knobs)} settings: {', '.join(k.label for k in knobs)}")
    result = run_tune(recordings, knobs, budget, workers, scheduler, seed, log)
    out.parent.mkdir(parents=True, exist_ok=True)
    return result, [write_profile(out, result, params)] + write_report(out.parent, result,
                                                                        params)
