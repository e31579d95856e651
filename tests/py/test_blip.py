"""A network blip between agent and env: the Zenoh router between them dies and comes back.

Agent and env server are Zenoh clients of one router on loopback. Killing the router makes each
side see the other's liveliness token vanish, so the server ends the agent's lease and episode
while the server itself lives on (same boot id). `agent train --reconnect` must notice that the
episode is gone although the server is the same one, keep what it received as an interrupted
episode, and go on training once the router is back.
"""

from __future__ import annotations

import csv
import os
import secrets
import subprocess
import time

from envserver import launch, zconf

AGENT = os.environ.get("AGENT_BIN", "target/release/agent")
CLIENT = str(zconf.DEFAULT_CONFIG.parent / "client.json5")


def rows(path) -> list[dict]:
    try:
        with open(path) as f:
            return list(csv.DictReader(f))
    except FileNotFoundError:
        return []


def test_training_goes_on_after_the_router_between_agent_and_env_restarts(tmp_path):
    endpoint = f"tcp/127.0.0.1:{launch.free_port()}"
    router = launch.start(["router", "--listen", endpoint])
    key = f"rlenv/blip-{secrets.token_hex(3)}"
    serve = ["serve", "py_envs/Mock-v0", "--key", key, "--zenoh-config", CLIENT, "--connect", endpoint]
    server = launch.start([*serve, "--env-kwargs", '{"step_delay_s": 0.05}'])
    out = tmp_path / "run"
    train = [AGENT, "train", "--env", key, "--obs-key", "vec", "--episodes", "8", "--iterations", "5"]
    train += ["--batch", "8", "--reconnect", "30", "--zenoh-config", CLIENT, "--connect", endpoint, "--out", str(out)]
    agent = subprocess.Popen(train, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        start = time.monotonic()
        while len(rows(out / "metrics.csv")) < 2:
            assert agent.poll() is None, agent.stderr.read()
            assert time.monotonic() - start < 60, "the run made no progress"
            time.sleep(0.02)
        time.sleep(0.2)  # into the next episode's steps (each 50 ms)
        router.kill()
        launch.stop(router)
        time.sleep(2.5)  # past the 1 s transport lease: both sides see the other's token vanish
        router = launch.start(["router", "--listen", endpoint])
        _, err = agent.communicate(timeout=120)
        assert agent.returncode == 0, err
        assert "back after" in err, err
        got = rows(out / "metrics.csv")
        assert [int(r["episode"]) for r in got] == list(range(8))
        cut = [r for r in got if r["termination"] == "interrupted"]
        assert len(cut) == 1, [r["termination"] for r in got]
        assert server.poll() is None, "the env server lived through the blip"
    finally:
        for p in (agent, server, router):
            if p.poll() is None:
                p.kill()
            p.wait()
