"""Ground-truth occupancy grid rasterised from the static geometry's footprints (pure numpy)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zenfleet.grid import GridSpec

# A cell must overlap a footprint by more than this (m) to count: walls whose faces lie exactly on a cell
# edge then do not leak into the neighbouring cell through rounding.
_OVERLAP_EPS_M = 1e-9


@dataclass(frozen=True)
class Disc:
    x_m: float
    y_m: float
    radius_m: float


@dataclass(frozen=True)
class OrientedBox:
    x_m: float
    y_m: float
    half_x_m: float
    half_y_m: float
    yaw_rad: float = 0.0


Footprint = Disc | OrientedBox


def rasterize(footprints: list[Footprint], spec: GridSpec) -> np.ndarray:
    """(ny, nx) bool grid: True where a cell's square overlaps any footprint with positive area."""
    occupied = np.zeros(spec.shape, dtype=bool)
    x_edges, y_edges = spec.cell_edges()
    x_lo, x_hi = x_edges[:-1][None, :], x_edges[1:][None, :]
    y_lo, y_hi = y_edges[:-1][:, None], y_edges[1:][:, None]
    for fp in footprints:
        if isinstance(fp, Disc):
            # Distance from the disc centre to the nearest point of each cell square.
            dx = np.maximum(np.maximum(x_lo - fp.x_m, fp.x_m - x_hi), 0.0)
            dy = np.maximum(np.maximum(y_lo - fp.y_m, fp.y_m - y_hi), 0.0)
            occupied |= dx**2 + dy**2 < (fp.radius_m - _OVERLAP_EPS_M) ** 2
        else:
            occupied |= _box_overlap(fp, x_lo, x_hi, y_lo, y_hi)
    return occupied


def _box_overlap(box: OrientedBox, x_lo, x_hi, y_lo, y_hi) -> np.ndarray:
    """Separating-axis test between each axis-aligned cell and an oriented rectangle."""
    c, s = np.cos(box.yaw_rad), np.sin(box.yaw_rad)
    # Axis-aligned extents of the rotated rectangle, then its extents along its own axes vs the cell's.
    ex = abs(c) * box.half_x_m + abs(s) * box.half_y_m
    ey = abs(s) * box.half_x_m + abs(c) * box.half_y_m
    sep = (x_lo >= box.x_m + ex - _OVERLAP_EPS_M) | (x_hi <= box.x_m - ex + _OVERLAP_EPS_M)
    sep = sep | (y_lo >= box.y_m + ey - _OVERLAP_EPS_M) | (y_hi <= box.y_m - ey + _OVERLAP_EPS_M)
    cx, cy = (x_lo + x_hi) / 2 - box.x_m, (y_lo + y_hi) / 2 - box.y_m
    hx, hy = (x_hi - x_lo) / 2, (y_hi - y_lo) / 2
    for ax, ay, half in ((c, s, box.half_x_m), (-s, c, box.half_y_m)):
        centre = cx * ax + cy * ay
        reach = hx * abs(ax) + hy * abs(ay)
        sep = sep | (np.abs(centre) >= half + reach - _OVERLAP_EPS_M)
    return ~sep
