"""``ins-gnss-fusion run``: the filter offline on the Turin dataset (no ROS)."""
from ..app import smoothing
from ..app.run import RunOptions, run_dataset
from .common import add_params, command_line, default_dataset, print_summary


def register(sub):
    r = sub.add_parser("run", help="the filter offline (no ROS): solution.csv + report.md")
    r.add_argument("--dataset", default=default_dataset(), help="dataset directory")
    r.add_argument("--imu", default=None,
                   help="NaveGo-format ekinox_imu.mat to use instead of synthesizing")
    r.add_argument("--force", action="store_true", help="overwrite existing outputs")
    r.add_argument("--imu-errors", choices=("ekinox", "none"), default="ekinox")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--outages", default="none", help="outage schedule YAML, or none")
    add_params(r, "parameters YAML (config/fusion.yaml)")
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
    r.add_argument("--no-figures", action="store_true",
                   help="no PNG figures (report.md and metrics.json are the same): scripts, CI")
    r.add_argument("--out", required=True)
    r.set_defaults(func=cmd_run)


def cmd_run(args):
    opt = RunOptions(dataset=args.dataset, out=args.out, imu_file=args.imu,
                     imu_errors=args.imu_errors, seed=args.seed, outages=args.outages,
                     params=args.params, filter_type=args.filter, aids=args.aids,
                     ins_only=args.ins_only, smooth=args.smooth, output_rate=args.output_rate,
                     force=args.force, figures=not args.no_figures)
    metrics, smoothed = run_dataset(opt, command_line())
    print_summary(metrics, args.out)
    if smoothed is not None:
        smoothing.print_summary(metrics, smoothed, args.out)
    return 0
