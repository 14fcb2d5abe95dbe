"""Scores of a solution against a bag's own ground truth, and their report section.

Used by ``replay``, ``evaluate --bag`` and ``batch``: the GNSS-on accuracy and, with outages,
the outage table a(T_OFF), and their section of ``report.md``.
"""
from pathlib import Path


def truth_scores(sol, truth, schedule, t_first):
    """Errors against the bag's own ground truth.

    The GNSS-on accuracy and, with outages, the outage table a(T_OFF).
    """
    from types import SimpleNamespace
    from .metrics import PARAMS, accuracy_stats, outage_table, solution_errors
    ref = SimpleNamespace(t=truth["t"], lat=truth["llh"][:, 0], lon=truth["llh"][:, 1],
                          h=truth["llh"][:, 2], vel_n=truth["vel_n"], roll=truth["euler"][:, 0],
                          pitch=truth["euler"][:, 1], yaw=truth["euler"][:, 2])
    err = solution_errors(sol, ref)
    out = {"gnss_on": accuracy_stats(err, err["gnss_on"] == 1)}
    if len(schedule):
        starts, _ = schedule.absolute(t_first)
        table = outage_table(err, starts, params=PARAMS + ("horizontal",))
        out["outages"] = {"t_offs": [float(x) for x in table["t_offs"]],
                          "params": list(table["params"]), "units": table["units"],
                          "a": {k: [float(x) for x in v] for k, v in table["a"].items()}}
    return out


def append_truth_section(out, truth):
    """The bag's own ground truth, when it has one: a section at the end of report.md."""
    if not truth:
        return
    acc = truth.get("gnss_on") or {}
    lines = ["", "## Against the bag's ground truth", "",
             "Errors of the solution at the truth epochs (estimate minus truth).", "",
             f"GNSS on: horizontal RMS {acc.get('horizontal_rms_m', float('nan')):.3f} m, "
             f"vertical RMS {acc.get('vertical_rms_m', float('nan')):.3f} m, yaw RMS "
             f"{acc.get('yaw_rms_deg', float('nan')):.3f} deg ({acc.get('n_samples', 0)} "
             f"epochs).", ""]
    o = truth.get("outages")
    if o:
        lines += ["Outages, a(T_OFF): RMS from the outage start to T_OFF, mean over the "
                  "outages:", "", "| row | " + " | ".join(f"{t:g} s" for t in o["t_offs"])
                  + " |", "|---|" + "---|" * len(o["t_offs"])]
        for row in ("horizontal", "E_XYZ", "h", "v_N", "v_E", "yaw"):
            lines.append(f"| {row} | " + " | ".join(f"{a:.3g}" for a in o["a"][row]) + " |")
        lines.append("")
    with open(Path(out) / "report.md", "a", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
