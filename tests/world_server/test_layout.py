"""Seeded initial layouts: robots apart in the start zone, boxes in the centre clear of obstacles."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.world_server.layout import sample_box_poses, sample_start_poses


def _check_robots(cfg, poses):
    x0, x1, y0, y1 = cfg.start_zone.bounds
    r = cfg.robot.radius_m
    assert poses.shape == (cfg.n_robots, 3)
    assert (poses[:, 0] >= x0 + r - 1e-9).all() and (poses[:, 0] <= x1 - r + 1e-9).all()
    assert (poses[:, 1] >= y0 + r - 1e-9).all() and (poses[:, 1] <= y1 - r + 1e-9).all()
    assert ((poses[:, 2] >= 0) & (poses[:, 2] < 2 * np.pi)).all()
    d = np.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=2) + np.eye(len(poses)) * 99
    assert d.min() >= 2 * r + cfg.robot.start_clearance_m - 1e-9


@pytest.mark.parametrize("n", [1, 10, 30, 50, 56])
def test_start_poses_do_not_overlap(n):
    cfg = load_config(None, [f"world.n_robots={n}"]).world
    for seed in range(5):
        _check_robots(cfg, sample_start_poses(np.random.default_rng(seed), cfg))


def test_start_poses_depend_on_the_seed_and_cover_the_zone():
    cfg = load_config(None, []).world
    a = sample_start_poses(np.random.default_rng(1), cfg)
    b = sample_start_poses(np.random.default_rng(1), cfg)
    c = sample_start_poses(np.random.default_rng(2), cfg)
    assert (a == b).all() and not np.allclose(a, c)
    pts = np.concatenate([sample_start_poses(np.random.default_rng(s), cfg)[:, :2] for s in range(100)])
    assert pts[:, 0].std() > 0.4 and np.abs(pts[:, 0].mean() - cfg.start_zone.x_m) < 0.05
    yaw = np.concatenate([sample_start_poses(np.random.default_rng(s), cfg)[:, 2] for s in range(100)])
    assert np.histogram(yaw, bins=4, range=(0, 2 * np.pi))[0].min() > 200  # yaw uniform: ~250 per quarter


def test_boxes_in_the_region_clear_of_obstacles_and_each_other():
    cfg = load_config(None, []).world
    half_diag = cfg.box.size_m * np.sqrt(2) / 2
    x0, x1, y0, y1 = cfg.box_region.bounds
    for seed in range(50):
        boxes = sample_box_poses(np.random.default_rng(seed), cfg)
        assert ((boxes[:, 0] - half_diag >= x0) & (boxes[:, 0] + half_diag <= x1)).all()
        assert ((boxes[:, 1] - half_diag >= y0) & (boxes[:, 1] + half_diag <= y1)).all()
        d = np.linalg.norm(boxes[:, None, :2] - boxes[None, :, :2], axis=2) + np.eye(4) * 99
        assert d.min() >= 2 * half_diag + cfg.box.min_clearance_m
        for ob in cfg.obstacles:
            assert (np.hypot(boxes[:, 0] - ob.x_m, boxes[:, 1] - ob.y_m) >= half_diag + ob.radius_m).all()


def test_impossible_box_layout_fails_clearly():
    cfg = load_config(None, ["world.box_region.width_m=0.8", "world.box_region.height_m=0.8"]).world
    with pytest.raises(ValueError, match="world.box_region"):
        sample_box_poses(np.random.default_rng(0), cfg)
