"""The lease, the episode and the exactly-once caches of one served env (PROTOCOL.md §7).

Everything here is guarded by `State.lock`; the server holds it while it checks a request and
while it installs a result, never while the env runs. The env thread works on a snapshot: it
notes `generation` when it accepts a reset or step, and its result is installed only if no lease
ended meanwhile (a release, an expiry or the holder's liveliness token going away bump the
generation), so a late result never revives an episode that a lease end threw away.

Decisions the protocol leaves open:
- A lease does not expire while a reset or step it started is running, and the end of that call
  counts as activity: a 15 s robot reset with a 10 s TTL does not lose its lease halfway.
- A request that fails a check refreshes nothing; an accepted one (cache hits included) refreshes
  the TTL when accepted.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from envserver.errors import EpisodeOver, LeaseHeld, NoLease, NotReset, StaleStep


@dataclass
class Lease:
    token: str
    client: str
    expires: float


class LeaseBook:
    """Mints the lease tokens of one server's instances.

    A client that holds several instances of a vectorised server holds them under one token, so
    one `step_batch` request can name them all (§9). `lock` is taken inside an instance's state
    lock, never the other way round, and covers minting and installing a lease.
    """

    def __init__(self):
        self.lock = threading.Lock()
        self.states: list[State] = []

    def token(self, client: str) -> str:
        """(With `lock` held.) The token `client` holds elsewhere on this server, else a new one."""
        for state in self.states:
            lease = state.lease
            if lease is not None and lease.client == client:
                return lease.token
        return secrets.token_hex(8)


class State:
    def __init__(
        self,
        ttl_s: float,
        first_episode: int | None = None,
        on_lease_end: Callable[[], None] | None = None,
        book: LeaseBook | None = None,
    ):
        self.book = book if book is not None else LeaseBook()
        self.book.states.append(self)
        self.lock = threading.Lock()
        self.on_lease_end = on_lease_end  # called with the lock held; the recorder files the episode
        self.ttl_s = ttl_s
        self.lease: Lease | None = None
        self.generation = 0
        self.episode: int | None = None  # the current episode of the lease, None before its first reset
        self.t = 0
        self.ended = False
        self.reset_cache: tuple[str, bytes] | None = None  # (rid, reply)
        self.step_cache: tuple[tuple[int, int], bytes] | None = None  # ((episode, t) asked, reply)
        self.next_episode = first_episode if first_episode is not None else secrets.randbelow(2**48 - 1) + 1
        self.busy = False
        self.ever_reset = False  # since server start: what `render` needs

    # -- leases (call with the lock held) -------------------------------------------------------

    def acquire(self, client: str, now: float) -> str:
        """The lease for `client`: granted if none is live, renewed if `client` holds it."""
        self.expire(now)
        if self.lease is None:
            with self.book.lock:
                self.lease = Lease(self.book.token(client), client, now + self.ttl_s)
            return self.lease.token
        if self.lease.client != client:
            raise LeaseHeld(f"env is held by client '{self.lease.client}'; wait for its release or expiry")
        self.lease.expires = now + self.ttl_s
        return self.lease.token

    def check_lease(self, token: str, now: float) -> None:
        self.expire(now)
        if self.lease is None or self.lease.token != token:
            raise NoLease("this lease is not held (expired, released or never granted); acquire first")

    def refresh(self, now: float) -> None:
        if self.lease is not None:
            self.lease.expires = now + self.ttl_s

    def expire(self, now: float) -> bool:
        """End the lease if its TTL ran out (never while a call runs); True if it ended."""
        if self.lease is not None and not self.busy and now > self.lease.expires:
            self.end_lease()
            return True
        return False

    def end_lease(self) -> None:
        self.lease = None
        self.generation += 1
        self.episode = None
        self.t = 0
        self.ended = False
        self.reset_cache = None
        self.step_cache = None
        if self.on_lease_end is not None:
            self.on_lease_end()

    def holder_gone(self, client: str) -> bool:
        """The liveliness token of `client` disappeared: end its lease at once. True if it held one."""
        if self.lease is not None and self.lease.client == client:
            self.end_lease()
            return True
        return False

    # -- reset and step (call with the lock held) -----------------------------------------------

    def cached_reset(self, rid: str) -> bytes | None:
        if self.reset_cache is not None and self.reset_cache[0] == rid:
            return self.reset_cache[1]
        return None

    def begin(self, now: float) -> int:
        """An accepted reset or step starts: busy, TTL refreshed; returns the generation to finish with."""
        self.refresh(now)
        self.busy = True
        return self.generation

    def new_episode_id(self) -> int:
        episode = self.next_episode
        self.next_episode += 1
        return episode

    def finish_reset(self, generation: int, rid: str, episode: int | None, reply: bytes | None, now: float) -> bool:
        """Install a reset's result (reply None: the env raised, so the lease has no episode)."""
        self.busy = False
        if generation != self.generation:
            return False
        self.refresh(now)
        self.step_cache = None
        if reply is None:
            self.episode, self.reset_cache = None, None
            return False
        self.episode, self.t, self.ended = episode, 0, False
        self.reset_cache = (rid, reply)
        self.ever_reset = True
        return True

    def check_step(self, episode: int, t: int) -> bytes | None:
        """The cached reply of a retry, or None for the current step; raises for anything else."""
        if self.episode is None:
            raise NotReset("no episode: reset first")
        if self.step_cache is not None and self.step_cache[0] == (episode, t):
            return self.step_cache[1]
        if (episode, t) != (self.episode, self.t):
            raise StaleStep(
                f"step (episode {episode}, t {t}) is not the current one (episode {self.episode}, t {self.t})"
            )
        if self.ended:
            raise EpisodeOver(f"episode {episode} has ended; reset to start a new one")
        return None

    def finish_step(self, generation: int, asked: tuple[int, int], reply: bytes | None, done: bool, now: float) -> bool:
        """Install a step's result (reply None: the env raised; the step may be retried)."""
        self.busy = False
        if generation != self.generation or reply is None:
            return False
        self.refresh(now)
        self.t = asked[1] + 1
        self.ended = done
        self.step_cache = (asked, reply)
        return True

    def status(self, now: float) -> tuple[str | None, int | None, int | None, bool]:
        self.expire(now)
        holder = self.lease.client if self.lease is not None else None
        t = self.t if self.episode is not None else None
        return holder, self.episode, t, self.busy


def now() -> float:
    return time.monotonic()
