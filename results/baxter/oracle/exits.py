"""Where a run's exits through the box floor happened: the target hand's distance from the tube's axis.

.venv/bin/python results/baxter/oracle/exits.py results/baxter/oracle/NAME/metrics.csv
"""

import csv
import math
import re
import sys

TUBE_XY = (0.607, -0.486)  # TaskGeometry.tube_xy
FLOOR_Z = 0.29
for p in sys.argv[1:]:
    d = []
    with open(p) as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        m = re.search(r"target hand \[([-\d.]+), ([-\d.]+), ([-\d.]+)\]", r["violation"])
        if m and float(m.group(3)) < FLOOR_Z:
            x, y, _ = map(float, m.groups())
            d.append(1000 * math.hypot(x - TUBE_XY[0], y - TUBE_XY[1]))
    d.sort()
    if d:
        near = sum(v <= 13 for v in d)
        print(
            f"{p}: {len(d)} floor exits, distance from the axis median {d[len(d) // 2]:.0f} mm, "
            f"quartiles {d[len(d) // 4]:.0f}/{d[3 * len(d) // 4]:.0f} mm, {near} within 13 mm"
        )
