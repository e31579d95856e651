"""`serve --record DIR`: every served episode as `DIR/episode_<boot>_<episode, 15 digits>.npz` (PROTOCOL.md §11).

The server calls `begin`, `add`, `finish` and `abandon` with its state lock held, so they only
collect; a writer thread turns a finished episode into a file, so a slow disk never stalls a step.
Files appear whole (written under a temporary name, then renamed).

Array names: observations are `obs` (non-dict space) or `obs.<key>` with nested dict keys and
tuple indices joined by `.`; actions follow the same rule under `action` (the applied action, so
after clipping). A discrete leaf is stored as int64. `info_json` writes ndarrays as lists, NaN and
infinities as the strings "NaN", "Infinity", "-Infinity" (as the golden vectors' JSON meaning does)
and bin as {"$bin": hex}, so it is strict JSON.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from gymnasium import spaces

from envserver.wire import values

log = logging.getLogger("envserver")


@dataclass
class _Leaf:
    name: str
    shape: tuple[int, ...]
    dtype: np.dtype
    get: Callable[[object], object]


def leaves(prefix: str, space: spaces.Space, get: Callable[[object], object] = lambda v: v) -> list[_Leaf]:
    """The arrays a space's values are stored in, with how to reach each from a value."""
    if isinstance(space, spaces.Dict):
        out = []
        for key, sub in space.spaces.items():
            out += leaves(f"{prefix}.{key}", sub, lambda v, key=key, get=get: get(v)[key])
        return out
    if isinstance(space, spaces.Tuple):
        out = []
        for i, sub in enumerate(space.spaces):
            out += leaves(f"{prefix}.{i}", sub, lambda v, i=i, get=get: get(v)[i])
        return out
    if isinstance(space, spaces.Discrete):
        return [_Leaf(prefix, (), np.dtype(np.int64), get)]
    return [_Leaf(prefix, tuple(space.shape), np.dtype(space.dtype), get)]


@dataclass
class _Episode:
    episode: int
    seed: int | None
    obs: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    terminated: list = field(default_factory=list)
    truncated: list = field(default_factory=list)
    is_success: list = field(default_factory=list)
    infos: list = field(default_factory=list)
    termination: str | None = None


class Recorder:
    def __init__(self, directory: str | Path, env_name: str, boot: str, spec_sha256: str, obs_space, action_space):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.meta = {"env": env_name, "boot": boot, "spec_sha256": spec_sha256}
        if isinstance(action_space, spaces.Box):
            # PROTOCOL.md §11: bounds beside the data, so recorded actions can be normalised offline.
            self.meta["action_low"] = np.asarray(action_space.low, dtype=np.float64).ravel().tolist()
            self.meta["action_high"] = np.asarray(action_space.high, dtype=np.float64).ravel().tolist()
        self.obs_leaves = leaves("obs", obs_space)
        self.action_leaves = leaves("action", action_space)
        self._current: _Episode | None = None
        self._todo: queue.SimpleQueue = queue.SimpleQueue()
        self._writer = threading.Thread(target=self._write_loop, name="recorder", daemon=True)
        self._writer.start()

    def begin(self, episode: int, seed: int | None, obs: object, info: dict) -> None:
        self.abandon()
        self._current = _Episode(episode, seed)
        self._current.obs.append(self._copy(self.obs_leaves, obs))
        self._current.infos.append(info)

    def add(self, action: object, obs: object, reward: float, terminated: bool, truncated: bool, info: dict) -> None:
        ep = self._current
        if ep is None:
            return
        ep.actions.append(self._copy(self.action_leaves, action))
        ep.obs.append(self._copy(self.obs_leaves, obs))
        ep.rewards.append(reward)
        ep.terminated.append(terminated)
        ep.truncated.append(truncated)
        ep.is_success.append(bool(info.get("is_success", False)))
        ep.infos.append(info)
        if terminated or truncated:
            ep.termination = info.get("termination")
            self._file()

    def abandon(self) -> None:
        """The episode ends without a final step (a new reset, a lease end, shutdown): file it as is."""
        if self._current is not None:
            self._file()

    def close(self) -> None:
        """Write what is filed and stop the writer (abandon the current episode first, under the lock)."""
        self._todo.put(None)
        self._writer.join(timeout=30)

    def _file(self) -> None:
        self._todo.put(self._current)
        self._current = None

    @staticmethod
    def _copy(leaf_list: list[_Leaf], value: object) -> list[np.ndarray]:
        return [np.array(leaf.get(value), dtype=leaf.dtype) for leaf in leaf_list]

    def _write_loop(self) -> None:
        while (ep := self._todo.get()) is not None:
            try:
                self._write(ep)
            except Exception:
                log.exception("could not write the recording of episode %s", ep.episode)

    def _write(self, ep: _Episode) -> None:
        arrays = {}
        for i, leaf in enumerate(self.obs_leaves):
            arrays[leaf.name] = _stack([o[i] for o in ep.obs], leaf)
        for i, leaf in enumerate(self.action_leaves):
            arrays[leaf.name] = _stack([a[i] for a in ep.actions], leaf)
        arrays["reward"] = np.array(ep.rewards, dtype=np.float64)
        arrays["terminated"] = np.array(ep.terminated, dtype=bool)
        arrays["truncated"] = np.array(ep.truncated, dtype=bool)
        arrays["is_success"] = np.array(ep.is_success, dtype=bool)
        arrays["info_json"] = _utf8(json.dumps([json_safe(values.from_wire(i)) for i in ep.infos], allow_nan=False))
        meta = {**self.meta, "episode": ep.episode, "seed": ep.seed, "termination": ep.termination}
        keys = ("env", "boot", "episode", "seed", "termination", "spec_sha256", "action_low", "action_high")
        meta = {k: meta[k] for k in keys if k in meta}
        arrays["meta_json"] = _utf8(json.dumps(meta))
        path = self.dir / f"episode_{self.meta['boot']}_{ep.episode:015d}.npz"
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
        log.info("recorded episode %s (%s steps) to %s", ep.episode, len(ep.rewards), path)


def _stack(items: list[np.ndarray], leaf: _Leaf) -> np.ndarray:
    if not items:
        return np.zeros((0, *leaf.shape), dtype=leaf.dtype)
    return np.stack(items).astype(leaf.dtype, copy=False)


def _utf8(text: str) -> np.ndarray:
    return np.frombuffer(text.encode("utf-8"), dtype=np.uint8).copy()


def json_safe(value: object) -> object:
    """`value` as strict JSON: arrays as lists, non-finite floats as strings, bytes as hex."""
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, float):
        if math.isnan(value):
            return "NaN"
        if math.isinf(value):
            return "Infinity" if value > 0 else "-Infinity"
        return value
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [json_safe(v) for v in value]
    if isinstance(value, bytes):
        return {"$bin": value.hex()}
    return value
