"""`envserver export` / `import`: served episodes to a Minari dataset and back, value for value."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces

from conftest import Raw, f32, running
from envserver import minari_io

minari = pytest.importorskip("minari")
from minari.data_collector import EpisodeBuffer  # noqa: E402  (only with the extra installed)

SIDE = 32  # Minari JPEG-encodes uint8 images from 32 × 32 on unless told not to: pixels must survive it


def load(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as npz:
        return {k: npz[k] for k in npz.files}


def recordings(directory: Path) -> list[dict[str, np.ndarray]]:
    return [load(p) for p in sorted(directory.glob("*.npz"))]


def envserver(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "envserver", *args], capture_output=True, text=True, timeout=120)


def refused(*args: str) -> str:
    """The one line a refused command prints."""
    done = envserver(*args)
    assert done.returncode != 0, done
    assert done.stdout == "" and done.stderr.count("\n") == 1, done.stderr
    assert done.stderr.startswith(f"envserver {args[0]}: "), done.stderr
    return done.stderr


@pytest.fixture(scope="module")
def mock_dir(tmp_path_factory) -> Path:
    """Mock episodes of every ending: time limit, termination, abandoned after a step, never stepped."""
    directory = tmp_path_factory.mktemp("mock-recordings")
    with running("py_envs/Mock-v0", "--record", str(directory), kwargs={"image_shape": [SIDE, SIDE]}) as served:
        r = Raw(served)
        lease = r.acquire("minari-test")
        episode = r.reset(lease, seed=5)["episode"]
        for t in range(10):
            r.step(lease, episode, t, f32(0.3 - 0.1 * t, 0.2))
        episode = r.reset(lease, seed=6)["episode"]
        t = 0
        while not r.step(lease, episode, t, f32(1.0, 1.0))["terminated"]:  # x → 2 passes 1.9
            t += 1
        episode = r.reset(lease, seed=7)["episode"]
        r.step(lease, episode, 0, f32(-0.5, 0.5))
        r.reset(lease, seed=8)  # abandons seed 7's episode; the release abandons this one
        r.release(lease)
        r.close()
        assert served.stop() == 0
    assert len(list(directory.glob("*.npz"))) == 4
    return directory


@pytest.fixture(scope="module")
def pendulum_dir(tmp_path_factory) -> Path:
    """A plain Box observation: the arrays are `obs` and `action`, no keys."""
    directory = tmp_path_factory.mktemp("pendulum-recordings")
    with running("Pendulum-v1", "--record", str(directory)) as served:
        r = Raw(served)
        lease = r.acquire("minari-test")
        for seed in (0, 1):
            episode = r.reset(lease, seed=seed)["episode"]
            for t in range(4):
                r.step(lease, episode, t, f32(1.5 - t))
        r.release(lease)
        r.close()
        assert served.stop() == 0
    return directory


@pytest.fixture
def minari_root(tmp_path, monkeypatch) -> Path:
    """Minari's root inside tmp_path, for this process and the commands it starts."""
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def exported(directory: Path, dataset_id: str):
    done = envserver("export", str(directory), "--minari", dataset_id)
    assert done.returncode == 0, done.stderr
    return done.stdout, minari.load_dataset(dataset_id)


def test_export_holds_every_step_of_the_recordings(mock_dir, minari_root):
    said, dataset = exported(mock_dir, "rlenv/mock-v0")
    assert "exported 3 episodes" in said and "skipped 1 without a step" in said
    assert (minari_root / "rlenv" / "mock-v0" / "data").is_dir()
    # The Mock's spaces exactly: uint8 gives the image its 0 … 255, the action box is in meta_json.
    assert dataset.observation_space == spaces.Dict(
        {
            "image": spaces.Box(0, 255, (SIDE, SIDE, 3), np.uint8),
            "vec": spaces.Box(-np.inf, np.inf, (3,), np.float32),
        }
    )
    assert dataset.action_space == spaces.Box(-1.0, 1.0, (2,), np.float32)
    recs = [r for r in recordings(mock_dir) if len(r["reward"])]
    assert len(dataset) == len(recs) == 3
    assert dataset.total_steps == sum(len(r["reward"]) for r in recs)
    metas = list(dataset.storage.get_episode_metadata(dataset.episode_indices))
    for episode, rec, md in zip(dataset.iterate_episodes(), recs, metas, strict=True):
        steps = len(rec["reward"])
        assert len(episode) == steps
        for t in range(steps + 1):
            np.testing.assert_array_equal(episode.observations["image"][t], rec["obs.image"][t])
            np.testing.assert_array_equal(episode.observations["vec"][t], rec["obs.vec"][t])
        for t in range(steps):
            np.testing.assert_array_equal(episode.actions[t], rec["action"][t])
            assert episode.rewards[t] == rec["reward"][t]
            assert episode.terminations[t] == rec["terminated"][t]
            assert episode.truncations[t] == rec["truncated"][t]
        infos = json.loads(rec["info_json"].tobytes())
        assert episode.infos["is_success"].tolist() == [i["is_success"] for i in infos]
        np.testing.assert_array_equal(episode.infos["x"], [i["x"] for i in infos])
        meta = json.loads(rec["meta_json"].tobytes())
        assert md["seed"] == meta["seed"] and json.loads(md[minari_io.META_KEY]) == meta
    endings = [(e.terminations[-1], e.truncations[-1]) for e in dataset.iterate_episodes()]
    assert sorted(endings) == [(False, False), (False, True), (True, False)]


def test_import_gives_back_the_recordings_array_for_array(mock_dir, minari_root, tmp_path):
    exported(mock_dir, "rlenv/mock-v0")
    out = tmp_path / "demos"
    done = envserver("import", "rlenv/mock-v0", "--out", str(out))
    assert done.returncode == 0 and "imported 3 episodes" in done.stdout, done.stderr
    originals = {p.name: load(p) for p in mock_dir.glob("*.npz") if len(load(p)["reward"])}
    back = {p.name: load(p) for p in out.glob("*.npz")}
    assert set(back) == set(originals)  # same names: the agent reads them in the same order
    for name, rec in originals.items():
        assert list(back[name]) == list(rec)
        for key, value in rec.items():
            assert back[name][key].dtype == value.dtype, (name, key)
            np.testing.assert_array_equal(back[name][key], value, err_msg=f"{name} {key}")


def test_a_plain_box_observation_round_trips(pendulum_dir, minari_root, tmp_path):
    _, dataset = exported(pendulum_dir, "rlenv/pendulum-v0")
    # Pendulum's observation bounds are not in a recording: inferred unbounded, shape and dtype exact.
    assert dataset.observation_space == spaces.Box(-np.inf, np.inf, (3,), np.float32)
    assert dataset.action_space == spaces.Box(-2.0, 2.0, (1,), np.float32)
    recs = recordings(pendulum_dir)
    for episode, rec in zip(dataset.iterate_episodes(), recs, strict=True):
        np.testing.assert_array_equal(episode.observations, rec["obs"])
        np.testing.assert_array_equal(episode.actions, rec["action"])
        np.testing.assert_array_equal(episode.rewards, rec["reward"])
    out = tmp_path / "back"
    assert envserver("import", "rlenv/pendulum-v0", "--out", str(out)).returncode == 0
    for rec, back in zip(recs, recordings(out), strict=True):
        assert list(back) == list(rec)
        for key, value in rec.items():
            np.testing.assert_array_equal(back[key], value, err_msg=key)


@pytest.mark.filterwarnings("ignore::UserWarning")  # Minari on the fields a test dataset leaves out
def test_a_dataset_made_elsewhere_imports_with_discrete_actions(minari_root, tmp_path):
    rng = np.random.default_rng(0)
    obs_space = spaces.Dict({"pos": spaces.Box(-1, 1, (2,), np.float64), "count": spaces.Box(0, 1000, (1,), np.uint16)})
    buffers = []
    for steps, ends_terminated in ((3, True), (2, False)):
        buffers.append(
            EpisodeBuffer(
                seed=11 + steps,
                observations={
                    "pos": rng.uniform(-1, 1, (steps + 1, 2)),
                    "count": np.arange(steps + 1, dtype=np.uint16).reshape(-1, 1) * 300,
                },
                actions=rng.integers(0, 3, steps),
                rewards=rng.normal(size=steps),
                terminations=np.arange(steps) == steps - 1 if ends_terminated else np.zeros(steps, bool),
                truncations=np.zeros(steps, bool) if ends_terminated else np.arange(steps) == steps - 1,
                infos={"is_success": np.arange(steps + 1) == steps, "score": np.linspace(0, 1, steps + 1)},
            )
        )
    source = minari.create_dataset_from_buffers(
        "elsewhere/grid-v1",
        buffers,
        observation_space=obs_space,
        action_space=spaces.Discrete(3),
        author="test",
        author_email="test@example.org",
        code_permalink="https://example.org",
        algorithm_name="random",
        description="made by the test",
    )
    out = tmp_path / "grid"
    done = envserver("import", "elsewhere/grid-v1", "--out", str(out))
    assert done.returncode == 0, done.stderr
    recs = recordings(out)
    assert [p.name for p in sorted(out.glob("*.npz"))] == [f"episode_minari_{i:015d}.npz" for i in (0, 1)]
    hashes = set()
    for index, (buf, rec, episode) in enumerate(zip(buffers, recs, source.iterate_episodes(), strict=True)):
        steps = len(buf.rewards)
        assert list(rec) == [
            "obs.count",
            "obs.pos",
            "action",
            "reward",
            "terminated",
            "truncated",
            "is_success",
            "info_json",
            "meta_json",
        ]
        # uint16 is not a dtype the agent reads: widened to int32, values kept.
        assert rec["obs.count"].dtype == np.int32 and rec["obs.count"].tolist() == buf.observations["count"].tolist()
        np.testing.assert_array_equal(rec["obs.pos"], buf.observations["pos"])
        assert rec["action"].dtype == np.int64 and rec["action"].tolist() == episode.actions.tolist()
        np.testing.assert_array_equal(rec["reward"], buf.rewards)
        assert rec["terminated"].tolist() == buf.terminations.tolist()
        assert rec["truncated"].tolist() == buf.truncations.tolist()
        assert rec["is_success"].tolist() == [False] * (steps - 1) + [True]
        infos = json.loads(rec["info_json"].tobytes())
        assert infos == [
            {"is_success": bool(k == steps), "score": float(s)} for k, s in enumerate(np.linspace(0, 1, steps + 1))
        ]
        meta = json.loads(rec["meta_json"].tobytes())
        hashes.add(meta.pop("spec_sha256"))
        assert meta == {
            "env": "minari:elsewhere/grid-v1",
            "boot": "minari",
            "episode": index,
            "seed": 11 + steps,
            "termination": "terminated" if buf.terminations[-1] else "time_limit",
        }  # a Discrete action space has no bounds to carry
    assert len(hashes) == 1 and len(hashes.pop()) == 64
    given = "ab" * 32
    again = envserver("import", "elsewhere/grid-v1", "--out", str(out), "--force", "--spec-sha256", given)
    assert again.returncode == 0, again.stderr
    assert {json.loads(r["meta_json"].tobytes())["spec_sha256"] for r in recordings(out)} == {given}


def test_refusals_are_one_line_and_fail(mock_dir, minari_root, tmp_path):
    assert "is not a directory" in refused("export", str(tmp_path / "nowhere"), "--minari", "rlenv/x-v0")
    (tmp_path / "empty").mkdir()
    assert "no recordings (.npz)" in refused("export", str(tmp_path / "empty"), "--minari", "rlenv/x-v0")
    assert "NAME-vVERSION" in refused("export", str(mock_dir), "--minari", "no-version")
    exported(mock_dir, "rlenv/mock-v0")
    assert "already exists" in refused("export", str(mock_dir), "--minari", "rlenv/mock-v0")
    replaced = envserver("export", str(mock_dir), "--minari", "rlenv/mock-v0", "--force")
    assert replaced.returncode == 0 and len(minari.load_dataset("rlenv/mock-v0")) == 3, replaced.stderr
    assert "no Minari dataset rlenv/other-v0" in refused("import", "rlenv/other-v0", "--out", str(tmp_path / "o"))
    out = tmp_path / "taken"
    out.mkdir()
    (out / "episode_x_000000000000000.npz").write_bytes(b"")
    assert "pass --force" in refused("import", "rlenv/mock-v0", "--out", str(out))
    forced = envserver("import", "rlenv/mock-v0", "--out", str(out), "--force", "--minari-root", str(minari_root))
    assert forced.returncode == 0 and len(list(out.glob("*.npz"))) == 3, forced.stderr
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "episode.npz").write_bytes(b"not a zip")
    assert "is not a recording" in refused("export", str(tmp_path / "bad"), "--minari", "rlenv/bad-v0")
    assert not (minari_root / "rlenv" / "bad-v0").exists()


def test_minari_root_flag_wins_over_the_environment(mock_dir, minari_root, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    done = envserver("export", str(mock_dir), "--minari", "rlenv/mock-v0", "--minari-root", str(elsewhere))
    assert done.returncode == 0, done.stderr
    assert (elsewhere / "rlenv" / "mock-v0" / "data").is_dir() and not (minari_root / "rlenv").exists()


def test_without_minari_the_hint_is_one_line(mock_dir, tmp_path):
    code = (
        "import sys; sys.modules['minari'] = None; from envserver import cli; "
        f"sys.exit(cli.main(['export', {str(mock_dir)!r}, '--minari', 'rlenv/mock-v0']))"
    )
    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == 1 and done.stderr.count("\n") == 1, done.stderr
    assert "pip install 'rlenv[minari]'" in done.stderr


def test_every_flag_has_a_help_text():
    commands = next(a for a in minari_io.parser()._actions if a.dest == "command").choices
    assert set(commands) == {"export", "import"}
    for name, sub in commands.items():
        for action in sub._actions:
            assert action.help, f"{name} {action.option_strings or action.dest} has no help"
    flags = {name: {s for a in sub._actions for s in a.option_strings} for name, sub in commands.items()}
    assert flags["export"] >= {"--minari", "--minari-root", "--force"}
    assert flags["import"] >= {"--out", "--minari-root", "--force", "--spec-sha256"}
    shown = envserver("export", "--help")
    assert shown.returncode == 0 and "--minari-root" in shown.stdout
    assert "envserver export" in envserver("--help").stdout


@pytest.mark.skipif("AGENT_BIN" not in os.environ, reason="set AGENT_BIN to the agent binary")
def test_the_agent_pretrains_on_imported_demonstrations(mock_dir, minari_root, tmp_path):
    exported(mock_dir, "rlenv/mock-v0")
    demos = tmp_path / "demos"
    assert envserver("import", "rlenv/mock-v0", "--out", str(demos)).returncode == 0
    steps = sum(len(r["reward"]) for r in recordings(demos))
    small = ["--image-key", "image", "--tcn-updates", "2", "--tcn-batch", "2", "--psi-updates", "2", "--psi-batch", "2"]
    done = subprocess.run(
        [os.environ["AGENT_BIN"], "pretrain", "--demos", str(demos), "--out", str(tmp_path / "nets"), *small],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert f"3 demonstrations, {steps} steps, from {demos}" in done.stdout, done.stdout
