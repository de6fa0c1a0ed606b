"""What a robot knows of the others: only what their messages told it (pose, when, what they work on)."""

from __future__ import annotations

import numpy as np

from zenfleet.comm.messages import RobotMessage


class NeighbourTable:
    """Per robot row: the last pose each other robot reported (its own odometry estimate), the tick it was
    sent at (-1: never heard) and its intent (the box it works on, -1: none)."""

    def __init__(self, n_rows: int, n_robots: int):
        self.pose = np.zeros((n_rows, n_robots, 3))
        self.heard_tick = np.full((n_rows, n_robots), -1, dtype=np.int64)
        self.intent = np.full((n_rows, n_robots), -1, dtype=np.int64)

    def reset(self, rows=slice(None)) -> None:
        self.pose[rows] = 0.0
        self.heard_tick[rows] = -1
        self.intent[rows] = -1

    def hear(self, row: int, msg: RobotMessage) -> None:
        if msg.tick >= self.heard_tick[row, msg.sender]:
            self.pose[row, msg.sender] = msg.pose
            self.heard_tick[row, msg.sender] = msg.tick
            self.intent[row, msg.sender] = msg.intent

    def recent(self, tick, memory_ticks: int) -> np.ndarray:
        """(R, N) bool: heard from within the last `memory_ticks` ticks (tick: scalar or one per row)."""
        tick = np.asarray(tick).reshape(-1, 1) if np.ndim(tick) else tick
        return (self.heard_tick >= 0) & (tick - self.heard_tick <= memory_ticks)
