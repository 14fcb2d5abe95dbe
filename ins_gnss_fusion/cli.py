"""The ``ins-gnss-fusion`` command: convert, calibrate, nhc-frame, gnss-drift, run, replay, batch,
evaluate, demo.

Bad arguments or unreadable inputs print one line on stderr and exit with status 2 before
anything is written; an existing output is never overwritten without ``--force``.
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

from .analysis.solution_io import clear_outputs, stats_json
from .analysis.truth_scores import append_truth_section, truth_scores

EXIT_USAGE = 2


class UsageError(Exception):
    """A problem with the user's arguments or input files (exit status 2)."""


# ----------------------------------------------------------------------------- helpers
class Progress:
    """A one-line progress bar on stderr (a periodic log line when stderr is not a tty)."""

    def __init__(self, label, stream=sys.stderr):
        self.label = label
        self.stream = stream
        self.tty = stream.isatty()
        self._last = -1
        self._t0 = time.perf_counter()

    def __call__(self, fraction):
        pct = int(100 * min(max(fraction, 0.0), 1.0))
        step = 1 if self.tty else 10
        if pct // step == self._last // step and pct != 100:
            return
        if pct == self._last:
            return
        self._last = pct
        el = time.perf_counter() - self._t0
        if self.tty:
            bar = "#" * (pct // 4) + "-" * (25 - pct // 4)
            end = "\n" if pct == 100 else ""
            self.stream.write(f"\r{self.label} [{bar}] {pct:3d}% {el:6.1f} s{end}")
        else:
            self.stream.write(f"{self.label}: {pct:3d}% ({el:.1f} s)\n")
        self.stream.flush()


def _about(path, exc):
    """``'<path>: <error>'``, the path once (the bag readers' errors name it already)."""
    text = str(exc)
    return text if text.startswith(str(path)) else f"{path}: {text}"


def _default_dataset():
    """``bags/turin`` of the working directory, else of the source tree the package runs
    from (a command started outside the repository), else ``bags/turin`` (refused then,
    with its name)."""
    here = Path("bags/turin")
    tree = Path(__file__).resolve().parents[1] / "bags" / "turin"
    return str(tree) if not here.is_dir() and tree.is_dir() else str(here)


def _prepare_out_dir(path, force):
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise UsageError(f"--out {out}: exists and is not empty (use --force to overwrite)")
    return out


def _load_dataset(directory, imu_file=None):
    from .data.turin import DatasetError, load_dataset
    try:
        return load_dataset(directory, imu_file)
    except DatasetError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"{directory}: {exc.strerror or exc}") from None


def _load_schedule(value):
    from .data.outages import OutageSchedule, load_outages
    if value is None or value == "none":
        return OutageSchedule.none()
    try:
        return load_outages(value)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


#: the IMU file field (NaveGo format) each parameter of the Turin profile comes from
_FILE_FIELDS = {"initial_state.att_std": "ini_align_err", "imu.gyro_arw": "arw",
                "imu.accel_vrw": "vrw", "imu.gyro_gm_std": "gb_dyn",
                "imu.accel_gm_std": "ab_dyn", "imu.gyro_gm_tau": "gb_corr",
                "imu.accel_gm_tau": "ab_corr", "imu.gyro_bias": "gb_sta",
                "imu.accel_bias": "ab_sta"}
#: what the filter's covariance needs of the profile; a pure-inertial run needs none of it
_COVARIANCE_ONLY = ("initial_state.att_std",)


def _load_params(path, dataset=None, error_free=False, ins_only=False, aids=False):
    """The parameters of a run: the Turin profile when the run is on the Turin dataset (the
    Ekinox figures of its IMU file when one is given), then the user's file over them.
    ``aids``: ZUPT, ZARU and NHC on (on Turin its aids profile, turin_aids_parameters),
    over the file.

    A figure of the IMU file the filter cannot use is refused in one line naming the file's
    field; with ``ins_only`` (no GNSS: the covariance only gives the sigma columns) an
    unusable initial attitude sigma is replaced by the default."""
    from . import config
    values = {}
    if dataset is not None:
        from .data.turin import turin_aids_parameters, turin_parameters
        profile = turin_aids_parameters if aids else turin_parameters
        values.update(profile(dataset.params) if dataset.imu is not None else profile())
        if error_free and dataset.imu is None:
            # an error-free synthesized IMU has no static bias to remove
            values.update({"imu.gyro_bias": [0.0] * 3, "imu.accel_bias": [0.0] * 3})
        if ins_only:
            for key in _COVARIANCE_ONLY:
                if min(values.get(key, [1.0])) <= 0.0:
                    del values[key]
    if path:
        try:
            values.update(config.load_params_file(path))
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    if aids:
        values.update({"aids.zupt": True, "aids.zaru": True, "aids.nhc": True})
    try:
        return config.validate(values)
    except ValueError as exc:
        msg = str(exc)
        name = msg.split(":", 1)[0]
        if dataset is not None and dataset.imu is not None and name in _FILE_FIELDS and \
                not (path and name in config.load_params_file(path)):
            raise UsageError(f"{dataset.imu.source}: field '{_FILE_FIELDS[name]}' gives "
                             f"{msg} (the filter needs it; --ins-only runs without)") from None
        raise UsageError(f"{path or 'parameters'}: {msg}") from None


def _imu_source(dataset, imu_errors, seed):
    """The IMU record: the given file, or synthesized from ref.mat (returns imu, synth)."""
    if dataset.imu is not None:
        return dataset.imu, None
    from .core.imu_model import ImuErrorModel
    from .data.synth import synthesize_imu
    model = ImuErrorModel.from_navego(dataset.params) if imu_errors == "ekinox" else None
    synth = synthesize_imu(dataset.ref, model, seed=seed)
    return synth.imu, synth


def _imu_meta(imu, synth, seed, imu_errors):
    if synth is not None:
        return {"synthesized": True, "seed": seed, "errors": imu_errors, "freq": imu.freq,
                "source": imu.source}
    return {"synthesized": False, "path": str(imu.source), "sha256": imu.sha256,
            "original": imu.original, "freq": imu.freq, "source": imu.source}


# ----------------------------------------------------------------------------- run
#: variance given to a state the IMU file leaves at zero in a pure-inertial run (SI units)
PURE_INERTIAL_VARIANCE = 1e-12


def run_offline(dataset, imu, synth, schedule, params, output_rate=10.0, ins_only=False,
                progress=None, record=False):
    """The offline run on a dataset; returns the pipeline's RunResult (with the filter's
    step record in ``extras['record']`` when ``record``, for the smoother)."""
    from . import pipeline
    t0 = float(imu.t[0])
    if ins_only:
        measurements = []
    else:
        keep = ~schedule.in_outage(dataset.gnss.t, t0)
        measurements = pipeline.gnss_measurements(dataset.gnss, params, keep)
    nav, P0 = pipeline.initial_state(dataset.ref, t0, params,
                                     synth.truth if synth is not None else None)
    if ins_only:
        # pure inertial: the covariance only gives the sigma columns; an error-free IMU
        # (zero noise figures) leaves states without variance, which no update needs here
        d = np.diag(P0).copy()
        P0 = P0 + np.diag(np.where(d > 0.0, 0.0, PURE_INERTIAL_VARIANCE))
    # the first sample fixes the time of the initial state (and its output row), as in the
    # node: the same rows as a replay of the same data
    result = pipeline.run_filter(params, t0, nav, P0, imu.t, imu.gyro, imu.accel,
                                 measurements, output_rate, progress, record=record)
    if not ins_only:
        # inside an outage GNSS is off even in the second after its last fix
        from .replay import outages_not_aided
        outages_not_aided(result.solution, schedule, t0)
    return result


def _extras(result, imu, synth, dataset):
    from . import pipeline
    extras = {"imu_t": imu.t, "imu_accel": imu.accel}
    if synth is not None:
        truth = synth.truth
        if synth.errors is not None:
            extras["true_bias"] = {"t": synth.errors.t, "gyro": synth.errors.total_gyro_bias(),
                                   "accel": synth.errors.total_accel_bias(),
                                   "label": "simulated truth (constant + RW + GM)"}
        else:
            extras["true_bias"] = {"gyro": np.zeros(3), "accel": np.zeros(3),
                                   "label": "error-free IMU (zero)"}
        if len(result.solution["t"]):
            ok, dq, dr, dv, blocks = pipeline.state_errors(result.solution, result.cov_blocks,
                                                           truth.t, truth.llh, truth.vel_n,
                                                           truth.quat)
            series = pipeline.nees_series(dq, dr, dv, blocks)
            tt = result.solution["t"][ok]
            extras["nees"] = {name: {"t": tt, "values": v, "dof": 3,
                                     "label": f"{name} NEES vs the synthesized truth"}
                              for name, v in series.items()}
    else:
        extras["true_bias"] = {"gyro": np.asarray(dataset.params.gb_sta),
                               "accel": np.asarray(dataset.params.ab_sta),
                               "label": "reference constant drifts (gb_sta, ab_sta)"}
    return extras


def _write_outputs(out, sol, dataset, schedule, t_first_imu, extras, meta, quiet=False):
    from .analysis.report import evaluate_solution, make_figures, write_report
    from .analysis.solution_io import write_meta, write_solution
    out.mkdir(parents=True, exist_ok=True)
    write_solution(out / "solution.csv", sol)
    write_meta(out, meta)
    metrics = evaluate_solution(sol, dataset.ref, dataset.gnss, schedule, t_first_imu, extras)
    figures = make_figures(out, sol, dataset.ref, metrics, extras)
    write_report(out, metrics, figures, meta)
    if not quiet:
        _print_summary(metrics, out)
    return metrics


def _print_summary(metrics, out):
    acc = (metrics.get("accuracy") or {}).get("gnss_on") or {}
    print(f"wrote {out}/solution.csv, report.md, metrics.json and "
          f"{len(list(Path(out).glob('*.png')))} figures")
    if acc.get("n_samples"):
        print(f"GNSS-on position error vs ref: horizontal RMS {acc['horizontal_rms_m']:.2f} m, "
              f"vertical RMS {acc['vertical_rms_m']:.2f} m")
    o = metrics.get("outages")
    if o:
        print("outage table a(x) (ours / paper):")
        t_offs = o["t_offs"]
        print("  parameter      " + "".join(f"{int(t):>16d} s" for t in t_offs))
        for p in o["params"]:
            ours = o["a"][p]
            paper = o["paper"].get(p) if o.get("paper") else None
            cells = []
            for i in range(len(t_offs)):
                a = ours[i]
                b = paper[i] if paper else None
                cells.append(f"{_g(a):>8}/{_g(b):<8}")
            print(f"  {p:<14} " + " ".join(cells))
    run = metrics.get("run") or {}
    if run.get("run_time_s"):
        print(f"run time {run['run_time_s']:.2f} s, real-time factor "
              f"{run.get('real_time_factor') or float('nan'):.0f}x")


def _g(x):
    if x is None:
        return "-"
    x = float(x)
    if not np.isfinite(x):
        return "nan"
    return f"{x:.3g}"


def cmd_run(args):
    if not args.output_rate > 0:
        raise UsageError("--output-rate must be positive (Hz)")
    out = _prepare_out_dir(args.out, args.force)
    t_start = time.perf_counter()
    dataset = _load_dataset(args.dataset, args.imu)
    schedule = _load_schedule(args.outages)
    params = _load_params(args.params, dataset, error_free=args.imu_errors == "none",
                          ins_only=args.ins_only, aids=args.aids)
    if args.filter is not None:         # over the parameters file's filter.type
        from .config import validate
        params = validate({**params.values, "filter.type": args.filter})
    imu, synth = _imu_source(dataset, args.imu_errors, args.seed)
    print(f"IMU: {imu.source}", file=sys.stderr)
    result = run_offline(dataset, imu, synth, schedule, params, args.output_rate,
                         args.ins_only, Progress("filter"), record=args.smooth)
    run_time = time.perf_counter() - t_start
    duration = float(imu.t[-1] - imu.t[0])
    meta = {"mode": "offline run", "filter": params["filter.type"],
            "aids": [k for k in ("zupt", "zaru", "nhc") if params[f"aids.{k}"]],
            "ins_only": bool(args.ins_only),
            "imu": _imu_meta(imu, synth, args.seed, args.imu_errors),
            "outages": schedule.to_dict(), "t_first_imu": float(imu.t[0]),
            "run_time_s": run_time, "filter_time_s": result.wall_time,
            "data_duration_s": duration, "dataset": str(args.dataset),
            "command": " ".join(sys.argv), "stats": stats_json(result.stats),
            "params_file": args.params}
    extras = _extras(result, imu, synth, dataset)
    extras["run_time_s"] = run_time
    extras["data_duration_s"] = duration
    if args.force and out.is_dir():
        clear_outputs(out)
    metrics = _write_outputs(out, result.solution, dataset, schedule, float(imu.t[0]), extras,
                             meta)
    smoothed = _smooth(result, "run") if args.smooth else None
    if smoothed is not None:
        _write_smoothed(out, smoothed, metrics, dataset, schedule, imu, synth, duration)
    return 0


def _smooth(result, command):
    """The RTS-smoothed solution (post-processing) of a forward run made with ``record``
    (its rows, ``gnss_on`` included); None, with a one-line warning, when the run left no
    step record (no filter running at its end)."""
    from . import smoothing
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


def _write_smoothed(out, smoothed, metrics, dataset, schedule, imu, synth, duration):
    """``run --smooth``: the smoothed solution beside the forward one."""
    from . import smoothing
    extras = _extras(smoothed, imu, synth, dataset)
    extras["data_duration_s"] = duration
    smoothing.write_outputs(out, smoothed, metrics, dataset, schedule, float(imu.t[0]), extras)


def cmd_evaluate(args):
    from .analysis.solution_io import SolutionError, read_meta, read_solution
    sol_path = Path(args.solution)
    try:
        sol = read_solution(sol_path)
    except (SolutionError, OSError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    out = _prepare_out_dir(args.out, args.force)
    if args.bag:
        return _evaluate_on_bag(args, sol, out)
    meta = read_meta(sol_path.parent, missing_ok=True) or {}
    dataset = _load_dataset(args.dataset, args.imu)
    if args.outages is not None:
        schedule = _load_schedule(args.outages)
    elif meta.get("outages"):
        from .data.outages import OutageSchedule
        o = meta["outages"]
        schedule = OutageSchedule.from_params(o.get("starts", []), o.get("durations", []),
                                              o.get("time_reference", "first_imu"))
    else:
        schedule = _load_schedule(None)
    imu_meta = meta.get("imu") or {}
    synth = None
    if dataset.imu is not None:
        imu = dataset.imu
    else:
        seed = int(imu_meta.get("seed", 0) or 0)
        errors = imu_meta.get("errors", "ekinox") or "ekinox"
        imu, synth = _imu_source(dataset, errors, seed)
    t_first = float(meta.get("t_first_imu", imu.t[0]))
    extras = _extras_without_cov(imu, synth, dataset)
    meta = dict(meta)
    meta.setdefault("imu", _imu_meta(imu, synth, imu_meta.get("seed", 0), "ekinox"))
    meta["evaluated"] = str(sol_path)
    from .analysis.report import evaluate_solution, make_figures, write_report
    out.mkdir(parents=True, exist_ok=True)
    metrics = evaluate_solution(sol, dataset.ref, dataset.gnss, schedule, t_first, extras)
    figures = make_figures(out, sol, dataset.ref, metrics, extras)
    write_report(out, metrics, figures, meta)
    _print_summary(metrics, out)
    return 0


def _evaluate_on_bag(args, sol, out):
    """``evaluate --bag``: a solution against a user's bag (its GNSS; its truth if any)."""
    from . import config
    from .data.bag_contract import BagError
    from .data.bag_read import read_bag_arrays
    try:
        arrays = read_bag_arrays(args.bag, imu_topic=args.imu_topic, fix_topic=args.fix_topic,
                                 vel_topic=args.vel_topic)
    except (BagError, OSError, ValueError) as exc:
        raise UsageError(_about(args.bag, exc)) from None
    if not arrays["gnss"]:
        raise UsageError(f"{args.bag}: no GNSS topic {args.fix_topic} or {args.vel_topic}")
    params = _load_params(args.params) if args.params else config.validate()
    schedule = _load_schedule(args.outages)
    imu_t = arrays["imu"].get("t")
    t_first = float(imu_t[0]) if imu_t is not None and len(imu_t) else float(sol["t"][0])
    meta = {"mode": "evaluation of a solution against a bag", "solution": str(args.solution),
            "bag": str(args.bag), "outages": schedule.to_dict(), "t_first_imu": t_first,
            "command": " ".join(sys.argv), "params_file": args.params}
    out.mkdir(parents=True, exist_ok=True)
    metrics = _bag_report(out, sol, arrays, schedule, t_first, params.gnss.lever_arm_b, meta)
    _print_gnss_summary(metrics, out, solution=False)
    return 0


def _bag_report(out, sol, arrays, schedule, t_first, lever_arm_b, meta):
    """report.md, metrics.json and figures of ``sol`` against a bag's own GNSS, and against
    its truth when it has one (replay and evaluate --bag). Returns the metrics."""
    from .analysis.gnss_evaluation import gnss_figures, write_gnss_report
    metrics = _bag_metrics(sol, arrays, schedule, t_first, lever_arm_b)
    figures = gnss_figures(out, sol, arrays["gnss"], metrics)
    write_gnss_report(out, metrics, figures, meta)
    append_truth_section(out, metrics.get("truth"))
    return metrics


def _bag_metrics(sol, arrays, schedule, t_first, lever_arm_b):
    """The metrics of ``sol`` against a bag's own GNSS, and under ``truth`` against its
    truth when it has one."""
    from .analysis.gnss_evaluation import evaluate_against_gnss
    metrics = evaluate_against_gnss(sol, arrays["gnss"], schedule if len(schedule) else None,
                                    t_first, lever_arm_b)
    if arrays["truth"]:
        metrics["truth"] = truth_scores(sol, arrays["truth"], schedule, t_first)
    return metrics


def _extras_without_cov(imu, synth, dataset):
    class _NoCov:
        solution = {"t": np.zeros(0)}
    return _extras(_NoCov(), imu, synth, dataset)


# ----------------------------------------------------------------------------- convert
def cmd_convert(args):
    if args.pos or args.imu_csv:
        return _convert_recording(args)
    convert_turin(args.dataset, args.out, imu_file=args.imu, storage=args.storage,
                  seed=args.seed, duration=args.duration, force=args.force)
    return 0


def convert_turin(dataset_dir, out, *, imu_file=None, storage="mcap", seed=0, duration=None,
                  force=False):
    """The Turin dataset at ``dataset_dir`` into the bag ``out`` (``convert`` and ``demo``).

    ``imu_file``: a NaveGo-format IMU file, else the IMU is synthesized with ``seed``;
    ``duration``: only the first seconds of the drive. Returns the BagWriteResult."""
    from .data.bag_contract import BagError
    from .data.bag_write import convert_dataset
    if duration is not None and not duration > 0:
        raise UsageError("--duration must be positive (s)")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise UsageError(f"--out {out}: exists and is not empty (use --force to overwrite)")
    dataset = _load_dataset(dataset_dir, imu_file)
    imu, synth = _imu_source(dataset, "ekinox", seed)
    print(f"IMU: {imu.source}", file=sys.stderr)
    try:
        res = convert_dataset(dataset, imu, synth.truth if synth is not None else None, out,
                              storage=storage, seed=seed if synth else None,
                              duration=duration, progress=Progress("convert"), force=force)
    except BagError as exc:
        raise UsageError(str(exc)) from None
    _print_bag_written(res)
    return res


def _print_bag_written(res):
    counts = ", ".join(f"{k} {v}" for k, v in res.counts.items())
    print(f"wrote {res.path} ({res.storage}, {res.size_bytes / 1e6:.1f} MB, "
          f"{res.t_end - res.t_start:.0f} s of data) in {res.wall_time:.1f} s: {counts}")


def _convert_recording(args):
    """``convert --pos F.pos --imu-csv F.csv --imu-columns MAP``: a recording into a bag."""
    from .data.bag_contract import BagError
    from .recording import import_recording
    if not (args.pos and args.imu_csv and args.imu_columns):
        raise UsageError("importing a recording needs --pos, --imu-csv and --imu-columns")
    if args.out == "bags/turin_bag":
        raise UsageError("give --out for the imported bag")
    try:
        res = import_recording(args.pos, args.imu_csv, args.imu_columns, args.out,
                               storage=args.storage, progress=Progress("convert"),
                               force=args.force)
    except (BagError, ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None
    _print_bag_written(res)
    return 0


# ----------------------------------------------------------------------------- calibrate
def _new_output(path, force):
    """``path`` as a Path; refused when it exists and not ``force``."""
    out = Path(path)
    if out.exists() and not force:
        raise UsageError(f"--out {out}: exists (use --force to overwrite)")
    return out


def _write_params_file(out, head, values):
    """A node parameters file: the comment lines ``head``, then ``values`` (validated)."""
    import yaml
    from . import config
    config.validate(values)
    body = yaml.safe_dump({"ins_gnss_fusion": {"ros__parameters": config.nest(values)}},
                          sort_keys=False, default_flow_style=None)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(head) + "\n" + body, encoding="utf-8")


def cmd_calibrate(args):
    from .data.bag_contract import BagError
    from .recording import calibrate_bag, calibration_report, write_params_yaml
    if not args.min_standstill > 0:
        raise UsageError("--min-standstill must be positive (s)")
    out = _new_output(args.out, args.force)
    try:
        cal = calibrate_bag(args.bag, imu_topic=args.imu_topic, fix_topic=args.fix_topic,
                            vel_topic=args.vel_topic, convention=args.convention,
                            min_standstill=args.min_standstill)
    except (BagError, ValueError, OSError) as exc:
        raise UsageError(_about(args.bag, exc)) from None
    out.parent.mkdir(parents=True, exist_ok=True)
    write_params_yaml(cal, out)
    print(calibration_report(cal))
    print(f"wrote {out}: give it to replay (--params) or the node (--params-file)")
    return 0


def cmd_nhc_frame(args):
    """The NHC's frame and lever from a GNSS-aided solution, as a parameters file."""
    from .analysis.calibration import estimate_nhc_frame
    from .analysis.solution_io import read_solution
    if not args.min_speed >= 0:
        raise UsageError("--min-speed must be 0 or more (m/s)")
    out = _new_output(args.out, args.force)
    try:
        sol = read_solution(args.solution)
    except (OSError, ValueError, KeyError) as exc:
        raise UsageError(_about(args.solution, exc)) from None
    frame = estimate_nhc_frame(sol, min_speed=args.min_speed)
    if frame is None:
        raise UsageError(f"{args.solution}: fewer than 100 GNSS-aided rows driving straight "
                         f"faster than {args.min_speed:g} m/s: no NHC frame")
    values = {"aids.nhc_mount_rpy": [round(float(x), 5) for x in frame.rpy],
              "aids.nhc_lever": [round(float(x), 3) for x in frame.lever]}
    head = [f"# NHC frame from {args.solution} (ins-gnss-fusion nhc-frame; {frame.samples} "
            f"GNSS-aided rows faster than {args.min_speed:g} m/s)",
            f"# lateral velocity in that frame: {frame.lateral_rms:.3f} m/s RMS, "
            f"{frame.lateral_rms_lever:.3f} m/s with the lever (aids.nhc_std above it)"]
    _write_params_file(out, head, values)
    print("\n".join(h[2:] for h in head))
    print(f"aids.nhc_mount_rpy {values['aids.nhc_mount_rpy']} rad, aids.nhc_lever "
          f"{values['aids.nhc_lever']} m")
    print(f"wrote {out}: give it to run or replay (--params) or the node (--params-file)")
    return 0


def cmd_gnss_drift(args):
    """The receiver's position-error random walk from its own fixes and velocities."""
    from .analysis.receiver_drift import receiver_drift
    from .data.bag_contract import BagError
    if (args.bag is None) == (args.dataset is None):
        raise UsageError("give a bag or --dataset DIR (one of them)")
    out = _new_output(args.out, args.force) if args.out else None
    source = args.bag or args.dataset
    try:
        if args.bag is not None:
            from .data.bag_read import read_bag_arrays
            from .data.bag_read import missing_topic
            arrays = read_bag_arrays(args.bag, fix_topic=args.fix_topic,
                                     vel_topic=args.vel_topic)
            for role, topic, option in (("fix", args.fix_topic, "--fix-topic"),
                                        ("velocity", args.vel_topic, "--vel-topic")):
                problem = missing_topic(args.bag, arrays["topics"], role, topic, option)
                if problem:
                    raise UsageError(problem + " (gnss-drift needs both)")
            gnss = arrays["gnss"]
        else:
            from .data.turin import load_dataset
            g = load_dataset(args.dataset).gnss
            gnss = {"t": g.t, "llh": g.llh, "vel_n": g.vel_n}
        if "llh" not in gnss or "vel_n" not in gnss:
            raise ValueError("needs both the fixes and the GNSS velocities")
        drift = receiver_drift(gnss)
    except (BagError, ValueError, OSError, KeyError) as exc:
        raise UsageError(_about(source, exc)) from None
    lines = [f"receiver position error against its own velocity, {source} "
             f"({drift['steps']} steps, {drift['gaps']} breaks):",
             "  lag (s)   var N, E, D (m^2)            var / lag (m^2/s)"]
    for lag, var in zip(drift["lags_s"], drift["var_m2"]):
        lines.append(f"  {lag:7.0f}   {var[0]:7.3f} {var[1]:7.3f} {var[2]:7.3f}"
                     f"      {var[0] / lag:7.4f} {var[1] / lag:7.4f} {var[2] / lag:7.4f}")
    rw = [round(float(v), 3) for v in drift["pos_rw"]]
    lines.append(f"gnss.pos_rw {rw} m/sqrt(s) (the square root of the slope of var against "
                 "the lag; var / lag flat: a random walk)")
    print("\n".join(lines))
    if out is not None:
        head = [f"# gnss.pos_rw of {source}, measured by ins-gnss-fusion gnss-drift from the "
                "receiver's own fixes and velocities", "# (no reference). A post-processing "
                "setting (run or replay --smooth): --params takes one file, so copy the line",
                "# into your parameters file (e.g. the one calibrate wrote)."]
        _write_params_file(out, head, {"gnss.pos_rw": rw})
        print(f"wrote {out}")
    return 0


# ----------------------------------------------------------------------------- replay
def cmd_replay(args):
    from .data.bag_contract import BagError
    from .data.bag_read import read_bag_arrays
    from .data.bag_solution import odometry_bag_to_solution
    from .replay import ReplayError, ReplayInputError, run_replay
    bag = Path(args.bag)
    if not bag.exists():
        raise UsageError(f"{bag}: no such bag")
    if not args.output_rate > 0:
        raise UsageError("--output-rate must be positive (Hz)")
    rate = args.rate
    if rate != "max":
        try:
            rate = float(rate)
        except ValueError:
            raise UsageError(f"--rate {args.rate}: expected a positive number or max") from None
        if not rate > 0:
            raise UsageError("--rate must be positive, or max")
    out = _prepare_out_dir(args.out, args.force)
    schedule = _load_schedule(args.outages)
    if args.params:
        _load_params(args.params)
    topics = (args.imu_topic, args.fix_topic, args.vel_topic)
    try:
        arrays = read_bag_arrays(bag, imu_topic=topics[0], fix_topic=topics[1],
                                 vel_topic=topics[2])
    except (BagError, OSError, ValueError) as exc:
        raise UsageError(_about(bag, exc)) from None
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
    from .data.bag_read import missing_topic
    for role, topic, option in (("fix", topics[1], "--fix-topic"),
                                ("velocity", topics[2], "--vel-topic")):
        problem = missing_topic(bag, arrays["topics"], role, topic, option)
        if problem:         # position-only and velocity-only sources work: said, not refused
            print(f"warning: {problem}: the replay runs without it", file=sys.stderr)
    has_truth = bool(arrays["truth"])
    init = args.init or ("truth" if has_truth else "auto")
    from .replay import is_turin_bag
    # a Turin bag is scored against the dataset's reference: refused now if it is missing
    dataset = _load_dataset(args.dataset) if is_turin_bag(arrays) else None
    if args.force and out.is_dir():
        clear_outputs(out)
    t_start = time.perf_counter()
    try:
        rep = run_replay(bag, out, args.outages if len(schedule) else None, rate, args.params,
                         output_rate=args.output_rate, arrays=arrays, init=init,
                         topics=topics, log=lambda m: print(m, file=sys.stderr))
    except ReplayInputError as exc:      # (refused before anything was made)
        about = bag if str(exc).startswith("--init") or not args.params else args.params
        raise UsageError(f"{about}: {exc}") from None
    except ReplayError as exc:
        print(f"ins-gnss-fusion replay: error: {exc}", file=sys.stderr)
        return 1
    sol = odometry_bag_to_solution(rep["output_bag"])
    if len(sol["t"]) < 2:
        log_file = out / "logs" / "fusion_node.log"
        why = "no IMU after t0"
        if init == "auto":
            waiting = _last_initializing(log_file)
            why = "it never initialized from the bag" + (f": {waiting}" if waiting else "")
        print(f"ins-gnss-fusion replay: error: the fusion node gave {len(sol['t'])} solution "
              f"rows, nothing to evaluate (init {init}: {why}); see {log_file}",
              file=sys.stderr)
        return 1
    t_first = rep["t_first_imu"]
    _graph_gnss_on(sol, rep["output_bag"], schedule, t_first)
    wall = time.perf_counter() - t_start
    duration = float(arrays["imu"]["t"][-1] - arrays["imu"]["t"][0])
    from . import config
    from .replay import compare_solutions, offline_run, outages_not_aided
    offline = offline_run(arrays, rep["node_params"], schedule, t_first, args.output_rate,
                          record=args.smooth)
    # gnss_on as in the graph's rows (off inside the outages): the smoothed rows keep it
    outages_not_aided(offline.solution, schedule, t_first)
    smoothed = _smooth(offline, "replay") if args.smooth else None
    if dataset is None:
        return _report_generic_replay(args, out, sol, arrays, rep, schedule, offline.solution,
                                      init, wall, duration, smoothed)
    custom = arrays.get("custom") or {}
    meta = {"mode": "replay through the ROS 2 graph",
            "filter": config.validate(rep["node_params"])["filter.type"], "bag": str(bag),
            "imu": _bag_imu_meta(custom), "outages": schedule.to_dict(),
            "t_first_imu": t_first, "run_time_s": wall, "graph_time_s": rep["wall_time_s"],
            "data_duration_s": duration, "dataset": str(args.dataset),
            "command": " ".join(sys.argv), "rate": str(args.rate),
            "counts": rep["counts"], "params_file": args.params,
            "graph_cpu_s": rep["cpu_s"],
            "graph_finished_by_parameter": rep["finished_by_parameter"]}
    extras = {"imu_t": arrays["imu"]["t"], "imu_accel": arrays["imu"]["accel"],
              "run_time_s": wall, "data_duration_s": duration}
    synthesized = bool(meta["imu"].get("synthesized"))
    if synthesized:
        from .core.imu_model import ImuErrorModel
        from .data.synth import synthesize_imu
        seed = int(meta["imu"].get("seed") or 0)
        synth = synthesize_imu(dataset.ref, ImuErrorModel.from_navego(dataset.params), seed=seed)
        if synth.errors is not None:
            extras["true_bias"] = {"t": synth.errors.t, "gyro": synth.errors.total_gyro_bias(),
                                   "accel": synth.errors.total_accel_bias(),
                                   "label": "simulated truth (constant + RW + GM)"}
    else:
        extras["true_bias"] = {"gyro": np.asarray(dataset.params.gb_sta),
                               "accel": np.asarray(dataset.params.ab_sta),
                               "label": "reference constant drifts (gb_sta, ab_sta)"}
    meta["init"] = init
    rep["replay_vs_offline"] = meta["replay_vs_offline"] = compare_solutions(
        sol, offline.solution)
    metrics = _write_outputs(out, sol, dataset, schedule, t_first, extras, meta)
    _print_graph_summary(rep, duration)
    if smoothed is not None:
        from . import smoothing
        smoothing.write_outputs(out, smoothed, metrics, dataset, schedule, t_first, extras)
    return 0


def _last_initializing(log_file):
    """What the node's last 'initializing: ...' diagnostics line says it waits for, or ''."""
    try:
        lines = Path(log_file).read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return ""
    marker = "initializing: "
    for line in reversed(lines):
        if marker in line:
            return line.split(marker, 1)[1].strip()
    return ""


def _graph_gnss_on(sol, output_bag, schedule, t_first):
    """``gnss_on`` of the graph's rows, as in run: GNSS-aided when a fix (as the injector
    let it through) is stamped within GNSS_ON_WINDOW before the row, and never inside a
    scheduled outage."""
    from .replay import recorded_stamps
    from .solution import GNSS_ON_WINDOW
    fix_t = recorded_stamps(output_bag, "/gnss/fix")
    i = np.searchsorted(fix_t, sol["t"], side="right") - 1
    last = np.where(i >= 0, fix_t[np.clip(i, 0, None)], -np.inf) if len(fix_t) else \
        np.full(len(sol["t"]), -np.inf)
    on = (sol["t"] - last <= GNSS_ON_WINDOW)
    if len(schedule):
        on &= ~schedule.in_outage(sol["t"], t_first)
    sol["gnss_on"] = on.astype(float)


def _print_graph_summary(rep, duration):
    from .analysis.resources import cpu_shares
    c = rep["counts"]
    print(f"graph: {c['imu_in']} IMU and {c['fix_in']} fixes in the bag; the injector let "
          f"{c['fix_relayed']} fixes through; the node took {c['imu_node']} IMU messages and "
          f"{c['fix_node']} fixes; {c['odometry_out']} odometry messages recorded; "
          f"{rep['wall_time_s']:.1f} s in the graph ({duration / rep['wall_time_s']:.1f}x "
          f"real time)")
    if rep["cpu_s"]:
        print("CPU while playing (share of one core): "
              + cpu_shares(rep["cpu_s"], rep["wall_time_s"]))
    kv = c.get("node_diagnostics") or {}
    late = sum(int(kv.get(f"{k} late", 0)) + int(kv.get(
        f"{k} rejected: older than the kept IMU history", 0)) for k in ("gnss_pos", "gnss_vel"))
    if late:
        print(f"warning: {late} fixes reached the fusion node after the IMU had passed them "
              f"(delivered late by the transport, beyond the sort window): this replay "
              f"differs from the offline run", file=sys.stderr)
    cmp_ = rep.get("replay_vs_offline") or {}
    if cmp_.get("rows_compared"):
        print(f"replay vs offline run on the same data: {cmp_['rows_compared']} rows, "
              f"max position difference {cmp_['max_position_diff_m']:.2e} m, attitude "
              f"{cmp_['max_attitude_diff_rad']:.2e} rad")


def _print_gnss_summary(metrics, out, solution=True):
    """The figures of a solution against a bag's GNSS, after the files written (``solution``:
    a solution.csv among them)."""
    files = "solution.csv, report.md" if solution else "report.md"
    print(f"wrote {out}/{files}, metrics.json and "
          f"{len(list(Path(out).glob('*.png')))} figures")
    res = metrics.get("position_residuals") or {}
    if res.get("horizontal_rms_m") is not None:
        print(f"GNSS-on residuals (solution - fix, {res['n_used']} fixes): horizontal RMS "
              f"{res['horizontal_rms_m']:.3f} m, vertical RMS {res['vertical_rms_m']:.3f} m "
              f"(receiver's stated sigma {res['stated_horizontal_sigma_median_m']:.3f} m)")
    drift = metrics.get("outage_drift") or {}
    for o in drift.get("outages") or []:
        last = o.get("last_horizontal_m")
        if last is None or last != last:
            print(f"warning: outage {o['index']} ({o['duration_s']:.0f} s) withheld no fix "
                  f"(it lies outside the bag's GNSS, or its time_reference is not that of "
                  f"its figures): no drift figure for it", file=sys.stderr)
            continue
        cells = ", ".join(f"{t:g} s {d:.2f} m" for t, d in zip(drift["drift_times_s"],
                                                              o["horizontal_at_m"]) if d is not None)
        print(f"outage {o['index']} ({o['duration_s']:.0f} s), horizontal distance from the "
              f"withheld fixes: {cells}; {last:.2f} m at {o['last_tau_s']:.1f} s")
    truth = metrics.get("truth") or {}
    acc = truth.get("gnss_on") or {}
    if acc.get("n_samples"):
        print(f"GNSS-on error vs the bag's truth: horizontal RMS "
              f"{acc['horizontal_rms_m']:.3f} m, vertical RMS {acc['vertical_rms_m']:.3f} m")
    o = truth.get("outages")
    if o:
        cells = ", ".join(f"{int(t)} s {a:.2f} m" for t, a in zip(o["t_offs"], o["a"]["E_XYZ"])
                          if a == a)
        print(f"outage drift vs truth, E_XYZ a(T_OFF): {cells}")


def _report_generic_replay(args, out, sol, arrays, rep, schedule, offline, init, wall,
                           duration, smoothed=None):
    """A user's bag: the solution against the bag's GNSS (GNSS-on residuals, outage drift
    against the withheld fixes, sigmas, biases) and, when the bag has a ground truth, the
    error figures against it; the same of ``smoothed`` (the smoothed offline rebuild) beside
    them."""
    from . import config
    from .analysis.solution_io import write_meta, write_solution
    from .replay import compare_solutions
    params = config.validate(rep["node_params"])
    t_first = rep["t_first_imu"]
    meta = {"mode": "replay through the ROS 2 graph", "filter": params["filter.type"],
            "bag": str(args.bag), "init": init, "outages": schedule.to_dict(),
            "t_first_imu": t_first,
            "run_time_s": wall, "graph_time_s": rep["wall_time_s"],
            "data_duration_s": duration, "command": " ".join(sys.argv),
            "rate": str(args.rate), "counts": rep["counts"], "params_file": args.params,
            "graph_cpu_s": rep["cpu_s"], "topics": [args.imu_topic, args.fix_topic,
                                                    args.vel_topic]}
    rep["replay_vs_offline"] = meta["replay_vs_offline"] = compare_solutions(sol, offline)
    write_solution(out / "solution.csv", sol)
    write_meta(out, meta)
    metrics = _bag_report(out, sol, arrays, schedule, t_first, params.gnss.lever_arm_b, meta)
    _print_graph_summary(rep, duration)
    _print_gnss_summary(metrics, out)
    if smoothed is not None:
        from . import smoothing
        smoothing.write_bag_outputs(out, smoothed, metrics,
                                    _bag_metrics(smoothed.solution, arrays, schedule, t_first,
                                                 params.gnss.lever_arm_b))
    return 0


def _bag_imu_meta(custom):
    """The IMU description of a bag written by ``convert`` (its custom data)."""
    k = "ins_gnss_fusion."
    src = str(custom.get(k + "imu_source", ""))
    imu = {"source": src,
           "synthesized": str(custom.get(k + "imu_synthesized", "")).lower() == "true"}
    try:
        imu["seed"] = int(custom.get(k + "seed"))
    except (TypeError, ValueError):
        pass
    if custom.get(k + "imu_sha256"):
        imu["sha256"] = custom[k + "imu_sha256"]
        imu["original"] = str(custom.get(k + "imu_original", "")).lower() == "true"
    return imu


# ----------------------------------------------------------------------------- demo
def cmd_demo(args):
    """convert (unless the bag is there and was made from the same data), then replay."""
    from .data.bag_read import read_custom_data
    bag = Path(args.bag)
    t0 = time.perf_counter()
    fresh = True
    if bag.is_dir() and any(bag.iterdir()) and not args.reconvert:
        try:
            fresh = not _demo_bag_matches(read_custom_data(bag), args.seed, args.duration)
        except Exception:   # noqa: BLE001 - an unreadable bag is simply made again
            fresh = True
    if fresh:
        print(f"== convert {args.dataset} -> {bag}", file=sys.stderr)
        convert_turin(args.dataset, bag, seed=args.seed, duration=args.duration, force=True)
    else:
        print(f"== reusing {bag} (seed {args.seed}; --reconvert to make it again)",
              file=sys.stderr)
    print(f"== replay {bag} with {args.outages} -> {args.out}", file=sys.stderr)
    # the replay's own defaults (topics, --init) through its parser: one set of options
    replay_argv = ["replay", str(bag), "--outages", str(args.outages), "--rate", str(args.rate),
                   "--dataset", str(args.dataset), "--out", str(args.out)]
    replay_argv += (["--params", str(args.params)] if args.params else []) + \
        (["--force"] if args.force else []) + (["--smooth"] if args.smooth else [])
    code = cmd_replay(build_parser().parse_args(replay_argv))
    print(f"demo finished in {time.perf_counter() - t0:.0f} s: {args.out}/report.md",
          file=sys.stderr)
    return code


def _demo_bag_matches(custom, seed, duration):
    """Whether a bag's custom data say ``convert`` made it with ``seed`` and ``duration``."""
    import json
    span = json.loads(custom.get("ins_gnss_fusion.span") or "{}")
    return (str(custom.get("ins_gnss_fusion.seed", "")) == str(seed)
            and span.get("duration_limit_s") == (None if duration is None else float(duration)))


# ----------------------------------------------------------------------------- parser
def build_parser():
    p = argparse.ArgumentParser(prog="ins-gnss-fusion",
                                description="Loosely coupled SINS/GNSS EKF (Al Bitar & "
                                            "Gavrilov 2019) on the Turin dataset and ROS 2.")
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp, imu=True):
        sp.add_argument("--dataset", default=_default_dataset(), help="dataset directory")
        if imu:
            sp.add_argument("--imu", default=None,
                            help="NaveGo-format ekinox_imu.mat to use instead of synthesizing")
        sp.add_argument("--force", action="store_true", help="overwrite existing outputs")

    r = sub.add_parser("run", help="the filter offline (no ROS): solution.csv + report.md")
    common(r)
    r.add_argument("--imu-errors", choices=("ekinox", "none"), default="ekinox")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--outages", default="none", help="outage schedule YAML, or none")
    r.add_argument("--params", default=None, help="parameters YAML (config/fusion.yaml)")
    r.add_argument("--filter", choices=("ekf", "ukf"), default=None,
                   help="the estimator (parameter filter.type): ekf, the paper's EKF, or "
                        "ukf, the sigma-point filter (default: the parameters' value, ekf)")
    r.add_argument("--aids", action="store_true",
                   help="land-vehicle aids on (aids.zupt, aids.zaru, aids.nhc; on Turin its "
                   "aids profile with the NHC misalignment): the paper's run has none")
    r.add_argument("--ins-only", action="store_true", help="mechanization only, no GNSS")
    r.add_argument("--output-rate", type=float, default=10.0, help="solution rate (Hz)")
    r.add_argument("--smooth", action="store_true",
                   help="also the RTS-smoothed solution (post-processing, uses the data after "
                   "each epoch): solution_smoothed.csv, same columns, and its outage table "
                   "beside the forward one in report.md")
    r.add_argument("--out", required=True)
    r.set_defaults(func=cmd_run)

    c = sub.add_parser("convert", help="the dataset to a rosbag2 (MCAP by default)")
    common(c)
    c.add_argument("--out", default="bags/turin_bag", help="bag directory to write")
    c.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    c.add_argument("--seed", type=int, default=0, help="seed of the synthesized IMU")
    c.add_argument("--duration", type=float, default=None,
                   help="only the first S seconds of the drive")
    c.add_argument("--pos", default=None, help="import instead: an RTKLIB .pos solution file "
                   "(llh or xyz, with velocities when present)")
    c.add_argument("--imu-csv", default=None, help="import: the IMU CSV file")
    c.add_argument("--imu-columns", default=None, help="import: the CSV's column map and units "
                   "(YAML or JSON; e.g. config/walk_0827_imu_columns.yaml)")
    c.set_defaults(func=cmd_convert)

    k = sub.add_parser("calibrate", help="a parameters file from a standstill in a bag")
    k.add_argument("bag")
    k.add_argument("--out", required=True, help="parameters YAML to write")
    k.add_argument("--imu-topic", default="/imu/data", help="the bag's sensor_msgs/Imu topic")
    k.add_argument("--fix-topic", default="/gnss/fix_raw",
                   help="its NavSatFix topic (latitude, local gravity; none: without)")
    k.add_argument("--vel-topic", default="/gnss/vel_raw",
                   help="its GNSS velocity topic (speed witness, mounting, time offset; "
                   "none: without)")
    k.add_argument("--convention", choices=("flu", "frd"), default="flu",
                   help="the IMU message axes (imu_convention)")
    k.add_argument("--min-standstill", type=float, default=2.0,
                   help="shortest standstill used (s)")
    k.add_argument("--force", action="store_true", help="overwrite --out")
    k.set_defaults(func=cmd_calibrate)

    n = sub.add_parser("nhc-frame", help="aids.nhc_mount_rpy and aids.nhc_lever from a "
                                         "GNSS-aided solution of a drive")
    n.add_argument("solution", help="solution.csv (or solution_smoothed.csv) of a run or "
                   "replay without the NHC")
    n.add_argument("--out", required=True, help="parameters YAML to write")
    n.add_argument("--min-speed", type=float, default=2.0, help="rows faster than this (m/s)")
    n.add_argument("--force", action="store_true", help="overwrite --out")
    n.set_defaults(func=cmd_nhc_frame)

    gd = sub.add_parser("gnss-drift", help="gnss.pos_rw: how fast the receiver's position "
                        "error wanders, from its own fixes and velocities (no reference)")
    gd.add_argument("bag", nargs="?", default=None, help="a rosbag2 with fixes and velocities")
    gd.add_argument("--dataset", default=None, help="or the Turin dataset folder")
    gd.add_argument("--fix-topic", default="/gnss/fix_raw")
    gd.add_argument("--vel-topic", default="/gnss/vel_raw")
    gd.add_argument("--out", default=None, help="parameters YAML to write (gnss.pos_rw)")
    gd.add_argument("--force", action="store_true", help="overwrite --out")
    gd.set_defaults(func=cmd_gnss_drift)

    p_ = sub.add_parser("replay", help="a bag through the live ROS 2 graph, then evaluate")
    p_.add_argument("bag")
    p_.add_argument("--outages", default="none", help="outage schedule YAML, or none")
    p_.add_argument("--rate", default="max", help="playback rate factor, or max (lossless)")
    p_.add_argument("--params", default=None, help="fusion node parameters YAML")
    p_.add_argument("--output-rate", type=float, default=10.0, help="solution rate (Hz)")
    p_.add_argument("--dataset", default=_default_dataset(), help="dataset with the reference "
                    "(a bag converted from Turin)")
    p_.add_argument("--init", choices=("auto", "truth"), default=None,
                    help="auto: the node initializes itself from the bag (the default when "
                    "the bag has no ground truth); truth: from the bag's first truth state")
    p_.add_argument("--imu-topic", default="/imu/data", help="the bag's sensor_msgs/Imu topic")
    p_.add_argument("--fix-topic", default="/gnss/fix_raw",
                    help="the bag's sensor_msgs/NavSatFix topic")
    p_.add_argument("--vel-topic", default="/gnss/vel_raw",
                    help="the bag's TwistWithCovarianceStamped topic (ENU), optional")
    p_.add_argument("--smooth", action="store_true",
                    help="also the RTS-smoothed offline rebuild (post-processing, uses the "
                    "data after each epoch): solution_smoothed.csv, same columns, and its "
                    "figures beside the forward ones in report.md and metrics.json")
    p_.add_argument("--out", required=True)
    p_.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p_.set_defaults(func=cmd_replay)

    d = sub.add_parser("demo", help="convert Turin, replay it through the graph with the "
                                    "paper's outages, evaluate (make demo)")
    d.add_argument("--dataset", default=_default_dataset())
    d.add_argument("--bag", default="bags/turin_bag", help="where the converted bag goes")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--outages", default="config/outages_paper.yaml")
    d.add_argument("--rate", default="max")
    d.add_argument("--params", default=None)
    d.add_argument("--out", default="results/turin")
    d.add_argument("--force", action="store_true", help="overwrite existing results")
    d.add_argument("--reconvert", action="store_true", help="convert even if the bag exists")
    d.add_argument("--duration", type=float, default=None,
                   help="only the first S seconds of the drive (a quick look; the paper's "
                   "outages need all of it)")
    d.add_argument("--smooth", action="store_true",
                   help="replay --smooth: also the smoothed solution (post-processing)")
    d.set_defaults(func=cmd_demo)

    e = sub.add_parser("evaluate", help="report.md + metrics.json + figures of a solution")
    e.add_argument("--solution", required=True)
    common(e)
    e.add_argument("--outages", default=None, help="outage schedule YAML (default: as run)")
    e.add_argument("--bag", default=None, help="score against this bag's GNSS (and its truth "
                   "when it has one) instead of the dataset's reference")
    e.add_argument("--params", default=None, help="with --bag: the parameters of the run "
                   "(the lever arm)")
    e.add_argument("--fix-topic", default="/gnss/fix_raw")
    e.add_argument("--vel-topic", default="/gnss/vel_raw")
    e.add_argument("--imu-topic", default="/imu/data")
    e.add_argument("--out", required=True)
    e.set_defaults(func=cmd_evaluate)
    from .batch import register as register_batch
    register_batch(sub)
    return p


def main(argv=None):
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0) if exc.code in (0, None) else EXIT_USAGE
    try:
        return args.func(args) or 0
    except UsageError as exc:
        print(f"ins-gnss-fusion {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
