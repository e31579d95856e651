"""Fixtures: real `python -m envserver serve` processes on free ports, and raw protocol clients."""

from __future__ import annotations

import contextlib
import secrets

import numpy as np
import pytest

from envserver import launch
from envserver.client.connection import Connection
from envserver.errors import ProtocolError
from envserver.wire import ndarray

# The tests' servers are envserver.launch's: one implementation of starting and stopping them.
Served = launch.ServerProcess


def start_server(
    env: str = "py_envs/Mock-v0",
    *args: str,
    kwargs: dict | None = None,
    port: int | None = None,
    prefix: str | None = None,
    listen: bool = True,
) -> Served:
    """A server on a free port (or `port`); `listen=False` leaves the endpoints to its Zenoh config
    (which the test wrote to listen on `port`, so `endpoint` still names it)."""
    prefix = prefix or f"rlenv/test-{secrets.token_hex(3)}"
    endpoint = f"tcp/127.0.0.1:{port or launch.free_port()}"
    served = launch.start_server(env, prefix, *args, listen=endpoint if listen else False, env_kwargs=kwargs)
    served.endpoint = endpoint
    return served


@contextlib.contextmanager
def running(*args, **kw):
    """A server for a `with` block (module-scoped fixtures use this)."""
    served = start_server(*args, **kw)
    try:
        yield served
    finally:
        if served.running:
            served.kill()
        served.stop(check=False)


@pytest.fixture
def serve():
    """serve(env, *flags, kwargs=...) -> Served; every server is stopped when the test ends."""
    started = []

    def make(*args, **kw):
        served = start_server(*args, **kw)
        started.append(served)
        return served

    yield make
    for served in started:
        if served.running:
            served.kill()
        served.stop(check=False)


def f32(*values) -> dict:
    """A float32 action in wire form."""
    return {"dtype": "float32", "shape": [len(values)], "data": np.array(values, np.float32).tobytes()}


class Raw:
    """Protocol requests as plain maps over a real Connection, for provoking every rule."""

    def __init__(self, served: Served):
        self.prefix = served.prefix
        self.conn = Connection(served.prefix, [served.endpoint])

    def call(self, verb: str, wire: dict | bytes) -> dict:
        if isinstance(wire, bytes):
            return self.conn.request_bytes(verb, wire)
        return self.conn.request(verb, wire)

    def code(self, verb: str, wire: dict | bytes) -> str:
        """The error code a request is refused with (fails the test if it is accepted)."""
        try:
            reply = self.call(verb, wire)
        except ProtocolError as exc:
            return exc.code
        raise AssertionError(f"{verb} {wire!r:.200} was accepted: {reply!r:.200}")

    def acquire(self, client: str) -> str:
        return self.call("acquire", {"v": 1, "client": client})["lease"]

    def reset(self, lease: str, seed: int | None = None, rid: str | None = None, options=None) -> dict:
        rid = rid or secrets.token_hex(4)
        return self.call("reset", {"v": 1, "lease": lease, "rid": rid, "seed": seed, "options": options})

    def step(self, lease: str, episode: int, t: int, action) -> dict:
        return self.call("step", {"v": 1, "lease": lease, "episode": episode, "t": t, "action": action})

    def status(self) -> dict:
        return self.call("status", {"v": 1})

    def release(self, lease: str) -> dict:
        return self.call("release", {"v": 1, "lease": lease})

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def raw():
    """raw(served) -> Raw; closed when the test ends."""
    made = []

    def make(served: Served) -> Raw:
        client = Raw(served)
        made.append(client)
        return client

    yield make
    for client in made:
        client.close()


def array(wire: dict) -> np.ndarray:
    return ndarray.decode(wire)
