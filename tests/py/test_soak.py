"""scripts/soak.py, short: about a minute of `agent train --reconnect` on the mock env, its server
SIGKILLed every 6 to 12 s, then the run directory held against the recordings. The checker is
then shown a buffer with one exploration episode stored twice and one with a corrupted state, and
must fail both.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
SOAK = REPO / "scripts" / "soak.py"
AGENT = os.environ.get("AGENT_BIN")
pytestmark = pytest.mark.skipif(not AGENT, reason="the soak runs the Rust agent: set AGENT_BIN")

# scripts/ is no package: load the script as a module (registered first, as dataclasses need).
_spec = importlib.util.spec_from_file_location("soak_script", SOAK)
soak = sys.modules["soak_script"] = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(soak)


@pytest.fixture(scope="module")
def soaked(tmp_path_factory) -> tuple[Path, str, int]:
    """(its working directory, its output, the kills)."""
    out = tmp_path_factory.mktemp("soak") / "work"
    argv = [sys.executable, SOAK, "--env", "mock", "--minutes", "1", "--kill-every", "0.1,0.2", "--seed", "3"]
    argv += ["--agent", Path(AGENT).resolve(), "--out", out]
    done = subprocess.run(list(map(str, argv)), capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-6000:] + done.stderr[-3000:]
    row = next(line for line in done.stdout.splitlines() if line.startswith("| minutes, kills |"))
    kills = int(row.split("|")[2].split(",")[1])
    return out, done.stdout, kills


def test_a_short_soak_loses_and_duplicates_no_transition(soaked):
    _, stdout, kills = soaked
    assert kills >= 3, stdout
    assert "FAILED" not in stdout and "soak: passed" in stdout
    assert f"| kills the agent came back from | {kills} of {kills} | ok |" in stdout


def write_safetensors(path: Path, tensors: dict[str, np.ndarray], meta: dict) -> None:
    header: dict = {"__metadata__": meta}
    blobs, offset = [], 0
    for name, arr in tensors.items():
        data = np.ascontiguousarray(arr).tobytes()
        dtype = {np.dtype(np.float32): "F32", np.dtype(np.uint8): "U8"}[arr.dtype]
        header[name] = {"dtype": dtype, "shape": list(arr.shape), "data_offsets": [offset, offset + len(data)]}
        blobs.append(data)
        offset += len(data)
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    path.write_bytes(len(text).to_bytes(8, "little") + text + b"".join(blobs))


def checked(soaked, tmp_path: Path, tamper) -> dict[str, soak.Check]:
    """The checks, by name, of a copy of the soak's run whose replay buffer `tamper` changed."""
    work, _, kills = soaked
    run = tmp_path / "run"
    shutil.rmtree(run, ignore_errors=True)
    shutil.copytree(work / "run", run)
    path = run / "checkpoint" / "replay.safetensors"
    tensors, meta = soak.read_safetensors(path)
    tensors = {k: v.copy() for k, v in tensors.items()}
    rows = soak.read_rows(run / "metrics.csv")
    recs, _ = soak.load_recordings(work / "record", soak.ENVS["mock"].obs_key)
    tamper(tensors, rows, recs)
    write_safetensors(path, tensors, meta)
    checks = soak.verify(run, work / "record", soak.ENVS["mock"], len(rows), kills, 1)
    return {c.what: c for c in checks}


def failed(checks: dict[str, soak.Check]) -> list[str]:
    return [what for what, c in checks.items() if c.ok is False]


def two_whole_episodes(tensors, rows: list[dict], recs) -> tuple[slice, slice]:
    """Two consecutive whole episodes of the same length whose recordings the servers wrote whole,
    as slices of the buffer. A kill can cost an episode its recording: such an episode, tampered
    with, would leave no recording over for the checker to count."""
    ends = [0] + [int(r["env_steps"]) for r in rows]
    starts = {(rec.obs[0].tobytes(), rec.steps) for rec in recs if rec.complete}

    def recorded(sl: slice) -> bool:
        return (tensors["z"][sl.start].tobytes(), sl.stop - sl.start) in starts

    for i in range(len(rows) - 1):
        a, b = slice(ends[i], ends[i + 1]), slice(ends[i + 1], ends[i + 2])
        whole = "interrupted" not in (rows[i]["termination"], rows[i + 1]["termination"])
        if whole and a.stop - a.start == b.stop - b.start > 1 and recorded(a) and recorded(b):
            return a, b
    raise AssertionError("no two whole, recorded episodes of one length")


def test_the_checker_finds_an_episode_stored_twice(soaked, tmp_path):
    def duplicate(tensors, rows, recs):
        first, second = two_whole_episodes(tensors, rows, recs)
        for arr in tensors.values():
            arr[second] = arr[first]

    checks = failed(checked(soaked, tmp_path, duplicate))
    # Still true transitions of the mock, each where the one before ended: only the recordings tell.
    assert "episodes matching an already matched recording" in checks, checks
    assert "transitions breaking the mock's closed form" not in checks


def left_over(checks: dict[str, soak.Check]) -> int:
    return int(checks["whole recordings left over / evaluation episodes"].value.split(" / ")[0])


def test_the_checker_finds_a_corrupted_state(soaked, tmp_path):
    def corrupt(tensors, rows, recs):
        first, _ = two_whole_episodes(tensors, rows, recs)
        tensors["z"][first.start + 1, 0] += 0.25

    untouched = checked(soaked, tmp_path / "untouched", lambda *_: None)
    checks = checked(soaked, tmp_path / "corrupted", corrupt)
    assert "transitions not starting where the one before ended" in failed(checks), checks
    assert "transitions breaking the mock's closed form" in failed(checks), checks
    # The corrupted episode no longer matches its recording, which is left over: whether that
    # fails the check depends on how many evaluation recordings the kills cost, the count does not.
    assert left_over(checks) == left_over(untouched) + 1, (checks, untouched)
