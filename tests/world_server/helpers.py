"""Helpers for world tests: place robots and boxes where a test needs them."""

from __future__ import annotations

import numpy as np

from zenfleet.robot_io.actions import Action


# Parking spots along the south wall, far from everything a test looks at.
def parked(n: int, start: int = 0) -> np.ndarray:
    return np.array([[-4.5 + 0.3 * (start + i), -4.7, np.pi / 2] for i in range(n)])


def boxes_far(n_boxes: int = 4) -> np.ndarray:
    """Boxes out of the way along the north wall."""
    return np.array([[-1.5 + 0.8 * k, 4.5, 0.0] for k in range(n_boxes)])


def run(world, actions, steps: int):
    result = None
    for _ in range(steps):
        result = world.step(actions)
    return result


def only(world, i: int, action: Action) -> np.ndarray:
    """Robot i does `action`, everyone else stops."""
    acts = np.full(world.n_robots, int(Action.STOP))
    acts[i] = int(action)
    return acts
