"""The README's configuration reference covers every key of the schema (docs cannot silently drift)."""

from __future__ import annotations

import dataclasses
import re
import typing
from pathlib import Path

from zenfleet.config import Config

README = Path(__file__).resolve().parents[1] / "README.md"


def schema_keys(cls=Config, prefix: str = "") -> set[str]:
    keys = set()
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint, key = hints[f.name], f"{prefix}{f.name}"
        if dataclasses.is_dataclass(hint):
            keys |= schema_keys(hint, key + ".")
        elif typing.get_origin(hint) is tuple and dataclasses.is_dataclass(typing.get_args(hint)[0]):
            keys |= schema_keys(typing.get_args(hint)[0], key + "[].")
        else:
            keys.add(key)
    return keys


def documented_keys() -> set[str]:
    """Keys in the reference table: a row's first `key`, and `.sibling` shorthands after it."""
    keys = set()
    for line in README.read_text().splitlines():
        if not line.startswith("| `"):
            continue
        first_cell = line.split("|")[1]
        tokens = re.findall(r"`([^`]+)`", first_cell)
        head = tokens[0]
        keys.add(head)
        parent = head.rsplit(".", 1)[0]
        keys |= {parent + t for t in tokens[1:] if t.startswith(".")}
    return keys


def test_every_config_key_is_documented():
    missing = schema_keys() - documented_keys()
    assert not missing, f"README configuration table lacks: {sorted(missing)}"


def test_readme_names_the_two_commands():
    text = README.read_text()
    assert "make demo" in text and "make test" in text
