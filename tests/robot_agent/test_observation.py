"""The 81-dim observation: finite, within the documented ranges, and free of ground-truth leaks."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng
from zenfleet.robot_io import observation_spec as spec
from zenfleet.twin.fleet_env import FleetEnv


def test_layout_is_81_contiguous_features():
    assert spec.OBS_DIM == 81
    starts = [spec.SLICES[f.name].start for f in spec.LAYOUT]
    stops = [spec.SLICES[f.name].stop for f in spec.LAYOUT]
    assert starts[0] == 0 and stops[-1] == 81 and starts[1:] == stops[:-1]
    for f in spec.LAYOUT:
        assert f.name in spec.__doc__  # every feature is in the documented table


def test_observations_are_finite_and_within_documented_ranges():
    for kind in ("baseline", "random"):
        cfg = load_config(None, [f"policy.kind={kind}", "seed=4"])
        env = FleetEnv(cfg)
        env.reset(4)
        ctrl = make_controller(cfg, env.n)
        rngs = [robot_rng(4, i) for i in range(env.n)]
        seen = []
        for _ in range(150):
            d = ctrl.decide(env.brains.view(), env.obs, np.stack([r.random(N_UNIFORMS) for r in rngs]))
            env.step_arrays(d.actions, d.intents, d.forget)
            seen.append(env.obs.copy())
        obs = np.stack(seen)
        assert obs.shape[-1] == 81 and obs.dtype == np.float32 and np.isfinite(obs).all()
        assert (obs >= spec.OBS_LOW - 1e-6).all() and (obs <= spec.OBS_HIGH + 1e-6).all()
        assert obs[..., spec.SLICES["action_history"]].sum(-1).max() == 3  # three one-hot actions
        assert obs[-1, :, spec.SLICES["episode_clock"]].max() == np.float32(150 / 1500)


def _run(far_pose, ticks: int, observer: int):
    """MH fleet, fixed actions; robot 9 alone in the NE corner at `far_pose`, the others in the SW. Returns the
    observer's observation and map at every tick."""
    cfg = load_config(None, ["topology.name=mh"])
    env = FleetEnv(cfg)
    poses = np.array([[-4.6 + 0.3 * (i % 4), -4.6 + 0.3 * (i // 4), 0.5] for i in range(10)])
    poses[9] = far_pose
    boxes = np.array([[-1.0, -4.5, 0.0], [-2.0, -4.5, 0.0], [-3.0, -3.5, 0.0], [-1.5, -3.0, 0.0]])
    env.reset(1, options={"robot_poses": poses, "box_poses": boxes})
    obs, maps = [env.obs[observer].copy()], [env.brains.maps.logodds[observer].copy()]
    acts = np.array([0, 1, 2, 3, 4, 0, 1, 3, 2, 3])
    for _ in range(ticks):
        env.step_arrays(acts)
        obs.append(env.obs[observer].copy())
        maps.append(env.brains.maps.logodds[observer].copy())
    return np.stack(obs), np.stack(maps)


def test_a_distant_non_neighbour_does_not_leak_into_the_observation():
    # Robot 0 (module 0) is 3 hops from robot 9 (0-3-8-9) and far beyond LiDAR range of it: moving robot 9
    # changes nothing robot 0 holds until robot 9's news can have travelled the three hops.
    obs_a, map_a = _run((4.5, 4.5, 0.0), 3, observer=0)
    obs_b, map_b = _run((3.9, 4.6, 2.0), 3, observer=0)
    assert np.array_equal(obs_a[:3], obs_b[:3]) and np.array_equal(map_a[:3], map_b[:3])
    # The test can fail: robot 8, robot 9's neighbour, holds the difference as soon as 9's first message lands.
    _, map_c = _run((4.5, 4.5, 0.0), 1, observer=8)
    _, map_d = _run((3.9, 4.6, 2.0), 1, observer=8)
    assert np.array_equal(map_c[0], map_d[0]) and not np.array_equal(map_c[1], map_d[1])


def test_a_fleet_of_one_or_two_reports_absent_neighbours():
    for n in (1, 2):
        env = FleetEnv(load_config(None, [f"world.n_robots={n}", 'topology.name="fc"']))
        env.reset(0)
        for _ in range(3):
            env.step_arrays(np.zeros(n, dtype=np.int64))
        near = env.obs[:, spec.SLICES["neighbours_near"]].reshape(n, 2, 4)
        assert near.shape == (n, 2, 4) and np.isfinite(env.obs).all()
        np.testing.assert_array_equal(near[:, n - 1], np.tile([1.0, 0.0, 0.0, 1.0], (n, 1)))  # the missing slot
        if n == 2:
            assert (near[:, 0, 0] < 1.0).all()  # the other robot is heard


# --- the compiled kernel against the plain numpy reference (the implementation it replaced) ----------------

def reference_observation(brains) -> np.ndarray:
    from zenfleet.robot_agent import observation as ob
    from zenfleet.robot_io.actions import N_ACTIONS

    f, w, poses, tick = brains.frame, brains.cfg.world, brains.odom, brains.tick
    n_rows = len(brains.ids)
    half, size = w.arena.size_m / 2, w.arena.size_m
    obs = np.zeros((n_rows, spec.OBS_DIM))
    s = spec.SLICES
    sector = ob.sector_of_beam(f.lidar_m.shape[1])
    order = np.argsort(sector, kind="stable")
    obs[:, s["lidar_sectors"]] = np.minimum.reduceat(f.lidar_m[:, order], np.searchsorted(
        sector[order], np.arange(spec.N_SECTORS)), axis=1) / w.lidar.max_range_m
    obs[:, s["odom_xy"]] = np.clip(poses[:, :2] / half, -1, 1)
    obs[:, s["odom_heading"]] = np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
    step = w.ctrl_dt_s
    obs[:, s["odom_motion"]] = np.clip(f.odom_delta / [w.robot.forward_speed_mps * step,
                                                       w.robot.turn_rate_radps * step], -1, 1)
    obs[:, s["imu"]] = np.clip(np.column_stack([f.gyro_radps / w.robot.turn_rate_radps,
                                                f.accel_mps2[:, 0] / ob.ACCEL_SCALE_MPS2]), -1, 1)
    hist = np.zeros((n_rows, spec.HISTORY, N_ACTIONS))
    r_idx, h_idx = np.nonzero(brains.history >= 0)
    hist[r_idx, h_idx, brains.history[r_idx, h_idx]] = 1.0
    obs[:, s["action_history"]] = hist.reshape(n_rows, -1)
    obs[:, s["neighbours_heard"]] = np.clip(brains.heard_now / np.maximum(brains.in_degree, 1), 0, 1)[:, None]

    def relative(xy):
        d = xy - poses[:, None, :2]
        return np.hypot(d[..., 0], d[..., 1]), np.arctan2(d[..., 1], d[..., 0]) - poses[:, None, 2]

    memory = brains.cfg.comm.neighbour_memory_ticks
    recent = brains.neighbours.recent(tick, memory)
    recent[np.arange(n_rows), brains.ids] = False
    dist, bearing = relative(brains.neighbours.pose[..., :2])
    dist = np.where(recent, dist, np.inf)
    order = np.argsort(dist, axis=1, kind="stable")[:, :2]
    rows = np.arange(n_rows)[:, None]
    d, b = dist[rows, order], bearing[rows, order]
    age = (tick[:, None] - brains.neighbours.heard_tick[rows, order]) / memory
    present = np.isfinite(d)
    obs[:, s["neighbours_near"]] = np.stack(
        [np.where(present, np.clip(d / size, 0, 1), 1.0), np.where(present, np.cos(b), 0.0),
         np.where(present, np.sin(b), 0.0), np.where(present, np.clip(age, 0, 1), 1.0)], axis=-1).reshape(n_rows, 8)
    c, sn = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    points = np.stack([poses[:, 0:1] + c * ob.PATCH_X - sn * ob.PATCH_Y,
                       poses[:, 1:2] + sn * ob.PATCH_X + c * ob.PATCH_Y], axis=-1)
    g = brains.grid
    pr, pc = g.cell_of(points)
    ok = g.contains(pr, pc)
    values = np.tanh(brains.maps.logodds[np.arange(n_rows)[:, None], np.where(ok, pr * g.nx + pc, 0)] / 2)
    obs[:, s["map_patch"]] = np.where(ok, values, 1.0)
    boxes = brains.boxes
    target = reference_target(boxes, poses, brains.neighbours.pose, recent, spec.box_crew(brains.cfg.policy.target_box))
    has = target >= 0
    k = np.maximum(target, 0)
    box_xy = boxes.xy[np.arange(n_rows), k]
    bd, bb = relative(box_xy[:, None, :])
    bd, bb = bd[:, 0], bb[:, 0]
    b_age = np.clip((tick - boxes.seen_tick[np.arange(n_rows), k]) / ob.BOX_AGE_SCALE_TICKS, 0, 1)
    obs[:, s["target_box"]] = np.column_stack([has.astype(float), np.where(has, np.clip(bd / size, 0, 1), 1.0),
                                               np.where(has, np.cos(bb), 0.0), np.where(has, np.sin(bb), 0.0),
                                               np.where(has, b_age, 1.0)])
    to_goal = boxes.goal_xy[k] - box_xy
    direction = np.arctan2(to_goal[:, 1], to_goal[:, 0]) - poses[:, 2]
    obs[:, s["target_goal"]] = np.column_stack([np.where(has, np.cos(direction), 0.0),
                                                np.where(has, np.sin(direction), 0.0),
                                                np.where(has, np.clip(np.hypot(*to_goal.T) / size, 0, 1), 1.0)])
    obs[:, s["episode_clock"]] = np.minimum(tick / w.episode_steps, 1.0)[:, None]
    return obs.astype(np.float32)


def reference_target(boxes, poses, nb_pose, recent, crew: int) -> np.ndarray:
    """(R,) each row's target box, -1 if none: the nearest known box not believed delivered, and (crew > 0) that
    fewer than `crew` recently heard neighbours are nearer to."""
    d = np.linalg.norm(boxes.xy - poses[:, None, :2], axis=-1)  # (R, boxes)
    ok = (boxes.seen_tick >= 0) & ~boxes.in_goal()
    if crew:
        nb_d = np.linalg.norm(nb_pose[:, :, None, :2] - boxes.xy[:, None, :, :], axis=-1)  # (R, N, boxes)
        ok &= (recent[:, :, None] & (nb_d < d[:, None, :])).sum(axis=1) < crew
    d = np.where(ok, d, np.inf)
    best = d.argmin(axis=1)
    return np.where(np.isfinite(d[np.arange(len(d)), best]), best, -1)


@pytest.mark.parametrize("target_box", ["nearest", "assigned"])
def test_the_observation_kernel_matches_the_numpy_reference(target_box):
    """A baseline episode's observations, every robot and tick: within a float32 step of the reference (the two
    libraries' trigonometry may differ in the last bit), with neighbours, boxes and the map all exercised."""
    cfg = load_config(None, ["policy.kind=baseline", "seed=2", f'policy.target_box="{target_box}"'])
    env = FleetEnv(cfg)
    env.reset(2)
    ctrl = make_controller(cfg, env.n)
    rngs = [robot_rng(2, i) for i in range(env.n)]
    boxes_known = neighbours_heard = 0
    for _ in range(200):
        ref = reference_observation(env.brains)
        assert np.allclose(env.obs, ref, atol=2e-6, rtol=0), np.abs(env.obs - ref).max()
        boxes_known += int(env.obs[:, spec.SLICES["target_box"].start].sum())
        neighbours_heard += int((env.obs[:, spec.SLICES["neighbours_near"].start] < 1).sum())
        d = ctrl.decide(env.brains.view(), env.obs, np.stack([r.random(N_UNIFORMS) for r in rngs]))
        env.step_arrays(d.actions, d.intents, d.forget)
    assert boxes_known > 50 and neighbours_heard > 500


def _target_range_m(target_box: str, nearer_a: int, nearer_b: int) -> float | None:
    """Robot 0 of an FC fleet with boxes A (1 m east) and B (3 m north) known, and `nearer_a` / `nearer_b`
    neighbours heard this tick beside A / B: the range its observation gives to its target box (None: absent)."""
    cfg = load_config(None, ["topology.name=fc", f'policy.target_box="{target_box}"'])
    env = FleetEnv(cfg)
    env.reset(0)
    b = env.brains
    x, y = b.odom[0, 0], b.odom[0, 1]
    b.boxes.xy[0, :2] = [[x + 1.0, y], [x, y + 3.0]]
    b.boxes.seen_tick[0, :2] = b.tick[0]
    b.boxes.seen_tick[0, 2:] = -1
    b.neighbours.heard_tick[0] = -1
    helpers = [(j, b.boxes.xy[0, 0]) for j in range(1, 1 + nearer_a)]
    helpers += [(j, b.boxes.xy[0, 1]) for j in range(5, 5 + nearer_b)]
    for j, (bx, by) in helpers:
        b.neighbours.pose[0, j] = [bx + 0.2, by, 0.0]
        b.neighbours.heard_tick[0, j] = b.tick[0]
    b._observe(np.array([0]))
    box = b.obs[0, spec.SLICES["target_box"]]
    return float(box[1]) * cfg.world.arena.size_m if box[0] else None


def test_the_assigned_box_leaves_a_box_to_the_two_neighbours_nearer_to_it():
    assert _target_range_m("nearest", 2, 0) == pytest.approx(1.0, abs=1e-5)
    assert _target_range_m("assigned", 1, 0) == pytest.approx(1.0, abs=1e-5)  # one partner: a crew of two
    assert _target_range_m("assigned", 2, 0) == pytest.approx(3.0, abs=1e-5)
    assert _target_range_m("assigned", 2, 2) is None  # every known box crewed: explore, as the baseline does
    assert _target_range_m("nearest", 2, 2) == pytest.approx(1.0, abs=1e-5)
