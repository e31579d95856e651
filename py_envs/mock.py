"""`py_envs/Mock-v0`: a closed-form env that tests in both languages predict value for value.

Everything below is the contract (the Rust tests compute the same numbers independently):

kwargs
    ``image_shape=(4, 4)`` (H, W), ``act_dim=2`` (d), ``step_delay_s=0.0``, ``reset_delay_s=0.0``,
    ``raise_at_step=None``, ``exit_after_steps=None``, ``render_mode="rgb_array"``.
spaces
    action ``Box(-1, 1, (d,), float32)``; observation ``Dict{"image": Box(0, 255, (H, W, 3), uint8),
    "vec": Box(-inf, inf, (d+1,), float32)}``, in that key order.
episode seed s
    ``reset(seed=S)`` uses s = S; ``reset(seed=None)`` uses s = the previous episode's s + 1, or 0
    when there was no episode yet.
reset
    (sleep ``reset_delay_s``) t = 0; x is float64 of length d with
    ``x_i = (((s * 7919 + 104729 * (i + 1)) % 2001) - 1000) / 1000``;
    info = ``{"is_success": False, "x": x.copy()}``.
observation
    ``vec = float32([x_0, ..., x_{d-1}, t])``;
    ``image[r, c, k] = (31*t + 7*r + 3*c + 85*k + s) mod 256`` as uint8 (exact integer arithmetic,
    s may be as large as 2^64 - 1).
step(a)
    If ``exit_after_steps=N`` and N steps have already completed in this process:
    ``os._exit(17)`` before anything else. If ``raise_at_step=K`` and the current t == K: raise
    ``RuntimeError(f"mock failure at step {K}")``. Sleep ``step_delay_s``. Then
    ``x = 0.5 * x + a.astype(float64)``; t += 1; reward = ``-sum(x**2)`` (a Python float, summed
    in index order);
    terminated = ``max|x| > 1.9``; info = ``{"is_success": bool(max|x| < 0.05), "x": x.copy()}``,
    plus ``info["termination"] = "out_of_range"`` when terminated. Truncation comes from the
    TimeLimit wrapper of the registration (10 steps).
render()
    The current image.
metadata
    ``render_modes = ["rgb_array"]``, ``render_fps = 30``; with a delay set, also
    ``envserver_threads = "per-env"`` (a vectorised server then gives each instance its own thread).
"""

from __future__ import annotations

import os
import time
from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

# Steps completed by any MockEnv in this process: what `exit_after_steps` counts.
_steps_in_process = 0


class MockEnv(gym.Env):
    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        image_shape=(4, 4),
        act_dim=2,
        step_delay_s=0.0,
        reset_delay_s=0.0,
        raise_at_step=None,
        exit_after_steps=None,
        render_mode="rgb_array",
    ):
        height, width = (int(n) for n in image_shape)
        self.act_dim = int(act_dim)
        self.step_delay_s = float(step_delay_s)
        self.reset_delay_s = float(reset_delay_s)
        self.raise_at_step = raise_at_step
        self.exit_after_steps = exit_after_steps
        self.render_mode = render_mode
        if self.step_delay_s > 0 or self.reset_delay_s > 0:
            # Its calls then wait as a robot's would: a vectorised server gives each instance its
            # own thread, so they wait in parallel (envserver's --env-threads auto).
            self.metadata = {**type(self).metadata, "envserver_threads": "per-env"}
        self.action_space = spaces.Box(-1.0, 1.0, (self.act_dim,), np.float32)
        self.observation_space = spaces.Dict(
            {
                "image": spaces.Box(0, 255, (height, width, 3), np.uint8),
                "vec": spaces.Box(-np.inf, np.inf, (self.act_dim + 1,), np.float32),
            }
        )
        r, c, k = np.meshgrid(np.arange(height), np.arange(width), np.arange(3), indexing="ij")
        # The image's part that depends on position only, mod 256; uint8 addition wraps the rest.
        self._base = ((7 * r + 3 * c + 85 * k) % 256).astype(np.uint8)
        self._seed = None
        # x as Python floats: the same IEEE arithmetic as float64 arrays, and cheaper per step at
        # this size (the step benchmark serves this env).
        self._x = [0.0] * self.act_dim
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if self.reset_delay_s > 0:
            time.sleep(self.reset_delay_s)
        if seed is not None:
            self._seed = int(seed)
        else:
            self._seed = 0 if self._seed is None else self._seed + 1
        s = self._seed
        self._x = [(((s * 7919 + 104729 * (i + 1)) % 2001) - 1000) / 1000 for i in range(self.act_dim)]
        self._t = 0
        return self._obs(), {"is_success": False, "x": np.array(self._x)}

    def step(self, action):
        global _steps_in_process
        if self.exit_after_steps is not None and _steps_in_process >= self.exit_after_steps:
            os._exit(17)
        if self.raise_at_step is not None and self._t == self.raise_at_step:
            raise RuntimeError(f"mock failure at step {self.raise_at_step}")
        if self.step_delay_s > 0:
            time.sleep(self.step_delay_s)
        a = np.asarray(action, dtype=np.float64).tolist()
        self._x = [0.5 * x + a_i for x, a_i in zip(self._x, a, strict=True)]
        self._t += 1
        _steps_in_process += 1
        reward = -sum(x * x for x in self._x)
        biggest = max(abs(x) for x in self._x)
        terminated = biggest > 1.9
        info = {"is_success": biggest < 0.05, "x": np.array(self._x)}
        if terminated:
            info["termination"] = "out_of_range"
        return self._obs(), reward, terminated, False, info

    def render(self):
        return self._image()

    def _image(self) -> np.ndarray:
        # uint8 + a Python int below 256 stays uint8 and wraps: the mod 256 of the docstring.
        return self._base + (31 * self._t + self._seed) % 256

    def _obs(self) -> dict:
        return {"image": self._image(), "vec": np.array([*self._x, self._t], dtype=np.float32)}
