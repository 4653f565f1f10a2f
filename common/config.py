"""Typed configuration: dataclass defaults, overridden by a YAML/JSON file, then by environment variables.

This is the only place SCOUT reads configuration from the environment. Rules:
- A service's config is a dataclass (with ``__post_init__`` validation); nested sections are dataclasses.
- File: ``load_config(Cls, path=...)`` reads YAML or JSON; unknown keys are an error (typos must not pass silently).
- Environment: ``SCOUT_<FIELD>`` for top-level fields and ``SCOUT_<SECTION>__<FIELD>`` for nested ones
  (``SCOUT_BUS__CONNECT=tcp/10.0.0.2:7447``). Lists are comma-separated; booleans are 1/0/true/false/yes/no.
- ``SCOUT_CONFIG`` names a file when ``path`` is not given.
"""

from __future__ import annotations

import dataclasses
import json
import os
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar, Union, get_args, get_origin

import yaml

ENV_PREFIX = "SCOUT_"
C = TypeVar("C")


class ConfigError(ValueError):
    """A configuration value that cannot be used; the message names the key and the source."""


def _unwrap_optional(tp: Any) -> Any:
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Turn a file or environment value into the field's declared type."""
    tp = _unwrap_optional(tp)
    origin = get_origin(tp)
    if value is None:
        return None
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a section (mapping), got {value!r}")
        return _build(tp, value, where)
    if tp is bool:
        if isinstance(value, bool):
            return value
        text = str(value).strip().lower()
        if text in ("1", "true", "yes", "on"):
            return True
        if text in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{where}: expected a boolean, got {value!r}")
    if tp in (int, float):
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected {tp.__name__}, got a boolean")
        try:
            return tp(value)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: expected {tp.__name__}, got {value!r}") from exc
    if tp is str:
        return str(value)
    if tp is Path:
        return Path(value)
    if origin in (list, tuple):
        (item_tp, *_) = get_args(tp) or (str,)
        items = [s.strip() for s in value.split(",") if s.strip()] if isinstance(value, str) else list(value)
        out = [_coerce(v, item_tp, f"{where}[{i}]") for i, v in enumerate(items)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if isinstance(value, str):
            try:
                value = json.loads(value)
            except json.JSONDecodeError as exc:
                raise ConfigError(f"{where}: expected a JSON object, got {value!r}") from exc
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        _, val_tp = get_args(tp)
        return {str(k): _coerce(v, val_tp, f"{where}.{k}") for k, v in value.items()}
    if origin is typing.Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{where}: {value!r} is not one of {list(get_args(tp))}")
        return value
    return value


def _field_default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _build(cls: type[C], values: Mapping[str, Any], where: str) -> C:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = set(values) - set(fields)
    if unknown:
        raise ConfigError(f"{where or cls.__name__}: unknown keys {sorted(unknown)}; known: {sorted(fields)}")
    values = dict(values)
    for name, value in values.items():
        # A partly given section starts from the parent's default for it (its default_factory may differ from
        # the section class's own defaults), so that file/env/overrides only change what they name.
        default = _field_default(fields[name])
        if isinstance(value, Mapping) and dataclasses.is_dataclass(default) and not isinstance(default, type):
            values[name] = _merge(to_dict(default), value)
    kwargs = {k: _coerce(v, hints[k], f"{where}.{k}" if where else k) for k, v in values.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{where or cls.__name__}: {exc}") from exc


def _env_overrides(cls: type, env: Mapping[str, str], prefix: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = _unwrap_optional(hints[f.name])
        key = prefix + f.name.upper()
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            nested = _env_overrides(tp, env, key + "__")
            if nested:
                out[f.name] = nested
        elif key in env:
            out[f.name] = env[key]
    return out


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(dict(out[k]), v)
        else:
            out[k] = v
    return out


def read_file(path: str | Path) -> dict[str, Any]:
    """Read a YAML or JSON mapping (YAML's safe loader only)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read config file {p}: {exc.strerror}") from exc
    try:
        data = json.loads(text) if p.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"{p}: not valid {'JSON' if p.suffix == '.json' else 'YAML'}: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: top level must be a mapping")
    return data


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain-data form of a config (paths as strings), e.g. to hand it to a child process as JSON."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        if isinstance(v, Path):
            return str(v)
        return v

    return conv(cfg)


def load_config(
    cls: type[C],
    *,
    path: str | Path | None = None,
    env: Mapping[str, str] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> C:
    """Build ``cls`` from defaults < file < environment < ``overrides``; raises ``ConfigError`` on bad values."""
    env = os.environ if env is None else env
    values: dict[str, Any] = {}
    if path is None and env.get(ENV_PREFIX + "CONFIG"):
        path = env[ENV_PREFIX + "CONFIG"]
    if path is not None:
        values = _merge(values, read_file(path))
    values = _merge(values, _env_overrides(cls, env, ENV_PREFIX))
    if overrides:
        values = _merge(values, overrides)
    return _build(cls, values, "")
