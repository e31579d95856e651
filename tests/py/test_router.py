"""Many hosts through Zenoh's router: env servers, the agent and the router each in their own
network namespace on this machine, linked only through the router's host.

Namespaces `env` and `agent` each have one veth link to `router` on their own subnet and no
route to each other, so every query, reply and liveliness token between agent and env crosses
the router (envserver router, Zenoh's router mode). Needs root and iproute2 (`make test` installs
it); set RLENV_NO_NETNS=1 to skip on a machine that cannot create namespaces.
"""

from __future__ import annotations

import csv
import os
import secrets
import subprocess

import pytest

from envserver import launch, zconf

AGENT = os.environ.get("AGENT_BIN", "target/release/agent")
CLIENT = str(zconf.DEFAULT_CONFIG.parent / "client.json5")
pytestmark = pytest.mark.skipif(os.environ.get("RLENV_NO_NETNS") == "1", reason="RLENV_NO_NETNS=1")


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture(scope="module")
def hosts():
    """{name: (namespace, address)} for router (two addresses), env and agent; removed afterwards."""
    tag = secrets.token_hex(2)
    ns = {name: f"rlenv-{tag}-{name}" for name in ("router", "env", "agent")}
    subnet = 10 + int(tag, 16) % 200
    made = []
    try:
        for name in ns.values():
            ip("netns", "add", name)
            made.append(name)
            ip("-n", name, "link", "set", "lo", "up")
        addrs = {}
        for k, side in enumerate(("env", "agent"), start=1):
            here, there = f"rl{tag}{side[0]}0", f"rl{tag}{side[0]}1"
            ip("link", "add", here, "type", "veth", "peer", "name", there)
            ip("link", "set", here, "netns", ns["router"])
            ip("link", "set", there, "netns", ns[side])
            ip("-n", ns["router"], "addr", "add", f"10.{subnet}.{k}.1/24", "dev", here)
            ip("-n", ns[side], "addr", "add", f"10.{subnet}.{k}.2/24", "dev", there)
            ip("-n", ns["router"], "link", "set", here, "up")
            ip("-n", ns[side], "link", "set", there, "up")
            addrs[side] = (f"10.{subnet}.{k}.1", f"10.{subnet}.{k}.2")
    except (subprocess.CalledProcessError, FileNotFoundError) as exc:
        for name in made:
            subprocess.run(["ip", "netns", "del", name], capture_output=True)
        detail = getattr(exc, "stderr", "") or exc
        pytest.fail(f"cannot create network namespaces ({detail}); run as root with iproute2, or RLENV_NO_NETNS=1")
    yield ns, addrs
    for name in made:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


def netns(name: str) -> list[str]:
    return ["ip", "netns", "exec", name]


def run_agent(ns: str, router_ip: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    cmd = [*netns(ns), AGENT, *args, "--zenoh-config", CLIENT, "--connect", f"tcp/{router_ip}:7447"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def test_agent_trains_on_an_env_in_another_namespace_through_the_router(hosts, tmp_path):
    ns, addrs = hosts
    (env_router, env_ip), (agent_router, _) = addrs["env"], addrs["agent"]
    router = launch.start(
        ["router", "--listen", f"tcp/{env_router}:7447", "--listen", f"tcp/{agent_router}:7447"],
        wrap=netns(ns["router"]),
    )
    key = f"rlenv/hosts-{secrets.token_hex(3)}"
    serve = ["serve", "py_envs/Mock-v0", "--key", key, "--zenoh-config", CLIENT, "--connect", f"tcp/{env_router}:7447"]
    server = launch.start(serve, wrap=netns(ns["env"]))
    vec_key = f"{key}-vec"
    vec_serve = [*serve[:3], vec_key, *serve[4:], "--num-envs", "4"]
    vec_server = launch.start(vec_serve, wrap=netns(ns["env"]))
    try:
        # No route between the two hosts except through the router's.
        direct = subprocess.run(
            [*netns(ns["agent"]), "ip", "route", "get", env_ip], capture_output=True, text=True, check=False
        )
        assert direct.returncode != 0, f"the agent's host can reach {env_ip} directly: {direct.stdout}"

        out = tmp_path / "run"
        train = ["train", "--env", key, "--obs-key", "vec", "--episodes", "3", "--iterations", "5", "--batch", "8"]
        done = run_agent(ns["agent"], agent_router, *train, "--out", str(out))
        assert done.returncode == 0, done.stderr
        with open(out / "metrics.csv") as f:
            rows = list(csv.DictReader(f))
        assert [int(r["episode"]) for r in rows] == [0, 1, 2]
        assert int(rows[-1]["env_steps"]) >= 3 * 4, "whole episodes crossed the router (the mock needs ≥ 4 steps)"

        bench = run_agent(ns["agent"], agent_router, "bench", "batch", "--env", vec_key, "--batches", "20", "--json")
        assert bench.returncode == 0, bench.stderr
        assert '"n":4' in bench.stdout, bench.stdout

        # Without the router the env is out of reach.
        launch.stop(router)
        gone = run_agent(ns["agent"], agent_router, "spec", "--env", key, "--connect-timeout", "2", timeout=30)
        assert gone.returncode != 0 and "router (client mode) running" in gone.stderr, gone.stderr
    finally:
        for p in (vec_server, server, router):
            if p.poll() is None:
                p.kill()
            launch.stop(p)
