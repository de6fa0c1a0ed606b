"""The configuration reference (docs/configuration.md), generated from the schema so that it cannot drift."""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Iterator

from zenfleet.config.loader import config_to_dict, dumps_toml, toml_value
from zenfleet.config.schema import Config
from zenfleet.config.setting import unit_of

INTRO = """\
# Configuration reference

Generated from the schema (`zenfleet/config/schema.py`, `zenfleet/config/world.py`) by `zenfleet config
--reference`: do not edit it by hand (a test fails when it is stale). Every key, its type, default, unit,
allowed values and meaning; `configs/default.toml` is the same defaults as a preset.

**Setting keys.** Presets are TOML files (`--config PATH`); `--set key=value` overrides one dotted key, the
value read as TOML (`--set world.n_robots=20`, `--set world.goal_zones.0.colour=purple`: arrays of tables by
index); `zenfleet config [--config PATH] [--set ...]` prints the resolved configuration, or the error. Unknown
keys, wrong types and out-of-range values fail before anything starts, naming the key: `config error at
'world.sim_dt_s': physics step 0.003 s must divide the control step ctrl_dt_s=0.2 s`. Every command checks all
its input before it writes, allocates or starts anything: every number is finite and in its range (NaN and
infinities are refused everywhere: `--set`, presets, grid files, flags, live fault commands), robot id lists
and ranges (`--external 5-9`, fault targets) are checked against N before they are expanded, run ids
(`--run-id`, the last part of `--out`) are checked before any file is written, and a viewer that cannot start
(`--viz spawn` without a display, `--viz connect` to nothing) fails before the run. A user error is one line
naming the flag or key, with exit status 2 and no traceback (`tests/test_bad_input.py` sweeps every
subcommand).

In the tables, *allowed* is the range every value is checked against; rules between keys (such as
`world.sim_dt_s` dividing `world.ctrl_dt_s`) are checked too and named there.
"""


_DEFAULTS = config_to_dict(Config())  # the default configuration as plain data, read by every row


def reference_markdown() -> str:
    """The whole reference page."""
    parts = [INTRO]
    for path, cls, doc in _tables(Config, "", ""):
        parts.append(_section(path, cls, doc))
    return "\n".join(parts).rstrip() + "\n"


def _tables(cls: type, path: str, doc: str) -> Iterator[tuple[str, type, str]]:
    """Every table of the schema, depth first in schema order: (dotted path, its dataclass, its key's doc)."""
    yield path, cls, doc
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        item = _table_of(hints[f.name])
        if item is not None:
            key = f"{path}.{f.name}" if path else f.name
            yield from _tables(item, key + ("[]" if item is not hints[f.name] else ""), f.metadata.get("doc", ""))


def _table_of(hint: typing.Any) -> type | None:
    """The dataclass a field holds, alone or as an array of tables; None for a value."""
    if dataclasses.is_dataclass(hint):
        return hint
    if typing.get_origin(hint) is tuple and dataclasses.is_dataclass(typing.get_args(hint)[0]):
        return typing.get_args(hint)[0]
    return None


def _section(path: str, cls: type, doc: str) -> str:
    title = f"`{path}`" if path else "Top level"
    lines = [f"## {title}", ""]
    intro = " ".join(part for part in (_sentence(doc), _sentence(" ".join((cls.__doc__ or "").split()))) if part)
    if intro and cls is not Config:
        lines += [intro, ""]
    if path.endswith("[]"):
        lines += [f"An array of tables (`[[{path[:-2]}]]` in TOML); an entry's keys:", ""]
    lines += ["| key | type | default | unit | allowed | meaning |", "| --- | --- | --- | --- | --- | --- |"]
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            continue  # a table: its own section
        key = f"{path}.{f.name}" if path else f.name
        lines.append(f"| `{key}` | {_type(hint)} | {_default(key, f, hint)} | {unit_of(f)} | {_allowed(f, hint)} | "
                     f"{_cell(f.metadata.get('doc', ''))} |")
    lines.append("")
    defaults = _array_defaults(path)
    if defaults:
        lines += ["Default:", "", "```toml", defaults.rstrip(), "```", ""]
    return "\n".join(lines)


def _type(hint: typing.Any) -> str:
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return "string"
    if origin is tuple:
        item = typing.get_args(hint)[0]
        if dataclasses.is_dataclass(item):
            return "array of tables"
        return f"array of {_type(item)}s"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type(a) for a in typing.get_args(hint))
    return {int: "integer", float: "number", bool: "boolean", str: "string"}.get(hint, getattr(hint, "__name__", ""))


def _default(key: str, f: dataclasses.Field, hint: typing.Any) -> str:
    """The value in the default configuration; an entry of an array of tables has its own field defaults."""
    if "[]" in key:
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            return "required"
        value = config_to_dict(f.default if f.default is not dataclasses.MISSING else f.default_factory())
    else:
        value = _DEFAULTS
        for part in key.split("."):
            value = value[part]
    if _table_of(hint) is not None:
        return f"{len(value)} entries (below)" if value else "none"
    return f"`{toml_value(value)}`"


def _allowed(f: dataclasses.Field, hint: typing.Any) -> str:
    parts = []
    if typing.get_origin(hint) is typing.Literal:
        parts.append("one of " + ", ".join(f"`{c}`" for c in typing.get_args(hint)))
    rule = f.metadata.get("rule")
    if rule is not None and rule.bounds():
        parts.append(("each " if typing.get_origin(hint) is tuple else "") + rule.bounds())
    if f.metadata.get("bound"):
        parts.append(f.metadata["bound"])
    return _cell("; ".join(parts))


def _array_defaults(path: str) -> str:
    """The TOML of an array of tables' default entries (world.obstacles, world.goal_zones), if any."""
    if not path.endswith("[]"):
        return ""
    node: typing.Any = _DEFAULTS
    keys = path[:-2].split(".")
    for k in keys:
        node = node[k]
    if not node:
        return ""
    nest: dict = {keys[-1]: node}
    for k in reversed(keys[:-1]):
        nest = {k: nest}
    return "\n".join(line for line in dumps_toml(nest).splitlines() if line.startswith("[[") or " = " in line)


def _sentence(text: str) -> str:
    text = text.strip()
    if not text:
        return ""
    text = text[0].upper() + text[1:]
    return text if text.endswith((".", ":")) else text + "."


def _cell(text: str) -> str:
    return text.replace("|", "\\|")
