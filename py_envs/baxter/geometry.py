"""The insertion task's geometry: string, peg, tube, workspace box (the project's choices; docs/BAXTER.md).

The paper gives none of these numbers; `py_envs/BAXTER_TWIN.md` tabulates the choice. One
`TaskGeometry` drives the twin's model, the task layer's reward, workspace box and hard envelope,
and the spec's `ee_box`, so those agree by construction. On the real robot, place the tube where
`tube_xy` and `tube_bottom_z` say (torso frame), or pass a geometry that says where it is.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from py_envs.baxter import arm, kinematics

# Where the hand hangs the peg at the paper's mean start pose (torso frame, metres).
_MEAN_HAND = kinematics.hand_position(arm.MEAN_POSE)


@dataclass(frozen=True)
class TaskGeometry:
    string_length: float = 0.15  # hand frame origin -> top of the peg
    peg_radius: float = 0.015
    peg_length: float = 0.06
    peg_mass: float = 0.02
    tube_inner_radius: float = 0.02  # 5 mm clearance around the peg
    tube_wall: float = 0.004
    tube_depth: float = 0.08
    # The tube's axis: 4.2 cm from the hanging peg at the mean pose, so the agent must move, and
    # near the centre of the camera's view there (the lens sits 4 cm beside the string).
    tube_xy: tuple[float, float] = (round(float(_MEAN_HAND[0]) - 0.03, 3), round(float(_MEAN_HAND[1]) + 0.03, 3))
    # The inside bottom of the tube, where the rangefinder sits: the rim is 5 cm below the
    # hanging peg's bottom at the mean pose (hand z - string - peg - 0.05 - depth).
    tube_bottom_z: float = 0.072
    # The box the hand frame's origin must stay in: ±0.15 m in x, y around the mean pose's hand,
    # 0.2 m in z, its floor above the tube's rim (so the hand never reaches into the tube).
    box_lower: tuple[float, float, float] = (0.49, -0.67, 0.29)
    box_upper: tuple[float, float, float] = (0.79, -0.37, 0.49)
    # The hard envelope is the box grown by this per axis (x, y, z): at least the largest hand
    # motion of one step (0.05 rad per joint) plus servo error from any pose an episode can be in,
    # as `envelope.one_step_reach` computes it (0.095, 0.114, 0.097 for this box), rounded up.
    hard_margin: tuple[float, float, float] = (0.10, 0.12, 0.10)
    # The start pose is redrawn until the hand is this far inside the box (metres).
    start_margin: float = 0.02

    @property
    def tube_rim_z(self) -> float:
        return self.tube_bottom_z + self.tube_depth

    def tube_rim_centre(self) -> np.ndarray:
        return np.array([self.tube_xy[0], self.tube_xy[1], self.tube_rim_z])

    @property
    def hard_lower(self) -> tuple[float, float, float]:
        return tuple(round(lo - m, 9) for lo, m in zip(self.box_lower, self.hard_margin, strict=True))

    @property
    def hard_upper(self) -> tuple[float, float, float]:
        return tuple(round(hi + m, 9) for hi, m in zip(self.box_upper, self.hard_margin, strict=True))

    def in_box(self, point, margin: float = 0.0) -> bool:
        """Whether `point` is in the workspace box shrunk by `margin` (grown if negative)."""
        p = np.asarray(point, dtype=float)
        return bool(np.all(p >= np.add(self.box_lower, margin)) and np.all(p <= np.subtract(self.box_upper, margin)))

    def in_hard_box(self, point, tolerance: float = 0.0) -> bool:
        """Whether `point` is in the hard envelope's box grown by `tolerance` (bounds inclusive)."""
        p = np.asarray(point, dtype=float)
        return bool(
            np.all(p >= np.subtract(self.hard_lower, tolerance)) and np.all(p <= np.add(self.hard_upper, tolerance))
        )

    @classmethod
    def from_kwargs(cls, values: dict | None) -> TaskGeometry:
        """A geometry from a JSON-like dict (env kwargs), refusing unknown names."""
        values = dict(values or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown geometry field(s) {unknown}; known: {sorted(known)}")
        for name in ("tube_xy", "box_lower", "box_upper", "hard_margin"):
            if name in values:
                values[name] = tuple(float(v) for v in values[name])
        g = cls(**values)
        if len(g.hard_margin) != 3 or min(g.hard_margin) < 0:
            raise ValueError(f"hard_margin must be 3 non-negative metres (x, y, z), got {list(g.hard_margin)}")
        return g
