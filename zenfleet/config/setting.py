"""One configuration setting: its default, what it means, its unit and the range rule its value obeys."""

from __future__ import annotations

import dataclasses
from typing import Any

from zenfleet.config.errors import Range

# Units are in the key names (`ctrl_dt_s`, `energy_per_message_j`): the longest matching suffix names the unit.
UNIT_SUFFIXES = {
    "_nm_per_radps": "N m/(rad/s)",
    "_n_per_mps": "N/(m/s)",
    "_m_per_sqrt_m": "m/sqrt(m)",
    "_radps": "rad/s",
    "_mps2": "m/s^2",
    "_mps": "m/s",
    "_rad": "rad",
    "_deg": "deg",
    "_kg": "kg",
    "_ms": "ms",
    "_nm": "N m",
    "_j": "J",
    "_n": "N",
    "_m": "m",
    "_s": "s",
    "_bytes": "bytes",
    "_ticks": "control steps",
}


def setting(default: Any = dataclasses.MISSING, doc: str = "", *, rule: Range | None = None, unit: str | None = None,
            bound: str = "", factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field that knows what it means. `rule` is checked on every loaded value (each item of an
    array); `bound` describes, for the reference, a rule that depends on other keys (checked in `validate`);
    `unit` overrides the one the name's suffix gives."""
    metadata = {"doc": doc, "rule": rule, "unit": unit, "bound": bound}
    if factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def check_settings(obj: object) -> None:
    """Every field of a config dataclass obeys its rule; the ConfigError names the field (and the item)."""
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        rule = f.metadata.get("rule")
        if rule is None:
            continue
        value = getattr(obj, f.name)
        if isinstance(value, tuple):
            for i, item in enumerate(value):
                rule.check(item, f"{f.name}.{i}")
        else:
            rule.check(value, f.name)


def unit_of(f: dataclasses.Field) -> str:
    """The unit of a setting: its own, else the one its name ends in, else none."""
    if f.metadata.get("unit") is not None:
        return f.metadata["unit"]
    for suffix in sorted(UNIT_SUFFIXES, key=len, reverse=True):
        if f.name.endswith(suffix):
            return UNIT_SUFFIXES[suffix]
    return ""
