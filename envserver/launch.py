"""Start `python -m envserver ...` as a subprocess, wait until it is ready, and stop it cleanly.

The public way to run a server from another Python program (a demonstration collector, a
benchmark, a test) without reimplementing the ready line and the shutdown:

    from envserver import RemoteEnv, launch

    with launch.start_server("py_envs/Mock-v0", "rlenv/demo", record="demos/") as server:
        env = RemoteEnv(server.prefix, connect=[server.endpoint])
        ...  # reset and step
        env.close()
    # leaving the block stopped the server (SIGTERM: the recorder files the last episode) and
    # raised ServerExitError had it exited with a code other than 0

- `free_port()`: a free TCP port on the loopback interface.
- `start_server(env, prefix, ...) -> ServerProcess`: `serve ENV --key PREFIX` on a fresh loopback
  endpoint (or the one given), returned once it printed its ready line (`envserver: serving
  PREFIX (boot B)`). `ServerProcess.stop()` sends SIGTERM, waits (SIGKILL past the timeout) and
  returns the exit code, raising `ServerExitError` for a code other than 0 unless `check=False`.
- `start(args)` / `stop(proc)`: the same for any subcommand (`echo`, `router`, `serve` with
  arguments built by hand), on a bare `subprocess.Popen`.

A process that exits before its ready line, or stays silent past `timeout_s`, is killed and
reported (`RuntimeError` with its exit code). stderr goes where the caller says (inherited by
default), so a server's own error message shows.
"""

from __future__ import annotations

import json
import os
import selectors
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["ServerExitError", "ServerProcess", "free_port", "start", "start_server", "stop"]


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on `host` right now (the OS picks it)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def start(
    args: list[str], ready: str = "envserver: ", timeout_s: float = 30.0, wrap: list[str] = (), **popen
) -> subprocess.Popen:
    """`python -m envserver ARGS` (after `wrap`, e.g. `ip netns exec NS`), returned once it printed
    a line starting with `ready`; that line is the returned process's `ready_line`.

    `popen` goes to `subprocess.Popen` (`stderr=`, `cwd=`, ...); `env=` adds to this process's
    environment. A process that exits or stays silent past `timeout_s` is killed and reported
    with its exit code.
    """
    env = {**os.environ, "PYTHONUNBUFFERED": "1", **popen.pop("env", {})}
    proc = subprocess.Popen(
        [*wrap, sys.executable, "-m", "envserver", *args], stdout=subprocess.PIPE, text=True, env=env, **popen
    )
    deadline = time.monotonic() + timeout_s
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while time.monotonic() < deadline:
            if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
                break
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith(ready):
                proc.ready_line = line.strip()
                return proc
    proc.kill()
    proc.wait()
    raise RuntimeError(f"envserver {' '.join(args)} did not get ready (exit code {proc.returncode})")


def stop(proc: subprocess.Popen, timeout_s: float = 10.0) -> int:
    """SIGTERM, then SIGKILL if it does not exit in time; the exit code."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if proc.stdout is not None:
        proc.stdout.close()
    return proc.returncode


class ServerExitError(RuntimeError):
    """A server stopped with an exit code other than 0 (its stderr says why)."""

    def __init__(self, prefix: str, code: int):
        how = f"was killed by signal {-code}" if code < 0 else f"exited with code {code}"
        super().__init__(f"the env server at {prefix} {how}; its stderr says why")
        self.prefix = prefix
        self.code = code


@dataclass
class ServerProcess:
    """A running `envserver serve`: what a client needs to reach it, and how to stop it.

    `prefix` and `endpoint` are what `RemoteEnv(prefix, connect=[endpoint])` takes (`endpoint` is
    None when the server's Zenoh configuration chose its endpoints); `boot` is the server's boot
    id, as in its `spec` and its recordings' file names. A `with` block stops the server at its
    end, and checks the exit code when the block itself raised nothing.
    """

    proc: subprocess.Popen
    prefix: str
    endpoint: str | None
    boot: str
    argv: list[str] = field(default_factory=list)

    @property
    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0, check: bool = True) -> int:
        """SIGTERM (the server withdraws its tokens and files the episode it records), SIGKILL past
        `timeout_s`; the exit code. With `check`, a code other than 0 raises `ServerExitError`.
        Stopping a stopped server returns its code again."""
        code = stop(self.proc, timeout_s)
        if check and code != 0:
            raise ServerExitError(self.prefix, code)
        return code

    def kill(self) -> None:
        """SIGKILL at once, as a crash would (no shutdown, nothing filed)."""
        self.proc.kill()
        self.proc.wait()

    def __enter__(self) -> ServerProcess:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop(check=exc_type is None)


def start_server(
    env: str,
    prefix: str,
    *args: str,
    listen: str | bool = True,
    record: str | Path | None = None,
    env_kwargs: dict | None = None,
    timeout_s: float = 30.0,
    wrap: list[str] = (),
    **popen,
) -> ServerProcess:
    """`python -m envserver serve ENV --key PREFIX [ARGS...]`, returned once it is serving.

    `listen`: True listens on a free loopback port (`tcp/127.0.0.1:<free_port()>`), a string on
    that endpoint, False on whatever the Zenoh configuration says (`--zenoh-config` in `args`).
    `record`: `--record DIR`; `env_kwargs`: `--env-kwargs` as JSON. Further flags of `serve`
    (`--seed`, `--num-envs`, timeouts, ...) go in `args`. `timeout_s` bounds the start (making
    the env included); `wrap` and `popen` are as for `start`.
    """
    endpoint = f"tcp/127.0.0.1:{free_port()}" if listen is True else (listen or None)
    argv = ["serve", env, "--key", prefix, *(["--listen", endpoint] if endpoint else []), *args]
    if record is not None:
        argv += ["--record", str(record)]
    if env_kwargs:
        argv += ["--env-kwargs", json.dumps(env_kwargs)]
    proc = start(argv, ready="envserver: serving ", timeout_s=timeout_s, wrap=wrap, **popen)
    boot = proc.ready_line.rsplit("boot ", 1)[1].rstrip(")")
    return ServerProcess(proc, prefix, endpoint, boot, argv)
