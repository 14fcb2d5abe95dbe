"""The summary of a batch: ``summary.csv``, ``summary.md`` and ``summary.png``.

``summary.csv`` in full precision; the parameter sets compared, bag by bag.
"""
import csv
import math
from pathlib import Path

import numpy as np

#: the first columns of summary.csv (then a(T_OFF) vs truth, status, error, the bag's path)
COLUMNS = ("bag", "params", "pair", "rows", "data_s", "gnss_h_rms_m", "gnss_v_rms_m",
           "gnss_drift_end_m", "truth_h_rms_m", "truth_v_rms_m", "nis_pos_mean_dof",
           "nis_pos_in_band", "nis_vel_mean_dof", "nis_vel_in_band", "gnss_gated",
           "run_time_s", "cpu_s")
#: a panel of summary.png whose bars span more than this ratio is drawn on a log scale
LOG_SCALE_RATIO = 30.0


def _columns(rows):
    extra = list(dict.fromkeys(k for r in rows for k in r if k.startswith("exyz_a")))
    return list(COLUMNS) + extra + ["status", "reused", "error", "bag_path"]


def _csv_value(v):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return repr(v) if isinstance(v, float) else str(v)


def write_summary(out, rows):
    """DIR/summary.csv (full precision), summary.md and summary.png; returns the paths."""
    out = Path(out)
    cols = _columns(rows)
    with open(out / "summary.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow([_csv_value(r.get(c)) for c in cols])
    (out / "summary.md").write_text(summary_markdown(rows, cols), encoding="utf-8")
    paths = [out / "summary.csv", out / "summary.md"]
    if any(r["status"] == "ok" for r in rows):
        paths.append(plot_summary(out / "summary.png", rows))
    return paths


def _md(v, fmt=".3g"):
    if v is None or v == "" or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, fmt) if isinstance(v, float) else str(v)


_MD_COLUMNS = (("bag", "bag"), ("params", "parameters"), ("gnss_h_rms_m", "GNSS-on h RMS vs "
               "fixes (m)"), ("gnss_drift_end_m", "drift at outage end vs fixes (m)"),
               ("truth_h_rms_m", "GNSS-on h RMS vs truth (m)"),
               ("nis_pos_mean_dof", "NIS pos / dof"), ("nis_pos_in_band", "NIS pos in 95 %"),
               ("nis_vel_mean_dof", "NIS vel / dof"), ("gnss_gated", "gated"),
               ("run_time_s", "run time (s)"), ("status", "status"))


def summary_markdown(rows, cols):
    """The summary as a Markdown table, and the failed pairs with their errors.

    E_XYZ a(T_OFF) vs truth is in its own columns.
    """
    drift_cols = [c for c in cols if c.startswith("exyz_a")]
    head = [label for _, label in _MD_COLUMNS[:-2]] + \
        [f"E_XYZ a({c[6:-3]} s) (m)" for c in drift_cols] + [label for _, label in
                                                              _MD_COLUMNS[-2:]]
    keys = [k for k, _ in _MD_COLUMNS[:-2]] + drift_cols + [k for k, _ in _MD_COLUMNS[-2:]]
    ok = sum(r["status"] == "ok" for r in rows)
    lines = ["# Batch summary", "",
             f"{len(rows)} pairs (bag x parameter set): {ok} ok, {len(rows) - ok} failed. "
             "Residuals and drift are against the bag's own GNSS fixes (the receiver's "
             "solution, with its own error); the truth columns against the bag's ground "
             "truth where it has one (E_XYZ a(T_OFF): RMS from each outage start to T_OFF, "
             "mean over the outages). NIS: mean normalized innovation squared over its "
             "dof (1 for a consistent filter) and the fraction inside the per-update 95 % "
             "band. Each pair's folder holds its report.md and metrics.json.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join(_md(r.get(k), ".1f" if k == "run_time_s" else ".3g")
                                       for k in keys) + " |")
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        lines += ["", "## Failed pairs", ""]
        lines += [f"- `{r['pair']}`: {r.get('error')}" for r in failed]
    return "\n".join(lines) + "\n"


def plot_summary(path, rows):
    """One figure: per bag, a bar per parameter set for three figures of the pair.

    The figures are the GNSS-on residual RMS, the outage drift (E_XYZ a at the longest T_OFF
    vs truth where the bag has one, else the drift from the withheld fixes) and the position
    NIS over its dof.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    ok = [r for r in rows if r["status"] == "ok"]
    bags = list(dict.fromkeys(r["bag"] for r in ok))
    sets = list(dict.fromkeys(r["params"] for r in ok))
    by = {(r["bag"], r["params"]): r for r in ok}
    t_offs = sorted({k for r in ok for k in r if k.startswith("exyz_a")},
                    key=lambda k: float(k[6:-3]))
    drift_key = t_offs[-1] if t_offs else "gnss_drift_end_m"
    drift_label = (f"E_XYZ a({drift_key[6:-3]} s) vs truth (m)" if t_offs
                   else "drift at outage end vs fixes (m)")
    panels = (("gnss_h_rms_m", "GNSS-on horizontal RMS vs fixes (m)"),
              (drift_key, drift_label), ("nis_pos_mean_dof", "position NIS / dof"))
    fig = Figure(figsize=(max(6.0, 1.2 * len(bags) * max(1, len(sets)) / 2 + 3), 9.0))
    width = 0.8 / max(1, len(sets))
    x = np.arange(len(bags))
    for k, (key, label) in enumerate(panels):
        ax = fig.add_subplot(len(panels), 1, k + 1)
        shown = []
        for j, name in enumerate(sets):
            v = [by.get((b, name), {}).get(key) for b in bags]
            v = [np.nan if y is None else float(y) for y in v]
            ax.bar(x - 0.4 + width * (j + 0.5), v, width, label=name)
            shown += [y for y in v if y > 0.0]
        if shown and max(shown) > LOG_SCALE_RATIO * min(shown):
            ax.set_yscale("log")        # a bag far off does not flatten the others
        ax.set_ylabel(label, fontsize=8)
        ax.set_xticks(x, bags if k == len(panels) - 1 else [""] * len(bags), fontsize=8,
                      rotation=20 if len(bags) > 4 else 0)
        ax.grid(axis="y", alpha=0.3)
        if key == "nis_pos_mean_dof":
            ax.axhline(1.0, color="k", lw=0.8, ls="--")
        if k == 0:
            ax.legend(title="parameter set", fontsize=8)
    fig.suptitle("Parameter sets compared, bag by bag")
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110)
    return Path(path)
