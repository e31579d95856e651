"""`<prefix>/step_batch` of a vectorised server (PROTOCOL.md §9): N steps in one query.

The batch is decoded and checked as a whole first (a malformed one is one `bad_request` and
changes nothing); then each item is the step it stands for on its instance, so each item passes
the checks of §6 and the exactly-once rules of §7 on its own. Where the items' instances share
one env thread (`--env-threads one`), the batch goes to that thread as one piece of work and its
items are stepped one after another there: one thread hand-off for the batch. Where each instance
has its own thread, each item goes to its instance's thread, so the instances step in parallel.

The reply is sent once every item has its result (a reply or an error, a `timeout` from the env
thread's watchdog included), and at the latest `step_s` after the batch came: a watchdog bounds
only the call it is running, so an item queued behind a slow call would otherwise hold every
other item's result back. An item answered `timeout` still runs when its turn comes, and its
result is cached for the retry, as §8 says. Each item's reply is the bytes a plain `step` would
have sent, spliced into the batch reply unchanged (so no item is encoded twice).
"""

from __future__ import annotations

import collections
import threading
import time

import zenoh

from envserver.errors import BadRequest, ProtocolError, Timeout
from envserver.server.instance import Instance, QueryReply, payload_of
from envserver.server.service import guarded, refuse
from envserver.wire import protocol, replies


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
            self._reply.ok(replies.batch_reply(self._results))
        return True

    def expire(self, message: str) -> None:
        """Answers every item still without a result `timeout` (its step may still run)."""
        self.err(Timeout(message))

    def err(self, exc: ProtocolError) -> None:
        """Answers every item still without a result with `exc`."""
        for k in range(len(self._results)):
            if self._results[k] is None:
                self._put(k, Gather.item(self._indices[k], None, exc))

    @property
    def answered(self) -> bool:
        return self._left == 0

    @staticmethod
    def item(i: int, reply: bytes | None, error: ProtocolError | None) -> bytes:
        err = protocol.encode(protocol.Error.of(error)) if error is not None else None
        return replies.batch_item(i, reply, err)


class Slot:
    """The reply object one item's step answers, as a query would be."""

    __slots__ = ("_gather", "_k")

    def __init__(self, gather: Gather, k: int):
        self._gather = gather
        self._k = k

    def ok(self, payload: bytes) -> bool:
        g = self._gather
        return g._put(self._k, replies.batch_item(g._indices[self._k], payload, None))

    def err(self, exc: ProtocolError) -> bool:
        g = self._gather
        return g._put(self._k, Gather.item(g._indices[self._k], None, exc))


class BatchStep:
    """The `step_batch` queryable's handler over `instances`."""

    def __init__(self, instances: list[Instance], key: str, max_bytes: int, tick: float = 0.05):
        self.instances = instances
        self.key = key
        self._reply_key = zenoh.KeyExpr(key)
        self.max_bytes = max_bytes
        # Every instance serves the same env, so one bound; deadlines then come in arrival order.
        self.step_s = instances[0].service.spec.timeouts.step_s
        first = instances[0].service.spec
        # Then one decoder checks every item's action (an env may, oddly, differ per instance).
        one_action_space = all(
            i.service.spec.action_space == first.action_space and i.service.spec.clip_actions == first.clip_actions
            for i in instances
        )
        self._decoder = instances[0].service.action_decoder if one_action_space else None
        # Fixed once the instances are made: looked up per item otherwise.
        self._services = [i.service for i in instances]
        threads = {i.env_thread for i in instances}
        self._one_thread = threads.pop() if len(threads) == 1 else None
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
        guarded(self.handle, QueryReply(query, self._reply_key), payload_of(query))

    def handle(self, reply: QueryReply, payload: bytes | None) -> None:
        arrived = time.monotonic()
        lease, steps = protocol.step_batch_items(payload, self.max_bytes)
        n = len(self.instances)
        indices = [item[0] for item in steps]
        if indices and max(indices) >= n:
            i = next(i for i in indices if i >= n)
            raise BadRequest(f"step_batch names instance {i}; this server has {n} (0 … {n - 1})")
        if len(set(indices)) != len(indices):
            raise BadRequest("step_batch names an instance twice; one step per instance per batch")
        gather = Gather(reply, indices)
        if not indices:
            reply.ok(replies.batch_reply([]))
            return
        self._pending.append((arrived + self.step_s, gather))
        instances = self.instances
        thread = self._one_thread
        if thread is None:
            threads = {instances[i].env_thread for i in indices}
            thread = threads.pop() if len(threads) == 1 else None
        if thread is not None:
            thread.submit(self._step_all, gather, (lease, steps))
            return
        for k, (i, episode, t, action) in enumerate(steps):
            instances[i].submit(self._services[i].step_item, gather.slot(k), (lease, episode, t, action))

    def _step_all(self, gather: Gather, work: tuple) -> None:
        """On the env thread all the items' instances share: each item in turn, their actions
        checked together first."""
        lease, steps = work
        services = self._services
        decoder = self._decoder
        checked = decoder.many([item[3] for item in steps]) if decoder is not None else [None] * len(steps)
        for k, (i, episode, t, action) in enumerate(steps):
            slot = Slot(gather, k)
            try:  # `guarded`, without a call and an argument tuple per item
                services[i].step_request(slot, lease, episode, t, action, checked[k])
            except Exception as exc:
                refuse(slot, exc, "step_item")
