"""Field kinds of protocol messages: how one field is checked when decoded and written when encoded.

Each kind's `decode` raises `BadRequest` with the field's name and what to send instead, which is
the "field types" check of PROTOCOL.md §6. Decoding is lenient where §2 says decoders must be
(wider ints, ints where a float is expected); encoding is canonical (floats as float 64, ndarrays
in their own dtype, absent optionals as nil).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

from envserver.errors import BadRequest
from envserver.wire import constraints, ndarray, spaces, values

_CLIENT_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}")


@dataclass(frozen=True)
class Kind:
    name: str  # what the message says the field must be
    decode: Callable[[object, str], object]
    encode: Callable[[object], object] = values.to_wire
    optional: bool = False


def _want(what: str, kind: str, value: object) -> BadRequest:
    return BadRequest(f"field '{what}' must be {kind}, got {type(value).__name__}")


def _is_int(value: object) -> bool:
    return type(value) is int or (isinstance(value, int) and not isinstance(value, bool))


def _uint(value: object, what: str) -> int:
    if not _is_int(value) or value < 0:
        raise _want(what, "an unsigned int", value)
    return value


def _uint64(value: object, what: str) -> int:
    if not _is_int(value) or not 0 <= value < 2**64:
        raise _want(what, "an unsigned int below 2^64", value)
    return value


def _int(value: object, what: str) -> int:
    if not _is_int(value):
        raise _want(what, "an int", value)
    return value


def _float(value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _want(what, "a float", value)
    return float(value)


def _str(value: object, what: str) -> str:
    if type(value) is not str:
        raise _want(what, "a str", value)
    return value


def _bool(value: object, what: str) -> bool:
    if type(value) is not bool:
        raise _want(what, "a bool", value)
    return value


def _client(value: object, what: str) -> str:
    if type(value) is not str or not _CLIENT_ID.fullmatch(value):
        raise BadRequest(
            f"field '{what}' must be a client id of 1-64 chars from [A-Za-z0-9_.-] (it names a liveliness key), "
            f"got {value!r:.80}"
        )
    return value


def _rid(value: object, what: str) -> str:
    if type(value) is not str or not 1 <= len(value) <= 128:
        raise BadRequest(f"field '{what}' must be a str of 1-128 chars, unique per reset, got {value!r:.80}")
    return value


def _map(value: object, what: str) -> dict:
    if not isinstance(value, dict):
        raise _want(what, "a map", value)
    return values.from_wire(value)


def _raw(value: object, what: str) -> object:
    return value


def _floats(count: int) -> Callable[[object, str], list]:
    def decode(value: object, what: str) -> list:
        if not isinstance(value, list) or len(value) != count:
            raise _want(what, f"an array of {count} floats", value)
        return [_float(x, f"{what}[{i}]") for i, x in enumerate(value)]

    return decode


def list_of(item: Kind) -> Kind:
    def decode(value: object, what: str) -> list:
        if not isinstance(value, list):
            raise _want(what, "an array", value)
        return [item.decode(x, f"{what}[{i}]") for i, x in enumerate(value)]

    return Kind(f"an array of {item.name}", decode, lambda xs: [item.encode(x) for x in xs])


def optional(kind: Kind) -> Kind:
    def decode(value: object, what: str) -> object:
        return None if value is None else kind.decode(value, what)

    def encode(value: object) -> object:
        return None if value is None else kind.encode(value)

    return Kind(f"{kind.name} or nil", decode, encode, optional=True)


def _constraint(value: object, what: str) -> dict:
    if not isinstance(value, dict) or type(value.get("type")) is not str:
        raise _want(what, "a constraint map with a 'type'", value)
    return values.from_wire(value)


def nested(cls: type) -> Kind:
    """A nested message (e.g. `timeouts`), decoded with that message's own field checks."""
    return Kind(cls.__name__, lambda value, what: cls.from_wire(value, what), lambda msg: msg.to_wire())


def _same(x: object) -> object:
    return x


UINT = Kind("an unsigned int", _uint, int)
UINT64 = Kind("an unsigned int below 2^64", _uint64, int)
INT = Kind("an int", _int, int)
FLOAT = Kind("a float", _float, float)
STR = Kind("a str", _str, _same)
BOOL = Kind("a bool", _bool, bool)
CLIENT = Kind("a client id", _client, _same)
RID = Kind("a reset id", _rid, _same)
MAP = Kind("a map", _map)
VALUE = Kind("a value", lambda value, what: values.from_wire(value))  # a space's value decoded without its space
RAW = Kind("a value", _raw)  # kept as sent, for the server to check against its space later
NDARRAY = Kind("an ndarray", lambda value, what: ndarray.decode(value, what), ndarray.encode)
SPACE = Kind("a space", lambda value, what: spaces.from_wire(value, what), spaces.to_wire)
FLOAT_PAIR = Kind("an array of 2 floats", _floats(2), lambda xs: [float(x) for x in xs])
CONSTRAINTS = list_of(Kind("a constraint", _constraint, constraints.canonical))
