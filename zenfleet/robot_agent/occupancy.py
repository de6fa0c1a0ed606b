"""Log-odds occupancy maps of R robots, built from LiDAR and odometry, with gossip deltas (pure numpy).

Every array has one row per robot held here (a robot process holds one, the twin all N); the arithmetic is
elementwise, so a robot's map is the same bits whichever way it is held."""

from __future__ import annotations

import numpy as np

from zenfleet.config.schema import MappingConfig
from zenfleet.grid import GridSpec

Q_MAX = 127  # quantised log-odds on the wire: int8 in [-127, 127] for [-l_max, l_max]
ROW_CHUNK = 16  # robots integrated together, so that 160 robots cost per robot what 10 do (cache)


class OccupancyMaps:
    def __init__(self, grid: GridSpec, n_rows: int, cfg: MappingConfig):
        self.grid = grid
        self.cfg = cfg
        self.n_rows = n_rows
        self.n_cells = grid.nx * grid.ny
        self.logodds = np.zeros((n_rows, self.n_cells), dtype=np.float32)
        # What each robot last told its neighbours about each cell (0 = nothing: unknown).
        self.sent_q = np.zeros((n_rows, self.n_cells), dtype=np.int8)
        self._patterns: dict[tuple[int, float], _RayPattern] = {}

    def reset(self, rows=slice(None)) -> None:
        self.logodds[rows] = 0.0
        self.sent_q[rows] = 0

    # --- building from scans ---------------------------------------------------------------------------

    def integrate(self, poses: np.ndarray, ranges_m: np.ndarray, max_range_m: float) -> None:
        """Add one scan per robot, ray-cast from its estimated pose (odometry, so drift shows in the map).

        Free space: each beam is sampled every cell_m out to half a cell short of its return (or to max
        range without one), and the cells sampled get l_free. Near the robot the beams crowd together, so
        a fixed pattern keeps only as many beams per ring of radius r as cover it at 1.5 samples per cell
        (measured 1.5 vs 2.9 ms for 10 robots, the free cells within 0.5 %). The cell of each return (a
        quarter cell beyond it) gets l_occ instead. Each cell changes at most once per scan. Rows go in
        chunks that stay in cache (the arithmetic is per row, so chunking changes no bits)."""
        for start in range(0, len(poses), ROW_CHUNK):
            rows = slice(start, start + ROW_CHUNK)
            self._integrate_rows(rows, poses[rows], ranges_m[rows], max_range_m)

    def _integrate_rows(self, rows: slice, poses: np.ndarray, ranges_m: np.ndarray, max_range_m: float) -> None:
        cfg, g = self.cfg, self.grid
        n_rows, n_beams = ranges_m.shape
        pattern = self._pattern(n_beams, max_range_m)
        inv = 1.0 / g.cell_m
        # Per beam, the pattern's samples short of its return form a prefix of the beam's segment.
        counts = np.clip(np.floor(ranges_m * inv - 0.5), 0, pattern.n_rings).astype(np.int64)
        n = pattern.prefix[np.arange(n_beams)[None, :], counts].ravel()
        first = np.repeat(np.cumsum(n) - n, n)
        sample = np.repeat(np.tile(pattern.start, n_rows), n) + (np.arange(len(first)) - first)
        robot = np.repeat(np.repeat(np.arange(n_rows), n_beams), n)
        c = np.cos(poses[:, 2]).astype(np.float32)[robot]
        s = np.sin(poses[:, 2]).astype(np.float32)[robot]
        ox = ((poses[:, 0] - g.x0_m) * inv).astype(np.float32)[robot]
        oy = ((poses[:, 1] - g.y0_m) * inv).astype(np.float32)[robot]
        px, py = pattern.x[sample], pattern.y[sample]
        col = np.floor(ox + c * px - s * py).astype(np.int32)
        row = np.floor(oy + s * px + c * py).astype(np.int32)
        ok = (col >= 0) & (col < g.nx) & (row >= 0) & (row < g.ny)
        free = (robot * self.n_cells + row * g.nx + col)[ok]
        delta = np.zeros((n_rows, self.n_cells), dtype=np.float32)
        delta.reshape(-1)[free] = cfg.l_free
        angles = poses[:, 2:3] + np.arange(n_beams) * (2 * np.pi / n_beams)
        hit = ranges_m < max_range_m
        hit_rows = np.broadcast_to(np.arange(n_rows)[:, None], hit.shape)[hit]
        # A return lies on a surface, often a cell edge (walls are): mark the cell a quarter cell beyond it,
        # inside the object, not whichever side rounding picks.
        reach = ranges_m + g.cell_m / 4
        hx = poses[:, 0:1] + reach * np.cos(angles)
        hy = poses[:, 1:2] + reach * np.sin(angles)
        delta.reshape(-1)[self._flat(hit_rows, hx[hit], hy[hit])] = cfg.l_occ
        np.clip(self.logodds[rows] + delta, -cfg.l_max, cfg.l_max, out=self.logodds[rows])

    def _pattern(self, n_beams: int, max_range_m: float) -> _RayPattern:
        key = (n_beams, max_range_m)
        if self._patterns.get(key) is None:
            self._patterns[key] = _RayPattern(n_beams, max_range_m, self.grid.cell_m)
        return self._patterns[key]

    def _flat(self, rows: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Flat indices into (n_rows * n_cells) of the cells holding points (x, y); points off the map dropped."""
        g = self.grid
        r, c = g.cell_of(np.stack([x, y], axis=-1))
        ok = g.contains(r, c)
        return rows[ok] * self.n_cells + r[ok] * g.nx + c[ok]

    # --- reading ---------------------------------------------------------------------------------------

    def classes(self, rows=slice(None)) -> np.ndarray:
        """(R, cells) int8 (or (cells,) for one row): +1 occupied, -1 free, 0 unknown."""
        th = self.cfg.class_threshold
        L = self.logodds[rows]
        return (L > th).astype(np.int8) - (L < -th).astype(np.int8)

    def sample(self, rows: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """tanh(L / 2) in (-1, 1) at points xy (R, P, 2) for robot rows (R,): -1 free, 0 unknown, +1 occupied.
        Points off the map read +1 (walls are there)."""
        r, c = self.grid.cell_of(xy)
        ok = self.grid.contains(r, c)
        flat = np.where(ok, r * self.grid.nx + c, 0)
        values = np.tanh(self.logodds[rows[:, None], flat] / 2)
        return np.where(ok, values, 1.0)

    def quantized(self, row: int) -> np.ndarray:
        return np.rint(self.logodds[row] * (Q_MAX / self.cfg.l_max)).astype(np.int8)

    # --- gossip ----------------------------------------------------------------------------------------

    def take_delta(self, row: int, max_cells: int) -> tuple[np.ndarray, np.ndarray]:
        """The cells worth telling neighbours: those whose value moved by at least share_threshold since this
        robot last sent them (from its own scans or adopted from others), largest change first (ties: lower
        index), at most `max_cells`. They count as sent; the rest wait for later messages."""
        q = self.quantized(row)
        change = np.abs(q.astype(np.int16) - self.sent_q[row])
        threshold = max(1, int(np.ceil(self.cfg.share_threshold * Q_MAX / self.cfg.l_max)))
        candidates = np.flatnonzero(change >= threshold)
        if len(candidates) > max_cells:
            order = np.lexsort((candidates, -change[candidates]))
            candidates = np.sort(candidates[order[:max_cells]])
        self.sent_q[row, candidates] = q[candidates]
        return candidates.astype(np.uint32), q[candidates]

    def merge(self, row: int, cells: np.ndarray, values_q: np.ndarray) -> int:
        """Adopt a neighbour's value wherever it is more confident than this robot's own (|L| larger). No
        summing, so what a robot hears back from its neighbours never inflates its own belief. Returns the
        number of cells adopted."""
        own_q = np.rint(self.logodds[row, cells] * (Q_MAX / self.cfg.l_max)).astype(np.int16)
        # Compared as sent (quantised): an echo of this robot's own value is never "more confident".
        adopt = np.abs(values_q.astype(np.int16)) > np.abs(own_q)
        self.logodds[row, cells[adopt]] = values_q[adopt].astype(np.float32) * (self.cfg.l_max / Q_MAX)
        return int(adopt.sum())


class _RayPattern:
    """Free-space sample points in the robot frame, in cell units, grouped by beam: ring k (radius k + 0.5
    cells) keeps every stride-th beam, the stride chosen so neighbouring samples on the ring are at most
    1/1.5 cell apart. Beam b's samples are x/y[start[b]:...] by ring; prefix[b, c] counts those of ring < c."""

    def __init__(self, n_beams: int, max_range_m: float, cell_m: float):
        self.n_rings = int(np.ceil(max_range_m / cell_m))
        beams, rings = [], []
        for k in range(self.n_rings):
            stride = max(1, int(n_beams / (2 * np.pi * (k + 0.5) * 1.5)))
            b = np.arange(0, n_beams, stride)
            beams.append(b)
            rings.append(np.full(len(b), k))
        beam, ring = np.concatenate(beams), np.concatenate(rings)
        order = np.lexsort((ring, beam))
        beam, ring = beam[order], ring[order]
        theta = beam * (2 * np.pi / n_beams)
        r = ring + 0.5
        self.x = (r * np.cos(theta)).astype(np.float32)
        self.y = (r * np.sin(theta)).astype(np.float32)
        self.start = np.searchsorted(beam, np.arange(n_beams))
        self.prefix = np.zeros((n_beams, self.n_rings + 1), dtype=np.int64)
        for b in range(n_beams):
            own = ring[beam == b]
            self.prefix[b] = np.searchsorted(own, np.arange(self.n_rings + 1))
