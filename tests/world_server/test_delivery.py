"""Delivery: 5 s continuously inside the box's own zone, reset on leaving, counted once; episode ends."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.robot_io.actions import Action
from zenfleet.world_server.delivery import DeliveryTracker, inside_zones
from zenfleet.world_server.world import World

STOP = Action.STOP


def test_tracker_counts_hold_time_in_control_steps():
    t = DeliveryTracker(("red",), hold_steps=25)
    t.reset(np.array([True]))
    for tick in range(1, 25):
        assert t.update(tick, np.array([True])) == []
    events = t.update(25, np.array([True]))
    assert [e["kind"] for e in events] == ["box_delivered"] and t.delivered[0]
    assert t.update(26, np.array([True])) == []  # counted once
    assert [e["kind"] for e in t.update(27, np.array([False]))] == ["box_left_zone"]
    assert t.delivered[0]  # delivery is sticky


def test_tracker_resets_the_timer_on_leaving():
    t = DeliveryTracker(("red",), hold_steps=25)
    t.reset(np.array([False]))
    assert [e["kind"] for e in t.update(1, np.array([True]))] == ["box_entered_zone"]
    for tick in range(2, 20):
        t.update(tick, np.array([True]))
    t.update(20, np.array([False]))
    t.update(21, np.array([True]))
    for tick in range(22, 46):
        assert not t.update(tick, np.array([True]))
    assert t.update(46, np.array([True]))[0]["kind"] == "box_delivered"


def test_inside_zones_uses_each_boxes_own_colour():
    zones = load_config(None, []).world.goal_zones
    xy = np.array([[z.x_m, z.y_m] for z in zones])
    assert inside_zones(xy, zones).all()
    assert not inside_zones(xy[[1, 2, 3, 0]], zones).any()  # every box in another colour's zone


@pytest.fixture(scope="module")
def world():
    return World(load_config(None, ["world.n_robots=2"]).world)


def _boxes_with_red_in_zone(arena, world):
    boxes = arena.boxes_far()
    red = world.cfg.goal_zones[0]
    boxes[0] = (red.x_m, red.y_m, 0.0)
    return boxes


def test_delivered_at_5_s_not_at_4_8_s(world, arena):
    world.reset(0, robot_poses=arena.parked(2), box_poses=_boxes_with_red_in_zone(arena, world))
    stop = np.full(2, STOP)
    result = arena.run(world, stop, 24)  # 4.8 s
    assert not world.delivered[0] and not any(e["kind"] == "box_delivered" for e in result.events)
    result = world.step(stop)  # 5.0 s
    assert world.delivered.tolist() == [True, False, False, False]
    assert result.events == [{"kind": "box_delivered", "tick": 25, "box": "red", "time_s": pytest.approx(5.0)}]
    assert not result.terminated and not result.truncated


def test_leaving_the_zone_resets_the_timer(world, arena):
    world.reset(0, robot_poses=arena.parked(2), box_poses=_boxes_with_red_in_zone(arena, world))
    stop = np.full(2, STOP)
    arena.run(world, stop, 20)
    world.set_box_pose(0, (0.0, 0.0, 0.0))  # out of the zone at 4.0 s
    assert world.step(stop).events[0]["kind"] == "box_left_zone"
    red = world.cfg.goal_zones[0]
    world.set_box_pose(0, (red.x_m, red.y_m, 0.0))  # back in at tick 22
    kinds = [e["kind"] for e in world.step(stop).events]
    assert kinds == ["box_entered_zone"]
    arena.run(world, stop, 24)  # tick 46: inside 24 steps since entering
    assert not world.delivered[0]
    assert world.step(stop).events[0]["kind"] == "box_delivered"


def test_a_box_in_another_colours_zone_is_not_delivered(world, arena):
    boxes = arena.boxes_far()
    green = world.cfg.goal_zones[1]
    boxes[0] = (green.x_m, green.y_m, 0.0)  # red box in the green zone
    world.reset(0, robot_poses=arena.parked(2), box_poses=boxes)
    arena.run(world, np.full(2, STOP), 30)
    assert not world.delivered.any()


def test_all_delivered_terminates_and_the_step_limit_truncates(arena):
    w = World(load_config(None, ["world.n_robots=1"]).world)
    boxes = np.array([(z.x_m, z.y_m, 0.3) for z in w.cfg.goal_zones])
    w.reset(0, robot_poses=arena.parked(1), box_poses=boxes)
    result = arena.run(w, [STOP], 25)
    assert result.terminated and not result.truncated and w.done
    with pytest.raises(RuntimeError, match="reset"):
        w.step([STOP])
    short = World(load_config(None, ["world.n_robots=1", "world.episode_steps=7"]).world)
    short.reset(0)
    results = [short.step([STOP]) for _ in range(7)]
    assert [r.truncated for r in results] == [False] * 6 + [True]
    assert not results[-1].terminated


def test_bad_actions_are_rejected(world):
    world.reset(0)
    for bad in ([0], [0, 5], [0, -1], [0.5, 1], [[0, 1]]):
        with pytest.raises(ValueError):
            world.step(bad)
