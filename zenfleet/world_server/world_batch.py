"""B arenas stepped together on MuJoCo's batch thread pool: physics, sensors and task rules, vectorised.

World b of a batch behaves bit for bit like a single World reset with the same seed: physics rows are
independent, every world draws its noise from its own generators, and all arithmetic is elementwise."""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import mujoco.batch as mjbatch
import numpy as np

from zenfleet.config.schema import WorldConfig
from zenfleet.grid import GridSpec, arena_grid
from zenfleet.robot_io.actions import action_velocities, check_actions
from zenfleet.robot_io.frame import SensorFrame
from zenfleet.world_server import layout, sensors
from zenfleet.world_server.delivery import DeliveryTracker, inside_zones
from zenfleet.world_server.ground_truth import Disc, Footprint, OrientedBox, rasterize
from zenfleet.world_server.mjcf import GROUP_SOLID, box_name, build_mjcf, robot_name
from zenfleet.world_server.raycast import SolidGeoms

PHASES = ("physics", "lidar", "sensors", "task")


@dataclass(frozen=True)
class BatchStepResult:
    sensors: SensorFrame  # arrays (B, N, ...)
    events: list[list[dict]]  # per world: box_entered_zone, box_left_zone, box_delivered
    terminated: np.ndarray  # (B,) every box delivered
    truncated: np.ndarray  # (B,) the step limit came first


class WorldBatch:
    """`n_worlds` independent arenas of one config, reset and stepped together."""

    def __init__(self, cfg: WorldConfig, n_worlds: int = 1, n_threads: int = 1):
        self.cfg = cfg
        self.n_worlds = n_worlds
        self.n_robots = cfg.n_robots
        self.box_colours = tuple(z.colour for z in cfg.goal_zones)
        self.n_boxes = len(self.box_colours)
        self.mjcf = build_mjcf(cfg)
        self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        m = self.model
        self.batch = mjbatch.Batch(m, nsim=n_worlds, nthread=n_threads)
        self._qpos, self._qvel, self._ctrl = (self.batch.bind(f) for f in ("qpos", "qvel", "ctrl"))
        robots = range(self.n_robots)
        q0 = np.array([m.joint(f"{robot_name(i)}_x").qposadr[0] for i in robots])
        v0 = np.array([m.joint(f"{robot_name(i)}_x").dofadr[0] for i in robots])
        self._robot_q = q0[:, None] + np.arange(3)  # (N, 3): x, y, yaw
        self._robot_v = v0[:, None] + np.arange(3)
        self._robot_body = np.array([m.body(robot_name(i)).id for i in robots])
        b0 = np.array([m.joint(f"{box_name(c)}_free").qposadr[0] for c in self.box_colours])
        self._box_q = b0[:, None] + np.arange(7)  # (B, 7): x, y, z, qw, qx, qy, qz
        bv = np.array([m.joint(f"{box_name(c)}_free").dofadr[0] for c in self.box_colours])
        self._box_v = bv[:, None] + np.arange(6)
        self._box_geom = np.array([m.geom(box_name(c)).id for c in self.box_colours])
        act = np.array([[m.actuator(f"{robot_name(i)}_{k}").id for k in ("drive", "grip", "turn")] for i in robots])
        self._act_drive, self._act_grip, self._act_turn = act.T
        self._velocity_table = action_velocities(cfg.robot)
        # LiDAR and the box detector's sight lines: cast by our kernel on the solid geoms, as mj_ray would
        self._solids = SolidGeoms.from_model(m)
        n_solid, n_rays = len(self._solids.geom_id), cfg.lidar.n_beams + self.n_boxes
        self._geom_pos, self._geom_mat = np.empty((n_worlds, n_solid, 3)), np.empty((n_worlds, n_solid, 9))
        self._lidar_origin = np.full((n_worlds, self.n_robots, 3), cfg.lidar.height_m)
        self._sight_dirs = np.zeros((n_worlds, self.n_robots, self.n_boxes, 3))
        self._ray_dist = np.empty((n_worlds, self.n_robots, n_rays))
        self._ray_geom = np.empty((n_worlds, self.n_robots, n_rays), dtype=np.int32)
        self.grid: GridSpec = arena_grid(cfg)
        self.ground_truth_map = rasterize(static_footprints(m), self.grid)
        n_all = n_worlds * self.n_robots
        self.odometry = sensors.WheelOdometry(cfg.odometry, cfg.robot.wheel_base_m, n_all)
        self.imu = sensors.Imu(cfg.imu, n_all)
        self.delivery = [DeliveryTracker(self.box_colours, cfg.delivery_hold_steps) for _ in range(n_worlds)]
        self.profile = {phase: 0.0 for phase in PHASES} | {"ticks": 0}
        self.tick = np.full(n_worlds, -1, dtype=np.int64)  # -1: no episode until reset
        self.done = np.ones(n_worlds, dtype=bool)
        self._sensor_rng: list[np.random.Generator | None] = [None] * n_worlds
        self._last_frame: SensorFrame | None = None

    # --- episodes --------------------------------------------------------------------------------------

    def reset(self, seeds: Sequence[int], ids: Sequence[int] | None = None, robot_poses=None, box_poses=None
              ) -> SensorFrame:
        """Reset worlds `ids` (default: all) with one seed each; returns the whole batch's frame at that point.

        Layouts are seeded (or given: robot_poses (len(ids), N, 3), box_poses (len(ids), B, 3))."""
        ids = list(range(self.n_worlds)) if ids is None else [int(i) for i in ids]
        if len(seeds) != len(ids):
            raise ValueError(f"need one seed per world reset ({len(ids)}), got {len(seeds)}")
        self.batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        for j, (b, seed) in enumerate(zip(ids, seeds, strict=True)):
            layout_seq, drift_seq, sensor_seq = np.random.SeedSequence(int(seed)).spawn(3)
            layout_rng = np.random.default_rng(layout_seq)
            boxes = (layout.sample_box_poses(layout_rng, self.cfg) if box_poses is None
                     else np.asarray(box_poses[j], float))
            if boxes.shape != (self.n_boxes, 3):
                raise ValueError(f"box poses must have shape ({self.n_boxes}, 3), got {boxes.shape}")
            half_diag = self.cfg.box.size_m * math.sqrt(2) / 2
            robots = (layout.sample_start_poses(layout_rng, self.cfg, [(x, y, half_diag) for x, y, _ in boxes])
                      if robot_poses is None else np.asarray(robot_poses[j], float))
            if robots.shape != (self.n_robots, 3):
                raise ValueError(f"robot poses must have shape ({self.n_robots}, 3), got {robots.shape}")
            for k, pose in enumerate(boxes):
                self._write_box(b, k, pose)
            self._qpos[b, self._robot_q] = robots
            drift_rng = np.random.default_rng(drift_seq)
            rows = self._rows(b)
            self.odometry.pose[rows] = robots
            self.odometry.wheel_scale[rows] = 1.0 + drift_rng.normal(0.0, self.cfg.odometry.wheel_scale_std,
                                                                     size=(self.n_robots, 2))
            self.imu.gyro_bias[rows] = drift_rng.normal(0.0, self.cfg.imu.gyro_bias_std_radps, size=self.n_robots)
            self._sensor_rng[b] = np.random.default_rng(sensor_seq)
            self.delivery[b].reset(inside_zones(self.box_poses()[b, :, :2], self.cfg.goal_zones))
            self.tick[b] = 0
            self.done[b] = False
        self.batch.forward(ids)
        still = np.zeros((self.n_worlds, self.n_robots, 3))
        return self._sense(None, still, still, ids)

    def step(self, actions) -> BatchStepResult:
        """One discrete action per robot per world ((B, N) ints) for ctrl_dt_s."""
        if self.done.any():
            raise RuntimeError(f"worlds {np.flatnonzero(self.done).tolist()} are done (or never reset): reset them")
        arr = np.asarray(actions)
        if arr.shape != (self.n_worlds, self.n_robots):
            raise ValueError(f"expected actions of shape ({self.n_worlds}, {self.n_robots}), got {arr.shape}")
        acts = np.stack([check_actions(a, self.n_robots) for a in arr])
        t0 = time.perf_counter()
        cmd = self._velocity_table[acts]  # (B, N, 2)
        self._ctrl[:, self._act_drive] = cmd[..., 0]
        self._ctrl[:, self._act_grip] = 0.0
        self._ctrl[:, self._act_turn] = cmd[..., 1]
        prev_pose = self.robot_poses(wrap=False)
        prev_vel = self.robot_velocities()
        self.batch.step(nstep=self.cfg.substeps)
        self.tick += 1
        self.profile["physics"] += time.perf_counter() - t0
        pose = self.robot_poses(wrap=False)
        motion = sensors.body_motion(prev_pose.reshape(-1, 3), pose.reshape(-1, 3))
        frame = self._sense(motion, prev_vel, self.robot_velocities(), range(self.n_worlds))
        t0 = time.perf_counter()
        box_xy = self.box_poses()[..., :2]
        events = []
        for b, tracker in enumerate(self.delivery):
            world_events = tracker.update(int(self.tick[b]), inside_zones(box_xy[b], self.cfg.goal_zones))
            for event in world_events:
                event["time_s"] = float(self.tick[b]) * self.cfg.ctrl_dt_s
            events.append(world_events)
        terminated = np.array([t.delivered.all() for t in self.delivery])
        truncated = ~terminated & (self.tick >= self.cfg.episode_steps)
        self.done = terminated | truncated
        self.profile["task"] += time.perf_counter() - t0
        self.profile["ticks"] += 1
        return BatchStepResult(frame, events, terminated, truncated)

    # --- sensing ---------------------------------------------------------------------------------------

    def _sense(self, motion, prev_vel: np.ndarray, vel: np.ndarray, fresh: Sequence[int] | range) -> SensorFrame:
        """Readings of every world; only worlds in `fresh` draw noise and advance odometry (a reset touches
        only the worlds it resets, the others keep their last frame)."""
        t0 = time.perf_counter()
        cfg, n, nb = self.cfg, self.n_robots, self.n_boxes
        poses = self.robot_poses(wrap=False)
        box_xy = self.box_poses()[..., :2]
        box_range, box_bearing = sensors.box_geometry(poses.reshape(-1, 3), np.repeat(box_xy, n, axis=0))
        raw_lidar, box_hit = self._cast(poses, box_xy)
        t1 = time.perf_counter()
        noise = self._draw_noise(fresh)
        lidar = sensors.finish_lidar(raw_lidar, cfg.lidar, noise["lidar"], noise["dropout"])
        rows = np.concatenate([np.arange(self.n_robots) + b * self.n_robots for b in fresh])
        yaw = poses.reshape(-1, 3)[:, 2]
        mean_rate = np.zeros(self.n_worlds * n) if motion is None else motion[1] / cfg.ctrl_dt_s
        gyro, accel = self.imu.read(mean_rate, prev_vel.reshape(-1, 3)[:, :2], vel.reshape(-1, 3)[:, :2], yaw,
                                    cfg.ctrl_dt_s, noise["gyro"], noise["accel"])
        delta = np.zeros((self.n_worlds * n, 2))
        if motion is not None:
            delta[rows] = self.odometry.advance(rows, motion[0][rows], motion[1][rows],
                                                gyro[rows] * cfg.ctrl_dt_s, noise["wheels"][rows])
        visible = sensors.box_candidates(box_range, box_bearing, cfg.box_detector) & box_hit
        det_range, det_bearing = sensors.noisy_detections(box_range, box_bearing, visible, noise["box_range"],
                                                          noise["box_bearing"])
        odom = self.odometry.pose.copy()
        odom[:, 2] = sensors.wrap_angle(odom[:, 2])
        shape = (self.n_worlds, n)
        frame = SensorFrame(
            self.tick.copy(), self.tick * cfg.ctrl_dt_s, lidar.reshape(*shape, -1), odom.reshape(*shape, 3),
            delta.reshape(*shape, 2), gyro.reshape(shape), accel.reshape(*shape, 2), visible.reshape(*shape, nb),
            det_range.reshape(*shape, nb), det_bearing.reshape(*shape, nb),
        )
        if self._last_frame is not None and len(fresh) < self.n_worlds:
            keep = np.setdiff1d(np.arange(self.n_worlds), np.asarray(fresh, dtype=int))
            for name in SensorFrame.ARRAYS:
                getattr(frame, name)[keep] = getattr(self._last_frame, name)[keep]
        self._last_frame = frame
        self.profile["lidar"] += t1 - t0
        self.profile["sensors"] += time.perf_counter() - t1
        return frame

    def _draw_noise(self, fresh) -> dict[str, np.ndarray]:
        """Every noise sample of one step, drawn world by world from each world's own generator, always in the
        same order and amount whatever the world's state, so worlds are independent of each other."""
        cfg, n, nb, beams = self.cfg, self.n_robots, self.n_boxes, self.cfg.lidar.n_beams
        out = {
            "lidar": np.zeros((self.n_worlds * n, beams)), "dropout": np.ones((self.n_worlds * n, beams)),
            "wheels": np.zeros((self.n_worlds * n, 2)), "gyro": np.zeros(self.n_worlds * n),
            "accel": np.zeros((self.n_worlds * n, 2)), "box_range": np.zeros((self.n_worlds * n, nb)),
            "box_bearing": np.zeros((self.n_worlds * n, nb)),
        }
        for b in fresh:
            rng, rows = self._sensor_rng[b], self._rows(b)
            out["lidar"][rows] = rng.normal(0.0, cfg.lidar.noise_std_m, size=(n, beams))
            if cfg.lidar.dropout_prob > 0:
                out["dropout"][rows] = rng.random((n, beams))
            out["wheels"][rows] = rng.standard_normal((n, 2))
            out["gyro"][rows] = rng.normal(0.0, cfg.imu.gyro_noise_std_radps, size=n)
            out["accel"][rows] = rng.normal(0.0, cfg.imu.accel_noise_std_mps2, size=(n, 2))
            out["box_range"][rows] = rng.normal(0.0, cfg.box_detector.range_noise_std_m, size=(n, nb))
            out["box_bearing"][rows] = rng.normal(0.0, cfg.box_detector.bearing_noise_std_rad, size=(n, nb))
        return out

    def _cast(self, poses: np.ndarray, box_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw LiDAR distances (B*N, beams) and line of sight to each box centre (B*N, boxes), for every beam of
        every robot of every world in one kernel call (zenfleet.world_server.raycast: what MuJoCo's ray casting
        returns, bit for bit, ~8x faster: it casts each robot's fan against the few geoms in each beam's way).
        Each ray ignores its own robot's body; -1 means no hit."""
        nbeam = self.cfg.lidar.n_beams
        self._lidar_origin[..., :2] = poses[..., :2]
        to_box = box_xy[:, None, :, :] - poses[:, :, None, :2]  # (B, N, boxes, 2)
        self._sight_dirs[..., :2] = to_box / np.maximum(np.linalg.norm(to_box, axis=-1, keepdims=True), 1e-9)
        self._solids.poses(self._qpos, self._geom_pos, self._geom_mat)  # from the current qpos, as mj_ray does
        self._solids.cast(self._geom_pos, self._geom_mat, self._lidar_origin, poses[..., 2], nbeam, self._sight_dirs,
                          self._robot_body, self._ray_dist, self._ray_geom)
        dist = self._ray_dist.reshape(self.n_worlds * self.n_robots, -1)
        geom = self._ray_geom.reshape(self.n_worlds * self.n_robots, -1)
        return dist[:, :nbeam], geom[:, nbeam:] == self._box_geom[None, :]

    # --- ground truth ----------------------------------------------------------------------------------

    def robot_poses(self, wrap: bool = True) -> np.ndarray:
        """(B, N, 3) true x, y, yaw (wrapped unless wrap=False)."""
        pose = self._qpos[:, self._robot_q]
        if wrap:
            pose[..., 2] = sensors.wrap_angle(pose[..., 2])
        return pose

    def robot_velocities(self) -> np.ndarray:
        """(B, N, 3) true world-frame vx, vy (m/s) and yaw rate (rad/s)."""
        return self._qvel[:, self._robot_v]

    def box_poses(self) -> np.ndarray:
        """(B, boxes, 3) true box x, y, yaw, in goal-zone order."""
        q = self._qpos[:, self._box_q]  # (B, boxes, 7)
        w, qx, qy, qz = q[..., 3], q[..., 4], q[..., 5], q[..., 6]
        yaw = np.arctan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        return np.stack([q[..., 0], q[..., 1], yaw], axis=-1)

    def delivered(self) -> np.ndarray:
        """(B, boxes) bool, in goal-zone order."""
        return np.stack([t.delivered for t in self.delivery])

    def set_box_pose(self, b: int, k: int, pose) -> None:
        """Teleport box k of world b (at rest) to (x, y, yaw); the delivery timer sees it at the next step."""
        self._write_box(b, k, pose)

    def state_hash(self, b: int) -> str:
        """SHA-256 of world b: its physics state row and every sensor / task state that shapes what follows."""
        h = hashlib.sha256()
        rows = self._rows(b)
        tracker = self.delivery[b]
        for arr in (self.batch.state[b], self.odometry.pose[rows], self.odometry.wheel_scale[rows],
                    self.imu.gyro_bias[rows], tracker.entered_tick, tracker.delivered_tick):
            h.update(np.ascontiguousarray(arr).tobytes())
        rng = self._sensor_rng[b]
        h.update(repr(rng.bit_generator.state if rng is not None else None).encode())
        h.update(str(int(self.tick[b])).encode())
        return h.hexdigest()

    # --- internals -------------------------------------------------------------------------------------

    def _rows(self, b: int) -> slice:
        return slice(b * self.n_robots, (b + 1) * self.n_robots)

    def _write_box(self, b: int, k: int, pose) -> None:
        x, y, yaw = (float(v) for v in pose)
        self._qpos[b, self._box_q[k]] = (x, y, self.cfg.box.size_m / 2, math.cos(yaw / 2), 0.0, 0.0,
                                         math.sin(yaw / 2))
        self._qvel[b, self._box_v[k]] = 0.0


def static_footprints(m: mujoco.MjModel) -> list[Footprint]:
    """Footprints of the static solid geoms (walls, cylinders) as placed in the compiled model."""
    out: list[Footprint] = []
    for g in range(m.ngeom):
        if m.geom_bodyid[g] != 0 or m.geom_group[g] != GROUP_SOLID:
            continue
        x, y = m.geom_pos[g, :2]  # world-body geoms: model frame is the world frame
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
            out.append(Disc(float(x), float(y), float(m.geom_size[g, 0])))
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            w, _, _, qz = m.geom_quat[g]
            out.append(OrientedBox(float(x), float(y), float(m.geom_size[g, 0]), float(m.geom_size[g, 1]),
                                   2 * math.atan2(qz, w)))
        else:
            raise ValueError(f"static geom {m.geom(g).name!r} has a type the ground-truth map cannot rasterise")
    return out
