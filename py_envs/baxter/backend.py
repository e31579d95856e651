"""What the task layer needs from an arm, twin or real: the seam between `task` and the hardware."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# A guard sees the measured joints at every control tick and says whether the motion may go on.
Guard = Callable[[np.ndarray], bool]


@dataclass(frozen=True)
class MoveResult:
    reached: bool  # every joint within the threshold before the timeout
    stopped_by_guard: bool  # the guard refused a measured pose, and the arm holds where it was


class StateUnavailable(ValueError):
    """The `state` observation entry was asked of a backend that cannot measure it.

    The message says what is missing; the twin has it (`py_envs/BaxterInsertionTwin-v0`).
    """


class Backend(ABC):
    # Bounds on one reset and one step, for the spec's `timeouts` (PROTOCOL.md §8).
    reset_timeout_s: float = 10.0
    step_timeout_s: float = 5.0
    # Whether `state()` works: the simulator knows where the peg is, the robot does not.
    has_state: bool = False

    @abstractmethod
    def joints(self) -> np.ndarray:
        """The six task joints as measured now (float64, radians, `arm.NAMES` order)."""

    @abstractmethod
    def move_to(self, target: np.ndarray, guard: Guard) -> MoveResult:
        """Command `target` and block until every joint is within `arm.SETTLE_THRESHOLD` or a timeout,
        as baxter_interface's move_to_joint_positions does; stop and hold if `guard` refuses."""

    @abstractmethod
    def go_to_start(self, pose: np.ndarray) -> None:
        """Bring the arm to `pose` at the start of an episode (and the peg to rest under the hand)."""

    @abstractmethod
    def camera_frame(self) -> np.ndarray:
        """The newest hand camera frame, H×W×3 uint8 RGB."""

    @abstractmethod
    def range_m(self) -> float | None:
        """The tube's ToF reading in metres, or None when the sensor sees nothing."""

    def state(self) -> np.ndarray:
        """The task state of `task.STATE_LAYOUT` (float64), measured now; only where `has_state`."""
        raise StateUnavailable(f"{type(self).__name__} cannot measure the task state (no peg tracking)")

    def step_done(self) -> None:  # noqa: B027 - a hook, empty by default
        """Called when a step's observation is taken: the real backend's watchdog counts from here."""

    def close(self) -> None:  # noqa: B027 - a hook, empty by default
        """Release the hardware or the simulator."""
