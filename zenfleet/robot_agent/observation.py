"""The 81-dim observation, built identically in the trainer, the twin and the robot process (layout:
zenfleet/robot_io/observation_spec.py)."""

from __future__ import annotations

import functools

import numpy as np

from zenfleet.robot_io.observation_spec import N_SECTORS

BOX_AGE_SCALE_TICKS = 50
ACCEL_SCALE_MPS2 = 5.0
PATCH_OFFSETS_M = np.array([-0.6, -0.2, 0.2, 0.6])


@functools.cache
def _sector_order(n_beams: int) -> tuple[np.ndarray, np.ndarray]:
    sector = np.floor(((np.arange(n_beams) + 0.5 * n_beams / N_SECTORS) % n_beams) / (n_beams / N_SECTORS))
    order = np.argsort(sector.astype(int), kind="stable")
    return order, np.searchsorted(sector[order], np.arange(N_SECTORS))


def lidar_sectors(lidar_m: np.ndarray, max_range_m: float) -> np.ndarray:
    """(R, 24) minimum range per sector; sector s is centred on beam direction s * 15 degrees."""
    order, starts = _sector_order(lidar_m.shape[1])
    return np.minimum.reduceat(lidar_m[:, order], starts, axis=1) / max_range_m


def relative(poses: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range and bearing (relative to heading) from each robot (R, 3) to points (R, K, 2)."""
    d = xy - poses[:, None, :2]
    return np.hypot(d[..., 0], d[..., 1]), np.arctan2(d[..., 1], d[..., 0]) - poses[:, None, 2]


_PATCH_X, _PATCH_Y = (a.ravel() for a in np.meshgrid(PATCH_OFFSETS_M, PATCH_OFFSETS_M, indexing="ij"))


def patch_points(poses: np.ndarray) -> np.ndarray:
    """(R, 16, 2) map sample points on a robot-aligned 4 x 4 grid around each robot."""
    fx, fy = _PATCH_X, _PATCH_Y
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    return np.stack([poses[:, 0:1] + c * fx - s * fy, poses[:, 1:2] + s * fx + c * fy], axis=-1)
