"""The canonical bytes of the reset and step replies, written directly from the env's values.

`protocol.encode(StepReply(...))` builds the wire maps first (a dict per ndarray, a dict per
message) and lets msgpack walk them; on the step path that walk costs more than the Mock's own
step. A `ReplyWriter` is compiled once per observation space instead: everything a reply holds
except the changing values (keys, map and array headers, each ndarray's dtype, shape and `bin`
header) is packed once, so a reply is a join of constant chunks and the arrays' bytes. The bytes
are exactly those of `protocol.encode` (tests/py/test_replies.py holds every space and value
kind to that). An observation whose space is a Box-like space or a Dict of them, with every array
already of the space's dtype and shape (the usual env), is written in one loop with no call per
leaf; anything else takes the leaf-by-leaf writer.

`info` is written as `values.to_wire` would have it, with the server's additions of PROTOCOL.md
§7 (`is_success` first when the env has none, `termination`, `applied_action`); the usual info
(str keys, scalars and arrays) takes a flat loop, anything else goes through `values.to_wire`.

A writer keeps a msgpack packer and is used by one thread at a time (its env's).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

import msgpack
import numpy as np
from gymnasium import spaces

from envserver.wire import ndarray, values
from envserver.wire.space_values import array_form

_F64 = struct.Struct(">d")
_SMALL_UINT = [bytes((n,)) for n in range(128)]
_TRUE, _FALSE, _NIL = b"\xc3", b"\xc2", b"\xc0"
_INT_RANGE = (-(2**63), 2**64)
# Values the packer writes as `values.to_wire` leaves them (exact types only: subclasses may
# stringify differently, so they take the general path).
_PLAIN = frozenset((bool, float, str, bytes, type(None)))


def pack(value: object) -> bytes:
    return msgpack.packb(value, use_bin_type=True)


def uint(n: int) -> bytes:
    """msgpack's smallest encoding of an unsigned int, as `msgpack.packb` writes it."""
    if n < 128:
        return _SMALL_UINT[n]
    if n < 0x100:
        return b"\xcc" + n.to_bytes(1, "big")
    if n < 0x10000:
        return b"\xcd" + n.to_bytes(2, "big")
    if n < 0x100000000:
        return b"\xce" + n.to_bytes(4, "big")
    return b"\xcf" + n.to_bytes(8, "big")


def f64(x: float) -> bytes:
    return b"\xcb" + _F64.pack(x)


Writer = Callable[[object, list], None]


def _leaf_prefix(name: str, shape: list[int], nbytes: int) -> bytes:
    """An ndarray's canonical map up to its data: `{dtype, shape, data: <bin header>}`."""
    whole = pack({"dtype": name, "shape": shape, "data": bytes(nbytes)})
    return whole[: len(whole) - nbytes]


def _writer(space: spaces.Space, what: str) -> Writer:
    # The checks and messages are space_values.Encoder's: an env value that cannot fit its space
    # fails the same way on either path.
    if isinstance(space, (spaces.Box, spaces.MultiDiscrete, spaces.MultiBinary)):
        name, dt, shape = array_form(space, what)
        shape_list = list(shape)
        prefix = _leaf_prefix(name, shape_list, math.prod(shape) * dt.itemsize)

        def array(value: object, out: list) -> None:
            arr = np.asarray(value, dtype=dt)
            if arr.shape != shape:
                raise ValueError(f"{what} has shape {list(arr.shape)}, the space's is {shape_list}")
            out.append(prefix)
            # A C-contiguous array joins as a view: its bytes are copied once, into the reply.
            out.append(arr.data if arr.flags.c_contiguous else arr.tobytes())

        return array
    if isinstance(space, spaces.Discrete):

        def discrete(value: object, out: list) -> None:
            out.append(pack(int(value)))

        return discrete
    if isinstance(space, spaces.Dict):
        subs = [(pack(k), _writer(s, f"{what}[{k!r}]"), k) for k, s in space.spaces.items()]
        header = _map_header(len(subs))

        def mapping(value: object, out: list) -> None:
            out.append(header)
            for key_bytes, write, key in subs:
                out.append(key_bytes)
                write(value[key], out)

        return mapping
    if isinstance(space, spaces.Tuple):
        items = [_writer(s, f"{what}[{i}]") for i, s in enumerate(space.spaces)]
        header = _array_header(len(items))

        def sequence(value: object, out: list) -> None:
            if len(value) != len(items):
                raise ValueError(f"{what} has {len(value)} items, the space has {len(items)}")
            out.append(header)
            for write, v in zip(items, value, strict=True):
                write(v, out)

        return sequence
    raise ValueError(f"{what}: space {space!r} has no protocol form")


_WHOLE = object()  # a leaf that is the whole observation (a Box-like space)


# Up to this size an array's bytes are copied out (`tobytes`), above it joined as a view: numpy
# makes a small copy faster than a memoryview.
_COPY_MAX = 4096


def _flat_leaves(space: spaces.Space) -> list[tuple[bytes, object, np.dtype, tuple, bool]] | None:
    """A Box-like space, or a Dict of them, as `(constant bytes before the data, key, dtype,
    shape, whether to copy)` per leaf: the layout `ReplyWriter` writes without a call per leaf.
    None otherwise."""
    array_like = (spaces.Box, spaces.MultiDiscrete, spaces.MultiBinary)
    if isinstance(space, array_like):
        subs = [(_WHOLE, space)]
    elif isinstance(space, spaces.Dict) and all(isinstance(s, array_like) for s in space.spaces.values()):
        subs = list(space.spaces.items())
    else:
        return None
    leaves = []
    for j, (key, sub) in enumerate(subs):
        name, dt, shape = array_form(sub, "value" if key is _WHOLE else f"value[{key!r}]")
        nbytes = math.prod(shape) * dt.itemsize
        head = b"" if key is _WHOLE else (_map_header(len(subs)) if j == 0 else b"") + pack(key)
        leaves.append((head + _leaf_prefix(name, list(shape), nbytes), key, dt, shape, nbytes <= _COPY_MAX))
    return leaves


_FIXMAP = [bytes((0x80 | n,)) for n in range(16)]
_FIXARRAY = [bytes((0x90 | n,)) for n in range(16)]


def _map_header(n: int) -> bytes:
    return _FIXMAP[n] if n < 16 else msgpack.Packer().pack_map_header(n)


def _array_header(n: int) -> bytes:
    return _FIXARRAY[n] if n < 16 else msgpack.Packer().pack_array_header(n)


def info_wire(raw: object, terminated: bool, truncated: bool, applied: object) -> dict:
    """The info map a reply carries (PROTOCOL.md §7), in wire form."""
    if type(raw) is dict:
        info = {}
        for k, v in raw.items():
            kind = type(v)
            if kind in _PLAIN or (kind is int and _INT_RANGE[0] <= v < _INT_RANGE[1]):
                pass
            elif kind is np.ndarray:
                v = ndarray.encode_lossy(v)
            else:
                v = values.to_wire(v)
            info[k if type(k) is str else str(k)] = v
    elif isinstance(raw, dict):
        info = values.to_wire(raw)
    else:
        info = {"info": values.to_wire(raw)}
    if "is_success" in info:
        info["is_success"] = bool(info["is_success"])
    else:
        info = {"is_success": False, **info}
    if (terminated or truncated) and not isinstance(info.get("termination"), str):
        info["termination"] = "terminated" if terminated else "time_limit"
    if applied is not None:
        info["applied_action"] = applied
    return info


_STEP_HEAD = b"\x87" + pack("episode")
_RESET_HEAD = b"\x84" + pack("episode")
_K_T, _K_OBS, _K_REWARD = pack("t"), pack("obs"), pack("reward")
_K_TERMINATED, _K_TRUNCATED, _K_INFO = pack("terminated"), pack("truncated"), pack("info")
_K_IS_SUCCESS, _K_TERMINATION = pack("is_success"), pack("termination")
_ENDED = {True: pack("terminated"), False: pack("time_limit")}
_K_REWARD_F64 = _K_REWARD + b"\xcb"
# The bytes from `terminated` to the info map's key, for (terminated, truncated) as 0 to 3.
_FLAGS = [
    _K_TERMINATED + (_TRUE if done else _FALSE) + _K_TRUNCATED + (_TRUE if cut else _FALSE) + _K_INFO
    for cut in (False, True)
    for done in (False, True)
]
_CACHE_MAX = 256  # info keys and array layouts remembered; an env that invents keys per step stays bounded


class ReplyWriter:
    """Canonical `StepReply` / `ResetReply` bytes for one observation space."""

    def __init__(self, observation_space: spaces.Space):
        self._obs = _writer(observation_space, "value")
        self._leaves = _flat_leaves(observation_space)
        self._packer = msgpack.Packer(use_bin_type=True)
        self._keys: dict[str, bytes] = {}
        self._layouts: dict[tuple, bytes] = {}

    def info(self, raw: object, terminated: bool, truncated: bool, applied: object) -> bytes:
        """The bytes of `info_wire(...)`; the usual info (str keys, bools, floats, strs, arrays of
        protocol dtypes) is written directly, with the keys' bytes and array headers remembered."""
        fast = self._info_chunks(raw, terminated, truncated) if applied is None else None
        if fast is None:
            return self._packer.pack(info_wire(raw, terminated, truncated, applied))
        return b"".join(fast)

    def _info_chunks(self, raw: object, terminated: bool, truncated: bool) -> list | None:
        if type(raw) is not dict:
            return None
        out = [b""]  # the map header, once the count is known
        keys, layouts = self._keys, self._layouts
        success = termination = False
        for k, v in raw.items():
            if type(k) is not str:
                return None
            kind = type(v)
            if kind is bool:
                value = _TRUE if v else _FALSE
            elif kind is float:
                value = f64(v)
            elif kind is np.ndarray:
                head = layouts.get((v.dtype, v.shape))
                if head is None and (head := self._layout(v)) is None:
                    return None
                value = head + v.tobytes()
            elif kind is str or v is None or (kind is int and _INT_RANGE[0] <= v < _INT_RANGE[1]):
                value = self._packer.pack(v)
            else:
                return None
            if k == "is_success":
                if kind is not bool:
                    return None  # info_wire coerces it with bool(): the general path's business
                success = True
            elif k == "termination":
                if kind is not str:
                    return None
                termination = True
            key = keys.get(k)
            if key is None:
                key = pack(k)
                if len(keys) < _CACHE_MAX:
                    keys[k] = key
            out += (key, value)
        count = len(raw)
        if not success:
            out[1:1] = (_K_IS_SUCCESS, _FALSE)
            count += 1
        if (terminated or truncated) and not termination:
            out += (_K_TERMINATION, _ENDED[terminated])
            count += 1
        out[0] = _map_header(count)
        return out

    def _layout(self, arr: np.ndarray) -> bytes | None:
        """The header of an array that `ndarray.encode_lossy` would write as itself, else None."""
        name = ndarray.dtype_name(arr.dtype)
        if name is None or arr.dtype.byteorder == ">":
            return None
        head = _leaf_prefix(name, list(arr.shape), arr.nbytes)
        if len(self._layouts) < _CACHE_MAX:
            self._layouts[(arr.dtype, arr.shape)] = head
        return head

    def step(self, episode: int, t: int, obs: object, reward: float, terminated: bool, truncated: bool, info: bytes):
        return self._step(episode, t, obs, reward, terminated, truncated, (info,))

    def step_with_info(
        self, episode: int, t: int, obs: object, reward: float, terminated: bool, truncated: bool, raw_info: object
    ) -> bytes:
        """`step(..., self.info(raw_info, terminated, truncated, None))` in one join."""
        chunks = self._info_chunks(raw_info, terminated, truncated)
        if chunks is None:
            chunks = (self._packer.pack(info_wire(raw_info, terminated, truncated, None)),)
        return self._step(episode, t, obs, reward, terminated, truncated, chunks)

    def _step(self, episode: int, t: int, obs: object, reward: float, terminated: bool, truncated: bool, info) -> bytes:
        """A step reply whose info map is the bytes `info` (a sequence of chunks)."""
        out = [_STEP_HEAD, uint(episode), _K_T, uint(t), _K_OBS]
        self._write_obs(obs, out)
        out += (_K_REWARD_F64, _F64.pack(reward), _FLAGS[(1 if terminated else 0) + (2 if truncated else 0)])
        out += info
        return b"".join(out)

    def _write_obs(self, obs: object, out: list) -> None:
        """The observation's bytes onto `out`: arrays already of the space's dtype and shape in
        one loop; anything else (a conversion, a space of another kind) leaf by leaf."""
        leaves = self._leaves
        if leaves is not None:
            start = len(out)
            try:
                for head, key, dt, shape, copy in leaves:
                    v = obs if key is _WHOLE else obs[key]
                    if type(v) is not np.ndarray or v.shape != shape or (v.dtype is not dt and v.dtype != dt):
                        break
                    # Either way the C-order bytes, as the general writer joins them.
                    out += (head, v.tobytes() if copy or not v.flags.c_contiguous else v.data)
                else:
                    return
            except (KeyError, IndexError, TypeError):
                pass  # the general writer below words what does not fit
            del out[start:]
        self._obs(obs, out)

    def reset(self, episode: int, t: int, obs: object, info: bytes) -> bytes:
        out = [_RESET_HEAD, uint(episode), _K_T, uint(t), _K_OBS]
        self._write_obs(obs, out)
        out += (_K_INFO, info)
        return b"".join(out)

    def pack(self, value: object) -> bytes:
        return self._packer.pack(value)


# -- the step_batch reply (PROTOCOL.md §9) -----------------------------------------------------

_RESULT_HEAD = b"\x83" + pack("i")
_K_REPLY, _K_ERROR = pack("reply"), pack("error")
_BATCH_HEAD = b"\x81" + pack("results")


def batch_item(i: int, reply: bytes | None, error: bytes | None) -> bytes:
    """One `{i, reply, error}` of a batch reply, the step reply's bytes spliced in as they are."""
    return b"".join((_RESULT_HEAD, uint(i), _K_REPLY, reply or _NIL, _K_ERROR, error or _NIL))


def batch_reply(items: list[bytes]) -> bytes:
    return b"".join((_BATCH_HEAD, _array_header(len(items)), *items))
