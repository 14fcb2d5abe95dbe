"""``ins-gnss-fusion batch``: every (bag, parameter set) pair offline, on Dask."""
import sys

from ..app.batch import batch_pairs, run_batch
from ..app.errors import UsageError
from .common import add_topics


def register(subparsers):
    """Add the ``batch`` subcommand."""
    b = subparsers.add_parser(
        "batch", help="every (bag, parameter set) pair offline on Dask: a folder each, "
        "DIR/summary.csv + summary.md + summary.png",
        description="Run every (bag, parameter set) pair offline (the replay's offline run, "
        "no ROS graph) on a Dask cluster and summarize. A rerun skips the pairs already "
        "done with the same inputs (their done.json), unless --force. Exit status 1 when a "
        "pair failed (its error is in the summary), 2 for bad arguments.")
    b.add_argument("bags", nargs="+", help="bags: a rosbag2 directory, a directory holding "
                   "bags (at any depth) or a glob (quoted) of either; read where they lie")
    b.add_argument("--params", nargs="+", default=None, metavar="YAML",
                   help="parameter sets (the node's parameters files), each named by its "
                   "file's stem; a set of several layered files is a comma-separated list "
                   "(named by its last); default: one set, the bag's own profile")
    b.add_argument("--outages", default=None, help="outage schedule YAML (default: none)")
    b.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler (tcp://host:8786) whose workers see the "
                   "bags and --out at the same paths; default: a local cluster")
    b.add_argument("--workers", type=int, default=2,
                   help="worker processes of the local cluster (default 2)")
    b.add_argument("--init", choices=("auto", "truth"), default=None,
                   help="as replay: truth when the bag has a ground truth, else auto")
    add_topics(b)
    b.add_argument("--output-rate", type=float, default=10.0, help="solution rate (Hz)")
    b.add_argument("--figures", action="store_true",
                   help="also write each pair's GNSS figures (PNG)")
    b.add_argument("--force", action="store_true", help="rerun the pairs already done")
    b.add_argument("--out", required=True, help="the batch's directory")
    b.set_defaults(func=cmd_batch)
    return b


def cmd_batch(args):
    if args.workers < 1:
        raise UsageError("--workers must be at least 1")
    topics = (args.imu_topic, args.fix_topic, args.vel_topic, args.wheel_topic)
    try:
        pairs = batch_pairs(args.bags, args.params or [], args.outages, args.out, args.init,
                            topics, args.output_rate, args.figures)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        rows, written = run_batch(pairs, args.out, args.force, args.scheduler, args.workers,
                                  log=lambda m: print(m, file=sys.stderr))
    except ConnectionError as exc:
        raise UsageError(str(exc)) from None
    failed = [r for r in rows if r["status"] != "ok"]
    print(f"wrote {', '.join(str(p) for p in written)}: {len(rows) - len(failed)} pairs ok, "
          f"{len(failed)} failed" + "".join(f"\n  {r['pair']}: {r['error']}" for r in failed))
    return 1 if failed else 0
