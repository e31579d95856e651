"""`<prefix>/step_batch` of a vectorised server (PROTOCOL.md §9): N steps in one query.

The batch is decoded and checked as a whole first (a malformed one is one `bad_request` and
changes nothing); then each item goes to its instance's env thread as the step it stands for, so
the instances step in parallel and each item passes the checks of §6 and the exactly-once rules
of §7 on its own. The reply is sent once every item has its result (a reply or an error, a
`timeout` from the instance's watchdog included), and at the latest `step_s` after the batch came:
the instance's watchdog bounds only the call it is running, so an item queued behind a slow call
would otherwise hold every other item's result back. Each item's reply is the bytes a plain
`step` would have sent, spliced into the batch reply unchanged.
"""

from __future__ import annotations

import collections
import threading
import time

import msgpack

from envserver import protocol
from envserver.errors import BadRequest, ProtocolError, Timeout
from envserver.instance import Instance, QueryReply, payload_of
from envserver.service import guarded


class Gather:
    """Collects the items' results; answers the query when the last one arrives."""

    def __init__(self, reply: QueryReply, indices: list[int]):
        self._reply = reply
        self._indices = indices
        self._results: list[bytes | None] = [None] * len(indices)
        self._left = len(indices)
        self._lock = threading.Lock()

    def slot(self, k: int) -> Slot:
        return Slot(self, k)

    def _put(self, k: int, item: bytes) -> bool:
        with self._lock:
            if self._results[k] is not None:
                return False  # answered already (a timeout, then the late result)
            self._results[k] = item
            self._left -= 1
            last = self._left == 0
        if last:
            self._reply.ok(self._encode())
        return True

    def expire(self, message: str) -> None:
        """Answers every item still without a result `timeout` (its step may still run)."""
        for k in range(len(self._results)):
            if self._results[k] is None:
                self._put(k, Gather.item(self._indices[k], None, Timeout(message)))

    @property
    def answered(self) -> bool:
        return self._left == 0

    def _encode(self) -> bytes:
        # Canonical bytes as protocol.encode(StepBatchReply) would write them, with each item's
        # step reply spliced in as it was encoded.
        out = [b"\x81", protocol.pack("results"), _array_header(len(self._results))]
        out.extend(self._results)
        return b"".join(out)

    @staticmethod
    def item(i: int, reply: bytes | None, error: ProtocolError | None) -> bytes:
        err = protocol.pack(protocol.Error.of(error).to_wire()) if error is not None else b"\xc0"
        return b"".join((b"\x83", protocol.pack("i"), protocol.pack(i), protocol.pack("reply"), reply or b"\xc0",
                         protocol.pack("error"), err))  # fmt: skip


class Slot:
    """The reply object one item's step answers, as a query would be."""

    __slots__ = ("_gather", "_k")

    def __init__(self, gather: Gather, k: int):
        self._gather = gather
        self._k = k

    def ok(self, payload: bytes) -> bool:
        g = self._gather
        return g._put(self._k, Gather.item(g._indices[self._k], payload, None))

    def err(self, exc: ProtocolError) -> bool:
        g = self._gather
        return g._put(self._k, Gather.item(g._indices[self._k], None, exc))


def _array_header(n: int) -> bytes:
    packer = msgpack.Packer()
    return packer.pack_array_header(n)


class BatchStep:
    """The `step_batch` queryable's handler over `instances`."""

    def __init__(self, instances: list[Instance], key: str, max_bytes: int, tick: float = 0.05):
        self.instances = instances
        self.key = key
        self.max_bytes = max_bytes
        # Every instance serves the same env, so one bound; deadlines then come in arrival order.
        self.step_s = instances[0].service.spec.timeouts.step_s
        self._pending: collections.deque[tuple[float, Gather]] = collections.deque()
        self._tick = tick
        # A daemon: it holds nothing that needs closing, and ends with the server's process.
        threading.Thread(target=self._expire_loop, name="step_batch deadlines", daemon=True).start()

    def _expire_loop(self) -> None:
        message = (
            f"step_batch item not done within the spec's step_s = {self.step_s} s (its instance is busy with "
            "this or an earlier call); retry it with the same (episode, t)"
        )
        pending = self._pending
        while True:
            time.sleep(self._tick)
            now = time.monotonic()
            while pending and (pending[0][1].answered or pending[0][0] <= now):
                _, gather = pending.popleft()
                if not gather.answered:
                    gather.expire(message)

    def __call__(self, query) -> None:
        guarded(self.handle, QueryReply(query, self.key), payload_of(query))

    def handle(self, reply: QueryReply, payload: bytes | None) -> None:
        req = protocol.decode(protocol.StepBatchRequest, payload, self.max_bytes)
        n = len(self.instances)
        indices = [item.i for item in req.steps]
        for i in indices:
            if i >= n:
                raise BadRequest(f"step_batch names instance {i}; this server has {n} (0 … {n - 1})")
        if len(set(indices)) != len(indices):
            raise BadRequest("step_batch names an instance twice; one step per instance per batch")
        gather = Gather(reply, indices)
        if not indices:
            reply.ok(gather._encode())
            return
        self._pending.append((time.monotonic() + self.step_s, gather))
        for k, item in enumerate(req.steps):
            instance = self.instances[item.i]
            step = protocol.StepRequest(req.v, req.lease, item.episode, item.t, item.action)
            instance.submit(instance.service.step_request, gather.slot(k), step)
