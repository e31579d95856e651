"""Write the protocol's golden vectors: canonical msgpack bytes and their JSON meaning.

Run from the repository root: ``python schemas/golden/generate.py``. It builds every message as
plain Python data in the key order PROTOCOL.md lists (it deliberately uses only ``msgpack`` and
``json``, not envserver's encoder, so the vectors are an independent statement of the format) and
writes ``<name>.msgpack``, ``<name>.json`` and ``index.json`` (name -> message type). The vectors
are committed; the tests in both languages only read them.

JSON meaning: a bin value is ``{"$bin": "<hex>"}``; a float is written with a decimal point or an
exponent (ints never are); NaN and infinities are the strings ``"NaN"``, ``"Infinity"``,
``"-Infinity"``.
"""

import json
import math
import pathlib
import struct

import msgpack

HERE = pathlib.Path(__file__).resolve().parent
INF = float("inf")


def nd(dtype, shape, values):
    fmt = {"uint8": "B", "int8": "b", "int32": "i", "int64": "q", "float32": "f", "float64": "d", "bool": "?"}[dtype]
    data = struct.pack("<" + fmt * len(values), *values)
    return {"dtype": dtype, "shape": list(shape), "data": data}


def box(dtype, shape, low, high):
    n = math.prod(shape)
    return {"type": "box", "dtype": dtype, "shape": list(shape), "low": nd(dtype, shape, [low] * n), "high": nd(dtype, shape, [high] * n)}


BOOT = "5f0c1e7a9b3d42c8a6e1f0b2c3d4e5f6"
LEASE = "b7d2c9e04f1a4e3b"
CHAIN = [
    {"type": "fixed", "origin_xyz": [0.024645, -0.219645, 0.118588], "origin_rpy": [0.0, 0.0, -0.7854], "axis": None},
    {"type": "revolute", "origin_xyz": [0.055695, 0.0, 0.011038], "origin_rpy": [0.0, 0.0, 0.0], "axis": [0.0, 0.0, 1.0]},
    {"type": "revolute", "origin_xyz": [0.069, 0.0, 0.27035], "origin_rpy": [-1.5707963267948966, 0.0, 0.0], "axis": [0.0, 0.0, 1.0]},
]
TOOL = {"origin_xyz": [0.0, 0.0, 0.11355], "origin_rpy": [0.0, 0.0, 0.0]}

SPEC_DICT = {
    "v": 1,
    "boot": BOOT,
    "name": "py_envs/Mock-v0",
    "observation_space": {
        "type": "dict",
        "spaces": {"image": box("uint8", [4, 4, 3], 0, 255), "vec": box("float32", [3], -INF, INF)},
    },
    "action_space": box("float32", [2], -1.0, 1.0),
    "reward_range": [-INF, INF],
    "max_episode_steps": 10,
    "render_fps": None,
    "clip_actions": False,
    "timeouts": {"reset_s": 10.0, "step_s": 5.0},
    "metadata": {"render_modes": ["rgb_array"], "scale": nd("float64", [2], [0.5, 2.0])},
    "constraints": [
        {"type": "joint_box", "obs_key": "joints", "lower": [-1.7, -2.147], "upper": [1.7, 1.047], "action_integrates": True},
        {"type": "ee_box", "obs_key": "joints", "chain": CHAIN, "tool": TOOL, "lower": [0.45, -0.7, 0.3], "upper": [0.8, -0.35, 0.55], "hard_lower": [0.35, -0.8, 0.2], "hard_upper": [0.9, -0.25, 0.65]},
    ],
}

SPEC_SPACES = {
    "v": 1,
    "boot": BOOT,
    "name": "tests:AllSpaces",
    "observation_space": {
        "type": "tuple",
        "spaces": [
            {"type": "discrete", "n": 5, "start": -2},
            {"type": "multi_discrete", "nvec": nd("int64", [3], [2, 3, 4]), "start": nd("int64", [3], [0, 0, 1])},
            {"type": "multi_binary", "shape": [2, 2]},
            box("float64", [1], -1.5, 1.5),
            box("int32", [2], -10, 10),
        ],
    },
    "action_space": {"type": "discrete", "n": 3, "start": 0},
    "reward_range": [-1.0, 1.0],
    "max_episode_steps": None,
    "render_fps": 30.0,
    "clip_actions": True,
    "timeouts": {"reset_s": 15.0, "step_s": 2.5},
    "metadata": {},
    "constraints": [],
}

OBS = {"image": nd("uint8", [4, 4, 3], [(7 * i) % 256 for i in range(48)]), "vec": nd("float32", [3], [0.25, -0.5, 0.0])}
OBS2 = {"image": nd("uint8", [4, 4, 3], [(7 * i + 31) % 256 for i in range(48)]), "vec": nd("float32", [3], [0.125, 0.75, 1.0])}

ERRORS = {
    "bad_request": "field 'lease' must be a str, got int",
    "unsupported_version": "protocol version 2 is not supported; this server speaks v1",
    "shape_mismatch": "action shape [3] does not match the action space's [2]",
    "dtype_mismatch": "action dtype float64 does not match the action space's float32",
    "out_of_bounds": "action [1.5, 0.0] is outside the box [-1, 1]; clip it or start the server with --clip-actions",
    "not_finite": "action holds NaN or inf",
    "no_lease": "this lease is not held (expired, released or never granted); acquire first",
    "lease_held": "env is held by client 'agent-1f3e'; wait for its release or expiry",
    "not_reset": "no episode: reset first",
    "episode_over": "episode 17 has ended; reset to start a new one",
    "stale_step": "step (episode 17, t 3) is not the current one (episode 17, t 5)",
    "timeout": "step took longer than the spec's step_s = 5.0 s; retry with the same (episode, t)",
    "internal": "the env raised RuntimeError: mock failure at step 3",
}

VECTORS = {
    # name: (message type, value)
    "spec_request": ("SpecRequest", {"v": 1}),
    "spec_dict_box_constraints": ("EnvSpec", SPEC_DICT),
    "spec_tuple_discrete_multi": ("EnvSpec", SPEC_SPACES),
    "status_request": ("StatusRequest", {"v": 1}),
    "status_idle": ("Status", {"boot": BOOT, "holder": None, "episode": None, "t": None, "busy": False}),
    "status_busy": ("Status", {"boot": BOOT, "holder": "agent-1f3e", "episode": 140737488355328, "t": 3, "busy": True}),
    "acquire_request": ("AcquireRequest", {"v": 1, "client": "agent-1f3e"}),
    "acquire_reply": ("AcquireReply", {"lease": LEASE, "ttl_s": 10.0}),
    "reset_request": ("ResetRequest", {"v": 1, "lease": LEASE, "rid": "r-0001", "seed": 18446744073709551615, "options": {"difficulty": 2, "mode": "hard"}}),
    "reset_request_noseed": ("ResetRequest", {"v": 1, "lease": LEASE, "rid": "r-0002", "seed": None, "options": None}),
    "reset_reply": ("ResetReply", {"episode": 17, "t": 0, "obs": OBS, "info": {"is_success": False}}),
    "step_request": ("StepRequest", {"v": 1, "lease": LEASE, "episode": 17, "t": 0, "action": nd("float32", [2], [0.5, -0.25])}),
    "step_request_discrete": ("StepRequest", {"v": 1, "lease": LEASE, "episode": 3, "t": 12, "action": 2}),
    "step_reply": ("StepReply", {"episode": 17, "t": 1, "obs": OBS2, "reward": -0.078125, "terminated": False, "truncated": False, "info": {"is_success": False, "x": nd("float64", [2], [0.125, 0.75])}}),
    "step_reply_final": ("StepReply", {"episode": 17, "t": 10, "obs": OBS2, "reward": 1.0, "terminated": True, "truncated": False, "info": {"is_success": True, "termination": "success", "applied_action": nd("float32", [2], [1.0, -1.0])}}),
    "step_reply_tuple": ("StepReply", {"episode": 3, "t": 13, "obs": [4, nd("int64", [3], [1, 2, 3]), nd("int8", [2, 2], [0, 1, 1, 0]), nd("float64", [1], [-0.5]), nd("int32", [2], [-10, 7])], "reward": -1.0, "terminated": False, "truncated": True, "info": {"is_success": False, "termination": "time_limit", "nan_reward_seen": float("nan"), "flag": nd("bool", [2], [True, False])}}),
    "render_request": ("RenderRequest", {"v": 1}),
    "render_reply": ("RenderReply", {"frame": nd("uint8", [2, 2, 3], list(range(0, 240, 20)))}),
    "release_request": ("ReleaseRequest", {"v": 1, "lease": LEASE}),
    "release_reply": ("ReleaseReply", {}),
    "step_batch_request": ("StepBatchRequest", {"v": 1, "lease": LEASE, "steps": [{"i": 0, "episode": 5, "t": 2, "action": nd("float32", [2], [0.0, 1.0])}, {"i": 1, "episode": 9, "t": 0, "action": nd("float32", [2], [-1.0, 0.5])}]}),
    "step_batch_reply": ("StepBatchReply", {"results": [{"i": 0, "reply": {"episode": 5, "t": 3, "obs": OBS, "reward": 0.5, "terminated": False, "truncated": False, "info": {"is_success": False}}, "error": None}, {"i": 1, "reply": None, "error": {"code": "stale_step", "message": "step (episode 9, t 0) is not the current one (episode 9, t 4)"}}]}),
}
for code, message in ERRORS.items():
    VECTORS[f"error_{code}"] = ("Error", {"code": code, "message": message})


def meaning(value):
    """The JSON meaning of a msgpack value (see the module docstring)."""
    if isinstance(value, bytes):
        return {"$bin": value.hex()}
    if isinstance(value, float):
        if math.isnan(value):
            return "NaN"
        if math.isinf(value):
            return "Infinity" if value > 0 else "-Infinity"
        return value
    if isinstance(value, dict):
        return {k: meaning(v) for k, v in value.items()}
    if isinstance(value, list):
        return [meaning(v) for v in value]
    return value


def main():
    index = {}
    for name, (kind, value) in VECTORS.items():
        (HERE / f"{name}.msgpack").write_bytes(msgpack.packb(value, use_bin_type=True))
        (HERE / f"{name}.json").write_text(json.dumps(meaning(value), indent=1) + "\n")
        index[name] = kind
    (HERE / "index.json").write_text(json.dumps(index, indent=1) + "\n")
    print(f"wrote {len(index)} vectors to {HERE}")


if __name__ == "__main__":
    main()
