"""Shared fixtures: configs built through the real loader (so every test config is validated), and the
`zenfleet` command in a child process."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from zenfleet.config import load_config

REPO = Path(__file__).resolve().parents[1]


def run_zenfleet(*args: str, env: dict | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """`python -m zenfleet ARGS` from the repository root, its output captured."""
    return subprocess.run([sys.executable, "-m", "zenfleet", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=timeout, env=env)


@pytest.fixture
def zenfleet_cli():
    """run_zenfleet, for tests outside the packages whose helpers import it."""
    return run_zenfleet


def make_config(*overrides: str):
    return load_config(None, list(overrides))


@pytest.fixture
def quiet_world_cfg():
    """The default world with every sensor noise and drift switched off (exact geometry checks)."""
    return make_config(
        "world.lidar.noise_std_m=0.0", "world.odometry.wheel_scale_std=0.0",
        "world.odometry.noise_std_m_per_sqrt_m=0.0", "world.imu.gyro_noise_std_radps=0.0",
        "world.imu.gyro_bias_std_radps=0.0", "world.imu.accel_noise_std_mps2=0.0",
        "world.box_detector.range_noise_std_m=0.0", "world.box_detector.bearing_noise_std_rad=0.0",
    ).world
