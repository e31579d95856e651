"""What each key of PROTOCOL.md §1 does: checks in the order of §6, semantics of §7 and §8.

`Service` knows nothing of Zenoh: each handler gets the request payload and a `reply` object with
`ok(bytes)` and `err(ProtocolError)` (each answers at most once; later calls do nothing, which is
how a `timeout` sent by the watchdog and the late result coexist). `reset`, `step` and `render`
must run on the env's own thread; `spec`, `status`, `acquire` and `release` run on any thread,
also while the env is busy, and take only the state lock.

Decisions the protocol leaves open (see also `state.py`):
- `--seed S` seeds the first reset after start when that request's seed is nil; later nil seeds
  do not reseed, as §7 says.
- `info` keeps the env's order; `is_success` (coerced to bool) is put first when the env has
  none; `termination`, when the episode ends and the env set none, is "terminated" if terminated
  (also when truncated at the same step), else "time_limit"; `applied_action` is added only when
  clipping changed the action.
- An env that raises in `step` leaves the episode where it was: nothing is cached, so a retry of
  the same `(episode, t)` runs the step again. An env that raises in `reset` leaves the lease
  without an episode (`not_reset` until a reset succeeds).
- `render` runs `env.render()` on the env thread; an env made without an rgb render mode answers
  `internal` with what to pass instead.
"""

from __future__ import annotations

import logging
import time

import gymnasium
import numpy as np

from envserver.errors import Internal, NotReset, ProtocolError
from envserver.server.recorder import Recorder
from envserver.server.state import State
from envserver.server.watchdog import Watchdog
from envserver.wire import protocol
from envserver.wire.replies import ReplyWriter, info_wire
from envserver.wire.space_values import Decoder, Encoder

log = logging.getLogger("envserver")
_monotonic = time.monotonic  # the step path reads the clock twice per step


class Service:
    def __init__(
        self,
        env: gymnasium.Env,
        spec: protocol.EnvSpec,
        state: State,
        watchdog: Watchdog,
        recorder: Recorder | None = None,
        seed: int | None = None,
        max_request_bytes: int = protocol.DEFAULT_MAX_REQUEST_BYTES,
    ):
        self.env = env
        self.spec = spec
        self.state = state
        self.watchdog = watchdog
        self.recorder = recorder
        self.max_bytes = max_request_bytes
        self._startup_seed = seed
        self._spec_bytes = protocol.encode(spec)
        self._writer = ReplyWriter(spec.observation_space)
        self._action_encoder = Encoder(spec.action_space)
        self.action_decoder = Decoder(spec.action_space, "action", clip=spec.clip_actions)
        self._reset_s = spec.timeouts.reset_s
        self._step_s = spec.timeouts.step_s
        self._reset_late = f"reset took longer than the spec's reset_s = {self._reset_s} s; retry with the same rid"
        self._step_late = (
            f"step took longer than the spec's step_s = {self._step_s} s; retry with the same (episode, t)"
        )

    # -- any thread ----------------------------------------------------------------------------

    def spec_request(self, reply, payload: bytes | None) -> None:
        protocol.decode(protocol.SpecRequest, payload, self.max_bytes)
        reply.ok(self._spec_bytes)

    def status(self, reply, payload: bytes | None) -> None:
        protocol.decode(protocol.StatusRequest, payload, self.max_bytes)
        with self.state.lock:
            holder, episode, t, busy = self.state.status(time.monotonic())
        reply.ok(protocol.encode(protocol.Status(self.spec.boot, holder, episode, t, busy)))

    def acquire(self, reply, payload: bytes | None) -> None:
        req = protocol.decode(protocol.AcquireRequest, payload, self.max_bytes)
        with self.state.lock:
            lease = self.state.acquire(req.client, time.monotonic())
        reply.ok(protocol.encode(protocol.AcquireReply(lease, self.state.ttl_s)))

    def release(self, reply, payload: bytes | None) -> None:
        req = protocol.decode(protocol.ReleaseRequest, payload, self.max_bytes)
        with self.state.lock:
            self.state.check_lease(req.lease, time.monotonic())
            self.state.end_lease()
        reply.ok(protocol.encode(protocol.ReleaseReply()))

    def expire_leases(self) -> None:
        with self.state.lock:
            self.state.expire(time.monotonic())

    def holder_gone(self, client: str) -> None:
        with self.state.lock:
            if self.state.holder_gone(client):
                log.info("client %s disappeared: its lease ended", client)

    # -- the env thread ------------------------------------------------------------------------

    def reset(self, reply, payload: bytes | None) -> None:
        req = protocol.decode(protocol.ResetRequest, payload, self.max_bytes)
        started = time.monotonic()
        with self.state.lock:
            self.state.check_lease(req.lease, started)
            cached = self.state.cached_reset(req.rid)
            if cached is not None:
                self.state.refresh(started)
                reply.ok(cached)
                return
            generation = self.state.begin(started)
            episode = self.state.new_episode_id()
            if self.recorder is not None:
                self.recorder.abandon()
        seed = req.seed if req.seed is not None else self._startup_seed
        self._startup_seed = None
        self.watchdog.watch(reply, started + self._reset_s, self._reset_late)
        result = obs = info = None
        try:
            obs, raw_info = self.env.reset(seed=seed, options=req.options)
            info = info_wire(raw_info, False, False, None)
            result = self._writer.reset(episode, 0, obs, self._writer.pack(info))
        finally:
            self.watchdog.clear()
            with self.state.lock:
                installed = self.state.finish_reset(generation, req.rid, episode, result, time.monotonic())
                if installed and self.recorder is not None:
                    self.recorder.begin(episode, seed, obs, info)
        reply.ok(result)

    def step(self, reply, payload: bytes | None) -> None:
        req = protocol.decode_step(payload, self.max_bytes)
        self.step_request(reply, req.lease, req.episode, req.t, req.action)

    def step_item(self, reply, item: tuple) -> None:
        """An item of `step_batch`: `(lease, episode, t, action, checked action or None)`."""
        self.step_request(reply, *item)

    def step_request(self, reply, lease: str, episode: int, t: int, raw_action: object, checked: object = None) -> None:
        """A decoded step, from `<prefix>/step` or an item of `step_batch`; `checked` is the action
        when its batch checked it already (`Decoder.many`: only an action accepted unchanged)."""
        started = _monotonic()
        state = self.state
        with state.lock:
            state.check_lease(lease, started)
            cached = state.check_step(episode, t)
            if cached is not None:
                state.refresh(started)
                reply.ok(cached)
                return
            if checked is None:
                action = self.action_decoder(raw_action)
                checked, clipped = action.value, action.clipped
            else:
                clipped = False
            generation = state.begin(started)
        asked = (episode, t)
        watchdog = self.watchdog
        watchdog.watch(reply, started + self._step_s, self._step_late)
        result = obs = info = None
        reward, terminated, truncated = 0.0, False, False
        try:
            obs, reward, terminated, truncated, raw_info = self.env.step(checked)
            reward, terminated, truncated = float(reward), bool(terminated), bool(truncated)
            writer = self._writer
            if self.recorder is None and not clipped:
                result = writer.step_with_info(episode, t + 1, obs, reward, terminated, truncated, raw_info)
            else:
                applied = self._action_encoder(checked) if clipped else None
                if self.recorder is None:
                    info_bytes = writer.info(raw_info, terminated, truncated, applied)
                else:  # the recorder keeps the wire form
                    info = info_wire(raw_info, terminated, truncated, applied)
                    info_bytes = writer.pack(info)
                result = writer.step(episode, t + 1, obs, reward, terminated, truncated, info_bytes)
        finally:
            watchdog.clear()
            with state.lock:
                installed = state.finish_step(generation, asked, result, terminated or truncated, _monotonic())
                if installed and self.recorder is not None:
                    self.recorder.add(checked, obs, reward, terminated, truncated, info)
        reply.ok(result)

    def render(self, reply, payload: bytes | None) -> None:
        protocol.decode(protocol.RenderRequest, payload, self.max_bytes)
        with self.state.lock:
            if not self.state.ever_reset:
                raise NotReset("no frame yet: render works once the server has done its first reset")
        frame = self.env.render()
        if frame is None:
            raise Internal('the env rendered nothing; serve it with --env-kwargs \'{"render_mode": "rgb_array"}\'')
        frame = np.asarray(frame)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise Internal(f"the env's frame is {frame.dtype} {list(frame.shape)}, not uint8 [H, W, 3]")
        reply.ok(protocol.encode(protocol.RenderReply(frame)))

    def close(self) -> None:
        """Shutdown, on the env thread: file the episode in progress, close the env."""
        if self.recorder is not None:
            with self.state.lock:
                self.recorder.abandon()
        self.env.close()


def guarded(handler, reply, payload: bytes | None) -> None:
    """Run a handler; a refusal becomes its error reply, anything unexpected an `internal` one."""
    try:
        handler(reply, payload)
    except Exception as exc:
        refuse(reply, exc, getattr(handler, "__name__", "handler"))


def refuse(reply, exc: Exception, what: str) -> None:
    """What `guarded` answers for `exc`, raised by the handler named `what`."""
    if isinstance(exc, ProtocolError):
        reply.err(exc)
        return
    log.error("%s failed", what, exc_info=exc)
    reply.err(Internal(f"the env raised {type(exc).__name__}: {exc}"))
