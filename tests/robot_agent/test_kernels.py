"""The compiled robot-core kernels against plain numpy references (the implementations they replaced)."""

from __future__ import annotations

import importlib
import types

import numpy as np
import pytest
from numba.core.registry import CPUDispatcher as Dispatcher

from zenfleet.config import load_config
from zenfleet.grid import arena_grid
from zenfleet.metrics import map_accuracy, truth_classes
from zenfleet.robot_agent.occupancy import OccupancyMaps

Q_MAX = 127


# --- numpy references --------------------------------------------------------------------------------------

def reference_integrate(maps: OccupancyMaps, poses, ranges_m, max_range_m) -> None:
    cfg, g = maps.cfg, maps.grid
    n_rows, n_beams = ranges_m.shape
    pattern = maps._pattern(n_beams, max_range_m)
    inv = 1.0 / g.cell_m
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
    delta = np.zeros((n_rows, maps.n_cells), dtype=np.float32)
    delta.reshape(-1)[(robot * maps.n_cells + row * g.nx + col)[ok]] = cfg.l_free
    angles = poses[:, 2:3] + np.arange(n_beams) * (2 * np.pi / n_beams)
    hit = ranges_m < max_range_m
    hit_rows = np.broadcast_to(np.arange(n_rows)[:, None], hit.shape)[hit]
    reach = ranges_m + g.cell_m / 4
    hx = (poses[:, 0:1] + reach * np.cos(angles))[hit]
    hy = (poses[:, 1:2] + reach * np.sin(angles))[hit]
    r, cc = g.cell_of(np.stack([hx, hy], axis=-1))
    inside = g.contains(r, cc)
    delta.reshape(-1)[hit_rows[inside] * maps.n_cells + r[inside] * g.nx + cc[inside]] = cfg.l_occ
    np.clip(maps.logodds + delta, -cfg.l_max, cfg.l_max, out=maps.logodds)


def reference_merge(logodds_row, cells, values_q, l_max) -> int:
    own_q = np.rint(logodds_row[cells] * (Q_MAX / l_max)).astype(np.int16)
    adopt = np.abs(values_q.astype(np.int16)) > np.abs(own_q)
    logodds_row[cells[adopt]] = values_q[adopt].astype(np.float32) * (l_max / Q_MAX)
    return int(adopt.sum())


def reference_take_delta(logodds_row, sent_q_row, threshold, max_cells, l_max):
    q = np.rint(logodds_row * (Q_MAX / l_max)).astype(np.int8)
    change = np.abs(q.astype(np.int16) - sent_q_row)
    candidates = np.flatnonzero(change >= threshold)
    if len(candidates) > max_cells:
        order = np.lexsort((candidates, -change[candidates]))
        candidates = np.sort(candidates[order[:max_cells]])
    sent_q_row[candidates] = q[candidates]
    return candidates.astype(np.uint32), q[candidates]


# --- comparisons -------------------------------------------------------------------------------------------

@pytest.fixture
def maps_pair():
    cfg = load_config(None)
    grid = arena_grid(cfg.world)
    return OccupancyMaps(grid, 6, cfg.mapping), OccupancyMaps(grid, 6, cfg.mapping), cfg


def random_scans(rng, n_rows, n_beams, max_range_m):
    poses = np.column_stack([rng.uniform(-5.5, 5.5, n_rows), rng.uniform(-5.5, 5.5, n_rows),
                             rng.uniform(-np.pi, np.pi, n_rows)])
    ranges = np.where(rng.random((n_rows, n_beams)) < 0.2, max_range_m, rng.uniform(0.05, max_range_m,
                                                                                   (n_rows, n_beams)))
    return poses, ranges


def test_scan_insertion_matches_the_numpy_reference(maps_pair):
    """Over many scans, including poses beside and beyond the walls: the same cells change; values within one
    float32 step (cos/sin of the two libraries may differ in the last bit, moving a sample across a cell edge
    very rarely)."""
    fast, ref, cfg = maps_pair
    lidar = cfg.world.lidar
    rng = np.random.default_rng(3)
    mismatched = 0
    for _ in range(40):
        poses, ranges = random_scans(rng, 6, lidar.n_beams, lidar.max_range_m)
        fast.integrate(poses, ranges, lidar.max_range_m)
        reference_integrate(ref, poses, ranges, lidar.max_range_m)
        mismatched += int((fast.logodds != ref.logodds).sum())
        ref.logodds[:] = fast.logodds  # compare each scan's insertion, not accumulated drift
    assert (fast.logodds != 0).sum() > 10_000
    assert mismatched <= 5, mismatched


def test_merge_matches_the_numpy_reference(maps_pair):
    fast, _, cfg = maps_pair
    rng = np.random.default_rng(4)
    l_max = cfg.mapping.l_max
    for _ in range(50):
        own = rng.uniform(-l_max, l_max, fast.n_cells).astype(np.float32)
        own[rng.random(fast.n_cells) < 0.5] = 0.0
        cells = np.sort(rng.choice(fast.n_cells, 300, replace=False)).astype(np.uint32)
        values = rng.integers(-127, 128, 300).astype(np.int8)
        fast.logodds[0] = own
        ref_row = own.copy()
        assert fast.merge(0, cells, values) == reference_merge(ref_row, cells, values, l_max)
        assert (fast.logodds[0] == ref_row).all()


def test_take_delta_matches_the_numpy_reference_with_ties_at_the_cut(maps_pair):
    fast, _, cfg = maps_pair
    rng = np.random.default_rng(5)
    l_max = cfg.mapping.l_max
    threshold = max(1, int(np.ceil(cfg.mapping.share_threshold * Q_MAX / l_max)))
    for max_cells in (0, 1, 7, 150, 400, 20_000):
        # coarse values: many equal changes, so the cut falls inside a tie
        fast.logodds[0] = rng.integers(-4, 5, fast.n_cells).astype(np.float32) * (l_max / 4)
        fast.sent_q[0] = rng.integers(-127, 128, fast.n_cells).astype(np.int8) * (rng.random(fast.n_cells) < 0.3)
        ref_sent = fast.sent_q[0].copy()
        cells, values = fast.take_delta(0, max_cells)
        ref_cells, ref_values = reference_take_delta(fast.logodds[0].copy(), ref_sent, threshold, max_cells, l_max)
        assert (cells == ref_cells).all() and (values == ref_values).all()
        assert (fast.sent_q[0] == ref_sent).all()
        assert len(cells) == min(max_cells, len(cells)) and cells.dtype == np.uint32


def test_classes_match_numpy(maps_pair):
    fast, _, cfg = maps_pair
    rng = np.random.default_rng(6)
    fast.logodds[:] = rng.uniform(-cfg.mapping.l_max, cfg.mapping.l_max, fast.logodds.shape).astype(np.float32)
    fast.logodds[0, :3] = [cfg.mapping.class_threshold, -cfg.mapping.class_threshold, 0.0]  # the edges: unknown
    th = cfg.mapping.class_threshold
    L = fast.logodds
    assert (fast.classes() == (L > th).astype(np.int8) - (L < -th).astype(np.int8)).all()
    assert (fast.classes(0)[:3] == 0).all() and (fast.classes(2) == fast.classes()[2]).all()


def test_agreement_counts_equal_the_map_accuracy_of_the_class_maps(maps_pair):
    fast, _, cfg = maps_pair
    rng = np.random.default_rng(6)
    l_max, th = cfg.mapping.l_max, cfg.mapping.class_threshold
    fast.logodds[:] = rng.uniform(-l_max, l_max, fast.logodds.shape).astype(np.float32)
    fast.logodds[:, :50] = np.float32(th)  # exactly at the threshold: unknown, as classify says
    fast.logodds[:, 50:100] = 0.0
    truth_grid = rng.random((fast.grid.ny, fast.grid.nx)) < 0.2
    truth = truth_classes(truth_grid)
    expected = map_accuracy(fast.classes(), truth_grid)
    assert (fast.agreeing(slice(None), truth) / truth.size == expected).all()


# --- numba's cache -----------------------------------------------------------------------------------------

KERNEL_MODULES = ("zenfleet.robot_agent.kernels", "zenfleet.robot_agent.observation", "zenfleet.comm.robot_wire",
                  "zenfleet.world_server.raycast")


def _compiled_callees(dispatcher) -> set:
    """The compiled functions a compiled function names (its globals that are numba dispatchers)."""
    names, stack = set(), [dispatcher.py_func.__code__]
    while stack:
        code = stack.pop()
        names.update(code.co_names)
        stack.extend(c for c in code.co_consts if isinstance(c, types.CodeType))
    found = (dispatcher.py_func.__globals__.get(name) for name in names)
    return {f for f in found if isinstance(f, Dispatcher)}


@pytest.mark.parametrize("name", KERNEL_MODULES)
def test_cached_kernels_call_compiled_code_of_their_own_file_only(name):
    """numba's cache is keyed on the calling function's own file: a kernel that called compiled code of another
    file would keep running that code's old version from the cache after it changed."""
    module = importlib.import_module(name)
    kernels_here = [f for f in vars(module).values() if isinstance(f, Dispatcher) and f.py_func.__module__ == name]
    assert kernels_here
    for kernel in kernels_here:
        for callee in _compiled_callees(kernel):
            assert callee.py_func.__module__ == name, (kernel.py_func.__name__, callee.py_func.__qualname__)
