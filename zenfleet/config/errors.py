"""The one exception a bad configuration or argument raises (it names the key), and the range rules behind it."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

MAX_WAIT_S = 86400.0  # any timeout or pause: a day is a typo already, and threading refuses ~300 years
MAX_SEED = 2**63 - 1  # seeds are written back to TOML, whose integers are 64-bit


class ConfigError(ValueError):
    """A configuration value is missing, unknown, mistyped or out of range; `key` is its dotted path (or the
    command-line flag, `--name`, that gave it)."""

    def __init__(self, key: str, message: str):
        self.key = key
        self.message = message
        where = f"{key}:" if key.startswith("-") else f"config error at '{key}':"
        super().__init__(f"{where} {message}")

    def under(self, prefix: str) -> ConfigError:
        """The same error with its key placed under `prefix` (a parent table)."""
        if not prefix:
            return self
        return ConfigError(f"{prefix}.{self.key}" if self.key else prefix, self.message)


@dataclass(frozen=True)
class Range:
    """A finite number (or an integer) between bounds, each inclusive unless open; `what` names the kind."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    what: str = ""

    def describe(self) -> str:
        what = self.what or ("an integer" if self.integer else "a finite number")
        bounds = self.bounds()
        return f"{what} {bounds}" if bounds else what

    def bounds(self) -> str:
        """The bounds alone: "in [0, 1)", ">= 0", or "" when there are none."""
        if self.lo is not None and self.hi is not None:
            return (f"in {'(' if self.lo_open else '['}{_fmt(self.lo)}, "
                    f"{_fmt(self.hi)}{')' if self.hi_open else ']'}")
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {_fmt(self.lo)}"
        if self.hi is not None:
            return f"{'<' if self.hi_open else '<='} {_fmt(self.hi)}"
        return ""

    def problem(self, value: object) -> str | None:
        """None if `value` obeys the rule, else what is wrong with it."""
        if self.integer:
            ok = isinstance(value, int) and not isinstance(value, bool)
        else:
            ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        if ok and self.lo is not None:
            ok = value > self.lo if self.lo_open else value >= self.lo
        if ok and self.hi is not None:
            ok = value < self.hi if self.hi_open else value <= self.hi
        return None if ok else f"must be {self.describe()} (got {value!r})"

    def check(self, value: object, key: str) -> None:
        problem = self.problem(value)
        if problem is not None:
            raise ConfigError(key, problem)

    def flag(self) -> Callable[[str], float | int]:
        """An argparse `type=` that reads a flag's text and holds it to this rule (argparse names the flag)."""

        def convert(text: str) -> float | int:
            try:
                value = int(text) if self.integer else float(text)
            except ValueError:
                raise argparse.ArgumentTypeError(f"must be {self.describe()} (got {text!r})") from None
            problem = self.problem(value)
            if problem is not None:
                raise argparse.ArgumentTypeError(problem)
            return value

        convert.__name__ = "number"  # argparse's fallback message names the converter
        return convert


def _fmt(x: float) -> str:
    return str(x) if isinstance(x, int) or not float(x).is_integer() else str(int(x))


PROBABILITY = Range(0.0, 1.0, what="a probability")
FRACTION = Range(0.0, 1.0, hi_open=True)  # a share of something that must leave some of it
POSITIVE = Range(0.0, lo_open=True)
NON_NEGATIVE = Range(0.0)
WAIT_S = Range(0.0, MAX_WAIT_S, lo_open=True)
SEED = Range(0, MAX_SEED, integer=True)
# Fault parameters, the same in a config file and in a live command (zenfleet.fault_injection.state).
BURST_LENGTH = Range(1.0, 1e6, what="a burst length in messages")
DELAY = Range(0.0, 10_000.0, what="a delay in ticks (lockstep) or ms (real time)")


def require(ok: bool, key: str, message: str) -> None:
    """Raise a ConfigError naming `key` (relative to the table being checked) unless `ok`."""
    if not ok:
        raise ConfigError(key, message)


def require_probability(value: float, key: str) -> None:
    PROBABILITY.check(value, key)


def require_positive(value: float, key: str, hi: float | None = None) -> None:
    Range(0.0, hi, lo_open=True).check(value, key)


def require_non_negative(value: float, key: str, hi: float | None = None) -> None:
    Range(0.0, hi).check(value, key)


def require_int(value: int, key: str, lo: int | None = None, hi: int | None = None) -> None:
    Range(lo, hi, integer=True).check(value, key)


@contextmanager
def flags_named(flags: dict[str, str]) -> Iterator[None]:
    """Report a ConfigError at a key a command-line flag set (dotted key -> flag) under the flag's name."""
    try:
        yield
    except ConfigError as exc:
        if exc.key in flags:
            raise ConfigError(f"{flags[exc.key]} ({exc.key})", exc.message) from None
        raise
