"""Robot ids from text ('3', '5-9', '3,7,10-12'), each checked against the fleet's size before any range expands."""

from __future__ import annotations

import re

_ID = re.compile(r"\s*([0-9]+)\s*")
_ITEM = re.compile(r"\s*([0-9]+)\s*(?:-\s*([0-9]+)\s*)?")


class RobotIdError(ValueError):
    """Text that is not a robot id (or list of them) of this fleet; callers re-raise it under their own key."""


def _in_fleet(digits: str, n: int) -> int:
    # Compare the length first: int() of a 5000-digit string is itself an error (and needlessly slow).
    if len(digits.lstrip("0")) > len(str(n)) or int(digits) >= n:
        raise RobotIdError(f"robot {digits} is not in this fleet of {n} (ids 0..{n - 1})")
    return int(digits)


def parse_id(text: str, n: int) -> int:
    """One robot id of a fleet of n."""
    m = _ID.fullmatch(text or "")
    if not m:
        raise RobotIdError(f"not a robot id: {text!r}")
    return _in_fleet(m.group(1), n)


def parse_ids(text: str, n: int, allow_empty: bool = True) -> list[int]:
    """Comma-separated ids and inclusive ranges ('5-9', '3,7', '0-2,8') of a fleet of n, sorted, without
    repeats; '' is no robots (unless not `allow_empty`). Bounds are checked before a range is expanded."""
    ids: set[int] = set()
    for item in filter(None, (p.strip() for p in (text or "").split(","))):
        m = _ITEM.fullmatch(item)
        if not m:
            raise RobotIdError(f"not a robot id or range (like 3, 5-9 or 3,7): {item!r}")
        lo = _in_fleet(m.group(1), n)
        hi = _in_fleet(m.group(2), n) if m.group(2) is not None else lo
        if hi < lo:
            raise RobotIdError(f"range {item!r} runs backwards")
        ids.update(range(lo, hi + 1))
    if not ids and not allow_empty:
        raise RobotIdError(f"no robot ids in {text!r}")
    return sorted(ids)
