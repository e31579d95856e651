"""A vectorised server (`serve --num-envs N`, PROTOCOL.md §9): instances and the batched step."""

from __future__ import annotations

import secrets
import time

import numpy as np
import pytest

import mock_model as mm
from conftest import array, f32, running, start_server
from envserver import launch
from envserver.client.connection import Connection
from envserver.errors import ProtocolError
from envserver.wire import protocol

N = 4


@pytest.fixture(scope="module")
def vec_server(tmp_path_factory):
    record = tmp_path_factory.mktemp("record")
    served = start_server("py_envs/Mock-v0", "--num-envs", str(N), "--record", str(record))
    served.record = record
    yield served
    served.kill()
    launch.stop(served.proc)


@pytest.fixture
def conns(vec_server):
    """(batch connection, [instance connections]), closed after the test."""
    made = [Connection(vec_server.prefix, [vec_server.endpoint])]
    made += [Connection(f"{vec_server.prefix}/{i}", [vec_server.endpoint]) for i in range(N)]
    yield made[0], made[1:]
    for c in made:
        c.close()


def take_all(insts, client: str) -> str:
    leases = {c.request("acquire", {"v": 1, "client": client})["lease"] for c in insts}
    assert len(leases) == 1, "one client holds every instance under one token"
    return leases.pop()


def reset_all(insts, lease: str, seeds) -> list[int]:
    eps = []
    for c, s in zip(insts, seeds, strict=True):
        eps.append(c.request("reset", {"v": 1, "lease": lease, "rid": secrets.token_hex(4), "seed": s})["episode"])
    return eps


def batch(b, lease, items) -> list[dict]:
    steps = [{"i": i, "episode": e, "t": t, "action": a} for i, e, t, a in items]
    return b.request("step_batch", {"v": 1, "lease": lease, "steps": steps})["results"]


def release_all(insts, lease):
    for c in insts:
        c.request("release", {"v": 1, "lease": lease})


def test_the_batch_spec_names_the_count_and_instances_serve_the_plain_spec(conns):
    b, insts = conns
    common = b.request("spec", {"v": 1})
    assert common["metadata"]["num_envs"] == N
    for c in insts:
        one = c.request("spec", {"v": 1})
        assert "num_envs" not in one["metadata"] and one["boot"] == common["boot"]
        assert one["action_space"] == common["action_space"]
        assert one["observation_space"] == common["observation_space"]


def test_one_batch_steps_every_instance_as_its_own_step_would(conns):
    b, insts = conns
    lease = take_all(insts, "vec-a")
    seeds = [11, 12, 13, 14]
    eps = reset_all(insts, lease, seeds)
    xs = [mm.start_x(s) for s in seeds]
    actions = [(0.1 * i, -0.2) for i in range(N)]
    for t in range(3):
        results = batch(b, lease, [(i, eps[i], t, f32(*actions[i])) for i in range(N)])
        assert [r["i"] for r in results] == list(range(N))
        for i, r in enumerate(results):
            assert r["error"] is None
            xs[i], reward, terminated, _ = mm.step(xs[i], actions[i])
            reply = r["reply"]
            assert (reply["episode"], reply["t"]) == (eps[i], t + 1)
            np.testing.assert_array_equal(array(reply["obs"]["vec"]), mm.vec(xs[i], t + 1))
            assert reply["reward"] == reward and reply["terminated"] == terminated
    for c, ep in zip(insts, eps, strict=True):
        assert c.request("status", {"v": 1})["t"] == 3 and c.request("status", {"v": 1})["episode"] == ep
    release_all(insts, lease)


def test_a_repeated_batch_is_answered_from_the_caches_and_applied_once(conns):
    b, insts = conns
    lease = take_all(insts, "vec-b")
    eps = reset_all(insts, lease, range(N))
    items = [(i, eps[i], 0, f32(0.3, 0.3)) for i in range(N)]
    first = batch(b, lease, items)
    assert batch(b, lease, items) == first
    # Instance 0 one step further, then a batch mixing the old t (stale) and the current one.
    batch(b, lease, [(0, eps[0], 1, f32(0.0, 0.0))])
    mixed = batch(b, lease, [(0, eps[0], 0, f32(0.3, 0.3)), (1, eps[1], 1, f32(0.0, 0.0))])
    assert mixed[0]["reply"] is None and mixed[0]["error"]["code"] == "stale_step"
    assert mixed[1]["error"] is None and mixed[1]["reply"]["t"] == 2
    x = mm.step(mm.step(mm.start_x(1), (0.3, 0.3))[0], (0.0, 0.0))[0]
    np.testing.assert_array_equal(array(mixed[1]["reply"]["obs"]["vec"]), mm.vec(x, 2))
    release_all(insts, lease)


def test_each_item_is_checked_on_its_own(conns):
    b, insts = conns
    lease = take_all(insts[:3], "vec-c")
    other = insts[3].request("acquire", {"v": 1, "client": "vec-other"})["lease"]
    eps = reset_all(insts[:3], lease, [1, 2, 3])
    reset_all(insts[3:], other, [4])
    wrong_shape = {"dtype": "float32", "shape": [3], "data": np.zeros(3, np.float32).tobytes()}
    results = batch(
        b,
        lease,
        [
            (0, eps[0], 0, wrong_shape),
            (1, eps[1], 0, f32(np.nan, 0)),
            (2, eps[2], 0, f32(0.5, 0.5)),
            (3, 1, 0, f32(0, 0)),
        ],
    )
    codes = [r["error"]["code"] if r["error"] else None for r in results]
    assert codes == ["shape_mismatch", "not_finite", None, "no_lease"]
    statuses = [c.request("status", {"v": 1})["t"] for c in insts]
    assert statuses == [0, 0, 1, 0], "refused items changed nothing, the accepted one stepped"
    release_all(insts[:3], lease)
    insts[3].request("release", {"v": 1, "lease": other})


def test_a_malformed_batch_is_one_bad_request_and_changes_nothing(conns):
    b, insts = conns
    lease = take_all(insts, "vec-d")
    eps = reset_all(insts, lease, range(N))
    for items in (
        [(0, eps[0], 0, f32(0, 0)), (0, eps[0], 0, f32(0, 0))],
        [(1, eps[1], 0, f32(0, 0)), (N, 1, 0, f32(0, 0))],
    ):
        steps = [{"i": i, "episode": e, "t": t, "action": a} for i, e, t, a in items]
        with pytest.raises(ProtocolError) as caught:
            b.request("step_batch", {"v": 1, "lease": lease, "steps": steps})
        assert caught.value.code == "bad_request"
    with pytest.raises(ProtocolError) as caught:
        b.request("step_batch", {"v": 1, "lease": lease, "steps": {"i": 0}})
    assert caught.value.code == "bad_request"
    assert [c.request("status", {"v": 1})["t"] for c in insts] == [0] * N
    assert batch(b, lease, []) == []
    release_all(insts, lease)


def test_an_ended_instance_is_not_reset_automatically(conns):
    b, insts = conns
    lease = take_all(insts[:1], "vec-e")
    (ep,) = reset_all(insts[:1], lease, [0])
    t = 0
    while True:
        (r,) = batch(b, lease, [(0, ep, t, f32(1.0, 1.0))])
        t += 1
        if r["reply"]["terminated"] or r["reply"]["truncated"]:
            break
    (again,) = batch(b, lease, [(0, ep, t - 1, f32(1.0, 1.0))])
    assert again == r, "the final step's retry is its cached reply"
    (over,) = batch(b, lease, [(0, ep, t, f32(1.0, 1.0))])
    assert over["error"]["code"] == "episode_over"
    release_all(insts[:1], lease)


def test_each_instance_records_to_its_own_directory(vec_server, conns):
    b, insts = conns
    lease = take_all(insts, "vec-f")
    eps = reset_all(insts, lease, range(N))
    batch(b, lease, [(i, eps[i], 0, f32(0.1, 0.1)) for i in range(N)])
    release_all(insts, lease)  # a lease end files the episode
    deadline = time.monotonic() + 10  # a writer thread files episodes
    for i in range(N):
        pattern = f"episode_*_{eps[i]:015d}.npz"
        while not (files := sorted((vec_server.record / str(i)).glob(pattern))) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert len(files) == 1, f"instance {i}"
        with np.load(files[0]) as z:
            assert z["action"].shape == (1, 2)


def test_num_envs_must_be_positive():
    with pytest.raises(RuntimeError, match="exit code 2"):
        start_server("py_envs/Mock-v0", "--num-envs", "0")


def test_a_batch_is_answered_within_step_s_even_behind_a_slow_step():
    # Steps take 2 s against a 0.4 s bound. The first batch's items time out through the
    # watchdogs; its retry queues behind the running steps, where no watchdog looks: the batch's
    # own deadline answers it. Once the steps are done the retry gets them, applied once.
    with running("py_envs/Mock-v0", "--num-envs", "2", "--step-timeout", "0.4", kwargs={"step_delay_s": 2.0}) as s:
        b = Connection(s.prefix, [s.endpoint])
        insts = [Connection(f"{s.prefix}/{i}", [s.endpoint]) for i in range(2)]
        try:
            lease = take_all(insts, "vec-slow")
            eps = reset_all(insts, lease, [1, 2])
            items = [(i, eps[i], 0, f32(0.1, 0.1)) for i in range(2)]
            for _ in range(2):
                start = time.monotonic()
                results = batch(b, lease, items)
                took = time.monotonic() - start
                assert [r["error"]["code"] for r in results] == ["timeout", "timeout"]
                assert 0.35 < took < 0.8, took
            time.sleep(2.0)
            results = batch(b, lease, items)
            assert [(r["reply"]["episode"], r["reply"]["t"]) for r in results] == [(eps[0], 1), (eps[1], 1)]
            assert [c.request("status", {"v": 1})["t"] for c in insts] == [1, 1], "each step applied once"
        finally:
            for c in [b, *insts]:
                c.close()


def test_an_instance_that_cannot_start_stops_the_server_cleanly(tmp_path):
    # Instance 1 cannot make its recording directory while instance 0 starts fine: the server
    # exits with its startup code, not a traceback from stopping what never started.
    (tmp_path / "1").write_text("not a directory")
    with pytest.raises(RuntimeError, match="exit code 2"):
        start_server("py_envs/Mock-v0", "--num-envs", "2", "--record", str(tmp_path))


def test_the_batch_reply_bytes_are_canonical():
    from envserver.server.batch import Gather

    step = protocol.encode(
        protocol.StepReply(1, 1, {"a": 1}, -0.5, False, False, {"is_success": False}),
    )
    item = Gather.item(3, step, None)
    expected = protocol.pack({"i": 3, "reply": protocol.unpack(step), "error": None})
    assert item == expected


def test_malformed_batches_are_typed_errors_and_change_nothing(conns):
    """500 random broken `step_batch` requests: never `internal`, never a step taken."""
    b, insts = conns
    lease = take_all(insts, "vec-fuzz")
    eps = reset_all(insts, lease, range(N))
    rng = np.random.default_rng(0)
    junk = [None, True, -1, 2**64 - 1, 1.5, "x", b"\x00", [], {}, {"i": 0}, [[0]], float("nan")]
    good = {"i": 0, "episode": eps[0], "t": 0, "action": f32(9.0, 0.0)}  # out of bounds: refused per item
    codes = {}
    for k in range(500):
        kind = k % 5
        if kind == 0:
            payload = rng.bytes(int(rng.integers(1, 64)))
        else:
            steps = [dict(good) for _ in range(int(rng.integers(1, 4)))]
            item = steps[int(rng.integers(len(steps)))]
            field = ["i", "episode", "t", "action"][int(rng.integers(4))]
            item[field] = junk[int(rng.integers(len(junk)))]
            wire = {"v": 1, "lease": lease, "steps": steps}
            if kind == 4:
                wire["steps"] = junk[int(rng.integers(len(junk)))]
            payload = protocol.pack(wire)
        try:
            results = b.request_bytes("step_batch", payload)["results"]
            got = [r["error"]["code"] for r in results]
        except ProtocolError as exc:
            got = [exc.code]
        for code in got:
            codes[code] = codes.get(code, 0) + 1
    print("step_batch fuzz codes:", codes)
    assert "internal" not in codes, codes
    assert set(codes) <= {"bad_request", "out_of_bounds", "dtype_mismatch", "shape_mismatch", "stale_step"}, codes
    assert [c.request("status", {"v": 1})["t"] for c in insts] == [0] * N, "nothing was stepped"
    release_all(insts, lease)
