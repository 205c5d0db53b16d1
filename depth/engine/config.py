"""Frozen dataclass configs: defaults in code, a YAML file over them, command-line overrides last.

    conf = resolve_config(TrainConfig, yaml_path, {"epochs": 3, "optim.lr": 1e-4})
    save_config(conf, run_dir / "config.yaml")

Unknown keys are errors (a typo must not be silently ignored). Nested dataclasses are addressed with
dots in overrides. Light module: no torch import, so the CLI can use it before `--help`.
"""
from __future__ import annotations

import dataclasses
import os
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from advo.depth.engine.atomic import atomic_write_text
from advo.depth.errors import InputError

C = TypeVar("C")


def to_dict(conf: Any) -> dict:
    """A plain, YAML-safe dict of a (nested) dataclass config; tuples become lists, paths strings."""

    def plain(value):
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        if isinstance(value, dict):
            return {str(k): plain(v) for k, v in value.items()}
        if isinstance(value, os.PathLike):
            return str(value)
        return value

    return plain(conf)


def config_differences(old: dict, new: dict, may_change: tuple[str, ...] = ()) -> list[str]:
    """Dotted keys whose values differ between two `to_dict` configs, except those in ``may_change``
    (a key there also covers everything under it): what a resume compares."""
    def flat(d: dict, prefix: str = "") -> dict:
        out = {}
        for key, value in d.items():
            out.update(flat(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}": value})
        return out

    a, b = flat(old), flat(new)
    allowed = tuple(may_change)
    return sorted(k for k in set(a) | set(b)
                  if a.get(k) != b.get(k) and not any(k == m or k.startswith(m + ".") for m in allowed))


def from_dict(cls: type[C], data: dict, source: str = "config") -> C:
    """Build ``cls`` from ``data``; keys not in ``cls`` raise `InputError` naming ``source``."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a mapping for {cls.__name__}, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise InputError(f"{source}: unknown key(s) {', '.join(unknown)} for {cls.__name__} (known: {', '.join(sorted(names))})")
    kwargs = {}
    for key, value in data.items():
        kwargs[key] = _coerce(hints[key], value, f"{source}: {key}")
    return cls(**kwargs)


def _coerce(hint, value, where: str):
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, where)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        return _coerce(args[0], value, where) if len(args) == 1 else value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise InputError(f"{where}: expected a list, got {value!r}")
        args = typing.get_args(hint)
        inner = args[0] if args else Any
        return tuple(_coerce(inner, v, where) for v in value)
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise InputError(f"{where}: expected a list, got {value!r}")
        return list(value)
    if hint is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if hint is float and isinstance(value, str):
        # YAML 1.1 (PyYAML) reads "1e-4" as a string; users write learning rates that way.
        try:
            return float(value)
        except ValueError:
            raise InputError(f"{where}: expected float, got {value!r}") from None
    if hint is int and isinstance(value, float) and value.is_integer():
        return int(value)
    if hint in (int, float, str, bool) and not isinstance(value, hint):
        if hint is str and isinstance(value, (int, float)):
            return str(value)
        raise InputError(f"{where}: expected {hint.__name__}, got {value!r}")
    return value


def load_yaml(path: str | os.PathLike) -> dict:
    """The one reader of config files: a YAML mapping, or a one-line `InputError` naming ``path`` (missing,
    a folder, unreadable, not UTF-8 text, a binary file, not YAML, not a mapping)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: config file not found" + (" (it is a folder)" if path.is_dir() else ""))
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the config file ({exc.strerror or exc})") from None
    if b"\0" in raw:
        raise InputError(f"{path}: a binary file, not a YAML config")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise InputError(f"{path} line {line}: not UTF-8 text (byte 0x{raw[exc.start]:02x}); save the config as UTF-8") from None
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark else ""
        raise InputError(f"{path}{line}: not valid YAML") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: top level must be a mapping")
    return data


def apply_overrides(data: dict, overrides: dict[str, Any]) -> dict:
    """Return a copy of ``data`` with dotted keys (``optim.lr``) set; None values are skipped."""
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    for dotted, value in overrides.items():
        if value is None:
            continue
        node = data
        *parents, leaf = dotted.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return data


def parse_set_overrides(pairs: list[str], flag: str = "--set") -> dict[str, Any]:
    """Command-line ``KEY=VALUE`` items -> {dotted key: YAML-parsed value} for `resolve_config`;
    ``flag`` names the option in the error."""
    out: dict[str, Any] = {}
    for item in pairs:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"{flag} {item!r}: expected KEY=VALUE")
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise InputError(f"{flag} {item!r}: value is not valid YAML") from None
    return out


def resolve_config(cls: type[C], yaml_path: str | os.PathLike | None = None, overrides: dict[str, Any] | None = None) -> C:
    """Defaults of ``cls`` <- YAML file (if given) <- overrides (dotted keys, None = not given)."""
    data = to_dict(cls())
    if yaml_path:
        data = _deep_merge(data, load_yaml(yaml_path), str(yaml_path))
    data = apply_overrides(data, overrides or {})
    return from_dict(cls, data, str(yaml_path or "config"))


def _deep_merge(base: dict, update: dict, source: str) -> dict:
    out = dict(base)
    for key, value in update.items():
        if key not in base:
            raise InputError(f"{source}: unknown key {key!r} (known: {', '.join(sorted(base))})")
        out[key] = _deep_merge(base[key], value, f"{source}: {key}") if isinstance(base[key], dict) and isinstance(value, dict) else value
    return out


def save_config(conf: Any, path: str | os.PathLike) -> Path:
    """Write the resolved config as YAML next to an output (atomically)."""
    return atomic_write_text(path, yaml.safe_dump(to_dict(conf), sort_keys=False))
