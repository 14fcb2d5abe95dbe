"""``replay``: a bag through the live ROS 2 graph, its offline rebuild, evaluation.

The graph (:func:`ins_gnss_fusion.ros.graph.run_graph`) runs with the node's parameters of
:func:`~.bag_run.replay_values`; the solution rebuilt from the recorded output bag is
compared with the offline run of the same bag (:func:`~.bag_run.rebuild`, which a lossless
replay reproduces) and evaluated: against the Turin reference for a bag ``convert`` made of
the Turin dataset, else against the bag's own GNSS (and its truth when it has one). With
``smooth`` the offline rebuild, recorded, is smoothed too (post-processing).
"""
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import config
from ..analysis.solution_io import clear_outputs, write_meta, write_solution
from ..data.bag_contract import BagError
from ..data.bag_read import missing_topic, read_bag_arrays, static_mount
from ..data.bag_solution import odometry_bag_to_solution
from ..ros.graph import PLAYED, ReplayError, run_graph
from . import smoothing
from .bag_run import (bag_imu_meta, bag_metrics, bag_report, compare_solutions,
                      graph_gnss_on, is_turin_bag, rebuild, replay_values, timing_summary)
from .errors import UsageError
from .offline import InnovationLog
from .run import load_schedule, prepare_out_dir, smooth_result
from .turin_run import imu_source, load_turin, true_bias, write_turin_outputs


@dataclass
class ReplayOptions:
    """What ``replay`` is asked (the command's options)."""

    bag: str
    out: str
    outages: str | None = None
    rate: str = "max"
    params: str | None = None
    output_rate: float = 10.0
    dataset: str = "bags/turin"
    init: str | None = None
    topics: tuple = PLAYED
    smooth: bool = False
    force: bool = False
    figures: bool = True


@dataclass
class ReplayOutcome:
    """What a replay did: the graph's figures, the metrics and how they were scored.

    ``graph`` (run_graph's figures, with ``replay_vs_offline``), the forward ``metrics``, the
    smoothed ones (or None), whether it was scored against the Turin reference (``turin``) or
    the bag's GNSS, and ``error`` (a line) when the graph gave nothing to evaluate.
    """

    graph: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    smoothed: dict | None = None
    turin: bool = False
    duration: float = 0.0
    error: str = ""


def _rate(value):
    if value == "max":
        return value
    try:
        rate = float(value)
    except ValueError:
        raise UsageError(f"--rate {value}: expected a positive number or max") from None
    if not rate > 0:
        raise UsageError("--rate must be positive, or max")
    return rate


def read_replay_bag(bag, topics, log):
    """The bag's arrays, with the refusals and warnings of a replay.

    Refused: no IMU topic (or no messages on it), no GNSS topic at all; a missing fix or
    velocity topic is said.
    """
    try:
        arrays = read_bag_arrays(bag, imu_topic=topics[0], fix_topic=topics[1],
                                 vel_topic=topics[2], wheel_topic=topics[3])
    except (BagError, OSError, ValueError) as exc:
        text = str(exc)
        raise UsageError(text if text.startswith(str(bag)) else f"{bag}: {text}") from None
    if not arrays["imu"]:
        inventory = arrays["topics"]
        if topics[0] in inventory:
            raise UsageError(f"{bag}: no messages on {topics[0]} (the bag holds "
                             f"{sum(n for _, n in inventory.values())} messages in all)")
        raise UsageError(f"{bag}: no IMU topic {topics[0]} (has "
                         f"{', '.join(sorted(inventory)) or 'no topics'}; --imu-topic)")
    if not arrays["gnss"]:
        raise UsageError(f"{bag}: neither {topics[1]} nor {topics[2]} is in the bag "
                         f"(--fix-topic, --vel-topic)")
    for role, topic, option in (("fix", topics[1], "--fix-topic"),
                                ("velocity", topics[2], "--vel-topic")):
        problem = missing_topic(bag, arrays["topics"], role, topic, option)
        if problem:         # position-only and velocity-only sources work: said, not refused
            log(f"warning: {problem}: the replay runs without it")
    return arrays


def node_values(opt, arrays, init, log):
    """The fusion node's parameters of this replay.

    The mount is the bag's /tf_static one unless the parameters give one; UsageError for a bad
    value or choice.
    """
    tf = static_mount(opt.bag, opt.topics[0])
    try:
        values = replay_values(arrays, opt.params, init, opt.output_rate,
                               None if tf is None else tf[0])
    except ValueError as exc:
        about = opt.bag if str(exc).startswith("--init") or not opt.params else opt.params
        raise UsageError(f"{about}: {exc}") from None
    if tf is not None:
        log(f"replay: {tf[1]} -> {tf[2]} in the bag's /tf_static: imu.mount_rpy "
            f"{np.degrees(tf[0]).round(2).tolist()} deg (unless the parameters give it)")
    return values


def _wheel_note(values, arrays, topic):
    """The line that says how the bag's wheel odometry is used, or ''."""
    if values.get("wheel.enabled") and not arrays["wheel"]:
        return (f"warning: wheel.enabled, but the bag has no wheel odometry on {topic} "
                f"(--wheel-topic): the replay runs without it")
    if arrays["wheel"] and not values.get("wheel.enabled"):
        return (f"replay: the bag's wheel odometry {topic} is not fused (wheel.enabled is "
                f"false)")
    return ""


def replay_bag(opt: ReplayOptions, log=lambda m: print(m, file=sys.stderr),
               command="ins-gnss-fusion replay") -> ReplayOutcome:
    """The ``replay`` command (module docstring).

    UsageError for what is refused before anything is made; ReplayError when the graph fails.
    """
    bag = Path(opt.bag)
    if not bag.exists():
        raise UsageError(f"{bag}: no such bag")
    if not opt.output_rate > 0:
        raise UsageError("--output-rate must be positive (Hz)")
    rate = _rate(opt.rate)
    out = prepare_out_dir(opt.out, opt.force)
    schedule = load_schedule(opt.outages)
    arrays = read_replay_bag(bag, opt.topics, log)
    init = opt.init or ("truth" if arrays["truth"] else "auto")
    # a Turin bag is scored against the dataset's reference: refused now if it is missing
    dataset = load_turin(opt.dataset) if is_turin_bag(arrays) else None
    values = node_values(opt, arrays, init, log)
    wheel_note = _wheel_note(values, arrays, opt.topics[3])
    if wheel_note:
        log(wheel_note)
    if opt.force and out.is_dir():
        clear_outputs(out)
    t_start = time.perf_counter()
    rep = run_graph(bag, out, values, arrays, opt.outages if len(schedule) else None, rate,
                    opt.topics, log=log)
    outcome = ReplayOutcome(graph=rep, turin=dataset is not None,
                            duration=float(arrays["imu"]["t"][-1] - arrays["imu"]["t"][0]))
    sol = odometry_bag_to_solution(rep["output_bag"])
    if len(sol["t"]) < 2:
        outcome.error = _nothing_to_evaluate(out, sol, init)
        return outcome
    t_first = rep["t_first_imu"]
    graph_gnss_on(sol, rep["output_bag"], schedule, t_first)
    wall = time.perf_counter() - t_start
    innovations = InnovationLog()
    offline = rebuild(arrays, values, schedule, t_first, opt.output_rate, record=opt.smooth,
                      on_update=innovations)
    smoothed = smooth_result(offline, "replay") if opt.smooth else None
    rep["replay_vs_offline"] = compare_solutions(sol, offline.solution)
    meta = {"mode": "replay through the ROS 2 graph",
            "filter": config.validate(values)["filter.type"], "bag": str(bag), "init": init,
            "outages": schedule.to_dict(), "t_first_imu": t_first, "run_time_s": wall,
            "graph_time_s": rep["wall_time_s"], "data_duration_s": outcome.duration,
            "command": command, "rate": str(opt.rate), "counts": rep["counts"],
            "params_file": opt.params, "graph_cpu_s": rep["cpu_s"],
            "replay_vs_offline": rep["replay_vs_offline"],
            "timing": timing_summary(values, offline)}
    if dataset is None:
        _report_bag(outcome, opt, out, sol, arrays, values, schedule, meta, smoothed,
                    innovations.series())
    else:
        _report_turin(outcome, opt, out, sol, arrays, dataset, schedule, meta, rep, smoothed)
    return outcome


def _report_turin(outcome, opt, out, sol, arrays, dataset, schedule, meta, rep, smoothed):
    """A Turin bag: the report of ``run`` against the dataset's reference."""
    custom = arrays.get("custom") or {}
    meta.update(imu=bag_imu_meta(custom), dataset=str(opt.dataset),
                graph_finished_by_parameter=rep["finished_by_parameter"])
    extras = {"imu_t": arrays["imu"]["t"], "imu_accel": arrays["imu"]["accel"],
              "run_time_s": meta["run_time_s"], "data_duration_s": outcome.duration}
    if meta["imu"].get("synthesized"):
        _, synth = imu_source(dataset, "ekinox", int(meta["imu"].get("seed") or 0))
        if synth.errors is not None:
            extras["true_bias"] = true_bias(synth)
    else:
        extras["true_bias"] = {"gyro": np.asarray(dataset.params.gb_sta),
                               "accel": np.asarray(dataset.params.ab_sta),
                               "label": "reference constant drifts (gb_sta, ab_sta)"}
    t_first = meta["t_first_imu"]
    outcome.metrics = write_turin_outputs(out, sol, dataset, schedule, t_first, extras, meta,
                                          opt.figures)
    if smoothed is not None:
        outcome.smoothed = smoothing.write_outputs(out, smoothed, outcome.metrics, dataset,
                                                   schedule, t_first, extras, quiet=True)


def _report_bag(outcome, opt, out, sol, arrays, values, schedule, meta, smoothed, nis):
    """A user's bag: the solution against the bag's GNSS and its truth, if any.

    Against the bag's GNSS: GNSS-on residuals, outage drift against the withheld fixes,
    sigmas, biases; when the bag has a ground truth, the error figures against it; the same of
    the smoothed rebuild beside them.
    """
    params = config.validate(values)
    t_first = meta["t_first_imu"]
    meta["topics"] = list(opt.topics)
    write_solution(out / "solution.csv", sol)
    write_meta(out, meta)
    lever = params.gnss.lever_arm_b
    outcome.metrics = bag_report(out, sol, arrays, schedule, t_first, lever, meta, nis,
                                 figures=opt.figures)
    if smoothed is not None:
        outcome.smoothed = bag_metrics(smoothed.solution, arrays, schedule, t_first, lever)
        smoothing.write_bag_outputs(out, smoothed, outcome.metrics, outcome.smoothed,
                                    quiet=True)


def _nothing_to_evaluate(out, sol, init):
    log_file = out / "logs" / "fusion_node.log"
    why = "no IMU after t0"
    if init == "auto":
        waiting = last_initializing(log_file)
        why = "it never initialized from the bag" + (f": {waiting}" if waiting else "")
    return (f"the fusion node gave {len(sol['t'])} solution rows, nothing to evaluate "
            f"(init {init}: {why}); see {log_file}")


def last_initializing(log_file):
    """What the node's last 'initializing: ...' diagnostics line says it waits for.

    '' when there is none.
    """
    try:
        lines = Path(log_file).read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return ""
    marker = "initializing: "
    for line in reversed(lines):
        if marker in line:
            return line.split(marker, 1)[1].strip()
    return ""


__all__ = ["ReplayError", "ReplayOptions", "ReplayOutcome", "replay_bag", "last_initializing"]
