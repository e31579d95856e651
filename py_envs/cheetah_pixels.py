"""`py_envs/CheetahPixels-v0`: dm_control's cheetah-run seen through its side camera (paper, Sec. V-A).

- Actions: Box [-1, 1]^6 float32, each repeated for 2 physics control steps, rewards summed.
- Observation: Dict `{pixels: 64×64×3 uint8, state: 17 float64}`. `state` is the suite's
  observation (joint positions without the root's x, then all velocities): the paper collected its
  demonstrations with DDPG on that state space; an agent learning from pixels must ignore it.
- Pixels: the tracking side camera rendered at 320×240 and area-resized to 64×64, as the paper
  did; `direct_64=True` renders 64×64 straight away (about 3× cheaper, slightly different image).
  Shadows and reflections are off unless `shadows=True`: on a software renderer they cost most of
  a small frame's time and carry nothing a policy needs. Multisampling (`msaa_samples`) is off
  for the 320×240 render, whose area resize averages 5×3.75 pixels into each output pixel anyway
  (it would cost 2.5× the render time), and 4× for the direct 64×64 render, which has no other
  antialiasing.
- Episodes: 420 steps (the registration's TimeLimit); the cheetah never terminates.
- Seeding: `reset(seed=s)` reseeds the suite task's random state, which draws the initial joint
  angles, so equal seeds give equal episodes under equal actions.
- `render()` returns the last frame the camera produced (320×240, or 64×64 with `direct_64`).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless by default; must precede the mujoco import

import math
from typing import ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from dm_control import suite
from gymnasium import spaces

from py_envs.imaging import area_resize

OBS_SIZE = 64
RENDER_HEIGHT, RENDER_WIDTH = 240, 320
STATE_DIM = 17  # 8 positions (qpos without root x) + 9 velocities


class CheetahPixelsEnv(gym.Env):
    metadata: ClassVar[dict] = {
        "render_modes": ["rgb_array"],
        "render_fps": 50,  # 2 control steps of 0.01 s per env step
        "envserver_timeouts": {"reset_s": 10.0, "step_s": 5.0},
        # MuJoCo's physics and renderer release the GIL: served vectorised, each copy gets its own
        # thread so copies render in parallel.
        "envserver_threads": "per-env",
    }

    def __init__(
        self,
        direct_64: bool = False,
        shadows: bool = False,
        msaa_samples: int | None = None,
        action_repeat: int = 2,
        camera_id: int = 0,
        render_mode: str | None = "rgb_array",
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r} is not supported; use 'rgb_array' or None")
        if action_repeat < 1:
            raise ValueError(f"action_repeat must be >= 1, got {action_repeat}")
        self.render_mode = render_mode
        self.action_repeat = int(action_repeat)
        self.camera_id = int(camera_id)
        self.direct_64 = bool(direct_64)
        # The env's own time limit is infinite: episodes end by the registration's TimeLimit only.
        self._rng = np.random.RandomState(0)
        self._env = suite.load("cheetah", "run", task_kwargs={"random": self._rng, "time_limit": math.inf})
        self._physics = self._env.physics
        height, width = (OBS_SIZE, OBS_SIZE) if self.direct_64 else (RENDER_HEIGHT, RENDER_WIDTH)
        if msaa_samples is None:
            msaa_samples = 4 if self.direct_64 else 0
        self._physics.model.vis.quality.offsamples = int(msaa_samples)  # read when the renderer is made
        self._renderer = mujoco.Renderer(self._physics.model.ptr, height, width)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = bool(shadows)
        self._frame: np.ndarray | None = None

        self.action_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Box(0, 255, (OBS_SIZE, OBS_SIZE, 3), np.uint8),
                "state": spaces.Box(-np.inf, np.inf, (STATE_DIM,), np.float64),
            }
        )

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            # RandomState takes 32-bit words; two of them carry the protocol's 64-bit seeds whole.
            self._rng.seed([seed & 0xFFFFFFFF, seed >> 32])
        time_step = self._env.reset()
        return self._observation(time_step.observation), {"is_success": False}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (6,):
            raise ValueError(f"action must have shape (6,), got {action.shape}")
        reward = 0.0
        for _ in range(self.action_repeat):
            time_step = self._env.step(action)
            reward += float(time_step.reward or 0.0)
        return self._observation(time_step.observation), reward, False, False, {"is_success": False}

    def render(self):
        if self.render_mode is None:
            return None
        if self._frame is None:
            raise RuntimeError("render() before reset(): reset the env first")
        return self._frame.copy()

    def render_observation(self) -> np.ndarray:
        """Render the camera now and return the 64×64 observation image (what a step costs to render)."""
        self._renderer.update_scene(self._physics.data.ptr, camera=self.camera_id)
        self._frame = self._renderer.render()
        if self.direct_64:
            return self._frame.copy()
        return area_resize(self._frame, OBS_SIZE, OBS_SIZE)

    def close(self):
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    def _observation(self, suite_obs) -> dict:
        state = np.concatenate([suite_obs["position"], suite_obs["velocity"]]).astype(np.float64)
        return {"pixels": self.render_observation(), "state": state}
