"""``ins-gnss-fusion demo`` (``make demo``): the paper's outages through the graph.

Convert Turin, replay it with the paper's outages through the graph, evaluate.
"""
import sys
import time

from ..app.demo import run_demo
from ..app.replay import ReplayError, ReplayOptions
from .common import default_dataset
from .replay import report


def register(sub):
    d = sub.add_parser("demo", help="convert Turin, replay it through the graph with the "
                                    "paper's outages, evaluate (make demo)")
    d.add_argument("--dataset", default=default_dataset())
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


def cmd_demo(args):
    t0 = time.perf_counter()
    replay = ReplayOptions(bag=args.bag, out=args.out, outages=args.outages, rate=args.rate,
                           params=args.params, dataset=args.dataset, smooth=args.smooth,
                           force=args.force)
    try:
        _, outcome = run_demo(replay, args.seed, args.duration, args.reconvert)
    except ReplayError as exc:
        print(f"ins-gnss-fusion demo: error: {exc}", file=sys.stderr)
        return 1
    code = report(outcome, args.out)
    print(f"demo finished in {time.perf_counter() - t0:.0f} s: {args.out}/report.md",
          file=sys.stderr)
    return code
