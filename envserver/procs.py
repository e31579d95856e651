"""Start an `envserver` process and wait for its ready line (used by `bench` and the tests)."""

from __future__ import annotations

import os
import selectors
import socket
import subprocess
import sys
import time


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(
    args: list[str], ready: str = "envserver: ", timeout_s: float = 30.0, wrap: list[str] = (), **popen
) -> subprocess.Popen:
    """`python -m envserver ARGS` (after `wrap`, e.g. `ip netns exec NS`), returned once it printed
    a line starting with `ready`.

    stderr goes where the caller says (inherited by default); a process that exits or stays
    silent past `timeout_s` is killed and reported with its exit code.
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
