"""Where constrained runs lose their episodes: each run's episodes 251-500 split by how they
ended, with the executed action's distance from pi split into the start's repair and the rest.

    .venv/bin/python results/baxter/table1-paper/shift_table.py \
        results/baxter/table1-paper/trajopt-h*/seed*/metrics.csv

Runs without the `plan_start_shift` column (written before it existed) are skipped.
"""

import csv
import math
import sys


def mean(xs):
    xs = [x for x in xs if not math.isnan(x)]
    return sum(xs) / len(xs) if xs else float("nan")


def column(rows, key):
    return [float(r.get(key) or "nan") for r in rows]


def main(paths):
    print(
        "| run | how it ended | episodes | π's plan outside | ‖a − π(z)‖, all steps"
        " | starting inside | starting outside | of which the repair | difference |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for path in paths:
        with open(path) as f:
            rows = list(csv.DictReader(f))
        if not rows or "plan_start_shift" not in rows[0]:
            continue
        name = "/".join(path.split("/")[-3:-1])
        for end in ("success", "time_limit"):
            ep = [r for r in rows[250:] if r["termination"] == end]
            out = column(ep, "plan_start_outside")
            dev = column(ep, "mean_plan_deviation")
            inside = [0.0 if math.isnan(d) else d for d in column(ep, "plan_deviation_inside")]
            shift = mean(column(ep, "plan_start_shift"))
            # An episode's mean deviation over its steps that started outside.
            outside = mean([(d - (1 - o) * i) / o for d, o, i in zip(dev, out, inside, strict=True) if o > 0])
            print(
                f"| {name} | {end.replace('_', ' ')} | {len(ep)} | {mean(out) * 100:.0f} % |"
                f" {mean(dev):.2f} | {mean(column(ep, 'plan_deviation_inside')):.2f} |"
                f" {outside:.2f} | {shift:.2f} | {outside - shift:.2f} |"
            )


if __name__ == "__main__":
    main(sys.argv[1:])
