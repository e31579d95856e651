"""Episodes 301-500 of each run: exploration and policy successes, and time-limit failures that
collected a return above 5 (the peg hovering partly in the tube for many steps).

    .venv/bin/python results/baxter/oracle/late.py results/baxter/oracle/NAME/metrics.csv ...
"""

import csv
import sys
from pathlib import Path

print("| run | successes, 301–500 | policy successes, 301–500 | time limits with return > 5, 301–500 |")
print("|---|---:|---:|---:|")
for p in sys.argv[1:]:
    with open(p) as f:
        late = list(csv.DictReader(f))[300:500]
    hover = sum(r["termination"] == "time_limit" and float(r["explore_return"]) > 5 for r in late)
    success = sum(r["explore_success"] == "true" for r in late)
    policy = sum(r["eval_success"] == "true" for r in late)
    print(f"| {Path(p).parent.name} | {success} | {policy} | {hover} |")
