"""The key scheme of a run (docs/fleet.md, Key scheme); every key a process uses is built here."""

from __future__ import annotations

import functools
import re
from typing import NamedTuple

PREFIX = "zenfleet"
_RUN_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_run_id(run: str) -> str:
    """Run ids are key chunks: letters, digits, '-' and '_' only (no '/', '*', '$', '?', '#')."""
    if not _RUN_ID.fullmatch(run):
        raise ValueError(f"run id {run!r} must be 1-64 letters, digits, '-' or '_'")
    return run


@functools.lru_cache(maxsize=64)  # every key built or parsed starts here: check a run id once, not per message
def run_root(run: str) -> str:
    return f"{PREFIX}/{check_run_id(run)}"


def sensors(run: str, robot: int | str) -> str:
    """World -> robot: its sensor bundle each tick."""
    return f"{run_root(run)}/robot/{robot}/sensors"


def action(run: str, robot: int | str) -> str:
    """Robot -> world: its action each tick."""
    return f"{run_root(run)}/robot/{robot}/action"


def report(run: str, robot: int | str) -> str:
    """Robot -> world: its final report (map, ledger counts) and periodic snapshots."""
    return f"{run_root(run)}/robot/{robot}/report"


def comm(run: str, robot: int | str) -> str:
    """Robot -> its neighbours: the robot-to-robot message. The router decides who receives it."""
    return f"{run_root(run)}/comm/{robot}"


def control(run: str, sub: str = "**") -> str:
    """Operator -> world (and robots listening): control messages."""
    return f"{run_root(run)}/control/{sub}"


def world(run: str, sub: str = "**") -> str:
    """World -> everyone: status (tick, end of run, dropouts)."""
    return f"{run_root(run)}/world/{sub}"


def alive(run: str, who: int | str) -> str:
    """Liveliness token of a robot id, or of "world"."""
    return f"{run_root(run)}/alive/{who}"


class Key(NamedTuple):
    """A parsed key of a run: `kind` is sensors, action, report (robot set), comm (robot set), control, world
    (sub set: what follows control/ or world/) or alive (robot set, or `who` "world")."""

    kind: str
    robot: int | None = None
    sub: str = ""


_ROBOT_KINDS = ("sensors", "action", "report")


def parse(run: str, key: str) -> Key | None:
    """The exact parse of `key` for `run`, or None for anything that is not one of its keys. Chunk by chunk
    after the run root, never by substring, so a run id such as `control` or `comm` cannot confuse it."""
    root = run_root(run) + "/"
    if not key.startswith(root):
        return None
    chunks = key[len(root):].split("/")
    head, rest = chunks[0], chunks[1:]
    if head == "robot" and len(rest) == 2 and rest[1] in _ROBOT_KINDS and _is_id(rest[0]):
        return Key(rest[1], int(rest[0]))
    if head == "comm" and len(rest) == 1 and _is_id(rest[0]):
        return Key("comm", int(rest[0]))
    if head == "alive" and len(rest) == 1 and (_is_id(rest[0]) or rest[0] == "world"):
        return Key("alive", None if rest[0] == "world" else int(rest[0]), rest[0])
    if head in ("control", "world") and rest and all(rest):
        return Key(head, None, "/".join(rest))
    return None


def _is_id(chunk: str) -> bool:
    return chunk.isascii() and chunk.isdigit() and len(chunk) <= 6
