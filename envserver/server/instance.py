"""One served env: its state and its keys (PROTOCOL.md §1; §9 for many), and the thread it runs on.

A plain server has one instance at `<prefix>`; `serve --num-envs N` has N at `<prefix>/<i>`, each
with its own lease, exactly-once caches and `alive` token, sharing the server's Zenoh session and
boot id.

- An `EnvThread` makes the envs of its instances, then serves their `reset`, `step` and `render`
  one at a time, and closes them: MuJoCo and EGL contexts belong to the thread that made them.
  Those three queryables use a direct callback (run on the Zenoh thread that received the query)
  that only puts the query in the thread's inbox, so a step costs one thread hand-off, as a
  channel handler would, while one thread waits on many keys (Zenoh has no select over
  channels). A duplicate that arrives while its first copy runs waits in the inbox and then finds
  the cached reply: that is the "duplicate waits" rule of §7. The batched step (`batch.py`) puts
  its work in the same inboxes.
- Each instance has its own thread (`--env-threads per-env`), or one thread serves them all
  (`one`), as `gymnasium.vector.SyncVectorEnv` steps its envs: a fast env's batch is then stepped
  in one go instead of being handed to N threads that queue for one GIL. Per-env threads pay off
  when steps wait outside Python (a robot, a sleep, a simulator that drops the GIL): `auto` (the
  default) takes what the env's `metadata["envserver_threads"]` asks for, else `one`.
- `spec`, `status`, `acquire` and `release` are ordinary callbacks guarded by the state lock, so
  they are answered while the env is busy.
- each thread's watchdog answers `timeout` for the reset or step it runs past its bound (§8) and
  expires its instances' leases.
- a liveliness subscriber on `<prefix>/clients/*` ends the lease of a holder whose token goes.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from envserver.errors import ProtocolError
from envserver.server import envload
from envserver.server.recorder import Recorder
from envserver.server.service import Service, guarded
from envserver.server.state import LeaseBook, State
from envserver.server.watchdog import Watchdog
from envserver.wire import protocol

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
    env_threads: str = "auto"  # "auto", "one" or "per-env" (see the module docstring)


ENV_THREADS = ("auto", "one", "per-env")


class QueryReply:
    """One Zenoh query, answered at most once (by its handler or by the watchdog, whichever is first)."""

    __slots__ = ("_done", "_key", "_lock", "_query")

    def __init__(self, query: zenoh.Query, key: zenoh.KeyExpr | str):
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


class EnvThread:
    """The thread that makes, serves and closes the envs of one or more instances."""

    def __init__(self, name: str):
        self.instances: list[Instance] = []
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._step: tuple[Service, zenoh.KeyExpr] | None = None
        self.watchdog = Watchdog(on_tick=self._expire_leases)
        self.thread = threading.Thread(target=self._main, name=name, daemon=True)
        self.thread.start()

    def _main(self) -> None:
        inbox = self.inbox
        while (item := inbox.get()) is not None:
            if type(item) is tuple:
                handler, reply, payload = item
                guarded(handler, reply, payload)
            else:  # a bare `step` query of this thread's only instance (see `Instance.declare`)
                service, key = self._step
                guarded(service.step, QueryReply(item, key), payload_of(item))
        for instance in self.instances:
            if instance.service is not None:
                try:
                    instance.service.close()
                except Exception:
                    log.exception("closing the env of %s failed", instance.prefix)

    def _expire_leases(self) -> None:
        for instance in self.instances:
            if instance.service is not None:
                instance.service.expire_leases()

    def make(self, instance: Instance) -> None:
        """Makes `instance`'s env on this thread, after what is queued (see `Instance.wait_ready`)."""
        self.instances.append(instance)
        instance.env_thread = self
        self.inbox.put((instance.make_here, None, None))

    def submit(self, handler: Callable, reply, payload) -> None:
        """Runs `handler(reply, payload)` on this thread, after what is queued before it."""
        self.inbox.put((handler, reply, payload))

    def stop(self, join_s: float) -> None:
        """Ends the thread (after what is queued), closing its envs, then its watchdog."""
        self.inbox.put(None)
        self.thread.join(timeout=join_s)
        self.watchdog.stop()


class Instance:
    """One env at `prefix`, made and served on its `EnvThread`."""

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
        self.env_thread: EnvThread | None = None
        self.startup_error: BaseException | None = None
        self._ready = threading.Event()

    @property
    def watchdog(self) -> Watchdog:
        return self.env_thread.watchdog

    # -- the env thread ------------------------------------------------------------------------

    def make_here(self, _reply=None, _payload=None) -> None:
        try:
            self.service = self._make_service()
        except BaseException as exc:
            self.startup_error = exc
        finally:
            self._ready.set()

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
        service = Service(env, spec, state, self.watchdog, recorder, self._seed, o.max_request_bytes)
        state.on_lease_end = recorder.abandon if recorder is not None else None
        obs, act = spec.observation_space, spec.action_space
        log.info("made %s at %s: observation %s, action %s", o.env, self.prefix, obs, act)
        return service

    # -- any thread ----------------------------------------------------------------------------

    def wait_ready(self) -> BaseException | None:
        """Blocks until the env is made; the exception that stopped it, if any."""
        self._ready.wait()
        return self.startup_error

    def submit(self, handler, reply, payload) -> None:
        """Runs `handler(reply, payload)` on the env thread, after what is queued before it."""
        self.env_thread.inbox.put((handler, reply, payload))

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
            declared.append(session.declare_queryable(key, _callback(handler, zenoh.KeyExpr(key))))
        thread = self.env_thread
        put = thread.inbox.put
        for verb, handler in (("reset", service.reset), ("step", service.step), ("render", service.render)):
            key = zenoh.KeyExpr(f"{self.prefix}/{verb}")
            if verb == "step" and len(thread.instances) == 1:
                # The thread's only instance: the step query goes into the inbox as it is, and the
                # thread reads it there. No Python runs on the Zenoh thread, which then holds the
                # GIL only for the put (as `envserver echo` does), so the woken env thread does not
                # queue for the GIL behind it.
                thread._step = (service, key)
                on_query = put
            else:

                def on_query(query, handler=handler, key=key):
                    put((handler, QueryReply(query, key), payload_of(query)))

            declared.append(session.declare_queryable(key, zenoh.handlers.Callback(on_query, indirect=False)))
        return declared

    def file_recording(self) -> None:
        """Files the episode in progress (at shutdown, once the env thread has ended)."""
        service = self.service
        if service is not None and service.recorder is not None:
            with service.state.lock:  # the env thread may still be finishing a step
                service.recorder.abandon()
            service.recorder.close()

    def _on_client(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self.service.holder_gone(str(sample.key_expr).rsplit("/", 1)[-1])


def threads_wanted(asked: str, env) -> str:
    """`one` or `per-env`: what `--env-threads` asked for, `auto` resolved by the env's metadata."""
    if asked != "auto":
        return asked
    hint = (getattr(env, "metadata", None) or {}).get("envserver_threads")
    return hint if hint in ("one", "per-env") else "one"


def _callback(handler, key: zenoh.KeyExpr):
    def on_query(query: zenoh.Query) -> None:
        guarded(handler, QueryReply(query, key), payload_of(query))

    return on_query
