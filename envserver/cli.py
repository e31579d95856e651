"""`python -m envserver serve | echo | router | bench | export | import`: the command line."""

from __future__ import annotations

import argparse
import errno
import logging
import os
import socket
import sys
from pathlib import Path

import zenoh

from envserver import errors, zconf
from envserver.cliargs import Parser, count, json_map, positive, seconds, seed
from envserver.errors import UsageError
from envserver.wire import protocol


def _add_zenoh(p: argparse.ArgumentParser, listen_help: str) -> None:
    p.add_argument("--listen", action="append", metavar="EP", help=listen_help)
    p.add_argument("--connect", action="append", metavar="EP", help="Zenoh endpoint(s) to connect to (repeatable)")
    p.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help=f"Zenoh config file replacing the default {zconf.DEFAULT_CONFIG.name}; --listen/--connect still override",
    )


def parser() -> argparse.ArgumentParser:
    top = Parser(
        prog="envserver",
        description="Serve gymnasium envs over Zenoh (rlenv protocol v1).",
        epilog="`envserver export DIR --minari ID` and `envserver import ID --out DIR` convert recordings to and "
        "from Minari datasets (see `envserver export --help`, `envserver import --help`).",
    )
    sub = top.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="serve one env under a key prefix", description="Serve one env over Zenoh.")
    s.add_argument("env", metavar="ENV", help="a Gymnasium id (Pendulum-v1, py_envs/Mock-v0) or module:Class")
    s.add_argument("--key", required=True, metavar="PREFIX", help="key prefix to serve under, like rlenv/pendulum")
    _add_zenoh(s, f"Zenoh endpoint(s) to listen on (repeatable; default {zconf.DEFAULT_ENDPOINT})")
    s.add_argument("--seed", type=seed, metavar="S", help="seed of the first reset when its request has no seed")
    s.add_argument("--record", metavar="DIR", help="write every episode to DIR/episode_<boot>_<episode>.npz")
    s.add_argument("--env-kwargs", type=json_map, default={}, metavar="JSON", help="keyword arguments for the env")
    s.add_argument("--max-episode-steps", type=positive, metavar="N", help="truncate episodes after N steps")
    s.add_argument("--lease-ttl", type=seconds, default=10.0, metavar="S", help="lease time-to-live in seconds (10)")
    s.add_argument("--reset-timeout", type=seconds, metavar="S", help="bound on one reset (default: env's, else 30 s)")
    s.add_argument("--step-timeout", type=seconds, metavar="S", help="bound on one step (default: env's, else 10 s)")
    s.add_argument("--clip-actions", action="store_true", help="clip out-of-box actions instead of refusing them")
    s.add_argument(
        "--num-envs",
        type=positive,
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
        type=positive,
        default=protocol.DEFAULT_MAX_REQUEST_BYTES,
        metavar="N",
        help="refuse larger requests with bad_request (16 MiB)",
    )

    e = sub.add_parser("echo", help="a bare request/reply server, the benchmark's baseline")
    e.add_argument("--key", default="rlbench/echo", help="Zenoh key to answer on (rlbench/echo)")
    e.add_argument("--reply-bytes", type=count, required=True, metavar="N", help="size of every reply")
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
    b.add_argument("--steps", type=positive, default=2000, metavar="N", help="round trips per measurement (2000)")
    b.add_argument("--agent", metavar="PATH", help="the Rust agent binary, to measure its client too")
    b.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    return top


BENCH_COMMANDS = ("step", "batch", "fleet", "peers", "all")


def _check_serving(args: argparse.Namespace) -> None:
    """Refuses, before a session opens or an env is made, what would otherwise end as a traceback or
    as a Zenoh message about Rust source lines."""
    listen = errors.endpoint_list(args.listen, "--listen")
    connect = errors.endpoint_list(getattr(args, "connect", None), "--connect")  # a router only listens
    config = args.zenoh_config
    if config is not None and not Path(config).is_file():
        raise UsageError(f"--zenoh-config {config}: no such file (schemas/zenoh/ holds the project's configs)")
    if args.command == "router":
        from envserver.server.router import ROUTER_CONFIG

        config = config or ROUTER_CONFIG
    try:
        zconf.make_config(config)
    except zenoh.ZError as exc:
        raise UsageError(f"--zenoh-config {config}: not a Zenoh config: {errors.zenoh_reason(exc)}") from None
    try:
        zconf.make_config(config, listen, connect)
    except zenoh.ZError as exc:
        raise UsageError(f"--listen/--connect: {errors.zenoh_reason(exc)}") from None
    if args.command != "router":
        _check_key(args.key, prefix=args.command == "serve")
    if args.command == "serve":
        from envserver.server import envload

        envload.check_name(args.env)
        if args.record is not None:
            _check_record(args.record)
    if args.command == "echo" and args.unix is not None:
        _check_unix(args.unix)
    if listen is None and config is None:
        listen = [zconf.DEFAULT_ENDPOINT]  # what serve and echo listen on then
    for endpoint in listen or []:
        _check_free(endpoint, "--listen" if args.listen else "the default --listen")


def _check_key(key: str, prefix: bool) -> None:
    try:
        if prefix:  # a served prefix has more rules than a key expression; echo needs only the latter
            from envserver.server.serve import check_prefix

            check_prefix(key)
        else:
            zenoh.KeyExpr(key)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    except zenoh.ZError as exc:
        raise UsageError(f"--key {key!r}: {errors.zenoh_reason(exc)}; write chunks like rlenv/pendulum") from None


def _check_record(directory: str) -> None:
    # The recorder creates DIR and its parents on the env thread, where a failure is a traceback.
    existing = next(p for p in (Path(directory), *Path(directory).parents) if p.exists())
    if not existing.is_dir():
        raise UsageError(f"--record {directory}: {existing} is a file, not a directory; give a directory to record in")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"--record {directory}: {existing} is not writable for this user; give one you can write")


def _check_unix(path: str) -> None:
    parent = Path(path).parent
    if not parent.is_dir():
        raise UsageError(f"--unix {path}: {parent} is not a directory; create it or give a path in an existing one")
    if len(os.fsencode(path)) > 107:  # sun_path holds 108 bytes with its terminating NUL
        raise UsageError(f"--unix {path}: longer than the 107 bytes of a Unix socket path; give a shorter one")


def _check_free(endpoint: str, what: str) -> None:
    """Raises UsageError when a tcp endpoint cannot be listened on (in use, not this host's address)."""
    protocol_, _, address = endpoint.split("#", 1)[0].split("?", 1)[0].partition("/")
    host, _, port = address.rpartition(":")
    if protocol_ != "tcp" or int(port) == 0:
        return
    try:
        family, kind, proto, _, sockaddr = socket.getaddrinfo(host.strip("[]"), int(port), type=socket.SOCK_STREAM)[0]
    except socket.gaierror as exc:
        raise UsageError(f"{what} {endpoint}: cannot resolve {host} ({exc.strerror})") from None
    with socket.socket(family, kind, proto) as probe:
        # As Zenoh's own listener does, so that a port left in TIME_WAIT counts as free: a probe that
        # passes where Zenoh then fails leaves the message to Zenoh, never the other way round.
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(sockaddr)
        except OSError as exc:
            reasons = {
                errno.EADDRINUSE: f"port {port} is in use (another envserver?); stop it or give another --listen port",
                errno.EADDRNOTAVAIL: f"{host} is not an address of this host; listen on one of its own, like "
                f"tcp/127.0.0.1:{port} or tcp/0.0.0.0:{port}",
                errno.EACCES: f"port {port} needs privileges; choose one above 1023",
            }
            raise UsageError(f"{what} {endpoint}: {reasons.get(exc.errno, exc.strerror)}") from None


def _check_bench(argv: list[str]) -> None:
    if argv and argv[0] not in BENCH_COMMANDS and not argv[0].startswith("-"):
        from envserver.server import envload

        envload.check_name(argv[0])  # `bench ENV` makes it with gymnasium.make, failing in a traceback
    agents = [argv[i + 1] for i, arg in enumerate(argv[:-1]) if arg == "--agent"]
    for path in agents + [arg.partition("=")[2] for arg in argv if arg.startswith("--agent=")]:
        if not (os.path.isfile(path) and os.access(path, os.X_OK)):
            raise UsageError(f"--agent {path}: no executable there; `make build-agent` builds target/release/agent")


def _usage_errors_without_traceback(record: logging.LogRecord) -> bool:
    # The server logs an env that failed to start with its traceback; for a UsageError (env kwargs
    # that do not fit, say) the message is the whole story.
    if record.exc_info and isinstance(record.exc_info[1], UsageError):
        record.exc_info = None
    return True


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        return _dispatch(argv)
    except UsageError as exc:
        # One line that says what to change: a traceback would point at our code, not at the mistake.
        print(f"envserver {argv[0]}: error: {exc}", file=sys.stderr)
        return 2


def _dispatch(argv: list[str]) -> int:
    if argv[:1] == ["bench"]:
        _check_bench(argv[1:])
    if argv[:1] in (["export"], ["import"]):  # Minari conversion: its own parser, Minari imported only there
        from envserver import minari_io

        return minari_io.main(argv)
    if argv[:2] == ["bench", "peers"]:
        from envserver.bench import peers

        return peers.main(argv[2:])
    if argv[:2] in (["bench", "batch"], ["bench", "fleet"]):
        from envserver.bench import batch

        return (batch.main if argv[1] == "batch" else batch.fleet_main)(argv[2:])
    if len(argv) >= 2 and argv[0] == "bench" and argv[1] != "step" and not argv[1].startswith("-"):
        from envserver.bench import env

        return env.main(argv[1:])
    args = parser().parse_args(argv)
    if args.command in ("serve", "echo", "router"):
        _check_serving(args)
    if args.command == "serve":
        from envserver.server.serve import ServeOptions, serve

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
        logging.getLogger("envserver").addFilter(_usage_errors_without_traceback)
        return serve(opts)
    if args.command == "echo":
        from envserver.bench.echo import echo

        return echo(args.key, args.reply_bytes, args.listen, args.connect, args.zenoh_config, args.unix)
    if args.command == "router":
        from envserver.server.router import router

        return router(args.listen, args.zenoh_config)
    from envserver.bench.step import bench

    return bench(args.steps, args.agent, args.markdown)


if __name__ == "__main__":
    sys.exit(main())
