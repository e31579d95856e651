"""A scripted demonstrator for the insertion twin: inverse kinematics toward the tube, plus noise.

It reads only what an agent gets, the `joints` observation, and knows the task geometry (where
the tube is). Each step it picks a hand goal: straight above where it believes the tube's axis is,
with the peg's bottom `clearance` above the rim, while the hand is off that axis by more than
`align_tol`; once on it, down to `insert_depth` above the tube's floor. It moves toward the goal
by at most `max_move` metres with damped least squares on the hand position's Jacobian, scales the
joint step into the action box, adds Gaussian noise of `noise_std` rad per joint and clips. The
peg hangs from the hand, so the hand's axis is the peg's, up to the swing the motion leaves.

Two kinds of noise: each episode (`begin_episode`) its belief of the tube's position is off by
Normal(0, `aim_std`) per horizontal axis, as a person's judgement from the camera image would be;
the peg has 5 mm of clearance, so a belief off by more than that catches the rim and the episode
fails. The per-step joint noise varies the paths. `aim_std` sets the success rate: the paper's
demonstrations succeeded 19 times in 50.
"""

from __future__ import annotations

import numpy as np

from py_envs.baxter import kinematics
from py_envs.baxter.geometry import TaskGeometry
from py_envs.baxter.task import MAX_ACTION


class ScriptedDemonstrator:
    def __init__(
        self,
        geometry: TaskGeometry | None = None,
        noise_std: float = 0.0,
        aim_std: float = 0.0,
        seed: int | None = None,
        align_tol: float = 0.004,
        clearance: float = 0.02,
        insert_depth: float = 0.015,
        max_move: float = 0.03,
        damping: float = 0.01,
    ):
        self.geometry = geometry or TaskGeometry()
        self.noise_std = float(noise_std)
        self.aim_std = float(aim_std)
        self.rng = np.random.default_rng(seed)
        self.aim = np.asarray(self.geometry.tube_xy, dtype=np.float64)
        self.align_tol = align_tol
        self.max_move = max_move
        self.damping = damping
        g = self.geometry
        hang = g.string_length + g.peg_length  # hand origin to the peg's bottom
        self.above_z = g.tube_rim_z + clearance + hang
        # Not below the box's floor (with 5 mm to spare), or the step would end the episode as a
        # workspace exit.
        self.insert_z = max(g.tube_bottom_z + insert_depth + hang, g.box_lower[2] + 0.005)

    def begin_episode(self) -> None:
        """Draw this episode's belief of where the tube is."""
        tube = np.asarray(self.geometry.tube_xy, dtype=np.float64)
        self.aim = tube + (self.rng.normal(0.0, self.aim_std, 2) if self.aim_std > 0 else 0.0)

    def goal(self, joints: np.ndarray) -> np.ndarray:
        hand = kinematics.hand_position(joints)
        aligned = np.linalg.norm(self.aim - hand[:2]) <= self.align_tol
        return np.array([self.aim[0], self.aim[1], self.insert_z if aligned else self.above_z])

    def act(self, joints) -> np.ndarray:
        joints = np.asarray(joints, dtype=np.float64)
        hand = kinematics.hand_position(joints)
        move = self.goal(joints) - hand
        dist = np.linalg.norm(move)
        if dist > self.max_move:
            move *= self.max_move / dist
        jac = kinematics.position_jacobian(joints)
        dq = jac.T @ np.linalg.solve(jac @ jac.T + self.damping**2 * np.eye(3), move)
        biggest = np.max(np.abs(dq))
        if biggest > MAX_ACTION:
            dq *= MAX_ACTION / biggest
        if self.noise_std > 0:
            dq = dq + self.rng.normal(0.0, self.noise_std, dq.shape)
        return np.clip(dq, -MAX_ACTION, MAX_ACTION).astype(np.float32)


def bench_policy(env, seed: int):
    """`envserver bench --policy`: the demonstrator's noisy actions, which move the arm every step."""
    demo = ScriptedDemonstrator(env.unwrapped.geometry, noise_std=0.01, aim_std=0.016, seed=seed)
    return lambda obs: demo.act(obs["joints"])
