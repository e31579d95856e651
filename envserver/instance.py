"""One served env: its thread, its state and its keys (PROTOCOL.md §1; §9 for many).

A plain server has one instance at `<prefix>`; `serve --num-envs N` has N at `<prefix>/<i>`, each
with its own env thread, lease, exactly-once caches, watchdog and `alive` token, sharing the
server's Zenoh session and boot id.

- The env thread makes the env, then serves `reset`, `step` and `render` one at a time, and
  closes the env: MuJoCo and EGL contexts belong to the thread that made them. Those three
  queryables use a direct callback (run on the Zenoh thread that received the query) that only
  puts the query in the env thread's inbox, so a step costs one thread hand-off, as a channel
  handler would, while one thread waits on three keys (Zenoh has no select over channels).
  A duplicate that arrives while its first copy runs waits in the inbox and then finds the
  cached reply: that is the "duplicate waits" rule of §7. The batched step (`batch.py`) puts its
  items in the same inboxes.
- `spec`, `status`, `acquire` and `release` are ordinary callbacks guarded by the state lock, so
  they are answered while the env is busy.
- the watchdog answers `timeout` for a reset or step past its bound (§8) and expires leases.
- a liveliness subscriber on `<prefix>/clients/*` ends the lease of a holder whose token goes.
"""

from __future__ import annotations

import logging
import queue
import threading
from dataclasses import dataclass, field

import zenoh

from envserver import envload, protocol
from envserver.errors import ProtocolError
from envserver.recorder import Recorder
from envserver.service import Service, guarded
from envserver.state import LeaseBook, State
from envserver.watchdog import Watchdog

log = logging.getLogger("envserver")
ENCODING = zenoh.Encoding(protocol.ENCODING)


@dataclass
class ServeOptions:
    env: str
    key: str
    listen: list[str] | None = None
    connect: list[str] | None = None
    zenoh_config: str | None = None
    seed: int | None = None
    record: str | None = None
    env_kwargs: dict = field(default_factory=dict)
    max_episode_steps: int | None = None
    lease_ttl: float = 10.0
    reset_timeout: float | None = None
    step_timeout: float | None = None
    clip_actions: bool = False
    max_request_bytes: int = protocol.DEFAULT_MAX_REQUEST_BYTES
    num_envs: int | None = None  # None: one env at `key`; N: N envs at `key/<i>` and a batched step


class QueryReply:
    """One Zenoh query, answered at most once (by its handler or by the watchdog, whichever is first)."""

    __slots__ = ("_done", "_key", "_lock", "_query")

    def __init__(self, query: zenoh.Query, key: str):
        self._query = query
        self._key = key
        self._lock = threading.Lock()
        self._done = False

    def _claim(self) -> bool:
        with self._lock:
            if self._done:
                return False
            self._done = True
            return True

    def ok(self, payload: bytes) -> bool:
        if not self._claim():
            return False
        try:
            self._query.reply(self._key, payload, encoding=ENCODING)
        finally:
            self._query.drop()
        return True

    def err(self, exc: ProtocolError) -> bool:
        if not self._claim():
            return False
        try:
            self._query.reply_err(protocol.encode(protocol.Error.of(exc)), encoding=ENCODING)
        finally:
            self._query.drop()
        return True


def payload_of(query: zenoh.Query) -> bytes | None:
    payload = query.payload
    return payload.to_bytes() if payload is not None else None


class Instance:
    """One env at `prefix`, made and served on its own thread."""

    def __init__(
        self, opts: ServeOptions, prefix: str, boot: str, seed: int | None, record: str | None, book: LeaseBook
    ):
        self.opts = opts
        self.prefix = prefix
        self.boot = boot
        self._seed = seed
        self._record = record
        self._book = book
        self.service: Service | None = None
        self.watchdog: Watchdog | None = None
        self.startup_error: BaseException | None = None
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._ready = threading.Event()
        self.thread = threading.Thread(target=self._env_main, name=f"env {prefix}", daemon=True)

    # -- the env thread ------------------------------------------------------------------------

    def _env_main(self) -> None:
        try:
            self.service = self._make_service()
        except BaseException as exc:
            self.startup_error = exc
            self._ready.set()
            return
        self._ready.set()
        while (item := self._inbox.get()) is not None:
            handler, reply, payload = item
            guarded(handler, reply, payload)
        try:
            self.service.close()
        except Exception:
            log.exception("closing the env failed")

    def _make_service(self) -> Service:
        o = self.opts
        env = envload.make_env(o.env, o.env_kwargs, o.max_episode_steps)
        bounds = envload.timeouts(env, o.reset_timeout, o.step_timeout)
        spec = envload.build_spec(env, o.env, self.boot, o.clip_actions, bounds, o.max_episode_steps)
        protocol.encode(spec)  # an env whose spaces have no protocol form fails here, at start
        state = State(o.lease_ttl, book=self._book)
        recorder = None
        if self._record is not None:
            recorder = Recorder(
                self._record, o.env, self.boot, protocol.spec_hash(spec), spec.observation_space, spec.action_space
            )
        self.watchdog = Watchdog(on_tick=lambda: self.service.expire_leases() if self.service else None)
        service = Service(env, spec, state, self.watchdog, recorder, self._seed, o.max_request_bytes)
        state.on_lease_end = recorder.abandon if recorder is not None else None
        obs, act = spec.observation_space, spec.action_space
        log.info("made %s at %s: observation %s, action %s", o.env, self.prefix, obs, act)
        return service

    # -- any thread ----------------------------------------------------------------------------

    def start(self) -> None:
        self.thread.start()

    def wait_ready(self) -> BaseException | None:
        """Blocks until the env is made; the exception that stopped it, if any."""
        self._ready.wait()
        return self.startup_error

    def submit(self, handler, reply, payload) -> None:
        """Runs `handler(reply, payload)` on the env thread, after what is queued before it."""
        self._inbox.put((handler, reply, payload))

    def declare(self, session: zenoh.Session) -> list:
        """Declares this instance's queryables and client watch (not yet its `alive` token)."""
        service = self.service
        declared = [session.liveliness().declare_subscriber(f"{self.prefix}/clients/*", self._on_client, history=True)]
        for verb, handler in (
            ("spec", service.spec_request),
            ("status", service.status),
            ("acquire", service.acquire),
            ("release", service.release),
        ):
            key = f"{self.prefix}/{verb}"
            declared.append(session.declare_queryable(key, _callback(handler, key)))
        put = self._inbox.put
        for verb, handler in (("reset", service.reset), ("step", service.step), ("render", service.render)):
            key = f"{self.prefix}/{verb}"

            def on_query(query, handler=handler, key=key):
                put((handler, QueryReply(query, key), payload_of(query)))

            declared.append(session.declare_queryable(key, zenoh.handlers.Callback(on_query, indirect=False)))
        self.watchdog.start()
        return declared

    def stop(self, join_s: float) -> None:
        """Ends the env thread (after what is queued) and files the episode in progress."""
        self._inbox.put(None)
        self.thread.join(timeout=join_s)
        if self.watchdog is not None:
            self.watchdog.stop()
        service = self.service
        if service is not None and service.recorder is not None:
            with service.state.lock:  # the env thread may still be finishing a step
                service.recorder.abandon()
            service.recorder.close()

    def _on_client(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self.service.holder_gone(str(sample.key_expr).rsplit("/", 1)[-1])


def _callback(handler, key: str):
    def on_query(query: zenoh.Query) -> None:
        guarded(handler, QueryReply(query, key), payload_of(query))

    return on_query
