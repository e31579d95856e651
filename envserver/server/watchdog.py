"""The server-side bound of PROTOCOL.md §8, and the clock for lease expiry.

The env thread names the query it is working on and its deadline; if the deadline passes first,
this thread answers that query with `timeout` while the env call goes on (its result is cached
for the retry). A deadline is checked every `tick` seconds: bounds are seconds long, so 50 ms of
lateness does not matter, and a poll costs the step path nothing (no event to set per step).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from envserver.errors import Timeout

log = logging.getLogger("envserver")


class Watchdog:
    def __init__(self, on_tick: Callable[[], None], tick: float = 0.05):
        self._on_tick = on_tick
        self._tick = tick
        self._watched: tuple | None = None  # (reply, deadline, message); replaced whole, read whole
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="watchdog", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def watch(self, reply, deadline: float, message: str) -> None:
        self._watched = (reply, deadline, message)

    def clear(self) -> None:
        self._watched = None

    def stop(self) -> None:
        self._stop.set()
        # A server whose other instance failed to start stops this one before it ever started.
        if self._thread.is_alive():
            self._thread.join(timeout=2)

    def _loop(self) -> None:
        while not self._stop.wait(self._tick):
            try:
                watched = self._watched
                if watched is not None and time.monotonic() >= watched[1] and watched[0].err(Timeout(watched[2])):
                    log.warning("%s", watched[2])
                self._on_tick()
            except Exception:
                log.exception("the watchdog's round failed; it goes on")
