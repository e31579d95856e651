"""How far one step can carry the hand: the growth from the workspace box to the hard envelope.

The task (see `task`) executes a step whose target leaves the workspace box and ends the episode
there; it refuses only targets beyond the hard envelope, the workspace box grown by `hard_margin`
per axis (`TaskGeometry`). The margin must be at least the largest hand motion one legal step can
make from a pose the episode can be in, so that no action an agent may send is ever refused while
the hand is in the box. `one_step_reach` works it out:

1. Poses: `samples` joint vectors drawn uniformly from the paper's mean pose ± (20 steps × 0.05 rad
   + 4 σ of the start distribution) per joint, clipped to the joint limits, kept where forward
   kinematics puts the hand within 2 cm of the workspace box (a measured pose may be off its
   target, inside the box, by servo error). Every pose an episode can observe before its last step
   is in that set (20 steps of at most 0.05 rad from a start within 4 σ of the mean), and more: a
   superset makes the maximum an upper bound.
2. Per pose and axis i, the linear bound Σ_j |J_ij| · 0.05 (J the analytic position Jacobian,
   z_j × (p_hand − p_j) for joint j's axis z_j through its origin p_j), and the exact motion
   max over the 64 corners of the action box of |p(q + a) − p(q)|_i; the larger of the two.
3. The maximum over poses, plus the servo margin: the hand motion of `arm.SETTLE_THRESHOLD` on
   every joint at the same worst pose, since a measured pose may be off its target by that
   (Σ_j |J_ij| · 0.0087 at the pose maximising the step's motion).

`python -m py_envs.baxter.envelope ['{"box_upper": [...]}']` prints the numbers for the default
geometry, or for one with the given `TaskGeometry` fields: recompute `hard_margin` when the box moves.
"""

from __future__ import annotations

import itertools
import sys

import numpy as np

from py_envs.baxter import arm, kinematics

STEPS = 20  # the paper's episode length
START_SIGMAS = 4.0


def batch_frames(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For joint vectors q (N×6): each joint's z axis and origin (N×6×3) and the hand (N×3), torso frame."""
    q = np.asarray(q, dtype=float)
    n = q.shape[0]
    t = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    axes, origins = np.empty((n, 6, 3)), np.empty((n, 6, 3))
    c, s = np.cos(q), np.sin(q)
    for k, segment in enumerate(kinematics._SEGMENTS):
        t = t @ segment
        axes[:, k], origins[:, k] = t[:, :3, 2], t[:, :3, 3]
        rz = np.zeros((n, 4, 4))
        rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1] = c[:, k], -s[:, k], s[:, k], c[:, k]
        rz[:, 2, 2] = rz[:, 3, 3] = 1.0
        t = t @ rz
    hand = (t @ kinematics._TAIL)[:, :3, 3]
    return axes, origins, hand


def batch_hand(q: np.ndarray) -> np.ndarray:
    return batch_frames(q)[2]


def batch_jacobian(q: np.ndarray) -> np.ndarray:
    """Analytic position Jacobians (N×3×6): column j is z_j × (p_hand − p_j)."""
    axes, origins, hand = batch_frames(q)
    return np.cross(axes, hand[:, None, :] - origins).transpose(0, 2, 1)


def episode_poses(box_lower, box_upper, samples: int, rng: np.random.Generator, servo: float) -> np.ndarray:
    """Step 1 of the method: joint vectors an episode could be in (hand within `servo` of the box), and more."""
    half = STEPS * 0.05 + START_SIGMAS * arm.POSE_STD
    q = rng.uniform(arm.MEAN_POSE - half, arm.MEAN_POSE + half, (samples, 6))
    q = np.clip(q, arm.LOWER, arm.UPPER)
    hand = batch_hand(q)
    inside = np.all((hand >= np.subtract(box_lower, servo)) & (hand <= np.add(box_upper, servo)), axis=1)
    return q[inside]


def one_step_reach(
    box_lower, box_upper, max_action: float = 0.05, samples: int = 200_000, seed: int = 0
) -> dict[str, np.ndarray | int]:
    """The method of the module docstring; returns the per-axis parts and the total (metres)."""
    rng = np.random.default_rng(seed)
    servo_rad = arm.SETTLE_THRESHOLD
    q = episode_poses(box_lower, box_upper, samples, rng, servo=0.02)
    if len(q) == 0:
        raise ValueError("no sampled pose puts the hand in the box: is the box where the arm can reach?")
    jac_abs = np.abs(batch_jacobian(q)).sum(axis=2)  # N×3: Σ_j |J_ij|
    linear = jac_abs * max_action
    corners = np.array(list(itertools.product((-max_action, max_action), repeat=6)))
    base = batch_hand(q)
    exact = np.zeros_like(base)
    for a in corners:
        exact = np.maximum(exact, np.abs(batch_hand(q + a) - base))
    step = np.maximum(linear, exact)
    worst = np.argmax(step, axis=0)  # the worst pose per axis
    motion = step[worst, range(3)]
    servo = jac_abs[worst, range(3)] * servo_rad
    return {
        "poses": len(q),
        "linear": linear.max(axis=0),
        "exact": exact.max(axis=0),
        "motion": motion,
        "servo": servo,
        "total": motion + servo,
    }


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json

    from py_envs.baxter.geometry import TaskGeometry

    p = argparse.ArgumentParser(prog="python -m py_envs.baxter.envelope", description=__doc__.split("\n\n")[0])
    p.add_argument("geometry", nargs="?", default="{}", help="TaskGeometry fields as JSON (default: none changed)")
    p.add_argument("--samples", type=int, default=200_000, metavar="N", help="joint vectors drawn (200000)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="the draw's seed (0)")
    args = p.parse_args(argv)
    g = TaskGeometry.from_kwargs(json.loads(args.geometry))
    r = one_step_reach(g.box_lower, g.box_upper, samples=args.samples, seed=args.seed)
    print(f"{r['poses']} poses with the hand in the box (+2 cm)")
    for name in ("linear", "exact", "motion", "servo", "total"):
        print(f"{name:>7}: {np.round(r[name], 4).tolist()} m (x, y, z)")
    print(f"geometry's hard_margin: {list(g.hard_margin)} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
