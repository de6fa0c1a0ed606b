"""The range rules (finite numbers and integers in range) and that every numeric config key is held to one."""

from __future__ import annotations

import argparse
import dataclasses
import math

import pytest

from zenfleet.config import Config, ConfigError, load_config
from zenfleet.config.errors import PROBABILITY, Range, flags_named


@pytest.mark.parametrize("rule,good,bad", [
    (Range(0.0, 1.0), [0, 0.5, 1.0], [-1e-9, 1.0000001, math.nan, math.inf, -math.inf, True, "0.5", None]),
    (Range(0.0, lo_open=True), [1e-300, 5, 1e300], [0.0, -1.0, math.nan, math.inf]),
    (Range(0.0, 1.0, hi_open=True), [0.0, 0.999], [1.0, math.nan]),
    (Range(1, 10, integer=True), [1, 10], [0, 11, 2.0, True, math.nan]),
    (Range(), [-1e300, 0, 1e300], [math.nan, math.inf, -math.inf]),
])
def test_a_range_admits_finite_numbers_within_its_bounds_only(rule, good, bad):
    assert all(rule.problem(v) is None for v in good)
    for v in bad:
        assert rule.problem(v) == f"must be {rule.describe()} (got {v!r})"


def test_descriptions_say_the_bounds():
    assert Range(0.0, 1.0).describe() == "a finite number in [0, 1]"
    assert Range(0.0, 86400.0, lo_open=True).describe() == "a finite number in (0, 86400]"
    assert Range(0.0, 1.0, hi_open=True).describe() == "a finite number in [0, 1)"
    assert Range(0.0, lo_open=True).describe() == "a finite number > 0"
    assert Range(hi=2.5).describe() == "a finite number <= 2.5"
    assert Range(1, 1000, integer=True).describe() == "an integer in [1, 1000]"
    assert PROBABILITY.describe() == "a probability in [0, 1]"


def test_check_names_the_key():
    with pytest.raises(ConfigError) as info:
        PROBABILITY.check(math.nan, "faults.packet_loss")
    assert info.value.key == "faults.packet_loss" and "(got nan)" in str(info.value)


def test_a_flag_type_holds_the_text_to_the_rule():
    parse = Range(0.0, 10.0, lo_open=True).flag()
    assert parse("2.5") == 2.5 and Range(1, 3, integer=True).flag()("3") == 3
    for text in ("nan", "inf", "-1", "0", "11", "abc", "1e999"):
        with pytest.raises(argparse.ArgumentTypeError, match=r"must be a finite number in \(0, 10\]"):
            parse(text)
    with pytest.raises(argparse.ArgumentTypeError, match="an integer"):
        Range(1, 3, integer=True).flag()("2.0")


def test_a_flag_is_reported_under_its_name():
    with pytest.raises(ConfigError) as info, flags_named({"fleet.rtf": "--rtf"}):
        load_config(None, ["fleet.rtf=inf"])
    assert info.value.key == "--rtf (fleet.rtf)" and str(info.value).startswith("--rtf (fleet.rtf): must be")
    with pytest.raises(ConfigError) as info, flags_named({"fleet.rtf": "--rtf"}):
        load_config(None, ["fleet.mode=fast"])  # another key: left as it is
    assert info.value.key == "fleet.mode"


def _numeric_keys(obj, prefix: str = ""):
    """(dotted key, int or float) of every numeric leaf of a config, first element of arrays included."""
    for f in dataclasses.fields(obj):
        value, key = getattr(obj, f.name), f"{prefix}{f.name}"
        items = [(key, value)] if not isinstance(value, tuple) else [(f"{key}.0", value[0])] if value else []
        for k, v in items:
            if dataclasses.is_dataclass(v):
                yield from _numeric_keys(v, f"{k}.")
            elif isinstance(v, int | float) and not isinstance(v, bool):
                yield k, type(v)


NUMERIC = sorted(_numeric_keys(Config()))


def test_the_sweep_below_sees_every_table():
    tables = {k.split(".")[0] for k, _ in NUMERIC}
    assert tables == {"seed", "world", "topology", "comm", "mapping", "policy", "score", "fleet", "faults", "viz",
                      "train"}
    assert len(NUMERIC) > 120


@pytest.mark.parametrize("key,kind", NUMERIC, ids=[k for k, _ in NUMERIC])
def test_every_numeric_key_refuses_non_finite_and_absurd_values(key, kind):
    values = ["nan", "inf", "-inf", "1e30", "-1e30"] if kind is float else [str(2**63), str(-(2**63)), "nan"]
    for value in values:
        with pytest.raises(ConfigError) as info:
            load_config(None, [f"{key}={value}"])
        # The key itself, or the table whose rule it breaks (a rectangle outside the arena: world.start_zone).
        assert key == info.value.key or key.startswith(info.value.key + "."), (value, info.value)
