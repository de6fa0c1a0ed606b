"""LiDAR ranges against analytic distances; own body excluded; max range; noise as configured."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.world_server.world import World


def _world(arena, cfg, pose, others=None):
    world = World(cfg)
    poses = arena.parked(cfg.n_robots) if others is None else others
    poses[0] = pose
    frame = world.reset(0, robot_poses=poses, box_poses=arena.boxes_far())
    return world, frame.lidar_m[0]


def test_ranges_to_a_wall_match_analytic_distance(quiet_world_cfg, arena):
    cfg = quiet_world_cfg
    x = 1.0
    _, lidar = _world(arena, cfg, (x, 0.0, 0.0))  # facing the east wall (inner face at x = 5)
    assert lidar[0] == pytest.approx(5.0 - x, abs=1e-6)
    for deg in (10, 20, -15):  # clear of the cylinders at (2.6, +-1.0)
        beam = deg % 360
        assert lidar[beam] == pytest.approx((5.0 - x) / np.cos(np.radians(deg)), abs=1e-6)
    assert lidar[270] == pytest.approx(5.0, abs=1e-6)  # facing south: the south wall is 5 m away at y = 0


def test_range_to_a_cylinder_matches_analytic_distance(quiet_world_cfg, arena):
    ob = quiet_world_cfg.obstacles[0]  # (2.6, 1.0), r = 0.2
    d = 1.3
    _, lidar = _world(arena, quiet_world_cfg, (ob.x_m - d, ob.y_m, 0.0))
    assert lidar[0] == pytest.approx(d - ob.radius_m, abs=1e-6)
    # A beam at angle a hits the circle at t = d cos a - sqrt(r^2 - d^2 sin^2 a).
    a = np.radians(5)
    expected = d * np.cos(a) - np.sqrt(ob.radius_m**2 - (d * np.sin(a)) ** 2)
    assert lidar[5] == pytest.approx(expected, abs=1e-6)


def test_noisy_ranges_stay_within_noise(arena):
    cfg = load_config(None, ["world.lidar.noise_std_m=0.02"]).world
    _, lidar = _world(arena, cfg, (1.0, 0.0, 0.0))
    expected = 4.0 / np.cos(np.radians(np.arange(-20, 21)))  # beams -20..20 deg hit the east wall
    err = lidar[np.arange(-20, 21) % 360] - expected
    assert np.abs(err).max() < 5 * 0.02
    assert 0.01 < err.std() < 0.03


def test_own_body_is_excluded_and_other_robots_are_seen(quiet_world_cfg, arena):
    cfg = load_config(None, ["world.n_robots=2", "world.lidar.noise_std_m=0"]).world
    others = arena.parked(2)
    others[1] = (1.0, 0.0, 0.0)
    _, lidar = _world(arena, cfg, (0.0, 0.0, 0.0), others)
    assert lidar.min() > 0.5  # nothing from the robot's own chassis
    assert lidar[0] == pytest.approx(1.0 - cfg.robot.radius_m, abs=1e-6)


def test_no_return_beyond_max_range_reads_max_range(quiet_world_cfg, arena):
    _, lidar = _world(arena, quiet_world_cfg, (-4.5, -4.5, np.pi / 4))  # diagonal to the far corner: ~13 m
    assert lidar[0] == 8.0
    assert lidar.max() == 8.0


def test_dropout_reads_max_range(arena):
    cfg = load_config(None, ["world.lidar.dropout_prob=1.0"]).world
    _, lidar = _world(arena, cfg, (0.0, 0.0, 0.0))
    assert (lidar == cfg.lidar.max_range_m).all()
