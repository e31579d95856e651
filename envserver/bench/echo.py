"""`envserver echo`: the baselines the step benchmark is measured against.

A Zenoh queryable answering every query with one prepared payload of N bytes, delivered to a
serving thread exactly as `serve` delivers steps to its env thread (direct callback into an
inbox, the serving thread replies), so the difference to a served step is the protocol's work and
the env's. With `--unix PATH` it also answers on a Unix stream socket: each request is a 4-byte
little-endian length and that many bytes, each reply the same framing around the N bytes: the
floor of any request/reply between two processes on this machine.
"""

from __future__ import annotations

import logging
import os
import queue
import signal
import socket
import struct
import sys
import threading

import zenoh

from envserver import zconf
from envserver.server.instance import QueryReply
from envserver.wire import protocol

log = logging.getLogger("envserver")
_LEN = struct.Struct("<I")


def _recv_exact(conn: socket.socket, n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        chunk = conn.recv(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def _serve_unix_client(conn: socket.socket, framed_reply: bytes) -> None:
    with conn:
        while (head := _recv_exact(conn, 4)) is not None:
            if _recv_exact(conn, _LEN.unpack(head)[0]) is None:
                return
            conn.sendall(framed_reply)


def _serve_unix(path: str, framed_reply: bytes) -> socket.socket:
    if os.path.exists(path):
        os.unlink(path)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    listener.listen()

    def accept_loop() -> None:
        while True:
            try:
                conn, _ = listener.accept()
            except OSError:
                return
            threading.Thread(target=_serve_unix_client, args=(conn, framed_reply), daemon=True).start()

    threading.Thread(target=accept_loop, name="unix-echo", daemon=True).start()
    return listener


def echo(
    key: str,
    reply_bytes: int,
    listen: list[str] | None,
    connect: list[str] | None,
    zenoh_config: str | None,
    unix: str | None,
) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    payload = os.urandom(reply_bytes)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if listen is None and zenoh_config is None:
        listen = [zconf.DEFAULT_ENDPOINT]
    session = zenoh.open(zconf.make_config(zenoh_config, listen, connect))
    inbox: queue.SimpleQueue = queue.SimpleQueue()

    reply_key = zenoh.KeyExpr(key)

    def serve_loop() -> None:
        while (query := inbox.get()) is not None:
            QueryReply(query, reply_key).ok(payload)

    server = threading.Thread(target=serve_loop, name="echo", daemon=True)
    server.start()
    queryable = session.declare_queryable(key, zenoh.handlers.Callback(inbox.put, indirect=False))
    listener = _serve_unix(unix, _LEN.pack(reply_bytes) + payload) if unix else None
    where = f"{key}" + (f" and unix:{unix}" if unix else "")
    print(f"envserver: echo on {where} ({reply_bytes} bytes, {protocol.ENCODING})", flush=True)
    while not stop.wait(0.5):
        pass
    queryable.undeclare()
    inbox.put(None)
    server.join(timeout=2)
    if listener is not None:
        listener.close()
        os.unlink(unix)
    session.close()
    return 0
