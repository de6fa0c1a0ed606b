"""A scripted reactive controller: drive ahead, turn away from close obstacles (pure numpy, no learning)."""

from __future__ import annotations

import numpy as np

from zenfleet.robot_io.actions import Action


def wander_actions(lidar_m: np.ndarray, uniforms: np.ndarray, clearance_m: float = 0.45,
                   sector_deg: float = 35.0, turn_prob: float = 0.05) -> np.ndarray:
    """One action per robot from its (N, beams) LiDAR ranges and two uniforms [0, 1) per robot (N, >=2).

    Blocked ahead (minimum range in the front sector below `clearance_m`): turn towards the side whose
    sector is more open. Otherwise forward, with an occasional random turn so robots spread out."""
    lidar_m = np.atleast_2d(lidar_m)
    n_beams = lidar_m.shape[1]
    half = max(1, int(round(n_beams * sector_deg / 360.0)))
    idx = np.arange(n_beams)
    front = (idx <= half) | (idx >= n_beams - half)
    left = (idx > half) & (idx <= n_beams // 4 + half)
    right = (idx < n_beams - half) & (idx >= 3 * n_beams // 4 - half)
    blocked = lidar_m[:, front].min(axis=1) < clearance_m
    left_open = lidar_m[:, left].mean(axis=1) >= lidar_m[:, right].mean(axis=1)
    turn = np.where(left_open, Action.TURN_LEFT, Action.TURN_RIGHT)
    random_turn = uniforms[:, 0] < turn_prob
    random_dir = np.where(uniforms[:, 1] < 0.5, Action.TURN_LEFT, Action.TURN_RIGHT)
    return np.where(blocked, turn, np.where(random_turn, random_dir, Action.FORWARD)).astype(np.int64)
