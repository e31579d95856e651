"""Exactly once and leases under stress (PROTOCOL.md §7): racing clients, duplicated and reordered
resets and steps, a lease expiring while others hammer the server. Real processes, real Zenoh.

The figures (racing requests, winners per round, expiry observed against the TTL) are printed;
`pytest -s` shows them.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest

from conftest import array, f32, running
from envserver.errors import ProtocolError
from mock_model import image, rollout, start_x, vec

ZERO = f32(0.0, 0.0)
DELAY = 0.2  # the slow Mock's reset_delay_s and step_delay_s: duplicates arrive while the first runs
JOIN_S = 20.0


@dataclass
class Outcome:
    value: dict | None  # the reply, or None when refused
    code: str | None  # the error code of a refusal
    message: str
    elapsed: float


def spawn(fn, errors: list) -> threading.Thread:
    """A started thread running fn; anything it raises lands in `errors` (the test asserts none)."""

    def target():
        try:
            fn()
        except BaseException as exc:
            errors.append(exc)

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread


def race(calls: list) -> list[Outcome]:
    """Run the calls on their own threads, released together by a barrier; their outcomes in order."""
    barrier, out, errors = threading.Barrier(len(calls)), [None] * len(calls), []

    def runner(i, fn):
        def run():
            barrier.wait(JOIN_S)
            start = time.monotonic()
            try:
                out[i] = Outcome(fn(), None, "", time.monotonic() - start)
            except ProtocolError as exc:
                out[i] = Outcome(None, exc.code, exc.message, time.monotonic() - start)

        return run

    for thread in [spawn(runner(i, fn), errors) for i, fn in enumerate(calls)]:
        thread.join(JOIN_S)
    assert not errors and None not in out, f"racers failed: {errors}"
    return out


def connect(raw, served, n: int) -> list:
    """n Raw clients, each with its own Zenoh session, opened in parallel."""
    clients, errors = [None] * n, []
    threads = [spawn(lambda i=i: clients.__setitem__(i, raw(served)), errors) for i in range(n)]
    for thread in threads:
        thread.join(JOIN_S)
    assert not errors and None not in clients, errors
    return clients


def expect(reply: dict, seed: int, actions: list) -> None:
    """A step reply is the Mock's closed form after `actions` from a reset with episode seed `seed`."""
    x, rewards = rollout(seed, actions)
    assert reply["t"] == len(actions)
    np.testing.assert_array_equal(array(reply["obs"]["image"]), image(seed, len(actions)))
    np.testing.assert_array_equal(array(reply["obs"]["vec"]), vec(x, len(actions)))
    assert reply["reward"] == rewards[-1] and array(reply["info"]["x"]).tolist() == x.tolist()


def step_wire(lease: str, episode: int, t: int, action) -> dict:
    return {"v": 1, "lease": lease, "episode": episode, "t": t, "action": action}


LOSER_TRIES = [  # what a loser tries while the winner steps, and the code it must get
    (lambda c, ep: c.acquire("racer-x"), "lease_held"),
    (lambda c, ep: c.reset("not-the-lease", seed=0), "no_lease"),
    (lambda c, ep: c.step("not-the-lease", ep, 1, ZERO), "no_lease"),
    (lambda c, ep: c.release("not-the-lease"), "no_lease"),
]


def race_round(clients: list, seed: int) -> tuple[list[int], int]:
    """One round: all acquire at once, the winner plays while the losers interfere, then releases.

    Returns the winners of the acquire race and the number of racing requests."""
    got = race([lambda c=c, i=i: c.acquire(f"racer-{i}") for i, c in enumerate(clients)])
    won = [i for i, o in enumerate(got) if o.code is None]
    assert len(won) == 1, [o.code for o in got]
    w, lease, me = won[0], got[won[0]].value, clients[won[0]]
    assert all(o.code == "lease_held" and f"'racer-{w}'" in o.message for o in got if o.code is not None)
    assert me.status()["holder"] == f"racer-{w}"
    a0, a1 = [0.5, -0.25], [-0.125, 0.75]
    ep = me.reset(lease, seed=seed)["episode"]
    me.step(lease, ep, 0, f32(*a0))
    losers = [c for i, c in enumerate(clients) if i != w]
    tries = [LOSER_TRIES[k % len(LOSER_TRIES)] for k in range(len(losers))]
    calls = [lambda: me.step(lease, ep, 1, f32(*a1))]
    calls += [lambda c=c, fn=fn: fn(c, ep) for c, (fn, _) in zip(losers, tries, strict=True)]
    during = race(calls)
    expect(during[0].value, seed, [a0, a1])  # the losers changed nothing
    assert [o.code for o in during[1:]] == [code for _, code in tries]
    status = me.status()
    assert (status["holder"], status["episode"], status["t"], status["busy"]) == (f"racer-{w}", ep, 2, False)
    expect(me.step(lease, ep, 2, ZERO), seed, [a0, a1, [0.0, 0.0]])
    assert me.release(lease) == {}
    return won, len(got) + len(during)


def test_sixteen_clients_race_for_one_env_and_exactly_one_wins_each_round(serve, raw):
    clients = connect(raw, serve(), 16)
    rounds = [race_round(clients, seed=100 + r) for r in range(5)]
    assert [len(won) for won, _ in rounds] == [1] * 5
    assert clients[0].status()["holder"] is None
    print(
        f"\nrace: {sum(n for _, n in rounds)} racing requests by 16 clients over {len(rounds)} rounds; "
        f"winners per round {[len(won) for won, _ in rounds]} (racer {[won[0] for won, _ in rounds]})"
    )


@pytest.fixture(scope="module")
def slow():
    with running("py_envs/Mock-v0", kwargs={"step_delay_s": DELAY, "reset_delay_s": DELAY}) as served:
        yield served


@pytest.fixture
def holder(slow, raw):
    """A Raw client holding the slow Mock's lease (released at the end), and 8 more clients."""
    me, *others = connect(raw, slow, 9)
    me.lease = me.acquire("dup-holder")
    yield me, others
    me.release(me.lease)


def test_concurrent_duplicate_resets_are_applied_once(holder):
    me, others = holder
    first = me.reset(me.lease, seed=40)["episode"]
    # 8 copies of one reset (one rid) at once, each with another seed: one runs, all get its reply
    got = race(
        [
            lambda c=c, s=s: c.reset(me.lease, seed=s, rid="one-rid")
            for s, c in zip(range(200, 208), others, strict=True)
        ]
    )
    assert all(o.code is None and o.value == got[0].value for o in got)
    reply = got[0].value
    ran = [s for s in range(200, 208) if np.array_equal(array(reply["obs"]["image"]), image(s, 0))]
    assert len(ran) == 1 and reply["episode"] == first + 1 and reply["t"] == 0
    np.testing.assert_array_equal(array(reply["obs"]["vec"]), vec(start_x(ran[0]), 0))
    assert min(o.elapsed for o in got) > 0.8 * DELAY  # every copy waited for the one that ran
    status = me.status()
    assert (status["episode"], status["t"], status["busy"]) == (first + 1, 0, False)
    expect(me.step(me.lease, first + 1, 0, f32(0.25, 0.25)), ran[0], [[0.25, 0.25]])
    # the env was reset once: a nil seed continues from the seed that ran, and the id counts one reset
    after = me.reset(me.lease, seed=None)
    assert after["episode"] == first + 2
    np.testing.assert_array_equal(array(after["obs"]["image"]), image(ran[0] + 1, 0))
    print(f"\nreset: 8 duplicates, seed {ran[0]} ran, replies after {[round(o.elapsed, 3) for o in got]} s")


def test_concurrent_duplicate_steps_are_applied_once(holder):
    me, others = holder
    ep = me.reset(me.lease, seed=23)["episode"]
    actions = [[-0.75 + 0.125 * i, 0.5 - 0.0625 * i] for i in range(8)]
    # 8 copies of step (ep, 0) at once, each with another action: matched on (episode, t) alone
    got = race([lambda c=c, a=a: c.step(me.lease, ep, 0, f32(*a)) for a, c in zip(actions, others, strict=True)])
    assert all(o.code is None and o.value == got[0].value for o in got)
    x = array(got[0].value["info"]["x"]).tolist()
    ran = [a for a in actions if rollout(23, [a])[0].tolist() == x]
    assert len(ran) == 1
    expect(got[0].value, 23, ran)
    assert min(o.elapsed for o in got) > 0.8 * DELAY
    status = me.status()
    assert (status["t"], status["busy"]) == (1, False)
    expect(me.step(me.lease, ep, 1, ZERO), 23, [ran[0], [0.0, 0.0]])  # advanced once, not eight times
    print(f"\nstep: 8 duplicates, action {ran[0]} ran, replies after {[round(o.elapsed, 3) for o in got]} s")


def test_reordered_late_and_final_duplicates_under_concurrency(holder):
    me, others = holder
    lease, seed = me.lease, 17
    ep = me.reset(lease, seed=seed)["episode"]
    acts = [[0.25 * ((t % 3) - 1), 0.125 * (t % 2)] for t in range(10)]

    def burst(*groups):  # (copies, t, action) groups sent at once, each copy by its own client
        sends = [(t, a) for n, t, a in groups for _ in range(n)]
        return race(
            [
                lambda c=c, t=t, a=a: c.step(lease, ep, t, a)
                for c, (t, a) in zip(others[: len(sends)], sends, strict=True)
            ]
        )

    # t + 1 overtakes t: stale, and the state is unchanged
    assert [o.code for o in burst((4, 1, f32(*acts[1])))] == ["stale_step"] * 4
    assert (me.status()["t"], me.status()["busy"]) == (0, False)
    got = burst((4, 0, f32(*acts[0])))
    assert all(o.value == got[0].value for o in got)
    expect(got[0].value, seed, acts[:1])
    got = burst((4, 1, f32(*acts[1])))
    assert all(o.value == got[0].value for o in got)
    expect(got[0].value, seed, acts[:2])
    # late copies: of the last step, the cached reply (action unread); of an older one, stale
    late = burst((4, 0, f32(*acts[0])), (4, 1, "junk"))
    assert [o.code for o in late[:4]] == ["stale_step"] * 4 and all(o.value == got[0].value for o in late[4:])
    assert me.status()["t"] == 2
    for t in range(2, 9):
        me.step(lease, ep, t, f32(*acts[t]))
    final = burst((4, 9, f32(*acts[9])))
    assert all(o.value == final[0].value for o in final)
    expect(final[0].value, seed, acts)
    assert final[0].value["truncated"] is True and final[0].value["info"]["termination"] == "time_limit"
    after = burst((3, 10, ZERO), (3, 9, "junk"), (2, 8, ZERO))
    assert [o.code for o in after] == ["episode_over"] * 3 + [None] * 3 + ["stale_step"] * 2
    assert all(o.value == final[0].value for o in after[3:6])
    status = me.status()
    assert (status["episode"], status["t"], status["busy"]) == (ep, 10, False)


def test_a_lease_expires_on_time_under_load_and_exactly_one_racer_takes_it(serve, raw):
    ttl, tolerance = 1.0, 0.75
    served = serve("py_envs/Mock-v0", "--lease-ttl", str(ttl))
    me, stale, watcher, painter, *racers = connect(raw, served, 4 + 8)
    lease = me.acquire("old-holder")
    ep = me.reset(lease, seed=3)["episode"]
    me.step(lease, ep, 0, ZERO)
    stop, errors = threading.Event(), []
    refused = [[] for _ in racers]  # per racer: (time, code) of each refused acquire
    wins, renewals, holders, frames, stale_codes = [], [], [], [], []

    def racer(i):
        mine = None
        while not stop.is_set():
            try:
                got = racers[i].acquire(f"racer-{i}")
            except ProtocolError as exc:
                refused[i].append((time.monotonic(), exc.code))
                continue
            if mine is None:
                mine = got
                wins.append((i, got, time.monotonic()))
            else:  # the winner renews by acquiring again
                renewals.append(got == mine)
                time.sleep(0.05)

    def watch():
        while not stop.is_set():
            holder = watcher.status()["holder"]
            holders.append((time.monotonic(), holder))

    def paint():
        while not stop.is_set():
            frames.append(np.array_equal(array(painter.call("render", {"v": 1})["frame"]), image(3, 1)))

    def refused_steps():  # the old holder's own refused requests must not refresh its lease either
        while not stop.is_set():
            try:
                stale.step(lease, ep, 7, ZERO)
            except ProtocolError as exc:
                stale_codes.append((time.monotonic(), exc.code))

    threads = [spawn(lambda i=i: racer(i), errors) for i in range(len(racers))]
    threads += [spawn(fn, errors) for fn in (watch, paint, refused_steps)]
    for _ in range(4):  # the holder renews through the load, then goes silent
        time.sleep(0.2)
        sent = time.monotonic()
        assert me.call("acquire", {"v": 1, "client": "old-holder"}) == {"lease": lease, "ttl_s": ttl}
        last_sent, last_reply = sent, time.monotonic()
    deadline = last_reply + ttl + 3.0
    while not wins and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.3)  # the losers go on racing against the new holder
    stop.set()
    for thread in threads:
        thread.join(JOIN_S)
    assert not errors, errors

    assert len(wins) == 1, wins
    w, new_lease, won_at = wins[0]
    assert new_lease != lease and renewals and all(renewals)
    expired = won_at - last_reply
    assert ttl < won_at - last_sent and expired < ttl + tolerance
    codes = [code for tries in refused for _, code in tries]
    assert set(codes) == {"lease_held"} and all(t < won_at for t, _ in refused[w])
    seen = [h for _, h in holders if h is not None]
    assert seen[0] == "old-holder" and seen[-1] == f"racer-{w}" and set(seen) == {"old-holder", f"racer-{w}"}
    gone = min(t for t, h in holders if h != "old-holder")
    assert last_sent + ttl < gone < last_reply + ttl + tolerance
    assert frames and all(frames)
    kinds = [code for _, code in stale_codes]
    assert set(kinds) == {"stale_step", "no_lease"} and kinds == sorted(kinds, key=lambda c: c == "no_lease")
    assert last_sent + ttl < min(t for t, c in stale_codes if c == "no_lease")

    assert me.code("step", step_wire(lease, ep, 1, ZERO)) == "no_lease"
    assert me.code("acquire", {"v": 1, "client": "old-holder"}) == "lease_held"
    winner = racers[w]
    assert winner.code("step", step_wire(new_lease, ep, 1, ZERO)) == "not_reset"
    new_ep = winner.reset(new_lease, seed=5)["episode"]
    assert new_ep == ep + 1
    expect(winner.step(new_lease, new_ep, 0, f32(0.5, 0.5)), 5, [[0.5, 0.5]])
    assert winner.status()["holder"] == f"racer-{w}"
    print(
        f"\nexpiry under load: TTL {ttl} s, lease passed {expired:.3f} s after the holder's last reply "
        f"({won_at - last_sent:.3f} s after its last send), holder gone per status after {gone - last_reply:.3f} s; "
        f"{len(codes)} refused acquires by {len(racers)} racers, {len(holders)} status, {len(frames)} renders, "
        f"{len(stale_codes)} refused steps; winner racer-{w}"
    )
