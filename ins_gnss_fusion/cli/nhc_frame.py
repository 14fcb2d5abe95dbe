"""``ins-gnss-fusion nhc-frame``: NHC frame and lever from a GNSS-aided solution."""
from ..app.measure import nhc_frame


def register(sub):
    n = sub.add_parser("nhc-frame", help="aids.nhc_mount_rpy and aids.nhc_lever from a "
                                         "GNSS-aided solution of a drive")
    n.add_argument("solution", help="solution.csv (or solution_smoothed.csv) of a run or "
                   "replay without the NHC")
    n.add_argument("--out", required=True, help="parameters YAML to write")
    n.add_argument("--min-speed", type=float, default=2.0, help="rows faster than this (m/s)")
    n.add_argument("--force", action="store_true", help="overwrite --out")
    n.set_defaults(func=cmd_nhc_frame)


def cmd_nhc_frame(args):
    m = nhc_frame(args.solution, args.out, args.min_speed, args.force)
    print("\n".join(m.lines))
    print(f"aids.nhc_mount_rpy {m.values['aids.nhc_mount_rpy']} rad, aids.nhc_lever "
          f"{m.values['aids.nhc_lever']} m")
    print(f"wrote {args.out}: give it to run or replay (--params) or the node (--params-file)")
    return 0
