"""``ins-gnss-fusion evaluate``: report.md, metrics.json and figures of a solution."""
from ..app.evaluate import evaluate_bag, evaluate_dataset
from .common import command_line, default_dataset, print_gnss_summary, print_summary


def register(sub):
    e = sub.add_parser("evaluate", help="report.md + metrics.json + figures of a solution")
    e.add_argument("--solution", required=True)
    e.add_argument("--dataset", default=default_dataset(), help="dataset directory")
    e.add_argument("--imu", default=None,
                   help="NaveGo-format ekinox_imu.mat to use instead of synthesizing")
    e.add_argument("--force", action="store_true", help="overwrite existing outputs")
    e.add_argument("--no-figures", action="store_true",
                   help="no PNG figures (the same report.md and metrics.json)")
    e.add_argument("--outages", default=None, help="outage schedule YAML (default: as run)")
    e.add_argument("--bag", default=None, help="score against this bag's GNSS (and its truth "
                   "when it has one) instead of the dataset's reference")
    e.add_argument("--params", default=None, help="with --bag: the parameters of the run "
                   "(the lever arm; several, comma-separated, are layered)")
    e.add_argument("--fix-topic", default="/gnss/fix_raw")
    e.add_argument("--vel-topic", default="/gnss/vel_raw")
    e.add_argument("--imu-topic", default="/imu/data")
    e.add_argument("--out", required=True)
    e.set_defaults(func=cmd_evaluate)


def cmd_evaluate(args):
    if args.bag:
        metrics = evaluate_bag(args.solution, args.bag, args.out, args.params, args.outages,
                               (args.imu_topic, args.fix_topic, args.vel_topic), args.force,
                               command_line(), figures=not args.no_figures)
        print_gnss_summary(metrics, args.out, solution=False)
        return 0
    metrics = evaluate_dataset(args.solution, args.dataset, args.out, args.imu, args.outages,
                               args.force, figures=not args.no_figures)
    print_summary(metrics, args.out)
    return 0
