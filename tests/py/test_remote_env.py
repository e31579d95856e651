"""RemoteEnv: a served env as a gymnasium.Env, its typed errors, and a server that dies under it."""

from __future__ import annotations

import threading
import time
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from envserver import RemoteEnv, ServerGone
from envserver.errors import EpisodeOver, LeaseHeld, NotFinite
from envserver.wire import protocol
from mock_model import image, rollout, start_x, vec

# What check_env says about any RemoteEnv (no gymnasium registration) or about the Mock's unbounded
# `vec`; anything else it warns about is a finding.
EXPECTED_WARNINGS = ("not having a spec", "minimum value is -infinity", "maximum value is infinity", "symmetric")


def checked(env) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    return [str(w.message) for w in caught if not any(e in str(w.message) for e in EXPECTED_WARNINGS)]


def test_check_env_passes_on_served_pendulum(serve):
    served = serve("Pendulum-v1")
    env = RemoteEnv(served.prefix, connect=[served.endpoint])
    try:
        assert checked(env) == []
        assert env.observation_space.shape == (3,) and env.action_space.shape == (1,)
        assert env.remote_spec.max_episode_steps == 200
        assert env.metadata["render_modes"] == ["rgb_array"] and env.render() is None
    finally:
        env.close()


def test_check_env_passes_on_served_mock_with_rgb_rendering(serve):
    served = serve()
    env = RemoteEnv(served.prefix, connect=[served.endpoint], render_mode="rgb_array")
    try:
        assert checked(env) == []
    finally:
        env.close()


def test_remote_env_gives_the_closed_form_and_typed_errors(serve):
    served = serve()
    env = RemoteEnv(served.prefix, connect=[served.endpoint], client="closed-form", render_mode="rgb_array")
    try:
        obs, info = env.reset(seed=4)
        np.testing.assert_array_equal(obs["image"], image(4, 0))
        assert info["x"].tolist() == start_x(4).tolist()
        actions = [np.array([0.5, -0.5], np.float64)] * 10  # float64 is cast to the float32 box
        for t, a in enumerate(actions, start=1):
            obs, reward, terminated, truncated, info = env.step(a)
            x, rewards = rollout(4, actions[:t])
            np.testing.assert_array_equal(obs["vec"], vec(x, t))
            assert reward == rewards[-1] and terminated is False and truncated is (t == 10)
        assert info["termination"] == "time_limit"
        np.testing.assert_array_equal(env.render(), image(4, 10))
        with pytest.raises(EpisodeOver):
            env.step(actions[0])
        env.reset(seed=1)
        with pytest.raises(NotFinite):
            env.step(np.array([np.nan, 0.0]))
        with pytest.raises(LeaseHeld, match="closed-form"):
            RemoteEnv(served.prefix, connect=[served.endpoint])
        assert env.spec_sha256 == protocol.spec_hash(env.remote_spec) and len(env.spec_sha256) == 64
    finally:
        env.close()
    after = RemoteEnv(served.prefix, connect=[served.endpoint])  # close() released the lease
    assert after.status().holder == after.client
    after.close()


def test_no_server_is_server_gone_not_a_hang():
    started = time.monotonic()
    with pytest.raises(ServerGone, match="no env server is alive"):
        RemoteEnv("rlenv/nobody-here", connect=["tcp/127.0.0.1:9"], wait_s=0.5)
    assert time.monotonic() - started < 3


def test_server_gone_within_two_seconds_of_kill_9_mid_episode(serve):
    served = serve("py_envs/Mock-v0", kwargs={"step_delay_s": 10.0})
    env = RemoteEnv(served.prefix, connect=[served.endpoint])
    try:
        env.reset(seed=0)
        raised = {}

        def pending_step():
            try:
                env.step(np.zeros(2, np.float32))
            except BaseException as exc:
                raised["exc"], raised["at"] = exc, time.monotonic()

        thread = threading.Thread(target=pending_step)
        thread.start()
        time.sleep(0.3)
        served.kill()
        killed = time.monotonic()
        thread.join(timeout=5)
        assert isinstance(raised.get("exc"), ServerGone)
        assert raised["at"] - killed < 2.0
        started = time.monotonic()
        with pytest.raises(ServerGone):
            env.step(np.zeros(2, np.float32))
        assert time.monotonic() - started < 0.1
    finally:
        env.close()
