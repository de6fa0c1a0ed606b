"""The sensor frame: what the world hands the robots each control step (owned by neither: both import it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SensorFrame:
    """Every robot's readings after a control step. Arrays lead with (N,) in a World, (B, N) in a batch."""

    tick: np.ndarray | int  # control steps since reset ((B,) in a batch)
    time_s: np.ndarray | float
    lidar_m: np.ndarray  # (..., n_beams) ranges, beam 0 ahead, counter-clockwise; no return = max range
    odom_pose: np.ndarray  # (..., 3) odometry estimate x_m, y_m, yaw_rad (yaw wrapped to [-pi, pi))
    odom_delta: np.ndarray  # (..., 2) measured ds_m along the heading and dyaw_rad over the last step
    gyro_radps: np.ndarray  # (...,) yaw rate
    accel_mps2: np.ndarray  # (..., 2) body-frame mean acceleration over the last step (forward, left)
    box_visible: np.ndarray  # (..., B) bool: box in range, field of view and line of sight
    box_range_m: np.ndarray  # (..., B) 0 where not visible
    box_bearing_rad: np.ndarray  # (..., B) relative to the heading, 0 where not visible

    ARRAYS = ("lidar_m", "odom_pose", "odom_delta", "gyro_radps", "accel_mps2", "box_visible", "box_range_m",
              "box_bearing_rad")

    def world(self, b: int) -> SensorFrame:
        """World b's frame out of a batch frame (views, no copies)."""
        return SensorFrame(int(self.tick[b]), float(self.time_s[b]), *(getattr(self, k)[b] for k in self.ARRAYS))

    def for_robot(self, i: int) -> dict:
        """Robot i's readings out of a single world's frame (what its sensor message carries)."""
        return {"tick": self.tick, "time_s": self.time_s} | {k: getattr(self, k)[i] for k in self.ARRAYS}

    def rows(self, idx) -> SensorFrame:
        """The readings of robots `idx` only (a single world's frame)."""
        return SensorFrame(self.tick, self.time_s, *(getattr(self, k)[idx] for k in self.ARRAYS))
