"""What the subcommands share: option defaults and the lines they print."""
import sys
from pathlib import Path

import numpy as np

from ..analysis.gnss_metrics import MAX_INTERP_GAP_S
from ..app.batch import TOPICS


def default_dataset():
    """``bags/turin`` of the working directory, else of the package's source tree.

    The source tree is the one the package runs from (a command started outside the
    repository); else ``bags/turin`` (refused then, with its name).
    """
    here = Path("bags/turin")
    tree = Path(__file__).resolve().parents[2] / "bags" / "turin"
    return str(tree) if not here.is_dir() and tree.is_dir() else str(here)


def command_line():
    return " ".join(sys.argv)


def add_params(parser, what="fusion node parameters YAML"):
    parser.add_argument("--params", default=None,
                        help=f"{what}; several, comma-separated, are layered (later files "
                        "override earlier ones, as repeated --params-file do)")


def add_topics(parser):
    """The bag topic options of replay, batch and tune (defaults: the bag contract's)."""
    imu, fix, vel, wheel = TOPICS
    parser.add_argument("--imu-topic", default=imu,
                        help="the bag's sensor_msgs/Imu topic")
    parser.add_argument("--fix-topic", default=fix,
                        help="the bag's sensor_msgs/NavSatFix topic")
    parser.add_argument("--vel-topic", default=vel,
                        help="the bag's TwistWithCovarianceStamped topic (ENU), optional")
    parser.add_argument("--wheel-topic", default=wheel,
                        help="the bag's wheel odometry (nav_msgs/Odometry), fused with "
                        "wheel.enabled; optional")


def fmt(x):
    """A figure in three significant digits ('-' for none, 'nan')."""
    if x is None:
        return "-"
    x = float(x)
    if not np.isfinite(x):
        return "nan"
    return f"{x:.3g}"


def print_bag_written(res):
    counts = ", ".join(f"{k} {v}" for k, v in res.counts.items())
    print(f"wrote {res.path} ({res.storage}, {res.size_bytes / 1e6:.1f} MB, "
          f"{res.t_end - res.t_start:.0f} s of data) in {res.wall_time:.1f} s: {counts}")


def print_summary(metrics, out):
    """The figures of a Turin drive solution: files, GNSS-on error, outage table."""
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
            cells = [f"{fmt(ours[i]):>8}/{fmt(paper[i] if paper else None):<8}"
                     for i in range(len(t_offs))]
            print(f"  {p:<14} " + " ".join(cells))
    run = metrics.get("run") or {}
    if run.get("run_time_s"):
        print(f"run time {run['run_time_s']:.2f} s, real-time factor "
              f"{run.get('real_time_factor') or float('nan'):.0f}x")


def print_gnss_summary(metrics, out, solution=True):
    """The figures of a solution against a bag's GNSS, after the files written.

    ``solution``: a solution.csv among them.
    """
    files = "solution.csv, report.md" if solution else "report.md"
    print(f"wrote {out}/{files}, metrics.json and "
          f"{len(list(Path(out).glob('*.png')))} figures")
    res = metrics.get("position_residuals") or {}
    if res.get("horizontal_rms_m") is not None:
        print(f"GNSS-on residuals (solution - fix, {res['n_used']} fixes): horizontal RMS "
              f"{res['horizontal_rms_m']:.3f} m, vertical RMS {res['vertical_rms_m']:.3f} m "
              f"(receiver's stated sigma {res['stated_horizontal_sigma_median_m']:.3f} m)")
    _print_drift(metrics.get("outage_drift") or {})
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


def _print_drift(drift):
    for o in drift.get("outages") or []:
        last = o.get("last_horizontal_m")
        name = f"outage {o['index']} ({o['duration_s']:.0f} s)"
        if (last is None or last != last) and o.get("n_withheld"):
            print(f"warning: {name}: its {o['n_withheld']} withheld fixes lie outside the "
                  f"solution's span (the IMU starts after them or ends before them): no drift "
                  f"figure for it", file=sys.stderr)
            continue
        if last is None or last != last:
            print(f"warning: {name} withheld no fix (it lies outside the bag's GNSS, or its "
                  f"time_reference is not that of its figures): no drift figure for it",
                  file=sys.stderr)
            continue
        cells = ", ".join(f"{t:g} s {d:.2f} m" for t, d in zip(drift["drift_times_s"],
                                                              o["horizontal_at_m"])
                          if d is not None and d == d)
        print(f"{name}, horizontal distance from the withheld fixes: {cells}; {last:.2f} m "
              f"at {o['last_tau_s']:.1f} s")
        if o["duration_s"] - o["last_tau_s"] > MAX_INTERP_GAP_S:
            print(f"warning: {name}: its last withheld fix is {o['last_tau_s']:.1f} s in (the "
                  f"GNSS or the solution ends there): no drift figure after it",
                  file=sys.stderr)


def print_graph_summary(rep, duration):
    """What the graph of a replay did.

    Messages in and out, CPU, late fixes, the check against the offline run.
    """
    from ..analysis.resources import cpu_shares
    c = rep["counts"]
    print(f"graph: {c['imu_in']} IMU and {c['fix_in']} fixes in the bag; the injector let "
          f"{c['fix_relayed']} fixes through; the node took {c['imu_node']} IMU messages and "
          f"{c['fix_node']} fixes; {c['odometry_out']} odometry messages recorded; "
          f"{rep['wall_time_s']:.1f} s in the graph ({duration / rep['wall_time_s']:.1f}x "
          f"real time)")
    if rep["cpu_s"]:
        print("CPU while playing (share of one core): "
              + cpu_shares(rep["cpu_s"], rep["wall_time_s"]))
    levels = c.get("diagnostics_levels") or {}
    if levels:
        total = sum(levels.values())
        said = c.get("diagnostics_messages") or {}
        top = next(iter(said), None)
        if top is not None:
            top = f"{top} ({said[top]} of the {total - levels.get('OK', 0)} not OK)"
        print("diagnostics: " + ", ".join(f"{n / total:.0%} {name}" for name, n in
                                          sorted(levels.items()))
              + f" of the {total} reports while running"
              + f" ({c.get('diagnostics_initializing', 0)} before, initializing)"
              + (f"; most often: {top}" if top else ""))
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
