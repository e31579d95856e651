"""Every message of PROTOCOL.md as a typed dataclass, with canonical encoding and checked decoding.

A message's fields are declared in the order its schema lists them, so `to_wire` writes the
canonical map (every key, nil for an absent optional, floats as float 64) and `encode` its bytes.
`from_wire` runs the "v" and "field types" checks of §6: a versioned message (one with `v`) checks
`v` before anything else (missing or not an int: `bad_request`; another int:
`unsupported_version`), then every field in order; unknown keys are ignored.

Values that only a space can interpret stay generic here: `obs`, `info`, `metadata` and `frame`
decode with their ndarrays as numpy arrays (`values.from_wire`), and a request's `action` stays as
sent (`RAW`) so the server can check it against its action space after the lease and `(episode, t)`
checks, in the order §6 gives. A client that knows the spaces passes `raw=("obs",)` and decodes
the observation with `space_values.Decoder`.
"""

from __future__ import annotations

import dataclasses
import hashlib
from typing import Any, ClassVar

import msgpack

from envserver.errors import BadRequest, ProtocolError, UnsupportedVersion
from envserver.wire import fields as k

VERSION = 1
ENCODING = "application/msgpack"
DEFAULT_MAX_REQUEST_BYTES = 16 * 1024 * 1024
_MISSING = object()


def _f(kind: k.Kind) -> Any:
    return dataclasses.field(metadata={"kind": kind})


class Message:
    """Base of every message; subclasses are made with `@message`."""

    FIELDS: ClassVar[tuple[tuple[str, k.Kind], ...]] = ()
    DECODERS: ClassVar[tuple] = ()  # (name, kind.decode, kind): FIELDS unpacked once, for the hot path
    ENCODERS: ClassVar[tuple] = ()  # (name, kind.encode)
    VERSIONED: ClassVar[bool] = False

    def to_wire(self) -> dict:
        return {name: encode(getattr(self, name)) for name, encode in self.ENCODERS}

    @classmethod
    def from_wire(cls, value: object, what: str | None = None, raw: tuple[str, ...] = ()):
        if not isinstance(value, dict):
            raise BadRequest(f"{what or cls.__name__} must be a map, got {type(value).__name__}")
        if cls.VERSIONED:
            check_version(value)
        got = []
        get = value.get
        for name, decode, kind in cls.DECODERS:
            x = get(name, _MISSING)
            if x is _MISSING:
                if not kind.optional:
                    path = f"{what}.{name}" if what else name
                    raise BadRequest(f"missing field '{path}' ({kind.name}); see PROTOCOL.md for {cls.__name__}")
                x = None
            got.append(x if raw and name in raw else decode(x, f"{what}.{name}" if what else name))
        return cls(*got)


def message(cls: type) -> type:
    cls = dataclasses.dataclass(cls)
    cls.FIELDS = tuple((f.name, f.metadata["kind"]) for f in dataclasses.fields(cls))
    cls.DECODERS = tuple((name, kind.decode, kind) for name, kind in cls.FIELDS)
    cls.ENCODERS = tuple((name, kind.encode) for name, kind in cls.FIELDS)
    cls.VERSIONED = bool(cls.FIELDS) and cls.FIELDS[0][0] == "v"
    return cls


def check_version(value: dict) -> None:
    v = value.get("v")
    if type(v) is not int:
        raise BadRequest(f"field 'v' must be an int (the protocol version, {VERSION}), got {type(v).__name__}")
    if v != VERSION:
        raise UnsupportedVersion(f"protocol version {v} is not supported; envserver speaks v{VERSION}")


# -- requests and replies, in the order of PROTOCOL.md §1 --------------------------------------


@message
class SpecRequest(Message):
    v: int = _f(k.UINT)


@message
class Timeouts(Message):
    reset_s: float = _f(k.FLOAT)
    step_s: float = _f(k.FLOAT)


@message
class EnvSpec(Message):
    v: int = _f(k.UINT)
    boot: str = _f(k.STR)
    name: str = _f(k.STR)
    observation_space: Any = _f(k.SPACE)
    action_space: Any = _f(k.SPACE)
    reward_range: list = _f(k.FLOAT_PAIR)
    max_episode_steps: int | None = _f(k.optional(k.UINT))
    render_fps: float | None = _f(k.optional(k.FLOAT))
    clip_actions: bool = _f(k.BOOL)
    timeouts: Timeouts = _f(k.nested(Timeouts))
    metadata: dict = _f(k.MAP)
    constraints: list = _f(k.CONSTRAINTS)


@message
class StatusRequest(Message):
    v: int = _f(k.UINT)


@message
class Status(Message):
    boot: str = _f(k.STR)
    holder: str | None = _f(k.optional(k.STR))
    episode: int | None = _f(k.optional(k.UINT))
    t: int | None = _f(k.optional(k.UINT))
    busy: bool = _f(k.BOOL)


@message
class AcquireRequest(Message):
    v: int = _f(k.UINT)
    client: str = _f(k.CLIENT)


@message
class AcquireReply(Message):
    lease: str = _f(k.STR)
    ttl_s: float = _f(k.FLOAT)


@message
class ResetRequest(Message):
    v: int = _f(k.UINT)
    lease: str = _f(k.STR)
    rid: str = _f(k.RID)
    seed: int | None = _f(k.optional(k.UINT64))
    options: dict | None = _f(k.optional(k.MAP))


@message
class ResetReply(Message):
    episode: int = _f(k.UINT)
    t: int = _f(k.UINT)
    obs: Any = _f(k.VALUE)
    info: dict = _f(k.MAP)


@message
class StepRequest(Message):
    v: int = _f(k.UINT)
    lease: str = _f(k.STR)
    episode: int = _f(k.UINT)
    t: int = _f(k.UINT)
    action: Any = _f(k.RAW)


@message
class StepReply(Message):
    episode: int = _f(k.UINT)
    t: int = _f(k.UINT)
    obs: Any = _f(k.VALUE)
    reward: float = _f(k.FLOAT)
    terminated: bool = _f(k.BOOL)
    truncated: bool = _f(k.BOOL)
    info: dict = _f(k.MAP)


@message
class RenderRequest(Message):
    v: int = _f(k.UINT)


@message
class RenderReply(Message):
    frame: Any = _f(k.NDARRAY)


@message
class ReleaseRequest(Message):
    v: int = _f(k.UINT)
    lease: str = _f(k.STR)


@message
class ReleaseReply(Message):
    pass


@message
class StepItem(Message):
    i: int = _f(k.UINT)
    episode: int = _f(k.UINT)
    t: int = _f(k.UINT)
    action: Any = _f(k.RAW)


@message
class StepBatchRequest(Message):
    v: int = _f(k.UINT)
    lease: str = _f(k.STR)
    steps: list = _f(k.list_of(k.nested(StepItem)))


@message
class Error(Message):
    code: str = _f(k.STR)
    message: str = _f(k.STR)

    @classmethod
    def of(cls, exc: ProtocolError) -> Error:
        return cls(exc.code, exc.message)


@message
class BatchResult(Message):
    i: int = _f(k.UINT)
    reply: StepReply | None = _f(k.optional(k.nested(StepReply)))
    error: Error | None = _f(k.optional(k.nested(Error)))


@message
class StepBatchReply(Message):
    results: list = _f(k.list_of(k.nested(BatchResult)))


MESSAGES: dict[str, type[Message]] = {
    cls.__name__: cls
    for cls in (
        SpecRequest,
        EnvSpec,
        StatusRequest,
        Status,
        AcquireRequest,
        AcquireReply,
        ResetRequest,
        ResetReply,
        StepRequest,
        StepReply,
        RenderRequest,
        RenderReply,
        ReleaseRequest,
        ReleaseReply,
        StepBatchRequest,
        StepBatchReply,
        Error,
    )
}


# -- bytes -------------------------------------------------------------------------------------


def pack(wire: object) -> bytes:
    """Canonical msgpack bytes of a wire value (str as str, bytes as bin)."""
    return msgpack.packb(wire, use_bin_type=True)


def encode(msg: Message) -> bytes:
    return pack(msg.to_wire())


def unpack(payload: bytes | None, max_bytes: int = DEFAULT_MAX_REQUEST_BYTES) -> dict:
    """The msgpack map of a payload: the "decode" check of §6."""
    if not payload:
        raise BadRequest("empty payload; send a msgpack map")
    if len(payload) > max_bytes:
        raise BadRequest(f"payload of {len(payload)} bytes is over this server's limit of {max_bytes}")
    try:
        value = msgpack.unpackb(payload, raw=False)
    except Exception as exc:  # msgpack raises several unrelated types for bad input
        raise BadRequest(f"payload is not valid msgpack ({type(exc).__name__}: {exc})") from None
    if not isinstance(value, dict):
        raise BadRequest(f"payload must be a msgpack map, got {type(value).__name__}")
    return value


def decode(cls: type[Message], payload: bytes | None, max_bytes: int = DEFAULT_MAX_REQUEST_BYTES, raw=()):
    return cls.from_wire(unpack(payload, max_bytes), raw=raw)


def decode_step(payload: bytes | None, max_bytes: int = DEFAULT_MAX_REQUEST_BYTES) -> StepRequest:
    """`decode(StepRequest, ...)` with the well-formed request checked in one pass; anything else
    goes through the field-by-field checks, which word the refusal."""
    value = unpack(payload, max_bytes)
    v, lease, episode, t = value.get("v"), value.get("lease"), value.get("episode"), value.get("t")
    if (
        v == VERSION
        and type(v) is int
        and type(lease) is str
        and type(episode) is int
        and type(t) is int
        and episode >= 0
        and t >= 0
        and "action" in value
    ):
        return StepRequest(v, lease, episode, t, value["action"])
    return StepRequest.from_wire(value)


def decode_step_batch(payload: bytes | None, max_bytes: int = DEFAULT_MAX_REQUEST_BYTES) -> StepBatchRequest:
    """`decode(StepBatchRequest, ...)`, one pass over well-formed items as `decode_step` does."""
    lease, items = step_batch_items(payload, max_bytes)
    return StepBatchRequest(VERSION, lease, [StepItem(*item) for item in items])


def step_batch_items(payload: bytes | None, max_bytes: int = DEFAULT_MAX_REQUEST_BYTES) -> tuple[str, list[tuple]]:
    """`decode_step_batch` as the server uses it: the lease and each item as a tuple
    `(i, episode, t, action)`, with no object made per item."""
    value = unpack(payload, max_bytes)
    v, lease, steps = value.get("v"), value.get("lease"), value.get("steps")
    if v == VERSION and type(v) is int and type(lease) is str and type(steps) is list:
        items = []
        for x in steps:
            if type(x) is not dict:
                break
            i, episode, t = x.get("i"), x.get("episode"), x.get("t")
            if not (type(i) is int and type(episode) is int and type(t) is int and "action" in x):
                break
            if i < 0 or episode < 0 or t < 0:
                break
            items.append((i, episode, t, x["action"]))
        else:
            return lease, items
    req = StepBatchRequest.from_wire(value)
    return req.lease, [(item.i, item.episode, item.t, item.action) for item in req.steps]


def spec_hash(spec: EnvSpec) -> str:
    """SHA-256 (hex) of the canonical EnvSpec with `boot` = "" (§4): names an env across restarts."""
    wire = spec.to_wire()
    wire["boot"] = ""
    return hashlib.sha256(pack(wire)).hexdigest()
