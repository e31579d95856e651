"""Serve any gymnasium.Env over Zenoh (protocol v1, schemas/PROTOCOL.md), and use one remotely.

`python -m envserver serve ENV --key rlenv/NAME` serves an env; `RemoteEnv("rlenv/NAME")` is a
gymnasium.Env backed by it; `envserver.launch.start_server` runs a server as a subprocess.

The subpackages: `wire` (every message encoded and decoded, no Zenoh), `server` (serving an
env), `client` (`RemoteEnv`), `bench` (the benchmarks).
"""

from envserver.errors import NoReply, ProtocolError, ServerGone

__all__ = ["NoReply", "ProtocolError", "RemoteEnv", "ServerGone"]


def __getattr__(name: str):
    # RemoteEnv pulls in Zenoh; importing the protocol alone should not.
    if name == "RemoteEnv":
        from envserver.client import RemoteEnv

        return RemoteEnv
    raise AttributeError(name)
