"""``ins-gnss-fusion gnss-drift``: the receiver's position-error random walk."""
from ..app.measure import gnss_drift


def register(sub):
    gd = sub.add_parser("gnss-drift", help="gnss.pos_rw: how fast the receiver's position "
                        "error wanders, from its own fixes and velocities (no reference)")
    gd.add_argument("bag", nargs="?", default=None, help="a rosbag2 with fixes and velocities")
    gd.add_argument("--dataset", default=None, help="or the Turin dataset folder")
    gd.add_argument("--fix-topic", default="/gnss/fix_raw")
    gd.add_argument("--vel-topic", default="/gnss/vel_raw")
    gd.add_argument("--out", default=None, help="parameters YAML to write (gnss.pos_rw)")
    gd.add_argument("--force", action="store_true", help="overwrite --out")
    gd.set_defaults(func=cmd_gnss_drift)


def cmd_gnss_drift(args):
    m = gnss_drift(args.bag, args.dataset, args.out, args.fix_topic, args.vel_topic,
                   args.force)
    drift = m.figures
    source = args.bag or args.dataset
    lines = [f"receiver position error against its own velocity, {source} "
             f"({drift['steps']} steps, {drift['gaps']} breaks):",
             "  lag (s)   var N, E, D (m^2)            var / lag (m^2/s)"]
    for lag, var in zip(drift["lags_s"], drift["var_m2"]):
        lines.append(f"  {lag:7.0f}   {var[0]:7.3f} {var[1]:7.3f} {var[2]:7.3f}"
                     f"      {var[0] / lag:7.4f} {var[1] / lag:7.4f} {var[2] / lag:7.4f}")
    lines.append(f"gnss.pos_rw {m.values['gnss.pos_rw']} m/sqrt(s) (the square root of the "
                 "slope of var against the lag; var / lag flat: a random walk)")
    print("\n".join(lines))
    if args.out:
        print(f"wrote {args.out}")
    return 0
