"""Per-run figures of the pilot, from each run's metrics.csv.

    .venv/bin/python results/baxter/pilot/summary.py results/baxter/pilot/*/seed*/metrics.csv

best-50: the highest explore_success rate over 50 consecutive episodes (the paper's Table I);
policy best-50: the same for eval_success; policy last 50: eval successes in the last 50
episodes; Ψ ratio: mean psi_error / mean psi_error_still over the last 50 episodes.
"""

import csv
import sys


def best_window(flags, w=50):
    if len(flags) < w:
        return sum(flags) / max(len(flags), 1)
    run = sum(flags[:w])
    best = run
    for i in range(w, len(flags)):
        run += flags[i] - flags[i - w]
        best = max(best, run)
    return best / w


def main(paths):
    print(
        "| run | episodes | best-50 | successes | exits | policy best-50 | policy last 50 "
        "| Ψ ratio, last 50 | wall min |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for p in paths:
        with open(p) as f:
            rows = list(csv.DictReader(f))
        ex = [r["explore_success"] == "true" for r in rows]
        ev = [r["eval_success"] == "true" for r in rows]
        exits = sum(r["termination"] == "workspace" for r in rows)
        last = rows[-50:]
        ratio = sum(float(r["psi_error"]) for r in last) / sum(float(r["psi_error_still"]) for r in last)
        name = "/".join(p.split("/")[-3:-1])
        print(
            f"| {name} | {len(rows)} | {best_window(ex):.0%} | {sum(ex)} | {exits} | {best_window(ev):.0%} "
            f"| {sum(ev[-50:])} | {ratio:.2f} | {float(rows[-1]['wall_time']) / 60:.1f} |"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
