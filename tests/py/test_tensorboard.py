"""`agent train` writes TensorBoard event files beside metrics.csv, and TensorBoard reads them.

The event files are written by the agent's own encoder (agent/src/tfevents.rs); here the
tensorboard package reads them back and every numeric CSV column must come out equal, per episode,
also after a killed run is resumed from a checkpoint older than its last rows.
"""

from __future__ import annotations

import csv
import os
import subprocess
import time

import numpy as np
import pytest
from tensorboard.backend.event_processing import event_accumulator

AGENT = os.environ.get("AGENT_BIN", "target/release/agent")
pytestmark = pytest.mark.skipif(not os.path.exists(AGENT), reason="needs the agent binary (AGENT_BIN)")

# Columns that are text, and the index; every other column is a scalar.
NOT_SCALARS = {"episode", "termination", "violation"}


def rows(path) -> list[dict]:
    try:
        with open(path) as f:
            return list(csv.DictReader(f))
    except FileNotFoundError:
        return []


def train(served, out, episodes: int, *extra: str) -> list[str]:
    cmd = [AGENT, "train", "--env", served.prefix, "--connect", served.endpoint, "--obs-key", "vec"]
    return [*cmd, "--episodes", str(episodes), "--iterations", "3", "--batch", "8", "--out", str(out), *extra]


def scalars(run_dir) -> dict[str, dict[int, float]]:
    acc = event_accumulator.EventAccumulator(str(run_dir), size_guidance={event_accumulator.SCALARS: 0})
    acc.Reload()
    out = {}
    for tag in acc.Tags()["scalars"]:
        events = acc.Scalars(tag)
        steps = [e.step for e in events]
        assert len(steps) == len(set(steps)), f"{tag}: a step is there twice: {steps}"
        out[tag] = {e.step: e.value for e in events}
    return out


def csv_value(text: str) -> float:
    flags = {"true": 1.0, "false": 0.0, "": np.nan}
    return flags[text] if text in flags else float(text)


def assert_matches_csv(run_dir):
    table = rows(run_dir / "metrics.csv")
    got = scalars(run_dir)
    columns = [c for c in table[0] if c not in NOT_SCALARS]
    recorded = [c for c in columns if not np.isnan(csv_value(table[0][c]))]
    assert set(recorded) <= set(got), f"missing scalars: {set(recorded) - set(got)}"
    for c in recorded:
        assert sorted(got[c]) == [int(r["episode"]) for r in table], c
        want = np.array([csv_value(r[c]) for r in table], dtype=np.float32)
        have = np.array([got[c][int(r["episode"])] for r in table], dtype=np.float32)
        np.testing.assert_allclose(have, want, rtol=1e-6, atol=1e-6, err_msg=c)
    return got


def test_every_numeric_column_reaches_tensorboard(serve, tmp_path):
    served = serve("py_envs/Mock-v0")
    out = tmp_path / "run"
    subprocess.run(train(served, out, 4), check=True, capture_output=True, timeout=120)
    got = assert_matches_csv(out)
    for tag in ("explore_return", "eval_return", "explore_success", "psi_loss", "time_env", "wall_time"):
        assert tag in got, tag
    assert len(list(out.glob("events.out.tfevents.*"))) == 1


def test_a_resumed_run_shows_each_episode_once(serve, tmp_path):
    served = serve("py_envs/Mock-v0", kwargs={"step_delay_s": 0.02})
    out = tmp_path / "run"
    agent = subprocess.Popen(train(served, out, 6, "--checkpoint-every", "2"), stderr=subprocess.PIPE, text=True)
    try:
        start = time.monotonic()
        # Three rows and a checkpoint at two: the third row is written after the checkpoint, so
        # the resumed run drops it from the CSV and TensorBoard must drop it too.
        while len(rows(out / "metrics.csv")) < 3:
            assert agent.poll() is None, agent.stderr.read()
            assert time.monotonic() - start < 90, "the run made no progress"
            time.sleep(0.01)
        time.sleep(0.05)  # the row's events follow its CSV flush within microseconds
        agent.kill()
    finally:
        agent.kill()
        agent.wait()
    before = scalars(out)
    assert sorted(before["explore_return"]) == [0, 1, 2]
    done = subprocess.run(train(served, out, 5, "--resume"), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "resuming" in done.stderr and "at episode 2" in done.stderr, done.stderr
    assert len(list(out.glob("events.out.tfevents.*"))) == 2
    got = assert_matches_csv(out)
    assert sorted(got["explore_return"]) == [0, 1, 2, 3, 4]
