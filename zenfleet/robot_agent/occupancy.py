"""Log-odds occupancy maps of R robots, built from LiDAR and odometry, with gossip deltas (kernels: kernels.py).

Every array has one row per robot held here (a robot process holds one, the twin B x N); the kernels work row
by row, so a robot's map is the same bits whichever way it is held."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from zenfleet.config.schema import MappingConfig
from zenfleet.grid import GridSpec
from zenfleet.robot_agent import kernels
from zenfleet.robot_agent.kernels import Q_MAX

MIN_ROWS_PER_THREAD = 8  # fewer, and handing rows to a thread costs more than it saves


class OccupancyMaps:
    def __init__(self, grid: GridSpec, n_rows: int, cfg: MappingConfig, n_threads: int = 1):
        """`n_threads` > 1: scans are inserted by that many threads, each on its own rows (the kernel releases
        the GIL; rows are independent, so the bits do not depend on it)."""
        self.grid = grid
        self.n_threads = n_threads
        self._pool: ThreadPoolExecutor | None = None
        self.cfg = cfg
        self.n_rows = n_rows
        self.n_cells = grid.nx * grid.ny
        self.logodds = np.zeros((n_rows, self.n_cells), dtype=np.float32)
        # What each robot last told its neighbours about each cell (0 = nothing: unknown).
        self.sent_q = np.zeros((n_rows, self.n_cells), dtype=np.int8)
        self._patterns: dict[tuple[int, float], _RayPattern] = {}
        # the kernels' scratch space
        self._scratch = [(np.zeros(self.n_cells + 1, dtype=np.float32), np.zeros(0, dtype=np.int32))
                         for _ in range(n_threads)]  # per thread: a scan's delta, a beam's cells
        self._q = np.zeros(self.n_cells, dtype=np.int8)
        self._change = np.zeros(self.n_cells, dtype=np.uint8)
        # share_threshold in quantised steps (at least one)
        self._share_q = max(1, int(np.ceil(cfg.share_threshold * Q_MAX / cfg.l_max)))

    def reset(self, rows=slice(None)) -> None:
        self.logodds[rows] = 0.0
        self.sent_q[rows] = 0

    # --- building from scans ---------------------------------------------------------------------------

    def integrate(self, poses: np.ndarray, ranges_m: np.ndarray, max_range_m: float, rows=None) -> None:
        """Add one scan per robot (to rows `rows` only, when given), ray-cast from its estimated pose (odometry,
        so drift shows in the map).

        Free space: each beam is sampled every cell_m out to half a cell short of its return (or to max
        range without one), and the cells sampled get l_free. Near the robot the beams crowd together, so
        a fixed pattern keeps only as many beams per ring of radius r as cover it at 1.5 samples per cell
        (the free cells within 0.5 % of sampling every beam). The cell of each return (a quarter cell beyond
        it: a return lies on a surface, often a cell edge, and the cell inside the object is the one to mark)
        gets l_occ instead. Each cell changes at most once per scan."""
        pattern = self._pattern(ranges_m.shape[1], max_range_m)
        need = int(pattern.prefix[:, -1].max())
        self._scratch = [(delta, cells if len(cells) >= need else np.zeros(need, dtype=np.int32))
                         for delta, cells in self._scratch]
        g, cfg = self.grid, self.cfg
        rows = np.arange(len(poses)) if rows is None else np.asarray(rows, dtype=np.int64)
        poses = np.ascontiguousarray(poses, dtype=np.float64)
        ranges_m = np.ascontiguousarray(ranges_m, dtype=np.float64)

        def insert(part: slice, j: int) -> None:
            kernels.integrate_scans(self.logodds, rows[part], poses[part], ranges_m[part], float(max_range_m),
                                    pattern.x, pattern.y, pattern.start, pattern.prefix, pattern.beam_cos,
                                    pattern.beam_sin, g.cell_m, g.x0_m, g.y0_m, g.nx, g.ny, cfg.l_free, cfg.l_occ,
                                    cfg.l_max, *self._scratch[j])

        self._by_rows(insert, len(rows))

    def _by_rows(self, work, n: int) -> None:
        """work(part, j) over rows [0, n) cut into n_threads parts (part j on thread j, with scratch j), or in
        one part here when there are too few rows for threads to pay."""
        k = min(self.n_threads, n // MIN_ROWS_PER_THREAD)
        if k <= 1:
            work(slice(None), 0)
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.n_threads, thread_name_prefix="maps")
        bounds = np.linspace(0, n, k + 1).astype(int)
        for done in [self._pool.submit(work, slice(bounds[j], bounds[j + 1]), j) for j in range(k)]:
            done.result()

    def _pattern(self, n_beams: int, max_range_m: float) -> _RayPattern:
        key = (n_beams, max_range_m)
        if self._patterns.get(key) is None:
            self._patterns[key] = _RayPattern(n_beams, max_range_m, self.grid.cell_m)
        return self._patterns[key]

    # --- reading ---------------------------------------------------------------------------------------

    def classes(self, rows=slice(None)) -> np.ndarray:
        """(R, cells) int8 (or (cells,) for one row): +1 occupied, -1 free, 0 unknown."""
        L = self.logodds[rows]
        one = L.ndim == 1
        L = np.atleast_2d(L)
        out = np.empty(L.shape, dtype=np.int8)
        kernels.classify(L, self.cfg.class_threshold, out)
        return out[0] if one else out

    def agreeing(self, rows: slice, truth: np.ndarray) -> np.ndarray:
        """(R,) per row: how many cells it classifies as `truth` (cells,) int8 of +1 / -1 (classes(rows) == truth,
        counted without building the class maps)."""
        L = self.logodds[rows]
        out = np.empty(len(L), dtype=np.int64)
        kernels.count_agreeing(L, self.cfg.class_threshold, np.ascontiguousarray(truth, dtype=np.int8), out)
        return out

    def quantized(self, row: int) -> np.ndarray:
        return np.rint(self.logodds[row] * (Q_MAX / self.cfg.l_max)).astype(np.int8)

    # --- gossip ----------------------------------------------------------------------------------------

    def take_delta(self, row: int, max_cells: int) -> tuple[np.ndarray, np.ndarray]:
        """The cells worth telling neighbours: those whose value moved by at least share_threshold since this
        robot last sent them (from its own scans or adopted from others), largest change first (ties: lower
        index), at most `max_cells`, in index order. They count as sent; the rest wait for later messages.
        A robot's message takes its delta from take_deltas (every row at once)."""
        cells, values = np.zeros(max_cells, dtype=np.uint32), np.zeros(max_cells, dtype=np.int8)
        n = kernels.take_delta(self.logodds[row], self.sent_q[row], self._share_q, max_cells, self.cfg.l_max,
                               self._q, self._change, cells, values)
        return cells[:n], values[:n]

    def take_deltas(self, rows: np.ndarray, max_cells: np.ndarray, cells: np.ndarray, values: np.ndarray,
                    counts: np.ndarray) -> None:
        """take_delta of each of `rows` (distinct), with its own max_cells, into cells[k] / values[k] (R, at
        least max(max_cells)) and counts[k]: every row in one kernel call."""
        kernels.take_deltas(self.logodds, self.sent_q, rows, max_cells, self._share_q, self.cfg.l_max, self._q,
                            self._change, cells, values, counts)

    def merge(self, row: int, cells: np.ndarray, values_q: np.ndarray) -> int:
        """Adopt a neighbour's value wherever it is more confident than this robot's own (|L| larger). No
        summing, so what a robot hears back from its neighbours never inflates its own belief. Compared as
        sent (quantised): an echo of this robot's own value is never "more confident". Cells in any order
        (take_delta sends them increasing; the decoder does not insist: a cell listed twice is merged twice, the
        more confident value winning). Returns the number of cells adopted."""
        return kernels.merge_cells(self.logodds[row], cells, values_q, self.cfg.l_max)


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
        angles = np.arange(n_beams) * (2 * np.pi / n_beams)
        self.beam_cos, self.beam_sin = np.cos(angles), np.sin(angles)
        self.prefix = np.zeros((n_beams, self.n_rings + 1), dtype=np.int64)
        for b in range(n_beams):
            own = ring[beam == b]
            self.prefix[b] = np.searchsorted(own, np.arange(self.n_rings + 1))
