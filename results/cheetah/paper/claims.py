"""The cheetah claims of the paper (Figs. 3-6), tested on the runs under results/cheetah/.

Each run is scored by its mean return over a block of episodes (exploration: `explore_return`;
the deterministic policy: `eval_return`); two methods are compared by Welch's t-test over their
runs (two-sided, sample variances). Runs not there yet are left out, and a comparison with fewer
than two runs a side is skipped.

    .venv/bin/python results/cheetah/paper/claims.py [results/cheetah]
"""

import csv
import statistics
import sys
from pathlib import Path

from scipy import stats

ROOT = Path(sys.argv[1] if len(sys.argv) > 1 else "results/cheetah")
EPISODES = 30


def runs(experiment: str, method: str, seeds=range(5)) -> list[list[dict]]:
    """The complete runs (all 30 episodes) of one method, one list of rows per seed."""
    out = []
    for seed in seeds:
        path = ROOT / experiment / method / f"seed{seed}" / "metrics.csv"
        if path.exists():
            rows = list(csv.DictReader(path.open()))
            if len(rows) >= EPISODES:
                out.append(rows[:EPISODES])
    return out


def score(rows: list[dict], first: int, last: int, column: str) -> float:
    """Mean of a column over episodes first..last (1-based, inclusive)."""
    return statistics.fmean(float(r[column]) for r in rows[first - 1 : last])


def line(claim: str, a: tuple, b: tuple, first: int, last: int, column: str) -> str:
    (name_a, runs_a), (name_b, runs_b) = a, b
    xa = [score(r, first, last, column) for r in runs_a]
    xb = [score(r, first, last, column) for r in runs_b]
    what = "exploration" if column == "explore_return" else "policy"
    head = f"| {claim} | {name_a} − {name_b}, {what} {first}–{last} |"
    if len(xa) < 2 or len(xb) < 2:
        return f"{head} {len(xa)}, {len(xb)} runs | — | — | — |"
    t, p = stats.ttest_ind(xa, xb, equal_var=False)
    mean = f"{statistics.fmean(xa):.1f} ± {statistics.pstdev(xa):.1f}"
    other = f"{statistics.fmean(xb):.1f} ± {statistics.pstdev(xb):.1f}"
    return f"{head} {len(xa)}, {len(xb)} runs | {mean} | {other} | t = {t:.2f}, p = {p:.3f} |"


def spread(a: dict, b: dict) -> str:
    """How much of the spread of runs' returns (exploration, episodes 1-30) is the embedding's.

    One-way ANOVA with the embedding as the factor: its share of the total sum of squares (eta
    squared), and the random-effects estimate of the embedding's variance,
    (MS_between - MS_within) / n, beside the seeds' (MS_within), with its F test.
    """
    out = ["| method | embedding A (runs) | embedding B (runs) | share of spread | embedding std | seeds' std | F, p |"]
    out.append("|---|---:|---:|---:|---:|---:|---|")
    for k in a:
        xa = [score(r, 1, EPISODES, "explore_return") for r in a[k][1]]
        xb = [score(r, 1, EPISODES, "explore_return") for r in b[k][1]]
        if len(xa) < 2 or len(xb) < 2:
            out.append(f"| {k} | {len(xa)} runs | {len(xb)} runs | — | — | — | — |")
            continue
        groups = [xa, xb]
        grand = statistics.fmean(xa + xb)
        ss_between = sum(len(g) * (statistics.fmean(g) - grand) ** 2 for g in groups)
        ss_within = sum(sum((x - statistics.fmean(g)) ** 2 for x in g) for g in groups)
        ms_between = ss_between / (len(groups) - 1)
        ms_within = ss_within / (len(xa) + len(xb) - len(groups))
        n = (len(xa) + len(xb)) / len(groups)
        var_embedding = max(0.0, (ms_between - ms_within) / n)
        f, p = stats.f_oneway(xa, xb)
        share = ss_between / (ss_between + ss_within)
        out.append(
            f"| {k} | {statistics.fmean(xa):.1f} ± {statistics.pstdev(xa):.1f} ({len(xa)}) "
            f"| {statistics.fmean(xb):.1f} ± {statistics.pstdev(xb):.1f} ({len(xb)}) | {100 * share:.0f} % "
            f"| {var_embedding**0.5:.1f} | {ms_within**0.5:.1f} | F = {f:.2f}, p = {p:.3f} |"
        )
    return "\n".join(out)


def trend(points: list[tuple[float, tuple]], column: str) -> str:
    """Least-squares slope of the runs' mean over episodes 1-30 against the horizon, with the
    two-sided p of the slope (scipy's linregress): does the return grow with H?"""
    xs, ys = [], []
    for h, (_, rs) in points:
        for r in rs:
            xs.append(h)
            ys.append(score(r, 1, EPISODES, column))
    what = "exploration" if column == "explore_return" else "policy"
    names = ", ".join(f"H{h:g}" for h, _ in points)
    if len(set(xs)) < 2:
        return f"| return grows with H | slope over {names}, {what} 1–30 | {len(ys)} runs | — | — | — |"
    fit = stats.linregress(xs, ys)
    return (
        f"| return grows with H | slope over {names}, {what} 1–30 | {len(ys)} runs "
        f"| {fit.slope:.2f} per step | intercept {fit.intercept:.1f} "
        f"| t = {fit.slope / fit.stderr:.2f}, p = {fit.pvalue:.3f} |"
    )


def main() -> None:
    paper = "paper"
    m = {name: (name, runs(paper, name)) for name in ["ou-q", "trajopt-h10-q", "ou-v", "trajopt-h10-v"]}
    first3 = {k: (k, runs(paper, k, range(3))) for k in ["trajopt-h10-q", "ou-q"]}
    horizon = {k: (k, runs("paper-horizon", k, range(3))) for k in ["trajopt-h1-q", "trajopt-h20-q"]}
    objective = {k: (k, runs("paper-objective", k, range(3))) for k in ["trajopt-h10-rq", "trajopt-h10-final"]}
    embedding_b = {k: (f"{k} (embedding B)", runs("paper-embedding-b", k, range(3))) for k in ["ou-q", "trajopt-h10-q"]}
    fig5 = {k: (f"{k} 3000 it", runs("paper-fig5", k, range(3))) for k in ["ou-v", "trajopt-h10-v"]}
    print("| claim | comparison | runs | first | second | Welch |")
    print("|---|---|---|---:|---:|---|")
    rows = []
    for col in ["explore_return", "eval_return"]:
        for lo, hi in [(1, 10), (11, 20), (1, 20)]:
            rows.append(line("trajopt ahead early (Q)", m["trajopt-h10-q"], m["ou-q"], lo, hi, col))
            rows.append(line("trajopt ahead early (V)", m["trajopt-h10-v"], m["ou-v"], lo, hi, col))
    for col in ["explore_return", "eval_return"]:
        rows.append(line("with trajopt, Q above V", m["trajopt-h10-q"], m["trajopt-h10-v"], 1, 30, col))
        rows.append(line("with OU, V slightly above Q", m["ou-v"], m["ou-q"], 1, 30, col))
    for col in ["explore_return", "eval_return"]:
        rows.append(line("H10 above H1", first3["trajopt-h10-q"], horizon["trajopt-h1-q"], 1, 30, col))
        rows.append(line("H20 above H10", horizon["trajopt-h20-q"], first3["trajopt-h10-q"], 1, 30, col))
        rows.append(line("f_Q above f_r+Q early", first3["trajopt-h10-q"], objective["trajopt-h10-rq"], 1, 25, col))
        rows.append(
            line("f_Q above final-Q early", first3["trajopt-h10-q"], objective["trajopt-h10-final"], 1, 25, col)
        )
        rows.append(
            trend([(1, horizon["trajopt-h1-q"]), (10, first3["trajopt-h10-q"]), (20, horizon["trajopt-h20-q"])], col)
        )
    for k in ["ou-q", "trajopt-h10-q"]:
        rows.append(line("embedding A against B", first3[k], embedding_b[k], 1, 30, "explore_return"))
    for lo, hi in [(1, 10), (11, 20), (1, 20), (21, 30)]:
        rows.append(
            line("Fig. 5: trajopt ahead (V, 3000 it)", fig5["trajopt-h10-v"], fig5["ou-v"], lo, hi, "explore_return")
        )
    first3v = {k: (f"{k} 1000 it", runs(paper, k, range(3))) for k in ["ou-v", "trajopt-h10-v"]}
    for k in ["ou-v", "trajopt-h10-v"]:
        for lo, hi in [(1, 10), (21, 30)]:
            rows.append(line("Fig. 5: 3000 it above 1000 it", fig5[k], first3v[k], lo, hi, "explore_return"))
    print("\n".join(rows))
    print()
    print(spread(first3, embedding_b))


if __name__ == "__main__":
    main()
