"""The batched step on one env thread (batch.py `_step_all`), in this process, without Zenoh.

Each item's reply bytes are held to the Mock's closed form and to what the same step sent alone
(`Service.step`) would have given; errors per item (a stale `t`, a NaN action, an env that
raises) are answered for that item only and leave the others' steps applied.
"""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest

import mock_model as mm
from conftest import f32
from envserver.server.batch import BatchStep, Gather
from envserver.server.instance import EnvThread, Instance, ServeOptions
from envserver.server.state import LeaseBook
from envserver.wire import protocol

N = 5  # at least 4: the batch then checks its actions together (`Decoder.many`)


class Reply:
    """A query's reply object: keeps what was answered."""

    def __init__(self):
        self.payload = None
        self.error = None

    def ok(self, payload: bytes) -> bool:
        self.payload = payload
        return True

    def err(self, exc) -> bool:
        self.error = exc
        return True


class Inline:
    """An env thread that runs each piece of work at once, on the caller's thread."""

    def submit(self, handler, reply, payload) -> None:
        handler(reply, payload)


def served(n: int, **kwargs) -> tuple[list[Instance], EnvThread]:
    opts = ServeOptions(env="py_envs/Mock-v0", key="t", env_kwargs=kwargs, max_episode_steps=20)
    thread, book = EnvThread("env t"), LeaseBook()
    instances = [Instance(opts, f"t/{i}", "boot", None, None, book) for i in range(n)]
    for instance in instances:
        thread.make(instance)
    for instance in instances:
        assert instance.wait_ready() is None
    return instances, thread


@pytest.fixture
def vec():
    """(instances, lease, episodes, BatchStep) with every instance reset (seed i)."""
    instances, thread = served(N, raise_at_step=3)
    lease, episodes = None, []
    for i, instance in enumerate(instances):
        service = instance.service
        with service.state.lock:
            lease = service.state.acquire("c", time.monotonic())
        reply = Reply()
        service.reset(reply, protocol.pack({"v": 1, "lease": lease, "rid": f"r{i}", "seed": i}))
        episodes.append(msgpack.unpackb(reply.payload)["episode"])
    batch = BatchStep(instances, "t/step_batch", protocol.DEFAULT_MAX_REQUEST_BYTES)
    inline = Inline()
    for instance in instances:
        instance.env_thread = inline
    batch._one_thread = inline
    yield instances, lease, episodes, batch
    thread.stop(5.0)


def step_batch(batch: BatchStep, lease: str, items: list) -> list[dict]:
    reply = Reply()
    steps = [{"i": i, "episode": e, "t": t, "action": a} for i, e, t, a in items]
    batch.handle(reply, protocol.pack({"v": 1, "lease": lease, "steps": steps}))
    assert reply.error is None
    return protocol.unpack(reply.payload)["results"]


def test_items_reply_as_their_own_steps_and_as_the_mock_says(vec):
    instances, lease, episodes, batch = vec
    actions = [f32(0.1 * i, -0.5) for i in range(N)]
    results = step_batch(batch, lease, [(i, episodes[i], 0, actions[i]) for i in reversed(range(N))])
    assert [r["i"] for r in results] == list(reversed(range(N)))
    for r in results:
        i = r["i"]
        assert r["error"] is None
        reply = r["reply"]
        x, rewards = mm.rollout(i, [[0.1 * i, -0.5]])
        assert (reply["episode"], reply["t"]) == (episodes[i], 1)
        assert reply["reward"] == rewards[0] and reply["info"]["is_success"] is False
        obs = reply["obs"]
        assert obs["image"]["data"] == mm.image(i, 1).tobytes()
        assert obs["vec"]["data"] == mm.vec(x, 1).tobytes()
        np.testing.assert_array_equal(np.frombuffer(reply["info"]["x"]["data"], np.float64), x)
        # The same (episode, t) sent as a plain step is a retry: the cached bytes, item for item.
        alone = Reply()
        step = {"v": 1, "lease": lease, "episode": episodes[i], "t": 0, "action": actions[i]}
        instances[i].service.step(alone, protocol.pack(step))
        assert protocol.unpack(alone.payload) == reply


def test_each_item_fails_on_its_own(vec):
    instances, lease, episodes, batch = vec
    nan = f32(float("nan"), 0.0)
    items = [(0, episodes[0], 0, f32(0.5, 0.5)), (1, episodes[1], 1, f32(0, 0)), (2, episodes[2], 0, nan)]
    items += [(3, episodes[3], 0, f32(2.0, 0.0)), (4, episodes[4], 0, f32(-0.25, 0.0))]
    results = step_batch(batch, lease, items)
    codes = [r["error"]["code"] if r["error"] else None for r in results]
    assert codes == [None, "stale_step", "not_finite", "out_of_bounds", None]
    assert [r["reply"]["t"] if r["reply"] else None for r in results] == [1, None, None, None, 1]
    assert [inst.service.state.t for inst in instances] == [1, 0, 0, 0, 1]


def test_an_env_that_raises_is_an_internal_error_for_its_item_only(vec):
    instances, lease, episodes, batch = vec
    for t in range(3):
        results = step_batch(batch, lease, [(i, episodes[i], t, f32(0, 0)) for i in range(N)])
        assert all(r["error"] is None for r in results)
    late = instances[1].service
    late.env.unwrapped.raise_at_step = None  # only instance 1 gets past t = 3
    results = step_batch(batch, lease, [(i, episodes[i], 3, f32(0, 0)) for i in range(N)])
    errors = [r["error"] for r in results]
    assert errors[1] is None and results[1]["reply"]["t"] == 4
    for k in (0, 2, 3, 4):
        assert errors[k]["code"] == "internal" and "mock failure at step 3" in errors[k]["message"]
    # Nothing was cached for the failed steps: the retry runs the step again, and fails again.
    again = step_batch(batch, lease, [(0, episodes[0], 3, f32(0, 0)), (1, episodes[1], 3, f32(0, 0))])
    assert again[0]["error"]["code"] == "internal"
    assert again[1]["reply"] == results[1]["reply"]


def test_the_batch_reply_holds_each_item_once_in_order():
    gather_reply = Reply()
    gather = Gather(gather_reply, [2, 0, 1])
    step = protocol.encode(protocol.StepReply(1, 1, {"a": 1}, -0.5, False, False, {"is_success": False}))
    assert gather.slot(1).ok(step) and not gather.answered
    gather.expire("late")
    assert gather.answered and not gather.slot(0).ok(step)
    results = protocol.unpack(gather_reply.payload)["results"]
    assert [r["i"] for r in results] == [2, 0, 1]
    assert [r["error"]["code"] if r["error"] else None for r in results] == ["timeout", None, "timeout"]
    assert results[1]["reply"] == protocol.unpack(step)
