"""The fuzzer's vocabulary (test_fuzz.py): PROTOCOL.md §6's codes and limits, and random msgpack values.

The random values are drawn from the numpy Generator passed in, so a seed repeats them. Shared by
the request builders (fuzz_requests.py), the client that sends them (fuzzer.py) and the tests.
"""

from __future__ import annotations

import re

import msgpack
import numpy as np

MAX_BYTES = 4096  # the servers here run with --max-request-bytes 4096, so oversized cases stay cheap

CODES = {  # PROTOCOL.md §6's list
    "bad_request",
    "unsupported_version",
    "shape_mismatch",
    "dtype_mismatch",
    "out_of_bounds",
    "not_finite",
    "no_lease",
    "lease_held",
    "not_reset",
    "episode_over",
    "stale_step",
    "timeout",
    "internal",
}
VERBS = ("spec", "status", "acquire", "reset", "step", "render", "release")
CLIENT_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}")  # §6
CLIENT_CHARS = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_.-"
OTHER_DTYPES = ("uint8", "int8", "int32", "int64", "float64", "bool")  # every protocol dtype but float32
JUNK = ("uint", "neg", "float", "str", "bin", "bool", "nil", "list", "map", "ext")


def pack(wire: object) -> bytes:
    return msgpack.packb(wire, use_bin_type=True)


def same(a: object, b: object) -> bool:
    """Equal as wire values (bytes compared, so a NaN equals itself)."""
    return pack(a) == pack(b)


def pick(rng: np.random.Generator, options):
    return options[int(rng.integers(len(options)))]


def early_code(payload: bytes) -> str | None:
    """What the decode and v checks answer for a payload, or None when it passes both."""
    if not payload or len(payload) > MAX_BYTES:
        return "bad_request"
    try:
        value = msgpack.unpackb(payload, raw=False)
    except Exception:  # msgpack raises several unrelated types for bad input
        return "bad_request"
    if not isinstance(value, dict) or type(value.get("v")) is not int:
        return "bad_request"
    return None if value["v"] == 1 else "unsupported_version"


def text(rng: np.random.Generator, n: int) -> str:
    """n random code points, surrogates left out (they have no UTF-8 form)."""
    points = rng.integers(0x20, 0x10FFFF - 0x800, n)
    return "".join(chr(int(p) + (0x800 if p >= 0xD800 else 0)) for p in points)


def uint(rng: np.random.Generator) -> int:
    if rng.random() < 0.5:
        return pick(rng, [0, 1, 2, 7, 255, 2**16, 2**32, 2**48, 2**63, 2**64 - 1])
    return int(rng.integers(0, 2**64, dtype=np.uint64))


def junk(rng: np.random.Generator, skip: tuple = (), depth: int = 2) -> object:
    """A random msgpack value of a type not named in `skip` (names as in JUNK)."""
    kinds = [k for k in JUNK if k not in skip and (depth > 0 or k not in ("list", "map"))]
    kind = pick(rng, kinds)
    if kind == "uint":
        return uint(rng)
    if kind == "neg":
        return pick(rng, [-1, -2, -(2**31), -(2**63)]) if rng.random() < 0.5 else -int(rng.integers(1, 2**63))
    if kind == "float":
        special = [0.0, -0.0, 1.0, 0.5, 2.0, float("nan"), float("inf"), float("-inf"), 1e308, 5e-324]
        return pick(rng, special) if rng.random() < 0.5 else float(rng.normal() * 10.0 ** rng.integers(-5, 6))
    if kind == "str":
        return text(rng, int(rng.integers(0, 20)))
    if kind == "bin":
        return rng.bytes(int(rng.integers(0, 32)))
    if kind == "bool":
        return bool(rng.random() < 0.5)
    if kind == "nil":
        return None
    if kind == "list":
        return [junk(rng, depth=depth - 1) for _ in range(int(rng.integers(0, 4)))]
    if kind == "map":
        return {text(rng, int(rng.integers(0, 8))): junk(rng, depth=depth - 1) for _ in range(int(rng.integers(0, 4)))}
    # Application ext types only: msgpack's own (-1, timestamps) would make some payloads undecodable.
    return msgpack.ExtType(int(rng.integers(0, 128)), rng.bytes(int(rng.integers(0, 16))))
