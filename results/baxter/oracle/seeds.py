"""Per seed, for two settings of the oracle: best-50 success of exploration (the paper's measure)
and of the deterministic policy, and both successes in episodes 301–500; mean ± std over seeds
and Welch's t-test of the second setting against the first.

    .venv/bin/python results/baxter/oracle/seeds.py BASELINE_PREFIX OTHER_PREFIX [SEEDS]

A prefix names the runs: PREFIX is seed 0, PREFIX-seedN seed N (results/baxter/oracle/NAME).
"""

import csv
import statistics
import sys
from pathlib import Path

from scipy.stats import ttest_ind

ROOT = Path(__file__).parent
MEASURES = ("exploration best-50", "policy best-50", "successes 301–500", "policy successes 301–500")


def best50(flags):
    w = min(50, len(flags))
    return max(sum(flags[i : i + w]) for i in range(len(flags) - w + 1)) / w


def run(prefix, seed):
    name = prefix if seed == 0 else f"{prefix}-seed{seed}"
    with open(ROOT / name / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    if len(rows) < 500:
        sys.exit(f"{name}: {len(rows)} of 500 episodes")
    explore = [r["explore_success"] == "true" for r in rows]
    policy = [r["eval_success"] == "true" for r in rows]
    return 100 * best50(explore), 100 * best50(policy), sum(explore[300:]), sum(policy[300:])


def main(base, other, seeds):
    table = {p: [run(p, s) for s in seeds] for p in (base, other)}
    print("| setting | " + " | ".join(f"seed {s}" for s in seeds) + " | mean ± std |")
    print("|---|" + "---:|" * (len(seeds) + 1))
    unit = ("%", "%", "", "")
    for k, what in enumerate(MEASURES):
        for p in (base, other):
            v = [x[k] for x in table[p]]
            cells = " | ".join(f"{x:.0f} {unit[k]}".rstrip() for x in v)
            spread = f"{statistics.mean(v):.0f} ± {statistics.stdev(v):.0f} {unit[k]}".rstrip()
            print(f"| {p}, {what} | {cells} | {spread} |")
    for k, what in enumerate(MEASURES):
        a, b = ([x[k] for x in table[p]] for p in (base, other))
        t = ttest_ind(b, a, equal_var=False)
        print(f"{what}: Welch t = {t.statistic:.2f}, p = {t.pvalue:.3f} (std with ddof 1)")


if __name__ == "__main__":
    seeds = [int(s) for s in sys.argv[3].split(",")] if len(sys.argv) > 3 else [0, 1, 2, 3, 4]
    main(sys.argv[1], sys.argv[2], seeds)
