"""`py_envs/BaxterInsertionTwin-v0`: the insertion task over a MuJoCo twin of the right arm.

`TwinBackend` steps the model of `twin_model` the way the real driver moves the robot: the
position servos get the target and the simulation runs in 10 ms ticks (the SDK's 100 Hz loop)
until every joint is within `arm.SETTLE_THRESHOLD` of it or 1 s has passed; then `dwell_s` more
(0.2 s: the real loop's time to grab a frame and read the ToF, and what lets the peg's swing die
down). Reset places the arm at the start pose and the peg hanging at rest under the hand.
The geometry is `TaskGeometry`'s (the full table is `py_envs/BAXTER_TWIN.md`); pass
`geometry={...}` to change any of it, and the spec's `ee_box` follows. The defaults, torso frame:
- hand at the mean pose (0.637, −0.516, 0.412); string 0.15 m from the hand's origin to the peg's
  top; peg a cylinder r 15 mm, 60 mm long, 20 g; its bottom hangs at z 0.202;
- tube inner r 20 mm, 80 mm deep, axis at (0.607, −0.486) (4.2 cm from the hanging peg), floor
  at z 0.072, rim at 0.152; the rangefinder on its floor looks up;
- workspace box for the hand x [0.49, 0.79], y [−0.67, −0.37], z [0.29, 0.49]; hard envelope
  x [0.39, 0.89], y [−0.79, −0.25], z [0.19, 0.59] (the box grown by one step's reach);
- hand camera 320×200, vertical FOV 55.35°, centre crop 200×200, area resize 64×64.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless by default; must precede the mujoco import

import mujoco
import numpy as np

from py_envs.baxter import arm, camera
from py_envs.baxter.backend import Backend, Guard, MoveResult
from py_envs.baxter.geometry import TaskGeometry
from py_envs.baxter.task import BaxterInsertionEnv
from py_envs.baxter.twin_model import TIMESTEP, mjcf

TICK_S = 0.01  # the control loop's period
SETTLE_TIMEOUT_S = 1.0
REST_S = 0.3  # simulated after reset so the string's stretch and the servos are at rest


class TwinBackend(Backend):
    reset_timeout_s = 10.0
    step_timeout_s = 5.0
    has_state = True

    def __init__(self, geometry: TaskGeometry, shadows: bool = False, dwell_s: float = 0.2):
        self.geometry = geometry
        self.dwell_s = float(dwell_s)
        self.model = mujoco.MjModel.from_xml_string(mjcf(geometry))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._qpos = np.array([m.jnt_qposadr[m.joint(n).id] for n in arm.NAMES])
        self._peg_qpos = m.jnt_qposadr[m.joint("peg_free").id]
        self._peg_dof = m.jnt_dofadr[m.joint("peg_free").id]
        self._hand_site = m.site("hand").id
        self._peg_body = m.body("peg").id
        self._tube_body = m.body("tube").id
        self._tof = m.sensor_adr[m.sensor("tof").id]
        self._tick_steps = round(TICK_S / TIMESTEP)
        self._renderer = mujoco.Renderer(m, camera.HEIGHT, camera.WIDTH)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = bool(shadows)
        self._camera = m.camera("hand_camera").id
        self._scene_option = mujoco.MjvOption()
        self._scene_option.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = False  # the ray is no part of the scene

    # -- Backend -------------------------------------------------------------------------------

    def joints(self) -> np.ndarray:
        return self.data.qpos[self._qpos].copy()

    def move_to(self, target: np.ndarray, guard: Guard) -> MoveResult:
        m, d = self.model, self.data
        d.ctrl[:] = target
        reached = stopped = False
        for _ in range(round(SETTLE_TIMEOUT_S / TICK_S)):
            mujoco.mj_step(m, d, self._tick_steps)
            q = self.joints()
            if not guard(q):
                d.ctrl[:] = q  # hold where the arm is, as the real driver does
                stopped = True
                break
            if np.max(np.abs(q - target)) < arm.SETTLE_THRESHOLD:
                reached = True
                break
        self._run(self.dwell_s)
        return MoveResult(reached=reached, stopped_by_guard=stopped)

    def go_to_start(self, pose: np.ndarray) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._qpos] = pose
        d.ctrl[:] = pose
        mujoco.mj_kinematics(m, d)
        # The peg upright, its top exactly a string's length straight below the anchor.
        g = self.geometry
        anchor = d.site_xpos[self._hand_site]
        a = self._peg_qpos
        d.qpos[a : a + 3] = anchor - np.array([0.0, 0.0, g.string_length + g.peg_length / 2])
        d.qpos[a + 3 : a + 7] = (1.0, 0.0, 0.0, 0.0)
        self._run(REST_S)

    def state(self) -> np.ndarray:
        """`task.STATE_LAYOUT`, read from MuJoCo's data of the state the last step stopped in."""
        d, g = self.data, self.geometry
        a = self._peg_dof
        hand_rot = d.site_xmat[self._hand_site].reshape(3, 3)
        tube_rot = d.xmat[self._tube_body].reshape(3, 3)
        rim = d.xpos[self._tube_body] + g.tube_depth * tube_rot[:, 2]  # the body sits on the tube's floor
        return np.concatenate(
            [
                self.joints(),
                d.xpos[self._peg_body],
                d.qvel[a : a + 3],  # a free joint's linear velocity: of the body origin, world frame
                hand_rot.T @ (rim - d.site_xpos[self._hand_site]),
                hand_rot.T @ tube_rot[:, 2],
            ]
        )

    def camera_frame(self) -> np.ndarray:
        self._renderer.update_scene(self.data, camera=self._camera, scene_option=self._scene_option)
        return self._renderer.render()

    def range_m(self) -> float | None:
        reading = float(self.data.sensordata[self._tof])
        return None if reading < 0 else reading

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- for tests and the demonstrator's checks -----------------------------------------------

    def hand_position(self) -> np.ndarray:
        return self.data.site_xpos[self._hand_site].copy()

    def peg_position(self) -> np.ndarray:
        return self.data.qpos[self._peg_qpos : self._peg_qpos + 3].copy()

    def _run(self, seconds: float) -> None:
        steps = round(seconds / TIMESTEP)
        if steps > 0:
            mujoco.mj_step(self.model, self.data, steps)
        mujoco.mj_forward(self.model, self.data)  # sensors and sites of the state we stopped in


class BaxterInsertionTwinEnv(BaxterInsertionEnv):
    """The task over `TwinBackend`. `geometry`: TaskGeometry fields to change (JSON-friendly);
    `state=True` adds the `state` observation entry (`task.STATE_LAYOUT`)."""

    def __init__(
        self,
        geometry: dict | None = None,
        shadows: bool = False,
        dwell_s: float = 0.2,
        max_steps: int = 20,
        render_mode: str | None = "rgb_array",
        state: bool = False,
    ):
        g = TaskGeometry.from_kwargs(geometry)
        super().__init__(TwinBackend(g, shadows=shadows, dwell_s=dwell_s), g, max_steps, render_mode, state)
