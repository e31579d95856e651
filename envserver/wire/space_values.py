"""Values of a space (observations, actions) <-> wire values, compiled once per space.

`Encoder(space)` turns a Python value into its wire form in the space's dtype and shape (observations
on the server, actions on the client). `Decoder(space)` turns a wire value back, checking it in the
protocol's order (§6, "action"): for each leaf in space order its structure, dtype, data length and
shape; then finiteness over every float leaf; then bounds over every leaf. So a NaN anywhere is
`not_finite` even when another leaf is also out of bounds. Bounds are compared in the space's own
dtype. With `clip=True`, box leaves outside their bounds are clipped in place (the arrays are the
decoder's own copies) and `Decoded.clipped` says so; discrete, multi-discrete and multi-binary
leaves have no nearest valid value the env would agree on, so they are refused with
`out_of_bounds` also when clipping.

Both are built once per space and reused: the step path runs them on every request.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from envserver.errors import BadRequest, DtypeMismatch, NotFinite, OutOfBounds, ShapeMismatch
from envserver.wire import ndarray


def _fmt(arr: np.ndarray) -> str:
    return np.array2string(np.asarray(arr), separator=", ", threshold=16, precision=6)


class Encoder:
    """Python value of `space` -> wire value; raises ValueError when the value cannot fit the space."""

    def __init__(self, space: spaces.Space):
        self._fn = _encoder(space, "value")

    def __call__(self, value: object) -> object:
        return self._fn(value)


def array_form(space: spaces.Box | spaces.MultiDiscrete | spaces.MultiBinary, what: str) -> tuple[str, np.dtype, tuple]:
    """The protocol dtype name, numpy dtype and shape of an array space's values."""
    if isinstance(space, spaces.Box):
        name = ndarray.dtype_name(space.dtype)
    else:
        name = "int64" if isinstance(space, spaces.MultiDiscrete) else "int8"
    if name is None:
        raise ValueError(f"{what}: dtype {space.dtype} has no protocol form")
    return name, ndarray.DTYPES[name], tuple(space.shape)


def _encoder(space: spaces.Space, what: str) -> Callable[[object], object]:
    if isinstance(space, (spaces.Box, spaces.MultiDiscrete, spaces.MultiBinary)):
        name, dt, shape = array_form(space, what)
        shape_list = list(shape)

        def array(value: object) -> dict:
            arr = np.asarray(value, dtype=dt)
            if arr.shape != shape:
                raise ValueError(f"{what} has shape {list(arr.shape)}, the space's is {shape_list}")
            return {"dtype": name, "shape": shape_list, "data": arr.tobytes()}

        return array
    if isinstance(space, spaces.Discrete):
        return lambda value: int(value)
    if isinstance(space, spaces.Dict):
        subs = [(k, _encoder(s, f"{what}[{k!r}]")) for k, s in space.spaces.items()]

        def mapping(value: object) -> dict:
            return {k: enc(value[k]) for k, enc in subs}

        return mapping
    if isinstance(space, spaces.Tuple):
        items = [_encoder(s, f"{what}[{i}]") for i, s in enumerate(space.spaces)]

        def sequence(value: object) -> list:
            if len(value) != len(items):
                raise ValueError(f"{what} has {len(value)} items, the space has {len(items)}")
            return [enc(v) for enc, v in zip(items, value, strict=True)]

        return sequence
    raise ValueError(f"{what}: space {space!r} has no protocol form")


@dataclass(slots=True)
class Decoded:
    value: object
    clipped: bool = False


class Decoder:
    """Wire value -> Python value of `space` (numpy arrays, ints, dicts, tuples), checked."""

    def __init__(self, space: spaces.Space, what: str = "action", clip: bool = False):
        self._parse = _decoder(space, what)
        self._clip = clip
        self._fast = _fast_box(space, what, clip)

    def parse(self, value: object) -> tuple[object, list]:
        """Structure, dtype, data length and shape only: what a client needs for observations."""
        found: list = []
        return self._parse(value, found), found

    def many(self, values: list) -> list[np.ndarray | None]:
        """The actions of a batch, decoded together where each is a well-formed Box action inside
        its bounds (what `__call__` would accept unchanged, so `Decoded(value, False)`); None
        where `__call__` must decide."""
        if self._fast is None or len(values) < 4:  # below that, one numpy pass costs more than it saves
            return [None] * len(values)
        return self._fast.many(values)

    def __call__(self, value: object) -> Decoded:
        """Every check of the action stage; clips box leaves when the decoder was made to."""
        if self._fast is not None and (decoded := self._fast.one(value)) is not None:
            return decoded
        result, found = self.parse(value)
        if len(found) == 1:  # the usual action: one leaf, so the staging below is moot
            leaf, arr = found[0]
            return Decoded(result, leaf.check(arr, self._clip))
        for leaf, arr in found:
            leaf.check_finite(arr)
        clipped = False
        for leaf, arr in found:
            clipped |= leaf.check_bounds(arr, self._clip)
        return Decoded(result, clipped)


class _Leaf:
    """Finiteness and bounds of one leaf; the base class has none (discrete leaves, int boxes)."""

    def __init__(self, what: str):
        self.what = what

    def check_finite(self, value: object) -> None:
        pass

    def check_bounds(self, value: object, clip: bool) -> bool:
        return False

    def check(self, value: object, clip: bool) -> bool:
        self.check_finite(value)
        return self.check_bounds(value, clip)


# Up to this many elements, Python floats compare faster than numpy's per-call overhead allows.
_SMALL = 16


class _BoxLeaf(_Leaf):
    def __init__(self, space: spaces.Box, what: str):
        super().__init__(what)
        self.low, self.high = space.low, space.high
        self.is_float = space.dtype.kind == "f"
        # A float box unbounded everywhere admits every finite value: skip its comparisons.
        self.bounded = not self.is_float or bool(np.isfinite(self.low).any() or np.isfinite(self.high).any())
        self.small = space.low.size <= _SMALL
        lows, highs = space.low.ravel().tolist(), space.high.ravel().tolist()
        # Uniform bounds (the usual Box(-1, 1)) compare with min and max; else element by element.
        self.uniform = (min(lows), max(highs)) if len(set(lows)) <= 1 and len(set(highs)) <= 1 and lows else None
        self.pairs = list(zip(lows, highs, strict=True))

    def check_finite(self, arr: np.ndarray) -> None:
        if self.is_float and not np.isfinite(arr).all():
            raise NotFinite(f"{self.what} holds NaN or inf; send finite values")

    def check_bounds(self, arr: np.ndarray, clip: bool) -> bool:
        if not self.bounded or (np.greater_equal(arr, self.low).all() and np.less_equal(arr, self.high).all()):
            return False
        return self._outside(arr, clip)

    def check(self, arr: np.ndarray, clip: bool) -> bool:
        if not self.small:
            return super().check(arr, clip)
        vals = arr.ravel().tolist()
        if self.is_float and not all(map(math.isfinite, vals)):
            raise NotFinite(f"{self.what} holds NaN or inf; send finite values")
        if not self.bounded or not vals:
            return False
        if self.uniform is not None:
            inside = self.uniform[0] <= min(vals) and max(vals) <= self.uniform[1]
        else:
            inside = all(lo <= v <= hi for v, (lo, hi) in zip(vals, self.pairs, strict=True))
        return False if inside else self._outside(arr, clip)

    def _outside(self, arr: np.ndarray, clip: bool) -> bool:
        if clip:
            np.clip(arr, self.low, self.high, out=arr)
            return True
        raise OutOfBounds(
            f"{self.what} {_fmt(arr)} is outside the box [{_fmt(self.low)}, {_fmt(self.high)}]; "
            "clip it or start the server with --clip-actions"
        )


class _MultiDiscreteLeaf(_Leaf):
    def __init__(self, space: spaces.MultiDiscrete, what: str):
        super().__init__(what)
        self.start = np.asarray(space.start, dtype=np.int64)
        self.stop = self.start + np.asarray(space.nvec, dtype=np.int64)
        self.dtype = space.dtype

    def check_bounds(self, arr: np.ndarray, clip: bool) -> bool:
        if not ((arr >= self.start).all() and (arr < self.stop).all()):
            raise OutOfBounds(
                f"{self.what} {_fmt(arr)} is outside [start, start + nvec) = [{_fmt(self.start)}, {_fmt(self.stop)})"
            )
        return False


class _MultiBinaryLeaf(_Leaf):
    def check_bounds(self, arr: np.ndarray, clip: bool) -> bool:
        if arr.size and not ((arr == 0) | (arr == 1)).all():
            raise OutOfBounds(f"{self.what} {_fmt(arr)} holds values other than 0 and 1")
        return False


class _DiscreteLeaf(_Leaf):
    def __init__(self, space: spaces.Discrete, what: str):
        super().__init__(what)
        self.start, self.stop = int(space.start), int(space.start) + int(space.n)

    def check_bounds(self, value: int, clip: bool) -> bool:
        if not self.start <= value < self.stop:
            raise OutOfBounds(
                f"{self.what} {value} is outside [{self.start}, {self.stop}); discrete actions are never clipped"
            )
        return False


# Up to this many values in a batch, `_FastBox._all_inside` checks them as Python numbers.
_SMALL_BATCH = 256
_STRUCT_CODES = {"uint8": "B", "int8": "b", "int32": "i", "int64": "q", "float32": "f", "float64": "d"}


class _FastBox:
    """The usual action, one float or int Box sent exactly as the space says, without the staging
    of the general path. `one` and `many` answer None where that path must decide (it then
    words the refusal, or clips)."""

    def __init__(self, space: spaces.Box, name: str, what: str, clip: bool):
        self.name, self.dt, self.shape = name, ndarray.DTYPES[name], tuple(space.shape)
        self.shape_list, self.size = list(self.shape), math.prod(self.shape)
        self.nbytes, self.flat = self.size * self.dt.itemsize, len(self.shape) == 1
        self.leaf, self.clip = _BoxLeaf(space, what), clip
        # A small box with one bound for every element is checked on the values as Python
        # numbers (exact for every protocol dtype), read straight from the bytes.
        self.values_of = None
        if self.leaf.small and self.size and (self.leaf.uniform is not None or not self.leaf.bounded):
            self.values_of = struct.Struct(f"<{self.size}{_STRUCT_CODES[name]}").unpack
        self.lo, self.hi = self.leaf.uniform or (-math.inf, math.inf)
        self.low_row, self.high_row = space.low.ravel(), space.high.ravel()

    def _data(self, value: object) -> bytes | None:
        """The data of an ndarray sent as the space says, else None."""
        if type(value) is not dict:
            return None
        data, got = value.get("data"), value.get("shape")
        if type(data) is not bytes or len(data) != self.nbytes or value.get("dtype") != self.name:
            return None
        if got != self.shape_list or not (type(got[0]) is int if self.flat else all(type(n) is int for n in got)):
            return None
        return data

    def one(self, value: object) -> Decoded | None:
        if (data := self._data(value)) is None:
            return None
        leaf = self.leaf
        if self.values_of is not None:
            vals = self.values_of(data)
            if (not leaf.is_float or all(map(math.isfinite, vals))) and (
                not leaf.bounded or (self.lo <= min(vals) and max(vals) <= self.hi)
            ):
                # Finite values of the dtype convert back exactly: the array the bytes hold.
                arr = np.array(vals, dtype=self.dt)
                return Decoded(arr if self.flat else arr.reshape(self.shape), False)
        arr = np.frombuffer(bytearray(data), dtype=self.dt)  # writable, no second copy
        if not self.flat:
            arr = arr.reshape(self.shape)
        return Decoded(arr, leaf.check(arr, self.clip))

    def many(self, values: list) -> list[np.ndarray | None]:
        """Each well-formed action inside the box, checked with the others in one pass."""
        out: list[np.ndarray | None] = [None] * len(values)
        keys, datas, data_of = [], [], self._data
        for k, v in enumerate(values):
            if (data := data_of(v)) is not None:
                keys.append(k)
                datas.append(data)
        if not keys or not self.size:
            return out
        # One buffer for the batch: each action is a row view of it, writable, owned by no one else.
        stacked = np.frombuffer(bytearray(b"".join(datas)), dtype=self.dt).reshape(len(keys), *self.shape)
        flat = stacked.reshape(len(keys), self.size)
        if self._all_inside(flat):
            # The usual batch: every action accepted unchanged, so no row needs a verdict of its own.
            for k, row in zip(keys, stacked, strict=True):
                out[k] = row
            return out
        leaf = self.leaf
        ok = np.isfinite(flat).all(axis=1) if leaf.is_float else np.ones(len(keys), bool)
        if leaf.bounded:
            ok &= (flat >= self.low_row).all(axis=1) & (flat <= self.high_row).all(axis=1)
        for k, row, good in zip(keys, stacked, ok.tolist(), strict=True):
            if good:
                out[k] = row
        return out

    def _all_inside(self, flat: np.ndarray) -> bool:
        """Whether every value of the batch is finite (float boxes) and inside the bounds."""
        leaf = self.leaf
        if self.values_of is not None and flat.size <= _SMALL_BATCH:
            # As Python numbers: cheaper than numpy's per-call cost for a few dozen values.
            vals = flat.ravel().tolist()
            if leaf.is_float and not all(map(math.isfinite, vals)):
                return False
            return not leaf.bounded or (self.lo <= min(vals) and max(vals) <= self.hi)
        if leaf.is_float and not np.isfinite(flat).all():
            return False
        return not leaf.bounded or bool((flat >= self.low_row).all() and (flat <= self.high_row).all())


def _fast_box(space: spaces.Space, what: str, clip: bool) -> _FastBox | None:
    if not isinstance(space, spaces.Box) or ndarray.dtype_name(space.dtype) in (None, "bool"):
        return None
    return _FastBox(space, ndarray.dtype_name(space.dtype), what, clip)


def _array_parser(name: str, shape: tuple[int, ...], leaf: _Leaf, what: str, cast: np.dtype | None = None):
    shape_list = list(shape)
    dt = ndarray.DTYPES[name]
    nbytes = math.prod(shape) * dt.itemsize
    checked_values = name == "bool"  # its bytes must be 0 or 1: always the careful path

    def parse(value: object, found: list) -> np.ndarray:
        # The common case first: everything as the space says, so no check can fail.
        if type(value) is dict and not checked_values:
            data, got = value.get("data"), value.get("shape")
            if (
                value.get("dtype") == name
                and got == shape_list
                and type(data) is bytes
                and len(data) == nbytes
                and all(type(n) is int for n in got)
            ):
                arr = np.frombuffer(bytearray(data), dtype=dt).reshape(shape)  # writable, no second copy
                if cast is not None:
                    arr = arr.astype(cast)
                found.append((leaf, arr))
                return arr
        if not isinstance(value, dict):
            raise ShapeMismatch(f"{what} must be an ndarray of shape {shape_list}, got {type(value).__name__}")
        dtype, got_shape, data = ndarray.parse(value, what)
        if dtype != name:
            raise DtypeMismatch(f"{what} dtype {dtype} does not match the space's {name}; cast it to {name}")
        arr = ndarray.build(dtype, got_shape, data, what)
        if got_shape != shape:
            raise ShapeMismatch(f"{what} shape {list(got_shape)} does not match the space's {shape_list}")
        if cast is not None:
            arr = arr.astype(cast)
        found.append((leaf, arr))
        return arr

    return parse


def _decoder(space: spaces.Space, what: str) -> Callable[[object, list], object]:
    if isinstance(space, spaces.Box):
        name = ndarray.dtype_name(space.dtype)
        if name is None:
            raise ValueError(f"{what}: dtype {space.dtype} has no protocol form")
        leaf = _BoxLeaf(space, what) if name != "bool" else _Leaf(what)
        return _array_parser(name, tuple(space.shape), leaf, what)
    if isinstance(space, spaces.MultiDiscrete):
        cast = None if space.dtype == np.int64 else space.dtype
        return _array_parser("int64", tuple(space.shape), _MultiDiscreteLeaf(space, what), what, cast)
    if isinstance(space, spaces.MultiBinary):
        cast = None if space.dtype == np.int8 else space.dtype
        return _array_parser("int8", tuple(space.shape), _MultiBinaryLeaf(what), what, cast)
    if isinstance(space, spaces.Discrete):
        leaf = _DiscreteLeaf(space, what)

        def discrete(value: object, found: list) -> int:
            if isinstance(value, (bool, float)):
                raise DtypeMismatch(f"{what} must be an int (discrete), got {type(value).__name__}")
            if not isinstance(value, int):
                raise ShapeMismatch(f"{what} must be an int (discrete), got {type(value).__name__}")
            found.append((leaf, value))
            return value

        return discrete
    if isinstance(space, spaces.Dict):
        subs = [(k, _decoder(s, f"{what}[{k!r}]")) for k, s in space.spaces.items()]
        names = [k for k, _ in subs]

        def mapping(value: object, found: list) -> dict:
            if not isinstance(value, dict):
                raise ShapeMismatch(f"{what} must be a map with keys {names}, got {type(value).__name__}")
            if len(value) != len(subs) or any(k not in value for k in names):
                raise ShapeMismatch(f"{what} has keys {sorted(value)}, the space's are {names}")
            return {k: dec(value[k], found) for k, dec in subs}

        return mapping
    if isinstance(space, spaces.Tuple):
        items = [_decoder(s, f"{what}[{i}]") for i, s in enumerate(space.spaces)]

        def sequence(value: object, found: list) -> tuple:
            if not isinstance(value, list):
                raise ShapeMismatch(f"{what} must be an array of {len(items)} values, got {type(value).__name__}")
            if len(value) != len(items):
                raise ShapeMismatch(f"{what} has {len(value)} items, the space has {len(items)}")
            return tuple(dec(v, found) for dec, v in zip(items, value, strict=True))

        return sequence
    raise BadRequest(f"{what}: space {space!r} has no protocol form")
