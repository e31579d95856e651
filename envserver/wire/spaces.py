"""Gymnasium spaces <-> the protocol's space maps (PROTOCOL.md §3).

Only the six kinds the protocol names travel; any other space (Text, Graph, Sequence, ...) makes
`to_wire` raise, so a server refuses to start rather than serve a spec no client can read. Dict
spaces keep their order both ways (a decoded Dict is built from pairs, which Gymnasium does not
sort).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from envserver.errors import BadRequest
from envserver.wire import ndarray

KINDS = ("box", "discrete", "multi_discrete", "multi_binary", "dict", "tuple")


def to_wire(space: spaces.Space) -> dict:
    """The canonical space map of a Gymnasium space (raises ValueError for other kinds)."""
    if isinstance(space, spaces.Box):
        name = _protocol_dtype(space.dtype, "Box")
        return {
            "type": "box",
            "dtype": name,
            "shape": list(space.shape),
            "low": ndarray.encode(np.asarray(space.low, dtype=ndarray.DTYPES[name])),
            "high": ndarray.encode(np.asarray(space.high, dtype=ndarray.DTYPES[name])),
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.MultiDiscrete):
        return {
            "type": "multi_discrete",
            "nvec": ndarray.encode(np.asarray(space.nvec, dtype=np.int64)),
            "start": ndarray.encode(np.asarray(space.start, dtype=np.int64)),
        }
    if isinstance(space, spaces.MultiBinary):
        return {"type": "multi_binary", "shape": list(space.shape)}
    if isinstance(space, spaces.Dict):
        return {"type": "dict", "spaces": {str(k): to_wire(s) for k, s in space.spaces.items()}}
    if isinstance(space, spaces.Tuple):
        return {"type": "tuple", "spaces": [to_wire(s) for s in space.spaces]}
    raise ValueError(f"space {space!r} has no protocol form; use one of {', '.join(KINDS)}")


def _protocol_dtype(dtype: np.dtype, what: str) -> str:
    name = ndarray.dtype_name(dtype)
    if name is None:
        raise ValueError(f"{what} dtype {dtype} has no protocol form; use one of {sorted(ndarray.DTYPES)}")
    return name


def from_wire(value: object, what: str = "space") -> spaces.Space:
    """A Gymnasium space from a space map (raises BadRequest when the map is malformed)."""
    if not isinstance(value, dict):
        raise BadRequest(f"{what} must be a map with a 'type', got {type(value).__name__}")
    kind = value.get("type")
    if kind == "box":
        return _box(value, what)
    if kind == "discrete":
        n, start = value.get("n"), value.get("start", 0)
        if not _is_int(n) or n < 1 or not _is_int(start):
            raise BadRequest(f"{what}: discrete needs an int n >= 1 and an int start")
        return spaces.Discrete(n, start=start)
    if kind == "multi_discrete":
        nvec = ndarray.decode(value.get("nvec"), f"{what}.nvec")
        start = ndarray.decode(value.get("start"), f"{what}.start")
        if nvec.dtype != np.int64 or start.dtype != np.int64 or nvec.shape != start.shape:
            raise BadRequest(f"{what}: multi_discrete nvec and start must be int64 ndarrays of one shape")
        return spaces.MultiDiscrete(nvec, dtype=np.int64, start=start)
    if kind == "multi_binary":
        shape = value.get("shape")
        if not _is_shape(shape):
            raise BadRequest(f"{what}: multi_binary needs a shape (array of unsigned ints)")
        # Gymnasium tells MultiBinary(3) from MultiBinary([3]); the 1-d form is the usual one.
        return spaces.MultiBinary(shape[0] if len(shape) == 1 else list(shape))
    if kind == "dict":
        subs = value.get("spaces")
        if not isinstance(subs, dict):
            raise BadRequest(f"{what}: dict needs 'spaces', a map of name -> space")
        return spaces.Dict([(k, from_wire(s, f"{what}.{k}")) for k, s in subs.items()])
    if kind == "tuple":
        subs = value.get("spaces")
        if not isinstance(subs, list):
            raise BadRequest(f"{what}: tuple needs 'spaces', an array of spaces")
        return spaces.Tuple([from_wire(s, f"{what}[{i}]") for i, s in enumerate(subs)])
    raise BadRequest(f"{what}.type {kind!r} is not one of {', '.join(KINDS)}")


def _box(value: dict, what: str) -> spaces.Box:
    dtype, shape = value.get("dtype"), value.get("shape")
    if dtype not in ndarray.DTYPES or not _is_shape(shape):
        raise BadRequest(f"{what}: box needs a dtype in {sorted(ndarray.DTYPES)} and a shape")
    low = ndarray.decode(value.get("low"), f"{what}.low")
    high = ndarray.decode(value.get("high"), f"{what}.high")
    if low.shape != tuple(shape) or high.shape != tuple(shape) or low.dtype.name != dtype or high.dtype.name != dtype:
        raise BadRequest(f"{what}: box low and high must be {dtype} ndarrays of shape {shape}")
    return spaces.Box(low=low, high=high, shape=tuple(shape), dtype=ndarray.DTYPES[dtype])


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_shape(x: object) -> bool:
    return isinstance(x, list) and all(_is_int(n) and n >= 0 for n in x)
