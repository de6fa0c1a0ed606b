"""The five discrete robot actions and the body velocities they command."""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from zenfleet.config.schema import RobotConfig


class Action(IntEnum):
    FORWARD = 0
    TURN_LEFT = 1
    TURN_RIGHT = 2
    STOP = 3
    REVERSE = 4


N_ACTIONS = len(Action)


def action_velocities(robot: RobotConfig) -> np.ndarray:
    """(5, 2) table of commanded (forward speed m/s, yaw rate rad/s) per action; left turns are positive."""
    table = np.zeros((N_ACTIONS, 2))
    table[Action.FORWARD] = (robot.forward_speed_mps, 0.0)
    table[Action.TURN_LEFT] = (0.0, robot.turn_rate_radps)
    table[Action.TURN_RIGHT] = (0.0, -robot.turn_rate_radps)
    table[Action.REVERSE] = (-robot.reverse_speed_mps, 0.0)
    return table


def check_actions(actions: object, n_robots: int) -> np.ndarray:
    """Actions as an int array of shape (n_robots,), or a ValueError saying what is wrong."""
    arr = np.asarray(actions)
    if arr.shape != (n_robots,):
        raise ValueError(f"expected {n_robots} actions, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise ValueError(f"actions must be integers 0..{N_ACTIONS - 1}, got {arr.tolist()}")
    arr = arr.astype(np.int64)
    if arr.min() < 0 or arr.max() >= N_ACTIONS:
        raise ValueError(f"actions must be integers 0..{N_ACTIONS - 1}, got {arr.tolist()}")
    return arr
