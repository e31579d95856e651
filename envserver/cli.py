"""`python -m envserver serve | echo | bench`: the command line."""

from __future__ import annotations

import argparse
import json
import math
import sys

from envserver import protocol, zconf


def _json_map(text: str) -> dict:
    value = json.loads(text)
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError("must be a JSON object, like '{\"image_shape\": [64, 64]}'")
    return value


def seconds(text: str) -> float:
    """A duration flag: finite and >= 0, as PROTOCOL.md §4 and §7 require of timeouts and ttl_s."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"{text} s: give a finite number of seconds >= 0")
    return value


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: give at least 1")
    return value


def _add_zenoh(p: argparse.ArgumentParser, listen_help: str) -> None:
    p.add_argument("--listen", action="append", metavar="EP", help=listen_help)
    p.add_argument("--connect", action="append", metavar="EP", help="Zenoh endpoint(s) to connect to (repeatable)")
    p.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help=f"Zenoh config file replacing the default {zconf.DEFAULT_CONFIG.name}; --listen/--connect still override",
    )


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="envserver", description="Serve gymnasium envs over Zenoh (rlenv protocol v1).")
    sub = top.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="serve one env under a key prefix", description="Serve one env over Zenoh.")
    s.add_argument("env", metavar="ENV", help="a Gymnasium id (Pendulum-v1, py_envs/Mock-v0) or module:Class")
    s.add_argument("--key", required=True, metavar="PREFIX", help="key prefix to serve under, like rlenv/pendulum")
    _add_zenoh(s, f"Zenoh endpoint(s) to listen on (repeatable; default {zconf.DEFAULT_ENDPOINT})")
    s.add_argument("--seed", type=int, metavar="S", help="seed of the first reset when its request has no seed")
    s.add_argument("--record", metavar="DIR", help="write every episode to DIR/episode_<boot>_<episode>.npz")
    s.add_argument("--env-kwargs", type=_json_map, default={}, metavar="JSON", help="keyword arguments for the env")
    s.add_argument("--max-episode-steps", type=int, metavar="N", help="truncate episodes after N steps")
    s.add_argument("--lease-ttl", type=seconds, default=10.0, metavar="S", help="lease time-to-live in seconds (10)")
    s.add_argument("--reset-timeout", type=seconds, metavar="S", help="bound on one reset (default: env's, else 30 s)")
    s.add_argument("--step-timeout", type=seconds, metavar="S", help="bound on one step (default: env's, else 10 s)")
    s.add_argument("--clip-actions", action="store_true", help="clip out-of-box actions instead of refusing them")
    s.add_argument(
        "--num-envs",
        type=_positive,
        metavar="N",
        help="serve N copies at PREFIX/<i> (i = 0 … N-1) plus PREFIX/step_batch, N steps in one query "
        "(instance i is seeded S + i and records to DIR/<i>)",
    )
    s.add_argument(
        "--env-threads",
        choices=("auto", "one", "per-env"),
        default="auto",
        help="with --num-envs: one thread steps every instance (one; a batch costs one thread hand-off), or each "
        "instance has its own (per-env; instances step in parallel where the env waits outside Python, as a robot "
        "does). auto (default): what the env's metadata['envserver_threads'] asks for, else one",
    )
    s.add_argument(
        "--max-request-bytes",
        type=int,
        default=protocol.DEFAULT_MAX_REQUEST_BYTES,
        metavar="N",
        help="refuse larger requests with bad_request (16 MiB)",
    )

    e = sub.add_parser("echo", help="a bare request/reply server, the benchmark's baseline")
    e.add_argument("--key", default="rlbench/echo", help="Zenoh key to answer on (rlbench/echo)")
    e.add_argument("--reply-bytes", type=int, required=True, metavar="N", help="size of every reply")
    _add_zenoh(e, f"Zenoh endpoint(s) to listen on (repeatable; default {zconf.DEFAULT_ENDPOINT})")
    e.add_argument("--unix", metavar="PATH", help="also answer on this Unix socket (4-byte LE length framing)")

    r = sub.add_parser(
        "router",
        help="a Zenoh router for many hosts",
        description="Run a Zenoh session in router mode (schemas/zenoh/router.json5); env servers and agents on "
        "other hosts connect to it with --zenoh-config schemas/zenoh/client.json5 --connect tcp/<this host>:7447.",
    )
    r.add_argument("--listen", action="append", required=True, metavar="EP", help="endpoint(s) to listen on")
    r.add_argument("--zenoh-config", metavar="FILE", help="a router config replacing router.json5")

    b = sub.add_parser(
        "bench",
        help="measure round trips (`bench step`) or an env's own speed (`bench ENV`, `bench all`)",
        description="`bench step`: protocol round trips beside a bare Zenoh echo and a Unix socket. "
        "`bench ENV` / `bench all`: steps/s and ms per render of an env in-process "
        "(see `python -m envserver bench all --help`).",
    )
    b.add_argument("what", help="`step`, `batch`, `fleet`, `peers` (see `bench batch --help`), an env id, or `all`")
    b.add_argument("--steps", type=int, default=2000, metavar="N", help="round trips per measurement (2000)")
    b.add_argument("--agent", metavar="PATH", help="the Rust agent binary, to measure its client too")
    b.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    return top


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:2] == ["bench", "peers"]:
        from envserver import peerbench

        return peerbench.main(argv[2:])
    if argv[:2] in (["bench", "batch"], ["bench", "fleet"]):
        from envserver import batchbench

        return (batchbench.main if argv[1] == "batch" else batchbench.fleet_main)(argv[2:])
    if len(argv) >= 2 and argv[0] == "bench" and argv[1] != "step" and not argv[1].startswith("-"):
        from envserver import envbench

        return envbench.main(argv[1:])
    args = parser().parse_args(argv)
    if args.command == "serve":
        from envserver.server import ServeOptions, serve

        opts = ServeOptions(
            env=args.env,
            key=args.key,
            listen=args.listen,
            connect=args.connect,
            zenoh_config=args.zenoh_config,
            seed=args.seed,
            record=args.record,
            env_kwargs=args.env_kwargs,
            max_episode_steps=args.max_episode_steps,
            lease_ttl=args.lease_ttl,
            reset_timeout=args.reset_timeout,
            step_timeout=args.step_timeout,
            clip_actions=args.clip_actions,
            max_request_bytes=args.max_request_bytes,
            num_envs=args.num_envs,
            env_threads=args.env_threads,
        )
        return serve(opts)
    if args.command == "echo":
        from envserver.echo import echo

        return echo(args.key, args.reply_bytes, args.listen, args.connect, args.zenoh_config, args.unix)
    if args.command == "router":
        from envserver.router import router

        return router(args.listen, args.zenoh_config)
    from envserver.bench import bench

    return bench(args.steps, args.agent, args.markdown)


if __name__ == "__main__":
    sys.exit(main())
