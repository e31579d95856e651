"""`bench batch` (with its SyncVectorEnv column) and `bench peers` print the tables BENCHMARKS.md quotes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

AGENT = Path(os.environ.get("AGENT_BIN", "target/release/agent"))


def run(*args: str) -> list[list[str]]:
    done = subprocess.run(
        [sys.executable, "-m", "envserver", "bench", *args, "--markdown"], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    rows = [line for line in done.stdout.splitlines() if line.startswith("|")]
    return [[c.strip() for c in line.strip("|").split("|")] for line in rows if not line.startswith("|---")]


@pytest.mark.skipif(not AGENT.is_file(), reason=f"no agent binary at {AGENT} (set AGENT_BIN)")
@pytest.mark.parametrize("threads", ["one", "per-env"])
def test_bench_batch_sets_the_batch_beside_sync_vector_env(threads):
    header, *rows = run("batch", "--agent", str(AGENT), "--sizes", "1,3", "--batches", "20", "--env-threads", threads)
    assert header[4:6] == ["SyncVectorEnv µs/step", "batch / SyncVectorEnv"]
    assert [r[0] for r in rows] == ["1", "3"]
    for r in rows:
        batch, sync, ratio = float(r[1]), float(r[4]), float(r[5])
        assert batch > 0 and sync > 0
        assert abs(ratio - batch / sync) < 0.01 + 0.01 * ratio


def test_bench_peers_has_a_row_per_peer_and_says_how_to_install_dm_env_rpc():
    header, *rows = run("peers", "--steps", "40")
    assert header == ["peer", "step med/p99 µs", "ours / peer"]
    by_name = {r[0].split(" ")[0]: r for r in rows}
    assert set(by_name) == {"ours", "dm_env_rpc", "AsyncVectorEnv"}
    assert by_name["ours"][2] == "1.00"
    for name, row in by_name.items():
        if name == "dm_env_rpc" and "pip install" in row[1]:
            continue  # the optional extra is not installed here
        median = float(row[1].split(" / ")[0])
        ours = float(by_name["ours"][1].split(" / ")[0])
        assert median > 0 and abs(float(row[2]) - ours / median) < 0.01 + 0.01 * ours / median
