"""The numba ray caster against MuJoCo's batch ray (the reference): same distances, same geoms, every ray."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.world_server import sensors
from zenfleet.world_server.mjcf import GROUP_SOLID
from zenfleet.world_server.raycast import SolidGeoms
from zenfleet.world_server.world_batch import WorldBatch


def _world(n_worlds: int = 1, *overrides: str) -> WorldBatch:
    return WorldBatch(load_config(None, ["world.n_robots=10", *overrides]).world, n_worlds=n_worlds)


def _origins(w: WorldBatch) -> tuple[np.ndarray, np.ndarray]:
    """LiDAR origins (W, N, 3) and headings (W, N), as WorldBatch._cast places them."""
    poses = w.robot_poses(wrap=False)
    origins = np.empty(poses.shape)
    origins[..., :2] = poses[..., :2]
    origins[..., 2] = w.cfg.lidar.height_m
    return origins, poses[..., 2].copy()


def _box_dirs(w: WorldBatch) -> np.ndarray:
    """(W, N, boxes, 3) unit horizontal vectors from each robot to each box centre, as _cast computes them."""
    poses, box_xy = w.robot_poses(wrap=False), w.box_poses()[..., :2]
    to_box = box_xy[:, None, :, :] - poses[:, :, None, :2]
    out = np.zeros((*to_box.shape[:3], 3))
    out[..., :2] = to_box / np.maximum(np.linalg.norm(to_box, axis=-1, keepdims=True), 1e-9)
    return out


def _mujoco(w: WorldBatch, n_beams: int, extra: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo's answer (W, N, n_beams + K) for the beams and the extra rays, in one batch ray call as _cast makes."""
    origins, yaw = _origins(w)
    n_worlds, n = yaw.shape
    vec = np.zeros((n_worlds, n, n_beams + extra.shape[2], 3))
    angles = sensors.beam_angles(n_beams) + yaw[..., None]
    vec[..., :n_beams, 0], vec[..., :n_beams, 1] = np.cos(angles), np.sin(angles)
    vec[..., n_beams:, :] = extra
    pnt = np.broadcast_to(origins[:, :, None, :], vec.shape)
    groups = np.zeros(6, dtype=np.uint8)
    groups[GROUP_SOLID] = 1
    exclude = np.broadcast_to(np.repeat(_bodies(w), vec.shape[2]), (n_worlds, n * vec.shape[2]))
    dist, geom = w.batch.ray(pnt.reshape(n_worlds, -1, 3), vec.reshape(n_worlds, -1, 3), geomgroup=groups,
                             bodyexclude=exclude)
    return dist.reshape(vec.shape[:3]), geom.reshape(vec.shape[:3])


def _bodies(w: WorldBatch) -> np.ndarray:
    return np.array([w.model.body(f"robot_{i}").id for i in range(w.n_robots)])


def _kernel(w: WorldBatch, n_beams: int, extra: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    solids = SolidGeoms.from_model(w.model)
    origins, yaw = _origins(w)
    pos, mat = solids.poses(w.batch.bind("qpos"))
    dist = np.empty((*yaw.shape, n_beams + extra.shape[2]))
    geom = np.empty(dist.shape, dtype=np.int32)
    solids.cast(pos, mat, origins, yaw, n_beams, extra, _bodies(w), dist, geom)
    return dist, geom


def _assert_same(w: WorldBatch, n_beams: int | None = None, extra: np.ndarray | None = None):
    n_beams = w.cfg.lidar.n_beams if n_beams is None else n_beams
    extra = _box_dirs(w) if extra is None else extra
    ref_dist, ref_geom = _mujoco(w, n_beams, extra)
    dist, geom = _kernel(w, n_beams, extra)
    np.testing.assert_array_equal(geom, ref_geom)
    assert np.abs(dist - ref_dist).max() < 1e-9
    assert ((dist < 0) == (geom < 0)).all()
    return dist, geom


def _tilt(w: WorldBatch, b: int, k: int, axis, angle: float, scale: float = 1.0) -> None:
    """Tilt box k of world b about `axis` (a quaternion scaled by `scale`: MuJoCo normalises it)."""
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, np.asarray(axis, float) / np.linalg.norm(axis), angle)
    qpos = w.batch.bind("qpos")
    qpos[b, w._box_q[k][3:]] = quat * scale
    w.batch.forward([b])


def test_random_episodes_match_mujoco_ray_for_ray():
    w = _world(3)
    w.reset([0, 7, 42])
    rng = np.random.default_rng(3)
    _assert_same(w)
    for tick in range(12):
        w.step(rng.integers(0, 5, (3, 10)))
        if tick % 4 == 3:
            _assert_same(w)
    # what WorldBatch._cast returns: raw ranges and line of sight to each box
    dist, geom = _kernel(w, w.cfg.lidar.n_beams, _box_dirs(w))
    raw, box_hit = w._cast(w.robot_poses(wrap=False), w.box_poses()[..., :2])
    nb = w.cfg.lidar.n_beams
    np.testing.assert_array_equal(dist[..., :nb].reshape(raw.shape), raw)
    np.testing.assert_array_equal((geom[..., nb:] == w._box_geom).reshape(box_hit.shape), box_hit)


def test_tilted_boxes_and_3d_rays_match_mujoco():
    w = _world(2)
    w.reset([5, 6])
    for k, (axis, angle) in enumerate([((1, 0, 0), 0.2), ((1, 1, 0.3), -0.35), ((0, 1, 0), 0.05), ((1, 2, 3), 0.6)]):
        _tilt(w, 0, k, axis, angle, scale=1.0 if k % 2 else 1.003)
    _tilt(w, 1, 2, (0.3, -1, 0), 0.4)
    _assert_same(w)
    solids = SolidGeoms.from_model(w.model)
    pos, mat = solids.poses(w.batch.bind("qpos"))
    d = mujoco.MjData(w.model)
    for b in range(2):  # the same poses as MuJoCo's own kinematics, to the bit
        d.qpos[:] = w.batch.bind("qpos")[b]
        mujoco.mj_kinematics(w.model, d)
        np.testing.assert_array_equal(pos[b], d.geom_xpos[solids.geom_id])
        np.testing.assert_array_equal(mat[b], d.geom_xmat[solids.geom_id])
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(2, 10, 64, 3))  # off the horizontal: caps, box tops and bottoms, tilted faces
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    _assert_same(w, extra=dirs)


@pytest.mark.parametrize("n_beams", [1, 7, 1000])
def test_other_beam_counts_match_mujoco(n_beams):
    w = _world(1)
    w.reset([11])
    _assert_same(w, n_beams=n_beams)


def test_hand_made_cases_match_mujoco(arena):
    w = _world(1, "world.obstacles.0.height_m=0.17")  # the beams' plane is obstacle 0's top face
    r = w.cfg.robot.radius_m
    robots = arena.parked(10)
    robots[0] = (4.7, 4.7, math.pi / 4)  # beam 0 at the north-east inner corner
    robots[1] = (0.0, 0.0, 0.0)  # touching robot 2
    robots[2] = (2 * r, 0.0, 0.5)
    robots[3] = (0.0, 1.0, 0.0)  # its origin inside robot 4's chassis
    robots[4] = (0.05, 1.0, 0.0)
    ob = w.cfg.obstacles[1]  # beam 0 tangent to obstacle 1's side
    robots[5] = (ob.x_m + 1.0, ob.y_m - ob.radius_m, math.pi)
    ob0 = w.cfg.obstacles[0]  # grazing obstacle 0's top edge
    robots[6] = (ob0.x_m - 1.0, ob0.y_m, 0.0)
    robots[7] = (-4.9, 0.0, math.pi)  # beam 0 square onto the west wall, 0.1 m away
    w.reset([0], robot_poses=robots[None], box_poses=arena.boxes_far()[None])
    dist, geom = _assert_same(w)
    m = w.model
    assert geom[0, 0, 0] in (m.geom("wall_north").id, m.geom("wall_east").id)
    assert dist[0, 0, 0] == pytest.approx(0.3 * math.sqrt(2))
    assert geom[0, 1, 0] == m.geom("robot_2_chassis").id and dist[0, 1, 0] == pytest.approx(r)
    assert geom[0, 3, 0] == m.geom("robot_4_chassis").id and dist[0, 3, 0] == pytest.approx(0.05 + r)  # exit
    assert geom[0, 6, 0] == m.geom("obstacle_0").id and dist[0, 6, 0] == pytest.approx(1.0 - ob0.radius_m)
    assert geom[0, 7, 0] == m.geom("wall_west").id and dist[0, 7, 0] == pytest.approx(0.1)
    for eps in (1e-12, 1e-9, 0.0, -1e-9, -1e-12):  # the tangent beam swept across the cylinder's edge
        robots[5, 1] = ob.y_m - ob.radius_m + eps
        w.reset([0], robot_poses=robots[None], box_poses=arena.boxes_far()[None])
        _assert_same(w)


def test_unsupported_geoms_and_bodies_are_refused():
    sphere = '<mujoco><worldbody><geom type="sphere" size="0.1"/></worldbody></mujoco>'
    with pytest.raises(ValueError, match="neither box nor cylinder"):
        SolidGeoms.from_model(mujoco.MjModel.from_xml_string(sphere))
    pitching = ('<mujoco><worldbody><body><joint type="hinge" axis="1 0 0"/><geom type="box" size="0.1 0.1 0.1"/>'
                '</body></worldbody></mujoco>')
    with pytest.raises(ValueError, match="neither free nor planar"):
        SolidGeoms.from_model(mujoco.MjModel.from_xml_string(pitching))
    hidden = ('<mujoco><worldbody><geom type="sphere" size="0.1" group="2"/>'
              '<geom type="box" size="1 1 1" rgba="1 1 1 0"/></worldbody></mujoco>')
    assert len(SolidGeoms.from_model(mujoco.MjModel.from_xml_string(hidden)).geom_id) == 0  # other group, invisible
