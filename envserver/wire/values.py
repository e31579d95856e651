"""Free-form maps (`info`, `metadata`, `options`) <-> their wire form.

Envs put anything into `info`; the wire carries only msgpack values and ndarrays. `to_wire` never
fails: numpy scalars become Python scalars, arrays become ndarrays (other numeric dtypes widened),
tuples become arrays, non-str keys become their str, and anything else becomes its `str()`, so an
exotic info entry is shown rather than breaking the step. `from_wire` turns ndarrays back into
numpy arrays (see `ndarray.looks_like` for how they are recognised) and leaves the rest as is.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from envserver.errors import BadRequest
from envserver.wire import ndarray

_PLAIN = (str, bool, bytes, type(None))
_INT_RANGE = (-(2**63), 2**64)


class Encoded:
    """A value already in wire form (made by a space's encoder): `to_wire` passes it through as is."""

    __slots__ = ("wire",)

    def __init__(self, wire: object):
        self.wire = wire


def to_wire(value: object) -> object:
    """The wire form of a free-form value (see the module docstring)."""
    kind = type(value)
    if kind in _PLAIN or kind is float:
        return value
    if kind is Encoded:
        return value.wire
    if kind is int:
        return value if _INT_RANGE[0] <= value < _INT_RANGE[1] else str(value)
    if kind is dict or isinstance(value, Mapping):
        return {(k if type(k) is str else str(k)): to_wire(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return ndarray.encode_lossy(value)
    if isinstance(value, np.generic):
        return _scalar(value)
    if kind is list or kind is tuple or isinstance(value, (list, tuple)):
        return [to_wire(v) for v in value]
    if isinstance(value, (bytearray, memoryview)):
        return bytes(value)
    if isinstance(value, float):
        return float(value)
    if isinstance(value, int):
        return to_wire(int(value))
    return str(value)


def _scalar(value: np.generic) -> object:
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return to_wire(int(value))
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, (np.str_, np.bytes_)):
        return value.item()
    return str(value)


MAX_DEPTH = 64
"""How deeply maps and arrays may nest in a free-form value (`options`): deeper is `bad_request`,
not Python's RecursionError."""


def from_wire(value: object, depth: int = 0) -> object:
    """A free-form wire value with its ndarrays as numpy arrays."""
    if depth > MAX_DEPTH:
        raise BadRequest(f"a value nests maps and arrays deeper than {MAX_DEPTH} levels")
    if isinstance(value, dict):
        if ndarray.looks_like(value):
            return ndarray.decode(value)
        return {k: from_wire(v, depth + 1) for k, v in value.items()}
    if isinstance(value, list):
        return [from_wire(v, depth + 1) for v in value]
    return value
