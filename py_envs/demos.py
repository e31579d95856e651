"""Pick representative demonstrations from recorded episodes (PROTOCOL.md §11 `.npz` files).

    python -m py_envs.demos --from runs/cheetah/recordings --out runs/cheetah/demos --count 50

The paper collected cheetah's demonstrations by training DDPG on the state and keeping 50
representative episodes. "Representative" here means spread over the whole range of quality:
the complete episodes (ended by termination or truncation, at least `--min-steps` long) are
ranked by return and `count` of them are taken at evenly spaced ranks, worst and best included,
so the embedding sees poor, middling and good behaviour alike. The files are copied unchanged,
and `OUT/selection.json` lists each one with its return.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np


class SelectionError(Exception):
    """Not enough recordings to choose from."""


def episode_summary(path: Path) -> dict | None:
    """Return and length of a complete recorded episode, or None for an abandoned one."""
    with np.load(path) as npz:
        steps = int(npz["reward"].shape[0])
        complete = steps > 0 and bool(npz["terminated"][-1] or npz["truncated"][-1])
        if not complete:
            return None
        return {"file": path.name, "steps": steps, "return": float(npz["reward"].sum())}


def evenly_ranked(items: list[dict], count: int) -> list[dict]:
    """`count` items at evenly spaced ranks of return (ties keep file order), worst to best."""
    ranked = sorted(items, key=lambda e: e["return"])
    if count >= len(ranked):
        return ranked
    picks = np.round(np.linspace(0, len(ranked) - 1, count)).astype(int)
    return [ranked[i] for i in picks]


def select(source: Path, out: Path, count: int, min_steps: int = 1) -> list[dict]:
    files = sorted(source.glob("*.npz"))
    summaries = [s for s in map(episode_summary, files) if s is not None and s["steps"] >= min_steps]
    if len(summaries) < count:
        raise SelectionError(
            f"{source} holds {len(summaries)} complete episodes of ≥ {min_steps} steps, {count} wanted: record more"
        )
    chosen = evenly_ranked(summaries, count)
    out.mkdir(parents=True, exist_ok=True)
    for c in chosen:
        shutil.copy2(source / c["file"], out / c["file"])
    (out / "selection.json").write_text(json.dumps({"source": str(source), "chosen": chosen}, indent=1))
    return chosen


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m py_envs.demos", description=__doc__.split("\n\n")[0])
    p.add_argument("--from", dest="source", type=Path, required=True, metavar="DIR", help="recorded episodes")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="where the chosen episodes are copied")
    p.add_argument("--count", type=int, default=50, metavar="N", help="how many to keep (50)")
    p.add_argument("--min-steps", type=int, default=1, metavar="T", help="ignore shorter episodes (1)")
    args = p.parse_args(argv)
    try:
        chosen = select(args.source, args.out, args.count, args.min_steps)
    except SelectionError as e:
        print(f"py_envs.demos: {e}", file=sys.stderr)
        return 2
    returns = [c["return"] for c in chosen]
    print(f"kept {len(chosen)} episodes, returns {min(returns):.2f} … {max(returns):.2f}, in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
