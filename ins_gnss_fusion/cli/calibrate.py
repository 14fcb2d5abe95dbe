"""``ins-gnss-fusion calibrate``: a parameters file from a bag.

The parameters come from the bag's standstills and motion.
"""
import sys

from ..app.calibrate import calibrate_to_file, calibration_report


def register(sub):
    k = sub.add_parser("calibrate", help="a parameters file from a standstill in a bag")
    k.add_argument("bag")
    k.add_argument("--out", required=True, help="parameters YAML to write")
    k.add_argument("--imu-topic", default="/imu/data", help="the bag's sensor_msgs/Imu topic")
    k.add_argument("--fix-topic", default="/gnss/fix_raw",
                   help="its NavSatFix topic (latitude, local gravity; none: without)")
    k.add_argument("--vel-topic", default="/gnss/vel_raw",
                   help="its GNSS velocity topic (speed witness, mounting, time offset; "
                   "none: without)")
    k.add_argument("--wheel-topic", default="/wheel/odometry",
                   help="its wheel odometry (nav_msgs/Odometry): the odometer's scale factor "
                   "and time offset against the GNSS speed, wheel.enabled (none: without)")
    k.add_argument("--convention", choices=("flu", "frd"), default="flu",
                   help="the IMU message axes (imu_convention)")
    k.add_argument("--min-standstill", type=float, default=2.0,
                   help="shortest standstill used (s)")
    k.add_argument("--no-vehicle", action="store_true",
                   help="do not run the filter to see whether the vehicle is wheeled (no NHC)")
    k.add_argument("--force", action="store_true", help="overwrite --out")
    k.set_defaults(func=cmd_calibrate)


def cmd_calibrate(args):
    cal = calibrate_to_file(args.bag, args.out, imu_topic=args.imu_topic,
                            fix_topic=args.fix_topic, vel_topic=args.vel_topic,
                            convention=args.convention, min_standstill=args.min_standstill,
                            force=args.force, look_at_vehicle=not args.no_vehicle,
                            wheel_topic=args.wheel_topic,
                            log=lambda m: print(m, file=sys.stderr))
    print(calibration_report(cal))
    print(f"wrote {args.out}: give it to replay (--params) or the node (--params-file)")
    return 0
