"""Using a served env: `RemoteEnv`, a `gymnasium.Env` backed by a server, and `Connection`, its
Zenoh session to one env prefix (requests with typed errors, the server's liveliness)."""

from envserver.client.connection import Connection
from envserver.client.remote_env import RemoteEnv

__all__ = ["Connection", "RemoteEnv"]
