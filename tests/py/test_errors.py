"""Errors that tell the user what to do: endpoint arguments of RemoteEnv, and every command line
given wrong input, run as real processes, ends with one line on stderr and a non-zero exit code."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from envserver import RemoteEnv, launch
from envserver.errors import BadEndpoint, UsageError, endpoint_list, zenoh_reason

MOCK = "py_envs/Mock-v0"

# -- endpoint arguments --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "value, expected",
    [
        (None, None),
        ("tcp/127.0.0.1:7447", ["tcp/127.0.0.1:7447"]),
        (["tcp/127.0.0.1:7447", "tls/[::1]:7448"], ["tcp/127.0.0.1:7447", "tls/[::1]:7448"]),
        (("udp/host:9",), ["udp/host:9"]),
        ("unixsock-stream//tmp/zenoh.sock", ["unixsock-stream//tmp/zenoh.sock"]),
        ("tcp/127.0.0.1:7447?prio=1#iface=lo", ["tcp/127.0.0.1:7447?prio=1#iface=lo"]),
        ([], []),
    ],
)
def test_endpoint_list_takes_a_string_as_one_endpoint(value, expected):
    assert endpoint_list(value, "connect") == expected


@pytest.mark.parametrize(
    "value, words",
    [
        (7447, ["connect must be", "(type int)", "connect=['tcp/127.0.0.1:7447']"]),
        ({"endpoints": ["tcp/127.0.0.1:7447"]}, ["(type dict)", "like connect="]),
        (["tcp/127.0.0.1:7447", 7448], ["item 1 has type int"]),
        ([None], ["item 0 has type NoneType"]),
        (b"tcp/127.0.0.1:7447", ["(type bytes)"]),
        ("foo", ["'foo' is not an endpoint", "PROTOCOL/ADDRESS"]),
        ("tcp/127.0.0.1:notaport", ["port 'notaport'", "0 to 65535"]),
        ("tcp/127.0.0.1", ["has no port"]),
        ("tcp/h:70000", ["port '70000'"]),
        ("bogus/1.2.3.4:5", ["no protocol 'bogus'", "tcp"]),
    ],
)
def test_endpoint_list_refuses_what_is_no_endpoint_with_an_example(value, words):
    with pytest.raises(BadEndpoint) as raised:
        endpoint_list(value, "connect")
    assert isinstance(raised.value, (TypeError, ValueError)) and isinstance(raised.value, UsageError)
    for word in words:
        assert word in str(raised.value)
    assert "tcp/127.0.0.1:7447" in str(raised.value)


def test_zenoh_reason_drops_rust_source_paths():
    error = (
        'Json5Err(Message { msg: "Endpoints must be of the form <protocol>/<address>: foo at '
        '/root/.cargo/x/endpoint.rs:615.", location: None }) at /root/.cargo/x/config.rs:86.'
    )
    assert zenoh_reason(RuntimeError(error)) == "Endpoints must be of the form <protocol>/<address>: foo"
    caret = " --> 1:1\n  |\n1 | { oops\n  | ^---\n  |\n  = expected array at /x/lib.rs:1486."
    assert zenoh_reason(RuntimeError(caret)) == "line 1, column 1: expected array"


def test_remote_env_connects_given_one_endpoint_as_a_string(serve):
    served = serve()
    env = RemoteEnv(served.prefix, connect=served.endpoint)
    try:
        obs, _ = env.reset(seed=3)
        assert obs["vec"].shape == (3,)
        obs, reward, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
        assert obs["vec"].shape == (3,) and np.isfinite(reward) and not terminated and not truncated
    finally:
        env.close()


@pytest.mark.parametrize("connect", [7447, {"tcp/127.0.0.1:7447": 1}, ["tcp/127.0.0.1:7447", 7448], "tcp/h:port"])
def test_remote_env_refuses_other_endpoint_types_at_once(connect):
    started = time.monotonic()
    with pytest.raises(BadEndpoint, match=r"like connect=|write tcp/HOST:PORT"):
        RemoteEnv("rlenv/nobody-here", connect=connect, wait_s=5.0)
    assert time.monotonic() - started < 1.0  # refused before a session opens, not after wait_s


# -- the Python command line ---------------------------------------------------------------------


def envserver(*argv: str, timeout: float = 60.0) -> tuple[int, str]:
    done = subprocess.run([sys.executable, "-m", "envserver", *argv], capture_output=True, text=True, timeout=timeout)
    return done.returncode, done.stderr


def assert_one_clear_line(code: int, stderr: str, *words: str) -> None:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert code != 0, stderr
    assert "Traceback" not in stderr and len(lines) == 1, stderr
    for word in words:
        assert word in lines[0], lines[0]


def listen() -> list[str]:
    return ["--listen", f"tcp/127.0.0.1:{launch.free_port()}"]


CASES = {
    "no ENV": (["serve", "--key", "rlenv/x"], ["required: ENV", "--help"]),
    "unregistered id": (["serve", "NoSuchEnv-v0", "--key", "rlenv/x"], ["NoSuchEnv", "module:Class"]),
    "unknown version": (["serve", "Pendulum-v9", "--key", "rlenv/x"], ["`v1`"]),
    "dm_control without shimmy": (
        ["serve", "dm_control/reacher-easy-v0", "--key", "rlenv/x"],
        ["shimmy", "shimmy:dm_control/reacher-easy-v0"],
    ),
    "ALE without ale_py": (["serve", "ALE/Pong-v5", "--key", "rlenv/x"], ["ale_py:ALE/Pong-v5"]),
    "module missing": (["serve", "nosuchmod:Env", "--key", "rlenv/x"], ["no module named 'nosuchmod'"]),
    "attribute missing": (
        ["serve", "py_envs.mock:NoSuch", "--key", "rlenv/x"],
        ["py_envs.mock has no callable NoSuch"],
    ),
    "namespace typo": (["serve", "py_env/Mock-v0", "--key", "rlenv/x"], ["py_envs"]),
    "port not a number": (["serve", MOCK, "--key", "rlenv/x", "--listen", "tcp/127.0.0.1:notaport"], ["'notaport'"]),
    "endpoint without protocol": (["serve", MOCK, "--key", "rlenv/x", "--listen", "foo"], ["'foo'", "PROTOCOL"]),
    "connect endpoint": (["serve", MOCK, "--key", "rlenv/x", "--connect", "foo"], ["--connect 'foo'"]),
    "unknown protocol": (["serve", MOCK, "--key", "rlenv/x", "--listen", "bogus/1.2.3.4:5"], ["'bogus'"]),
    "address of another host": (
        ["serve", MOCK, "--key", "rlenv/x", "--listen", "tcp/192.0.2.1:7447"],
        ["not an address of this host"],
    ),
    "env kwargs not JSON": (["serve", MOCK, "--key", "rlenv/x", "--env-kwargs", "{bad"], ["not JSON", "column 2"]),
    "env kwargs not an object": (["serve", MOCK, "--key", "rlenv/x", "--env-kwargs", "[1]"], ["JSON object"]),
    "record under a file": (["serve", MOCK, "--key", "rlenv/x", "--record", "/etc/hostname/rec"], ["is a file"]),
    "zenoh config missing": (["serve", MOCK, "--key", "rlenv/x", "--zenoh-config", "/nonexistent.json5"], ["no such"]),
    "key with a wildcard": (["serve", MOCK, "--key", "rlenv/*"], ["wildcards"]),
    "key with an empty chunk": (["serve", MOCK, "--key", "rlenv//x"], ["empty chunks"]),
    "max episode steps 0": (["serve", MOCK, "--key", "rlenv/x", "--max-episode-steps", "0"], ["at least 1"]),
    "negative seed": (["serve", MOCK, "--key", "rlenv/x", "--seed", "-1"], ["--seed", "0 or more"]),
    "num envs 0": (["serve", MOCK, "--key", "rlenv/x", "--num-envs", "0"], ["at least 1"]),
    "echo reply bytes": (["echo", "--reply-bytes", "-1"], ["0 or more"]),
    "echo listen": (["echo", "--reply-bytes", "8", "--listen", "foo"], ["'foo'"]),
    "echo unix dir missing": (["echo", "--reply-bytes", "8", "--unix", "/nonexistent/d/s.sock"], ["not a directory"]),
    "router without listen": (["router"], ["--listen"]),
    "router port": (["router", "--listen", "tcp/127.0.0.1:notaport"], ["'notaport'"]),
    "router config missing": (["router", "--listen", "tcp/127.0.0.1:0", "--zenoh-config", "/nonexistent"], ["no such"]),
    "bench agent missing": (["bench", "step", "--agent", "/nonexistent/agent"], ["make build-agent"]),
    "bench batch agent missing": (["bench", "batch", "--agent=/nonexistent/agent"], ["make build-agent"]),
    "bench unregistered env": (["bench", "NoSuchEnv-v0"], ["NoSuchEnv"]),
    "bench steps 0": (["bench", "step", "--steps", "0"], ["at least 1"]),
    "bench batch sizes": (["bench", "batch", "--agent", sys.executable, "--sizes", "4,a"], ["'a'", "whole number"]),
    "bench peers steps": (["bench", "peers", "--steps", "x"], ["'x'", "bench peers --help"]),
    "bench env kwargs": (["bench", "Pendulum-v1", "--env-kwargs", "{bad"], ["not JSON"]),
    "bench fleet steps": (["bench", "fleet", "--agent", sys.executable, "--steps", "0"], ["at least 1"]),
    "unknown command": (["nosuch"], ["invalid choice"]),
}


@pytest.mark.parametrize("case", CASES)
def test_command_line_mistakes_end_in_one_line(case):
    argv, words = CASES[case]
    assert_one_clear_line(*envserver(*argv), *words)


@pytest.mark.parametrize("config", ["{ this is not json5 ", '{ mode: "peer", nosuchkey: 3 }'])
def test_a_bad_zenoh_config_is_one_line_with_the_cause(tmp_path, config):
    path = tmp_path / "bad.json5"
    path.write_text(config)
    code, stderr = envserver("serve", MOCK, "--key", "rlenv/x", "--zenoh-config", str(path))
    assert_one_clear_line(code, stderr, str(path), "not a Zenoh config")
    assert ".rs:" not in stderr


@pytest.mark.parametrize("env", [MOCK, "py_envs.mock:MockEnv"])
def test_env_kwargs_that_do_not_fit_end_in_one_line(env):
    # Found on the server's env thread: one logged line, no traceback.
    code, stderr = envserver("serve", env, "--key", "rlenv/x", *listen(), "--env-kwargs", '{"nosuch": 1}')
    assert code == 2
    assert_one_clear_line(code, stderr, "unexpected keyword argument 'nosuch'", "image_shape")


@pytest.mark.parametrize("command", [["serve", MOCK, "--key", "rlenv/y"], ["echo", "--reply-bytes", "8"], ["router"]])
def test_a_port_in_use_says_so(serve, command):
    served = serve()
    code, stderr = envserver(*command, "--listen", served.endpoint)
    port = served.endpoint.rsplit(":", 1)[1]
    assert_one_clear_line(code, stderr, f"port {port} is in use", "--listen")


# -- the Rust agent: the cases whose message is already one clear line ----------------------------

AGENT = os.environ.get("AGENT_BIN")
needs_agent = pytest.mark.skipif(AGENT is None, reason="set AGENT_BIN to the agent binary")


def agent(*argv: str) -> tuple[int, str]:
    done = subprocess.run([AGENT, *argv], capture_output=True, text=True, timeout=60)
    return done.returncode, done.stderr


@needs_agent
def test_agent_without_a_server_names_the_key_and_the_command_to_start_one():
    code, stderr = agent("spec", "--env", "rlenv/nobody-here", "--connect-timeout", "1")
    assert_one_clear_line(code, stderr, "no env server at rlenv/nobody-here", "envserver serve")


@needs_agent
def test_agent_config_with_an_unknown_key_names_it(tmp_path):
    config = tmp_path / "train.toml"
    config.write_text("horizn = 3\n")
    code, stderr = agent("train", "--config", str(config))
    assert_one_clear_line(code, stderr, "`horizn` is not a flag of `agent train`", "--help")
    code, stderr = agent("train", "--config", str(tmp_path / "missing.toml"))
    assert_one_clear_line(code, stderr, "missing.toml", "No such file")


@needs_agent
def test_agent_experiment_with_an_unknown_train_key_names_it(tmp_path):
    config = tmp_path / "experiment.toml"
    config.write_text(
        f'out = "{tmp_path / "out"}"\nseeds = [0]\nenvs = ["rlenv/x"]\nconnect = ["tcp/127.0.0.1:9"]\n'
        '[train]\nhorizn = 3\n[methods.ou]\nexplore = "ou"\n'
    )
    assert_one_clear_line(*agent("experiment", str(config)), "`horizn` is not a setting of `agent train`")


@needs_agent
@pytest.mark.parametrize("command", ["eval", "diagnose"])
def test_agent_missing_run_directory_asks_whether_it_is_one(tmp_path, command):
    run = tmp_path / "no-run"
    code, stderr = agent(command, "--run", str(run), "--env", "rlenv/nobody-here", "--connect-timeout", "1")
    assert_one_clear_line(code, stderr, f"{run}/run.json", "a run directory of `agent train`")


@needs_agent
def test_agent_empty_demos_and_plot_directories_say_what_belongs_there(tmp_path):
    code, stderr = agent("pretrain", "--demos", str(tmp_path), "--out", str(tmp_path / "nets"))
    assert_one_clear_line(code, stderr, "no .npz in", "--record")
    assert_one_clear_line(*agent("plot", str(tmp_path)), "no runs with episodes", "metrics.csv")


@needs_agent
@pytest.mark.parametrize(
    ("connect", "words"),
    [
        ("foo", ['endpoint "foo" is not PROTOCOL/ADDRESS', "tcp/127.0.0.1:7447"]),
        ("tcp/127.0.0.1:notaport", ['"notaport" is not a port', "tcp/HOST:PORT"]),
        ("bogus/1.2.3.4:5", ['no protocol "bogus"']),
    ],
)
def test_agent_bad_endpoint_is_one_line_at_once(connect, words):
    start = time.monotonic()
    code, stderr = agent("spec", "--env", "rlenv/x", "--connect", connect, "--connect-timeout", "5")
    assert_one_clear_line(code, stderr, *words)
    assert "invalid use of the env" not in stderr
    assert time.monotonic() - start < 3, "refused before waiting for a server"


@needs_agent
def test_agent_wildcard_key_and_malformed_toml_are_one_line(tmp_path):
    assert_one_clear_line(*agent("spec", "--env", "rlenv/*"), 'env key "rlenv/*"', "without wildcards")
    config = tmp_path / "train.toml"
    config.write_text("episodes = 3\nhorizon = \n")
    assert_one_clear_line(*agent("train", "--config", str(config)), "line 2, column 11", "train.toml")
    experiment = tmp_path / "experiment.toml"
    experiment.write_text("outt = 3\n")
    assert_one_clear_line(*agent("experiment", str(experiment)), "line 1, column 1", "unknown field `outt`")


@needs_agent
def test_agent_missing_demos_and_embedding_say_how_to_make_them(serve, tmp_path):
    served = serve(MOCK)
    base = ["train", "--env", served.prefix, "--connect", served.endpoint, "--obs-key", "vec"]
    code, stderr = agent(*base, "--demos", str(tmp_path / "none"), "--out", str(tmp_path / "a"))
    assert code != 0 and f"no directory {tmp_path / 'none'}: record demonstrations" in stderr, stderr
    code, stderr = agent(*base[:-2], "--embedding", str(tmp_path / "none"), "--out", str(tmp_path / "b"))
    assert code != 0 and "no such directory; an embedding comes from `agent pretrain --out DIR`" in stderr, stderr


@needs_agent
def test_agent_run_of_another_env_or_a_damaged_checkpoint_says_what_to_do(serve, tmp_path):
    mock, pendulum = serve(MOCK), serve("Pendulum-v1")
    run = tmp_path / "run"
    flags = ["--obs-key", "vec", "--episodes", "1", "--iterations", "2", "--out", str(run)]
    code, stderr = agent("train", "--env", mock.prefix, "--connect", mock.endpoint, *flags)
    assert code == 0, stderr
    code, stderr = agent("eval", "--env", pendulum.prefix, "--connect", pendulum.endpoint, "--run", str(run))
    assert_one_clear_line(code, stderr, f"the run in {run} was trained on env spec", "point --env at the env")
    nets = run / "checkpoint" / "nets.safetensors"
    nets.write_bytes(nets.read_bytes()[:100])
    code, stderr = agent("eval", "--env", mock.prefix, "--connect", mock.endpoint, "--run", str(run))
    assert_one_clear_line(code, stderr, "nets.safetensors cannot be read", "move its directory away")


def test_the_server_side_config_takes_one_endpoint_as_a_string_too():
    from envserver import zconf

    conf = zconf.make_config(None, "tcp/127.0.0.1:0", "tcp/127.0.0.1:1")
    assert "tcp/127.0.0.1:0" in conf.get_json("listen/endpoints")
    with pytest.raises(BadEndpoint, match="like listen="):
        zconf.make_config(None, 7447)
