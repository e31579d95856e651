"""`serve --record DIR` writes every episode as PROTOCOL.md §11 says, values checked against the closed form."""

from __future__ import annotations

import json
import time

import numpy as np

from conftest import f32
from envserver.wire import protocol
from mock_model import image, rollout, start_x, vec


def load(path):
    with np.load(path) as npz:
        return {k: npz[k] for k in npz.files}


def test_finished_and_abandoned_episodes_are_recorded(serve, raw, tmp_path):
    served = serve("py_envs/Mock-v0", "--record", str(tmp_path))
    r = raw(served)
    spec_hash = protocol.spec_hash(protocol.EnvSpec.from_wire(r.call("spec", {"v": 1})))
    lease = r.acquire("recorder")
    actions = [[0.1 * t - 0.5, 0.2] for t in range(10)]
    first = r.reset(lease, seed=5)["episode"]
    for t, a in enumerate(actions):
        r.step(lease, first, t, f32(*a))
    second = r.reset(lease)["episode"]  # seed nil: the Mock's episode seed becomes 6
    for t in range(2):
        r.step(lease, second, t, f32(1.0, -1.0))
    third = r.reset(lease, seed=1)["episode"]  # abandons the second episode
    r.step(lease, third, 0, f32(0.0, 0.0))
    r.release(lease)  # the lease end abandons the third
    path = tmp_path / f"episode_{served.boot}_{third:015d}.npz"
    deadline = time.monotonic() + 5
    while not path.exists():  # files are written by the server's writer thread
        assert time.monotonic() < deadline, "a lease end did not file its episode"
        time.sleep(0.05)
    fourth = r.reset(r.acquire("recorder"), seed=2)["episode"]
    r.close()
    assert served.stop() == 0  # shutdown files the fourth, which never stepped

    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == sorted(f"episode_{served.boot}_{ep:015d}.npz" for ep in (first, second, third, fourth))

    done = load(tmp_path / f"episode_{served.boot}_{first:015d}.npz")
    assert set(done) == {
        "obs.image",
        "obs.vec",
        "action",
        "reward",
        "terminated",
        "truncated",
        "is_success",
        "info_json",
        "meta_json",
    }
    assert done["obs.image"].shape == (11, 4, 4, 3) and done["obs.image"].dtype == np.uint8
    assert done["obs.vec"].shape == (11, 3) and done["obs.vec"].dtype == np.float32
    assert done["action"].dtype == np.float32 and done["action"].tolist() == np.float32(actions).tolist()
    for t in range(11):
        x, _ = rollout(5, actions[:t])
        np.testing.assert_array_equal(done["obs.image"][t], image(5, t))
        np.testing.assert_array_equal(done["obs.vec"][t], vec(x, t))
    _, rewards = rollout(5, actions)
    assert done["reward"].dtype == np.float64 and done["reward"].tolist() == rewards
    assert done["terminated"].tolist() == [False] * 10
    assert done["truncated"].tolist() == [False] * 9 + [True]
    assert done["is_success"].dtype == bool and done["is_success"].shape == (10,)
    infos = json.loads(done["info_json"].tobytes().decode())
    assert len(infos) == 11 and infos[0] == {"is_success": False, "x": start_x(5).tolist()}
    assert infos[-1]["termination"] == "time_limit" and infos[-1]["x"] == rollout(5, actions)[0].tolist()
    meta = json.loads(done["meta_json"].tobytes().decode())
    assert meta == {
        "env": "py_envs/Mock-v0",
        "boot": served.boot,
        "episode": first,
        "seed": 5,
        "termination": "time_limit",
        "spec_sha256": spec_hash,
        "action_low": [-1.0, -1.0],
        "action_high": [1.0, 1.0],
    }

    cut = load(tmp_path / f"episode_{served.boot}_{second:015d}.npz")
    assert cut["obs.image"].shape == (3, 4, 4, 3) and cut["action"].shape == (2, 2)
    np.testing.assert_array_equal(cut["obs.image"][2], image(6, 2))
    assert cut["terminated"].tolist() == [False, False] and cut["truncated"].tolist() == [False, False]
    meta = json.loads(cut["meta_json"].tobytes().decode())
    assert (meta["episode"], meta["seed"], meta["termination"]) == (second, None, None)

    released = load(tmp_path / f"episode_{served.boot}_{third:015d}.npz")
    assert released["reward"].shape == (1,) and released["obs.vec"].shape == (2, 3)
    never_stepped = load(tmp_path / f"episode_{served.boot}_{fourth:015d}.npz")
    assert never_stepped["action"].shape == (0, 2) and never_stepped["action"].dtype == np.float32
    assert never_stepped["obs.image"].shape == (1, 4, 4, 3) and never_stepped["reward"].shape == (0,)
    np.testing.assert_array_equal(never_stepped["obs.image"][0], image(2, 0))
