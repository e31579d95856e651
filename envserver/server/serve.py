"""`envserver serve`: one env behind the keys of PROTOCOL.md §1, or N of them (§9), over Zenoh.

Each env is an `Instance` (instance.py: its state and keys) made and served on an `EnvThread`.
The main thread opens the session, declares every instance's keys and then the `alive` tokens
(instances first, the batch prefix last), and on SIGINT/SIGTERM withdraws the tokens first. A
vectorised server (`--num-envs N`) also answers `<prefix>/spec` (the common spec with
`metadata.num_envs = N`) and `<prefix>/step_batch` (batch.py). Its instance `i` is seeded
`--seed S` + i and records to `DIR/<i>/`; one `LeaseBook` gives a client one lease token for
every instance it holds. Instance 0 is made first: with `--env-threads auto` its env's metadata
decides whether the others share its thread or get their own.
"""

from __future__ import annotations

import gc
import logging
import secrets
import signal
import sys
import threading
from pathlib import Path

import zenoh

from envserver import zconf
from envserver.server.batch import BatchStep
from envserver.server.instance import (
    ENV_THREADS,
    EnvThread,
    Instance,
    QueryReply,
    ServeOptions,
    payload_of,
    threads_wanted,
)
from envserver.server.service import guarded
from envserver.server.state import LeaseBook
from envserver.wire import protocol

__all__ = ["ServeOptions", "Server", "serve"]

log = logging.getLogger("envserver")


def check_prefix(prefix: str) -> str:
    if not prefix or any(c in prefix for c in "*$?#") or prefix.startswith("/") or prefix.endswith("/"):
        raise ValueError(f"--key {prefix!r} must be key chunks without wildcards, like rlenv/pendulum")
    zenoh.KeyExpr(prefix)
    return prefix


class Server:
    def __init__(self, opts: ServeOptions):
        self.opts = opts
        self.prefix = check_prefix(opts.key)
        self.boot = secrets.token_hex(16)
        self._stop = threading.Event()
        book = LeaseBook()
        n = opts.num_envs
        if n is not None and n < 1:
            raise ValueError(f"--num-envs {n}: serve at least one env")
        if opts.env_threads not in ENV_THREADS:
            raise ValueError(f"--env-threads {opts.env_threads!r}: one of {', '.join(ENV_THREADS)}")
        self.threads: list[EnvThread] = []
        self.env_threads: str | None = None  # "one" or "per-env" once instance 0 is made
        if n is None:
            self.instances = [Instance(opts, self.prefix, self.boot, opts.seed, opts.record, book)]
        else:
            self.instances = [
                Instance(
                    opts,
                    f"{self.prefix}/{i}",
                    self.boot,
                    None if opts.seed is None else opts.seed + i,
                    None if opts.record is None else str(Path(opts.record) / str(i)),
                    book,
                )
                for i in range(n)
            ]

    @property
    def service(self):
        """The first instance's service (the only one of a plain server)."""
        return self.instances[0].service

    def run(self) -> int:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self._stop.set())
        self._start_first()
        o = self.opts
        listen = o.listen if o.listen is not None else (None if o.zenoh_config else [zconf.DEFAULT_ENDPOINT])
        try:
            session = zenoh.open(zconf.make_config(o.zenoh_config, listen, o.connect))
        except zenoh.ZError as exc:
            log.error("could not open the Zenoh session on %s: %s (is the port taken?)", listen, exc)
            return 2
        try:
            return self._serve(session)
        finally:
            # Callback threads of a session left open keep the interpreter from exiting.
            if not session.is_closed():
                session.close()

    def _start_first(self) -> None:
        first = EnvThread(f"env {self.instances[0].prefix}")
        self.threads.append(first)
        first.make(self.instances[0])

    def _start_rest(self) -> BaseException | None:
        """Makes instances 1 … N-1 once instance 0 is made; the first startup error, if any."""
        if (error := self.instances[0].wait_ready()) is not None:
            return error
        self.env_threads = threads_wanted(self.opts.env_threads, self.instances[0].service.env)
        for instance in self.instances[1:]:
            if self.env_threads == "one":
                self.threads[0].make(instance)
            else:
                thread = EnvThread(f"env {instance.prefix}")
                self.threads.append(thread)
                thread.make(instance)
        for instance in self.instances[1:]:
            if (error := instance.wait_ready()) is not None:
                return error
        return None

    def _serve(self, session: zenoh.Session) -> int:
        if (error := self._start_rest()) is not None:
            log.error("could not start %s: %s", self.opts.env, error, exc_info=error)
            self._shutdown([], [])
            return 2
        if len(self.instances) > 1:
            log.info("env threads: %s (%d for %d instances)", self.env_threads, len(self.threads), len(self.instances))
        declared = [entity for instance in self.instances for entity in instance.declare(session)]
        for thread in self.threads:
            thread.watchdog.start()
        prefixes = [instance.prefix for instance in self.instances]
        if self.opts.num_envs is not None:
            declared += self._declare_batch(session)
            prefixes.append(self.prefix)
        # Everything made so far lives as long as the server: keep the collector from walking it
        # again and again (a full collection over gymnasium and numpy is a multi-ms stall).
        gc.freeze()
        tokens = [session.liveliness().declare_token(f"{p}/alive") for p in prefixes]
        what = self.prefix if self.opts.num_envs is None else f"{self.prefix}/{{0..{len(self.instances) - 1}}}"
        log.info("serving %s (boot %s, spec %s)", what, self.boot, protocol.spec_hash(self.service.spec)[:12])
        print(f"envserver: serving {self.prefix} (boot {self.boot})", flush=True)
        while not self._stop.wait(0.5):
            if not all(thread.thread.is_alive() for thread in self.threads):
                log.error("an env thread ended; shutting down")
                break
        log.info("shutting down")
        self._shutdown(tokens, declared)
        return 0

    def _declare_batch(self, session: zenoh.Session) -> list:
        first = self.service.spec
        spec = protocol.EnvSpec(**{**vars(first), "metadata": {**first.metadata, "num_envs": len(self.instances)}})
        spec_bytes = protocol.encode(spec)
        key = f"{self.prefix}/spec"
        max_bytes = self.opts.max_request_bytes

        def spec_request(reply, payload):
            protocol.decode(protocol.SpecRequest, payload, max_bytes)
            reply.ok(spec_bytes)

        def on_spec(query):
            guarded(spec_request, QueryReply(query, key), payload_of(query))

        batch = BatchStep(self.instances, f"{self.prefix}/step_batch", max_bytes)
        return [
            session.declare_queryable(key, on_spec),
            session.declare_queryable(batch.key, zenoh.handlers.Callback(batch, indirect=False)),
        ]

    def _shutdown(self, tokens: list, declared: list) -> None:
        for token in tokens:
            token.undeclare()
        for entity in reversed(declared):
            entity.undeclare()
        join_s = max((i.service.spec.timeouts.step_s for i in self.instances if i.service), default=5.0)
        for thread in self.threads:
            thread.stop(max(join_s, 5.0))
        for instance in self.instances:
            instance.file_recording()


def serve(opts: ServeOptions) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return Server(opts).run()
    except ValueError as exc:
        log.error("%s", exc)
        return 2
