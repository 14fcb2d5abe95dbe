"""``ins-gnss-fusion convert``: the Turin dataset or a user's recording as a bag.

Either is written into a rosbag2.
"""
from ..app.convert import convert_recording, convert_turin
from ..app.errors import UsageError
from .common import default_dataset, print_bag_written

#: the default bag of the Turin dataset
TURIN_BAG = "bags/turin_bag"


def register(sub):
    c = sub.add_parser("convert", help="the dataset to a rosbag2 (MCAP by default)")
    c.add_argument("--dataset", default=default_dataset(), help="dataset directory")
    c.add_argument("--imu", default=None,
                   help="NaveGo-format ekinox_imu.mat to use instead of synthesizing")
    c.add_argument("--force", action="store_true", help="overwrite existing outputs")
    c.add_argument("--out", default=TURIN_BAG, help="bag directory to write")
    c.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    c.add_argument("--seed", type=int, default=0, help="seed of the synthesized IMU")
    c.add_argument("--duration", type=float, default=None,
                   help="only the first S seconds of the drive")
    c.add_argument("--pos", default=None, help="import instead: an RTKLIB .pos solution file "
                   "(llh or xyz, with velocities when present)")
    c.add_argument("--imu-csv", default=None, help="import: the IMU CSV file")
    c.add_argument("--imu-columns", default=None, help="import: the CSV's column map and units "
                   "(YAML or JSON; e.g. config/walk_0827_imu_columns.yaml)")
    c.add_argument("--wheel-csv", default=None, help="import: a wheel odometer's CSV (speed, "
                   "optionally yaw rate) as /wheel/odometry")
    c.add_argument("--wheel-columns", default=None, help="import: its column map and units "
                   "(YAML or JSON; data/wheel_csv.py)")
    c.set_defaults(func=cmd_convert)


def cmd_convert(args):
    if args.pos or args.imu_csv:
        if args.out == TURIN_BAG:
            raise UsageError("give --out for the imported bag")
        res = convert_recording(args.pos, args.imu_csv, args.imu_columns, args.out,
                                storage=args.storage, force=args.force,
                                wheel_csv=args.wheel_csv, wheel_columns=args.wheel_columns)
    else:
        res = convert_turin(args.dataset, args.out, imu_file=args.imu, storage=args.storage,
                            seed=args.seed, duration=args.duration, force=args.force)
    print_bag_written(res)
    return 0
