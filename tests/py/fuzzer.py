"""The client test_fuzz.py drives: valid episodes checked against a model of the env, and bursts of bad requests.

MockModel and TwinModel say what each valid reset and step must give; Fuzzer sends them and the
bad requests of fuzz_requests.py, checking every reply; fuzz() is the episode loop the long runs use.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from collections import Counter

import gymnasium
import numpy as np

import py_envs  # noqa: F401 - registers the ids
from conftest import Raw, array
from envserver.errors import NoReply, ProtocolError, ServerGone
from fuzz_requests import ACCEPTED, KINDS, BadRequests
from fuzzing import CODES, MAX_BYTES, junk, pack, pick, same, text
from mock_model import image, start_x, vec
from mock_model import step as mock_step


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


class Fuzzer(BadRequests):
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
