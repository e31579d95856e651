"""`envserver bench step`: what a served step costs over the bare transports it rides on.

For each observation size it starts a Mock server, measures the real step reply's size N, starts
`envserver echo` replying N bytes (Zenoh queryable and Unix socket), and times round trips from
this process: `RemoteEnv.step`, a bare Zenoh get to the echo, and a Unix-socket request/reply,
all sending the same request bytes. The three are measured in interleaved rounds, so drift of a
shared machine (a compiler running next to it) hits each alike. With `--agent`, the Rust client
measures the same three against the same processes. The ratio step / Zenoh echo is the price of
the protocol and the env on top of the transport (goal: <= 1.3 at 12 KB).

The small size uses a 1x1 image: a step reply cannot be much smaller than about 200 bytes, as
its keys, episode id and the Mock's `vec` and `info.x` take that much.
"""

from __future__ import annotations

import gc
import json
import os
import socket
import statistics
import struct
import subprocess
import tempfile
import time

import numpy as np
import zenoh

from envserver import launch, zconf
from envserver.client import RemoteEnv
from envserver.wire import protocol
from envserver.wire.values import Encoded

SIZES = (("small", (1, 1)), ("12 KB", (64, 64)))
ROUNDS = 5
WARMUP = 200
_LEN = struct.Struct("<I")


def stats(samples_us: list[float]) -> dict:
    ordered = sorted(samples_us)
    return {
        "median_us": statistics.median(ordered),
        "p99_us": ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))],
        "n": len(ordered),
    }


def time_calls(fn, n: int) -> list[float]:
    """Seconds of each of `n` calls of `fn`."""
    out = []
    clock = time.perf_counter
    for _ in range(n):
        t0 = clock()
        fn()
        out.append((clock() - t0) * 1e6)
    return out


class _Unix:
    def __init__(self, path: str, request: bytes):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.connect(path)
        self.framed = _LEN.pack(len(request)) + request

    def __call__(self) -> None:
        self.sock.sendall(self.framed)
        need = _LEN.unpack(self._exact(4))[0]
        self._exact(need)

    def _exact(self, n: int) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("unix echo closed the connection")
            buf += chunk
        return bytes(buf)


def _step_request(env: RemoteEnv, action: np.ndarray) -> bytes:
    return protocol.encode(protocol.StepRequest(1, env.lease, env.episode, env.t, Encoded(env.encode_action(action))))


def _reply_size(env: RemoteEnv, action: np.ndarray) -> int:
    """Bytes of a real step reply (then a reset, so the measured steps start a fresh episode)."""
    env.reset(seed=0)
    size = len(protocol.pack(env.conn.request_bytes("step", _step_request(env, action))))
    env.reset(seed=0)
    return size


def _measure_python(env: RemoteEnv, action: np.ndarray, echo_ep: str, unix_path: str, steps: int) -> dict:
    request = _step_request(env, action)
    session = zenoh.open(zconf.make_config(connect=[echo_ep]))
    unix = _Unix(unix_path, request)
    try:
        querier = session.declare_querier("rlbench/echo", timeout=5)

        def zenoh_echo() -> None:
            for reply in querier.get(payload=request):
                reply.ok.payload.to_bytes()

        runs = {"step": lambda: env.step(action), "zenoh_echo": zenoh_echo, "unix_echo": unix}
        gc.freeze()  # this process's start-up objects: no full collection walks them mid-measurement
        samples = {name: [] for name in runs}
        for fn in runs.values():
            time_calls(fn, WARMUP)
        per_round = max(1, steps // ROUNDS)
        for _ in range(ROUNDS):
            for name, fn in runs.items():
                samples[name] += time_calls(fn, per_round)
        return {name: stats(s) for name, s in samples.items()}
    finally:
        unix.sock.close()
        session.close()


def _measure_agent(agent: str, prefix: str, env_ep: str, echo_ep: str, unix_path: str, steps: int) -> dict:
    cmd = [agent, "bench", "step", "--env", prefix, "--connect", env_ep, "--echo-key", "rlbench/echo"]
    cmd += ["--echo-connect", echo_ep, "--unix", unix_path, "--steps", str(steps), "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=True).stdout
    lines = [line for line in out.splitlines() if line.strip().startswith("{")]
    if not lines:
        raise RuntimeError(f"{agent} printed no JSON line; its output was:\n{out}")
    return json.loads(lines[-1])


def _row(client: str, size: str, m: dict) -> list[str]:
    def cell(key: str) -> str:
        return f"{m[key]['median_us']:.0f} / {m[key]['p99_us']:.0f}"

    ratio = m["step"]["median_us"] / m["zenoh_echo"]["median_us"]
    return [client, size, cell("step"), cell("zenoh_echo"), cell("unix_echo"), f"{ratio:.2f}"]


HEADER = ["client", "size", "step med/p99 µs", "zenoh echo med/p99 µs", "unix med/p99 µs", "step/zenoh"]


def render(rows: list[list[str]], markdown: bool) -> str:
    if markdown:
        lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
    widths = [max(len(r[i]) for r in [HEADER, *rows]) for i in range(len(HEADER))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in [HEADER, *rows])


def bench(steps: int, agent: str | None, markdown: bool) -> int:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, shape in SIZES:
            rows += _bench_size(label, shape, steps, agent, tmp)
    print(render(rows, markdown))
    return 0


def _bench_size(label: str, shape: tuple[int, int], steps: int, agent: str | None, tmp: str) -> list[list[str]]:
    env_ep = f"tcp/127.0.0.1:{launch.free_port()}"
    echo_ep = f"tcp/127.0.0.1:{launch.free_port()}"
    unix_path = os.path.join(tmp, f"echo-{shape[0]}.sock")
    prefix = "rlbench/mock"
    serve = ["serve", "py_envs/Mock-v0", "--key", prefix, "--listen", env_ep]
    serve += ["--env-kwargs", json.dumps({"image_shape": list(shape)}), "--max-episode-steps", str(10**9)]
    mock = launch.start(serve, stderr=subprocess.DEVNULL)
    echo = None
    rows = []
    try:
        env = RemoteEnv(prefix, connect=[env_ep])
        try:
            action = np.zeros(env.action_space.shape, dtype=env.action_space.dtype)
            size = _reply_size(env, action)
            echo_args = ["echo", "--key", "rlbench/echo", "--reply-bytes", str(size), "--listen", echo_ep]
            echo = launch.start([*echo_args, "--unix", unix_path], stderr=subprocess.DEVNULL)
            rows.append(_row("python", f"{label} ({size} B)", _measure_python(env, action, echo_ep, unix_path, steps)))
        finally:
            env.close()  # the agent needs the lease
        if agent:
            measured = _measure_agent(agent, prefix, env_ep, echo_ep, unix_path, steps)
            rows.append(_row("rust", f"{label} ({size} B)", measured))
    finally:
        if echo is not None:
            launch.stop(echo)
        launch.stop(mock)
    return rows
