"""The twin with its `state` entry standardised, for the oracle runs (an experiment tool, not the project).

`agent train --obs-key state` feeds the 18 raw values to the networks; their spread over the
demonstrations is 0.01 … 0.09 around means up to 1.5, so the networks see an almost constant
input (DDPG on low-dimensional states normalises its inputs: Lillicrap et al. use batch
normalisation for exactly this). Here each entry is (x − mean) / std with the mean and std of the
50 seed-0 demonstrations (`collect --state --seed 0`, 829 observations), fixed, so the server
and the recorded demonstrations agree.

    PYTHONPATH=results/baxter/oracle .venv/bin/python -m envserver serve oracle_norm:NormalisedStateTwin ...
    .venv/bin/python results/baxter/oracle/oracle_norm.py runs/oracle/demos runs/oracle/demos-norm
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

# Mean and std of each `state` entry over the seed-0 demonstrations (task.STATE_LAYOUT order).
MEAN = np.array(
    [
        0.4916,
        -1.1385,
        -0.1311,
        1.4978,
        0.0299,
        1.3731,
        0.6106,
        -0.4855,
        0.1715,
        -0.0054,
        0.0063,
        -0.001,
        -0.0216,
        0.0027,
        0.1813,
        0.1564,
        -0.0265,
        -0.9818,
    ]
)
STD = np.array(
    [
        0.035,
        0.0741,
        0.0383,
        0.0525,
        0.0477,
        0.0649,
        0.0203,
        0.0231,
        0.0368,
        0.0249,
        0.0285,
        0.0118,
        0.0332,
        0.0215,
        0.0426,
        0.0932,
        0.0451,
        0.0139,
    ]
)


def standardise(state: np.ndarray) -> np.ndarray:
    return (np.asarray(state, dtype=np.float64) - MEAN) / STD


class _Standardised(gym.ObservationWrapper):
    def observation(self, observation):
        return {**observation, "state": standardise(observation["state"])}


def NormalisedStateTwin(**kwargs) -> gym.Env:
    from py_envs.baxter.twin import BaxterInsertionTwinEnv

    return _Standardised(BaxterInsertionTwinEnv(**{**kwargs, "state": True}))


def convert(src: Path, dst: Path) -> int:
    """Copy the recordings in `src` to `dst` with `obs.state` standardised; returns how many."""
    dst.mkdir(parents=True, exist_ok=True)
    files = sorted(src.glob("episode_*.npz"))
    for f in files:
        with np.load(f) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["obs.state"] = standardise(arrays["obs.state"]).astype(arrays["obs.state"].dtype)
        np.savez(dst / f.name, **arrays)
    return len(files)


if __name__ == "__main__":
    print(f"{convert(Path(sys.argv[1]), Path(sys.argv[2]))} recordings standardised into {sys.argv[2]}")
