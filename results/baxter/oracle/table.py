"""The README's table from the runs' metrics.csv: best 50-episode exploration success, exits, evaluation
successes in the last 50 episodes, wall minutes, and where the exits went (floor z− or a side).

    .venv/bin/python results/baxter/oracle/table.py results/baxter/oracle/*/metrics.csv
"""

import csv
import re
import sys
from pathlib import Path

FLOOR_Z = 0.29  # the workspace box's floor (TaskGeometry.box_lower[2])

HEAD = "| run | episodes | best-50 success | successes | exits (floor) | eval successes, last 50 | wall min |"
print(HEAD)
print("|---|---:|---:|---:|---:|---:|---:|")
for p in sys.argv[1:]:
    with open(p) as f:
        rows = list(csv.DictReader(f))
    succ = [r["explore_success"] == "true" for r in rows]
    ev = [r["eval_success"] == "true" for r in rows]
    best = max(sum(succ[i : i + 50]) for i in range(max(1, len(succ) - 49)))
    exits = sum(r["termination"] == "workspace" for r in rows)
    floor = 0
    for r in rows:
        m = re.search(r"target hand \[([-\d.]+), ([-\d.]+), ([-\d.]+)\]", r["violation"])
        floor += bool(m and float(m.group(3)) < FLOOR_Z)
    window = min(50, len(succ))
    print(
        f"| {Path(p).parent.name} | {len(rows)} | {100 * best / window:.0f} % | {sum(succ)} | {exits} ({floor}) | "
        f"{sum(ev[-50:])} | {float(rows[-1]['wall_time']) / 60:.1f} |"
    )
