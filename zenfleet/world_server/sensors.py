"""Sensor models on top of the physics (pure numpy): LiDAR post-processing, wheel odometry, IMU, box detector."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from zenfleet.config.schema import BoxDetectorConfig, ImuConfig, LidarConfig, OdometryConfig


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def beam_angles(n_beams: int) -> np.ndarray:
    """Beam directions relative to the heading: beam 0 straight ahead, counter-clockwise."""
    return np.arange(n_beams) * (2 * math.pi / n_beams)


def finish_lidar(raw_m: np.ndarray, cfg: LidarConfig, rng: np.random.Generator) -> np.ndarray:
    """Ranges from raw ray distances (-1 = miss): noise on returns; no return (miss, beyond range, inside the
    blind zone, dropout) reads max_range_m. The noise is drawn for every beam so draws do not depend on hits."""
    noise = rng.normal(0.0, cfg.noise_std_m, size=raw_m.shape) if cfg.noise_std_m > 0 else 0.0
    drop = rng.random(raw_m.shape) < cfg.dropout_prob if cfg.dropout_prob > 0 else False
    valid = (raw_m >= cfg.min_range_m) & (raw_m <= cfg.max_range_m) & ~drop
    noisy = np.clip(raw_m + noise, 0.0, cfg.max_range_m)
    return np.where(valid, noisy, cfg.max_range_m)


@dataclass
class WheelOdometry:
    """Dead reckoning from two wheel encoders with per-wheel scale errors (drift) and per-step noise.

    The encoders measure the body's true motion (there is no wheel-slip model): left and right wheel
    travel d = ds -/+ dyaw * b / 2, scaled by (1 + e) with e ~ N(0, wheel_scale_std) drawn per wheel at reset,
    plus noise with std `noise_std_m_per_sqrt_m * sqrt(|d|)`. The estimate starts at the true start pose
    (robots are placed at known poses, as the paper's motion capture aligned them).
    """

    cfg: OdometryConfig
    wheel_base_m: float
    pose: np.ndarray = None  # type: ignore[assignment]  # (N, 3) estimated x, y, yaw (yaw unwrapped)
    wheel_scale: np.ndarray = None  # type: ignore[assignment]  # (N, 2) left, right

    def reset(self, rng: np.random.Generator, true_poses: np.ndarray) -> None:
        self.pose = np.array(true_poses, dtype=float)
        self.wheel_scale = 1.0 + rng.normal(0.0, self.cfg.wheel_scale_std, size=(len(true_poses), 2))

    def update(self, rng: np.random.Generator, ds_m: np.ndarray, dyaw_rad: np.ndarray) -> np.ndarray:
        """Advance by the true body motion (ds along the heading, dyaw); returns the measured (N, 2) delta."""
        half_b = self.wheel_base_m / 2
        wheels = np.column_stack([ds_m - dyaw_rad * half_b, ds_m + dyaw_rad * half_b]) * self.wheel_scale
        std = self.cfg.noise_std_m_per_sqrt_m * np.sqrt(np.abs(wheels))
        wheels = wheels + rng.normal(0.0, 1.0, size=wheels.shape) * std
        ds = wheels.mean(axis=1)
        dyaw = (wheels[:, 1] - wheels[:, 0]) / self.wheel_base_m
        mid = self.pose[:, 2] + dyaw / 2
        self.pose[:, 0] += ds * np.cos(mid)
        self.pose[:, 1] += ds * np.sin(mid)
        self.pose[:, 2] += dyaw
        return np.column_stack([ds, dyaw])


def body_motion(prev: np.ndarray, now: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True (ds along the mid-step heading, dyaw) between two (N, 3) pose arrays with unwrapped yaw."""
    dyaw = now[:, 2] - prev[:, 2]
    mid = prev[:, 2] + dyaw / 2
    d = now[:, :2] - prev[:, :2]
    return d[:, 0] * np.cos(mid) + d[:, 1] * np.sin(mid), dyaw


@dataclass
class Imu:
    """Gyro (yaw rate, with a per-robot bias drawn at reset) and planar accelerometer in the body frame.

    The accelerometer reports the mean acceleration over the control step (an IMU averaged at the
    control rate), not an instantaneous sample that contact spikes would dominate."""

    cfg: ImuConfig
    gyro_bias: np.ndarray = None  # type: ignore[assignment]

    def reset(self, rng: np.random.Generator, n_robots: int) -> None:
        self.gyro_bias = rng.normal(0.0, self.cfg.gyro_bias_std_radps, size=n_robots)

    def read(
        self, rng: np.random.Generator, yaw_rate: np.ndarray, vel_prev: np.ndarray, vel_now: np.ndarray,
        yaw_now: np.ndarray, dt_s: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(yaw rate (N,), body-frame acceleration (N, 2)) from world-frame planar velocities."""
        gyro = yaw_rate + self.gyro_bias + rng.normal(0.0, self.cfg.gyro_noise_std_radps, size=yaw_rate.shape)
        acc_w = (vel_now - vel_prev) / dt_s
        c, s = np.cos(yaw_now), np.sin(yaw_now)
        acc_b = np.column_stack([c * acc_w[:, 0] + s * acc_w[:, 1], -s * acc_w[:, 0] + c * acc_w[:, 1]])
        acc_b = acc_b + rng.normal(0.0, self.cfg.accel_noise_std_mps2, size=acc_b.shape)
        return gyro, acc_b


def box_geometry(robot_poses: np.ndarray, box_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, B) centre-to-centre range and bearing (relative to each robot's heading, [-pi, pi))."""
    d = box_xy[None, :, :] - robot_poses[:, None, :2]
    rng_m = np.hypot(d[..., 0], d[..., 1])
    bearing = wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - robot_poses[:, None, 2])
    return rng_m, bearing


def box_candidates(range_m: np.ndarray, bearing: np.ndarray, cfg: BoxDetectorConfig) -> np.ndarray:
    """(N, B) mask of boxes within range and field of view; line of sight is checked by ray casting."""
    in_fov = np.abs(bearing) <= math.radians(cfg.fov_deg) / 2 + 1e-12
    return (range_m <= cfg.range_m) & in_fov


def noisy_detections(
    rng: np.random.Generator, range_m: np.ndarray, bearing: np.ndarray, visible: np.ndarray, cfg: BoxDetectorConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy range and bearing; zero where a box is not visible."""
    r = range_m + rng.normal(0.0, cfg.range_noise_std_m, size=range_m.shape)
    b = wrap_angle(bearing + rng.normal(0.0, cfg.bearing_noise_std_rad, size=bearing.shape))
    return np.where(visible, np.maximum(r, 0.0), 0.0), np.where(visible, b, 0.0)
