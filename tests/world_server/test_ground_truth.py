"""Ground-truth occupancy grid from the model's static geometry."""

from __future__ import annotations

import numpy as np

from zenfleet.config import load_config
from zenfleet.grid import GridSpec, arena_grid
from zenfleet.world_server.ground_truth import Disc, OrientedBox, rasterize
from zenfleet.world_server.world import World


def test_disc_marks_the_cells_it_overlaps():
    spec = GridSpec(cell_m=1.0, x0_m=0.0, y0_m=0.0, nx=5, ny=5)
    grid = rasterize([Disc(2.5, 2.5, 0.4)], spec)
    assert grid.sum() == 1 and grid[2, 2]
    grid = rasterize([Disc(2.0, 2.0, 0.3)], spec)  # on a cell corner: the four cells around it
    assert grid.sum() == 4 and grid[1:3, 1:3].all()


def test_box_marks_cells_with_positive_overlap_only():
    spec = GridSpec(cell_m=1.0, x0_m=0.0, y0_m=0.0, nx=5, ny=5)
    grid = rasterize([OrientedBox(2.5, 2.5, 1.0, 0.5)], spec)  # x 1.5..3.5, y 2..3
    assert grid.sum() == 3 and grid[2, 1:4].all()
    grid = rasterize([OrientedBox(2.5, 2.5, 0.5, 0.5, yaw_rad=np.pi / 4)], spec)  # diamond inside one cell?
    assert grid[2, 2] and grid.sum() == 5  # its corners reach the four neighbours


def test_world_map_has_wall_border_and_cylinders():
    cfg = load_config(None, []).world
    world = World(cfg)
    gt = world.ground_truth_map
    spec = arena_grid(cfg)
    assert gt.shape == (102, 102) and spec.x0_m == -5.1
    assert gt[0, :].all() and gt[-1, :].all() and gt[:, 0].all() and gt[:, -1].all()
    interior = gt[1:-1, 1:-1]
    for ob in cfg.obstacles:
        r, c = spec.cell_of(np.array([ob.x_m, ob.y_m]))
        assert gt[r, c]
    # Each 0.2 m cylinder covers 16 cells of 0.1 m; nothing else inside the walls is occupied.
    assert interior.sum() == 16 * len(cfg.obstacles)
    r0, c0 = spec.cell_of(np.array([0.0, -3.7]))
    assert not gt[r0 - 5:r0 + 5, c0 - 5:c0 + 5].any()  # start zone free
