"""Typed loading of graspd's TOML configuration.

The shipped `graspd.toml` is the one source of truth for every default: the dataclasses in
`config.schema` declare types and ranges but no default values, so a user's file only names what
it changes and is merged over the shipped one. Every problem is reported with the key's dotted
path and the reason, e.g. ``planning.scoring.alpha: must be >= 0, got -1.0``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from config.paths import DEFAULT_CONFIG, PACKAGE_DIR

# Environment variables for the few settings people change often, each naming one dotted key.
ENV_OVERRIDES: Mapping[str, str] = {
    "GRASPD_HAND_SIDE": "hand.side",
    "GRASPD_CAMERA_MOUNT": "camera.mount",
    "GRASPD_ZENOH_ENDPOINT": "zenoh.listen",
    "GRASPD_CAN_INTERFACE": "can.interface",
    "GRASPD_CAN_CHANNEL": "can.channel",
}


class ConfigError(ValueError):
    """A configuration problem; `key` is the dotted path, `reason` what is wrong with it."""

    def __init__(self, key: str, reason: str, source: str | None = None) -> None:
        self.key = key
        self.reason = reason
        self.source = source
        where = f" (in {source})" if source else ""
        super().__init__(f"{key}: {reason}{where}")


def bounds(
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    doc: str = "",
) -> dict[str, Any]:
    """Field metadata for a numeric range (applies to every element of a tuple)."""
    return {"ge": ge, "gt": gt, "le": le, "lt": lt, "doc": doc}


def _check_range(key: str, value: float, meta: Mapping[str, Any]) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(key, f"must be a finite number, got {value}")
    for name, ok, text in (
        ("ge", lambda v, b: v >= b, ">="),
        ("gt", lambda v, b: v > b, ">"),
        ("le", lambda v, b: v <= b, "<="),
        ("lt", lambda v, b: v < b, "<"),
    ):
        limit = meta.get(name)
        if limit is not None and not ok(value, limit):
            raise ConfigError(key, f"must be {text} {limit}, got {value}")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(
    key: str, value: Any, tp: Any, meta: Mapping[str, Any], dirs: Mapping[str, Path]
) -> Any:
    origin = get_origin(tp)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            shown = ", ".join(repr(c) for c in choices)
            raise ConfigError(key, f"must be one of {shown}, got {value!r}")
        return value
    if origin in (types.UnionType, typing.Union):
        options = [a for a in get_args(tp) if a is not type(None)]
        if value is None or (isinstance(value, str) and value == "" and type(None) in get_args(tp)):
            return None
        return _convert(key, value, options[0], meta, dirs)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"must be an integer, got {value!r}")
        _check_range(key, value, meta)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(key, f"must be a number, got {value!r}")
        value = float(value)
        _check_range(key, value, meta)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"must be a string, got {value!r}")
        if not value:
            raise ConfigError(key, "must not be empty")
        return value
    if tp is Path:
        if not isinstance(value, str) or not value:
            raise ConfigError(key, f"must be a file path string, got {value!r}")
        path = Path(value).expanduser()
        return path if path.is_absolute() else (dirs.get(key, PACKAGE_DIR) / path).resolve()
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(key, f"must be an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            elem_types = [args[0]] * len(value)
        else:
            if len(value) != len(args):
                raise ConfigError(key, f"must have {len(args)} elements, got {len(value)}")
            elem_types = list(args)
        return tuple(
            _convert(f"{key}[{i}]", v, t, meta, dirs)
            for i, (v, t) in enumerate(zip(value, elem_types, strict=True))
        )
    if origin is dict:
        _, val_tp = get_args(tp)
        if not isinstance(value, Mapping):
            raise ConfigError(key, f"must be a table, got {value!r}")
        return {k: _convert(f"{key}.{k}", v, val_tp, meta, dirs) for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        return build(tp, value, key, dirs)
    raise TypeError(f"{key}: unsupported settings type {_type_name(tp)}")


def build(cls: type, data: Any, key: str = "", dirs: Mapping[str, Path] | None = None) -> Any:
    """Validate a mapping into the frozen dataclass `cls`; raise ConfigError naming the key.

    `dirs` maps a dotted key to the directory its relative paths are resolved against (the
    directory of the file that set it); keys not in it resolve against the config package.
    """
    dirs = {} if dirs is None else dirs
    if not isinstance(data, Mapping):
        raise ConfigError(key or "<root>", f"must be a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    prefix = f"{key}." if key else ""
    unknown = sorted(set(data) - set(fields))
    if unknown:
        known = ", ".join(sorted(fields))
        raise ConfigError(prefix + unknown[0], f"unknown key (known here: {known})")
    values = {}
    for name, field in fields.items():
        if name not in data:
            if field.default is not dataclasses.MISSING:
                continue
            raise ConfigError(prefix + name, "missing")
        values[name] = _convert(prefix + name, data[name], hints[name], field.metadata, dirs)
    obj = cls(**values)
    check = getattr(obj, "check", None)
    if check is not None:
        for sub, reason in check():
            raise ConfigError(prefix + sub, reason)
    return obj


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge `over` onto `base` (tables merge, everything else replaces)."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def _parse_value(text: str) -> Any:
    """Parse an override value as TOML (numbers, booleans, arrays); bare words are strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _set_dotted(tree: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    if not all(parts):
        raise ConfigError(dotted, "is not a dotted key like section.name")
    node = tree
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(dotted, f"{part} is not a table")
    node[parts[-1]] = value


def read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError("<file>", f"no such config file: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("<file>", f"not valid TOML: {exc}", str(path)) from None


def _leaf_keys(tree: Mapping[str, Any], prefix: str = "") -> Iterable[str]:
    for k, v in tree.items():
        if isinstance(v, Mapping):
            yield from _leaf_keys(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}"


@dataclasses.dataclass(frozen=True)
class RawConfig:
    """The merged settings tree and, per dotted key, the directory of the file that set it."""

    tree: dict[str, Any]
    dirs: dict[str, Path]
    source: str


def load_raw(
    path: Path | str | None = None,
    overrides: Iterable[str] = (),
    env: Mapping[str, str] | None = None,
) -> RawConfig:
    """Shipped defaults, then the file at `path`, then environment variables, then `overrides`."""
    tree = read_toml(DEFAULT_CONFIG)
    dirs: dict[str, Path] = {}
    source = str(DEFAULT_CONFIG)
    if path is not None:
        path = Path(path)
        user = read_toml(path)
        tree = merge(tree, user)
        dirs.update(dict.fromkeys(_leaf_keys(user), path.parent.resolve()))
        source = f"{DEFAULT_CONFIG} + {path}"
    env = os.environ if env is None else env
    cwd = Path.cwd()
    for var, dotted in ENV_OVERRIDES.items():
        if env.get(var):
            _set_dotted(tree, dotted, _parse_value(env[var]))
            dirs[dotted] = cwd
    for item in overrides:
        dotted, sep, text = item.partition("=")
        if not sep:
            raise ConfigError(item, "override must look like section.key=value")
        dotted = dotted.strip()
        _set_dotted(tree, dotted, _parse_value(text.strip()))
        dirs[dotted] = cwd
    return RawConfig(tree, dirs, source)
