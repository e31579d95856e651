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

import time

import numpy as np
import pytest

from conftest import running
from fuzz_requests import KINDS
from fuzzer import Fuzzer, MockModel, TwinModel, fuzz, report
from fuzzing import MAX_BYTES, pack

SEED = 20240611
REQUESTS = max(10_000, int(os.environ.get("RLENV_FUZZ_REQUESTS", "0")))
TWIN_REQUESTS = max(1_000, REQUESTS // 10)
# The growth of the server's VmRSS from after a warm-up (a tenth of the requests) to the end. Measured
# on this project's 2-core machine: Mock +2.3 to +3.4 MiB over 10 000 requests, +3.7 over 40 000 and
# +4.0 over 100 000; twin +0.3 over 1 000 and +2.4 to +2.9 over 4 000 to 10 000. It levels off
# (allocator arenas, Zenoh's buffers), so the bound is 5 times the worst seen, and a leak of 2 KiB per
# request (a kept payload or traceback) already crosses it at 10 000.
RSS_GROWTH_MIB = 20.0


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
