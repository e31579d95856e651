"""`py_envs/BaxterInsertion-v0`: the insertion task on the real robot.

`RealBaxterBackend` is the driver's logic over a `Hardware` (roslibpy by default):
- move: publish the JointCommand (all seven joints, w2 held at 0) every 1/`rate_hz` s and read
  the joint states, until every joint is within `arm.SETTLE_THRESHOLD` of the target or
  `move_timeout_s` has passed, as `move_to_joint_positions` does (100 Hz, 0.0087 rad); the task's
  guard is checked on every reading, and a refused pose is held where the arm is.
- reset: from wherever the arm is, waypoints at `rate_hz` along the straight joint-space line to
  the start pose with no joint faster than `reset_speed` rad/s, then the settling loop, then
  `rest_s` of holding so the peg stops swinging. The path is not checked against the box: both
  ends are (the last pose of an episode is one the task allowed).
- watchdog: between steps the arm holds its last pose; once no step has come for `watchdog_s`
  (an agent training between episodes, or gone), a daemon thread re-commands that pose at
  `hold_hz`, so Baxter's command timeout never lets the arm drop out of position mode.
The ToF reading comes from the hardware in millimetres; the task gets metres.

Serving it (with `pip install 'rlenv[robot]'`, rosbridge running on the robot's ROS machine and
the tube placed where the geometry says):

    python -m envserver serve py_envs/BaxterInsertion-v0 --key rlenv/baxter \
        --env-kwargs '{"host": "baxter-ros.local", "tof_port": "/dev/ttyACM0"}'

Without roslibpy, a rosbridge server, the robot's topics or the ToF's serial port, making the env
raises `BaxterUnavailable` saying which is missing. The robot tracks no peg, so the twin's optional
`state` observation entry is not offered: `state=True` raises `StateUnavailable`. Pass
`hardware=` to drive anything else that implements `Hardware` (the tests pass a fake that records
commands).
"""

from __future__ import annotations

import logging
import math
import threading

import numpy as np

from py_envs.baxter import arm
from py_envs.baxter.backend import Backend, Guard, MoveResult, StateUnavailable
from py_envs.baxter.geometry import TaskGeometry
from py_envs.baxter.hardware import BaxterUnavailable, Hardware
from py_envs.baxter.task import BaxterInsertionEnv

log = logging.getLogger("py_envs.baxter")


class RealBaxterBackend(Backend):
    def __init__(
        self,
        hardware: Hardware,
        rate_hz: float = 100.0,
        move_timeout_s: float = 5.0,
        reset_speed: float = 0.3,
        rest_s: float = 2.0,
        watchdog_s: float = 1.0,
        hold_hz: float = 10.0,
        start_watchdog: bool = True,
    ):
        if reset_speed <= 0 or rate_hz <= 0:
            raise ValueError("reset_speed and rate_hz must be positive")
        self.hw = hardware
        self.period = 1.0 / rate_hz
        self.move_timeout_s = float(move_timeout_s)
        self.reset_speed = float(reset_speed)
        self.rest_s = float(rest_s)
        self.watchdog_s = float(watchdog_s)
        self.hold_period = 1.0 / hold_hz
        # A move from the whole joint range at reset speed, then settling and rest.
        self.reset_timeout_s = 2 * math.pi / self.reset_speed + self.move_timeout_s + self.rest_s + 5.0
        self.step_timeout_s = self.move_timeout_s + 5.0
        self._lock = threading.Lock()  # one commander at a time: a step or reset, or the watchdog
        self._hold: np.ndarray | None = None  # the pose held between steps
        self._last_step = self.hw.now()
        self._stop = threading.Event()
        self._watchdog: threading.Thread | None = None
        if start_watchdog:
            self._watchdog = threading.Thread(target=self._watchdog_loop, name="baxter-watchdog", daemon=True)
            self._watchdog.start()

    # -- Backend -------------------------------------------------------------------------------

    def joints(self) -> np.ndarray:
        state = self.hw.joint_states()
        missing = [n for n in arm.NAMES if state is None or n not in state]
        if missing:
            raise BaxterUnavailable(f"/robot/joint_states lacks {missing}: is the right arm's state published?")
        return np.array([state[n] for n in arm.NAMES], dtype=np.float64)

    def move_to(self, target: np.ndarray, guard: Guard) -> MoveResult:
        target = np.asarray(target, dtype=np.float64)
        with self._lock:
            self._hold = None
            result = self._settle(target, guard)
        return result

    def go_to_start(self, pose: np.ndarray) -> None:
        pose = np.asarray(pose, dtype=np.float64)
        with self._lock:
            self._hold = None
            start = self.joints()
            # All joints arrive together; the farthest one moves at reset_speed.
            ticks = math.ceil(float(np.max(np.abs(pose - start))) / (self.reset_speed * self.period))
            for i in range(1, ticks + 1):
                self._command(start + (pose - start) * (i / ticks))
                self.hw.sleep(self.period)
            result = self._settle(pose, lambda _: True)
            if not result.reached:
                log.warning("reset: the arm did not settle at the start pose within %.1f s", self.move_timeout_s)
            for _ in range(round(self.rest_s / self.period)):
                self._command(pose)
                self.hw.sleep(self.period)

    def camera_frame(self) -> np.ndarray:
        frame = self.hw.camera_frame()
        if frame is None:
            raise BaxterUnavailable("no image from the right hand camera yet: is it open and publishing?")
        return frame

    def range_m(self) -> float | None:
        mm = self.hw.tof_mm()
        return None if mm is None else mm / 1000.0

    def step_done(self) -> None:
        self._last_step = self.hw.now()

    def close(self) -> None:
        self._stop.set()
        if self._watchdog is not None:
            self._watchdog.join(timeout=2.0)
        self.hw.close()

    # -- the driver's loops --------------------------------------------------------------------

    def _command(self, q6: np.ndarray) -> None:
        self.hw.publish_joint_command(arm.ALL_NAMES, [*map(float, q6), arm.W2_ANGLE])

    def _settle(self, target: np.ndarray, guard: Guard) -> MoveResult:
        """Command `target` at the control rate until reached, refused by `guard`, or timed out.
        The caller holds the lock; afterwards `_hold` is the pose the arm should keep."""
        deadline = self.hw.now() + self.move_timeout_s
        while True:
            self._command(target)
            self.hw.sleep(self.period)
            q = self.joints()
            if not guard(q):
                self._command(q)
                self._hold = q
                return MoveResult(reached=False, stopped_by_guard=True)
            if np.max(np.abs(q - target)) < arm.SETTLE_THRESHOLD:
                self._hold = target
                return MoveResult(reached=True, stopped_by_guard=False)
            if self.hw.now() >= deadline:
                self._hold = q  # not the target: an arm that cannot get there should not keep pushing
                return MoveResult(reached=False, stopped_by_guard=False)

    def watchdog_tick(self) -> bool:
        """Re-command the held pose if no step came for `watchdog_s`; whether it did."""
        if not self._lock.acquire(blocking=False):
            return False  # a step or reset is commanding the arm right now
        try:
            if self._hold is None or self.hw.now() - self._last_step < self.watchdog_s:
                return False
            self._command(self._hold)
            return True
        finally:
            self._lock.release()

    def _watchdog_loop(self) -> None:
        while not self._stop.wait(self.hold_period):
            try:
                self.watchdog_tick()
            except Exception:
                log.exception("watchdog: holding the pose failed")


class BaxterInsertionRealEnv(BaxterInsertionEnv):
    """The task on the robot. Connection: `host`/`port` of rosbridge, `tof_port` of the ToF's Arduino."""

    def __init__(
        self,
        geometry: dict | None = None,
        host: str = "localhost",
        port: int = 9090,
        tof_port: str = "/dev/ttyACM0",
        speed_ratio: float = 0.3,
        move_timeout_s: float = 5.0,
        reset_speed: float = 0.3,
        rest_s: float = 2.0,
        watchdog_s: float = 1.0,
        max_steps: int = 20,
        render_mode: str | None = "rgb_array",
        hardware: Hardware | None = None,
        state: bool = False,
    ):
        if state:  # before any connection: the answer does not depend on the robot
            raise StateUnavailable(
                "state=True is not available on the real robot: nothing tracks the peg (its position and "
                "velocity); serve py_envs/BaxterInsertionTwin-v0 with state=True for a state-based oracle"
            )
        if hardware is None:
            from py_envs.baxter.rosbridge import RosbridgeHardware

            hardware = RosbridgeHardware(host, port, tof_port, speed_ratio=speed_ratio)
        backend = RealBaxterBackend(
            hardware, move_timeout_s=move_timeout_s, reset_speed=reset_speed, rest_s=rest_s, watchdog_s=watchdog_s
        )
        super().__init__(backend, TaskGeometry.from_kwargs(geometry), max_steps, render_mode)
