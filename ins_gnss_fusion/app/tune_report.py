"""What ``tune`` writes: the vehicle profile, its report and the objective's plot.

The profile (:func:`write_profile`) is a parameters file of the fusion node holding only the
settings the tune changed, under comment lines of their provenance (the bags, the starting
files, the windows, the number of candidates, the objective before and after on the tune
and the held-out windows, the date, and each setting's starting value); layer it over a
drive's ``calibrate`` file (``--params CAL.yaml,TUNED.yaml``). ``report.md`` beside it holds
the windows, the held-out comparison and the candidates' table; ``tune_objective.png`` the
objective over the trials.
"""
import datetime
import math
from pathlib import Path

import numpy as np

from .. import config

#: the plot beside the report
PLOT_FILE = "tune_objective.png"
REPORT_FILE = "report.md"


def tuned_values(result):
    """The best trial's values of the tuned settings (name -> value)."""
    return dict(result.best.overrides)


def _fmt(v):
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(f"{float(x):.4g}" for x in v) + "]"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _held_out_line(result, name):
    h = result.held_out[name]
    return f"{h['value']:.3f}" if not h["error"] else f"failed ({h['error']})"


def provenance(result, params_spec, when=None):
    """The comment lines of the profile's header."""
    when = when or datetime.datetime.now(datetime.timezone.utc)
    start, best = result.trials[0], result.best
    lines = [f"ins_gnss_fusion vehicle profile tuned by `ins-gnss-fusion tune` on "
             f"{when:%Y-%m-%d %H:%M} UTC",
             f"bags: {', '.join(r.bag for r in result.recordings)}",
             f"starting parameters: {params_spec or '(defaults)'}; layer this file over a "
             f"drive's own: --params CAL.yaml,THIS.yaml",
             f"candidates: {len(result.trials)} (optuna TPE, seed {result.seed}), best trial "
             f"{best.number}, {result.wall_time_s:.0f} s on {result.workers} worker(s)",
             "objective J (lower is better; report.md beside this file): "
             f"tune windows {start.value:.3f} -> {best.value:.3f}; held-out windows "
             f"{_held_out_line(result, 'start')} -> {_held_out_line(result, 'best')}"
             + ("" if result.held_out["best"]["value"] < result.held_out["start"]["value"]
                else " (NOT better on the held-out windows: the tune fits its own windows)")]
    for rec in result.recordings:
        for w in rec.windows:
            lines.append(f"window {rec.name} {w.start - rec.t_first:.1f}-"
                         f"{w.end - rec.t_first:.1f} s after the first IMU sample: {w.kind} "
                         f"({w.turn_deg:.0f} deg), {w.role}")
    starting = {k.name: k.base for k in result.knobs}
    for name, value in tuned_values(result).items():
        lines.append(f"{name}: {_fmt(starting[name])} -> {_fmt(value)}")
    return lines


def write_profile(path, result, params_spec, when=None):
    """The vehicle profile at ``path`` (only the tuned settings); returns the Path."""
    return config.write_params_file(path, tuned_values(result),
                                    provenance(result, params_spec, when))


def plot_objective(path, result):
    """The objective of every trial and the best so far, as a PNG at ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = np.array([t.number for t in result.trials])
    v = np.array([t.value for t in result.trials], dtype=float)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(n, v, "o", ms=4, label="trial")
    ax.plot(n, np.minimum.accumulate(v), "-", label="best so far")
    ax.axhline(v[0], ls=":", color="grey", label="starting setting")
    ax.set_xlabel("trial")
    ax.set_ylabel("objective J (tune windows)")
    ax.set_title("ins-gnss-fusion tune")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def _window_rows(result, name):
    rows = []
    h = result.held_out[name]
    for rec, scores in zip(result.recordings, h["scores"]):
        for w in scores.get("windows", []):
            at = " / ".join(_fmt(x) if math.isfinite(x) else "-" for x in w["at_m"])
            rows.append(f"| {name} | {rec.name} | {w['start'] - rec.t_first:.1f}-"
                        f"{w['end'] - rec.t_first:.1f} s | {_fmt(w['rms_m'])} | {at} | "
                        f"{_fmt(w['end_m'])} | {_fmt(w['nees'])} |")
    return rows


def _trial_rows(result):
    labels = [k.label for k in result.knobs]
    head = ["| trial | J | drift RMS (m) | outage sigma ratio | GNSS-on pos / vel ratio | "
            + " | ".join(labels) + " |", "|" + "---|" * (5 + len(labels))]
    rows = []
    for t in sorted(result.trials, key=lambda x: x.value):
        p = t.parts
        drift = _fmt(math.exp(p["drift"])) if "drift" in p else "-"
        rho = p.get("rho") or {}
        on = " / ".join(_fmt(rho[k]) if k in rho else "-" for k in ("gnss_pos", "gnss_vel"))
        cells = [_fmt(t.point.get(label, float("nan"))) for label in labels]
        rows.append(f"| {t.number} | {t.value:.3f} | {drift} | {_fmt(p.get('rho_out'))} | "
                    f"{on} | " + " | ".join(cells) + " |")
    return head + rows


def write_report(directory, result, params_spec):
    """``report.md`` and the plot in ``directory``; returns their Paths."""
    directory = Path(directory)
    plot = plot_objective(directory / PLOT_FILE, result)
    lines = ["# ins-gnss-fusion tune", ""] + [f"- {x}" for x in provenance(result, params_spec)]
    lines += ["", "Objective (ins_gnss_fusion/analysis/tune_objective.py): J = mean over "
              "windows of ln(RMS horizontal distance from the withheld fixes / 1 m) + "
              "|ln rho_out| + 0.5 mean |ln rho_k|, rho the ratio of the real error to the "
              "filter's sigma in the outages (out) and of the GNSS-on innovations (k = "
              "position, velocity).", "",
              "## Held-out windows (never scored while tuning)", "",
              "| setting | bag | window | RMS (m) | at 10 / 20 / 30 s (m) | end (m) | "
              "NEES/dof |", "|---|---|---|---|---|---|---|"]
    lines += _window_rows(result, "start") + _window_rows(result, "best")
    lines += ["", f"![objective over the trials]({PLOT_FILE})", "",
              f"## Candidates ({len(result.trials)}, best first; the search values: a "
              f"factor 'x' on the starting value, else the value)", ""]
    lines += _trial_rows(result)
    path = directory / REPORT_FILE
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return [path, plot]
