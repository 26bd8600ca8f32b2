"""How a config tree is read and changed: as plain data, by nested overrides checked against each
setting's declared type, by the iteration scaling of schedules, and from a command line's KEY=VALUE."""

from __future__ import annotations

import json
import numbers
from dataclasses import asdict, field, fields, is_dataclass, replace


def as_dict(cfg) -> dict:
    """A config dataclass (possibly nested) as plain data, for metrics.json and checkpoints."""
    return asdict(cfg)


def override(cfg, changes: dict, where: str = ""):
    """Apply a nested mapping of overrides to a (nested, frozen) config dataclass.

    Unknown keys raise ValueError naming the key, so that a typo in a preset cannot pass silently;
    each value is checked against its setting's declared type (``typed_value``), so that a bad
    ``--set`` value fails before any work. ``where`` is the dotted prefix used in the messages.
    """
    known = {f.name: f for f in fields(cfg)}
    updates = {}
    for key, value in changes.items():
        if key not in known:
            raise ValueError(f"{type(cfg).__name__} has no setting {key!r} (known: {', '.join(sorted(known))})")
        current = getattr(cfg, key)
        if is_dataclass(current):
            if not isinstance(value, dict):
                raise ValueError(f"setting {where}{key} is a group of settings, not a value (got {value!r})")
            updates[key] = override(current, value, f"{where}{key}.")
        else:
            updates[key] = typed_value(f"{where}{key}", known[key].type, value)
    return replace(cfg, **updates)


_SCALAR_TYPES = {"bool": bool, "int": int, "float": float, "str": str, "tuple": tuple}


def _as_tuple(value):
    return tuple(_as_tuple(v) if isinstance(v, (list, tuple)) else v for v in value)


def typed_value(name: str, annotation: str, value):
    """``value`` for the setting ``name`` declared as ``annotation`` ("float", "tuple | None", ...):
    an int is accepted for a float (as float), a list for a tuple (as a tuple, nested lists too);
    booleans only from true/false, integers only from integers. Anything else raises ValueError
    naming the setting, the value and the type wanted."""
    options = [part.strip() for part in str(annotation).split("|")]
    if value is None and "None" in options:
        return None
    wanted = [_SCALAR_TYPES[o] for o in options if o in _SCALAR_TYPES]
    if not wanted:  # a type this check does not know: left to the code that uses it
        return value
    kind = wanted[0]
    if kind is bool and isinstance(value, bool):
        return value
    if kind is int and isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return int(value)
    if kind is float and isinstance(value, numbers.Real) and not isinstance(value, bool):
        return float(value)
    if kind is str and isinstance(value, str):
        return value
    if kind is tuple and isinstance(value, (list, tuple)):
        return _as_tuple(value)
    hint = {bool: "true or false", int: "an integer", float: "a number", str: "a string",
            tuple: "a list such as [1, 2]"}[kind]
    raise ValueError(f"setting {name} = {value!r}: expected {hint} ({annotation})")


# An iteration-valued setting (a start iteration, a window end, an interval, a decay length) is
# declared with iteration_valued(...); scale_iterations rescales every such setting of a nested config,
# so that a shorter run keeps every schedule. Per-iteration rates (the opacity decay) are not rescaled
# (the reduced presets' policy for short runs is SHORT_RUN, near PRESETS).


def iteration_valued(default: int):
    """A setting counted in training iterations: scaled by the iteration ratio."""
    return field(default=default, metadata={"scale": "iterations"})


def scale_iterations(cfg, new_iterations: int, old_iterations: int | None = None):
    """``cfg`` (a nested config holding ``iterations`` unless ``old_iterations`` is given) with every
    iteration-valued setting multiplied by new/old (rounded; intervals stay >= 1). Per-iteration
    rates (the opacity decay factor) and learning rates are kept as they are: what a short run
    changes beyond that is SHORT_RUN's policy, applied by the presets."""
    old = cfg.iterations if old_iterations is None else old_iterations
    if new_iterations <= 0 or old <= 0:
        raise ValueError(f"iteration counts must be positive, got {old} -> {new_iterations}")
    ratio = new_iterations / old
    updates = {}
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        kind = f.metadata.get("scale")
        if is_dataclass(value):
            updates[f.name] = scale_iterations(value, new_iterations, old)
        elif kind == "iterations":
            scaled = int(round(value * ratio))
            updates[f.name] = max(scaled, 1) if value > 0 else scaled
    return replace(cfg, **updates)


def parse_setting(text: str) -> tuple:
    """A command line's "KEY=VALUE" -> (KEY, VALUE), the value read as JSON when it is JSON
    (numbers, [616, 1064], true), else kept as a string ("+x-y-z")."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise ValueError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def dotted_overrides(settings, into: dict | None = None) -> dict:
    """(KEY, VALUE) pairs with dotted keys ("confidence.tau", 0.7), as tools/run_scene.py --set
    parses them, as a nested mapping for ``resolve``, merged into ``into``. ``resolve`` rejects an
    unknown key with its name."""
    out = {} if into is None else into
    for key, value in settings:
        *groups, leaf = key.split(".")
        node = out
        for group in groups:
            node = node.setdefault(group, {})
            if not isinstance(node, dict):
                raise ValueError(f"setting {key!r}: {group!r} is a value, not a group of settings")
        node[leaf] = value
    return out
