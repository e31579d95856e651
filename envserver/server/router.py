"""`envserver router`: a Zenoh session in router mode (Zenoh's own router, not a relay of ours).

Env servers and agents on other hosts connect to it in client mode (`schemas/zenoh/client.json5`)
and find each other through it: queries, replies and liveliness tokens are routed by Zenoh. It
holds no state of the protocol; `zenohd` with the same settings does the same job.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading

import zenoh

from envserver import zconf

log = logging.getLogger("envserver")
ROUTER_CONFIG = zconf.DEFAULT_CONFIG.parent / "router.json5"


def router(listen: list[str], zenoh_config: str | None) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = zenoh.open(zconf.make_config(zenoh_config or ROUTER_CONFIG, listen, None))
    except zenoh.ZError as exc:
        log.error("could not open the router on %s: %s (is the port taken?)", listen, exc)
        return 2
    print(f"envserver: router {session.zid()} listening on {', '.join(listen)}", flush=True)
    while not stop.wait(0.5):
        pass
    session.close()
    return 0
