"""``run`` on the Turin dataset: the drive's offline run, written and evaluated.

It is evaluated against the reference, with the smoothed solution beside it on request.
"""
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..analysis.solution_io import clear_outputs, stats_json
from ..data.outages import OutageSchedule, load_outages
from . import smoothing
from .errors import UsageError
from .parameters import run_parameters
from .progress import Progress
from .turin_run import (imu_meta, imu_source, load_turin, report_extras, run_turin,
                        write_turin_outputs)


def load_schedule(value):
    """The outage schedule of a ``--outages`` value (a file, or None / 'none')."""
    if value is None or value == "none":
        return OutageSchedule.none()
    try:
        return load_outages(value)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def prepare_out_dir(path, force):
    """``--out`` as a Path.

    Refused when it is a file, or a folder with files and no ``force``.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise UsageError(f"--out {out}: exists and is not empty (use --force to overwrite)")
    return out


@dataclass
class RunOptions:
    """What ``run`` is asked: the IMU, outages, parameters, output and smoother.

    The IMU (file or synthesized: errors, seed), the outages, the parameters (files, filter
    type, aids), the output, the smoother.
    """

    dataset: str
    out: str
    imu_file: str | None = None
    imu_errors: str = "ekinox"
    seed: int = 0
    outages: str | None = None
    params: str | None = None
    filter_type: str | None = None
    aids: bool = False
    ins_only: bool = False
    smooth: bool = False
    output_rate: float = 10.0
    force: bool = False
    figures: bool = True


def run_dataset(opt: RunOptions, command="ins-gnss-fusion run"):
    """The ``run`` command: returns ``(metrics, smoothed_metrics or None)``."""
    if not opt.output_rate > 0:
        raise UsageError("--output-rate must be positive (Hz)")
    out = prepare_out_dir(opt.out, opt.force)
    t_start = time.perf_counter()
    dataset = load_turin(opt.dataset, opt.imu_file)
    schedule = load_schedule(opt.outages)
    overrides = {"filter.type": opt.filter_type} if opt.filter_type else None
    params = run_parameters(opt.params, dataset, error_free=opt.imu_errors == "none",
                            ins_only=opt.ins_only, aids=opt.aids, overrides=overrides)
    imu, synth = imu_source(dataset, opt.imu_errors, opt.seed)
    print(f"IMU: {imu.source}", file=sys.stderr)
    result = run_turin(dataset, imu, synth, schedule, params, opt.output_rate, opt.ins_only,
                       Progress("filter"), record=opt.smooth)
    run_time = time.perf_counter() - t_start
    duration = float(imu.t[-1] - imu.t[0])
    meta = {"mode": "offline run", "filter": params["filter.type"],
            "aids": [k for k in ("zupt", "zaru", "nhc") if params[f"aids.{k}"]],
            "ins_only": bool(opt.ins_only),
            "imu": imu_meta(imu, synth, opt.seed, opt.imu_errors),
            "outages": schedule.to_dict(), "t_first_imu": float(imu.t[0]),
            "run_time_s": run_time, "filter_time_s": result.wall_time,
            "data_duration_s": duration, "dataset": str(opt.dataset),
            "command": command, "stats": stats_json(result.stats),
            "params_file": opt.params}
    extras = report_extras(result.solution, result.cov_blocks, imu, synth, dataset)
    extras.update(run_time_s=run_time, data_duration_s=duration)
    if opt.force and out.is_dir():
        clear_outputs(out)
    metrics = write_turin_outputs(out, result.solution, dataset, schedule, float(imu.t[0]),
                                  extras, meta, opt.figures)
    smoothed = smooth_result(result, "run") if opt.smooth else None
    if smoothed is None:
        return metrics, None
    sm_extras = report_extras(smoothed.solution, smoothed.cov_blocks, imu, synth, dataset)
    sm_extras["data_duration_s"] = duration
    sm_metrics = smoothing.write_outputs(out, smoothed, metrics, dataset, schedule,
                                         float(imu.t[0]), sm_extras, quiet=True)
    return metrics, sm_metrics


def smooth_result(result, command):
    """The RTS-smoothed solution of a forward run made with ``record``.

    Post-processing: its rows, ``gnss_on`` included; None, with a one-line warning, when the
    run left no step record (no filter running at its end).
    """
    records = result.extras.pop("record")
    if not records:
        print(f"ins-gnss-fusion {command}: warning: --smooth: the offline run left no step "
              f"record to smooth (no filter was running at its end); no "
              f"{smoothing.SMOOTHED_FILE}", file=sys.stderr)
        return None
    smoothed = smoothing.smooth_run(result, records)
    print(f"smoother: {smoothed.extras['records']} covariance steps in "
          f"{smoothed.wall_time:.1f} s", file=sys.stderr)
    return smoothed
