"""`envserver bench ENV`: how fast an env steps and renders in this process (no server, no Zenoh).

    python -m envserver.bench.env all            # the paper's envs, each setting that matters
    python -m envserver.bench.env py_envs/CheetahPixels-v0 --env-kwargs '{"direct_64": true}'

For each env: a reset, warm-up steps, then `--steps` timed steps (an episode that ends is reset,
outside the timing), and `--renders` timed calls of the env's `render_observation()` (rendering
the camera now and turning the frame into the observation image; envs without it time
`render()`). Actions: uniform in the action box, or `--policy module:function`. On the Baxter task random
joint deltas would end most episodes at the workspace box within a few steps, so `all` uses the
scripted demonstrator's noisy actions there (`py_envs.baxter.demo:bench_policy`), which move the
arm every step.

The goals (on a 2-core machine with software rendering): cheetah's 64×64 render within
3 ms, a twin step (settling, rendering and preprocessing included) within 20 ms.
"""

from __future__ import annotations

import importlib
import statistics
import sys
import time

import gymnasium
import numpy as np

from envserver.cliargs import Parser, count, json_map, positive, seed
from envserver.errors import UsageError
from envserver.server import envload

# The paper's envs: (label, env id, kwargs, goal: (what, limit in ms), policy as module:function).
# Named as strings only: the server imports an env package only through an id's namespace.
TWIN_POLICY = "py_envs.baxter.demo:bench_policy"
STANDARD = (
    ("cheetah 320×240 -> 64", "py_envs/CheetahPixels-v0", {}, None, None),
    ("cheetah direct 64", "py_envs/CheetahPixels-v0", {"direct_64": True}, ("render", 3.0), None),
    ("cheetah 320×240, shadows", "py_envs/CheetahPixels-v0", {"shadows": True}, None, None),
    ("baxter twin", "py_envs/BaxterInsertionTwin-v0", {}, ("step", 20.0), TWIN_POLICY),
)


def _policy(env: gymnasium.Env, seed: int, policy: str | None):
    """Uniform actions in the box, or `module:function(env, seed)`'s act(obs)."""
    if policy is None:
        env.action_space.seed(seed)
        return lambda obs: env.action_space.sample()
    module, sep, name = policy.partition(":")
    if not sep:
        raise UsageError(f"--policy {policy!r}: write module:function, like {TWIN_POLICY}")
    try:
        make = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise UsageError(f"--policy {policy}: {exc}") from None
    return make(env, seed)


def measure(env_id: str, kwargs: dict, steps: int, renders: int, seed: int = 0, policy: str | None = None) -> dict:
    env = envload.make_env(env_id, kwargs)
    try:
        act = _policy(env, seed, policy)
        t0 = time.perf_counter()
        obs, _ = env.reset(seed=seed)
        resets = [time.perf_counter() - t0]
        for _ in range(10):  # warm-up: first renders allocate buffers
            obs, _, terminated, truncated, _ = env.step(act(obs))
            if terminated or truncated:
                obs, _ = env.reset()
        step_times = []
        for _ in range(steps):
            action = act(obs)
            t0 = time.perf_counter()
            obs, _, terminated, truncated, _ = env.step(action)
            step_times.append(time.perf_counter() - t0)
            if terminated or truncated:
                t0 = time.perf_counter()
                obs, _ = env.reset()
                resets.append(time.perf_counter() - t0)
        render = getattr(env.unwrapped, "render_observation", None) or env.render
        render_times = []
        for _ in range(renders):
            t0 = time.perf_counter()
            render()
            render_times.append(time.perf_counter() - t0)
    finally:
        env.close()
    step_ms = 1e3 * statistics.fmean(step_times)
    return {
        "steps_per_s": 1e3 / step_ms,
        "step_ms": step_ms,
        "step_p99_ms": 1e3 * float(np.percentile(step_times, 99)),
        "render_ms": 1e3 * statistics.fmean(render_times),
        "reset_ms": 1e3 * statistics.fmean(resets),
        "episodes": len(resets),
    }


def _verdict(goal, row: dict) -> str:
    if goal is None:
        return "–"
    what, limit = goal
    value = row["render_ms"] if what == "render" else row["step_ms"]
    return f"{what} ≤ {limit:g} ms: {'met' if value <= limit else 'MISSED'}"


def _table(rows: list[tuple[str, dict, object]], markdown: bool) -> str:
    head = ("env", "steps/s", "ms/step", "p99 ms/step", "ms/render", "ms/reset", "goal")
    lines = []
    for label, r, goal in rows:
        lines.append(
            (
                label,
                f"{r['steps_per_s']:.0f}",
                f"{r['step_ms']:.2f}",
                f"{r['step_p99_ms']:.2f}",
                f"{r['render_ms']:.2f}",
                f"{r['reset_ms']:.1f}",
                _verdict(goal, r),
            )
        )
    if markdown:
        out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        out += ["| " + " | ".join(cells) + " |" for cells in lines]
        return "\n".join(out)
    widths = [max(len(h), *(len(c[i]) for c in lines)) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), *(fmt.format(*c) for c in lines)])


def main(argv: list[str]) -> int:
    p = Parser(prog="envserver bench", description="Time an env's steps and renders in-process.")
    p.add_argument("env", metavar="ENV", help="a Gymnasium id, or `all` for the paper's envs in each setting")
    p.add_argument("--env-kwargs", type=json_map, default={}, metavar="JSON", help="keyword arguments for ENV")
    p.add_argument("--steps", type=positive, default=300, metavar="N", help="timed steps per env (300)")
    p.add_argument("--renders", type=count, default=200, metavar="N", help="timed renders per env (200)")
    p.add_argument("--seed", type=seed, default=0, metavar="S", help="seed of the first reset (0)")
    p.add_argument(
        "--policy",
        metavar="MODULE:FUNCTION",
        help=f"actions from FUNCTION(env, seed), which returns act(obs) (default: uniform in the box; {TWIN_POLICY} "
        "moves the Baxter arm every step)",
    )
    p.add_argument("--markdown", action="store_true", help="print a Markdown table")
    args = p.parse_args(argv)
    plan = STANDARD if args.env == "all" else ((args.env, args.env, args.env_kwargs, None, args.policy),)
    rows = []
    for label, env_id, kwargs, goal, policy in plan:
        rows.append((label, measure(env_id, kwargs, args.steps, args.renders, args.seed, policy), goal))
        print(f"measured {label}", file=sys.stderr, flush=True)
    print(_table(rows, args.markdown))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
