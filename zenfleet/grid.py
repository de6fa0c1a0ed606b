"""The arena's map grid: cell geometry shared by the ground truth and the robots' occupancy maps."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from zenfleet.config.schema import WorldConfig


@dataclass(frozen=True)
class GridSpec:
    """A square-cell grid; cell (row, col) spans x0 + col*cell .. x0 + (col+1)*cell, likewise y with rows."""

    cell_m: float
    x0_m: float
    y0_m: float
    nx: int
    ny: int

    @property
    def shape(self) -> tuple[int, int]:
        return (self.ny, self.nx)

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) of points (..., 2); points outside get indices outside [0, ny) x [0, nx)."""
        xy = np.asarray(xy, dtype=float)
        cols = np.floor((xy[..., 0] - self.x0_m) / self.cell_m).astype(np.int64)
        rows = np.floor((xy[..., 1] - self.y0_m) / self.cell_m).astype(np.int64)
        return rows, cols

    def contains(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return (rows >= 0) & (rows < self.ny) & (cols >= 0) & (cols < self.nx)

    def cell_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """x edges (nx + 1,) and y edges (ny + 1,)."""
        return (
            self.x0_m + self.cell_m * np.arange(self.nx + 1),
            self.y0_m + self.cell_m * np.arange(self.ny + 1),
        )

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """x centres (nx,) and y centres (ny,)."""
        return (
            self.x0_m + self.cell_m * (np.arange(self.nx) + 0.5),
            self.y0_m + self.cell_m * (np.arange(self.ny) + 0.5),
        )


def arena_grid(cfg: WorldConfig) -> GridSpec:
    """The arena interior plus a border as thick as the walls (rounded up to whole cells), so walls are mapped."""
    cell = cfg.map_cell_m
    half = cfg.arena.size_m / 2
    border_cells = math.ceil(cfg.arena.wall_thickness_m / cell - 1e-9)
    n_inner = math.ceil(cfg.arena.size_m / cell - 1e-9)
    n = n_inner + 2 * border_cells
    x0 = -half - border_cells * cell
    return GridSpec(cell_m=cell, x0_m=x0, y0_m=x0, nx=n, ny=n)
