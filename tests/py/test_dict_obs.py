"""Dict observations train without a wrapper: dm_control's state envs through shimmy, and the mock.

`agent train` joins every float box entry of a dict observation in the spec's order (gymnasium
sorts a Dict's keys), or the entries `--obs-key a,b` names in that order, and says which it uses.
"""

from __future__ import annotations

import csv
import os
import subprocess

import pytest

AGENT = os.environ.get("AGENT_BIN", "target/release/agent")
pytestmark = pytest.mark.skipif(not os.path.exists(AGENT), reason="needs the agent binary (AGENT_BIN)")


def train(served, out, *extra: str) -> subprocess.CompletedProcess:
    cmd = [AGENT, "train", "--env", served.prefix, "--connect", served.endpoint, "--episodes", "2"]
    cmd += ["--iterations", "3", "--batch", "8", "--out", str(out), *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


def states_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.startswith("agent: states:")]
    assert len(lines) == 1, stderr
    return lines[0]


@pytest.fixture(scope="module")
def cartpole():
    pytest.importorskip("shimmy")
    from conftest import running

    with running("shimmy:dm_control/cartpole-balance-v0", "--max-episode-steps", "40") as served:
        yield served


def test_a_dm_control_state_env_trains_on_all_its_entries(cartpole, tmp_path):
    done = train(cartpole, tmp_path / "run")
    assert done.returncode == 0, done.stderr
    # cartpole's observation: position (3) and velocity (2), float64
    assert states_line(done.stderr) == "agent: states: observation entries position, velocity (5 values)"
    with open(tmp_path / "run" / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["env_steps"]) for r in rows] == [40, 80]
    # cartpole-balance pays up to 1 per step for an upright pole: a random start is mostly upright
    assert all(0 < float(r["explore_return"]) <= 40 for r in rows), rows


def test_obs_key_picks_and_orders_entries(cartpole, tmp_path):
    done = train(cartpole, tmp_path / "run", "--obs-key", "velocity,position")
    assert done.returncode == 0, done.stderr
    assert states_line(done.stderr) == "agent: states: observation entries velocity, position (5 values)"
    done = train(cartpole, tmp_path / "run1", "--obs-key", "velocity")
    assert done.returncode == 0, done.stderr
    assert states_line(done.stderr) == "agent: states: observation entries velocity (2 values)"


def test_a_missing_entry_names_the_ones_there(cartpole, tmp_path):
    done = train(cartpole, tmp_path / "run", "--obs-key", "posit")
    assert done.returncode != 0
    assert 'no entry "posit" (its entries: position, velocity)' in done.stderr, done.stderr


def test_the_mock_uses_its_float_entry_and_leaves_the_image(serve, tmp_path):
    served = serve("py_envs/Mock-v0")
    done = train(served, tmp_path / "run")
    assert done.returncode == 0, done.stderr
    assert states_line(done.stderr) == "agent: states: observation entries vec (3 values)"
    done = train(served, tmp_path / "run1", "--obs-key", "image")
    assert done.returncode == 0, done.stderr  # a uint8 box may be named: 4×4×3 values
    assert states_line(done.stderr) == "agent: states: observation entries image (48 values)"


def test_recorded_dict_episodes_are_demonstrations(serve, tmp_path):
    pytest.importorskip("shimmy")
    rec = tmp_path / "rec"
    served = serve("shimmy:dm_control/cartpole-balance-v0", "--max-episode-steps", "30", "--record", str(rec))
    assert train(served, tmp_path / "first", "--eval-episodes", "0").returncode == 0
    # --obs-norm takes each entry's mean over every demonstration state: both entries, joined per step
    done = train(served, tmp_path / "run", "--demos", str(rec), "--obs-norm", "true")
    assert done.returncode == 0, done.stderr
    assert "only 0 successful demonstrations" in done.stderr, done.stderr
