"""Config I/O: TOML presets, dotted `--set` overrides, type-checked construction and a TOML writer."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any

from zenfleet.config.errors import ConfigError
from zenfleet.config.schema import Config
from zenfleet.config.setting import check_settings

T = typing.TypeVar("T")


def load_config(path: str | Path | None = None, overrides: typing.Sequence[str] = ()) -> Config:
    """Defaults, then the TOML file at `path` (if any), then `key=value` overrides; validated."""
    data = config_to_dict(Config())
    if path is not None:
        data = merge_tables(data, read_toml(path))
    for override in overrides:
        data = apply_override(data, override)
    return config_from_dict(data)


def read_toml(path: str | Path, what: str = "config") -> dict[str, Any]:
    """A TOML file's tables; ConfigError('<file>') if it is missing or not TOML."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError("<file>", f"{what} file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("<file>", f"{path} is not valid TOML: {exc}") from None


def save_config(cfg: Config, path: str | Path) -> None:
    Path(path).write_text(dumps_toml(config_to_dict(cfg)))


def config_from_dict(data: dict[str, Any], cls: type[T] = Config) -> T:  # type: ignore[assignment]
    """Build and validate a config dataclass from plain data; errors name the dotted key."""
    return _build(cls, data, "")


def config_to_dict(obj: Any) -> Any:
    """Plain TOML-ready data (dicts, lists, scalars) from a config dataclass."""
    if dataclasses.is_dataclass(obj):
        return {f.name: config_to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [config_to_dict(x) for x in obj]
    return obj


def merge_tables(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """`top` over `base`: tables merge key by key, anything else (arrays of tables too) replaces."""
    out = copy.deepcopy(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def apply_override(data: dict[str, Any], override: str) -> dict[str, Any]:
    """Apply one `dotted.key=value` override; the value is read as TOML (bare words become strings)."""
    key, sep, raw = override.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(key or override, f"override {override!r} is not of the form key=value")
    value = parse_value(raw.strip())
    out = copy.deepcopy(data)
    node: Any = out
    parts = key.split(".")
    for depth, part in enumerate(parts):
        here = ".".join(parts[: depth + 1])
        last = depth == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ConfigError(here, f"index {part!r} is not one of 0..{len(node) - 1}")
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
        elif isinstance(node, dict):
            if last:
                node[part] = value
            else:
                node = node.setdefault(part, {})
        else:
            raise ConfigError(".".join(parts[:depth]), "is a value, not a table: cannot set a key inside it")
    return out


def parse_value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def dumps_toml(data: dict[str, Any]) -> str:
    """A TOML document for nested dicts/lists of scalars; `tomllib` reads it back to the same data."""
    lines: list[str] = []
    _dump_table(data, [], lines)
    return "\n".join(lines).strip() + "\n"


def _dump_table(table: dict[str, Any], path: list[str], lines: list[str], header: str | None = None) -> None:
    if header is not None:
        lines.append("")
        lines.append(header)
    subtables, arrays = [], []
    for key, value in table.items():
        if isinstance(value, dict):
            subtables.append((key, value))
        elif isinstance(value, list) and value and all(isinstance(x, dict) for x in value):
            arrays.append((key, value))
        else:
            lines.append(f"{_key(key)} = {toml_value(value)}")
    for key, value in subtables:
        dotted = ".".join(_key(k) for k in [*path, key])
        _dump_table(value, [*path, key], lines, f"[{dotted}]")
    for key, items in arrays:
        dotted = ".".join(_key(k) for k in [*path, key])
        for item in items:
            _dump_table(item, [*path, key], lines, f"[[{dotted}]]")


def _key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() else json.dumps(key)


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot write non-finite float {value} to TOML")
        text = repr(value)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(x) for x in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


# --- type-checked construction -------------------------------------------------------------------------


def _build(cls: type[T], data: Any, path: str) -> T:
    if not isinstance(data, dict):
        raise ConfigError(path or "<root>", f"expected a table, got {_describe(data)}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(_join(path, unknown[0]), f"unknown key (known keys: {', '.join(fields)})")
    kwargs = {}
    for name, f in fields.items():
        key = _join(path, name)
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], key)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(key, "required key is missing")
    obj = cls(**kwargs)
    try:
        check_settings(obj)  # each key's own range, then the rules between keys
        validate = getattr(obj, "validate", None)
        if validate is not None:
            validate()
    except ConfigError as exc:
        raise exc.under(path) from None
    return obj


def _convert(hint: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, key)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ConfigError(key, f"expected an array, got {_describe(value)}")
        item_hint = args[0]
        return tuple(_convert(item_hint, x, f"{key}.{i}") for i, x in enumerate(value))
    if origin is typing.Literal:
        choices = typing.get_args(hint)
        if value not in choices:
            raise ConfigError(key, f"must be one of {list(choices)} (got {value!r})")
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(inner, value, key)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected true or false, got {_describe(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"expected an integer, got {_describe(value)}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(key, f"expected a number, got {_describe(value)}")
        if not math.isfinite(value):
            raise ConfigError(key, f"must be a finite number (got {value})")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string, got {_describe(value)}")
        return value
    raise TypeError(f"config schema uses an unsupported type {hint!r} at {key}")


def _describe(value: Any) -> str:
    kind = {dict: "a table", list: "an array", str: "a string", bool: "a boolean"}.get(type(value))
    return f"{kind or type(value).__name__} {value!r}" if not isinstance(value, dict) else "a table"


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name
