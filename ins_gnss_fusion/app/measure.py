"""``nhc-frame`` and ``gnss-drift``: a measured setting as a parameters file.

The setting is measured from a solution or a recording.
"""
from dataclasses import dataclass

from .. import config
from ..analysis.nhc_frame import estimate_nhc_frame
from ..analysis.receiver_drift import receiver_drift
from ..analysis.solution_io import read_solution
from ..data.bag_contract import BagError
from ..data.bag_read import missing_topic, read_bag_arrays
from ..data.turin import load_dataset
from .calibrate import new_output
from .errors import UsageError


def _about(path, exc):
    text = str(exc)
    return text if text.startswith(str(path)) else f"{path}: {text}"


@dataclass
class Measured:
    """A measured setting: its parameter values, its file's comments, its figures.

    Its parameter ``values``, the comment ``lines`` of its file and what it was measured with
    (``figures``).
    """

    values: dict
    lines: list
    figures: object


def nhc_frame(solution, out=None, min_speed=2.0, force=False):
    """The NHC's frame and lever from a GNSS-aided solution.

    That is ``aids.nhc_mount_rpy`` and ``aids.nhc_lever``, written to ``out`` when given.
    """
    if not min_speed >= 0:
        raise UsageError("--min-speed must be 0 or more (m/s)")
    path = new_output(out, force) if out else None
    try:
        sol = read_solution(solution)
    except (OSError, ValueError, KeyError) as exc:
        raise UsageError(_about(solution, exc)) from None
    frame = estimate_nhc_frame(sol, min_speed=min_speed)
    if frame is None:
        raise UsageError(f"{solution}: fewer than 100 GNSS-aided rows driving straight "
                         f"faster than {min_speed:g} m/s: no NHC frame")
    values = {"aids.nhc_mount_rpy": [round(float(x), 5) for x in frame.rpy],
              "aids.nhc_lever": [round(float(x), 3) for x in frame.lever]}
    lines = [f"NHC frame from {solution} (ins-gnss-fusion nhc-frame; {frame.samples} "
             f"GNSS-aided rows faster than {min_speed:g} m/s)",
             f"lateral velocity in that frame: {frame.lateral_rms:.3f} m/s RMS, "
             f"{frame.lateral_rms_lever:.3f} m/s with the lever (aids.nhc_std above it)"]
    if path is not None:
        config.write_params_file(path, values, lines)
    return Measured(values, lines, frame)


def gnss_drift(bag=None, dataset=None, out=None, fix_topic="/gnss/fix_raw",
               vel_topic="/gnss/vel_raw", force=False):
    """The receiver's position-error random walk from its own fixes and velocities.

    That is ``gnss.pos_rw``, from a bag's fixes and velocities or the Turin dataset's, written
    to ``out`` when given.
    """
    if (bag is None) == (dataset is None):
        raise UsageError("give a bag or --dataset DIR (one of them)")
    path = new_output(out, force) if out else None
    source = bag or dataset
    try:
        gnss = _drift_gnss(bag, dataset, fix_topic, vel_topic)
        drift = receiver_drift(gnss)
    except (BagError, ValueError, OSError, KeyError) as exc:
        raise UsageError(_about(source, exc)) from None
    rw = [round(float(v), 3) for v in drift["pos_rw"]]
    lines = [f"gnss.pos_rw of {source}, measured by ins-gnss-fusion gnss-drift from the "
             "receiver's own fixes and velocities", "(no reference). A post-processing "
             "setting (run or replay --smooth): layer this file after your parameters file",
             "(--params mine.yaml,drift.yaml)."]
    if path is not None:
        config.write_params_file(path, {"gnss.pos_rw": rw}, lines)
    return Measured({"gnss.pos_rw": rw}, lines, drift)


def _drift_gnss(bag, dataset, fix_topic, vel_topic):
    if bag is None:
        g = load_dataset(dataset).gnss
        return {"t": g.t, "llh": g.llh, "vel_n": g.vel_n}
    arrays = read_bag_arrays(bag, fix_topic=fix_topic, vel_topic=vel_topic)
    for role, topic, option in (("fix", fix_topic, "--fix-topic"),
                                ("velocity", vel_topic, "--vel-topic")):
        problem = missing_topic(bag, arrays["topics"], role, topic, option)
        if problem:
            raise UsageError(problem + " (gnss-drift needs both)")
    gnss = arrays["gnss"]
    if "llh" not in gnss or "vel_n" not in gnss:
        raise ValueError("needs both the fixes and the GNSS velocities")
    return gnss
