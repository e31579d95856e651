"""The fast paths of the step: reply bytes written directly, one-pass request and action decoding.

Each is held to the general path it stands in for, byte for byte or refusal for refusal.
"""

from __future__ import annotations

import enum
import math

import numpy as np
import pytest
from gymnasium import spaces

from envserver import errors
from envserver.wire import protocol, replies
from envserver.wire.space_values import Decoder, Encoder
from envserver.wire.values import Encoded

OBS_SPACES = [
    spaces.Box(0, 255, (4, 4, 3), np.uint8),
    spaces.Box(-np.inf, np.inf, (3,), np.float32),
    spaces.Box(-1.0, 1.0, (), np.float64),
    spaces.Box(0, 1, (2, 0), np.float32),
    spaces.Box(-5, 5, (2,), np.int32),
    spaces.Box(0, 1, (3,), dtype=bool),
    spaces.Box(-1.0, 1.0, (2,), np.dtype(">f4")),
    spaces.Discrete(4, start=-1),
    spaces.MultiDiscrete([3, 5]),
    spaces.MultiBinary([2, 3]),
    spaces.Dict({"image": spaces.Box(0, 255, (2, 2, 3), np.uint8), "vec": spaces.Box(-1, 1, (2,))}),
    spaces.Tuple([spaces.Discrete(2), spaces.Dict({"a": spaces.MultiBinary(3)}), spaces.Box(0, 1, (17,))]),
    spaces.Dict({f"k{i}": spaces.Discrete(2) for i in range(20)}),
]


class Colour(enum.IntEnum):
    RED = 1


INFOS = [
    {},
    {"is_success": True},
    {"is_success": np.True_, "x": np.array([0.5, -0.25])},
    {"x": np.arange(6, dtype=np.int16).reshape(2, 3), "y": np.float32(1.5), "n": 2**70, "m": -3},
    {"termination": "success", "is_success": False, "s": "text", "none": None, "b": b"\x00\x01"},
    {"termination": 3, "t": (1, 2.0, "three")},
    {1: "int key", "nested": {2: [np.int64(3), {"deep": np.zeros(2, ">f8")}]}},
    {"big": np.zeros((2, 2), ">i4"), "obj": object, "colour": Colour.RED, "nan": math.nan, "inf": -math.inf},
    {"non_contiguous": np.arange(12, dtype=np.float32).reshape(3, 4)[:, ::2], "flag": np.bool_(False)},
    {f"key{i}": float(i) for i in range(20)},
    ["not", "a", "map"],
    None,
]


def reference_step(space, episode, t, obs, reward, terminated, truncated, info) -> bytes:
    wire = replies.info_wire(info, terminated, truncated, None)
    reply = protocol.StepReply(episode, t, Encoded(Encoder(space)(obs)), reward, terminated, truncated, Encoded(wire))
    return protocol.encode(reply)


@pytest.mark.parametrize("space", OBS_SPACES, ids=str)
def test_step_and_reset_replies_are_the_bytes_protocol_encode_writes(space):
    space.seed(0)
    writer = replies.ReplyWriter(space)
    for k, (episode, t) in enumerate([(0, 0), (1, 127), (2**48 - 1, 128), (2**64 - 1, 65536), (300, 2**32)]):
        obs = space.sample()
        reward = [-0.5, 0.0, math.nan, math.inf, 1e300][k]
        for terminated, truncated in [(False, False), (True, False), (False, True), (True, True)]:
            info = {"is_success": k % 2 == 0, "x": np.arange(3.0)}
            info_bytes = writer.info(info, terminated, truncated, None)
            got = writer.step(episode, t, obs, reward, terminated, truncated, info_bytes)
            assert got == reference_step(space, episode, t, obs, reward, terminated, truncated, info)
        wire = replies.info_wire(info, False, False, None)
        reset = protocol.ResetReply(episode, t, Encoded(Encoder(space)(obs)), Encoded(wire))
        assert writer.reset(episode, t, obs, writer.pack(wire)) == protocol.encode(reset)


@pytest.mark.parametrize("info", INFOS, ids=range(len(INFOS)))
def test_info_bytes_are_those_of_the_wire_form(info):
    writer = replies.ReplyWriter(spaces.Discrete(2))
    applied = {"dtype": "float32", "shape": [1], "data": b"\x00" * 4}
    for terminated, truncated, with_applied in [(False, False, False), (True, False, False), (False, True, True)]:
        extra = applied if with_applied else None
        for _ in range(2):  # the second time from the remembered keys and layouts
            got = writer.info(info, terminated, truncated, extra)
            assert got == protocol.pack(replies.info_wire(info, terminated, truncated, extra))


def test_an_obs_that_does_not_fit_its_space_fails_as_the_encoder_does():
    space = spaces.Dict({"a": spaces.Box(0, 1, (2,)), "b": spaces.Tuple([spaces.Discrete(2)])})
    writer = replies.ReplyWriter(space)
    for bad in [{"a": np.zeros(3), "b": (0,)}, {"a": np.zeros(2), "b": (0, 1)}]:
        with pytest.raises(ValueError) as fast:
            writer.step(1, 1, bad, 0.0, False, False, b"\x80")
        with pytest.raises(ValueError) as general:
            Encoder(space)(bad)
        assert str(fast.value) == str(general.value)


def test_batch_items_and_replies_are_canonical():
    step = protocol.encode(protocol.StepReply(1, 1, {"a": 1}, -0.5, False, False, {"is_success": False}))
    error = protocol.encode(protocol.Error("timeout", "late"))
    items = [replies.batch_item(3, step, None), replies.batch_item(2**40, None, error)]
    expected = {
        "results": [
            {"i": 3, "reply": protocol.unpack(step), "error": None},
            {"i": 2**40, "reply": None, "error": protocol.unpack(error)},
        ]
    }
    assert replies.batch_reply(items) == protocol.pack(expected)
    assert replies.batch_reply(items * 10) == protocol.pack({"results": expected["results"] * 10})


def test_uint_is_msgpacks_smallest_encoding():
    for n in [0, 1, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**64 - 1]:
        assert replies.uint(n) == protocol.pack(n)


# -- requests --------------------------------------------------------------------------------------

ACTION = {"dtype": "float32", "shape": [2], "data": np.zeros(2, np.float32).tobytes()}
STEPS = [
    {"v": 1, "lease": "l", "episode": 5, "t": 0, "action": ACTION},
    {"v": 1, "lease": "l", "episode": 5, "t": 0, "action": None},
    {"v": 1, "lease": "l", "episode": 5, "t": 0},
    {"v": True, "lease": "l", "episode": 5, "t": 0, "action": ACTION},
    {"v": 2, "lease": "l", "episode": 5, "t": 0, "action": ACTION},
    {"v": 1, "lease": 7, "episode": 5, "t": 0, "action": ACTION},
    {"v": 1, "lease": "l", "episode": -1, "t": 0, "action": ACTION},
    {"v": 1, "lease": "l", "episode": 5, "t": 1.0, "action": ACTION},
    {"v": 1, "lease": "l", "episode": True, "t": 0, "action": ACTION},
]


def outcome(fn, *args):
    try:
        return fn(*args)
    except errors.ProtocolError as exc:
        return (type(exc), exc.message)


@pytest.mark.parametrize("wire", STEPS, ids=range(len(STEPS)))
def test_step_requests_decode_as_the_field_checks_do(wire):
    payload = protocol.pack(wire)
    assert outcome(protocol.decode_step, payload) == outcome(protocol.decode, protocol.StepRequest, payload)
    item = {k: v for k, v in wire.items() if k not in ("v", "lease")} | {"i": 0}
    for steps in ([item], [item, dict(item, i=1)], [dict(item, i=1), {"i": 0}], item, [[]]):
        batch = protocol.pack({"v": wire["v"], "lease": wire.get("lease"), "steps": steps})
        got = outcome(protocol.decode_step_batch, batch)
        assert got == outcome(protocol.decode, protocol.StepBatchRequest, batch)
        tuples = outcome(protocol.step_batch_items, batch)
        if isinstance(got, tuple):
            assert tuples == got
        else:
            assert tuples == (got.lease, [(s.i, s.episode, s.t, s.action) for s in got.steps])


BOXES = [
    spaces.Box(-1.0, 1.0, (2,), np.float32),
    spaces.Box(np.array([-1.0, 0.0]), np.array([1.0, 2.0]), dtype=np.float64),
    spaces.Box(-np.inf, np.inf, (3,), np.float32),
    spaces.Box(0, 10, (2, 2), np.int64),
    spaces.Box(0, 255, (40,), np.uint8),
    spaces.Box(-1.0, 1.0, (0,), np.float32),
]


def nd(dtype, shape, values) -> dict:
    return {"dtype": dtype, "shape": shape, "data": np.asarray(values, dtype=dtype).tobytes()}


@pytest.mark.parametrize("space", BOXES, ids=str)
@pytest.mark.parametrize("clip", [False, True])
def test_the_fast_box_decoder_agrees_with_the_general_one(space, clip):
    name = str(np.dtype(space.dtype))
    shape = list(space.shape)
    size = int(np.prod(shape))
    general = Decoder(space, clip=clip)
    general._fast = None
    fast = Decoder(space, clip=clip)
    rng = np.random.default_rng(0)
    wires = [nd(name, shape, space.sample()) for _ in range(20)]
    wires += [nd(name, shape, rng.uniform(-20, 20, size).reshape(shape)) for _ in range(20)]
    if space.dtype.kind == "f" and size:
        wires += [nd(name, shape, np.full(shape, v)) for v in (np.nan, np.inf, -np.inf)]
    wires += [nd("float16", shape, np.zeros(shape)), nd(name, [*shape, 1], np.zeros([*shape, 1]))]
    wires += [{**nd(name, shape, np.zeros(shape)), "shape": [float(n) for n in shape]}, [1.0], None, 3]
    wires += [{"dtype": name, "shape": shape, "data": b"\x00"}, {"dtype": name, "shape": shape}]
    for wire in wires:
        a, b = outcome(fast, wire), outcome(general, wire)
        if isinstance(a, tuple):
            assert a == b, wire
        else:
            assert a.clipped == b.clipped and a.value.flags.writeable
            np.testing.assert_array_equal(a.value, b.value)
            assert a.value.dtype == b.value.dtype and a.value.shape == b.value.shape


@pytest.mark.parametrize("space", OBS_SPACES, ids=str)
@pytest.mark.parametrize("info", INFOS[:6], ids=range(6))
def test_a_step_with_its_info_is_the_step_with_the_info_bytes(space, info):
    space.seed(1)
    writer = replies.ReplyWriter(space)
    for terminated, truncated in [(False, False), (True, False), (False, True), (True, True)]:
        obs = space.sample()
        info_bytes = writer.info(info, terminated, truncated, None)
        want = writer.step(7, 300, obs, -0.25, terminated, truncated, info_bytes)
        assert writer.step_with_info(7, 300, obs, -0.25, terminated, truncated, info) == want
        assert want == reference_step(space, 7, 300, obs, -0.25, terminated, truncated, info)


FLAT = spaces.Dict({"a": spaces.Box(-1, 1, (2, 3), np.float32), "b": spaces.MultiDiscrete([3, 4])})


def test_observations_of_other_dtypes_or_layouts_encode_as_the_encoder_says():
    writer = replies.ReplyWriter(FLAT)
    base = np.arange(12, dtype=np.float32).reshape(3, 4) / 12
    for a, b in [
        (base[:2, :3], np.array([1, 2])),  # a non-contiguous view; int64 already
        (base[:2, :3].astype(np.float64), np.array([1, 2], np.int32)),  # converted to the space's dtypes
        (np.asfortranarray(base[:2, :3]), [2, 3]),  # Fortran order, a list
        (base[:2, :3].astype(">f4"), (0, 1)),  # big-endian
    ]:
        obs = {"a": a, "b": b, "extra": "ignored"}
        got = writer.step(1, 2, obs, 0.5, False, False, b"\x80")
        want = protocol.encode(protocol.StepReply(1, 2, Encoded(Encoder(FLAT)(obs)), 0.5, False, False, {}))
        assert got == want
        assert protocol.unpack(got)["obs"]["a"]["data"] == np.ascontiguousarray(a, np.float32).tobytes()


def test_a_flat_obs_that_does_not_fit_fails_as_the_encoder_does():
    for space, bad in [
        (FLAT, {"a": np.zeros((3, 2), np.float32), "b": np.zeros(2, np.int64)}),
        (FLAT, {"a": np.zeros((2, 3), np.float32)}),
        (FLAT, [np.zeros((2, 3), np.float32)]),
        (spaces.Box(0, 1, (2,), np.float32), np.zeros(3, np.float32)),
    ]:
        writer = replies.ReplyWriter(space)
        with pytest.raises(Exception) as fast:
            writer.step(1, 1, bad, 0.0, False, False, b"\x80")
        with pytest.raises(Exception) as general:
            Encoder(space)(bad)
        assert (type(fast.value), str(fast.value)) == (type(general.value), str(general.value))


@pytest.mark.parametrize("space", BOXES, ids=str)
@pytest.mark.parametrize("clip", [False, True])
def test_a_batch_of_actions_is_checked_as_each_action_would_be(space, clip):
    name, shape = str(np.dtype(space.dtype)), list(space.shape)
    decoder = Decoder(space, clip=clip)
    space.seed(2)
    good = [nd(name, shape, space.sample()) for _ in range(300)]  # past _SMALL_BATCH values: numpy's check
    outside = (np.nan, np.inf, -np.inf, 50.0, -50.0) if space.dtype.kind == "f" else (50, 300)
    bad = [nd(name, shape, np.full(shape, v)) for v in outside]
    bad += [nd("float16", shape, np.zeros(shape)), None, {"dtype": name, "shape": shape, "data": b"\x00"}]
    for batch in (good[:4], good[:6] + bad, good, bad + good[:3]):
        got = decoder.many(batch)
        assert len(got) == len(batch)
        for wire, value in zip(batch, got, strict=True):
            one = outcome(decoder, wire)
            accepted = not isinstance(one, tuple) and not one.clipped
            # An empty box has nothing to check together: each such action takes the one-by-one path.
            together = accepted and isinstance(wire, dict) and wire["dtype"] == name and space.shape != (0,)
            assert (value is not None) == together, wire
            if value is not None:
                np.testing.assert_array_equal(value, one.value)
                assert value.dtype == one.value.dtype and value.shape == one.value.shape
                assert value.flags.writeable
    assert decoder.many(good[:3]) == [None] * 3  # too few to check together


def test_large_observations_join_as_views_with_the_same_bytes():
    space = spaces.Dict({"pixels": spaces.Box(0, 255, (64, 64, 3), np.uint8), "v": spaces.Box(-1, 1, (1,))})
    writer = replies.ReplyWriter(space)
    pixels = np.arange(64 * 64 * 6, dtype=np.uint64).astype(np.uint8).reshape(64, 128, 3)
    for image in (pixels[:, :64], pixels[:, ::2], np.ascontiguousarray(pixels[:, ::2])):
        obs = {"pixels": image, "v": np.zeros(1, np.float32)}
        got = writer.step(3, 4, obs, 1.0, True, False, b"\x80")
        want = protocol.encode(protocol.StepReply(3, 4, Encoded(Encoder(space)(obs)), 1.0, True, False, {}))
        assert got == want
        assert protocol.unpack(got)["obs"]["pixels"]["data"] == np.ascontiguousarray(image).tobytes()
