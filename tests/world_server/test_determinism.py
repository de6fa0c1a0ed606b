"""Same seed, same trajectory bit for bit; another seed differs."""

from __future__ import annotations

import numpy as np

from tests.conftest import make_config
from zenfleet.world_server.world import World


def _rollout(seed: int, steps: int = 300):
    world = World(make_config().world)
    frame = world.reset(seed)
    rng = np.random.default_rng(1234)
    lidar_sum = np.zeros_like(frame.lidar_m)
    for _ in range(steps):
        frame = world.step(rng.integers(0, 5, world.n_robots)).sensors
        lidar_sum += frame.lidar_m
    return world.state_hash(), lidar_sum, frame


def test_same_seed_is_bit_identical_after_300_steps():
    h1, lidar1, f1 = _rollout(7)
    h2, lidar2, f2 = _rollout(7)
    assert h1 == h2
    assert np.array_equal(lidar1, lidar2)
    for name in ("odom_pose", "gyro_radps", "accel_mps2", "box_range_m", "box_visible"):
        assert np.array_equal(getattr(f1, name), getattr(f2, name)), name


def test_another_seed_differs():
    h1, _, f1 = _rollout(7, steps=20)
    h2, _, f2 = _rollout(8, steps=20)
    assert h1 != h2 and not np.array_equal(f1.odom_pose, f2.odom_pose)


def test_reset_reuses_a_world_without_memory_of_the_last_episode():
    world = World(make_config().world)
    world.reset(5)
    for _ in range(30):
        world.step(np.zeros(10, dtype=int))
    world.reset(7)
    fresh = World(make_config().world)
    fresh.reset(7)
    assert world.state_hash() == fresh.state_hash()
