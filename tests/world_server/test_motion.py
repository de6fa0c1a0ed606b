"""The five actions, executed by the velocity servos, move robots as commanded; robots push boxes."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.robot_io.actions import Action
from zenfleet.world_server.world import World

ONE_SECOND = 5  # control steps of 0.2 s


@pytest.fixture(scope="module")
def world():
    return World(load_config(None, ["world.n_robots=3"]).world)


def _start(arena, world, pose=(0.0, 0.0, 0.3)):
    poses = arena.parked(world.n_robots)
    poses[0] = pose
    world.reset(0, robot_poses=poses, box_poses=arena.boxes_far())


def test_forward_one_second_moves_about_0_3_m(world, arena):
    _start(arena, world)
    arena.run(world, arena.only(world, 0, Action.FORWARD), ONE_SECOND)
    x, y, yaw = world.robot_poses()[0]
    travelled = np.hypot(x, y)
    # 0.3 m/s for 1 s minus the servo's ~25 ms rise time: within 3 % of 0.3 m, along the heading.
    assert travelled == pytest.approx(0.3, rel=0.03)
    assert np.arctan2(y, x) == pytest.approx(0.3, abs=1e-3)
    assert yaw == pytest.approx(0.3, abs=1e-3)


def test_turn_left_one_second_turns_about_0_8_rad(world, arena):
    _start(arena, world)
    arena.run(world, arena.only(world, 0, Action.TURN_LEFT), ONE_SECOND)
    x, y, yaw = world.robot_poses()[0]
    assert yaw - 0.3 == pytest.approx(0.8, rel=0.04)  # rise time ~28 ms
    assert np.hypot(x, y) < 1e-3  # turning in place


def test_turn_right_turns_clockwise(world, arena):
    _start(arena, world)
    arena.run(world, arena.only(world, 0, Action.TURN_RIGHT), ONE_SECOND)
    assert world.robot_poses()[0, 2] - 0.3 == pytest.approx(-0.8, rel=0.04)


def test_reverse_moves_backwards(world, arena):
    _start(arena, world)
    arena.run(world, arena.only(world, 0, Action.REVERSE), ONE_SECOND)
    x, y, _ = world.robot_poses()[0]
    heading = np.array([np.cos(0.3), np.sin(0.3)])
    assert np.dot([x, y], heading) == pytest.approx(-0.2, rel=0.04)


def test_stop_holds_still(world, arena):
    _start(arena, world)
    arena.run(world, arena.only(world, 0, Action.STOP), ONE_SECOND)
    assert world.robot_poses()[0] == pytest.approx([0.0, 0.0, 0.3], abs=1e-9)


def test_steady_speed_error_within_1_5_percent(world, arena):
    _start(arena, world, (0.0, -2.0, np.pi / 2))
    arena.run(world, arena.only(world, 0, Action.FORWARD), 10)
    vx, vy, w = world.robot_velocities()[0]
    assert np.hypot(vx, vy) == pytest.approx(0.3, rel=0.015)
    _start(arena, world)
    arena.run(world, arena.only(world, 0, Action.TURN_LEFT), 5)
    assert world.robot_velocities()[0, 2] == pytest.approx(0.8, rel=0.015)


def test_walls_stop_robots(world, arena):
    _start(arena, world, (4.0, 0.0, 0.0))
    arena.run(world, arena.only(world, 0, Action.FORWARD), 30)  # would be 1.8 m past the start
    x = world.robot_poses()[0, 0]
    assert 4.8 < x < 5.0 - 0.105 + 0.01


def _push(arena, n_pushers: int, steps: int) -> float:
    world = World(load_config(None, ["world.n_robots=2"]).world)
    poses = arena.parked(2)
    behind = -1.5 - 0.15 - 0.105 - 0.002
    poses[:n_pushers] = [(behind, 0.0, 0.0)] if n_pushers == 1 else [(behind, -0.11, 0.0), (behind, 0.11, 0.0)]
    boxes = arena.boxes_far()
    boxes[0] = (-1.5, 0.0, 0.0)
    world.reset(0, robot_poses=poses, box_poses=boxes)
    acts = np.array([Action.FORWARD if i < n_pushers else Action.STOP for i in range(2)])
    arena.run(world, acts, steps)
    return world.box_poses()[0, 0] - (-1.5)


def test_a_robot_driving_into_a_box_moves_it(arena):
    moved = _push(arena, 1, 30)
    assert moved > 0.3  # 6 s of pushing


def test_two_robots_push_a_box_faster_than_one(arena):
    one, two = _push(arena, 1, 30), _push(arena, 2, 30)
    assert two > 1.4 * one, (one, two)
