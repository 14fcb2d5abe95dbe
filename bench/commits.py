"""The filter loop (EKF, or with ``--filter ukf`` the UKF) of other commits against this
one's, on this machine.

A speed figure measured on another day is of another machine (this one swings by 30 %
within the hour, and once ran the same commit 5x slower than the day before). This puts
each commit's own code through the same loop, alternately, in separate processes: the
whole Turin drive with the paper's seven outages, the synthesized Ekinox IMU of seed 0,
``app.turin_run.run_turin`` (``cli.run_offline`` in older commits; the loop only, as
``bench/core.py``'s last line).

    .venv/bin/python bench/commits.py 8bb58ae [HEAD ...] [--repeat N] [--filter ukf]

Each commit other than the working tree is checked out with ``git worktree`` into a
temporary folder (removed at the end). Prints seconds, microseconds per IMU step and the
real-time factor of each run, then the best of each.
"""
import argparse
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: run in a child process with the commit's folder first on sys.path
CHILD = r"""
import sys, os
root, kind = sys.argv[1], sys.argv[2]
sys.path.insert(0, root)
os.chdir(root)
import ins_gnss_fusion
assert ins_gnss_fusion.__file__.startswith(root), ins_gnss_fusion.__file__
from ins_gnss_fusion import config
from ins_gnss_fusion.data.outages import load_outages
from ins_gnss_fusion.data.turin import load_dataset
try:                                 # the app floor (since the offline home)
    from ins_gnss_fusion.app.turin_run import imu_source, run_turin as run_offline
    from ins_gnss_fusion.profiles.turin import turin_parameters
except ImportError:                  # older commits: the command line's own functions
    from ins_gnss_fusion.cli import _imu_source as imu_source, run_offline
    from ins_gnss_fusion.data.turin import turin_parameters
ds = load_dataset("bags/turin")
imu, synth = imu_source(ds, "ekinox", 0)
params = turin_parameters()
if kind != "ekf":                    # (older commits know no filter.type)
    params["filter.type"] = kind
res = run_offline(ds, imu, synth, load_outages("config/outages_paper.yaml"),
                  config.validate(params), 10.0)
print(res.wall_time, len(imu.t) - 1, float(imu.t[-1] - imu.t[0]))
"""


def _time(folder, kind):
    out = subprocess.run([sys.executable, "-c", CHILD, folder, kind], check=True,
                         capture_output=True, text=True).stdout.split()
    wall, steps, duration = float(out[0]), int(out[1]), float(out[2])
    return wall, wall / steps * 1e6, duration / wall


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("revs", nargs="+", help="commits (any git revision; 'work' = the "
                    "working tree)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--filter", choices=("ekf", "ukf"), default="ekf",
                    help="the estimator (filter.type; the UKF only in commits that have it)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folders = {}
        for rev in args.revs:
            if rev == "work":
                folders[rev] = ROOT
                continue
            path = os.path.join(tmp, rev.replace("/", "_"))
            subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", "-f", path,
                            rev], check=True, capture_output=True)
            folders[rev] = path
        try:
            best = {}
            for i in range(args.repeat):
                for rev, folder in folders.items():
                    wall, us, factor = _time(folder, args.filter)
                    best[rev] = min(best.get(rev, (wall, us, factor)), (wall, us, factor))
                    print(f"run {i + 1} {rev:>10}: loop {wall:6.2f} s, {us:6.1f} us per IMU "
                          f"step, {factor:4.0f}x real time", flush=True)
            print("best:")
            for rev, (wall, us, factor) in best.items():
                print(f"  {rev:>10}: {wall:6.2f} s, {us:6.1f} us per IMU step, {factor:4.0f}x")
        finally:
            for rev, folder in folders.items():
                if folder != ROOT:
                    subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force",
                                    folder], capture_output=True)


if __name__ == "__main__":
    main()
