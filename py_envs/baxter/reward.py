"""The insertion reward from the ToF reading (paper Sec. V-B; docs/BAXTER.md).

The sensor sits at the tube's bottom looking up, so it reads the distance to the peg's bottom
face: the peg is `depth - reading` deep in the tube, and the reward is that depth as a fraction of
the peg's length, clipped to [0, 1]. A reading of the empty tube (anything at or beyond the rim)
or no reading at all gives 0. The workspace rule's −1 is the task layer's, not the sensor's.
"""

from __future__ import annotations

SUCCESS_REWARD = 0.9
WORKSPACE_REWARD = -1.0


def insertion_fraction(range_m: float | None, tube_depth: float, peg_length: float) -> float:
    if range_m is None or range_m < 0:
        return 0.0
    return min(max((tube_depth - range_m) / peg_length, 0.0), 1.0)
