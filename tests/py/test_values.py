"""ndarrays, spaces, free-form values and action checks, without a server."""

from __future__ import annotations

import math

import numpy as np
import pytest
from gymnasium import spaces

from envserver import errors
from envserver.wire import ndarray, protocol, values
from envserver.wire import spaces as wire_spaces
from envserver.wire.space_values import Decoder, Encoder


@pytest.mark.parametrize("dtype", list(ndarray.DTYPES))
def test_ndarray_round_trip_every_dtype(dtype):
    arr = (np.arange(6) % 2).astype(dtype).reshape(2, 3)
    wire = ndarray.encode(arr)
    assert wire["dtype"] == dtype and wire["shape"] == [2, 3]
    assert len(wire["data"]) == 6 * np.dtype(dtype).itemsize
    back = ndarray.decode(wire)
    assert back.dtype == arr.dtype and back.flags.writeable
    np.testing.assert_array_equal(back, arr)


def test_ndarray_is_little_endian_c_order():
    big = np.array([[1.0, 2.0], [3.0, 4.0]], dtype=">f4").T
    wire = ndarray.encode(big)
    assert wire["data"] == np.array([[1.0, 3.0], [2.0, 4.0]], dtype="<f4").tobytes()


@pytest.mark.parametrize(
    ("wire", "fragment"),
    [
        ({"dtype": "float32", "shape": [3], "data": b"\0" * 8}, "holds 8 bytes"),
        ({"dtype": "float16", "shape": [1], "data": b"\0\0"}, "not one of"),
        ({"dtype": "uint8", "shape": [-1], "data": b""}, "unsigned ints"),
        ({"dtype": "uint8", "shape": [1], "data": "x"}, "bin"),
        ({"dtype": "bool", "shape": [1], "data": b"\x02"}, "0 and 1"),
        ([1, 2], "must be a map"),
    ],
)
def test_malformed_ndarrays_are_bad_requests(wire, fragment):
    with pytest.raises(errors.BadRequest, match=fragment):
        ndarray.decode(wire)


SPACES = [
    spaces.Box(-1.0, 1.0, (2,), np.float32),
    spaces.Box(np.array([0, -5]), np.array([3, 5]), dtype=np.int64),
    spaces.Discrete(4, start=-1),
    spaces.MultiDiscrete([3, 5], start=[1, 0]),
    spaces.MultiBinary([2, 3]),
    spaces.Dict([("zeta", spaces.Discrete(2)), ("alpha", spaces.Box(0, 1, (1,)))]),
    spaces.Tuple([spaces.Discrete(2), spaces.Dict({"a": spaces.MultiBinary(3)})]),
]


@pytest.mark.parametrize("space", SPACES, ids=lambda s: type(s).__name__)
def test_space_round_trip(space):
    back = wire_spaces.from_wire(wire_spaces.to_wire(space))
    assert back == space
    if isinstance(space, spaces.Dict):
        assert list(back.spaces) == list(space.spaces)  # wire order, not sorted


def test_unsupported_spaces_are_refused():
    with pytest.raises(ValueError, match="no protocol form"):
        wire_spaces.to_wire(spaces.Text(5))
    with pytest.raises(ValueError, match="no protocol form"):
        wire_spaces.to_wire(spaces.Box(0, 1, (2,), np.float16))


@pytest.mark.parametrize("space", SPACES, ids=lambda s: type(s).__name__)
def test_space_values_round_trip(space):
    space.seed(3)
    value = space.sample()
    decoded = Decoder(space)(Encoder(space)(value)).value
    assert space.contains(decoded)
    assert protocol.pack(Encoder(space)(decoded)) == protocol.pack(Encoder(space)(value))


def test_free_form_values_become_wire_values():
    wire = values.to_wire(
        {
            "n": np.int32(3),
            "f": np.float32(0.5),
            "ok": np.bool_(True),
            7: (1, 2),
            "u16": np.array([1, 2], dtype=np.uint16),
            "huge": 2**70,
            "obj": object,
            "nested": {"a": np.zeros(2)},
        }
    )
    assert wire["n"] == 3 and type(wire["n"]) is int
    assert wire["f"] == 0.5 and type(wire["f"]) is float
    assert wire["ok"] is True
    assert wire["7"] == [1, 2]
    assert wire["u16"]["dtype"] == "int32"
    assert wire["huge"] == str(2**70)
    assert wire["obj"] == "<class 'object'>"
    assert wire["nested"]["a"]["dtype"] == "float64"
    back = values.from_wire(protocol.unpack(protocol.pack(wire)))
    assert back["u16"].tolist() == [1, 2] and back["nested"]["a"].tolist() == [0.0, 0.0]


BOX = spaces.Box(-1.0, 1.0, (2,), np.float32)


def action(values_, dtype="float32", shape=None):
    arr = np.array(values_, dtype=dtype)
    return {"dtype": dtype, "shape": list(arr.shape) if shape is None else shape, "data": arr.tobytes()}


@pytest.mark.parametrize(
    ("wire", "code"),
    [
        (3, "shape_mismatch"),
        (action([0.0, 0.0, 0.0], "float64"), "dtype_mismatch"),  # dtype is checked before shape
        (action([0.0, 0.0], shape=[3]), "bad_request"),  # data length before shape
        (action([0.0, 0.0, 0.0]), "shape_mismatch"),
        (action([math.nan, 5.0]), "not_finite"),  # finiteness before bounds
        (action([1.5, 0.0]), "out_of_bounds"),
        ({"dtype": "float32", "shape": [2]}, "bad_request"),
    ],
)
def test_action_checks_run_in_protocol_order(wire, code):
    with pytest.raises(errors.ProtocolError) as caught:
        Decoder(BOX)(wire)
    assert caught.value.code == code


def test_finiteness_is_checked_over_every_leaf_before_bounds():
    space = spaces.Dict([("a", BOX), ("b", BOX)])
    with pytest.raises(errors.NotFinite):
        Decoder(space)({"a": action([5.0, 0.0]), "b": action([math.inf, 0.0])})
    with pytest.raises(errors.ShapeMismatch, match="keys"):
        Decoder(space)({"a": action([0.0, 0.0])})


def test_clipping_clips_boxes_and_says_so_but_never_discrete():
    got = Decoder(BOX, clip=True)(action([1.5, -0.25]))
    assert got.clipped and got.value.tolist() == [1.0, -0.25] and got.value.dtype == np.float32
    assert not Decoder(BOX, clip=True)(action([0.5, -0.25])).clipped
    with pytest.raises(errors.OutOfBounds):
        Decoder(spaces.Discrete(3), clip=True)(3)
    with pytest.raises(errors.DtypeMismatch):
        Decoder(spaces.Discrete(3))(1.0)


def test_spec_hash_ignores_boot_and_follows_everything_else():
    def spec(boot, step_s):
        return protocol.EnvSpec(
            1, boot, "x", BOX, BOX, [-math.inf, math.inf], None, None, False, protocol.Timeouts(30.0, step_s), {}, []
        )

    assert protocol.spec_hash(spec("a" * 32, 10.0)) == protocol.spec_hash(spec("b" * 32, 10.0))
    assert protocol.spec_hash(spec("a" * 32, 10.0)) != protocol.spec_hash(spec("a" * 32, 11.0))
    assert len(protocol.spec_hash(spec("a" * 32, 10.0))) == 64


def test_request_field_checks_name_the_field():
    with pytest.raises(errors.BadRequest, match="field 'lease' must be a str, got int"):
        protocol.StepRequest.from_wire({"v": 1, "lease": 5, "episode": 1, "t": 0, "action": 0})
    with pytest.raises(errors.UnsupportedVersion, match="speaks v1"):
        protocol.StepRequest.from_wire({"v": 2, "lease": 5})
    with pytest.raises(errors.BadRequest, match="field 'v'"):
        protocol.SpecRequest.from_wire({"v": True})
    with pytest.raises(errors.BadRequest, match="missing field 'rid'"):
        protocol.ResetRequest.from_wire({"v": 1, "lease": "x"})
    with pytest.raises(errors.BadRequest, match="below 2\\^64"):
        protocol.ResetRequest.from_wire({"v": 1, "lease": "x", "rid": "r", "seed": 2**64, "options": None})
