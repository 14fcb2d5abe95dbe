"""Real-time factor of the lossless replay through the live ROS 2 graph, and who uses the CPU.

The replay of ``ins-gnss-fusion replay`` (player, outage injector, fusion node, recorder:
four processes over Fast DDS on this machine), in its fastest lossless mode (``--rate max``:
the player is paced by the node's own output), with the paper's seven outages. Printed for
each run:

* messages in the bag and what the node took (lossless: equal), odometry rows recorded;
* the graph's wall time from the first message played to the player's exit, and the
  real-time factor (bag duration / that time); the player's own publishing time (the
  steady-state rate, without start-up and the final acknowledgement wait);
* each process's CPU while the bag played, as a share of one core (the machine has 2), and
  the fusion node's CPU per input message.

Target: at least 20x real time on the whole drive. Not part of the pass/fail test suite.

    .venv/bin/python bench/replay.py [--bag BAG] [--sample] [--repeat N] [--compare]

``--bag`` defaults to ``bags/turin_bag`` (converted first when missing, about 15 s);
``--sample`` replays the 90 s sample bag instead, where start-up and the end of the run weigh
more; ``--compare`` also runs the offline filter on the same data and prints the largest
difference (the replay must equal it to 1e-6 m).
"""
import argparse
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
# (run_graph gives the graph's processes ros_env(): localhost discovery, one domain)

PLAYER_DONE = re.compile(r"done: (\d+) messages in ([\d.]+) s .* all acknowledged (NOT )?"
                         r"after ([\d.]+) s")


def turin_bag(path=None):
    """The bag at ``path`` (default ``bags/turin_bag``), converted from the Turin dataset
    first when missing (about 15 s; bench/soak.py's bag too)."""
    bag = Path(path) if path else ROOT / "bags" / "turin_bag"
    if not bag.exists():
        exe = Path(sys.executable).with_name("ins-gnss-fusion")
        print(f"converting the Turin dataset to {bag} ...", flush=True)
        subprocess.run([str(exe), "convert", "--out", str(bag)], check=True, cwd=ROOT,
                       stdout=subprocess.DEVNULL)
    return bag


def _bag(args):
    return ROOT / "bags" / "turin_sample" if args.sample else turin_bag(args.bag)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bag")
    ap.add_argument("--sample", action="store_true")
    ap.add_argument("--repeat", type=int, default=1, choices=range(1, 101), metavar="N")
    ap.add_argument("--compare", action="store_true")
    args = ap.parse_args()
    from ins_gnss_fusion.analysis.resources import cpu_shares
    from ins_gnss_fusion.data.bag_read import read_bag_arrays
    from ins_gnss_fusion.data.bag_solution import odometry_bag_to_solution
    from ins_gnss_fusion.data.outages import load_outages
    from ins_gnss_fusion.app.bag_run import compare_solutions, rebuild, replay_values
    from ins_gnss_fusion.ros.graph import run_graph

    bag = _bag(args)
    schedule_file = ROOT / "config" / "outages_paper.yaml"
    arrays = read_bag_arrays(bag)
    t = arrays["imu"]["t"]
    duration = float(t[-1] - t[0])
    print(f"bag {bag.name}: {duration:.0f} s, {len(t)} IMU + {len(arrays['gnss']['t'])} fixes "
          f"(+ velocities); outages {schedule_file.name}; rate max (lossless)")
    rtfs = []
    for run in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            values = replay_values(arrays, None, "truth" if arrays["truth"] else "auto", 10.0)
            rep = run_graph(bag, Path(tmp) / "out", values, arrays, str(schedule_file), "max",
                            log=lambda m: None if m.startswith("replay: ") and "%" in m
                            else print("  " + m))
            log = (Path(tmp) / "out" / "logs" / "player.log").read_text(errors="replace")
            m = PLAYER_DONE.search(log)
            c = rep["counts"]
            wall = rep["wall_time_s"]
            rtfs.append(duration / wall)
            print(f"run {run + 1}: node took {c['imu_node']}/{c['imu_in']} IMU and "
                  f"{c['fix_node']} fixes (after the outages), {c['odometry_out']} odometry "
                  f"rows recorded")
            print(f"  graph wall time {wall:.1f} s: {duration / wall:.1f}x real time")
            if m:
                played, play_s, ack_s = int(m.group(1)), float(m.group(2)), float(m.group(4))
                print(f"  player: {played} messages in {play_s:.1f} s "
                      f"({played / play_s:.0f} msg/s, {duration / play_s:.1f}x real time while "
                      f"publishing), final acknowledgement {'NOT complete ' if m.group(3) else ''}"
                      f"after {ack_s:.1f} s")
            cpu = rep["cpu_s"]
            print("  CPU while playing (share of one core): " + cpu_shares(cpu, wall))
            kv = c["node_diagnostics"]
            late = int(kv.get("late fixes", 0))
            if late:
                print(f"  warning: {late} fixes reached the node late: not the offline run")
            counted = (c["imu_node"], c["fix_node"], int(kv.get("gnss velocities received", -1)))
            n_in = sum(counted)
            if "fusion_node" in cpu and min(counted) >= 0:
                print(f"  fusion node: {1e6 * cpu['fusion_node'] / n_in:.0f} us of CPU per "
                      f"input message ({n_in} messages)")
            if args.compare:
                sol = odometry_bag_to_solution(rep["output_bag"])
                t_first = rep["t_first_imu"]
                off = rebuild(arrays, values, load_outages(schedule_file), t_first,
                              values["output_rate"]).solution
                d = compare_solutions(sol, off)
                print(f"  replay vs offline: {d['rows_compared']} rows, position "
                      f"{d['max_position_diff_m']:.2e} m, attitude "
                      f"{d['max_attitude_diff_rad']:.2e} rad")
    if len(rtfs) > 1:
        print(f"real-time factor: best {max(rtfs):.1f}x, median {np.median(rtfs):.1f}x "
              f"over {len(rtfs)} runs (target >= 20x)")
    else:
        print(f"real-time factor {rtfs[0]:.1f}x (target >= 20x)")


if __name__ == "__main__":
    main()
