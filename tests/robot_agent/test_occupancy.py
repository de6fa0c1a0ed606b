"""Occupancy maps from scans, gossip deltas and merging (pure numpy)."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.comm.ledger import MessageLedger
from zenfleet.comm.local import LocalTransport
from zenfleet.comm.messages import MessageLimits
from zenfleet.comm.receive import ReceivePath
from zenfleet.config import load_config
from zenfleet.grid import arena_grid
from zenfleet.robot_agent.brain import Decision, RobotBrains
from zenfleet.robot_agent.occupancy import OccupancyMaps
from zenfleet.robot_io.frame import SensorFrame
from zenfleet.topologies import build_topology
from zenfleet.world_server.world import World


def test_scan_marks_free_space_and_the_return(quiet_world_cfg, arena):
    cfg = load_config(None, [])
    world = World(quiet_world_cfg)
    poses = arena.parked(10)
    poses[0] = (1.0, 0.0, 0.0)  # facing the east wall, 4 m away
    frame = world.reset(0, robot_poses=poses, box_poses=arena.boxes_far())
    maps = OccupancyMaps(world.grid, 1, cfg.mapping)
    maps.integrate(frame.odom_pose[:1], frame.lidar_m[:1], 8.0)
    cls = maps.classes(0).reshape(world.grid.shape)
    g = world.grid
    row = int((0.0 - g.y0_m) / g.cell_m)
    for x in (1.5, 2.5, 4.5):
        assert cls[row, int((x - g.x0_m) / g.cell_m)] == -1  # free along beam 0
    assert cls[row, int((5.05 - g.x0_m) / g.cell_m)] == 1  # the wall cell
    assert cls[0, 0] == 0  # never seen: unknown


def test_logodds_accumulate_and_clamp():
    cfg = load_config(None, [])
    grid = arena_grid(cfg.world)
    maps = OccupancyMaps(grid, 1, cfg.mapping)
    pose = np.array([[0.0, 0.0, 0.0]])
    ranges = np.full((1, 360), 2.0)
    for _ in range(30):
        maps.integrate(pose, ranges, 8.0)
    assert maps.logodds.max() == pytest.approx(cfg.mapping.l_max)
    assert maps.logodds.min() == pytest.approx(-cfg.mapping.l_max)


def test_delta_respects_the_cell_limit_largest_change_first_and_is_not_resent():
    cfg = load_config(None, [])
    maps = OccupancyMaps(arena_grid(cfg.world), 1, cfg.mapping)
    maps.logodds[0, :50] = 4.0
    maps.logodds[0, 50:100] = -1.0
    maps.logodds[0, 100:110] = 0.05  # below the share threshold
    cells, q = maps.take_delta(0, 60)
    assert len(cells) == 60
    assert set(range(50)) <= set(cells.tolist())  # the strongest changes go first
    assert (q[np.isin(cells, np.arange(50))] == 127).all()
    cells2, _ = maps.take_delta(0, 1000)
    assert set(cells2.tolist()) == set(range(50, 100)) - set(cells.tolist())  # only what is still unsent
    assert len(maps.take_delta(0, 1000)[0]) == 0


def test_merge_adopts_more_confident_values_only_and_echo_does_not_inflate():
    cfg = load_config(None, [])
    maps = OccupancyMaps(arena_grid(cfg.world), 2, cfg.mapping)
    maps.logodds[0, 10] = 2.0
    cells, q = maps.take_delta(0, 100)
    assert maps.merge(1, cells, q) == 1 and maps.logodds[1, 10] == pytest.approx(2.0, abs=0.04)
    back_cells, back_q = maps.take_delta(1, 100)  # robot 1 forwards what it learned ...
    assert maps.merge(0, back_cells, back_q) == 0  # ... and the echo changes nothing at robot 0
    assert maps.logodds[0, 10] == 2.0
    maps.logodds[1, 20] = 3.0
    assert maps.merge(1, np.array([20], np.uint32), np.array([-30], np.int8)) == 0  # less confident: kept


def _gossip_first_tick(topology: str, observer: int, cell: int, max_ticks: int = 15) -> int:
    """Only robot 0 knows `cell`; robots gossip each tick (messages arrive the next tick). Their scans see
    nothing of the map (they stand far off it), so only messages change it."""
    cfg = load_config(None, [f"topology.name={topology}"])
    topo = build_topology(cfg.topology, 10)
    brains = RobotBrains(cfg, np.arange(10))
    n_beams, n_boxes = cfg.world.lidar.n_beams, len(cfg.world.goal_zones)

    def frame(tick: int) -> SensorFrame:
        return SensorFrame(tick, 0.2 * tick, np.full((10, n_beams), cfg.world.lidar.max_range_m),
                           np.tile([100.0, 100.0, 0.0], (10, 1)), np.zeros((10, 2)), np.zeros(10), np.zeros((10, 2)),
                           np.zeros((10, n_boxes), bool), np.zeros((10, n_boxes)), np.zeros((10, n_boxes)))

    brains.perceive([[] for _ in range(10)], frame(0))
    brains.maps.logodds[0, cell] = 4.0
    grid = arena_grid(cfg.world)
    ledger = MessageLedger(10)
    path = ReceivePath(ledger, MessageLimits(600, grid.nx * grid.ny, 10, 4), 0.01)
    transport = LocalTransport(path, topo.adjacency)
    alive = np.ones(10, dtype=bool)
    for tick in range(max_ticks):
        for i, payload in enumerate(brains.respond(Decision(np.full(10, 3), np.full(10, -1)))):
            transport.publish(i, payload, alive)
        brains.perceive(transport.deliver(tick + 1, alive), frame(tick + 1))
        if brains.maps.logodds[observer, cell] > 1.0:
            return tick + 1
    return -1


def test_map_knowledge_crosses_the_ring_hop_by_hop_and_fc_at_once():
    cell = 5000
    assert _gossip_first_tick("ring", 5, cell) == 5  # five hops away in C10
    assert _gossip_first_tick("ring", 1, cell) == 1
    assert _gossip_first_tick("fc", 5, cell) == 1
    assert _gossip_first_tick("mh", 9, cell) == 3  # 0 -> 3 -> 8 -> 9


def test_scans_inserted_by_threads_give_the_same_bits():
    cfg = load_config(None, [])
    grid = arena_grid(cfg.world)
    rng = np.random.default_rng(11)
    n = 20
    serial, threaded = OccupancyMaps(grid, n, cfg.mapping), OccupancyMaps(grid, n, cfg.mapping, n_threads=2)
    for _ in range(5):
        poses = np.column_stack([rng.uniform(-4, 4, n), rng.uniform(-4, 4, n), rng.uniform(-np.pi, np.pi, n)])
        ranges = rng.uniform(0.2, 9.0, (n, cfg.world.lidar.n_beams))
        rows = rng.permutation(n)[:17]  # some rows only, out of order
        serial.integrate(poses[:17], ranges[:17], cfg.world.lidar.max_range_m, rows)
        threaded.integrate(poses[:17], ranges[:17], cfg.world.lidar.max_range_m, rows)
    assert (serial.logodds != 0).sum() > 1000
    assert np.array_equal(serial.logodds, threaded.logodds)
