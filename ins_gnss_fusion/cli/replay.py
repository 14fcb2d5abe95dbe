"""``ins-gnss-fusion replay``: a bag through the live ROS 2 graph, then evaluated."""
import sys

from ..app import smoothing
from ..app.replay import ReplayError, ReplayOptions, replay_bag
from .common import (add_params, add_topics, command_line, default_dataset,
                     print_graph_summary, print_gnss_summary, print_summary)


def register(sub):
    p = sub.add_parser("replay", help="a bag through the live ROS 2 graph, then evaluate")
    p.add_argument("bag")
    p.add_argument("--outages", default="none", help="outage schedule YAML, or none")
    p.add_argument("--rate", default="max", help="playback rate factor, or max (lossless)")
    add_params(p)
    p.add_argument("--output-rate", type=float, default=10.0, help="solution rate (Hz)")
    p.add_argument("--dataset", default=default_dataset(), help="dataset with the reference "
                   "(a bag converted from Turin)")
    p.add_argument("--init", choices=("auto", "truth"), default=None,
                   help="auto: the node initializes itself from the bag (the default when "
                   "the bag has no ground truth); truth: from the bag's first truth state")
    add_topics(p)
    p.add_argument("--smooth", action="store_true",
                   help="also the RTS-smoothed offline rebuild (post-processing, uses the "
                   "data after each epoch): solution_smoothed.csv, same columns, and its "
                   "figures beside the forward ones in report.md and metrics.json")
    p.add_argument("--no-figures", action="store_true",
                   help="no PNG figures (report.md and metrics.json are the same): scripts, CI")
    p.add_argument("--out", required=True)
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.set_defaults(func=cmd_replay)


def options(args):
    """The replay's options from the parsed command line."""
    return ReplayOptions(bag=args.bag, out=args.out, outages=args.outages, rate=args.rate,
                         params=args.params, output_rate=args.output_rate,
                         dataset=args.dataset, init=args.init,
                         topics=(args.imu_topic, args.fix_topic, args.vel_topic,
                                 args.wheel_topic),
                         smooth=args.smooth, force=args.force, figures=not args.no_figures)


def cmd_replay(args):
    try:
        outcome = replay_bag(options(args), command=command_line())
    except ReplayError as exc:
        print(f"ins-gnss-fusion replay: error: {exc}", file=sys.stderr)
        return 1
    return report(outcome, args.out)


def report(outcome, out):
    """Print what a replay did; its exit status."""
    if outcome.error:
        print(f"ins-gnss-fusion replay: error: {outcome.error}", file=sys.stderr)
        return 1
    if outcome.turin:
        print_summary(outcome.metrics, out)
        print_graph_summary(outcome.graph, outcome.duration)
        if outcome.smoothed is not None:
            smoothing.print_summary(outcome.metrics, outcome.smoothed, out)
    else:
        print_graph_summary(outcome.graph, outcome.duration)
        print_gnss_summary(outcome.metrics, out)
        if outcome.smoothed is not None:
            smoothing.print_bag_summary(outcome.metrics, outcome.smoothed, out)
    return 0
