"""py_envs.demos keeps complete episodes at evenly spaced ranks of return."""

from __future__ import annotations

import json

import numpy as np
import pytest

from py_envs import demos


def write(path, rewards, terminated=False, truncated=True):
    t = len(rewards)
    flags = np.zeros(t, dtype=bool)
    term, trunc = flags.copy(), flags.copy()
    if t:
        term[-1], trunc[-1] = terminated, truncated
    np.savez(path, reward=np.array(rewards, dtype=np.float64), terminated=term, truncated=trunc)


def test_evenly_ranked_picks_worst_best_and_the_ranks_between(tmp_path):
    src = tmp_path / "rec"
    src.mkdir()
    # Returns 0, 10, ..., 90 in shuffled file order; one abandoned episode and one too short.
    for i, r in enumerate([50, 0, 90, 30, 70, 10, 60, 20, 80, 40]):
        write(src / f"episode_{i:02d}.npz", [r / 2, r / 2])
    write(src / "episode_98.npz", [1000.0, 1000.0], truncated=False)  # abandoned: no final flag
    write(src / "episode_99.npz", [500.0])  # shorter than min_steps
    chosen = demos.select(src, tmp_path / "out", count=4, min_steps=2)
    # ranks round(linspace(0, 9, 4)) = 0, 3, 6, 9 of the sorted returns
    assert [c["return"] for c in chosen] == [0.0, 30.0, 60.0, 90.0]
    kept = sorted(p.name for p in (tmp_path / "out").glob("*.npz"))
    assert kept == sorted(c["file"] for c in chosen)
    listed = json.loads((tmp_path / "out" / "selection.json").read_text())
    assert [c["file"] for c in listed["chosen"]] == [c["file"] for c in chosen]


def test_too_few_complete_episodes_is_an_error_that_says_so(tmp_path):
    write(tmp_path / "episode_0.npz", [1.0, 2.0])
    with pytest.raises(demos.SelectionError, match="holds 1 complete episodes"):
        demos.select(tmp_path, tmp_path / "out", count=2)
    assert demos.main(["--from", str(tmp_path), "--out", str(tmp_path / "o"), "--count", "5"]) == 2
