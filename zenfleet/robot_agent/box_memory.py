"""What a robot believes about the boxes: from its own detections and from what neighbours relay."""

from __future__ import annotations

import numpy as np

from zenfleet.config.schema import GoalZoneConfig
from zenfleet.robot_agent import kernels


class BoxMemory:
    """Per robot row and box: estimated x, y (shared arena frame, through the robot's own odometry) and the
    tick the estimate refers to (-1: unknown). Newer beliefs replace older ones, wherever they come from."""

    def __init__(self, n_rows: int, zones: tuple[GoalZoneConfig, ...]):
        self.zones = zones
        n_boxes = len(zones)
        self.xy = np.zeros((n_rows, n_boxes, 2))
        self.seen_tick = np.full((n_rows, n_boxes), -1, dtype=np.int64)
        bounds = np.array([z.rect.bounds for z in zones])
        self.zone_lo = bounds[:, [0, 2]]
        self.zone_hi = bounds[:, [1, 3]]
        self.goal_xy = np.array([[z.x_m, z.y_m] for z in zones])

    def reset(self, rows=slice(None)) -> None:
        self.xy[rows] = 0.0
        self.seen_tick[rows] = -1

    def observe(self, rows: np.ndarray, poses: np.ndarray, visible: np.ndarray, range_m: np.ndarray,
                bearing: np.ndarray, tick: np.ndarray) -> None:
        """Own detections of robot rows `rows` (one row of poses, visible, ... each) placed in the arena frame
        from each robot's odometry pose at its tick."""
        kernels.observe_boxes(rows, poses, visible, range_m, bearing, tick, self.xy,
                              self.seen_tick)

    def forget(self, stale: np.ndarray) -> None:
        """Drop the beliefs marked (rows, boxes) stale: a controller found the box missing where it should be."""
        self.seen_tick[stale] = -1

    def in_goal(self) -> np.ndarray:
        """(R, boxes): the believed position lies inside the box's own goal zone."""
        return ((self.xy >= self.zone_lo) & (self.xy <= self.zone_hi)).all(axis=-1)

