"""`envserver bench batch --agent PATH`: the cost of one env step in a batch of N, N = 1, 4, 16, 64;
and `envserver bench fleet --agent PATH`: transitions per second from 1, 2, 4 servers at once.

For each N it serves the Mock with `--num-envs N` (4×4 images, no time limit), measures the size
of a real `step_batch` reply, starts `envserver echo` replying that many bytes, and runs
`agent bench batch` against both: per env step, the batched step, the same steps one query each,
and the bare Zenoh echo of a batch divided by N (what the transport alone costs per env step).
Everything in those columns comes from one run of the agent, interleaved in rounds. Beside them,
in this process right before and right after that run (as many steps each time as the agent
times batches; the median of both), N of the same Mocks stepped in-process by
`gymnasium.vector.SyncVectorEnv`: the floor any served batch is held to (goal at N = 16: the
served batch within 2x of it). `--env-threads` is passed to the server.

`bench fleet` serves 4 Mocks whose step takes `--step-delay` seconds (an env with physics or a
robot behind it: the case where more servers pay), and runs `agent bench fleet`, which steps 1, 2
and 4 of them together and in turn.
"""

from __future__ import annotations

import json
import secrets
import statistics
import subprocess
import time

import gymnasium
import numpy as np

from envserver import launch
from envserver.cliargs import Parser, positive, seconds, sizes_list
from envserver.client.connection import Connection
from envserver.wire import protocol

SIZES = (1, 4, 16, 64)
HEADER = [
    "N",
    "batch µs/step",
    "one query each µs/step",
    "echo of a batch / N µs",
    "SyncVectorEnv µs/step",
    "batch / SyncVectorEnv",
    "one-each / batch",
]


def _reply_bytes(prefix: str, endpoint: str, n: int) -> int:
    """Bytes of a real `step_batch` reply over all N instances (then the leases are released)."""
    insts = [Connection(f"{prefix}/{i}", [endpoint]) for i in range(n)]
    batch = Connection(prefix, [endpoint])
    try:
        lease = insts[0].request("acquire", {"v": 1, "client": "sizer"})["lease"]
        steps = []
        for i, c in enumerate(insts):
            c.request("acquire", {"v": 1, "client": "sizer"})
            ep = c.request("reset", {"v": 1, "lease": lease, "rid": secrets.token_hex(4), "seed": i})["episode"]
            action = {"dtype": "float32", "shape": [2], "data": np.zeros(2, np.float32).tobytes()}
            steps.append({"i": i, "episode": ep, "t": 0, "action": action})
        reply = batch.request("step_batch", {"v": 1, "lease": lease, "steps": steps})
        for c in insts:
            c.request("release", {"v": 1, "lease": lease})
        return len(protocol.pack(reply))
    finally:
        for c in [*insts, batch]:
            c.close()


def sync_vector_us(n: int, batches: int) -> list[float]:
    """µs per `SyncVectorEnv.step` of N in-process Mocks made as the server makes them."""
    from envserver.server import envload

    envs = gymnasium.vector.SyncVectorEnv([lambda: envload.make_env("py_envs/Mock-v0", {}, 10**9)] * n)
    try:
        envs.reset(seed=0)
        # One action every step, as the agent's bench sends; zeros never end a Mock episode, so no
        # step is an auto-reset (the agent resets ended instances outside its timing).
        action = np.zeros(envs.action_space.shape, envs.action_space.dtype)
        out = []
        for k in range(batches + batches // 10):
            t0 = time.perf_counter()
            envs.step(action)
            if k >= batches // 10:
                out.append((time.perf_counter() - t0) * 1e6)
        return out
    finally:
        envs.close()


def measure(agent: str, n: int, batches: int, env_threads: str = "auto") -> dict:
    env_ep = f"tcp/127.0.0.1:{launch.free_port()}"
    echo_ep = f"tcp/127.0.0.1:{launch.free_port()}"
    prefix = f"rlbench/vec{n}"
    serve = ["serve", "py_envs/Mock-v0", "--key", prefix, "--listen", env_ep, "--num-envs", str(n)]
    serve += ["--env-threads", env_threads]
    server = launch.start([*serve, "--max-episode-steps", str(10**9)], stderr=subprocess.DEVNULL)
    echo = None
    try:
        size = _reply_bytes(prefix, env_ep, n)
        echo_args = ["echo", "--key", f"{prefix}-echo", "--reply-bytes", str(size), "--listen", echo_ep]
        echo = launch.start(echo_args, stderr=subprocess.DEVNULL)
        cmd = [agent, "bench", "batch", "--env", prefix, "--connect", env_ep, "--echo-key", f"{prefix}-echo"]
        cmd += ["--echo-connect", echo_ep, "--batches", str(batches), "--json"]
        sync = sync_vector_us(n, batches)
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=True).stdout
        sync += sync_vector_us(n, batches)
        lines = [line for line in out.splitlines() if line.strip().startswith("{")]
        if not lines:
            raise RuntimeError(f"{agent} printed no JSON line; its output was:\n{out}")
        result = json.loads(lines[-1])
        result["reply_bytes"] = size
        result["sync_vector_median_us"] = statistics.median(sync)
        return result
    finally:
        if echo is not None:
            launch.stop(echo)
        launch.stop(server)


def row(m: dict) -> list[str]:
    n = m["n"]
    batch, single = m["batch"]["median_us"] / n, m["single"]["median_us"] / n
    echo = m["zenoh_echo"]["median_us"] / n
    sync = m["sync_vector_median_us"] / n
    cells = [f"{batch:.1f}", f"{single:.1f}", f"{echo:.1f}", f"{sync:.1f}", f"{batch / sync:.2f}"]
    return [str(n), *cells, f"{single / batch:.2f}"]


def render(rows: list[list[str]], markdown: bool, header: list[str] = HEADER) -> str:
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---:|" * len(header)]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in [header, *rows])


def main(argv: list[str]) -> int:
    p = Parser(prog="envserver bench batch", description=__doc__.split("\n\n")[0])
    p.add_argument("--agent", required=True, metavar="PATH", help="the Rust agent binary (target/release/agent)")
    p.add_argument("--sizes", type=sizes_list, default=SIZES, metavar="N,N,…", help="batch sizes (1,4,16,64)")
    p.add_argument("--batches", type=positive, default=500, metavar="K", help="timed batches per measurement (500)")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table")
    p.add_argument(
        "--env-threads", choices=("auto", "one", "per-env"), default="auto", help="the server's --env-threads (auto)"
    )
    args = p.parse_args(argv)
    rows = [row(measure(args.agent, n, args.batches, args.env_threads)) for n in args.sizes]
    print(render(rows, args.markdown))
    return 0


FLEET_HEADER = ["servers", "together steps/s", "in turn steps/s", "together vs 1 server"]


def fleet_main(argv: list[str]) -> int:
    p = Parser(prog="envserver bench fleet", description="Transitions/s from 1, 2, 4 servers at once.")
    p.add_argument("--agent", required=True, metavar="PATH", help="the Rust agent binary (target/release/agent)")
    p.add_argument("--step-delay", type=seconds, default=0.002, metavar="S", help="seconds per Mock step (0.002)")
    p.add_argument("--steps", type=positive, default=300, metavar="K", help="timed steps per server per size (300)")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table")
    args = p.parse_args(argv)
    servers, keys, eps = [], [], []
    try:
        for k in range(4):
            ep, key = f"tcp/127.0.0.1:{launch.free_port()}", f"rlbench/fleet{k}"
            serve = ["serve", "py_envs/Mock-v0", "--key", key, "--listen", ep, "--max-episode-steps", str(10**9)]
            serve += ["--env-kwargs", json.dumps({"step_delay_s": args.step_delay})]
            servers.append(launch.start(serve, stderr=subprocess.DEVNULL))
            keys.append(key)
            eps.append(ep)
        cmd = [args.agent, "bench", "fleet", "--envs", ",".join(keys), "--steps", str(args.steps), "--json"]
        for ep in eps:
            cmd += ["--connect", ep]
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=True).stdout
        rows = json.loads([line for line in out.splitlines() if line.startswith("[")][-1])
    finally:
        for proc in servers:
            launch.stop(proc)
    base = rows[0]["together"]
    table = [
        [str(r["servers"]), f"{r['together']:.0f}", f"{r['in_turn']:.0f}", f"{r['together'] / base:.2f}"] for r in rows
    ]
    print(render(table, args.markdown, FLEET_HEADER))
    return 0
