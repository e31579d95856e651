"""Make the env named on the command line, and describe it as an EnvSpec.

ENV is one of
- `module:Class` (a dotted module, then a callable in it that returns a gymnasium.Env; it gets
  `--env-kwargs`, and a TimeLimit when `--max-episode-steps` is given);
- a Gymnasium id (`Pendulum-v1`, `py_envs/Mock-v0`): when its namespace (`py_envs`) is also an
  importable module, that module is imported first, so a package that registers its ids under its
  own name needs nothing more; then `gymnasium.make(ENV, **kwargs)`, with `max_episode_steps` when
  given. The server knows no env package by name.

What the spec takes from the env, beyond its spaces:
- `metadata["envserver_timeouts"] = {"reset_s": .., "step_s": ..}`: default bounds (command-line
  flags win; without either, reset 30 s and step 10 s);
- `metadata["envserver_constraints"]`: the constraint list of PROTOCOL.md §5;
- `reward_range` of the unwrapped env if it has one, else [-inf, inf].
Metadata keys starting with `envserver_` are the server's and are left out of `spec.metadata`.

An ENV that names nothing raises `EnvNotFound`, and kwargs that do not fit the env's constructor a
`UsageError`, each with what to write instead: Gymnasium >= 1.0 loads no plugins, so ids of other
packages (`dm_control/…` of shimmy, `ALE/…` of ale-py) exist only once their package is imported,
which the `module:EnvId` form does (`shimmy:dm_control/reacher-easy-v0`). `check_name` does the
name part without making anything, for the command line to refuse a typo before it opens Zenoh.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import math

import gymnasium
from gymnasium.envs.registration import find_highest_version, get_env_id, load_env_creator, parse_env_id

from envserver.errors import UsageError
from envserver.wire import protocol

DEFAULT_RESET_S = 30.0
DEFAULT_STEP_S = 10.0

# Id prefixes that packages register on import: the module to name in `module:EnvId`, what to install.
PROVIDERS = {
    "dm_control/": ("shimmy", "shimmy[dm-control]"),
    "bsuite/": ("shimmy", "shimmy[bsuite]"),
    "ALE/": ("ale_py", "ale-py"),
    "MiniGrid-": ("minigrid", "minigrid"),
    "BabyAI-": ("minigrid", "minigrid"),
}
FORMS = "ENV is a registered Gymnasium id (Pendulum-v1, py_envs/Mock-v0), module:EnvId or module:Class"
# gymnasium.make's own keywords: not the env constructor's to accept.
_MAKE_KWARGS = frozenset(inspect.signature(gymnasium.make).parameters) - {"id", "kwargs"}


class EnvNotFound(UsageError, gymnasium.error.Error):
    """ENV names nothing that can be made here; also a gymnasium.error.Error, as gymnasium.make raises."""


def make_env(env: str, kwargs: dict | None = None, max_episode_steps: int | None = None) -> gymnasium.Env:
    kwargs = dict(kwargs or {})
    factory = _factory(env)
    if factory is not None:
        _check_kwargs(factory, kwargs, env)
        made = factory(**kwargs)
        if max_episode_steps is not None:
            made = gymnasium.wrappers.TimeLimit(made, max_episode_steps)
        return made
    spec = _registered(env)
    _check_kwargs(_creator(spec, env), {**spec.kwargs, **kwargs}, env)
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    return gymnasium.make(env, **kwargs)


def check_name(env: str) -> None:
    """Raises EnvNotFound unless ENV names a callable or a registered id; makes nothing."""
    if _factory(env) is None:
        _registered(env)


def _factory(env: str):
    """The callable of a `module:Class` ENV, or None (then ENV is a Gymnasium id, maybe `module:EnvId`)."""
    module_name, sep, attr = env.partition(":")
    if not sep or "/" in module_name:
        return None
    made = getattr(_import(module_name, env, attr), attr, None)
    return made if callable(made) else None


def _import(module_name: str, env: str, env_id: str):
    try:
        return importlib.import_module(module_name)
    except (ValueError, TypeError):  # an empty or relative name, as in `:Env` or `.mod:Env`
        raise EnvNotFound(f"{env}: {module_name!r} is not a module name; {FORMS}") from None
    except ModuleNotFoundError as exc:
        missing = exc.name or module_name
        by_prefix = [p for prefix, (_, p) in PROVIDERS.items() if env_id.startswith(prefix)]
        pip = (by_prefix or [p for m, p in PROVIDERS.values() if m == missing] or [None])[0]
        how = f"pip install '{pip}'" if pip else f"install the package that provides {missing}, or fix the module path"
        raise EnvNotFound(f"{env}: importing {module_name} failed, no module named {missing!r}: {how}") from None


def _import_namespace(env_id: str) -> None:
    """Imports the module an id's namespace names, if there is one: it registers its ids then."""
    namespace = env_id.partition("/")[0] if "/" in env_id else ""
    if namespace.isidentifier() and importlib.util.find_spec(namespace) is not None:
        importlib.import_module(namespace)


def _registered(env: str) -> gymnasium.envs.registration.EnvSpec:
    """The registration of a Gymnasium id ENV (`module:EnvId` imports the module first), as gymnasium.make finds it."""
    module_name, sep, env_id = env.rpartition(":")
    if sep:
        _import(module_name, env, env_id)
    _import_namespace(env_id)
    try:
        try:
            return gymnasium.spec(env_id)
        except gymnasium.error.Error:
            # gymnasium.make takes an id without its version as the newest version; so do we.
            ns, name, version = parse_env_id(env_id)
            latest = find_highest_version(ns, name) if version is None else None
            if latest is None:
                raise
            return gymnasium.spec(get_env_id(ns, name, latest))
    except gymnasium.error.Error as exc:
        raise EnvNotFound(f"{env}: {_missing_hint(env_id, module_name, exc)}") from None


def _missing_hint(env_id: str, module_name: str, exc: Exception) -> str:
    what = str(exc).rstrip(".")
    for prefix, (module, pip) in PROVIDERS.items():
        if env_id.startswith(prefix) and not module_name:
            install = "" if importlib.util.find_spec(module) else f"pip install '{pip}', then "
            return f"{prefix}… ids are registered by {module} when it is imported: {install}name it {module}:{env_id}"
        if env_id.startswith(prefix) and module_name == module:  # registered only with the extra's packages
            return f"{module} registered no {env_id} ({what}); its {prefix}… ids need pip install '{pip}'"
    if module_name and "/" not in module_name:
        what = f"{module_name} has no callable {env_id}, and as a Gymnasium id: {what}"
    return f"{what}. {FORMS} (`python -c 'import gymnasium; gymnasium.pprint_registry()'` lists the ids)"


def _creator(spec: gymnasium.envs.registration.EnvSpec, env: str):
    if callable(spec.entry_point):
        return spec.entry_point
    try:
        return load_env_creator(spec.entry_point)
    except (ModuleNotFoundError, gymnasium.error.DependencyNotInstalled) as exc:
        where = spec.entry_point
        raise EnvNotFound(f"{env} is registered, but its entry point {where} fails to import: {exc}") from None


def _check_kwargs(creator, kwargs: dict, env: str) -> None:
    """Raises UsageError when `kwargs` cannot be passed to `creator`: the TypeError of the call
    itself would come from inside gymnasium.make, on the server's env thread, as a traceback."""
    try:
        signature = inspect.signature(creator)
    except (TypeError, ValueError):
        return  # a callable without a signature (a builtin): its call will say
    try:
        signature.bind(**{k: v for k, v in kwargs.items() if k not in _MAKE_KWARGS})
    except TypeError as exc:
        kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
        takes = ", ".join(p.name for p in signature.parameters.values() if p.kind in kinds) or "no keyword arguments"
        raise UsageError(f"{env}: the env kwargs do not fit its constructor ({exc}); it takes {takes}") from None


def timeouts(env: gymnasium.Env, reset_s: float | None, step_s: float | None) -> protocol.Timeouts:
    defaults = dict(env.metadata.get("envserver_timeouts") or {})
    return protocol.Timeouts(
        reset_s=float(reset_s if reset_s is not None else defaults.get("reset_s", DEFAULT_RESET_S)),
        step_s=float(step_s if step_s is not None else defaults.get("step_s", DEFAULT_STEP_S)),
    )


def build_spec(
    env: gymnasium.Env,
    name: str,
    boot: str,
    clip_actions: bool,
    bounds: protocol.Timeouts,
    max_episode_steps: int | None = None,
) -> protocol.EnvSpec:
    metadata = dict(env.metadata)
    constraints = list(metadata.get("envserver_constraints") or [])
    metadata = {k: v for k, v in metadata.items() if not str(k).startswith("envserver_")}
    reward_range = getattr(env.unwrapped, "reward_range", None) or (-math.inf, math.inf)
    if env.spec is not None and env.spec.max_episode_steps is not None:
        max_episode_steps = env.spec.max_episode_steps
    fps = metadata.get("render_fps")
    return protocol.EnvSpec(
        v=protocol.VERSION,
        boot=boot,
        name=name,
        observation_space=env.observation_space,
        action_space=env.action_space,
        reward_range=[float(reward_range[0]), float(reward_range[1])],
        max_episode_steps=max_episode_steps,
        render_fps=float(fps) if fps is not None else None,
        clip_actions=clip_actions,
        timeouts=bounds,
        metadata=metadata,
        constraints=constraints,
    )
