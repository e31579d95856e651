"""The protocol's ndarray (`{dtype, shape, data}`, little-endian, C order) <-> numpy.

`encode` takes arrays of the protocol's dtypes only; `encode_lossy` is for free-form maps (info,
metadata) and widens other numeric dtypes to the nearest protocol dtype. Decoding checks every
field and that `len(data) == prod(shape) * itemsize`, and returns writable arrays the caller owns.
"""

from __future__ import annotations

import math

import numpy as np

from envserver.errors import BadRequest

DTYPES: dict[str, np.dtype] = {
    "uint8": np.dtype("<u1"),
    "int8": np.dtype("<i1"),
    "int32": np.dtype("<i4"),
    "int64": np.dtype("<i8"),
    "float32": np.dtype("<f4"),
    "float64": np.dtype("<f8"),
    "bool": np.dtype("?"),
}

# Every byte order of each protocol dtype; big-endian arrays are swapped when encoded.
_NAME_OF: dict[np.dtype, str] = {dt.newbyteorder(order): name for name, dt in DTYPES.items() for order in "<>="}

# Where a free-form array of another dtype goes: the smallest protocol dtype holding every value.
_WIDEN: dict[str, str] = {
    "int16": "int32",
    "uint16": "int32",
    "uint32": "int64",
    "uint64": "int64",
    "float16": "float32",
    "longdouble": "float64",
}


def dtype_name(dtype: np.dtype) -> str | None:
    """The protocol's name of a numpy dtype, or None when the protocol has no such dtype."""
    return _NAME_OF.get(np.dtype(dtype))


def encode(arr: np.ndarray) -> dict:
    """Wire form of an array whose dtype the protocol has (raises ValueError otherwise)."""
    name = _NAME_OF.get(arr.dtype)
    if name is None:
        raise ValueError(f"dtype {arr.dtype} is not a protocol dtype; cast to one of {sorted(DTYPES)}")
    if arr.dtype.byteorder == ">":
        arr = arr.astype(DTYPES[name])
    return {"dtype": name, "shape": list(arr.shape), "data": arr.tobytes()}


def encode_lossy(arr: np.ndarray) -> dict | list | str:
    """Wire form of any array: widened to a protocol dtype, or a list / str when not numeric."""
    if arr.dtype in _NAME_OF:
        return encode(arr)
    target = _WIDEN.get(arr.dtype.name)
    if target == "int64" and arr.dtype.name == "uint64" and arr.size and int(arr.max()) >= 2**63:
        target = "float64"
    if target is not None:
        return encode(arr.astype(DTYPES[target]))
    if arr.dtype.kind in "OUS":
        return arr.tolist()
    return str(arr)


def parse(value: object, what: str = "ndarray") -> tuple[str, tuple[int, ...], bytes]:
    """The (dtype, shape, data) fields of a wire ndarray, checked for type only (not consistency)."""
    if not isinstance(value, dict):
        raise BadRequest(f"{what} must be a map {{dtype, shape, data}}, got {type(value).__name__}")
    dtype, shape, data = value.get("dtype"), value.get("shape"), value.get("data")
    if not isinstance(dtype, str):
        raise BadRequest(f"{what}.dtype must be a str naming one of {sorted(DTYPES)}")
    if not isinstance(shape, list) or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape):
        raise BadRequest(f"{what}.shape must be an array of unsigned ints")
    if not isinstance(data, bytes):
        raise BadRequest(f"{what}.data must be bin (msgpack bin type), got {type(data).__name__}")
    return dtype, tuple(shape), data


def build(dtype: str, shape: tuple[int, ...], data: bytes, what: str = "ndarray") -> np.ndarray:
    """A writable numpy array from checked fields; the data length must match shape and dtype."""
    dt = DTYPES.get(dtype)
    if dt is None:
        raise BadRequest(f"{what}.dtype {dtype!r} is not one of {sorted(DTYPES)}")
    expected = math.prod(shape) * dt.itemsize
    if len(data) != expected:
        raise BadRequest(
            f"{what}.data holds {len(data)} bytes but shape {list(shape)} of {dtype} needs {expected}; "
            "send prod(shape) * itemsize bytes, little-endian, C order"
        )
    try:
        arr = np.frombuffer(bytearray(data), dtype=dt).reshape(shape)  # a bytearray makes it writable
    except ValueError as exc:
        # A zero-size shape passes the length check with any other dimension; numpy still refuses
        # more than 64 dimensions or an element count beyond its index type.
        raise BadRequest(f"{what}.shape {list(shape)} is not an array numpy can hold: {exc}") from None
    if dtype == "bool" and arr.size and arr.view(np.uint8).max() > 1:
        raise BadRequest(f"{what} of dtype bool holds bytes other than 0 and 1")
    return arr


def decode(value: object, what: str = "ndarray") -> np.ndarray:
    """A numpy array from a wire ndarray, with every check."""
    dtype, shape, data = parse(value, what)
    return build(dtype, shape, data, what)


def looks_like(value: object) -> bool:
    """Whether a free-form value is an ndarray: a map with exactly the keys dtype, shape, data (bin).

    Free-form maps (info, metadata) carry no schema, so this shape is how an ndarray is recognised
    in them; a user map with exactly these three keys and bin data would be read as an ndarray too.
    """
    return (
        isinstance(value, dict)
        and len(value) == 3
        and isinstance(value.get("data"), bytes)
        and isinstance(value.get("dtype"), str)
        and isinstance(value.get("shape"), list)
    )
