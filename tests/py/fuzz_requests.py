"""The bad requests test_fuzz.py sends: one `case_<kind>` per kind in KINDS, grouped by the §6 check they target.

BadRequests is mixed into fuzzer.Fuzzer and reads its state (rng, model, lease, episode, t, ...).
Each case returns (verb, wire map or raw payload, the code it must be refused with or the cached reply
it must get), or None when its kind does not apply in the current state.
"""

from __future__ import annotations

import numpy as np

from fuzzing import (
    CLIENT_CHARS,
    CLIENT_ID,
    JUNK,
    MAX_BYTES,
    OTHER_DTYPES,
    VERBS,
    early_code,
    junk,
    pack,
    pick,
    text,
    uint,
)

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


class BadRequests:
    """Request builders and the cases, over the state of the Fuzzer they are mixed into."""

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
        """A shape numpy can build (rank <= 3, dims <= 4): huge or many dims are test_fuzz.py's WERE_INTERNAL."""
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
