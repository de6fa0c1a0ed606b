"""Odometry with drift, IMU, and the line-of-sight box detector."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.robot_io.actions import Action
from zenfleet.world_server.sensors import WheelOdometry, body_motion, wrap_angle
from zenfleet.world_server.world import World


def test_noise_free_odometry_tracks_the_true_pose(quiet_world_cfg, arena):
    world = World(quiet_world_cfg)
    poses = arena.parked(world.n_robots)
    poses[0] = (0.0, -1.0, 0.5)
    world.reset(3, robot_poses=poses, box_poses=arena.boxes_far())
    rng = np.random.default_rng(0)
    for _ in range(100):  # random driving in open space: no collisions, so no sideways slip
        frame = world.step(arena.only(world, 0, Action(rng.integers(0, 5)))).sensors
    truth = world.robot_poses()
    # Only the transitions between actions (curved for ~30 ms) depart from the mid-heading arc model.
    assert frame.odom_pose[0, :2] == pytest.approx(truth[0, :2], abs=5e-3)
    assert wrap_angle(frame.odom_pose[:, 2] - truth[:, 2]) == pytest.approx(0.0, abs=1e-9)


def test_odometry_does_not_see_sideways_pushes(quiet_world_cfg, arena):
    world = World(quiet_world_cfg)
    poses = arena.parked(world.n_robots)
    poses[0], poses[1] = (0.0, 0.0, np.pi / 2), (-0.3, 0.0, 0.0)  # robot 1 rams robot 0 from the side
    world.reset(0, robot_poses=poses, box_poses=arena.boxes_far())
    acts = arena.only(world, 1, Action.FORWARD)
    for _ in range(10):
        frame = world.step(acts).sensors
    moved = world.robot_poses()[0, 0]
    assert moved > 0.1  # pushed sideways past the tyres' grip
    assert abs(frame.odom_pose[0, 0]) < 0.1 * moved  # wheel encoders measure motion along the heading only


def test_odometry_drifts_with_wheel_scale_error_and_gyro_bias():
    cfg = load_config(None, ["world.odometry.wheel_scale_std=0.02", "world.odometry.noise_std_m_per_sqrt_m=0"]).world
    odo = WheelOdometry(cfg.odometry, cfg.robot.wheel_base_m, 200)
    odo.wheel_scale = 1.0 + np.random.default_rng(0).normal(0, 0.02, size=(200, 2))
    rows = np.arange(200)
    bias = np.random.default_rng(1).normal(0, 0.001, size=200)  # rad per step
    for _ in range(50):  # 3 m straight
        delta = odo.advance(rows, np.full(200, 0.06), np.zeros(200), bias, np.zeros((200, 2)))
    along = odo.pose[:, 0] - 3.0
    assert 0.01 < np.std(along) < 0.1  # ~1.4 % distance error
    assert odo.pose[:, 2] == pytest.approx(50 * bias)  # heading drifts with the gyro bias only
    assert np.std(odo.pose[:, 1]) > 0.01  # and the position follows the drifted heading
    assert delta.shape == (200, 2)


def test_body_motion_measures_along_the_heading():
    prev = np.array([[0.0, 0.0, np.pi / 2]])
    ds, dyaw = body_motion(prev, np.array([[0.0, 0.1, np.pi / 2]]))
    assert ds[0] == pytest.approx(0.1) and dyaw[0] == 0.0
    ds, _ = body_motion(prev, np.array([[0.0, -0.1, np.pi / 2]]))
    assert ds[0] == pytest.approx(-0.1)


def test_imu_reads_yaw_rate_and_acceleration(quiet_world_cfg, arena):
    cfg = load_config(None, ["world.n_robots=1", "world.imu.gyro_noise_std_radps=0",
                             "world.imu.gyro_bias_std_radps=0", "world.imu.accel_noise_std_mps2=0"]).world
    world = World(cfg)
    world.reset(0, robot_poses=[(0.0, 0.0, 1.0)], box_poses=arena.boxes_far())
    frame = arena.run(world, [Action.TURN_LEFT], 3).sensors
    assert frame.gyro_radps[0] == pytest.approx(0.8, rel=1e-3)
    frame = world.step([Action.FORWARD]).sensors
    # From rest to 0.3 m/s within the step: mean forward acceleration 1.5 m/s^2, none sideways.
    assert frame.accel_mps2[0, 0] == pytest.approx(0.3 / 0.2, rel=0.01)
    assert frame.accel_mps2[0, 1] == pytest.approx(0.0, abs=1e-3)  # the turn dies out in ~30 ms


def _detect(arena, cfg, robot_pose, box_xy):
    world = World(cfg)
    boxes = arena.boxes_far()
    boxes[0] = (*box_xy, 0.0)
    poses = arena.parked(cfg.n_robots)
    poses[0] = robot_pose
    frame = world.reset(0, robot_poses=poses, box_poses=boxes)
    return frame


def test_box_in_line_of_sight_is_detected_with_range_and_bearing(quiet_world_cfg, arena):
    frame = _detect(arena, quiet_world_cfg, (0.0, 0.0, 0.0), (1.0, 1.0))
    assert frame.box_visible[0, 0]
    assert frame.box_range_m[0, 0] == pytest.approx(np.sqrt(2), abs=1e-9)
    assert frame.box_bearing_rad[0, 0] == pytest.approx(np.pi / 4, abs=1e-9)


def test_box_behind_a_cylinder_is_not_detected(quiet_world_cfg, arena):
    ob = quiet_world_cfg.obstacles[0]  # (2.6, 1.0)
    frame = _detect(arena, quiet_world_cfg, (ob.x_m - 1.5, ob.y_m, 0.0), (ob.x_m + 0.6, ob.y_m))
    assert not frame.box_visible[0, 0] and frame.box_range_m[0, 0] == 0.0


def test_box_out_of_range_or_field_of_view_is_not_detected(arena):
    cfg = load_config(None, ["world.box_detector.range_m=1.0", "world.box_detector.fov_deg=90"]).world
    assert not _detect(arena, cfg, (0.0, 0.0, 0.0), (1.5, 0.0)).box_visible[0, 0]  # too far
    assert not _detect(arena, cfg, (0.0, 0.0, 0.0), (-0.8, 0.0)).box_visible[0, 0]  # behind
    assert _detect(arena, cfg, (0.0, 0.0, np.pi), (-0.8, 0.0)).box_visible[0, 0]  # turned towards it


def test_sensor_noise_is_applied(arena):
    frame = _detect(arena, load_config(None, []).world, (0.0, 0.0, 0.0), (1.0, 1.0))
    assert frame.box_visible[0, 0]
    assert frame.box_range_m[0, 0] != pytest.approx(np.sqrt(2), abs=1e-9)
    assert frame.box_range_m[0, 0] == pytest.approx(np.sqrt(2), abs=0.2)


def test_per_robot_view(quiet_world_cfg, arena):
    world = World(quiet_world_cfg)
    frame = world.reset(0)
    view = frame.for_robot(4)
    assert view["lidar_m"].shape == (360,) and view["odom_pose"] == pytest.approx(world.robot_poses()[4])
    assert arena.only(world, 4, Action.FORWARD)[4] == Action.FORWARD
