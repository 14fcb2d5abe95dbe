"""Check what ``make demo`` must leave in its output folder (README, "Two commands"):
report.md with the paper's outage table, the figures, the solution and the output bag.
One line per problem on stderr and exit status 1; stdlib only (runs before any venv)."""
import sys
from pathlib import Path

FIGURES = ("fig4_biases.png", "fig5_heading_specific_force.png", "fig6_exyz_gnss_on.png",
           "fig7_trajectory.png", "fig8_exyz_outages.png", "outage_table.png")
#: the rows of the paper's outage table (analysis.metrics.PAPER_TABLE) and its columns
TABLE_ROWS = ("phi", "lambda", "h", "E_XYZ", "v_N", "v_E", "v_D", "roll", "pitch", "yaw")


def problems(out: Path):
    report = out / "report.md"
    if not report.is_file():
        return [f"{report}: missing"]
    text = report.read_text(encoding="utf-8")
    found = []
    lines = [line for line in text.splitlines() if line.startswith("|")]
    for row in TABLE_ROWS:
        if not any(line.split("|")[1].strip().startswith(row) for line in lines
                   if line.count("|") >= 8):
            found.append(f"{report}: no outage-table row '{row}'")
    for name in FIGURES + ("solution.csv", "metrics.json", "output_bag/metadata.yaml"):
        path = out / name
        if not path.is_file() or path.stat().st_size == 0:
            found.append(f"{path}: missing or empty")
    return found


if __name__ == "__main__":
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "results/turin")
    bad = problems(out)
    for line in bad:
        print(f"check_demo: {line}", file=sys.stderr)
    if not bad:
        print(f"check_demo: {out}: report.md with the outage table, "
              f"{len(FIGURES)} figures, solution.csv, output bag")
    sys.exit(1 if bad else 0)
