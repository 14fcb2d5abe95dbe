"""``evaluate``: a solution against the Turin reference, or a bag's own GNSS."""
from pathlib import Path

from .. import config
from ..analysis.solution_io import SolutionError, read_meta, read_solution
from ..data.bag_contract import BagError
from ..data.bag_read import read_bag_arrays
from ..data.outages import OutageSchedule
from .bag_run import bag_report
from .errors import UsageError
from .parameters import run_parameters
from .run import load_schedule, prepare_out_dir
from .turin_run import imu_meta, imu_source, load_turin, report_extras


def read_solution_file(path):
    """A solution.csv; UsageError when it cannot be read."""
    try:
        return read_solution(Path(path))
    except (SolutionError, OSError, ValueError) as exc:
        raise UsageError(str(exc)) from None


def evaluate_dataset(solution, dataset_dir, out, imu_file=None, outages=None, force=False,
                     figures=True):
    """``evaluate``: a solution.csv against the Turin reference; returns the metrics.

    No figures without ``figures`` (the same report tables and metrics.json).
    """
    from ..analysis.report import evaluate_solution, make_figures, write_report
    sol_path = Path(solution)
    sol = read_solution_file(sol_path)
    out = prepare_out_dir(out, force)
    meta = read_meta(sol_path.parent, missing_ok=True) or {}
    dataset = load_turin(dataset_dir, imu_file)
    _overlapping(sol_path, sol["t"], dataset.ref.t, dataset_dir)
    if outages is not None:
        schedule = load_schedule(outages)
    elif meta.get("outages"):
        o = meta["outages"]
        schedule = OutageSchedule.from_params(o.get("starts", []), o.get("durations", []),
                                              o.get("time_reference", "first_imu"))
    else:
        schedule = load_schedule(None)
    run_imu = meta.get("imu") or {}
    seed = int(run_imu.get("seed", 0) or 0)
    imu, synth = imu_source(dataset, run_imu.get("errors", "ekinox") or "ekinox", seed)
    t_first = float(meta.get("t_first_imu", imu.t[0]))
    extras = report_extras(sol, None, imu, synth, dataset)
    meta = dict(meta)
    meta.setdefault("imu", imu_meta(imu, synth, run_imu.get("seed", 0), "ekinox"))
    meta["evaluated"] = str(sol_path)
    out.mkdir(parents=True, exist_ok=True)
    metrics = evaluate_solution(sol, dataset.ref, dataset.gnss, schedule, t_first, extras)
    figs = make_figures(out, sol, dataset.ref, metrics, extras) if figures else {}
    write_report(out, metrics, figs, meta)
    return metrics


def _overlapping(path, sol_t, ref_t, dataset_dir):
    """Refuse a solution none of whose rows lie within the dataset's reference.

    A solution of another recording (a user's bag): it is scored against that bag's GNSS.
    """
    if len(sol_t) and len(ref_t) and ref_t[0] <= sol_t[-1] and sol_t[0] <= ref_t[-1]:
        return
    span = f"[{sol_t[0]:.3f}, {sol_t[-1]:.3f}] s" if len(sol_t) else "no rows"
    raise UsageError(f"{path}: its rows ({span}) are not within the reference of "
                     f"{dataset_dir} ([{ref_t[0]:.3f}, {ref_t[-1]:.3f}] s): a solution of "
                     f"another recording is scored against its bag (--bag BAG)")


def evaluate_bag(solution, bag, out, params=None, outages=None, topics=None, force=False,
                 command="ins-gnss-fusion evaluate", figures=True):
    """``evaluate --bag``: a solution against a user's bag; returns the metrics.

    Against its GNSS; against its truth if any; the figures with ``figures``.
    """
    sol = read_solution_file(solution)
    out = prepare_out_dir(out, force)
    imu_topic, fix_topic, vel_topic = topics
    try:
        arrays = read_bag_arrays(bag, imu_topic=imu_topic, fix_topic=fix_topic,
                                 vel_topic=vel_topic)
    except (BagError, OSError, ValueError) as exc:
        text = str(exc)
        raise UsageError(text if text.startswith(str(bag)) else f"{bag}: {text}") from None
    if not arrays["gnss"]:
        raise UsageError(f"{bag}: no GNSS topic {fix_topic} or {vel_topic}")
    values = run_parameters(params) if params else config.validate()
    schedule = load_schedule(outages)
    imu_t = arrays["imu"].get("t")
    t_first = float(imu_t[0]) if imu_t is not None and len(imu_t) else float(sol["t"][0])
    meta = {"mode": "evaluation of a solution against a bag", "solution": str(solution),
            "bag": str(bag), "outages": schedule.to_dict(), "t_first_imu": t_first,
            "command": command, "params_file": params}
    out.mkdir(parents=True, exist_ok=True)
    return bag_report(out, sol, arrays, schedule, t_first, values.gnss.lever_arm_b, meta,
                      figures=figures)
