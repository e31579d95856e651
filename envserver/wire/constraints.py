"""Constraints (PROTOCOL.md §5) in canonical form.

Envs state their constraints as plain dicts in whatever key order they like; the spec carries
them with the keys in the order §5 lists and every float as a float, so the spec hash does not
depend on how an env's author wrote a dict. Types this module does not know pass through with
their own order (adding a constraint type is a compatible change, §10).
"""

from __future__ import annotations

from envserver.wire import values

_ORDER = {
    "joint_box": ("type", "obs_key", "lower", "upper", "action_integrates"),
    "ee_box": ("type", "obs_key", "chain", "tool", "lower", "upper", "hard_lower", "hard_upper"),
}
_LINK = ("type", "origin_xyz", "origin_rpy", "axis")
_TOOL = ("origin_xyz", "origin_rpy")
_FLOAT_LISTS = {"lower", "upper", "hard_lower", "hard_upper", "origin_xyz", "origin_rpy", "axis"}


def canonical(constraint: dict) -> dict:
    """The canonical wire form of one constraint."""
    keys = _ORDER.get(constraint.get("type"))
    if keys is None:
        return values.to_wire(constraint)
    out = {k: _field(k, constraint.get(k)) for k in keys}
    if constraint["type"] == "ee_box":
        out["chain"] = [{k: _field(k, link.get(k)) for k in _LINK} for link in constraint.get("chain") or []]
        tool = constraint.get("tool") or {}
        out["tool"] = {k: _field(k, tool.get(k)) for k in _TOOL}
    return out


def _field(key: str, value: object) -> object:
    if key in _FLOAT_LISTS and value is not None:
        return [float(x) for x in value]
    if key == "action_integrates":
        return bool(value)
    return values.to_wire(value)
