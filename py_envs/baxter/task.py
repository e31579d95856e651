"""The insertion task (paper Sec. V-B), written once for the twin and the real robot.

The task owns everything that is not hardware: the start pose, the workspace rule, the reward
from the ToF reading, termination, the image preprocessing and the spaces. A `Backend` moves the
arm and reads its sensors.

- Action: joint deltas Box [-0.05, 0.05]^6 float32 for s0, s1, e0, e1, w0, w1 (w2 is held at 0).
  The target is the observed `joints` plus the action (float64), as the spec's `joint_box` says.
- Observation: Dict `{image: 64×64×3 uint8, joints: 6 float64}`; the image is the hand camera's
  frame centre-cropped to a square and area-resized (`camera.preprocess`), the joints are measured.
  With `state=True` it also holds `state`, 18 float64 for a state-based oracle (`STATE_LAYOUT`:
  joints, the peg's position and velocity, the tube's rim centre and axis in the hand frame),
  measured by the backend at the same instant; only the twin can (the robot tracks no peg: asking
  it raises `StateUnavailable`). Off by default, so the pixel spec stays as it is.
- The workspace rule (paper Sec. V-B: "if the end-effector left the designated workspace area,
  the episode ended and a reward of −1 is assigned"), for the twin and the robot alike:
  - The workspace box (the spec's `ee_box` `lower`/`upper`) is where episodes happen. A step whose
    target puts the hand (forward kinematics of the target) outside it is executed; then the
    episode ends: reward −1, terminated, `info.termination = "workspace"`, `info.violation`
    starting `ee_box:`. The observation is the pose reached, with the hand outside the box, so the
    −1 belongs to a state a V critic can see. The decision is on the target, what the spec lets a
    planner guarantee; the measured hand is within servo error (≤ 1.7 cm, `envelope`) of it.
  - Safety is a second, larger hard envelope (the spec's `joint_box` and the `ee_box`'s
    `hard_lower`/`hard_upper`): the joint limits, and the box grown by `TaskGeometry.hard_margin`,
    one step's largest hand motion plus servo error (`envelope`). A target outside it is not
    executed: the same −1, terminated and `termination`, the arm holds, and `info.violation` says
    which limit (`joint_limit:` or `hard_box:`). A hand that leaves the hard envelope by more than
    1 cm while moving (checked on the measured joints at every control tick) is stopped and held,
    and the episode ends the same way (`hard_box:`). The server enforces this whatever the agent
    sends; with the default margin no legal action from a pose in the box is ever refused by the
    hard box.
- Reward otherwise: the inserted fraction of the peg from the ToF reading; at ≥ 0.9 the episode
  ends as a success (`termination = "success"`). After `max_steps` (20) it is truncated
  (`termination = "time_limit"`).
- `info` always has `is_success`, `range_mm` (−1 when the sensor sees nothing) and `hand_xyz`.
- Reset: a start pose ~ Normal(paper mean, paper std), redrawn until it is inside the joint
  limits, the hand is `start_margin` inside the box, the tube's rim centre shows in the central
  80 % of the observation and the hanging peg is clear above the rim. `options={"start_pose":
  [6 floats]}` starts from a given pose instead (it must pass the same checks but the view).
- `render()` returns the last raw camera frame (320×200 on the twin).
"""

from __future__ import annotations

from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from py_envs.baxter import arm, camera, kinematics
from py_envs.baxter.backend import Backend, StateUnavailable
from py_envs.baxter.geometry import TaskGeometry
from py_envs.baxter.reward import SUCCESS_REWARD, WORKSPACE_REWARD, insertion_fraction

MAX_ACTION = 0.05
GUARD_TOLERANCE = 0.01  # metres the measured hand may stray beyond the hard envelope while moving
START_TRIES = 1000
# The `state` entry, in order: (name, length, unit and frame). Torso frame = the twin's world frame.
STATE_LAYOUT = (
    ("joints", 6, "rad: s0, s1, e0, e1, w0, w1 as measured (the `joints` entry)"),
    ("peg_position", 3, "m, torso frame: the peg body's origin, the cylinder's centre"),
    ("peg_velocity", 3, "m/s, torso frame: the linear velocity of that point"),
    ("tube_rim_in_hand", 3, "m, hand frame: the centre of the tube's rim (its axis at the rim)"),
    ("tube_axis_in_hand", 3, "unit vector, hand frame: the tube's axis, pointing out of the tube"),
)
STATE_SIZE = sum(n for _, n, _ in STATE_LAYOUT)


def constraints(g: TaskGeometry) -> list[dict]:
    """The spec's constraints (PROTOCOL.md §5): exactly what `BaxterInsertionEnv` enforces."""
    return [
        {
            "type": "joint_box",
            "obs_key": "joints",
            "lower": arm.LOWER.tolist(),
            "upper": arm.UPPER.tolist(),
            "action_integrates": True,
        },
        {
            "type": "ee_box",
            "obs_key": "joints",
            "chain": kinematics.chain(),
            "tool": kinematics.tool(),
            "lower": list(g.box_lower),
            "upper": list(g.box_upper),
            "hard_lower": list(g.hard_lower),
            "hard_upper": list(g.hard_upper),
        },
    ]


def joint_problem(target: np.ndarray) -> str | None:
    for name, value, lo, hi in zip(arm.NAMES, target, arm.LOWER, arm.UPPER, strict=True):
        if not lo <= value <= hi:
            return f"joint_limit: {name} target {value:.4f} outside [{lo:.4f}, {hi:.4f}]"
    return None


def violation(target: np.ndarray, g: TaskGeometry) -> str | None:
    """Why a joint target is beyond the hard envelope and may not be executed, or None."""
    problem = joint_problem(target)
    if problem is not None:
        return problem
    hand = kinematics.hand_position(target)
    if not g.in_hard_box(hand):
        return (
            f"hard_box: target hand {np.round(hand, 4).tolist()} outside the hard envelope "
            f"{list(g.hard_lower)}..{list(g.hard_upper)}; not executed"
        )
    return None


def workspace_exit(target: np.ndarray, g: TaskGeometry) -> str | None:
    """Why an executable target leaves the workspace box (and ends the episode), or None."""
    hand = kinematics.hand_position(target)
    if g.in_box(hand):
        return None
    return (
        f"ee_box: target hand {np.round(hand, 4).tolist()} outside the workspace box "
        f"{list(g.box_lower)}..{list(g.box_upper)}; executed"
    )


def start_pose_problem(pose: np.ndarray, g: TaskGeometry, need_view: bool = True) -> str | None:
    """Why a pose is not a start pose, or None."""
    problem = joint_problem(pose)
    if problem is not None:
        return problem
    hand = kinematics.hand_position(pose)
    if not g.in_box(hand, g.start_margin):
        return f"ee_box: hand {np.round(hand, 4).tolist()} not {g.start_margin} m inside the workspace box"
    if hand[2] - g.string_length - g.peg_length < g.tube_rim_z + 0.01:
        return "the hanging peg would start below 1 cm above the tube's rim"
    if need_view and not camera.in_crop(kinematics.camera_pose(pose), g.tube_rim_centre()):
        return "the tube is not in the camera's view"
    return None


def sample_start_pose(rng: np.random.Generator, g: TaskGeometry) -> np.ndarray:
    for _ in range(START_TRIES):
        pose = rng.normal(arm.MEAN_POSE, arm.POSE_STD)
        if start_pose_problem(pose, g) is None:
            return pose
    raise RuntimeError(
        f"no start pose in {START_TRIES} draws has the tube in view inside the box: "
        "check the geometry's tube_xy, tube_bottom_z and box against the mean pose"
    )


class BaxterInsertionEnv(gym.Env):
    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self,
        backend: Backend,
        geometry: TaskGeometry | None = None,
        max_steps: int = 20,
        render_mode: str | None = "rgb_array",
        state: bool = False,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r} is not supported; use 'rgb_array' or None")
        if state and not backend.has_state:
            raise StateUnavailable(
                f"state=True needs a backend that measures the peg; {type(backend).__name__} does not: "
                "serve py_envs/BaxterInsertionTwin-v0 for the state entry"
            )
        self.with_state = bool(state)
        self.backend = backend
        self.geometry = geometry or TaskGeometry()
        self.max_steps = int(max_steps)
        self.render_mode = render_mode
        self.metadata = {
            **type(self).metadata,
            "envserver_timeouts": {"reset_s": backend.reset_timeout_s, "step_s": backend.step_timeout_s},
            "envserver_constraints": constraints(self.geometry),
            # Its steps wait on a simulator or a robot: served vectorised, one thread per copy.
            "envserver_threads": "per-env",
        }
        self.action_space = spaces.Box(-MAX_ACTION, MAX_ACTION, (6,), np.float32)
        entries = {
            "image": spaces.Box(0, 255, (camera.OBS_SIZE, camera.OBS_SIZE, 3), np.uint8),
            # Every limit of the six joints lies within ±π (the tightest bound true of all).
            "joints": spaces.Box(-np.pi, np.pi, (6,), np.float64),
        }
        if self.with_state:
            entries["state"] = spaces.Box(-np.inf, np.inf, (STATE_SIZE,), np.float64)
        self.observation_space = spaces.Dict(entries)
        self._low = self.action_space.low.astype(np.float64)
        self._high = self.action_space.high.astype(np.float64)
        self._joints: np.ndarray | None = None
        self._obs: dict | None = None
        self._frame: np.ndarray | None = None
        self._range: float | None = None
        self._t = 0

    # -- gymnasium API -------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        given = (options or {}).get("start_pose")
        if given is not None:
            pose = np.asarray(given, dtype=np.float64)
            if pose.shape != (6,):
                raise ValueError(f"options.start_pose must be 6 joint angles, got shape {pose.shape}")
            problem = start_pose_problem(pose, self.geometry, need_view=False)
            if problem is not None:
                raise ValueError(f"options.start_pose is not a start pose: {problem}")
        else:
            pose = sample_start_pose(self.np_random, self.geometry)
        self.backend.go_to_start(pose)
        self._t = 0
        self._observe()
        self.backend.step_done()
        return self._copy_obs(), self._info(False)

    def step(self, action):
        if self._obs is None:
            raise RuntimeError("step() before reset(): reset the env first")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (6,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 6 finite joint deltas, got {np.asarray(action)!r}")
        if np.any(a < self._low) or np.any(a > self._high):
            raise ValueError(f"action {a.tolist()} is outside [-{MAX_ACTION}, {MAX_ACTION}] per joint")
        self._t += 1
        target = self._joints + a
        problem = violation(target, self.geometry)
        extra: dict = {}
        if problem is None:
            result = self.backend.move_to(target, self._hand_in_hard_box)
            self._observe()
            extra["reached"] = result.reached
            if result.stopped_by_guard or not self._hand_in_hard_box(self._joints):
                problem = "hard_box: the measured hand left the hard envelope while moving; stopped and held there"
            else:
                problem = workspace_exit(target, self.geometry)
        if problem is not None:
            # A workspace exit (executed, observed outside the box) or a hard limit (not executed,
            # or stopped: the observation is the pose the arm holds).
            reward, terminated, termination = WORKSPACE_REWARD, True, "workspace"
            extra["violation"] = problem
        else:
            reward = insertion_fraction(self._range, self.geometry.tube_depth, self.geometry.peg_length)
            terminated = reward >= SUCCESS_REWARD
            termination = "success" if terminated else None
        truncated = not terminated and self._t >= self.max_steps
        if truncated:
            termination = "time_limit"
        info = self._info(termination == "success")
        if termination is not None:
            info["termination"] = termination
        info.update(extra)
        self.backend.step_done()
        return self._copy_obs(), float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            return None
        if self._frame is None:
            raise RuntimeError("render() before reset(): reset the env first")
        return self._frame.copy()

    def render_observation(self) -> np.ndarray:
        """Grab and preprocess a camera frame now: what each step spends on its image."""
        return camera.preprocess(self.backend.camera_frame())

    def close(self):
        self.backend.close()

    # -- helpers -------------------------------------------------------------------------------

    def _hand_in_hard_box(self, joints: np.ndarray) -> bool:
        # Measured joints settle within 0.0087 rad of an allowed target, and overshoot a little on
        # the way: the tolerance keeps that servo error from counting as leaving the envelope.
        return self.geometry.in_hard_box(kinematics.hand_position(joints), tolerance=GUARD_TOLERANCE)

    def _observe(self) -> None:
        self._joints = np.asarray(self.backend.joints(), dtype=np.float64).copy()
        self._frame = self.backend.camera_frame()
        self._range = self.backend.range_m()
        self._obs = {"image": camera.preprocess(self._frame), "joints": self._joints.copy()}
        if self.with_state:
            self._obs["state"] = np.asarray(self.backend.state(), dtype=np.float64).copy()

    def _copy_obs(self) -> dict:
        return {k: v.copy() for k, v in self._obs.items()}

    def _info(self, success: bool) -> dict:
        return {
            "is_success": bool(success),
            "range_mm": -1.0 if self._range is None else float(self._range * 1000.0),
            "hand_xyz": kinematics.hand_position(self._joints),
        }
