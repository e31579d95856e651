"""A client's Zenoh session to one env prefix: requests with typed errors, and the server's liveliness.

`request` sends one message and returns the reply map, or raises the `ProtocolError` subclass of
an error reply, `NoReply` when nothing came within the verb's deadline, or `ServerGone` once the
server's `<prefix>/alive` token has gone. That token is watched by a liveliness subscriber: its
disappearance cancels every pending query at once (a shared CancellationToken) so a caller blocked
on a dead server returns within the transport's lease (about three seconds on the default config), not
after its timeout. A query that ends early without any reply (Zenoh finalises the queries of a
peer that vanished, sometimes before the token's DELETE arrives) waits up to `GONE_GRACE_S` for
that DELETE before it counts as `NoReply`. A Connection does not revive: a new server means a
new Connection.
"""

from __future__ import annotations

import atexit
import threading
import time

import zenoh

from envserver import zconf
from envserver.errors import NoReply, ServerGone, error_for
from envserver.wire import protocol

DEFAULT_TIMEOUT_S = 5.0
GONE_GRACE_S = 1.5  # how long an unanswered query waits to learn whether the server died (lease: 1 s)


class Connection:
    def __init__(
        self,
        prefix: str,
        connect: list[str] | None = None,
        zenoh_config: str | None = None,
        wait_s: float = 10.0,
    ):
        self.prefix = prefix
        if connect is None and zenoh_config is None:
            connect = [zconf.DEFAULT_ENDPOINT]
        self.session = zenoh.open(zconf.make_config(zenoh_config, None, connect))
        self._seen = threading.Event()
        self._gone = threading.Event()
        self._cancel = zenoh.CancellationToken()
        self._queriers: dict[str, zenoh.Querier] = {}
        self._timeouts: dict[str, float] = {}
        # A direct callback (on Zenoh's thread): an indirect one runs on a non-daemon Python thread
        # that would keep a script that never closed its env from exiting.
        on_alive = zenoh.handlers.Callback(self._on_alive, indirect=False)
        self._alive = self.session.liveliness().declare_subscriber(f"{prefix}/alive", on_alive, history=True)
        atexit.register(self.close)
        if not self._seen.wait(wait_s):
            self.close()
            raise ServerGone(
                f"no env server is alive at {prefix} (waited {wait_s:g} s): start one with "
                f"`python -m envserver serve ENV --key {prefix}`, or check the connect endpoints {connect}"
            )

    def _on_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._seen.set()
        elif self._seen.is_set():
            self._gone.set()
            self._cancel.cancel()

    @property
    def gone(self) -> bool:
        return self._gone.is_set()

    def set_timeout(self, verb: str, timeout_s: float) -> None:
        """Declare the querier of `verb` with its deadline (the spec's bound + 2 s, §8)."""
        old = self._queriers.pop(verb, None)
        if old is not None:
            old.undeclare()
        self._queriers[verb] = self.session.declare_querier(f"{self.prefix}/{verb}", timeout=timeout_s)
        self._timeouts[verb] = timeout_s

    def request(self, verb: str, wire: dict) -> dict:
        """One request; the reply map, or the typed error of an error reply."""
        return self.request_bytes(verb, protocol.pack(wire))

    def request_bytes(self, verb: str, payload: bytes) -> dict:
        if self._gone.is_set():
            raise ServerGone(f"the env server at {self.prefix} is gone (its alive token disappeared)")
        querier = self._queriers.get(verb)
        if querier is None:
            self.set_timeout(verb, DEFAULT_TIMEOUT_S)
            querier = self._queriers[verb]
        sent = time.monotonic()
        for reply in querier.get(payload=payload, cancellation_token=self._cancel):
            ok = reply.ok
            if ok is not None:
                return protocol.unpack(ok.payload.to_bytes(), max_bytes=2**62)
            err = protocol.decode(protocol.Error, reply.err.payload.to_bytes(), max_bytes=2**62)
            raise error_for(err.code, err.message)
        # A query that ends early without a reply had no queryable left to answer it: when a server
        # dies, Zenoh may finalise its pending queries before the alive token's DELETE arrives.
        early = time.monotonic() - sent < 0.9 * self._timeouts[verb]
        if self._gone.is_set() or (early and self._gone.wait(GONE_GRACE_S)):
            raise ServerGone(f"the env server at {self.prefix} went away while {verb} was pending")
        raise NoReply(f"no reply to {verb} from {self.prefix} in time; the server may be overloaded or unreachable")

    def close(self) -> None:
        atexit.unregister(self.close)
        self._cancel.cancel()
        for querier in self._queriers.values():
            querier.undeclare()
        self._queriers.clear()
        if not self.session.is_closed():
            self._alive.undeclare()
            self.session.close()
