"""`envserver export DIR --minari ID` and `envserver import ID --out DIR`: recordings (PROTOCOL.md §11) to and
from Minari datasets, the ecosystem's format for demonstrations.

Spaces. A recording holds arrays and the action bounds, not the spaces, so export infers them: shapes and
dtypes are exact, and so are the bounds of a Box action (`meta_json.action_low`, `action_high`). The rest:

- nesting comes from the array names: `obs.a.b` is Dict `a` holding Dict `b`; a level whose keys are exactly
  0 … n-1 becomes a Tuple (the recorder joins tuple indices with `.` too, so a Dict keyed "0", "1" comes back
  as a Tuple, and a Dict key that holds a `.` comes back as one more level);
- an int64 scalar (how the recorder stores Discrete) becomes Discrete from min(0, smallest) to the largest
  value in the recordings, so `n` can come out smaller than the env's;
- uint8 becomes Box(0, 255) (images, exact), other integers and bools the dtype's full range (MultiBinary
  and MultiDiscrete become such Boxes), floats Box(-inf, inf) (Pendulum's bounded observation comes out
  unbounded).

What goes where in Minari: each episode's `meta_json` verbatim in the episode metadata (`rlenv_meta_json`,
beside `seed`); in `infos` every info key present at all T+1 steps with a number or bool of one shape as an
array (`is_success`, the Mock's `x`), plus the T+1 info maps as JSON strings (`rlenv_info_json`). Images
are stored raw: this Minari version JPEG-encodes image spaces unless told not to, and pixels must round-trip.
Minari's storage cannot write an episode of no steps (a reset nobody stepped), so export skips those.

Import writes every episode as the recorder would, array names from the dataset's spaces. From a dataset
export wrote, every array comes back as it was. From any other: `info_json` is built from Minari's infos
(an info of T entries belongs to the steps, not the reset), `is_success` from their `is_success`, and
`meta_json` is {env: the dataset's env id or "minari:<id>", boot: "minari", episode: its index, seed,
termination (the final info's, else "terminated" / "time_limit" from the flags, as PROTOCOL.md §7 does),
spec_sha256 (--spec-sha256, else a hash of the dataset id and spaces), action bounds when the action space is
a finite Box}. Dtypes the Rust reader lacks are widened (float16 to float32, int16 and uint16 to int32,
uint32 and uint64 to int64); Text, Graph and Sequence spaces cannot be held and are refused.
"""

from __future__ import annotations

import argparse
import hashlib
import inspect
import json
import os
import re
import shutil
import sys
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from gymnasium import spaces

from envserver.cliargs import Parser
from envserver.server.recorder import json_safe as strict_json
from envserver.server.recorder import leaves

INSTALL_HINT = "pip install 'rlenv[minari]'"
META_KEY = "rlenv_meta_json"
INFO_KEY = "rlenv_info_json"
_NEEDED = ("reward", "terminated", "truncated", "is_success", "info_json", "meta_json")
_STEP_FLAGS = ("terminated", "truncated", "is_success")
# What agent/src/env/record.rs can parse; anything else makes the whole recording unreadable there.
_READABLE = {np.dtype(d) for d in ("|u1", "|i1", "|b1", "<i4", "<i8", "<f4", "<f8")}
_WIDER = {
    np.dtype("<f2"): np.dtype("<f4"),
    np.dtype("<i2"): np.dtype("<i4"),
    np.dtype("<u2"): np.dtype("<i4"),
    np.dtype("<u4"): np.dtype("<i8"),
    np.dtype("<u8"): np.dtype("<i8"),
}
_ABSENT = object()


class Refused(Exception):
    """Why the command cannot do what was asked, in one line."""


def _minari():
    try:
        import h5py  # noqa: F401  (Minari imports its HDF5 storage only when it first writes)
        import minari
    except ImportError:
        raise Refused(f"Minari is not installed: {INSTALL_HINT}") from None
    return minari


def _dataset_path(dataset_id: str, root: str | None) -> Path:
    """Checks the id and points Minari at `root`; where the dataset lives."""
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.storage.datasets_root_dir import get_dataset_path

    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):  # TypeError: an id without its version
        raise Refused(
            f"{dataset_id!r} is not a Minari dataset id: give [NAMESPACE/]NAME-vVERSION, like rlenv/mock-v0"
        ) from None
    if root is not None:
        # Minari reads its root from the environment on every call; this process is ours alone.
        os.environ["MINARI_DATASETS_PATH"] = str(Path(root).resolve())
    return get_dataset_path(dataset_id)


# --- recordings to Minari ---------------------------------------------------------------------------------


def _load(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise Refused(f"{path} is not a recording: {exc}") from None
    missing = [k for k in _NEEDED if k not in arrays]
    if missing:
        raise Refused(f"{path} has no {', '.join(missing)}; was it written by `envserver serve --record`?")
    return arrays


def _text(value) -> str:
    if isinstance(value, np.ndarray):
        return value.tobytes().decode("utf-8")
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


@dataclass
class _Leaf:
    dtype: np.dtype
    shape: tuple[int, ...]
    low: int | None = None  # of an int64 scalar, over every recording: its Discrete range
    high: int | None = None


@dataclass
class _Scan:
    """What every recording of a directory shares, read once before anything is written."""

    kept: list[Path] = field(default_factory=list)
    empty: int = 0
    steps: int = 0
    leaves: dict[str, _Leaf] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    first: Path | None = None


def _scan(paths: list[Path]) -> _Scan:
    scan = _Scan()
    for path in paths:
        arrays = _load(path)
        try:
            meta = json.loads(_text(arrays["meta_json"]))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise Refused(f"{path}: meta_json is not JSON: {exc}") from None
        t = len(arrays["reward"])
        names = [k for k in arrays if _space_prefix(k) is not None]
        signature = {k: (arrays[k].dtype, arrays[k].shape[1:]) for k in names}
        for name in names:
            want = t + 1 if _space_prefix(name) == "obs" else t
            if arrays[name].ndim == 0 or len(arrays[name]) != want:
                raise Refused(f"{path}: {name} has shape {arrays[name].shape}, not {want} rows for {t} steps")
        for name in _STEP_FLAGS:
            if arrays[name].shape != (t,):
                raise Refused(f"{path}: {name} has shape {arrays[name].shape}, not ({t},)")
        if scan.first is None:
            scan.first = path
            scan.meta = {k: meta.get(k) for k in ("env", "spec_sha256", "action_low", "action_high")}
            scan.leaves = {k: _Leaf(dtype, shape) for k, (dtype, shape) in signature.items()}
        else:
            for key in ("spec_sha256", "action_low", "action_high"):
                if meta.get(key) != scan.meta[key]:
                    raise Refused(
                        f"{scan.first} and {path} differ in {key} (recorded from different envs); "
                        "export one env's recordings at a time"
                    )
            known = {k: (leaf.dtype, leaf.shape) for k, leaf in scan.leaves.items()}
            if signature != known:
                raise Refused(f"{scan.first} and {path} hold different arrays ({known} vs {signature})")
        if t == 0:
            scan.empty += 1
            continue
        scan.kept.append(path)
        scan.steps += t
        for name, leaf in scan.leaves.items():
            if leaf.shape == () and leaf.dtype == np.int64:
                low, high = int(arrays[name].min()), int(arrays[name].max())
                leaf.low = low if leaf.low is None else min(leaf.low, low)
                leaf.high = high if leaf.high is None else max(leaf.high, high)
    return scan


def _space_prefix(name: str) -> str | None:
    """`obs` or `action` for the arrays that hold space values, else None."""
    for prefix in ("obs", "action"):
        if name == prefix or name.startswith(prefix + "."):
            return prefix
    return None


def _nest(names: list[str], prefix: str):
    """One space's array names as its nesting: the array name of a leaf, or {key: subtree}."""
    if not names:
        raise Refused(f"the recordings hold no {prefix} array")
    if names == [prefix]:
        return prefix
    tree: dict = {}
    for name in names:
        parts = name.split(".")[1:]
        node = tree
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise Refused(f"{name} lies inside another array's name; these are not `serve --record` names")
        if parts[-1] in node:
            raise Refused(f"{name} is both an array and a group of arrays")
        node[parts[-1]] = name
    return tree


def _is_tuple(tree: dict) -> bool:
    return sorted(tree) == sorted(str(i) for i in range(len(tree)))


def _space(tree, leaf_space) -> spaces.Space:
    if isinstance(tree, str):
        return leaf_space(tree)
    if _is_tuple(tree):
        return spaces.Tuple([_space(tree[str(i)], leaf_space) for i in range(len(tree))])
    return spaces.Dict({k: _space(v, leaf_space) for k, v in tree.items()})


def _value(tree, arrays: dict[str, np.ndarray]):
    if isinstance(tree, str):
        return arrays[tree]
    if _is_tuple(tree):
        return tuple(_value(tree[str(i)], arrays) for i in range(len(tree)))
    return {k: _value(v, arrays) for k, v in tree.items()}


def _leaf_space(name: str, leaf: _Leaf, meta: dict) -> spaces.Space:
    dtype, shape = leaf.dtype, leaf.shape
    if name == "action" and meta.get("action_low") is not None and meta.get("action_high") is not None:
        low, high = np.asarray(meta["action_low"], np.float64), np.asarray(meta["action_high"], np.float64)
        if low.size == high.size == int(np.prod(shape)):
            return spaces.Box(low.reshape(shape).astype(dtype), high.reshape(shape).astype(dtype), shape, dtype)
    if shape == () and dtype == np.int64 and leaf.low is not None:
        start = min(0, leaf.low)
        return spaces.Discrete(leaf.high - start + 1, start=start)
    if dtype == np.bool_:
        return spaces.Box(False, True, shape, dtype)
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        return spaces.Box(info.min, info.max, shape, dtype)
    if np.issubdtype(dtype, np.floating):
        return spaces.Box(-np.inf, np.inf, shape, dtype)
    raise Refused(f"{name} has dtype {dtype}, which no Gymnasium space holds")


def _minari_infos(maps: list[dict]) -> dict:
    out = {}
    for key in maps[0]:
        if key == INFO_KEY or not all(key in m for m in maps):
            continue
        try:
            values = np.asarray([m[key] for m in maps])
        except ValueError:  # shapes differ between steps
            continue
        if values.dtype.kind in "biuf":
            out[key] = values
    # Strings, not one JSON document: Minari stores infos per step, and import re-joins them byte for byte.
    out[INFO_KEY] = [json.dumps(m, allow_nan=False) for m in maps]
    return out


def _buffer(path: Path, arrays: dict[str, np.ndarray], obs_tree, action_tree, minari):
    maps = json.loads(_text(arrays["info_json"]))
    if len(maps) != len(arrays["reward"]) + 1:
        raise Refused(f"{path}: info_json holds {len(maps)} info maps for {len(arrays['reward'])} steps")
    seed = json.loads(_text(arrays["meta_json"])).get("seed")
    return minari.data_collector.EpisodeBuffer(
        # Minari keeps the seed as an HDF5 integer; a larger one stays in rlenv_meta_json only.
        seed=seed if isinstance(seed, int) and -(2**63) <= seed < 2**63 else None,
        observations=_value(obs_tree, arrays),
        actions=_value(action_tree, arrays),
        rewards=arrays["reward"],
        terminations=arrays["terminated"],
        truncations=arrays["truncated"],
        infos=_minari_infos(maps),
    )


def export(directory: str, dataset_id: str, root: str | None = None, force: bool = False) -> str:
    """Writes the recordings in `directory` as Minari dataset `dataset_id`; what was done, in one line."""
    minari = _minari()
    src = Path(directory)
    if not src.is_dir():
        raise Refused(f"{src} is not a directory of recordings (write one with `envserver serve ENV --record {src}`)")
    paths = sorted(src.glob("*.npz"))
    if not paths:
        raise Refused(f"no recordings (.npz) in {src}: write some with `envserver serve ENV --record {src}`")
    target = _dataset_path(dataset_id, root)
    if target.exists() and not force:
        raise Refused(f"Minari dataset {dataset_id} already exists at {target}; pass --force to replace it")
    scan = _scan(paths)
    if not scan.kept:
        raise Refused(f"none of the {len(paths)} recordings in {src} has a step; a Minari episode needs one")
    names = list(scan.leaves)
    obs_tree = _nest([n for n in names if _space_prefix(n) == "obs"], "obs")
    action_tree = _nest([n for n in names if _space_prefix(n) == "action"], "action")
    obs_space = _space(obs_tree, lambda n: _leaf_space(n, scan.leaves[n], scan.meta))
    action_space = _space(action_tree, lambda n: _leaf_space(n, scan.leaves[n], scan.meta))
    raw = (
        {"jpeg_encoding": False}
        if "jpeg_encoding" in inspect.signature(minari.create_dataset_from_buffers).parameters
        else {}
    )
    description = (
        f"Episodes of {scan.meta['env']} (env spec {str(scan.meta['spec_sha256'])[:12]}) recorded by "
        f"`envserver serve --record`, converted by `envserver export`; observation bounds are inferred from "
        f"dtypes, not the env's."
    )
    if target.exists():
        shutil.rmtree(target)
    dataset, metas = None, []
    try:
        with warnings.catch_warnings():
            # Minari warns about every optional field it is not given (author, code link, env spec).
            warnings.filterwarnings("ignore", category=UserWarning, module="minari")
            for path in scan.kept:
                arrays = _load(path)
                buffer = _buffer(path, arrays, obs_tree, action_tree, minari)
                metas.append({META_KEY: _text(arrays["meta_json"])})
                if dataset is None:
                    dataset = minari.create_dataset_from_buffers(
                        dataset_id,
                        [buffer],
                        observation_space=obs_space,
                        action_space=action_space,
                        description=description,
                        data_format="hdf5",
                        **raw,
                    )
                else:
                    dataset.update_dataset_from_buffer([buffer])
            dataset.storage.update_episode_metadata(metas, range(len(metas)))
    except BaseException:
        shutil.rmtree(target, ignore_errors=True)  # no half-written dataset under the id
        raise
    skipped = f"; skipped {scan.empty} without a step" if scan.empty else ""
    return f"exported {len(scan.kept)} episodes ({scan.steps} steps) from {src} to {dataset_id} at {target}{skipped}"


# --- Minari to recordings ---------------------------------------------------------------------------------


def _leaves(prefix: str, space: spaces.Space):
    def check(s: spaces.Space) -> None:
        if isinstance(s, spaces.Dict | spaces.Tuple):
            for sub in s.spaces.values() if isinstance(s, spaces.Dict) else s.spaces:
                check(sub)
        elif not isinstance(s, spaces.Box | spaces.Discrete | spaces.MultiBinary | spaces.MultiDiscrete):
            raise Refused(f"{prefix} space {s} cannot be held in a recording (Box, Discrete, Multi*, Dict, Tuple)")

    check(space)
    return leaves(prefix, space)


def _storable(a: np.ndarray, name: str) -> np.ndarray:
    dtype = a.dtype.newbyteorder("<")
    if dtype in _READABLE:
        return a.astype(dtype, copy=False)
    wider = _WIDER.get(dtype)
    if wider is None:
        raise Refused(f"{name} has dtype {a.dtype}, which recordings cannot hold")
    if dtype == np.uint64 and a.size and int(a.max()) > np.iinfo(np.int64).max:
        raise Refused(f"{name} holds uint64 values above the int64 the agent reads")
    return a.astype(wider)


def _plain(value) -> object:
    """A stored info value as JSON (strings come back from HDF5 as bytes)."""

    def decode(v):
        if isinstance(v, bytes):
            try:
                return v.decode("utf-8")
            except UnicodeDecodeError:
                return v
        return [decode(x) for x in v] if isinstance(v, list) else v

    if isinstance(value, np.ndarray | np.generic):
        value = value.tolist()
    return strict_json(decode(value))


def _per_step(value, t: int) -> list:
    """A Minari info entry as T+1 values, one per step (reset's first), `_ABSENT` where a step has none."""
    if isinstance(value, dict):
        subs = {k: _per_step(v, t) for k, v in value.items()}
        return [{k: s[i] for k, s in subs.items() if s[i] is not _ABSENT} for i in range(t + 1)]
    a = np.asarray(value)
    if a.ndim == 0 or len(a) not in (t, t + 1):
        return [_ABSENT] * (t + 1)
    values = [_plain(a[i]) for i in range(len(a))]
    return values if len(a) == t + 1 else [_ABSENT, *values]


def _info_maps(infos: dict | None, t: int) -> list[dict]:
    infos = infos or {}
    if INFO_KEY in infos:
        return [json.loads(_text(s)) for s in infos[INFO_KEY]]
    return _per_step(infos, t)


def _derived_meta(dataset, index: int, md: dict, maps: list[dict], arrays: dict, spec: str) -> dict:
    terminated, truncated = arrays["terminated"], arrays["truncated"]
    final = maps[-1].get("termination") if len(maps) > 1 else None
    if not isinstance(final, str):
        final = "terminated" if terminated[-1:].any() else "time_limit" if truncated[-1:].any() else None
    env_spec = dataset.env_spec
    meta = {
        "env": env_spec.id if env_spec is not None else f"minari:{dataset.id}",
        "boot": "minari",
        "episode": index,
        "seed": int(md["seed"]) if md.get("seed") is not None else None,
        "termination": final,
        "spec_sha256": spec,
    }
    space = dataset.action_space
    if isinstance(space, spaces.Box) and np.isfinite(space.low).all() and np.isfinite(space.high).all():
        # Only finite bounds: json would write Infinity, which is not JSON to the Rust reader.
        meta["action_low"] = np.asarray(space.low, np.float64).ravel().tolist()
        meta["action_high"] = np.asarray(space.high, np.float64).ravel().tolist()
    return meta


def _spaces_hash(dataset) -> str:
    from minari.serialization import serialize_space

    named = [dataset.id, serialize_space(dataset.observation_space), serialize_space(dataset.action_space)]
    return hashlib.sha256(json.dumps(named).encode("utf-8")).hexdigest()


def _file_name(meta: dict, index: int, used: set[str]) -> str:
    boot = re.sub(r"[^A-Za-z0-9_-]", "-", str(meta.get("boot") or "minari"))
    episode = meta.get("episode")
    name = f"episode_{boot}_{episode if isinstance(episode, int) and episode >= 0 else index:015d}.npz"
    if name in used:  # a dataset merged from two exports of one directory
        name = name.replace(".npz", f"_{index}.npz")
    used.add(name)
    return name


def import_(dataset_id: str, out: str, root: str | None = None, force: bool = False, spec: str | None = None) -> str:
    """Writes Minari dataset `dataset_id` as recordings in `out`; what was done, in one line."""
    minari = _minari()
    where = _dataset_path(dataset_id, root)
    try:
        dataset = minari.load_dataset(dataset_id)
    except FileNotFoundError:
        raise Refused(f"no Minari dataset {dataset_id} at {where} (`minari list local` lists them)") from None
    except ValueError as exc:
        raise Refused(f"cannot open Minari dataset {dataset_id}: {exc}") from None
    dest = Path(out)
    if dest.exists() and not dest.is_dir():
        raise Refused(f"{dest} is not a directory")
    existing = sorted(dest.glob("*.npz")) if dest.is_dir() else []
    if existing and not force:
        raise Refused(f"{dest} already holds {len(existing)} recordings; pass --force to replace them")
    obs_leaves = _leaves("obs", dataset.observation_space)
    action_leaves = _leaves("action", dataset.action_space)
    derived_spec = spec or _spaces_hash(dataset)
    metadata = list(dataset.storage.get_episode_metadata(dataset.episode_indices))
    dest.mkdir(parents=True, exist_ok=True)
    for path in existing:
        path.unlink()
    used: set[str] = set()
    steps = 0
    for index, (episode, md) in enumerate(zip(dataset.iterate_episodes(), metadata, strict=True)):
        t = len(episode.rewards)
        arrays = {}
        for group, value, rows in ((obs_leaves, episode.observations, t + 1), (action_leaves, episode.actions, t)):
            for leaf in group:
                a = np.asarray(leaf.get(value), dtype=leaf.dtype)
                if a.shape != (rows, *leaf.shape):
                    raise Refused(f"episode {episode.id}: {leaf.name} has shape {a.shape}, not {(rows, *leaf.shape)}")
                arrays[leaf.name] = _storable(a, leaf.name)
        arrays["reward"] = np.asarray(episode.rewards, dtype=np.float64)
        arrays["terminated"] = np.asarray(episode.terminations, dtype=bool)
        arrays["truncated"] = np.asarray(episode.truncations, dtype=bool)
        maps = _info_maps(episode.infos, t)
        flags = [m.get("is_success", False) for m in maps[1:]]
        arrays["is_success"] = np.array([isinstance(f, bool | int | float) and bool(f) for f in flags], dtype=bool)
        arrays["info_json"] = _utf8(json.dumps(maps, allow_nan=False))
        if META_KEY in md:
            text = _text(md[META_KEY])
            meta = json.loads(text)
            if spec is not None:
                meta["spec_sha256"] = spec
                text = json.dumps(meta)
        else:
            meta = _derived_meta(dataset, index, md, maps, arrays, derived_spec)
            text = json.dumps(meta)
        arrays["meta_json"] = _utf8(text)
        path = dest / _file_name(meta, index, used)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)  # uncompressed, as the recorder writes
        os.replace(tmp, path)
        steps += t
    return f"imported {len(metadata)} episodes ({steps} steps) of {dataset_id} from {where} to {dest}"


def _utf8(text: str) -> np.ndarray:
    return np.frombuffer(text.encode("utf-8"), dtype=np.uint8).copy()


# --- command line -----------------------------------------------------------------------------------------


def _spec_hash(text: str) -> str:
    if not re.fullmatch(r"[0-9a-f]{64}", text):
        raise argparse.ArgumentTypeError("give the 64 lowercase hex digits of an env spec's SHA-256")
    return text


def parser() -> argparse.ArgumentParser:
    top = Parser(prog="envserver", description="Convert `serve --record` recordings to and from Minari datasets.")
    sub = top.add_subparsers(dest="command", required=True)
    root_help = "where Minari keeps its datasets (default: $MINARI_DATASETS_PATH, else ~/.minari/datasets)"

    e = sub.add_parser(
        "export",
        help="recordings to a Minari dataset",
        description="Write the episodes `serve --record DIR` recorded as a Minari dataset (spaces inferred from "
        "the arrays: exact shapes, dtypes and action bounds; observation bounds from the dtype).",
    )
    e.add_argument("dir", metavar="DIR", help="a directory of recordings, one .npz per episode (`serve --record DIR`)")
    e.add_argument(
        "--minari",
        required=True,
        metavar="DATASET_ID",
        help="id of the dataset to create, [NAMESPACE/]NAME-vVERSION, like rlenv/mock-v0",
    )
    e.add_argument("--minari-root", metavar="PATH", help=root_help)
    e.add_argument("--force", action="store_true", help="replace a dataset that already has this id")

    i = sub.add_parser(
        "import",
        help="a Minari dataset to recordings",
        description="Write every episode of a Minari dataset as a recording (.npz), as `serve --record` would, "
        "for `agent pretrain --demos DIR` and `agent train --demos DIR`.",
    )
    i.add_argument("dataset_id", metavar="DATASET_ID", help="id of a local Minari dataset, like rlenv/mock-v0")
    i.add_argument("--out", required=True, metavar="DIR", help="directory to write the recordings to (created)")
    i.add_argument("--minari-root", metavar="PATH", help=root_help)
    i.add_argument("--force", action="store_true", help="delete the .npz files already in DIR first")
    i.add_argument(
        "--spec-sha256",
        type=_spec_hash,
        metavar="HEX",
        help="env spec hash for every meta_json (the env you will train on: RemoteEnv(KEY).spec_sha256), so "
        "`agent train --embedding` accepts nets pretrained on these; default: the recordings' own for a "
        "dataset `export` wrote, else a hash of the dataset's id and spaces",
    )
    return top


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    try:
        if args.command == "export":
            done = export(args.dir, args.minari, args.minari_root, args.force)
        else:
            done = import_(args.dataset_id, args.out, args.minari_root, args.force, args.spec_sha256)
    except (Refused, OSError) as exc:
        print(f"envserver {args.command}: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    print(done)
    return 0
