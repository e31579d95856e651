"""Every golden vector decodes into its typed message and re-encodes to the same bytes."""

from __future__ import annotations

import json
import pathlib
import struct

import msgpack
import numpy as np
import pytest
from gymnasium import spaces

from envserver import errors
from envserver.wire import protocol
from envserver.wire.space_values import Decoder

GOLDEN = pathlib.Path(__file__).resolve().parents[2] / "schemas" / "golden"
INDEX = json.loads((GOLDEN / "index.json").read_text())


def golden(name: str) -> bytes:
    return (GOLDEN / f"{name}.msgpack").read_bytes()


def test_index_names_every_message_type_and_vector():
    assert set(INDEX.values()) == set(protocol.MESSAGES)
    assert sorted(p.stem for p in GOLDEN.glob("*.msgpack")) == sorted(INDEX)


@pytest.mark.parametrize("name", sorted(INDEX))
def test_round_trip_is_byte_identical(name):
    data = golden(name)
    msg = protocol.decode(protocol.MESSAGES[INDEX[name]], data)
    assert type(msg).__name__ == INDEX[name]
    assert protocol.encode(msg) == data


@pytest.mark.parametrize("name", sorted(INDEX))
def test_other_key_order_and_unknown_keys_decode_to_the_same_message(name):
    wire = msgpack.unpackb(golden(name))
    shuffled = {"zz_from_the_future": [1, "x"], **dict(reversed(list(wire.items())))}
    if "timeouts" in shuffled:
        shuffled["timeouts"] = {
            "extra": True,
            "step_s": wire["timeouts"]["step_s"],
            "reset_s": wire["timeouts"]["reset_s"],
        }
    msg = protocol.decode(protocol.MESSAGES[INDEX[name]], msgpack.packb(shuffled, use_bin_type=True))
    assert protocol.encode(msg) == golden(name)


def test_wider_ints_and_float32_scalars_are_accepted():
    wide_v = b"\x81\xa1v\xcf" + struct.pack(">Q", 1)  # {v: 1} with v as uint 64
    assert protocol.decode(protocol.SpecRequest, wide_v) == protocol.SpecRequest(v=1)
    single = msgpack.packb({"lease": "b7d2c9e04f1a4e3b", "ttl_s": 10.0}, use_single_float=True)
    assert single[-5] == 0xCA  # really a float 32 on the wire
    assert protocol.encode(protocol.decode(protocol.AcquireReply, single)) == golden("acquire_reply")


def test_spec_decodes_into_gymnasium_spaces_in_wire_order():
    spec = protocol.decode(protocol.EnvSpec, golden("spec_dict_box_constraints"))
    assert list(spec.observation_space.spaces) == ["image", "vec"]
    image = spec.observation_space["image"]
    assert (image.shape, image.dtype, int(image.low.min()), int(image.high.max())) == ((4, 4, 3), np.uint8, 0, 255)
    assert spec.action_space == spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert spec.timeouts == protocol.Timeouts(reset_s=10.0, step_s=5.0)
    assert spec.max_episode_steps == 10 and spec.render_fps is None and spec.clip_actions is False
    np.testing.assert_array_equal(spec.metadata["scale"], np.array([0.5, 2.0]))
    assert [c["type"] for c in spec.constraints] == ["joint_box", "ee_box"]
    assert spec.constraints[1]["chain"][0]["axis"] is None
    assert spec.constraints[1]["hard_lower"] == [0.35, -0.8, 0.2] and spec.constraints[1]["hard_upper"][2] == 0.65

    other = protocol.decode(protocol.EnvSpec, golden("spec_tuple_discrete_multi"))
    discrete, multi, binary, box, ints = other.observation_space.spaces
    assert (discrete.n, discrete.start) == (5, -2)
    assert multi.nvec.tolist() == [2, 3, 4] and multi.start.tolist() == [0, 0, 1]
    assert binary.shape == (2, 2)
    assert box.dtype == np.float64 and ints.dtype == np.int32
    assert other.action_space == spaces.Discrete(3)


def test_actions_and_observations_decode_against_their_spaces():
    spec = protocol.decode(protocol.EnvSpec, golden("spec_dict_box_constraints"))
    step = protocol.decode(protocol.StepRequest, golden("step_request"))
    action = Decoder(spec.action_space)(step.action).value
    assert action.dtype == np.float32 and action.tolist() == [0.5, -0.25]

    reply = protocol.decode(protocol.StepReply, golden("step_reply"), raw=("obs",))
    obs, _ = Decoder(spec.observation_space, "obs").parse(reply.obs)
    assert obs["image"].reshape(-1).tolist() == [(7 * i + 31) % 256 for i in range(48)]
    assert obs["vec"].tolist() == [0.125, 0.75, 1.0]
    assert reply.reward == -0.078125 and reply.info["x"].tolist() == [0.125, 0.75]

    tuple_spec = protocol.decode(protocol.EnvSpec, golden("spec_tuple_discrete_multi"))
    tup = protocol.decode(protocol.StepReply, golden("step_reply_tuple"), raw=("obs",))
    obs, _ = Decoder(tuple_spec.observation_space, "obs").parse(tup.obs)
    assert obs[0] == 4 and obs[1].dtype == np.int64 and obs[2].dtype == np.int8 and obs[4].tolist() == [-10, 7]
    assert np.isnan(tup.info["nan_reward_seen"]) and tup.info["flag"].tolist() == [True, False]
    assert tup.info["termination"] == "time_limit"


@pytest.mark.parametrize("name", sorted(n for n, kind in INDEX.items() if kind == "Error"))
def test_error_vectors_map_to_their_exception_class(name):
    err = protocol.decode(protocol.Error, golden(name))
    exc = errors.error_for(err.code, err.message)
    assert name == f"error_{exc.code}" and type(exc) is errors.ERROR_CLASSES[err.code]
    assert exc.message == err.message


def test_batch_reply_nests_step_replies_and_errors():
    batch = protocol.decode(protocol.StepBatchReply, golden("step_batch_reply"))
    first, second = batch.results
    assert first.reply.t == 3 and first.error is None
    assert second.reply is None and second.error.code == "stale_step"
