"""The comparison of the methods on the Turin drive (issue "Beyond the toolbox"): EKF, EKF +
aids, UKF, and the RTS smoother (post-processing) over the EKF and over EKF + aids, and EKF +
aids with the receiver's position-error random walk (``config/turin_drift.yaml``, measured
by ``ins-gnss-fusion gnss-drift``) with its smoother, each for several seeds of the
synthesized Ekinox IMU, with the paper's seven 60 s outages.

Each (seed, method) is one ``ins-gnss-fusion run`` into ``--work``; ``--smooth`` rides on the
EKF and EKF + aids runs. The table in ``--out`` (markdown, and a PNG beside it) gives per
row E_XYZ a(10 .. 60 s), the a(60 s) of height, velocity and attitude, the GNSS-on RMS and
the filter's run time, with the paper's row; every (row, T_OFF) where a real-time method is
worse than the EKF of the same seed is listed below the table. Run times depend on the
machine's load: the load average is printed with them.

    .venv/bin/python bench/comparison.py [--seeds 0 1 2] [--jobs 2] [--reuse]
                                         [--work DIR] [--out docs/comparison.md]
"""
import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ins_gnss_fusion.analysis.metrics import receiver_bridge  # noqa: E402
from ins_gnss_fusion.data.turin import load_dataset  # noqa: E402

#: method name -> run options; a smoothed method reads the smoothed part of its base run
#: (the receiver-drift runs: gnss.pos_rw measured from the receiver's own fixes and
#: velocities by ``ins-gnss-fusion gnss-drift --dataset bags/turin``, a post-processing
#: setting)
RUNS = {"EKF": ["--smooth"], "EKF + aids": ["--aids", "--smooth"], "UKF": ["--filter", "ukf"],
        "EKF + aids, receiver drift": ["--aids", "--smooth", "--params",
                                       "config/turin_drift.yaml"]}
SMOOTHED = {"EKF + smoother": "EKF", "EKF + aids + smoother": "EKF + aids",
            "EKF + aids + smoother, receiver drift": "EKF + aids, receiver drift"}
ORDER = ("EKF", "EKF + aids", "UKF", "EKF + smoother", "EKF + aids + smoother",
         "EKF + aids, receiver drift", "EKF + aids + smoother, receiver drift")
ROWS_60 = ("h", "v_N", "v_E", "v_D", "roll", "pitch", "yaw")


def _run(seed, method, work, reuse):
    out = work / f"seed{seed}_{method.replace(' ', '').replace('+', '_').replace(',', '_')}"
    if reuse and (out / "metrics.json").exists():
        return out, 0.0
    exe = Path(sys.executable).with_name("ins-gnss-fusion")
    argv = [str(exe), "run", "--seed", str(seed), "--outages", "config/outages_paper.yaml",
            *RUNS[method], "--force", "--out", str(out)]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"{' '.join(argv)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    wall = time.perf_counter() - t0
    load = os.getloadavg()[0]
    (out / "load.txt").write_text(f"{load:.2f}\n")
    print(f"seed {seed} {method}: {wall:.0f} s (load {load:.1f})", flush=True)
    return out, wall


def _scores(out, smoothed):
    metrics = json.loads((out / "metrics.json").read_text())
    meta = json.loads((out / "solution.meta.json").read_text())
    part = metrics["smoothed"] if smoothed else metrics
    o = part["outages"]
    on = part["accuracy"]["gnss_on"]
    duration = meta["data_duration_s"]
    run = part.get("run") or {}
    time_s = run.get("run_time_s") if smoothed else meta["filter_time_s"]
    return {"a": o["a"], "t_offs": o["t_offs"], "paper": o.get("paper"),
            "horizontal": on["horizontal_rms_m"], "vertical": on["vertical_rms_m"],
            "time_s": time_s, "rtf": duration / time_s if time_s else None}


def _fmt(x, unit):
    if x is None:
        return "-"
    return f"{x:.2e}" if unit == "rad" else (f"{x:.2f}" if unit == "m" else f"{x:.3f}")


def _worse(row, ekf):
    """(parameter, T_OFF) cells where ``row`` is worse than ``ekf`` (3 digits)."""
    out = []
    for p, values in row["a"].items():
        for t, a, b in zip(row["t_offs"], values, ekf["a"][p]):
            if float(f"{a:.3g}") > float(f"{b:.3g}"):
                out.append(f"{p} at {t:g} s ({a:.3g} against {b:.3g})")
    return out


def _table(scores, seeds, units, floor):
    paper = next(iter(scores.values()))["paper"]
    head = ("| seed | method | E_XYZ a(10, 20, 30, 40, 50, 60 s), m | "
            + " | ".join(f"{p} a(60)" for p in ROWS_60)
            + " | GNSS-on horizontal / vertical RMS, m | run time |")
    lines = [head, "|" + "---|" * (len(ROWS_60) + 5)]
    lines.append("| | paper | " + " ".join(f"{x:.3g}" for x in paper["E_XYZ"]) + " | "
                 + " | ".join(_fmt(paper[p][-1], units[p]) for p in ROWS_60) + " | - | - |")
    lines.append("| | the receiver carried across each outage (floor of a smoother) | "
                 + " ".join(f"{x:.3g}" for x in floor["a"]) + " | "
                 + " | ".join("-" for _ in ROWS_60) + " | - | - |")
    for seed in seeds:
        for method in ORDER:
            s = scores[(seed, method)]
            post = " (post-processing)" if method in SMOOTHED else ""
            rtf = f"{s['time_s']:.1f} s ({s['rtf']:.0f}x)" if s["rtf"] else "-"
            lines.append(f"| {seed} | {method}{post} | "
                         + " ".join(f"{x:.3g}" for x in s["a"]["E_XYZ"]) + " | "
                         + " | ".join(_fmt(s["a"][p][-1], units[p]) for p in ROWS_60)
                         + f" | {s['horizontal']:.2f} / {s['vertical']:.2f} | {rtf} |")
    return lines


def _figure(scores, seeds, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(seeds), figsize=(4.5 * len(seeds), 4), sharey=True,
                             squeeze=False)
    for ax, seed in zip(axes[0], seeds):
        first = scores[(seed, "EKF")]
        ax.plot(first["t_offs"], first["paper"]["E_XYZ"], "k--", label="paper")
        for method, style in zip(ORDER, ("o-", "o-", "x--", "s-", "s-", "^:", "D-")):
            s = scores[(seed, method)]     # (the UKF dashed: it lies on the EKF)
            ax.plot(s["t_offs"], s["a"]["E_XYZ"], style, ms=3,
                    label=method + (" (post-proc.)" if method in SMOOTHED else ""))
        ax.set_title(f"seed {seed}")
        ax.set_xlabel("T_OFF, s")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("E_XYZ a(T_OFF), m")
    axes[0][0].legend(fontsize=7)
    fig.suptitle("Turin, seven 60 s outages: E_XYZ a(T_OFF) of each method")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: averaging windows (s) of the receiver's error at the ends of each outage, for the floor
FLOOR_WINDOWS = (1.0, 3.0, 10.0, 20.0, 30.0, 60.0)


def _floors(outages):
    """:func:`receiver_bridge` of the Turin receiver over the runs' outages, for each of
    FLOOR_WINDOWS (dict window -> result)."""
    ds = load_dataset(str(ROOT / "bags" / "turin"))
    return {w: receiver_bridge(ds.gnss, ds.ref, outages["starts_abs"], outages["durations"],
                               outages["t_offs"], window=w) for w in FLOOR_WINDOWS}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--jobs", type=int, default=2, help="runs at once")
    ap.add_argument("--reuse", action="store_true", help="keep runs already in --work")
    ap.add_argument("--work", default="results/comparison")
    ap.add_argument("--out", default="docs/comparison.md")
    args = ap.parse_args()
    work, out = (ROOT / args.work), (ROOT / args.out)
    work.mkdir(parents=True, exist_ok=True)
    jobs = [(seed, m) for seed in args.seeds for m in RUNS]
    with ThreadPoolExecutor(args.jobs) as pool:
        dirs = dict(zip(jobs, pool.map(lambda j: _run(*j, work, args.reuse)[0], jobs)))
    scores = {}
    for seed in args.seeds:
        for method in ORDER:
            base = SMOOTHED.get(method, method)
            scores[(seed, method)] = _scores(dirs[(seed, base)], method in SMOOTHED)
    outages = json.loads((dirs[jobs[0]] / "metrics.json").read_text())["outages"]
    units = outages["units"]
    floors = _floors(outages)
    floor = floors[3.0]
    loads = [float((d / "load.txt").read_text()) for d in dirs.values()
             if (d / "load.txt").exists()]
    load = f"{min(loads):.1f} to {max(loads):.1f}" if loads else "not recorded"
    lines = ["# Turin: EKF, EKF + aids, UKF, the smoother and the receiver drift", "",
             "Written by `bench/comparison.py`: the real "
             "Turin GNSS, the synthesized Ekinox IMU of each seed, the paper's seven 60 s "
             "outages, `ins-gnss-fusion run --seed S --outages config/outages_paper.yaml` with "
             "`--aids`, `--filter ukf`, `--smooth`; 'receiver drift' adds `--params "
             "config/turin_drift.yaml` (`gnss.pos_rw`, the receiver's position-error random "
             "walk measured from its own fixes and velocities by `ins-gnss-fusion gnss-drift "
             "--dataset bags/turin`, no reference). a(x) is the paper's: the mean over the "
             "outages of the RMS error from the outage start to T_OFF. The smoothed rows are "
             "**post-processing** (each epoch uses the data after it). Run time: the filter "
             "loop (the smoother's own pass for the smoothed rows) and its real-time factor, "
             f"with the machine's load average at the end of each run: {load} (2 cores; "
             f"runs in parallel share them).", ""]
    lines += _table(scores, args.seeds, units, floor) + [""]
    lines += ["The floor row is the receiver's own error against the reference (lever arm "
              "removed), its mean over the 3 s before each outage going linearly to its mean "
              "over the 3 s after: what an estimate would score that holds the receiver at "
              "both ends of each outage and is exact in between (`analysis.metrics."
              "receiver_bridge`). Per outage, its E_XYZ a(60 s) is "
              + ", ".join(f"{x:.2f}" for x in floor["rmse"][:, -1]) + " m; the receiver's "
              "error at the two ends of each: "
              + ", ".join(f"{a:.1f}/{b:.1f}" for a, b in floor["ends"]) + " m. "
              "Averaged over other windows at the ends, the same floor's a(60 s) is "
              + ", ".join(f"{b['a'][-1]:.2f} m ({w:g} s)" for w, b in floors.items())
              + ": a longer average of the receiver is hardly a better anchor.", ""]
    lines += ["Cells of the outage table where a method is worse than the EKF of the same "
              "seed:", ""]
    for seed in args.seeds:
        for method in ORDER[1:]:
            worse = _worse(scores[(seed, method)], scores[(seed, "EKF")])
            lines.append(f"- seed {seed}, {method}: " + ("; ".join(worse) if worse else "none"))
    png = out.with_suffix(".png")
    _figure(scores, args.seeds, png)
    lines += ["", f"![E_XYZ a(T_OFF) per method]({png.name})", ""]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines), encoding="utf-8")
    print("\n".join(lines))
    print(f"wrote {out} and {png}")


if __name__ == "__main__":
    main()
