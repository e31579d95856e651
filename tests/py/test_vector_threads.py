"""`serve --num-envs N --env-threads one | per-env | auto`: one thread stepping every instance, or one each.

The two are held to the same replies, item for item: errors stay per item, the exactly-once
caches and the batch deadline work the same way, and a plain `step` query to one instance of a
shared thread is served like any other.
"""

from __future__ import annotations

import json
import secrets
import subprocess
import time

import numpy as np
import pytest

import mock_model as mm
from conftest import array, f32, running
from envserver import launch
from envserver.client.connection import Connection
from envserver.errors import ProtocolError
from envserver.server.instance import threads_wanted
from envserver.wire import protocol

N = 5


def clients(served):
    b = Connection(served.prefix, [served.endpoint])
    return b, [Connection(f"{served.prefix}/{i}", [served.endpoint]) for i in range(N)]


def close(b, insts):
    for c in [b, *insts]:
        c.close()


def outcome(result: dict) -> object:
    """A batch result without what differs between two servers by design (the episode ids)."""
    if result["error"] is not None:
        return ("error", result["i"], result["error"]["code"])
    reply = dict(result["reply"])
    reply.pop("episode")
    return ("reply", result["i"], protocol.pack(reply))


def script(served, clip: bool) -> list:
    """Resets, batches (well-formed, malformed items, retries, stale, over), and plain steps."""
    b, insts = clients(served)
    try:
        lease = {c.request("acquire", {"v": 1, "client": "same"})["lease"] for c in insts[:-1]}.pop()
        other = insts[-1].request("acquire", {"v": 1, "client": "other"})["lease"]
        eps = [
            c.request("reset", {"v": 1, "lease": lease, "rid": "r", "seed": i})["episode"]
            for i, c in enumerate(insts[:-1])
        ]
        insts[-1].request("reset", {"v": 1, "lease": other, "rid": "r", "seed": 9})
        eps.append(1)
        seen = []

        def batch(items):
            steps = [{"i": i, "episode": eps[i], "t": t, "action": a} for i, t, a in items]
            try:
                results = b.request("step_batch", {"v": 1, "lease": lease, "steps": steps})["results"]
            except ProtocolError as exc:
                seen.append(("batch error", exc.code))
                return
            seen.append([outcome(r) for r in results])

        wrong = {"dtype": "float64", "shape": [2], "data": np.zeros(2).tobytes()}
        batch([(i, 0, f32(0.1 * i, -0.2)) for i in range(N - 1)])
        batch([(i, 0, f32(0.1 * i, -0.2)) for i in range(N - 1)])  # a retry: the cached replies
        batch([(0, 1, f32(np.nan, 0)), (1, 1, f32(3.0, 0)), (2, 1, wrong), (3, 7, f32(0, 0)), (4, 0, f32(0, 0))])
        batch([(3, 1, f32(1.0, 1.0)), (2, 1, f32(-1.0, 1.0)), (1, 1, f32(0.5, 0.5)), (0, 1, f32(0.25, 0.0))])
        batch([(0, 2, f32(1.0, 1.0)), (0, 2, f32(1.0, 1.0))])  # an instance named twice
        for t in range(2, 8):  # instance 0 runs out of its box: terminated, then episode_over
            batch([(0, t, f32(1.0, 1.0)), (1, t, f32(0.0, 0.0))])
        batch([])
        # Plain steps between batches, on the same instances and caches.
        for i in (1, 2):
            t = insts[i].request("status", {"v": 1})["t"]
            step = {"v": 1, "lease": lease, "episode": eps[i], "t": t, "action": f32(0.5, -0.5)}
            reply = insts[i].request("step", step)
            seen.append(("step", i, protocol.pack({k: v for k, v in reply.items() if k != "episode"})))
            batch([(i, t, f32(0.5, -0.5)), (3, 2, f32(0.0, 0.0))])
        if clip:
            batch([(i, 99, f32(5.0, -5.0)) for i in range(2)])
            batch([(2, 3, f32(5.0, -5.0)), (3, 2, f32(-9.0, 0.5))])
        seen.append([c.request("status", {"v": 1})["t"] for c in insts])
        return seen
    finally:
        close(b, insts)


@pytest.mark.parametrize("clip", [False, True], ids=["refuse", "clip"])
def test_one_thread_and_per_env_threads_give_the_same_replies(clip):
    flags = ["--num-envs", str(N), "--max-episode-steps", "20", *(["--clip-actions"] if clip else [])]
    with running("py_envs/Mock-v0", *flags, "--env-threads", "one") as one:
        shared = script(one, clip)
    with running("py_envs/Mock-v0", *flags, "--env-threads", "per-env") as per_env:
        threaded = script(per_env, clip)
    assert shared == threaded
    results = [entry for batch in shared if isinstance(batch, list) for entry in batch if isinstance(entry, tuple)]
    codes = {entry[2] for entry in results if entry[0] == "error"}
    assert {"not_finite", "dtype_mismatch", "stale_step", "no_lease", "episode_over"} <= codes
    assert ("out_of_bounds" in codes) != clip
    assert ("batch error", "bad_request") in shared


def test_items_on_a_shared_thread_step_as_their_own_steps_would():
    with running("py_envs/Mock-v0", "--num-envs", "4", "--env-threads", "one") as s:
        b = Connection(s.prefix, [s.endpoint])
        insts = [Connection(f"{s.prefix}/{i}", [s.endpoint]) for i in range(4)]
        try:
            lease = {c.request("acquire", {"v": 1, "client": "c"})["lease"] for c in insts}.pop()
            seeds = [3, 1, 4, 1]
            eps = [
                c.request("reset", {"v": 1, "lease": lease, "rid": secrets.token_hex(4), "seed": sd})["episode"]
                for c, sd in zip(insts, seeds, strict=True)
            ]
            xs = [mm.start_x(sd) for sd in seeds]
            actions = [(0.5, -0.25), (0.0, 0.1), (-0.5, 0.5), (0.9, 0.9)]
            for t in range(3):
                steps = [{"i": i, "episode": eps[i], "t": t, "action": f32(*actions[i])} for i in (3, 0, 2, 1)]
                results = b.request("step_batch", {"v": 1, "lease": lease, "steps": steps})["results"]
                assert [r["i"] for r in results] == [3, 0, 2, 1]
                for r in results:
                    i = r["i"]
                    xs[i], reward, terminated, success = mm.step(xs[i], actions[i])
                    reply = r["reply"]
                    np.testing.assert_array_equal(array(reply["obs"]["vec"]), mm.vec(xs[i], t + 1))
                    np.testing.assert_array_equal(array(reply["obs"]["image"]), mm.image(seeds[i], t + 1))
                    assert (reply["reward"], reply["terminated"], reply["info"]["is_success"]) == (
                        reward,
                        terminated,
                        success,
                    )
        finally:
            close(b, insts)


def test_a_batch_on_a_shared_thread_is_answered_within_step_s_and_each_step_applied_once():
    # Two instances on one thread, steps of 1 s against a 0.5 s bound: the first item times out
    # through the watchdog, the second (queued behind it on the same thread) through the batch's
    # deadline; both steps still run, one after the other, and the retry gets their results.
    kwargs = {"step_delay_s": 1.0}
    with running(
        "py_envs/Mock-v0", "--num-envs", "2", "--step-timeout", "0.5", "--env-threads", "one", kwargs=kwargs
    ) as s:
        b = Connection(s.prefix, [s.endpoint])
        insts = [Connection(f"{s.prefix}/{i}", [s.endpoint]) for i in range(2)]
        try:
            lease = {c.request("acquire", {"v": 1, "client": "slow"})["lease"] for c in insts}.pop()
            eps = [
                c.request("reset", {"v": 1, "lease": lease, "rid": "r", "seed": i})["episode"]
                for i, c in enumerate(insts)
            ]
            steps = [{"i": i, "episode": eps[i], "t": 0, "action": f32(0.1, 0.1)} for i in range(2)]
            start = time.monotonic()
            results = b.request("step_batch", {"v": 1, "lease": lease, "steps": steps})["results"]
            took = time.monotonic() - start
            assert [r["error"]["code"] for r in results] == ["timeout", "timeout"]
            assert 0.45 < took < 0.95, took
            time.sleep(2.0)
            results = b.request("step_batch", {"v": 1, "lease": lease, "steps": steps})["results"]
            assert [(r["reply"]["episode"], r["reply"]["t"]) for r in results] == [(eps[0], 1), (eps[1], 1)]
            assert [c.request("status", {"v": 1})["t"] for c in insts] == [1, 1], "each step applied once"
        finally:
            close(b, insts)


class Env:
    def __init__(self, metadata):
        self.metadata = metadata


def test_auto_takes_the_envs_hint_else_one_thread():
    assert threads_wanted("auto", Env({})) == "one"
    assert threads_wanted("auto", Env({"envserver_threads": "per-env"})) == "per-env"
    assert threads_wanted("auto", Env({"envserver_threads": "bogus"})) == "one"
    assert threads_wanted("per-env", Env({"envserver_threads": "one"})) == "per-env"
    assert threads_wanted("one", Env({"envserver_threads": "per-env"})) == "one"


@pytest.mark.parametrize(
    ("kwargs", "flag", "want"),
    [
        ({}, "auto", "one (1 for 3"),
        ({"step_delay_s": 0.001}, "auto", "per-env (3 for 3"),
        ({}, "per-env", "per-env (3"),
    ],
)
def test_the_server_says_which_threads_it_chose(kwargs, flag, want):
    port = launch.free_port()
    argv = ["serve", "py_envs/Mock-v0", "--key", f"rlenv/t-{secrets.token_hex(3)}", "--listen", f"tcp/127.0.0.1:{port}"]
    argv += ["--num-envs", "3", "--env-threads", flag]
    if kwargs:
        argv += ["--env-kwargs", json.dumps(kwargs)]
    proc = launch.start(argv, stderr=subprocess.PIPE)
    launch.stop(proc)
    log = proc.stderr.read()
    proc.stderr.close()
    assert f"env threads: {want}" in log, log


def test_env_threads_must_be_known():
    with pytest.raises(RuntimeError, match="exit code 2"):
        launch.start(["serve", "py_envs/Mock-v0", "--key", "rlenv/x", "--num-envs", "2", "--env-threads", "two"])
