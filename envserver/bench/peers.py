"""`envserver bench peers`: our step round trip beside two other ways to step an env in another process.

The same Mock (64×64×3 image, no time limit) behind each, stepped from this process with zero
actions (no episode ends), in interleaved rounds so a shared machine's drift hits each alike:

- ours: `envserver serve` and `RemoteEnv.step` (Zenoh, msgpack);
- dm_env_rpc: DeepMind's env protocol over gRPC (protobuf tensors), served by a small server of
  our own (`python -m envserver.bench.peers dm-env-rpc-server`, the Mock behind dm_env_rpc's
  `Environment` service) and stepped through `dm_env_adaptor.DmEnvAdaptor`, its own client;
- AsyncVectorEnv: `gymnasium.vector.AsyncVectorEnv` with one worker process (a pipe, and the
  observation in shared memory): the floor of stepping an env in another process on one machine.

The last column is ours / that peer (below 1: ours is faster). Goals: ours at least 2x faster than
dm_env_rpc (<= 0.5), and within 1.3x of AsyncVectorEnv (<= 1.3). dm_env_rpc is optional:
`pip install -e '.[bench]'` (dm-env-rpc, grpcio); without it that row says how to install it and
the rest still runs.
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import subprocess
import sys
import time

import numpy as np

from envserver import launch
from envserver.bench.step import ROUNDS, WARMUP, stats, time_calls
from envserver.cliargs import Parser, positive
from envserver.client import RemoteEnv
from envserver.server import envload

IMAGE = (64, 64)
MAKE = ("py_envs/Mock-v0", {"image_shape": list(IMAGE)}, 10**9)
INSTALL = "pip install -e '.[bench]' (dm-env-rpc and grpcio)"
HEADER = ["peer", "step med/p99 µs", "ours / peer"]


class MissingPeer(RuntimeError):
    """A peer's package is not installed; the message says how to install it."""


def _make_env():
    return envload.make_env(*MAKE)


# -- dm_env_rpc ------------------------------------------------------------------------------------


def _dm_env_rpc():
    # gRPC logs at INFO when this process later spawns AsyncVectorEnv's worker; only errors matter here.
    os.environ.setdefault("GRPC_VERBOSITY", "ERROR")
    try:
        import grpc
        from dm_env_rpc.v1 import dm_env_rpc_pb2, dm_env_rpc_pb2_grpc, tensor_utils
    except ImportError as exc:
        raise MissingPeer(f"dm_env_rpc is not installed ({exc}); {INSTALL}") from None
    return grpc, dm_env_rpc_pb2, dm_env_rpc_pb2_grpc, tensor_utils


def _tensor_spec(pb, tensor_utils, name: str, space) -> object:
    return pb.TensorSpec(name=name, shape=list(space.shape), dtype=tensor_utils.np_type_to_data_type(space.dtype))


def serve_dm_env_rpc() -> int:
    """The Mock behind dm_env_rpc's `Environment` service on a free port (printed on stdout)."""
    from concurrent import futures

    from google.rpc import code_pb2, status_pb2

    grpc, pb, pb_grpc, tensor_utils = _dm_env_rpc()
    probe = _make_env()
    obs_space, act_space = probe.observation_space, probe.action_space
    probe.close()
    # Observations in uid order: the image, the vector, then the reward and discount dm_env_rpc
    # expects under those names; one action.
    names = ["image", "vec", "reward", "discount"]
    specs = pb.ActionObservationSpecs()
    specs.actions[1].CopyFrom(_tensor_spec(pb, tensor_utils, "action", act_space))
    for uid, name in enumerate(names, start=1):
        space = obs_space[name] if name in ("image", "vec") else None
        spec = (
            _tensor_spec(pb, tensor_utils, name, space)
            if space is not None
            else pb.TensorSpec(name=name, shape=[], dtype=pb.DataType.DOUBLE)
        )
        specs.observations[uid].CopyFrom(spec)

    class Servicer(pb_grpc.EnvironmentServicer):
        def Process(self, request_iterator, context):
            env, running = None, False
            for request in request_iterator:
                kind = request.WhichOneof("payload")
                response = pb.EnvironmentResponse()
                try:
                    if kind == "create_world":
                        env = _make_env()
                        response.create_world.world_name = "mock"
                    elif kind == "join_world":
                        response.join_world.specs.CopyFrom(specs)
                    elif kind == "reset":
                        running = False
                        response.reset.specs.CopyFrom(specs)
                    elif kind == "step":
                        running = self._step(request.step, response.step, env, running)
                    elif kind in ("leave_world", "destroy_world", "reset_world"):
                        getattr(response, kind).SetInParent()
                        if kind == "destroy_world" and env is not None:
                            env.close()
                            env = None
                    else:
                        raise ValueError(f"{kind} is not served")
                except Exception as exc:
                    response.error.CopyFrom(status_pb2.Status(code=code_pb2.INTERNAL, message=str(exc)))
                yield response

        @staticmethod
        def _step(req, out, env, running: bool) -> bool:
            if not running:  # dm_env's first step of an episode: the reset observation
                obs, _ = env.reset()
                reward, state = 0.0, pb.EnvironmentStateType.RUNNING
            else:
                action = tensor_utils.unpack_tensor(req.actions[1])
                obs, reward, terminated, truncated, _ = env.step(action)
                state = pb.EnvironmentStateType.RUNNING
                if terminated or truncated:
                    state = pb.EnvironmentStateType.TERMINATED if terminated else pb.EnvironmentStateType.INTERRUPTED
            values = {1: obs["image"], 2: obs["vec"], 3: np.float64(reward), 4: np.float64(1.0)}
            for uid in req.requested_observations:
                out.observations[uid].CopyFrom(tensor_utils.pack_tensor(values[uid]))
            out.state = state
            return state == pb.EnvironmentStateType.RUNNING

    server = grpc.server(futures.ThreadPoolExecutor(max_workers=2))
    pb_grpc.add_EnvironmentServicer_to_server(Servicer(), server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    print(f"dm_env_rpc: serving on 127.0.0.1:{port}", flush=True)
    server.wait_for_termination()
    return 0


class _DmEnvRpcClient:
    def __init__(self):
        grpc, _, _, _ = _dm_env_rpc()
        from dm_env_rpc.v1 import connection, dm_env_adaptor

        cmd = [sys.executable, "-m", "envserver.bench.peers", "dm-env-rpc-server"]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        line = self.proc.stdout.readline()
        if not line.startswith("dm_env_rpc: serving on "):
            self.close()
            raise RuntimeError(f"the dm_env_rpc server did not start (printed {line!r})")
        self.channel = grpc.insecure_channel(line.rsplit(" ", 1)[1].strip())
        grpc.channel_ready_future(self.channel).result(timeout=30)
        self.conn = connection.Connection(self.channel)
        self.env, _ = dm_env_adaptor.create_and_join_world(self.conn, {}, {})
        self.env.reset()
        self.action = {"action": np.zeros(2, np.float32)}

    def __call__(self) -> None:
        self.env.step(self.action)

    def close(self) -> None:
        for step in (lambda: self.env.close(), lambda: self.conn.close(), lambda: self.channel.close()):
            with contextlib.suppress(Exception):  # tearing down a peer that half started
                step()
        self.proc.terminate()
        self.proc.wait(timeout=10)


# -- AsyncVectorEnv and ours -----------------------------------------------------------------------


class _AsyncVectorClient:
    def __init__(self):
        import gymnasium

        # spawn: this process already runs Zenoh's and gRPC's threads, which a fork would not carry.
        self.envs = gymnasium.vector.AsyncVectorEnv([_make_env], context="spawn")
        self.envs.reset(seed=0)
        self.action = np.zeros(self.envs.action_space.shape, self.envs.action_space.dtype)

    def __call__(self) -> None:
        self.envs.step(self.action)

    def close(self) -> None:
        self.envs.close()


class _Ours:
    def __init__(self):
        self.endpoint = f"tcp/127.0.0.1:{launch.free_port()}"
        serve = ["serve", MAKE[0], "--key", "rlbench/peers", "--listen", self.endpoint]
        serve += ["--env-kwargs", json.dumps(MAKE[1]), "--max-episode-steps", str(MAKE[2])]
        self.proc = launch.start(serve, stderr=subprocess.DEVNULL)
        try:
            self.env = RemoteEnv("rlbench/peers", connect=[self.endpoint])
        except BaseException:
            launch.stop(self.proc)
            raise
        self.env.reset(seed=0)
        self.action = np.zeros(self.env.action_space.shape, self.env.action_space.dtype)

    def __call__(self) -> None:
        self.env.step(self.action)

    def close(self) -> None:
        self.env.close()
        launch.stop(self.proc)


PEERS = (
    ("ours (envserver, Zenoh)", _Ours),
    ("dm_env_rpc (gRPC)", _DmEnvRpcClient),
    ("AsyncVectorEnv", _AsyncVectorClient),
)


def measure(steps: int) -> dict[str, dict | str]:
    """Each peer's step round trip (or why it could not run), measured in interleaved rounds."""
    runs, results = {}, {}
    try:
        for name, make in PEERS:
            try:
                runs[name] = make()
            except MissingPeer as exc:
                results[name] = str(exc)
        gc.collect()
        gc.freeze()  # start-up objects: no full collection walks them mid-measurement
        samples = {name: [] for name in runs}
        for fn in runs.values():
            time_calls(fn, WARMUP)
        per_round = max(1, steps // ROUNDS)
        for _ in range(ROUNDS):
            for name, fn in runs.items():
                samples[name] += time_calls(fn, per_round)
        results.update({name: stats(s) for name, s in samples.items()})
    finally:
        for run in runs.values():
            run.close()
    return {name: results[name] for name, _ in PEERS}


def rows(results: dict[str, dict | str]) -> list[list[str]]:
    ours = results[PEERS[0][0]]
    out = []
    for name, r in results.items():
        if isinstance(r, str):
            out.append([name, r, "–"])
        else:
            out.append([name, f"{r['median_us']:.0f} / {r['p99_us']:.0f}", f"{ours['median_us'] / r['median_us']:.2f}"])
    return out


def main(argv: list[str]) -> int:
    if argv[:1] == ["dm-env-rpc-server"]:
        return serve_dm_env_rpc()
    from envserver.bench.batch import render

    p = Parser(prog="envserver bench peers", description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=positive, default=2000, metavar="N", help="timed steps per peer (2000)")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table")
    args = p.parse_args(argv)
    start = time.monotonic()
    table = rows(measure(args.steps))
    print(render(table, args.markdown, HEADER))
    print(f"({len(table)} peers, {args.steps} steps each, {time.monotonic() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
