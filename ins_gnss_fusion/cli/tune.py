"""``ins-gnss-fusion tune``: a vehicle profile learned from recordings' own GNSS."""
import sys

from ..app.errors import UsageError
from ..app.tune import TuneError, tune_to_file
from .common import add_topics


def register(subparsers):
    """Add the ``tune`` subcommand."""
    t = subparsers.add_parser(
        "tune", help="tune the noise, floors, gate and timing on a recording's own GNSS: "
        "a vehicle profile + report.md",
        description="Withhold the recordings' own GNSS in windows (10-60 s, in motion, "
        "turns and straights), run candidate settings offline on Dask (as batch) and keep "
        "the one of least drift and best consistency on the tune windows; report it on "
        "held-out windows. Writes --out (only the tuned settings, with their provenance), "
        "report.md and tune_objective.png beside it. Exit status 2 for bad arguments or "
        "a recording too short to tune on.")
    t.add_argument("bags", nargs="+", help="bags: a rosbag2 directory, a directory holding "
                   "bags or a glob (quoted) of either")
    t.add_argument("--params", default=None, metavar="CAL.yaml",
                   help="the starting parameters (calibrate's file); several, "
                   "comma-separated, are layered")
    t.add_argument("--out", required=True, metavar="TUNED.yaml", help="the profile to write")
    t.add_argument("--windows", type=int, default=9,
                   help="windows of withheld GNSS per bag (every third held out; default 9)")
    t.add_argument("--budget", type=int, default=60, help="candidates to run (default 60)")
    t.add_argument("--workers", type=int, default=2,
                   help="worker processes of the local cluster (default 2)")
    t.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler (as batch)")
    t.add_argument("--seed", type=int, default=0, help="the sampler's seed")
    t.add_argument("--min-speed", type=float, default=0.5,
                   help="GNSS speed a window must keep throughout (m/s, default 0.5)")
    add_topics(t)
    t.add_argument("--force", action="store_true", help="replace --out and report.md")
    t.set_defaults(func=cmd_tune)
    return t


def cmd_tune(args):
    topics = (args.imu_topic, args.fix_topic, args.vel_topic, args.wheel_topic)
    try:
        result, written = tune_to_file(
            args.bags, args.params, args.out, n_windows=args.windows, budget=args.budget,
            workers=args.workers, scheduler=args.scheduler, seed=args.seed,
            min_speed=args.min_speed, topics=topics, force=args.force,
            log=lambda m: print(m, file=sys.stderr))
    except (TuneError, ValueError, ConnectionError) as exc:
        raise UsageError(str(exc)) from None
    start, best = result.trials[0], result.best
    held = result.held_out
    print(f"wrote {', '.join(str(p) for p in written)}: {len(result.trials)} candidates in "
          f"{result.wall_time_s:.0f} s; objective on the tune windows {start.value:.3f} -> "
          f"{best.value:.3f}, on the held-out windows {held['start']['value']:.3f} -> "
          f"{held['best']['value']:.3f}")
    if not held["best"]["value"] < held["start"]["value"]:
        print("warning: the tuned settings do not beat the starting ones on the held-out "
              "windows (they fit the tune windows only): keep the starting file, or tune on "
              "a longer recording or more of them", file=sys.stderr)
    return 0
