"""How ENV on the command line becomes an env and a spec (in process, real envs)."""

from __future__ import annotations

import math

import gymnasium
import numpy as np
import pytest

from envserver.server import envload
from envserver.wire import protocol


class _Constrained(gymnasium.Env):
    metadata = {  # noqa: RUF012  (gymnasium's convention)
        "render_modes": [],
        "envserver_timeouts": {"reset_s": 15.0, "step_s": 2.5},
        "envserver_constraints": [
            {"upper": [1, 2], "lower": [-1, -2], "type": "joint_box", "action_integrates": 1, "obs_key": "joints"}
        ],
    }
    observation_space = gymnasium.spaces.Dict({"joints": gymnasium.spaces.Box(-3, 3, (2,))})
    action_space = gymnasium.spaces.Box(-0.1, 0.1, (2,))


def test_module_class_gets_kwargs_and_a_time_limit():
    env = envload.make_env("py_envs.mock:MockEnv", {"act_dim": 3}, max_episode_steps=3)
    assert env.action_space.shape == (3,)
    env.reset(seed=0)
    flags = [env.step(np.zeros(3, np.float32))[3] for _ in range(3)]
    assert flags == [False, False, True]
    spec = envload.build_spec(env, "py_envs.mock:MockEnv", "0" * 32, False, envload.timeouts(env, None, None), 3)
    assert spec.max_episode_steps == 3 and spec.timeouts == protocol.Timeouts(30.0, 10.0)


def test_gymnasium_ids_use_their_registration():
    env = envload.make_env("Pendulum-v1")
    spec = envload.build_spec(env, "Pendulum-v1", "0" * 32, True, envload.timeouts(env, None, 0.5))
    assert spec.max_episode_steps == 200 and spec.clip_actions is True
    assert spec.timeouts == protocol.Timeouts(30.0, 0.5)
    assert spec.reward_range == [-math.inf, math.inf] and spec.render_fps == 30.0


def test_metadata_gives_default_timeouts_and_canonical_constraints():
    env = _Constrained()
    spec = envload.build_spec(env, "x", "0" * 32, False, envload.timeouts(env, None, None))
    assert spec.timeouts == protocol.Timeouts(15.0, 2.5)
    assert envload.timeouts(env, 1.0, None) == protocol.Timeouts(1.0, 2.5)
    assert "envserver_timeouts" not in spec.metadata and spec.metadata == {"render_modes": []}
    wire = spec.to_wire()["constraints"]
    assert wire == [
        {
            "type": "joint_box",
            "obs_key": "joints",
            "lower": [-1.0, -2.0],
            "upper": [1.0, 2.0],
            "action_integrates": True,
        }
    ]
    assert list(wire[0]) == ["type", "obs_key", "lower", "upper", "action_integrates"]


def test_an_ee_box_without_a_hard_envelope_gets_nil_for_it_in_canonical_order():
    from envserver.wire.constraints import canonical

    chain = [{"axis": [0, 0, 1], "type": "revolute", "origin_xyz": [0, 0, 0], "origin_rpy": [0, 0, 0]}]
    box = {"upper": [1, 1, 1], "lower": [0, 0, 0], "type": "ee_box", "obs_key": "q", "chain": chain, "tool": {}}
    wire = canonical(box)
    assert list(wire) == ["type", "obs_key", "chain", "tool", "lower", "upper", "hard_lower", "hard_upper"]
    assert wire["hard_lower"] is None and wire["hard_upper"] is None
    wire = canonical({**box, "hard_upper": [2, 2, 2], "hard_lower": [-1, -1, -1]})
    assert wire["hard_lower"] == [-1.0, -1.0, -1.0] and wire["hard_upper"] == [2.0, 2.0, 2.0]


def test_unknown_envs_fail_to_make():
    with pytest.raises(gymnasium.error.Error):
        envload.make_env("NoSuchEnv-v0")


def test_an_id_whose_namespace_is_a_module_is_registered_by_importing_it(tmp_path, monkeypatch):
    # The server knows no env package by name: a package that registers its ids under its own
    # name is imported when one of them is asked for.
    package = tmp_path / "rlenv_probe_envs"
    package.mkdir()
    (package / "__init__.py").write_text(
        "import gymnasium\n"
        "gymnasium.register('rlenv_probe_envs/Probe-v0', entry_point='gymnasium.envs.classic_control:PendulumEnv')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    env = envload.make_env("rlenv_probe_envs/Probe-v0")
    assert env.observation_space.shape == (3,)
    env.close()
