"""`RemoteEnv`: a served env as a local `gymnasium.Env`.

It reads the spec (checking `v` first), declares its liveliness token `<prefix>/clients/<client>`
before acquiring, holds the lease and renews it from a background thread every `ttl_s / 3`.
`reset` draws a fresh `rid`, `step` sends the current `(episode, t)`; when no reply comes within
the spec's bound + 2 s, or the server answers `timeout`, the same request is sent again (same
`rid`, same `(episode, t)`), which the exactly-once rules make safe; after `retries` more tries
the last error is raised. Error replies raise their typed exception (`envserver.errors`); a
server whose alive token disappears raises `ServerGone` for the pending call and every later one.

Rendering: only `rgb_array` is advertised (frames travel as arrays; a remote window is not ours
to open), and `render_mode` is passed through: `RemoteEnv(..., render_mode="rgb_array")` makes
`render()` fetch the server's last frame; the server must have been started with an env that
renders rgb arrays.

Actions are cast to the action space's dtype before they are sent (a float64 policy output for a
float32 box is the common case); shapes and values are the server's to check.

`connect` takes one endpoint string or a list of them; anything else raises `BadEndpoint` at once.
"""

from __future__ import annotations

import atexit
import logging
import secrets
import threading

import gymnasium

from envserver.client.connection import DEFAULT_TIMEOUT_S, Connection
from envserver.errors import NoReply, ProtocolError, ShapeMismatch, Timeout, endpoint_list
from envserver.wire import protocol
from envserver.wire.space_values import Decoder, Encoder
from envserver.wire.values import Encoded

log = logging.getLogger("envserver")
SLACK_S = 2.0  # §8: a client waits the spec's bound + 2 s


class RemoteEnv(gymnasium.Env):
    def __init__(
        self,
        prefix: str,
        connect: str | list[str] | None = None,
        client: str | None = None,
        zenoh_config: str | None = None,
        render_mode: str | None = None,
        retries: int = 2,
        wait_s: float = 10.0,
    ):
        connect = endpoint_list(connect, "connect")  # before anything is opened that would need closing
        self.prefix = prefix
        self.client = client or f"py-{secrets.token_hex(6)}"
        self.retries = retries
        self._closed = False
        self._token = None
        self._renewer: threading.Thread | None = None
        self._stop = threading.Event()
        self.conn = Connection(prefix, connect, zenoh_config, wait_s)
        try:
            self._setup(render_mode)
        except BaseException:
            self.conn.close()
            raise
        atexit.register(self.close)  # release the lease of a script that forgot to

    def _setup(self, render_mode: str | None) -> None:
        spec = protocol.EnvSpec.from_wire(self.conn.request("spec", protocol.SpecRequest(protocol.VERSION).to_wire()))
        self.remote_spec = spec
        self.spec_sha256 = protocol.spec_hash(spec)
        self.observation_space = spec.observation_space
        self.action_space = spec.action_space
        modes = [m for m in spec.metadata.get("render_modes", []) if m == "rgb_array"]
        self.metadata = {**spec.metadata, "render_modes": modes, "render_fps": spec.render_fps}
        if render_mode is not None and render_mode not in modes:
            raise ValueError(f"render_mode {render_mode!r} is not served; use one of {modes} or None")
        self.render_mode = render_mode
        self._obs = Decoder(spec.observation_space, "obs")
        self._act = Encoder(spec.action_space)
        self.conn.set_timeout("reset", spec.timeouts.reset_s + SLACK_S)
        self.conn.set_timeout("step", spec.timeouts.step_s + SLACK_S)
        for verb in ("status", "acquire", "release", "render"):
            self.conn.set_timeout(verb, DEFAULT_TIMEOUT_S)
        self._token = self.conn.session.liveliness().declare_token(f"{self.prefix}/clients/{self.client}")
        self._episode: int | None = None
        self._t = 0
        self._acquire()
        self._renewer = threading.Thread(target=self._renew_loop, name="lease-renewer", daemon=True)
        self._renewer.start()

    # -- lease ---------------------------------------------------------------------------------

    def _acquire(self) -> None:
        reply = protocol.AcquireReply.from_wire(
            self.conn.request("acquire", protocol.AcquireRequest(protocol.VERSION, self.client).to_wire())
        )
        self.lease, self.ttl_s = reply.lease, reply.ttl_s

    def _renew_loop(self) -> None:
        while not self._stop.wait(self.ttl_s / 3):
            try:
                old = self.lease
                self._acquire()
                if self.lease != old:
                    log.warning("lease on %s was lost and granted anew: the episode is gone, reset", self.prefix)
            except Exception as exc:
                if self.conn.gone:
                    return
                log.warning("renewing the lease on %s failed: %s", self.prefix, exc)

    @property
    def episode(self) -> int | None:
        """The server's id of the current episode (None before the first reset)."""
        return self._episode

    @property
    def t(self) -> int:
        """The index of the current observation: what the next step answers."""
        return self._t

    def encode_action(self, action: object) -> object:
        """The wire form of an action, cast to the action space's dtype."""
        try:
            return self._act(action)
        except ValueError as exc:
            raise ShapeMismatch(f"{exc}; send an action of the action space {self.action_space}") from None

    # -- gymnasium API -------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None and not 0 <= seed < 2**64:
            raise ValueError(f"seed {seed} must be an unsigned 64-bit int")
        rid = secrets.token_hex(8)
        request = protocol.ResetRequest(protocol.VERSION, self.lease, rid, seed, options)
        reply = protocol.ResetReply.from_wire(self._call("reset", request), raw=("obs",))
        self._episode, self._t = reply.episode, reply.t
        obs, _ = self._obs.parse(reply.obs)
        return obs, reply.info

    def step(self, action):
        wire_action = self.encode_action(action)
        episode = self._episode if self._episode is not None else 0
        request = protocol.StepRequest(protocol.VERSION, self.lease, episode, self._t, Encoded(wire_action))
        reply = protocol.StepReply.from_wire(self._call("step", request), raw=("obs",))
        self._t = reply.t
        obs, _ = self._obs.parse(reply.obs)
        return obs, reply.reward, reply.terminated, reply.truncated, reply.info

    def render(self):
        if self.render_mode is None:
            return None
        wire = self.conn.request("render", protocol.RenderRequest(protocol.VERSION).to_wire())
        return protocol.RenderReply.from_wire(wire).frame

    def status(self) -> protocol.Status:
        return protocol.Status.from_wire(
            self.conn.request("status", protocol.StatusRequest(protocol.VERSION).to_wire())
        )

    def close(self):
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self.close)
        self._stop.set()
        if self._renewer is not None:
            self._renewer.join(timeout=DEFAULT_TIMEOUT_S)
        if not self.conn.gone and getattr(self, "lease", None) is not None:
            try:
                self.conn.request("release", protocol.ReleaseRequest(protocol.VERSION, self.lease).to_wire())
            except ProtocolError as exc:
                log.info("release on %s: %s", self.prefix, exc)
            except Exception as exc:
                log.warning("release on %s failed: %s", self.prefix, exc)
        if self._token is not None:
            self._token.undeclare()
        self.conn.close()

    # -- retries -------------------------------------------------------------------------------

    def _call(self, verb: str, request: protocol.Message) -> dict:
        payload = protocol.encode(request)
        attempt = 0
        while True:
            try:
                return self.conn.request_bytes(verb, payload)
            except (NoReply, Timeout) as exc:
                if attempt >= self.retries:
                    raise
                attempt += 1
                log.warning("%s on %s: %s; retrying the same request", verb, self.prefix, exc)
