"""Soak: `agent train --reconnect` against an env server that is SIGKILLed again and again.

    .venv/bin/python scripts/soak.py --env twin --minutes 30 --kill-every 2,4

One env server (`--record DIR`) and one `agent train --reconnect S` run for about `--minutes`;
every A to B minutes (`--kill-every A,B`, drawn uniformly) the server gets SIGKILL and is started
again on the same key, endpoint and record directory. When the run ends, its directory is held
against what the servers recorded:

- `metrics.csv` has one row per episode asked for, in order, and the replay buffer of the final
  checkpoint holds exactly the transitions the rows count (`pushed` = the last row's
  `env_steps`), cut into episodes where the rows say, each flagged only at its end;
- every exploration episode of the buffer matches a recorded episode transition for transition
  (state, action, reward, end flags), and no recording is matched twice (a duplicate) or left
  over beyond the evaluation episodes (a loss). An interrupted episode (row `interrupted`) may
  have no recording, since the killed server never wrote it, or match a recording's first steps;
- each state of an episode is the one the step before reached, and on the mock env every
  transition also obeys the env's closed form (py_envs/mock.py);
- memory stays bounded: the peak RSS (VmHWM, reset after each sample, so brief spikes count) of
  the servers in the last quarter of the run is at most `--max-growth` times that of the first
  quarter, and so is the agent's, less what its replay buffer explains: the buffer grows by
  design until it is full, and each checkpoint copies it three times over (BUFFER_COPIES). The
  agent's raw peaks are printed beside it; `rss.csv` holds every sample.

It prints a table and exits 1 on any failed check. `--env twin` serves the MuJoCo twin with its
`state` entry (`--env-kwargs '{"state": true}'`), so the agent learns from that vector and needs
no embedding; `--env mock` serves py_envs/Mock-v0 (its `vec` entry). Without `--episodes`, a short
run without kills first measures how many episodes fit in `--minutes`.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from envserver import launch  # noqa: E402


@dataclass(frozen=True)
class EnvChoice:
    name: str
    obs_key: str
    kwargs: dict


ENVS = {
    "twin": EnvChoice("py_envs/BaxterInsertionTwin-v0", "state", {"state": True}),
    # A step delay as the twin's own step time: most of a soak's kills then land inside an episode.
    "mock": EnvChoice("py_envs/Mock-v0", "vec", {"step_delay_s": 0.02}),
}


def kill_interval(text: str) -> tuple[float, float]:
    try:
        low, high = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give A,B in minutes, like 2,4") from None
    if not 0 < low <= high:
        raise argparse.ArgumentTypeError(f"{text!r}: need 0 < A <= B")
    return low, high


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", choices=sorted(ENVS), default="twin", help="the env to serve (twin)")
    p.add_argument("--env-kwargs", type=json.loads, metavar="JSON", help="replace the env's keyword arguments")
    p.add_argument("--minutes", type=float, default=30.0, help="how long the run should last (30)")
    p.add_argument("--kill-every", type=kill_interval, default=(2.0, 4.0), metavar="A,B", help="minutes (2,4)")
    p.add_argument("--episodes", type=int, help="episodes of the run (default: as many as fit in --minutes)")
    p.add_argument("--agent", default=os.environ.get("AGENT_BIN", str(REPO / "target/release/agent")))
    p.add_argument("--out", help="working directory (default: a new temporary one, kept)")
    p.add_argument("--seed", type=int, default=0, help="seed of the run and of the kill times (0)")
    p.add_argument("--reconnect", type=float, default=120.0, help="the agent's --reconnect seconds (120)")
    p.add_argument("--iterations", type=int, default=20, help="the agent's training iterations per episode (20)")
    p.add_argument("--checkpoint-every", type=int, default=50, help="the agent's checkpoint interval, episodes (50)")
    p.add_argument("--max-growth", type=float, default=1.2, help="last-quarter / first-quarter peak RSS bound (1.2)")
    p.add_argument("--sample-s", type=float, default=1.0, help="seconds between RSS samples (1)")
    return p.parse_args(argv)


def rss_kb(pid: int) -> tuple[int, int] | None:
    """(VmRSS, VmHWM) of a live process, in KiB."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    fields = dict(line.split(":", 1) for line in text.splitlines() if ":" in line)
    try:
        return int(fields["VmRSS"].split()[0]), int(fields["VmHWM"].split()[0])
    except (KeyError, ValueError):
        return None  # a zombie has no memory lines


class Servers:
    """The env server of the soak, started again on the same key, endpoint and record directory."""

    def __init__(self, env: EnvChoice, key: str, endpoint: str, record: Path | None, logs: Path):
        self.argv = ["serve", env.name, "--key", key, "--listen", endpoint]
        if env.kwargs:
            self.argv += ["--env-kwargs", json.dumps(env.kwargs)]
        if record is not None:
            self.argv += ["--record", str(record)]
        self.logs = logs
        self.proc: subprocess.Popen | None = None
        self.started = 0
        self.lock = threading.Lock()  # the sampler reads `proc` while the main thread swaps it

    def start(self) -> float:
        """Starts one; the seconds it took to get ready."""
        began = time.monotonic()
        with open(self.logs / f"server-{self.started}.log", "w") as log:
            proc = launch.start(self.argv, stderr=log, env={"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
        with self.lock:
            self.proc = proc
        self.started += 1
        return time.monotonic() - began

    def _end(self, how) -> None:
        with self.lock:
            proc, self.proc = self.proc, None
        if proc is None:
            return
        how(proc)
        if proc.stdout is not None:
            proc.stdout.close()

    def kill(self) -> None:
        self._end(lambda proc: (proc.send_signal(signal.SIGKILL), proc.wait()))

    def stop(self) -> None:
        """SIGTERM: the server files the recording in progress."""
        self._end(launch.stop)

    def pid(self) -> int | None:
        with self.lock:
            return None if self.proc is None else self.proc.pid


@dataclass
class Samples:
    t: list[float] = field(default_factory=list)
    agent_kb: list[int] = field(default_factory=list)
    server_kb: list[int | None] = field(default_factory=list)


def peak_since_last(pid: int) -> int | None:
    """KiB: the process's peak RSS since the last call, read from VmHWM and then reset (writing
    5 to clear_refs), so a checkpoint's brief spike between two samples is seen too. Falls back to
    the current RSS where the reset is not allowed."""
    mem = rss_kb(pid)
    if mem is None:
        return None
    try:
        Path(f"/proc/{pid}/clear_refs").write_text("5")
    except OSError:
        return mem[0]
    return mem[1]


def sample(agent: subprocess.Popen, servers: Servers, every_s: float, out: Samples, done: threading.Event) -> None:
    start = time.monotonic()
    while not done.wait(every_s):
        agent_kb = peak_since_last(agent.pid)
        if agent_kb is None:
            continue
        pid = servers.pid()
        out.t.append(time.monotonic() - start)
        out.agent_kb.append(agent_kb)
        out.server_kb.append(peak_since_last(pid) if pid is not None else None)


def agent_argv(args: argparse.Namespace, env: EnvChoice, key: str, endpoint: str, episodes: int, out: Path) -> list:
    return [
        *(args.agent, "train", "--env", key, "--connect", endpoint, "--obs-key", env.obs_key, "--explore", "ou"),
        *("--episodes", episodes, "--iterations", args.iterations, "--batch", 32, "--seed", args.seed),
        *("--reconnect", args.reconnect, "--checkpoint-every", args.checkpoint_every, "--out", out),
    ]


def calibrate(args: argparse.Namespace, env: EnvChoice, work: Path) -> int:
    """Episodes that fit in --minutes, from a run without kills of a tenth of it (10 to 60 s)."""
    d = work / "calibrate"
    d.mkdir()
    key, endpoint = f"rlenv/soak-cal-{os.getpid()}", f"tcp/127.0.0.1:{launch.free_port()}"
    servers = Servers(env, key, endpoint, None, d)
    servers.start()
    measure_s = min(60.0, max(10.0, args.minutes * 6.0))
    try:
        with open(d / "agent.log", "w") as log:
            argv = agent_argv(args, env, key, endpoint, 10**6, d / "run")
            agent = subprocess.Popen(list(map(str, argv)), stdout=log, stderr=subprocess.STDOUT)
            time.sleep(measure_s)
            agent.kill()
            agent.wait()
    finally:
        servers.stop()
    rows = read_rows(d / "run" / "metrics.csv")
    if len(rows) < 4:
        raise SystemExit(f"soak: calibration made {len(rows)} episodes in {measure_s:.0f} s; see {d}/agent.log")
    # The second half only: the first episodes pay for start-up. An estimate all the same, since
    # episodes lengthen or shorten as the policy learns; the table says how long the run took.
    half = rows[len(rows) // 2 - 1]
    rate = (len(rows) - len(rows) // 2) / (float(rows[-1]["wall_time"]) - float(half["wall_time"]))
    return max(10, int(rate * args.minutes * 60.0))


def read_rows(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def read_safetensors(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """The tensors and metadata of a safetensors file (8-byte header size, JSON header, data)."""
    raw = path.read_bytes()
    n = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8 : 8 + n])
    meta = header.pop("__metadata__", {})
    dtypes = {"F32": np.float32, "U8": np.uint8, "F64": np.float64, "I64": np.int64}
    data = memoryview(raw)[8 + n :]
    tensors = {}
    for name, t in header.items():
        begin, end = t["data_offsets"]
        tensors[name] = np.frombuffer(data[begin:end], dtype=dtypes[t["dtype"]]).reshape(t["shape"])
    return tensors, meta


@dataclass
class Recorded:
    name: str
    obs: np.ndarray  # [T+1, d] float32, as the agent holds states
    action: np.ndarray  # [T, a] float64, env units
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    used: int = 0

    @property
    def steps(self) -> int:
        return len(self.reward)

    @property
    def complete(self) -> bool:
        return self.steps > 0 and bool(self.terminated[-1] or self.truncated[-1])


def load_recordings(d: Path, obs_key: str) -> tuple[list[Recorded], dict]:
    """Every recorded episode, in the order served (servers in start order, episodes by id)."""
    eps, meta = [], {}
    for path in sorted(d.glob("episode_*.npz"), key=lambda p: p.stat().st_mtime):
        with np.load(path) as z:
            meta = json.loads(bytes(z["meta_json"]).decode())
            eps.append(
                Recorded(
                    path.name,
                    z[f"obs.{obs_key}"].astype(np.float32),
                    z["action"].astype(np.float64),
                    z["reward"],
                    z["terminated"],
                    z["truncated"],
                )
            )
    return eps, meta


@dataclass
class Check:
    what: str
    value: str
    ok: bool | None  # None: reported, not judged


def matches(rec: Recorded, z, a, r, zn, flags, steps: int, whole: bool) -> bool:
    """Whether the agent's `steps` transitions are the recording's (all of it when `whole`)."""
    if rec.steps < steps or (whole and rec.steps != steps):
        return False
    if not (np.array_equal(rec.obs[:steps], z) and np.array_equal(rec.obs[1 : steps + 1], zn)):
        return False
    if not np.allclose(rec.action[:steps], a, rtol=1e-5, atol=1e-6):
        return False
    if not np.allclose(rec.reward[:steps].astype(np.float32), r, rtol=1e-6, atol=1e-6):
        return False
    if whole:
        term, trunc = flags
        return bool(term[-1] == rec.terminated[-1] and trunc[-1] == rec.truncated[-1])
    return True


def mock_closed_form(z: np.ndarray, a: np.ndarray, r: np.ndarray, zn: np.ndarray) -> int:
    """Transitions that break py_envs/mock.py's x' = 0.5 x + a, t' = t + 1, r = -|x'|² (vec = [x, t])."""
    d = a.shape[1]
    x = 0.5 * z[:, :d].astype(np.float64) + a.astype(np.float64)
    bad = np.abs(zn[:, :d] - x).max(axis=1) > 1e-5
    bad |= zn[:, d] != z[:, d] + 1
    bad |= np.abs(r + (zn[:, :d].astype(np.float64) ** 2).sum(axis=1)) > 1e-4
    return int(bad.sum())


def verify(run: Path, record: Path, env: EnvChoice, episodes: int, kills: int, eval_episodes: int) -> list[Check]:
    checks: list[Check] = []
    add = checks.append
    rows = read_rows(run / "metrics.csv")
    numbers = [int(r["episode"]) for r in rows]
    add(Check("episodes in metrics.csv, in order", f"{len(rows)} of {episodes}", numbers == list(range(episodes))))
    if not rows:
        return checks
    tensors, meta = read_safetensors(run / "checkpoint" / "replay.safetensors")
    z, a, r, zn = tensors["z"], tensors["a"], tensors["r"], tensors["z_next"]
    term, trunc = tensors["terminated"].astype(bool), tensors["truncated"].astype(bool)
    held, pushed, counted = len(r), int(meta["pushed"]), int(rows[-1]["env_steps"])
    add(Check("transitions held / pushed / counted", f"{held} / {pushed} / {counted}", held == pushed == counted))
    recs, rec_meta = load_recordings(record, env.obs_key)
    low = np.asarray(rec_meta.get("action_low", [-1.0]), dtype=np.float64)
    high = np.asarray(rec_meta.get("action_high", [1.0]), dtype=np.float64)
    a_env = low + (a.astype(np.float64) + 1.0) * 0.5 * (high - low)  # the buffer holds normalised actions
    by_start: dict[bytes, list[Recorded]] = {}
    for rec in recs:
        by_start.setdefault(rec.obs[0].tobytes(), []).append(rec)

    flags_bad = unchained = matched = interrupted = unrecorded_cut = duplicated = 0
    lost_whole: list[int] = []
    begin = 0
    for row in rows:
        end = int(row["env_steps"])
        steps, cut = end - begin, row["termination"] == "interrupted"
        interrupted += cut
        if steps == 0:  # cut off before its first step was answered: nothing held, nothing to match
            begin = end
            continue
        sl = slice(begin, end)
        ends = term[sl] | trunc[sl]
        if ends[:-1].any() or not ends[-1] or (cut and (term[end - 1] or not trunc[end - 1])):
            flags_bad += 1
        # Each state is the one the step before reached: what holds an episode no server recorded.
        unchained += int((z[begin + 1 : end] != zn[begin : end - 1]).any(axis=1).sum())
        whole = not cut
        args = (z[sl], a_env[sl], r[sl], zn[sl], (term[sl], trunc[sl]), steps)
        found = [rec for rec in by_start.get(z[begin].tobytes(), []) if matches(rec, *args, whole)]
        # A cut-off episode matches the recording of its server's lease end, whose last step may
        # be the one whose reply never came; a whole one, a recording of exactly its length.
        free = [rec for rec in found if not rec.used and (whole or rec.steps <= steps + 1)]
        if free:
            free[0].used += 1
            matched += 1
        elif found:
            duplicated += 1
        elif cut:
            unrecorded_cut += 1
        else:
            lost_whole.append(int(row["episode"]))
        begin = end
    # A kill can cost the recording of the episode that just ended: the server dies before its
    # recorder's thread has written it, or while writing (a `.tmp` file stays behind).
    torn = len(list(record.glob("*.npz.tmp")))
    left = [rec for rec in recs if not rec.used]
    left_whole = sum(rec.complete for rec in left)
    left_steps = sum(rec.steps for rec in left if not rec.complete)
    evals = episodes * eval_episodes
    add(Check("episodes flagged only at their end", f"{flags_bad} wrong", flags_bad == 0))
    add(Check("transitions not starting where the one before ended", f"{unchained}", unchained == 0))
    add(Check("exploration episodes matched to a recording", f"{matched}", None))
    add(Check("episodes matching an already matched recording", f"{duplicated}", duplicated == 0))
    add(Check("interrupted episodes (of them unrecorded) / kills", f"{interrupted} ({unrecorded_cut}) / {kills}", None))
    add(Check("recordings a kill cut off mid-write", f"{torn}", None))
    # Whole episodes are exploration ones the buffer holds and evaluation ones it never does (an
    # evaluation a kill cut off is run again from its seed): beyond what kills explain, a whole
    # episode without its recording, or a recording left over, is a transition lost.
    unexplained = len(lost_whole) + (evals - left_whole)
    add(Check("whole episodes without a recording", f"{len(lost_whole)} {lost_whole[:5]}", None))
    add(Check("whole recordings left over / evaluation episodes", f"{left_whole} / {evals}", left_whole <= evals))
    add(Check("recordings missing, beyond one per kill", f"{max(0, unexplained - kills)}", 0 <= unexplained <= kills))
    add(Check("steps in unmatched partial recordings", f"{left_steps}", left_steps == 0))
    if env.name == ENVS["mock"].name:
        bad = mock_closed_form(z, a, r, zn)
        add(Check("transitions breaking the mock's closed form", f"{bad}", bad == 0))
    return checks


def quarter_peaks(t: list[float], kb: list[float | None]) -> list[float]:
    """Peak MiB in each quarter of the sampled time (NaN for a quarter without samples)."""
    if not t:
        return [float("nan")] * 4
    span = t[-1] or 1.0
    peaks = [float("-inf")] * 4
    for ti, k in zip(t, kb, strict=True):
        if k is not None:
            q = min(3, int(4 * ti / span))
            peaks[q] = max(peaks[q], k)
    return [p / 1024 if p > float("-inf") else float("nan") for p in peaks]


# What the agent's replay buffer may take, as multiples of the bytes it holds: the buffer itself
# (a fresh run touches its pages as it fills them) and, while a checkpoint is written, three
# copies of it (Replay::save: the f32 byte vectors, safetensors' output, the header-sorted copy).
# A resumed run measured +19 MiB at its checkpoint for 6.6 MiB held, under three copies.
BUFFER_COPIES = 4


def buffer_kib(run: Path, t: list[float]) -> list[float]:
    """KiB the replay buffer held at each sample time: transitions from the rows' wall times."""
    rows = read_rows(run / "metrics.csv")
    path = run / "checkpoint" / "replay.safetensors"
    if not rows or not path.is_file():
        return [0.0] * len(t)
    tensors, _ = read_safetensors(path)
    per = 4 * (2 * tensors["z"].shape[1] + tensors["a"].shape[1] + 1) + 2  # z, z_next, a, r; two flags
    wall = np.array([float(r["wall_time"]) for r in rows])
    steps = np.array([int(r["env_steps"]) for r in rows])
    at = np.searchsorted(wall, np.asarray(t), side="right")
    return [float(steps[i - 1]) * per / 1024 if i else 0.0 for i in at]


def memory_checks(s: Samples, run: Path, bound: float) -> list[Check]:
    """Peaks by quarter; the agent judged net of what its growing replay buffer explains."""
    buffer = buffer_kib(run, s.t)
    net = [k - BUFFER_COPIES * b for k, b in zip(s.agent_kb, buffer, strict=True)]
    out = []
    for who, kb, judged in (("agent", s.agent_kb, False), ("agent, less its buffer", net, True)):
        q = quarter_peaks(s.t, kb)
        text = " / ".join(f"{x:.0f}" for x in q) + f" MiB (last/first {q[3] / q[0]:.2f})"
        out.append(Check(f"{who}: peak RSS by quarter", text, bool(q[3] <= bound * q[0]) if judged else None))
    q = quarter_peaks(s.t, s.server_kb)
    text = " / ".join(f"{x:.0f}" for x in q) + f" MiB (last/first {q[3] / q[0]:.2f})"
    out.append(Check("server: peak RSS by quarter", text, bool(q[3] <= bound * q[0])))
    out.append(Check("replay buffer at the end", f"{buffer[-1] / 1024 if buffer else 0:.1f} MiB", None))
    return out


def table(checks: list[Check]) -> str:
    lines = ["| check | value | result |", "|---|---|---|"]
    for c in checks:
        lines.append(f"| {c.what} | {c.value} | {'-' if c.ok is None else 'ok' if c.ok else 'FAILED'} |")
    return "\n".join(lines)


def soak(args: argparse.Namespace) -> int:
    env = ENVS[args.env]
    if args.env_kwargs is not None:
        env = EnvChoice(env.name, env.obs_key, args.env_kwargs)
    if not Path(args.agent).is_file():
        raise SystemExit(f"soak: no agent binary at {args.agent} (build it, or pass --agent / set AGENT_BIN)")
    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="rlenv-soak-"))
    work.mkdir(parents=True, exist_ok=True)
    episodes = args.episodes or calibrate(args, env, work)
    rng = random.Random(args.seed)
    key, endpoint = f"rlenv/soak-{os.getpid()}", f"tcp/127.0.0.1:{launch.free_port()}"
    record, run = work / "record", work / "run"
    servers = Servers(env, key, endpoint, record, work)
    print(f"soak: {env.name}, {episodes} episodes, kills every {args.kill_every} min, in {work}", flush=True)
    servers.start()
    samples, done = Samples(), threading.Event()
    kill_times: list[float] = []
    restarts: list[float] = []
    began = time.monotonic()
    with open(work / "agent.log", "w") as log:
        argv = list(map(str, agent_argv(args, env, key, endpoint, episodes, run)))
        agent = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
        sampler = threading.Thread(target=sample, args=(agent, servers, args.sample_s, samples, done), daemon=True)
        sampler.start()
        # However long calibration promised, a run is not left unattended for ever.
        deadline = began + max(4 * args.minutes * 60.0, 600.0)
        next_kill = began + rng.uniform(*args.kill_every) * 60.0
        try:
            while agent.poll() is None and time.monotonic() < deadline:
                time.sleep(0.2)
                if time.monotonic() >= next_kill and agent.poll() is None:
                    servers.kill()
                    kill_times.append(time.monotonic() - began)
                    restarts.append(servers.start())
                    print(f"soak: kill {len(kill_times)} at {kill_times[-1] / 60:.1f} min", flush=True)
                    next_kill = time.monotonic() + rng.uniform(*args.kill_every) * 60.0
        finally:
            if agent.poll() is None:
                agent.kill()
            agent.wait()
            done.set()
            sampler.join()
            servers.stop()
    minutes = (time.monotonic() - began) / 60.0
    with open(work / "rss.csv", "w") as f:  # the samples behind the memory rows, to plot or read
        f.write("t_s,agent_peak_kib,server_peak_kib\n")  # each the peak since the sample before
        for t, agent_kb, server_kb in zip(samples.t, samples.agent_kb, samples.server_kb, strict=True):
            f.write(f"{t:.1f},{agent_kb},{'' if server_kb is None else server_kb}\n")
    said = (work / "agent.log").read_text(errors="replace").splitlines()
    back = [line for line in said if "back after" in line]
    lost = [float(line.split("back after ")[1].split(" s")[0]) for line in back]
    eval_episodes = json.loads((run / "run.json").read_text())["eval_episodes"] if (run / "run.json").is_file() else 1
    checks = [
        Check("agent exit code", str(agent.returncode), agent.returncode == 0),
        Check("minutes, kills", f"{minutes:.1f}, {len(kill_times)}", None),
        Check("kills the agent came back from", f"{len(back)} of {len(kill_times)}", len(back) == len(kill_times)),
        Check(
            "agent's wait for the server, median / max",
            f"{statistics.median(lost):.1f} / {max(lost):.1f} s" if lost else "-",
            None,
        ),
        Check("server restart to ready, median", f"{statistics.median(restarts):.1f} s" if restarts else "-", None),
    ]
    checks += verify(run, record, env, episodes, len(kill_times), eval_episodes)
    checks += memory_checks(samples, run, args.max_growth)
    print(table(checks))
    failed = [c.what for c in checks if c.ok is False]
    print(f"soak: {'FAILED: ' + '; '.join(failed) if failed else 'passed'} ({work})", flush=True)
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    return soak(parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
