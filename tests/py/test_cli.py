"""The command line: every flag explained, the echo baseline, and the benchmark table."""

from __future__ import annotations

import re
import socket
import struct
import subprocess
import sys

import pytest
import zenoh

from envserver import cli, launch, zconf


def test_every_flag_has_a_help_text():
    top = cli.parser()
    commands = next(a for a in top._actions if a.dest == "command").choices
    assert set(commands) == {"serve", "echo", "bench", "router"}
    for name, sub in commands.items():
        for action in sub._actions:
            assert action.help, f"{name} {action.option_strings or action.dest} has no help"
    serve_flags = {s for a in commands["serve"]._actions for s in a.option_strings}
    assert serve_flags >= {
        "--key",
        "--listen",
        "--connect",
        "--zenoh-config",
        "--seed",
        "--record",
        "--env-kwargs",
        "--max-episode-steps",
        "--lease-ttl",
        "--reset-timeout",
        "--step-timeout",
        "--clip-actions",
        "--max-request-bytes",
        "--num-envs",
    }
    router_flags = {s for a in commands["router"]._actions for s in a.option_strings}
    assert router_flags >= {"--listen", "--zenoh-config"}


@pytest.mark.parametrize("flag", ["--lease-ttl", "--reset-timeout", "--step-timeout"])
@pytest.mark.parametrize("value", ["-1", "nan", "inf", "soon"])
def test_durations_must_be_finite_and_not_negative(flag, value, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.parser().parse_args(["serve", "py_envs/Mock-v0", "--key", "k", flag, value])
    assert exit_.value.code == 2 and "seconds" in capsys.readouterr().err
    assert (
        getattr(
            cli.parser().parse_args(["serve", "py_envs/Mock-v0", "--key", "k", flag, "0"]), flag[2:].replace("-", "_")
        )
        == 0.0
    )


def test_echo_answers_zenoh_and_unix_with_the_prepared_size(tmp_path):
    endpoint = f"tcp/127.0.0.1:{launch.free_port()}"
    path = str(tmp_path / "echo.sock")
    echo = launch.start(
        ["echo", "--key", "rlbench/echo-test", "--reply-bytes", "1234", "--listen", endpoint, "--unix", path]
    )
    session = zenoh.open(zconf.make_config(connect=[endpoint]))
    try:
        replies = []
        for _ in range(50):  # the route may need a moment after connecting
            replies = [r.ok.payload.to_bytes() for r in session.get("rlbench/echo-test", payload=b"ping", timeout=5)]
            if replies:
                break
        assert [len(r) for r in replies] == [1234]
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.connect(path)
            for request in (b"abc", b"x" * 5000):
                sock.sendall(struct.pack("<I", len(request)) + request)
                head = sock.recv(4, socket.MSG_WAITALL)
                body = sock.recv(1234, socket.MSG_WAITALL)
                assert struct.unpack("<I", head)[0] == 1234 and body == replies[0]
    finally:
        session.close()
        assert launch.stop(echo) == 0


def test_bench_prints_a_row_per_size(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "envserver", "bench", "step", "--steps", "100", "--markdown"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert lines[0].startswith("| client | size | step med/p99") and len(lines) == 4
    for line, label in zip(lines[2:], ("small", "12 KB"), strict=True):
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[0] == "python" and cells[1].startswith(label)
        size = int(re.search(r"\((\d+) B\)", cells[1]).group(1))
        assert (150 < size < 400) if label == "small" else (12288 < size < 12800)
        medians = [float(c.split(" / ")[0]) for c in cells[2:5]]
        assert all(m > 0 for m in medians)
        assert abs(float(cells[5]) - medians[0] / medians[1]) < 0.01 + 0.01 * medians[0] / medians[1]
