"""Same seed, same trajectory bit for bit; another seed differs."""

from __future__ import annotations

import numpy as np

from zenfleet.config import load_config
from zenfleet.world_server.world import World


def _rollout(seed: int, steps: int = 300):
    world = World(load_config(None, []).world)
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
    world = World(load_config(None, []).world)
    world.reset(5)
    for _ in range(30):
        world.step(np.zeros(10, dtype=int))
    world.reset(7)
    fresh = World(load_config(None, []).world)
    fresh.reset(7)
    assert world.state_hash() == fresh.state_hash()


def test_a_world_in_a_batch_matches_the_world_alone():
    from zenfleet.world_server.world_batch import WorldBatch

    cfg = load_config(None, []).world
    batch = WorldBatch(cfg, n_worlds=3, n_threads=2)
    batch.reset([11, 7, 5])
    alone = World(cfg)
    alone.reset(7)
    rng = np.random.default_rng(0)
    after_reset = []
    for t in range(60):
        if t == 30:  # resetting one world mid-run leaves the others untouched
            batch.reset([99], ids=[2])
        acts = rng.integers(0, 5, (3, 10))
        if t >= 30:
            after_reset.append(acts[2])
        bf = batch.step(acts).sensors
        af = alone.step(acts[1]).sensors
    assert batch.state_hash(1) == alone.state_hash()
    assert np.array_equal(bf.lidar_m[1], af.lidar_m) and np.array_equal(bf.odom_pose[1], af.odom_pose)
    fresh = World(cfg)
    fresh.reset(99)
    for acts in after_reset:
        ff = fresh.step(acts).sensors
    assert batch.state_hash(2) == fresh.state_hash() and int(batch.tick[2]) == 30
    assert np.array_equal(bf.lidar_m[2], ff.lidar_m)
