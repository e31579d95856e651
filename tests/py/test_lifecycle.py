"""Start, shutdown and restart of a server process."""

from __future__ import annotations

import time

import numpy as np
import pytest

from conftest import array, f32, start_server
from envserver import launch
from envserver.client.connection import Connection
from envserver.errors import ProtocolError
from mock_model import image


def test_a_fresh_server_is_idle_and_renders_nothing_yet(serve, raw):
    served = serve()
    r = raw(served)
    assert r.status() == {"boot": served.boot, "holder": None, "episode": None, "t": None, "busy": False}
    assert len(served.boot) == 32 and int(served.boot, 16) >= 0
    assert r.code("render", {"v": 1}) == "not_reset"


def test_sigterm_withdraws_the_alive_token_and_exits_cleanly(serve):
    served = serve()
    watcher = Connection(served.prefix, [served.endpoint])
    try:
        assert not watcher.gone
        served.proc.terminate()
        stopped = time.monotonic()
        while not watcher.gone:
            assert time.monotonic() - stopped < 2.0, "the alive token outlived SIGTERM"
            time.sleep(0.02)
        assert served.proc.wait(timeout=10) == 0
        replies = list(watcher.session.liveliness().get(f"{served.prefix}/alive", timeout=1))
        assert replies == []
    finally:
        watcher.close()


def test_episode_ids_differ_across_restarts_so_old_steps_are_stale(raw):
    port = launch.free_port()
    first = start_server(port=port, prefix="rlenv/test-restart")
    try:
        r = raw(first)
        lease = r.acquire("survivor")
        old = r.reset(lease, seed=0)["episode"]
        r.step(lease, old, 0, f32(0, 0))
        r.close()
    finally:
        assert first.stop() == 0
    second = start_server(port=port, prefix="rlenv/test-restart")
    try:
        assert second.boot != first.boot
        r = raw(second)
        lease = r.acquire("survivor")
        new = r.reset(lease, seed=0)["episode"]
        assert new != old and 1 <= new < 2**48
        with pytest.raises(ProtocolError) as caught:
            r.step(lease, old, 1, f32(0, 0))
        assert caught.value.code == "stale_step"
    finally:
        second.kill()
        launch.stop(second.proc)


def test_an_env_that_cannot_be_made_exits_with_an_error(tmp_path):
    with pytest.raises(RuntimeError, match="did not get ready"):
        start_server("NoSuchEnv-v0")


def test_a_zenoh_config_file_replaces_the_default(serve, raw, tmp_path):
    port = launch.free_port()
    config = tmp_path / "zenoh.json5"
    endpoint = f"tcp/127.0.0.1:{port}"
    config.write_text(
        f"{{ mode: 'peer', listen: {{ endpoints: ['{endpoint}'] }}, scouting: {{ multicast: {{ enabled: false }} }} }}"
    )
    served = start_server("py_envs/Mock-v0", "--zenoh-config", str(config), port=port, listen=False)
    try:
        r = raw(served)  # connects to `endpoint`, which only the file names
        assert r.status()["boot"] == served.boot
    finally:
        served.kill()
        launch.stop(served.proc)


def test_seed_flag_seeds_the_first_unseeded_reset_and_max_steps_truncate(serve, raw):
    served = serve("py_envs/Mock-v0", "--seed", "77", "--max-episode-steps", "2")
    r = raw(served)
    assert r.call("spec", {"v": 1})["max_episode_steps"] == 2
    lease = r.acquire("seeded")
    first = r.reset(lease)
    np.testing.assert_array_equal(array(first["obs"]["image"]), image(77, 0))
    flags = [r.step(lease, first["episode"], t, f32(0, 0))["truncated"] for t in range(2)]
    assert flags == [False, True]
    second = r.reset(lease)  # later nil seeds do not reseed: the Mock counts its episode seed up
    np.testing.assert_array_equal(array(second["obs"]["image"]), image(78, 0))
