"""The MJCF generated from the config compiles and matches it."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.world_server.mjcf import build_mjcf
from zenfleet.world_server.world import World


@pytest.mark.parametrize("n", [1, 10, 50])
def test_model_compiles_for_fleet_sizes(n):
    world = World(load_config(None, [f"world.n_robots={n}"]).world)
    m = world.model
    assert m.nu == 3 * n  # drive, lateral grip and turn servo per robot
    assert m.nq == 3 * n + 7 * 4  # planar robots, free boxes
    frame = world.reset(seed=1)
    assert frame.lidar_m.shape == (n, 360)
    poses = world.robot_poses()
    d = np.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=2) + np.eye(n) * 10
    assert d.min() >= 2 * 0.105  # no overlap at reset
    world.step(np.zeros(n, dtype=int))


def test_model_follows_the_config():
    cfg = load_config(None, ["world.obstacles.0.radius_m=0.35", "world.box.mass_kg=2.5", "world.robot.mass_kg=1.2",
                             "world.sim_dt_s=0.01"]).world
    m = mujoco.MjModel.from_xml_string(build_mjcf(cfg))
    assert m.geom("obstacle_0").size[0] == pytest.approx(0.35)
    assert m.body("box_red").mass[0] == pytest.approx(2.5)
    assert m.body("robot_0").mass[0] == pytest.approx(1.2)
    assert m.opt.timestep == pytest.approx(0.01)
    assert m.geom("obstacle_0").pos[:2] == pytest.approx([cfg.obstacles[0].x_m, cfg.obstacles[0].y_m])
    zone = cfg.goal_zones[2]
    assert m.geom(f"goal_{zone.colour}").pos[:2] == pytest.approx([zone.x_m, zone.y_m])
    assert m.geom(f"goal_{zone.colour}").contype == 0  # visual only


def test_turtlebot_sized_robots():
    world = World(load_config(None, []).world)
    m = world.model
    g = m.geom("robot_3_chassis")
    assert g.size[0] == pytest.approx(0.105) and 2 * g.size[1] == pytest.approx(0.192)
    assert m.body("robot_3").mass[0] == pytest.approx(1.0)
    assert m.geom("box_blue").size == pytest.approx([0.15, 0.15, 0.15])


def test_robots_touch_through_a_sphere_of_the_chassis_radius_the_chassis_is_sensed():
    """The contact proxy: a sphere of the chassis radius at mid-height, reaching neither above the box nor the
    walls (so in the plane its contacts are the chassis's); the cylinder keeps the mass and is what rays hit."""
    cfg = load_config(None, []).world
    m = World(cfg).model
    chassis, sphere = m.geom("robot_3_chassis"), m.geom("robot_3_contact")
    assert chassis.contype == 0 and chassis.conaffinity == 0 and sphere.contype != 0
    assert sphere.type == mujoco.mjtGeom.mjGEOM_SPHERE and sphere.size[0] == pytest.approx(chassis.size[0])
    assert (sphere.pos == chassis.pos).all()
    centre_z = m.body("robot_3").pos[2]
    assert centre_z + sphere.size[0] < min(2 * cfg.box.size_m / 2, cfg.arena.wall_height_m)
    assert m.geom_group[sphere.id] not in (m.geom_group[chassis.id], 0)  # rays see group 0 only
