"""The ``ins-gnss-fusion`` command: one subcommand per module of this package.

Each module registers its subcommand (``register(subparsers)``: its options and
``set_defaults(func=...)``) and turns the parsed options into a call of the application
floor (:mod:`ins_gnss_fusion.app`), where the work is done; here are only the options and
what is printed. Bad arguments or unreadable inputs print one line on stderr and exit with
status 2 before anything is written; an existing output is never overwritten without
``--force``.
"""
import argparse
import importlib
import sys

from ..app.errors import UsageError

EXIT_USAGE = 2
#: the subcommands, in the order of ``--help``: module name -> command name
COMMANDS = {"run": "run", "convert": "convert", "calibrate": "calibrate",
            "nhc_frame": "nhc-frame", "gnss_drift": "gnss-drift", "replay": "replay",
            "demo": "demo", "evaluate": "evaluate", "batch": "batch",
            "tune": "tune"}


def build_parser():
    """The parser of every subcommand."""
    parser = argparse.ArgumentParser(prog="ins-gnss-fusion",
                                     description="Loosely coupled SINS/GNSS EKF (Al Bitar & "
                                                 "Gavrilov 2019) on the Turin dataset and ROS 2.")
    sub = parser.add_subparsers(dest="command", required=True)
    for module in COMMANDS:
        importlib.import_module(f"{__name__}.{module}").register(sub)
    return parser


def main(argv=None):
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0) if exc.code in (0, None) else EXIT_USAGE
    try:
        return args.func(args) or 0
    except UsageError as exc:
        print(f"ins-gnss-fusion {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
