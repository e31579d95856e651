"""A protocol fuzzer: seeded streams of bad requests against served envs, over real Zenoh (PROTOCOL.md §6).

Every bad request must be refused with the one code §6 prescribes, following its check order
(decode, v, field types, lease, not_reset, episode/t, episode_over, action), and never with
`internal`. Nothing a refusal does may show: between bursts of bad requests the fuzzer steps a
real episode and each step must still be the env's own result (the Mock's closed form; for the
MuJoCo twin, a local twin given the same seeds and actions), `status`, `spec` and `render` must be
as before, duplicated resets and steps must return the cached reply and be applied once, the
server must not exit and its memory must not grow.

The cases come from one seeded numpy Generator per test, so runs repeat each other up to what the
server draws (lease tokens and episode ids, which some cases are built from); a failing case prints
its payload's bytes. RLENV_FUZZ_REQUESTS=N raises the Mock's count to N (the
twin gets N / 10), for a long run such as `RLENV_FUZZ_REQUESTS=1000000 pytest tests/py/test_fuzz.py`.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import re
import time
from collections import Counter

import gymnasium
import msgpack
import numpy as np
import pytest

import py_envs  # noqa: F401 - registers the ids
from conftest import Raw, array, running
from envserver.errors import NoReply, ProtocolError, ServerGone
from mock_model import image, start_x, vec
from mock_model import step as mock_step

SEED = 20240611
REQUESTS = max(10_000, int(os.environ.get("RLENV_FUZZ_REQUESTS", "0")))
TWIN_REQUESTS = max(1_000, REQUESTS // 10)
MAX_BYTES = 4096  # the servers here run with --max-request-bytes 4096, so oversized cases stay cheap
# The growth of the server's VmRSS from after a warm-up (a tenth of the requests) to the end. Measured
# on this project's 2-core machine: Mock +2.3 to +3.4 MiB over 10 000 requests, +3.7 over 40 000 and
# +4.0 over 100 000; twin +0.3 over 1 000 and +2.4 to +2.9 over 4 000 to 10 000. It levels off
# (allocator arenas, Zenoh's buffers), so the bound is 5 times the worst seen, and a leak of 2 KiB per
# request (a kept payload or traceback) already crosses it at 10 000.
RSS_GROWTH_MIB = 20.0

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


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for process {pid}")


# -- what the valid steps must give ------------------------------------------------------------


class MockModel:
    """The Mock's closed form (mock_model.py) along the episode the fuzzer drives."""

    max_steps = 10

    def seed(self, rng: np.random.Generator) -> int:
        return int(rng.integers(0, 2**64, dtype=np.uint64))  # the Mock takes any u64 seed

    def action(self, rng: np.random.Generator) -> np.ndarray:
        a = rng.uniform(-1.0, 1.0, 2).astype(np.float32)
        if rng.random() < 0.3:  # the box's own edges and tiny values are inside it, so valid
            a[int(rng.integers(2))] = pick(rng, [1.0, -1.0, -0.0, 1e-45])
        return a

    def reset(self, seed: int, reply: dict) -> None:
        self.s, self.x, self.t = seed, start_x(seed), 0
        np.testing.assert_array_equal(array(reply["obs"]["image"]), image(seed, 0))
        np.testing.assert_array_equal(array(reply["obs"]["vec"]), vec(self.x, 0))
        assert reply["info"]["is_success"] is False and array(reply["info"]["x"]).tolist() == self.x.tolist()

    def step(self, action: np.ndarray, reply: dict) -> None:
        self.x, reward, terminated, success = mock_step(self.x, action)
        self.t += 1
        assert reply["t"] == self.t
        np.testing.assert_array_equal(array(reply["obs"]["image"]), image(self.s, self.t))
        np.testing.assert_array_equal(array(reply["obs"]["vec"]), vec(self.x, self.t))
        assert reply["reward"] == reward and array(reply["info"]["x"]).tolist() == self.x.tolist()
        assert reply["terminated"] == terminated and reply["truncated"] == (self.t == self.max_steps)
        assert reply["info"]["is_success"] == success

    def frame(self) -> np.ndarray:
        return image(self.s, self.t)


class TwinModel:
    """A local MuJoCo twin: given the server's seeds and actions it must show the same arm, bit for bit."""

    def __init__(self):
        self.env = gymnasium.make("py_envs/BaxterInsertionTwin-v0")

    def seed(self, rng: np.random.Generator) -> int:
        return int(rng.integers(0, 2**31))

    def action(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-0.01, 0.01, 6).astype(np.float32)  # small moves: the arm stays in its boxes

    def reset(self, seed: int, reply: dict) -> None:
        obs, _ = self.env.reset(seed=seed)
        self._same(obs, reply)

    def step(self, action: np.ndarray, reply: dict) -> None:
        obs, reward, terminated, truncated, _ = self.env.step(action)
        self._same(obs, reply)
        assert (reply["reward"], reply["terminated"], reply["truncated"]) == (reward, terminated, truncated)

    def frame(self) -> np.ndarray:
        return self.env.render()

    @staticmethod
    def _same(obs: dict, reply: dict) -> None:
        np.testing.assert_array_equal(array(reply["obs"]["joints"]), obs["joints"])
        np.testing.assert_array_equal(array(reply["obs"]["image"]), obs["image"])

    def close(self) -> None:
        self.env.close()


# -- the fuzzer --------------------------------------------------------------------------------

# (kind, weight); a kind that does not apply in the current state is drawn again.
KINDS = (
    ("empty", 1),
    ("random_bytes", 3),
    ("truncated", 3),
    ("trailing", 1),
    ("mutated", 3),
    ("not_a_map", 2),
    ("v_missing", 1),
    ("v_type", 2),
    ("v_other", 2),
    ("oversized", 2),
    ("step_field", 4),
    ("reset_field", 3),
    ("acquire_client", 2),
    ("release_field", 1),
    ("wrong_lease", 3),
    ("lease_held", 1),
    ("not_reset", 3),
    ("stale_step", 4),
    ("episode_over", 3),
    ("retry_step", 2),
    ("retry_reset", 1),
    ("action_structure", 2),
    ("action_malformed", 3),
    ("action_dtype", 2),
    ("action_length", 2),
    ("action_shape", 2),
    ("action_not_finite", 2),
    ("action_bounds", 3),
)
ACCEPTED = {"retry_step", "retry_reset"}  # answered from the cache: they refresh the lease


class Fuzzer:
    """One client driving one served env: valid steps of real episodes, and bursts of bad requests."""

    def __init__(self, served, model, rng: np.random.Generator):
        self.served, self.model, self.rng = served, model, rng
        self.r = Raw(served)
        self.spec = self.r.call("spec", {"v": 1})
        box = self.spec["action_space"]
        assert box["type"] == "box" and box["dtype"] == "float32"
        self.shape = list(box["shape"])
        self.low, self.high = array(box["low"]), array(box["high"])
        self.client = f"fuzz-{int(rng.integers(2**32)):08x}"
        self.lease: str | None = None
        self.old_leases: list[str] = []
        self.episode: int | None = None
        self.episodes: list[int] = []
        self.t = 0
        self.ended = False
        self.rid: str | None = None
        self.reset_reply: dict | None = None
        self.last_step: tuple[tuple[int, int], dict] | None = None  # what the server caches
        self.ever_reset = False
        self.sent = 0
        self.kinds: Counter = Counter()
        names = [name for name, _ in KINDS]
        weights = np.array([w for _, w in KINDS], dtype=float)
        self._kinds = (names, weights / weights.sum())

    # -- valid requests --------------------------------------------------------------------------

    def acquire(self) -> None:
        self.lease = self.r.acquire(self.client)

    def release(self) -> None:
        assert self.r.release(self.lease) == {}
        self.old_leases.append(self.lease)
        self.lease, self.episode, self.t, self.ended = None, None, 0, False
        self.rid, self.reset_reply, self.last_step = None, None, None

    def reset(self) -> None:
        seed, rid = self.model.seed(self.rng), self.new_rid()
        reply = self.r.reset(self.lease, seed=seed, rid=rid)
        if self.episodes:  # one id per reset done: a retry that reset again would skip one
            assert reply["episode"] == self.episodes[-1] + 1
        assert reply["t"] == 0
        self.model.reset(seed, reply)
        self.episode, self.t, self.ended = reply["episode"], 0, False
        self.episodes.append(self.episode)
        self.rid, self.reset_reply, self.last_step = rid, reply, None
        self.ever_reset = True

    def step(self) -> None:
        action = self.model.action(self.rng)
        reply = self.r.step(self.lease, self.episode, self.t, self.wire(action))
        assert reply["episode"] == self.episode
        self.model.step(action, reply)
        self.last_step = ((self.episode, self.t), reply)
        self.t += 1
        self.ended = reply["terminated"] or reply["truncated"]

    def check(self) -> None:
        """After a burst: the server runs and shows exactly the state the valid requests left."""
        assert self.served.proc.poll() is None, f"the server exited with {self.served.proc.poll()}"
        assert self.r.status() == {
            "boot": self.served.boot,
            "holder": self.client if self.lease else None,
            "episode": self.episode,
            "t": self.t if self.episode is not None else None,
            "busy": False,
        }
        assert same(self.r.call("spec", {"v": 1}), self.spec)
        if self.ever_reset:  # the env's own frame: a refused step that ran would have moved it
            np.testing.assert_array_equal(array(self.r.call("render", {"v": 1})["frame"]), self.model.frame())
        pad = MAX_BYTES - len(pack({"v": 1, "pad": b"p" * 300})) + 300  # bin 16's header from 256 bytes on
        at_limit = pack({"v": 1, "pad": b"p" * pad})
        assert len(at_limit) == MAX_BYTES
        assert self.r.call("status", at_limit)["boot"] == self.served.boot  # the limit itself is allowed

    # -- bursts ----------------------------------------------------------------------------------

    def burst(self, size: int, refused_only: bool = False) -> None:
        for _ in range(size):
            self.one(refused_only)

    def one(self, refused_only: bool = False) -> None:
        names, weights = self._kinds
        while True:
            kind = names[int(self.rng.choice(len(names), p=weights))]
            if refused_only and kind in ACCEPTED:
                continue
            case = getattr(self, f"case_{kind}")()
            if case is not None:
                break
        self.send(kind, *case)

    def send(self, kind: str, verb: str, wire: dict | bytes, want: str | dict) -> None:
        """One request; `want` is the code it must be refused with, or the cached reply it must get."""
        if isinstance(wire, dict):
            if self.rng.random() < 0.2:  # unknown fields are ignored
                wire[f"zz_{text(self.rng, 3)}"] = junk(self.rng, depth=1)
            if self.rng.random() < 0.3:  # any key order decodes the same
                keys = list(wire)
                wire = {k: wire[k] for k in (keys[i] for i in self.rng.permutation(len(keys)))}
            payload = pack(wire)
        else:
            payload = wire
        if len(payload) > MAX_BYTES:  # the size limit is part of the decode check
            want = "bad_request"

        def where() -> str:  # only on failure: a 1 MiB payload's repr is costly
            return f"{kind}: {verb} {payload[:300].hex()} ({len(payload)} bytes; {str(wire)[:300]})"

        try:
            got = self.r.call(verb, payload)
        except ProtocolError as exc:
            got = exc.code
            assert got in CODES and got != "internal", f"{where()} got {got}: {exc.message}"
            assert got == want, f"{where()} got {got} ({exc.message}), want {want}"
        except (NoReply, ServerGone) as exc:
            raise AssertionError(
                f"{where()} got no reply ({exc}); server exit code {self.served.proc.poll()}"
            ) from None
        else:
            assert isinstance(want, dict), f"{where()} was accepted: {str(got)[:300]}; want {want}"
            assert same(got, want), f"{where()}: a retry must get the cached reply, got {str(got)[:300]}"
        assert self.served.proc.poll() is None, f"{where()}: the server exited with {self.served.proc.poll()}"
        self.sent += 1
        self.kinds[kind] += 1

    # -- building blocks -------------------------------------------------------------------------

    def wire(self, values, shape: list | None = None) -> dict:
        data = np.asarray(values, dtype=np.float32).tobytes()
        return {"dtype": "float32", "shape": self.shape if shape is None else shape, "data": data}

    def new_rid(self) -> str:
        return text(self.rng, int(self.rng.integers(1, 129)))  # §6: 1-128 chars

    def any_lease(self) -> str:
        return self.lease if self.lease is not None and self.rng.random() < 0.7 else self.wrong_lease()

    def wrong_lease(self) -> str:
        rng, lease = self.rng, self.lease or ""
        while True:
            choices = ["", rng.bytes(8).hex(), text(rng, int(rng.integers(1, 20)))]
            if self.old_leases:
                choices.append(pick(rng, self.old_leases))
            if lease:
                i = int(rng.integers(len(lease)))
                choices += [lease[:i] + pick(rng, "0123456789abcdef") + lease[i + 1 :], lease + " ", lease[:-1]]
                choices += [lease.upper(), lease + "\0"]
            wrong = pick(rng, choices)
            if wrong != self.lease:
                return wrong

    def any_action(self) -> object:
        """An action of any kind: valid, refused or junk (what a check before the action stage ignores)."""
        return self.wire(self.model.action(self.rng)) if self.rng.random() < 0.5 else junk(self.rng)

    def retry_key(self) -> tuple[int, int] | None:
        return self.last_step[0] if self.last_step is not None else None

    def step_wire(self, lease: str, episode: int, t: int, action: object) -> dict:
        return {"v": 1, "lease": lease, "episode": episode, "t": t, "action": action}

    def any_step(self) -> dict:
        """A step with correct field types; (episode, t) current, retried or random; any action."""
        keys = [(uint(self.rng), uint(self.rng))]
        if self.episode is not None:
            keys.append((self.episode, self.t))
        if self.last_step is not None:
            keys.append(self.retry_key())
        episode, t = pick(self.rng, keys)
        return self.step_wire(self.any_lease(), episode, t, self.any_action())

    def base(self, verb: str) -> dict:
        """A request of `verb` that passes decode, v and field types (so it may well be accepted)."""
        if verb == "acquire":
            return {"v": 1, "client": self.client}
        if verb == "reset":
            return {"v": 1, "lease": self.any_lease(), "rid": self.new_rid(), "seed": uint(self.rng), "options": None}
        if verb == "step":
            if self.episode is not None and not self.ended:
                return self.step_wire(self.lease, self.episode, self.t, self.wire(self.model.action(self.rng)))
            return self.any_step()
        if verb == "release":
            return {"v": 1, "lease": self.any_lease()}
        return {"v": 1}

    def garble(self, wire: dict) -> dict:
        """Junk in the fields after `v` (which the v check comes before), half of the time."""
        if self.rng.random() < 0.5:
            for name in list(wire):
                if name != "v" and self.rng.random() < 0.5:
                    wire[name] = junk(self.rng)
        return wire

    def options_map(self) -> dict:
        return {text(self.rng, 4): junk(self.rng) for _ in range(int(self.rng.integers(0, 4)))}

    def in_episode(self) -> bool:
        return self.lease is not None and self.episode is not None and not self.ended

    def action_case(self, action: object, want: str) -> tuple | None:
        if not self.in_episode():
            return None
        return "step", self.step_wire(self.lease, self.episode, self.t, action), want

    def small_shape(self) -> list:
        """A shape numpy can build (rank <= 3, dims <= 4): huge or many dims are the WERE_INTERNAL cases below."""
        return [int(n) for n in self.rng.integers(0, 5, int(self.rng.integers(0, 4)))]

    # -- decode and v: any verb ------------------------------------------------------------------

    def case_empty(self):
        return pick(self.rng, VERBS), b"", "bad_request"

    def case_random_bytes(self):
        payload = self.rng.bytes(int(self.rng.integers(1, 200)))
        if self.rng.random() < 0.5:  # a map header, to get past the first byte of the decoder
            payload = bytes([0x80 + int(self.rng.integers(16))]) + payload
        want = early_code(payload)
        return None if want is None else (pick(self.rng, VERBS), payload, want)

    def case_truncated(self):
        verb = pick(self.rng, VERBS)
        full = pack(self.base(verb))
        return verb, full[: int(self.rng.integers(0, len(full)))], "bad_request"

    def case_trailing(self):
        verb = pick(self.rng, VERBS)
        return verb, pack(self.base(verb)) + self.rng.bytes(int(self.rng.integers(1, 9))), "bad_request"

    def case_mutated(self):
        verb = pick(self.rng, VERBS)
        payload = bytearray(pack(self.base(verb)))
        for _ in range(int(self.rng.integers(1, 4))):
            payload[int(self.rng.integers(len(payload)))] = int(self.rng.integers(256))
        want = early_code(bytes(payload))  # one that still decodes with v = 1 might be valid: drawn again
        return None if want is None else (verb, bytes(payload), want)

    def case_not_a_map(self):
        return pick(self.rng, VERBS), pack(junk(self.rng, skip=("map",))), "bad_request"

    def case_v_missing(self):
        verb = pick(self.rng, VERBS)
        wire = self.base(verb)
        del wire["v"]
        return verb, wire, "bad_request"

    def case_v_type(self):
        verb = pick(self.rng, VERBS)
        wire = self.base(verb)
        wire["v"] = pick(self.rng, [junk(self.rng, skip=("uint", "neg")), "1", 1.0, True])
        return verb, self.garble(wire), "bad_request"

    def case_v_other(self):
        verb = pick(self.rng, VERBS)
        wire = self.base(verb)
        v = pick(self.rng, [0, 2, 3, 255, junk(self.rng, skip=tuple(k for k in JUNK if k not in ("uint", "neg")))])
        if v == 1:
            return None
        wire["v"] = v
        return verb, self.garble(wire), "unsupported_version"

    def case_oversized(self):
        verb = pick(self.rng, VERBS)
        huge = self.rng.random() < 0.05
        size = int(self.rng.integers(2**16, 2**20)) if huge else MAX_BYTES + int(self.rng.integers(1, 3 * MAX_BYTES))
        if self.rng.random() < 0.5:
            return verb, self.rng.bytes(size), "bad_request"
        wire = self.base(verb)  # a request that would be accepted (or refused for its state) were it smaller
        wire["pad"] = self.rng.bytes(size)
        return verb, wire, "bad_request"

    # -- field types -----------------------------------------------------------------------------

    def case_step_field(self):
        wire = self.any_step()
        field = pick(self.rng, ["lease", "episode", "t", "action"])
        if field == "action" or self.rng.random() < 0.2:
            del wire[field]  # an action may be anything at this stage, but it must be there
        elif field == "lease":
            wire["lease"] = junk(self.rng, skip=("str",))
        else:
            wire[field] = pick(self.rng, [junk(self.rng, skip=("uint",)), -1, 1.0, True, float(self.t)])
        return "step", wire, "bad_request"

    def case_reset_field(self):
        rid = self.rid if self.rid is not None and self.rng.random() < 0.5 else self.new_rid()
        seed = uint(self.rng) if self.rng.random() < 0.5 else None
        wire = {"v": 1, "lease": self.any_lease(), "rid": rid, "seed": seed, "options": None}
        field = pick(self.rng, ["lease", "rid", "seed", "options"])
        if field in ("lease", "rid") and self.rng.random() < 0.2:
            del wire[field]
        elif field == "lease":
            wire["lease"] = junk(self.rng, skip=("str",))
        elif field == "rid":
            wire["rid"] = pick(self.rng, [junk(self.rng, skip=("str",)), "", "r" * int(self.rng.integers(129, 400))])
        elif field == "seed":
            wire["seed"] = pick(self.rng, [junk(self.rng, skip=("uint", "nil")), -1, -(2**63), 3.0, False])
        else:
            # Not a map, or a map holding a malformed ndarray (a map with exactly its keys is read as one).
            bad_array = pick(
                self.rng,
                [
                    {"dtype": "float32", "shape": [3], "data": b"\0" * 8},
                    {"dtype": "bool", "shape": [2], "data": b"\x00\x02"},
                    {"dtype": "float16", "shape": [1], "data": b"\0\0"},
                    {"dtype": "int32", "shape": [-1], "data": b""},
                ],
            )
            wire["options"] = pick(self.rng, [junk(self.rng, skip=("map", "nil")), {"level": bad_array}])
        return "reset", wire, "bad_request"

    def case_acquire_client(self):
        rng = self.rng
        good = "".join(pick(rng, CLIENT_CHARS) for _ in range(int(rng.integers(1, 20))))
        bad_char = pick(rng, [" ", "/", "*", "$", "#", "?", "\n", "\0", "é", "\u0660", text(rng, 1)])
        i = int(rng.integers(len(good) + 1))
        client = pick(
            rng, [junk(rng, skip=("str",)), "", "c" * int(rng.integers(65, 200)), good[:i] + bad_char + good[i:]]
        )
        if isinstance(client, str) and CLIENT_ID.fullmatch(client):
            return None
        return "acquire", {"v": 1, "client": client} if rng.random() < 0.9 else {"v": 1}, "bad_request"

    def case_release_field(self):
        wire = {"v": 1, "lease": junk(self.rng, skip=("str",))}
        if self.rng.random() < 0.2:
            del wire["lease"]
        return "release", wire, "bad_request"

    # -- lease -----------------------------------------------------------------------------------

    def case_wrong_lease(self):
        lease = self.wrong_lease()
        verb = pick(self.rng, ["step", "reset", "release"])
        if verb == "step":  # whatever (episode, t) and action: the lease is checked before them
            episode, t = (self.episode, self.t) if self.episode is not None else (uint(self.rng), uint(self.rng))
            if self.rng.random() < 0.5:
                episode, t = uint(self.rng), uint(self.rng)
            return "step", self.step_wire(lease, episode, t, self.any_action()), "no_lease"
        if verb == "reset":  # also the current rid: the lease is checked before the cache
            rid = self.rid if self.rid is not None and self.rng.random() < 0.5 else self.new_rid()
            wire = {"v": 1, "lease": lease, "rid": rid}
            if self.rng.random() < 0.7:
                wire["seed"] = pick(self.rng, [None, uint(self.rng)])
                wire["options"] = pick(self.rng, [None, self.options_map()])
            return "reset", wire, "no_lease"
        return "release", {"v": 1, "lease": lease}, "no_lease"

    def case_lease_held(self):
        if self.lease is None:
            return None
        other = "".join(pick(self.rng, CLIENT_CHARS) for _ in range(int(self.rng.integers(1, 65))))
        return None if other == self.client else ("acquire", {"v": 1, "client": other}, "lease_held")

    # -- not_reset, episode/t, episode_over ------------------------------------------------------

    def case_not_reset(self):
        if not self.ever_reset and self.rng.random() < 0.3:
            return "render", {"v": 1}, "not_reset"  # render: before the server's first reset
        if self.lease is None or self.episode is not None:
            return None
        old = self.episodes[-1] if self.episodes else uint(self.rng)
        episode = pick(self.rng, [old, uint(self.rng)])
        return "step", self.step_wire(self.lease, episode, uint(self.rng), self.any_action()), "not_reset"

    def case_stale_step(self):
        if self.lease is None or self.episode is None:
            return None
        rng, ep, t = self.rng, self.episode, self.t
        k = int(rng.integers(1, 5)) * pick(rng, [1, -1])
        keys = [(ep + k, t), (ep + k, uint(rng)), (uint(rng), t), (ep, t + abs(k)), (ep, uint(rng)), (ep, 2**64 - 1)]
        keys += [(old, int(rng.integers(0, 11))) for old in self.episodes[-3:]]
        if t >= 2:
            keys.append((ep, int(rng.integers(0, t - 1))))
        key = pick(rng, keys)
        if key in ((ep, t), self.retry_key()) or key[0] < 0:
            return None
        return "step", self.step_wire(self.lease, *key, self.any_action()), "stale_step"

    def case_episode_over(self):
        if self.lease is None or not self.ended:
            return None
        return "step", self.step_wire(self.lease, self.episode, self.t, self.any_action()), "episode_over"

    def case_retry_step(self):
        if self.last_step is None:
            return None
        (episode, t), reply = self.last_step
        return "step", self.step_wire(self.lease, episode, t, self.any_action()), reply

    def case_retry_reset(self):
        if self.rid is None:
            return None
        seed = pick(self.rng, [None, uint(self.rng)])
        options = pick(self.rng, [None, self.options_map()])
        return (
            "reset",
            {"v": 1, "lease": self.lease, "rid": self.rid, "seed": seed, "options": options},
            self.reset_reply,
        )

    # -- the action, at the current (episode, t) -------------------------------------------------

    def case_action_structure(self):
        return self.action_case(junk(self.rng, skip=("map",)), "shape_mismatch")

    def case_action_malformed(self):
        action = self.wire(self.model.action(self.rng))
        field = pick(self.rng, ["dtype", "shape", "data"])
        if self.rng.random() < 0.25:
            del action[field]
        elif field == "dtype":
            action["dtype"] = junk(self.rng, skip=("str",))
        elif field == "shape":
            bad_dim = pick(self.rng, [-1, 2.0, True, None, "2", junk(self.rng, skip=("uint",))])
            action["shape"] = pick(self.rng, [junk(self.rng, skip=("list",)), [*self.shape[:-1], bad_dim]])
        else:
            action["data"] = junk(self.rng, skip=("bin",))
        return self.action_case(action, "bad_request")

    def case_action_dtype(self):
        dtype = pick(self.rng, OTHER_DTYPES)
        shape = pick(self.rng, [self.shape, self.small_shape()])
        data = self.rng.bytes(int(self.rng.integers(0, 64)))  # the dtype is checked before the data length
        return self.action_case({"dtype": dtype, "shape": shape, "data": data}, "dtype_mismatch")

    def case_action_length(self):
        shape = pick(self.rng, [self.shape, self.small_shape()])
        size = int(np.prod(shape)) * 4
        length = int(self.rng.integers(0, 64))
        if length == size:
            return None
        return self.action_case({"dtype": "float32", "shape": shape, "data": self.rng.bytes(length)}, "bad_request")

    def case_action_shape(self):
        n = self.shape[0]
        shape = pick(self.rng, [[], [0], [n, 1], [1, n], [n + 1], [n - 1], [n, n], self.small_shape()])
        if shape == self.shape:
            return None
        values = self.rng.uniform(-1, 1, int(np.prod(shape))).astype(np.float32)
        return self.action_case(self.wire(values, shape=shape), "shape_mismatch")

    def case_action_not_finite(self):
        span = float(self.high.max() - self.low.min())
        values = self.rng.uniform(-3 * span, 3 * span, self.shape).astype(np.float32)  # maybe out of the box too
        for i in self.rng.choice(values.size, int(self.rng.integers(1, values.size + 1)), replace=False):
            bits = 0x7F800000 | int(self.rng.integers(1, 2**23)) | pick(self.rng, [0, 2**31])  # a NaN, any payload
            nan = np.array([bits], np.uint32).view(np.float32)[0]
            values[i] = pick(self.rng, [np.float32("nan"), np.float32("inf"), np.float32("-inf"), nan])
        return self.action_case(self.wire(values), "not_finite")

    def case_action_bounds(self):
        values = self.rng.uniform(self.low, self.high).astype(np.float32)
        for i in self.rng.choice(values.size, int(self.rng.integers(1, values.size + 1)), replace=False):
            above = self.rng.random() < 0.5
            edge = (self.high if above else self.low).ravel()[i]
            sign = 1.0 if above else -1.0
            just = np.nextafter(edge, np.float32(sign * np.inf))  # the next float32 past the edge
            far = np.float32(edge + sign * min(abs(self.rng.normal()) * 10.0 ** self.rng.integers(-3, 38), 3e38))
            values[i] = just if self.rng.random() < 0.3 else far
        if ((values >= self.low) & (values <= self.high)).all():
            return None  # `far` rounded back onto the edge
        return self.action_case(self.wire(values), "out_of_bounds")


def fuzz(fz: Fuzzer, total: int, sizes: tuple[int, int]) -> tuple[float, float]:
    """Episodes with a burst of bad requests before every step, until `total` were sent; RSS before, after."""
    pid, rss = fz.served.proc.pid, []

    def burst() -> None:
        fz.burst(int(fz.rng.integers(*sizes)))
        fz.check()
        if not rss and fz.sent >= total // 10:
            rss.append(rss_mib(pid))  # after a warm-up: allocator arenas and Zenoh buffers have settled

    burst()  # no lease held, no reset yet
    fz.acquire()
    burst()  # held, not reset
    episodes = 0
    while fz.sent < total:
        fz.reset()
        while not fz.ended and fz.sent < total:
            burst()
            fz.step()
        burst()  # an ended episode (or the last one, cut short)
        episodes += 1
        if episodes % 2 == 1:  # a lease change: the old lease and episodes must be refused as such
            fz.release()
            burst()
            fz.acquire()
            burst()
    if fz.in_episode():  # the env still works as it should after the last burst
        fz.step()
    else:
        fz.reset()
    fz.check()
    return rss[0], rss_mib(pid)


def report(capsys, name: str, fz: Fuzzer, before: float, after: float, took: float) -> None:
    with capsys.disabled():
        print(
            f"\nfuzz {name}: {fz.sent} requests fuzzed ({len(fz.kinds)} kinds) in {took:.1f} s, "
            f"{len(fz.episodes)} episodes; server VmRSS {before:.1f} -> {after:.1f} MiB ({after - before:+.2f})"
        )


def test_fuzz_the_mock(capsys):
    rng = np.random.default_rng(SEED)
    started = time.monotonic()
    with running("py_envs/Mock-v0", "--max-request-bytes", str(MAX_BYTES)) as served:
        fz = Fuzzer(served, MockModel(), rng)
        try:
            before, after = fuzz(fz, REQUESTS, (20, 60))
        finally:
            fz.r.close()
        assert served.proc.poll() is None
    report(capsys, "Mock-v0", fz, before, after, time.monotonic() - started)
    assert fz.sent >= REQUESTS >= 10_000
    assert set(fz.kinds) == {name for name, _ in KINDS}, "every kind of bad request was sent"
    assert after - before < RSS_GROWTH_MIB, f"server RSS grew {after - before:.1f} MiB over {fz.sent} requests"


def test_fuzz_the_mujoco_twin(capsys):
    rng = np.random.default_rng(SEED + 1)
    started = time.monotonic()
    model = TwinModel()
    with running("py_envs/BaxterInsertionTwin-v0", "--max-request-bytes", str(MAX_BYTES)) as served:
        fz = Fuzzer(served, model, rng)
        try:
            # About 40 valid steps (a MuJoCo step, and a render per burst, on both sides): an episode, a lease
            # change and most of another episode.
            before, after = fuzz(fz, TWIN_REQUESTS, (15, 35))
        finally:
            fz.r.close()
            model.close()
        assert served.proc.poll() is None
    report(capsys, "BaxterInsertionTwin-v0", fz, before, after, time.monotonic() - started)
    assert fz.sent >= TWIN_REQUESTS >= 1_000
    assert after - before < RSS_GROWTH_MIB, f"server RSS grew {after - before:.1f} MiB over {fz.sent} requests"


def test_refused_requests_do_not_refresh_the_lease():
    """§6: a failed request refreshes nothing, so a lease whose holder only sends refused requests expires."""
    ttl = 2.0
    with running("py_envs/Mock-v0", "--max-request-bytes", str(MAX_BYTES), "--lease-ttl", str(ttl)) as served:
        fz = Fuzzer(served, MockModel(), np.random.default_rng(SEED + 2))
        try:
            fz.acquire()
            fz.reset()  # the last request that refreshes the lease
            reset_at = time.monotonic()
            while time.monotonic() < reset_at + ttl / 2:  # well inside the TTL: every code still as prescribed
                fz.one(refused_only=True)
            time.sleep(max(0.0, reset_at + ttl + 0.5 - time.monotonic()))
            # Had the refusals refreshed it, the lease would live until ttl after the last one.
            assert fz.r.status()["holder"] is None
            wire = fz.step_wire(fz.lease, fz.episode, 0, fz.wire(fz.model.action(fz.rng)))
            assert fz.r.code("step", wire) == "no_lease"
        finally:
            fz.r.close()
        assert fz.sent > 50


# -- found by this fuzzer; each was answered `internal` before the fix -----------------------------------


def nested_options(depth: int, inner: bytes) -> bytes:
    """A reset with a wrong lease whose `options` map nests `depth` levels (msgpack itself allows 1023)."""
    head = pack({"v": 1, "lease": "not-the-lease", "rid": "r", "seed": None})
    return bytes([head[0] + 1]) + head[1:] + pack("options") + b"\x81\xa1a" + inner * depth + b"\x00"


def bad_options_array(shape: list) -> bytes:
    array_map = {"dtype": "float32", "shape": shape, "data": b"\0" * (4 * int(np.prod(shape, dtype=object)))}
    return pack({"v": 1, "lease": "not-the-lease", "rid": "r", "seed": None, "options": {"a": array_map}})


WERE_INTERNAL = {
    # values.from_wire recursed two Python frames per level: RecursionError from about 495 levels.
    "options-maps-600-deep": ("reset", nested_options(600, b"\x81\xa1a"), {"no_lease", "bad_request"}),
    "options-lists-1000-deep": ("reset", nested_options(1000, b"\x91"), {"no_lease", "bad_request"}),
    # ndarray.build: the data length matches (0 bytes, or 4 for 65 ones), numpy's reshape then raised.
    "options-array-shape-2^63x0": ("reset", bad_options_array([2**63, 0]), {"no_lease", "bad_request"}),
    "options-array-65-dims": ("reset", bad_options_array([1] * 65), {"no_lease", "bad_request"}),
    "action-shape-2^63x0": ("step", {"dtype": "float32", "shape": [2**63, 0], "data": b""}, None),
    "action-shape-0x2^62x4": ("step", {"dtype": "float32", "shape": [0, 2**62, 4], "data": b""}, None),
    "action-65-dims": ("step", {"dtype": "float32", "shape": [1] * 65, "data": b"\0" * 4}, None),
}


@pytest.fixture(scope="module")
def held():
    """A Mock with a lease held and an episode at t = 0, for the WERE_INTERNAL cases."""
    with running("py_envs/Mock-v0", "--max-request-bytes", str(MAX_BYTES)) as served:
        fz = Fuzzer(served, MockModel(), np.random.default_rng(SEED + 3))
        fz.acquire()
        fz.reset()
        yield fz
        fz.r.close()


@pytest.mark.parametrize("name", list(WERE_INTERNAL))
def test_requests_that_were_answered_internal_are_refused(held, name):
    verb, payload, want = WERE_INTERNAL[name]
    if verb == "step":  # at the current (episode, t): the action stage sees it; §6 order makes it a shape error
        payload = pack(held.step_wire(held.lease, held.episode, held.t, payload))
        want = {"shape_mismatch", "bad_request"}
    code = held.r.code(verb, payload)
    assert held.served.proc.poll() is None
    assert code in want, f"{name}: {verb} {payload[:120].hex()}... got {code}, want one of {sorted(want)}"
    held.check()
