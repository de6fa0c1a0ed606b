"""Sensor models on top of the physics (pure numpy): LiDAR post-processing, wheel odometry, IMU, box detector."""

from __future__ import annotations

import math

import numpy as np

from zenfleet.config.schema import BoxDetectorConfig, ImuConfig, LidarConfig, OdometryConfig


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def beam_angles(n_beams: int) -> np.ndarray:
    """Beam directions relative to the heading: beam 0 straight ahead, counter-clockwise."""
    return np.arange(n_beams) * (2 * math.pi / n_beams)


def finish_lidar(raw_m: np.ndarray, cfg: LidarConfig, noise_m: np.ndarray, dropout_u: np.ndarray) -> np.ndarray:
    """Ranges from raw ray distances (-1 = miss): `noise_m` added to returns; no return (miss, beyond range,
    inside the blind zone, or dropped: `dropout_u` < dropout_prob) reads max_range_m."""
    valid = (raw_m >= cfg.min_range_m) & (raw_m <= cfg.max_range_m) & (dropout_u >= cfg.dropout_prob)
    noisy = np.clip(raw_m + noise_m, 0.0, cfg.max_range_m)
    return np.where(valid, noisy, cfg.max_range_m)


class WheelOdometry:
    """Wheel-and-gyro dead reckoning, as a TurtleBot's odometry: distance from two wheel encoders, heading
    from the gyro.

    The encoders measure the body's motion along its heading (no wheel-slip model; sideways sliding is
    invisible to them): left and right wheel travel d = ds -/+ dyaw * b / 2, scaled by (1 + e) with
    e ~ N(0, wheel_scale_std) drawn per wheel at reset, plus noise with std `noise_std_m_per_sqrt_m *
    sqrt(|d|)`; ds is their mean. The heading integrates the gyro reading (its bias is the heading drift).
    The estimate starts at the true start pose (robots are placed at known poses, as the paper's motion
    capture aligned them). Arrays hold one row per robot.
    """

    def __init__(self, cfg: OdometryConfig, wheel_base_m: float, n_rows: int):
        self.cfg = cfg
        self.wheel_base_m = wheel_base_m
        self.pose = np.zeros((n_rows, 3))  # estimated x, y, yaw (yaw unwrapped)
        self.wheel_scale = np.ones((n_rows, 2))  # left, right

    def advance(self, rows, ds_m: np.ndarray, dyaw_rad: np.ndarray, gyro_dyaw_rad: np.ndarray,
                wheel_noise: np.ndarray) -> np.ndarray:
        """Advance `rows` by their true body motion (ds, dyaw) as the encoders and the gyro (its integrated
        reading over the step) saw it; `wheel_noise` is standard normal (len, 2). Returns the measured
        (len, 2) delta (ds, dyaw)."""
        half_b = self.wheel_base_m / 2
        wheels = np.column_stack([ds_m - dyaw_rad * half_b, ds_m + dyaw_rad * half_b]) * self.wheel_scale[rows]
        wheels = wheels + wheel_noise * (self.cfg.noise_std_m_per_sqrt_m * np.sqrt(np.abs(wheels)))
        ds = wheels.mean(axis=1)
        pose = self.pose[rows]
        mid = pose[:, 2] + gyro_dyaw_rad / 2
        pose[:, 0] += ds * np.cos(mid)
        pose[:, 1] += ds * np.sin(mid)
        pose[:, 2] += gyro_dyaw_rad
        self.pose[rows] = pose
        return np.column_stack([ds, gyro_dyaw_rad])


def body_motion(prev: np.ndarray, now: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True (ds along the mid-step heading, dyaw) between two (N, 3) pose arrays with unwrapped yaw."""
    dyaw = now[:, 2] - prev[:, 2]
    mid = prev[:, 2] + dyaw / 2
    d = now[:, :2] - prev[:, :2]
    return d[:, 0] * np.cos(mid) + d[:, 1] * np.sin(mid), dyaw


class Imu:
    """Gyro (yaw rate, with a per-robot bias drawn at reset) and planar accelerometer in the body frame.

    Both report means over the control step (an IMU averaged at the control rate): instantaneous samples
    would be dominated by contact spikes, and the mean rate is what odometry integrates."""

    def __init__(self, cfg: ImuConfig, n_rows: int):
        self.cfg = cfg
        self.gyro_bias = np.zeros(n_rows)

    def read(self, yaw_rate: np.ndarray, vel_prev: np.ndarray, vel_now: np.ndarray, yaw_now: np.ndarray,
             dt_s: float, gyro_noise: np.ndarray, accel_noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(yaw rate (N,), body-frame acceleration (N, 2)) from the step's mean yaw rate and world-frame
        planar velocities at its ends, plus noise."""
        gyro = yaw_rate + self.gyro_bias + gyro_noise
        acc_w = (vel_now - vel_prev) / dt_s
        c, s = np.cos(yaw_now), np.sin(yaw_now)
        acc_b = np.column_stack([c * acc_w[:, 0] + s * acc_w[:, 1], -s * acc_w[:, 0] + c * acc_w[:, 1]])
        return gyro, acc_b + accel_noise


def box_geometry(robot_poses: np.ndarray, box_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, B) centre-to-centre range and bearing (relative to each robot's heading, [-pi, pi)).

    `box_xy` is (B, 2) shared by all robots, or (N, B, 2) per robot (robots of different worlds)."""
    box_xy = box_xy[None] if box_xy.ndim == 2 else box_xy
    d = box_xy - robot_poses[:, None, :2]
    rng_m = np.hypot(d[..., 0], d[..., 1])
    bearing = wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - robot_poses[:, None, 2])
    return rng_m, bearing


def box_candidates(range_m: np.ndarray, bearing: np.ndarray, cfg: BoxDetectorConfig) -> np.ndarray:
    """(N, B) mask of boxes within range and field of view; line of sight is checked by ray casting."""
    in_fov = np.abs(bearing) <= math.radians(cfg.fov_deg) / 2 + 1e-12
    return (range_m <= cfg.range_m) & in_fov


def noisy_detections(range_m: np.ndarray, bearing: np.ndarray, visible: np.ndarray, range_noise: np.ndarray,
                     bearing_noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noisy range and bearing; zero where a box is not visible."""
    r = np.maximum(range_m + range_noise, 0.0)
    b = wrap_angle(bearing + bearing_noise)
    return np.where(visible, r, 0.0), np.where(visible, b, 0.0)
