"""Collect demonstrations on the twin through the env server, so they land as its `--record` files.

    python -m py_envs.baxter.collect --out demos/baxter --episodes 50 --seed 0

starts `python -m envserver serve py_envs/BaxterInsertionTwin-v0 --record OUT` on a free loopback
port through `envserver.launch` (with `--env-kwargs '{"state": true}'` under `--state`), drives it
with `envserver.RemoteEnv` and the scripted demonstrator (`demo.py`), one reset seed per episode
(seed, seed + 1, ...), and prints each episode's outcome and the success and workspace-exit counts.
The files are `OUT/episode_<boot>_<episode>.npz` (PROTOCOL.md §11); `OUT/summary.json` lists the
outcomes. The paper's set had 50 demonstrations, 19 of them successful.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from py_envs.baxter.demo import ScriptedDemonstrator

ENV_ID = "py_envs/BaxterInsertionTwin-v0"
# Per-step joint noise and per-episode aim error of the demonstrator; tuned so that about 19 of
# 50 demonstrations succeed, as the paper's did (the report in BAXTER_TWIN.md gives the count).
NOISE_STD = 0.003
AIM_STD = 0.016


def run_episodes(env, demonstrator: ScriptedDemonstrator, episodes: int, seed: int, log=print) -> list[dict]:
    """Drive `env` (any gymnasium env of the task, remote or local) for `episodes` episodes."""
    outcomes = []
    for i in range(episodes):
        demonstrator.begin_episode()
        obs, info = env.reset(seed=seed + i)
        total, steps = 0.0, 0
        while True:
            obs, reward, terminated, truncated, info = env.step(demonstrator.act(obs["joints"]))
            total += reward
            steps += 1
            if terminated or truncated:
                break
        outcome = {
            "episode": i,
            "seed": seed + i,
            "steps": steps,
            "return": round(total, 4),
            "final_reward": round(float(reward), 4),
            "termination": info.get("termination"),
            "success": bool(info.get("is_success")),
        }
        outcomes.append(outcome)
        log(f"episode {i:3d} seed {seed + i}: {outcome['termination']:<10} after {steps:2d} steps, return {total:.3f}")
    return outcomes


def collect(
    out: Path, episodes: int, seed: int, noise_std: float, aim_std: float, log=print, state: bool = False
) -> list[dict]:
    """`state`: serve the twin with its `state` observation entry, so the files hold `obs.state`."""
    from envserver import RemoteEnv, launch

    out.mkdir(parents=True, exist_ok=True)
    key = "rlenv/baxter-demos"
    kwargs = {"state": True} if state else None
    # Leaving the block stops the server, whose recorder files the last episode on shutdown, and
    # raises launch.ServerExitError if it exited with a code other than 0 (its stderr says why).
    with launch.start_server(ENV_ID, key, record=out, env_kwargs=kwargs, timeout_s=60.0) as server:
        env = RemoteEnv(server.prefix, connect=[server.endpoint], client="scripted-demonstrator")
        try:
            demonstrator = ScriptedDemonstrator(noise_std=noise_std, aim_std=aim_std, seed=seed)
            outcomes = run_episodes(env, demonstrator, episodes, seed, log)
        finally:
            env.close()
    summary = {
        "env": ENV_ID,
        "episodes": episodes,
        "successes": sum(o["success"] for o in outcomes),
        "workspace_exits": sum(o["termination"] == "workspace" for o in outcomes),
        "state": state,
        "noise_std": noise_std,
        "aim_std": aim_std,
        "seed": seed,
        "outcomes": outcomes,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return outcomes


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m py_envs.baxter.collect", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="where the .npz episodes go")
    p.add_argument("--episodes", type=int, default=50, metavar="N", help="how many demonstrations (50)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="first reset seed and the noise seed (0)")
    p.add_argument("--noise-std", type=float, default=NOISE_STD, metavar="RAD", help=f"joint noise ({NOISE_STD})")
    p.add_argument("--aim-std", type=float, default=AIM_STD, metavar="M", help=f"aim error per axis ({AIM_STD})")
    p.add_argument(
        "--state",
        action="store_true",
        help="serve the twin with state=True, so each file also holds obs.state (task.STATE_LAYOUT)",
    )
    args = p.parse_args(argv)
    outcomes = collect(args.out, args.episodes, args.seed, args.noise_std, args.aim_std, state=args.state)
    wins = sum(o["success"] for o in outcomes)
    exits = sum(o["termination"] == "workspace" for o in outcomes)
    mean_return = float(np.mean([o["return"] for o in outcomes])) if outcomes else 0.0
    print(
        f"{wins} of {len(outcomes)} demonstrations succeeded, {exits} left the workspace "
        f"(mean return {mean_return:.3f}); files in {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
