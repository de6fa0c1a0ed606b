"""The key scheme of a run (README, Key scheme); every key a process uses is built here."""

from __future__ import annotations

import re

PREFIX = "zenfleet"
_RUN_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_run_id(run: str) -> str:
    """Run ids are key chunks: letters, digits, '-' and '_' only (no '/', '*', '$', '?', '#')."""
    if not _RUN_ID.fullmatch(run):
        raise ValueError(f"run id {run!r} must be 1-64 letters, digits, '-' or '_'")
    return run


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


def robot_of(key: str) -> int | None:
    """The robot id a per-robot key belongs to (comm/<id>, robot/<id>/..., alive/<id>), else None."""
    m = re.search(r"/(?:comm|robot|alive)/(\d+)(?:/|$)", key)
    return int(m.group(1)) if m else None
