"""The World: MuJoCo physics of the arena, per-robot sensors and task rules behind reset/step (no Zenoh)."""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass

import mujoco
import mujoco.batch as mjbatch
import numpy as np

from zenfleet.actions import action_velocities, check_actions
from zenfleet.config.schema import WorldConfig
from zenfleet.grid import GridSpec, arena_grid
from zenfleet.world_server import layout, sensors
from zenfleet.world_server.delivery import DeliveryTracker, inside_zones
from zenfleet.world_server.ground_truth import Disc, Footprint, OrientedBox, rasterize
from zenfleet.world_server.mjcf import GROUP_SOLID, box_name, build_mjcf, robot_name

PHASES = ("physics", "lidar", "sensors", "task")


@dataclass(frozen=True)
class SensorFrame:
    """Every robot's sensor readings after one control step (arrays indexed by robot id)."""

    tick: int
    time_s: float
    lidar_m: np.ndarray  # (N, n_beams) ranges, beam 0 ahead, counter-clockwise; no return = max range
    odom_pose: np.ndarray  # (N, 3) odometry estimate x_m, y_m, yaw_rad (yaw wrapped to [-pi, pi))
    odom_delta: np.ndarray  # (N, 2) measured ds_m along the heading and dyaw_rad over the last step
    gyro_radps: np.ndarray  # (N,) yaw rate
    accel_mps2: np.ndarray  # (N, 2) body-frame mean acceleration over the last step (forward, left)
    box_visible: np.ndarray  # (N, B) bool: box in range, field of view and line of sight
    box_range_m: np.ndarray  # (N, B) 0 where not visible
    box_bearing_rad: np.ndarray  # (N, B) relative to the heading, 0 where not visible

    def for_robot(self, i: int) -> dict[str, np.ndarray | int | float]:
        """Robot i's readings (what its sensor message carries)."""
        return {
            "tick": self.tick, "time_s": self.time_s, "lidar_m": self.lidar_m[i], "odom_pose": self.odom_pose[i],
            "odom_delta": self.odom_delta[i], "gyro_radps": float(self.gyro_radps[i]),
            "accel_mps2": self.accel_mps2[i], "box_visible": self.box_visible[i],
            "box_range_m": self.box_range_m[i], "box_bearing_rad": self.box_bearing_rad[i],
        }


@dataclass(frozen=True)
class StepResult:
    sensors: SensorFrame
    events: list[dict]  # task events this step: box_entered_zone, box_left_zone, box_delivered
    terminated: bool  # every box delivered
    truncated: bool  # the episode's step limit was reached first


class World:
    """One arena. `reset(seed)` then `step(actions)` once per control step (ctrl_dt_s)."""

    def __init__(self, cfg: WorldConfig):
        self.cfg = cfg
        self.mjcf = build_mjcf(cfg)
        self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        self.data = mujoco.MjData(self.model)
        self.n_robots = cfg.n_robots
        self.box_colours = tuple(z.colour for z in cfg.goal_zones)
        self.n_boxes = len(self.box_colours)
        m = self.model
        self._robot_body = np.array([m.body(robot_name(i)).id for i in range(self.n_robots)])
        self._robot_q = np.array([m.joint(f"{robot_name(i)}_x").qposadr[0] for i in range(self.n_robots)])
        self._robot_v = np.array([m.joint(f"{robot_name(i)}_x").dofadr[0] for i in range(self.n_robots)])
        self._box_q = np.array([m.joint(f"{box_name(c)}_free").qposadr[0] for c in self.box_colours])
        self._box_v = np.array([m.joint(f"{box_name(c)}_free").dofadr[0] for c in self.box_colours])
        self._box_geom = np.array([m.geom(box_name(c)).id for c in self.box_colours])
        self._actuator = np.array([[m.actuator(f"{robot_name(i)}_{k}").id for k in ("drive", "grip", "turn")]
                                   for i in range(self.n_robots)])
        self._velocity_table = action_velocities(cfg.robot)
        self._beams = sensors.beam_angles(cfg.lidar.n_beams)
        self._ray_groups = np.zeros(6, dtype=np.uint8)
        self._ray_groups[GROUP_SOLID] = 1
        n_rays = cfg.lidar.n_beams + self.n_boxes
        self._ray_batch = mjbatch.Batch(self.model, nsim=1, nthread=1)
        self._ray_qpos = self._ray_batch.bind("qpos")
        self._ray_vec = np.zeros((self.n_robots, n_rays, 3))
        self._ray_origin = np.full((self.n_robots, n_rays, 3), cfg.lidar.height_m)
        self._ray_exclude = np.repeat(self._robot_body, n_rays)[None, :]
        self.grid: GridSpec = arena_grid(cfg)
        mujoco.mj_forward(m, self.data)
        self.ground_truth_map = rasterize(self.static_footprints(), self.grid)
        self.odometry = sensors.WheelOdometry(cfg.odometry, cfg.robot.wheel_base_m)
        self.imu = sensors.Imu(cfg.imu)
        self.delivery = DeliveryTracker(self.box_colours, cfg.delivery_hold_steps)
        self.profile = {phase: 0.0 for phase in PHASES} | {"ticks": 0}
        self.tick = -1  # no episode until reset()
        self._sensor_rng: np.random.Generator | None = None
        self._done = True

    # --- episode ---------------------------------------------------------------------------------------

    def reset(self, seed: int, robot_poses: np.ndarray | None = None, box_poses: np.ndarray | None = None
              ) -> SensorFrame:
        """Start an episode: seeded layout (or the given (N, 3) / (B, 3) poses), sensors at tick 0."""
        layout_seq, drift_seq, sensor_seq = np.random.SeedSequence(seed).spawn(3)
        layout_rng = np.random.default_rng(layout_seq)
        mujoco.mj_resetData(self.model, self.data)
        boxes = layout.sample_box_poses(layout_rng, self.cfg) if box_poses is None else np.asarray(box_poses, float)
        if boxes.shape != (self.n_boxes, 3):
            raise ValueError(f"box_poses must have shape ({self.n_boxes}, 3), got {boxes.shape}")
        half_diag = self.cfg.box.size_m * math.sqrt(2) / 2
        keep_out = [(x, y, half_diag) for x, y, _ in boxes]
        robots = (layout.sample_start_poses(layout_rng, self.cfg, keep_out) if robot_poses is None
                  else np.asarray(robot_poses, float))
        if robots.shape != (self.n_robots, 3):
            raise ValueError(f"robot_poses must have shape ({self.n_robots}, 3), got {robots.shape}")
        for k, pose in enumerate(boxes):
            self._write_box(k, pose)
        for i, pose in enumerate(robots):
            self.data.qpos[self._robot_q[i]: self._robot_q[i] + 3] = pose
        mujoco.mj_forward(self.model, self.data)
        drift_rng = np.random.default_rng(drift_seq)
        self.odometry.reset(drift_rng, robots)
        self.imu.reset(drift_rng, self.n_robots)
        self._sensor_rng = np.random.default_rng(sensor_seq)
        self.delivery.reset(inside_zones(self.box_poses()[:, :2], self.cfg.goal_zones))
        self.tick = 0
        self._done = False
        still = np.zeros((self.n_robots, 3))
        return self._sense(None, still, still)

    def step(self, actions) -> StepResult:
        """Apply one discrete action per robot for ctrl_dt_s; returns the new sensors and task events."""
        if self._done:
            raise RuntimeError("the episode is over (or never started): call reset(seed) first")
        acts = check_actions(actions, self.n_robots)
        t0 = time.perf_counter()
        cmd = self._velocity_table[acts]
        ctrl = self.data.ctrl
        ctrl[self._actuator[:, 0]] = cmd[:, 0]
        ctrl[self._actuator[:, 1]] = 0.0
        ctrl[self._actuator[:, 2]] = cmd[:, 1]
        prev_pose = self._robot_qpos()
        prev_vel = self._robot_qvel()
        mujoco.mj_step(self.model, self.data, nstep=self.cfg.substeps)
        # mj_step leaves positions one substep stale: make them current for anyone reading body poses.
        mujoco.mj_kinematics(self.model, self.data)
        self.tick += 1
        self.profile["physics"] += time.perf_counter() - t0
        frame = self._sense(sensors.body_motion(prev_pose, self._robot_qpos()), prev_vel, self._robot_qvel())
        t0 = time.perf_counter()
        events = self.delivery.update(self.tick, inside_zones(self.box_poses()[:, :2], self.cfg.goal_zones))
        for event in events:
            event["time_s"] = self.tick * self.cfg.ctrl_dt_s
        terminated = bool(self.delivery.delivered.all())
        truncated = not terminated and self.tick >= self.cfg.episode_steps
        self._done = terminated or truncated
        self.profile["task"] += time.perf_counter() - t0
        self.profile["ticks"] += 1
        return StepResult(frame, events, terminated, truncated)

    @property
    def done(self) -> bool:
        return self._done

    @property
    def time_s(self) -> float:
        return self.tick * self.cfg.ctrl_dt_s

    # --- sensing ---------------------------------------------------------------------------------------

    def _sense(self, motion: tuple[np.ndarray, np.ndarray] | None, prev_vel: np.ndarray, vel: np.ndarray
               ) -> SensorFrame:
        """Readings at the current state; `motion` is the true (ds, dyaw) of the last step (None at reset)."""
        t0 = time.perf_counter()
        rng = self._sensor_rng
        poses = self._robot_qpos()
        box_xy = self.box_poses()[:, :2]
        box_range, box_bearing = sensors.box_geometry(poses, box_xy)
        raw_lidar, box_hit = self._cast(poses, box_xy)
        t1 = time.perf_counter()
        lidar = sensors.finish_lidar(raw_lidar, self.cfg.lidar, rng)
        delta = np.zeros((self.n_robots, 2)) if motion is None else self.odometry.update(rng, *motion)
        gyro, accel = self.imu.read(rng, vel[:, 2], prev_vel[:, :2], vel[:, :2], poses[:, 2], self.cfg.ctrl_dt_s)
        visible = sensors.box_candidates(box_range, box_bearing, self.cfg.box_detector) & box_hit
        det_range, det_bearing = sensors.noisy_detections(rng, box_range, box_bearing, visible,
                                                          self.cfg.box_detector)
        odom = self.odometry.pose.copy()
        odom[:, 2] = sensors.wrap_angle(odom[:, 2])
        self.profile["lidar"] += t1 - t0
        self.profile["sensors"] += time.perf_counter() - t1
        return SensorFrame(self.tick, self.time_s, lidar, odom, delta, gyro, accel, visible, det_range,
                           det_bearing)

    def _cast(self, poses: np.ndarray, box_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw LiDAR distances (N, beams) and line of sight to each box centre (N, B), in one batched ray call.

        bench/world_step.py measured this ~1.4-1.8x faster than one mj_multiRay per robot (and 8x faster
        than mj_ray per beam) at N = 10; each ray ignores its own robot's body."""
        n_beams = self.cfg.lidar.n_beams
        angles = self._beams[None, :] + poses[:, 2:3]
        vec = self._ray_vec
        vec[:, :n_beams, 0] = np.cos(angles)
        vec[:, :n_beams, 1] = np.sin(angles)
        to_box = box_xy[None, :, :] - poses[:, None, :2]
        vec[:, n_beams:, :2] = to_box / np.maximum(np.linalg.norm(to_box, axis=2, keepdims=True), 1e-9)
        self._ray_origin[:, :, :2] = poses[:, None, :2]
        self._ray_qpos[0] = self.data.qpos  # the ray batch computes its own kinematics from this state
        dist, geom = self._ray_batch.ray(self._ray_origin.reshape(1, -1, 3), vec.reshape(1, -1, 3),
                                         geomgroup=self._ray_groups, bodyexclude=self._ray_exclude)
        dist = dist.reshape(self.n_robots, -1)
        geom = geom.reshape(self.n_robots, -1)
        return dist[:, :n_beams], geom[:, n_beams:] == self._box_geom[None, :]

    # --- ground truth ----------------------------------------------------------------------------------

    def robot_poses(self) -> np.ndarray:
        """(N, 3) true x, y, yaw (wrapped)."""
        pose = self._robot_qpos()
        pose[:, 2] = sensors.wrap_angle(pose[:, 2])
        return pose

    def robot_velocities(self) -> np.ndarray:
        """(N, 3) true world-frame vx, vy (m/s) and yaw rate (rad/s)."""
        return self._robot_qvel().copy()

    def box_poses(self) -> np.ndarray:
        """(B, 3) true box x, y, yaw, in goal-zone order."""
        q = self.data.qpos
        out = np.empty((self.n_boxes, 3))
        for k, a in enumerate(self._box_q):
            w, qx, qy, qz = q[a + 3: a + 7]
            out[k] = (q[a], q[a + 1], math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)))
        return out

    @property
    def delivered(self) -> np.ndarray:
        """(B,) bool, in goal-zone order."""
        return self.delivery.delivered.copy()

    def set_box_pose(self, k: int, pose: tuple[float, float, float]) -> None:
        """Teleport box k (at rest) to (x, y, yaw); the delivery timer sees it at the next step."""
        self._write_box(k, pose)
        mujoco.mj_forward(self.model, self.data)

    def static_footprints(self) -> list[Footprint]:
        """Footprints of the static solid geoms (walls, cylinders) as placed in the compiled model."""
        m, d = self.model, self.data
        out: list[Footprint] = []
        for g in range(m.ngeom):
            if m.geom_bodyid[g] != 0 or m.geom_group[g] != GROUP_SOLID:
                continue
            x, y = d.geom_xpos[g, :2]
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
                out.append(Disc(float(x), float(y), float(m.geom_size[g, 0])))
            elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                xmat = d.geom_xmat[g].reshape(3, 3)
                yaw = math.atan2(xmat[1, 0], xmat[0, 0])
                out.append(OrientedBox(float(x), float(y), float(m.geom_size[g, 0]), float(m.geom_size[g, 1]), yaw))
            else:
                raise ValueError(f"static geom {m.geom(g).name!r} has a type the ground-truth map cannot rasterise")
        return out

    def state_hash(self) -> str:
        """SHA-256 over the physics state and every sensor / task state that shapes future output."""
        h = hashlib.sha256()
        d = self.data
        for arr in (d.qpos, d.qvel, d.act, d.ctrl, d.qacc_warmstart, self.odometry.pose, self.odometry.wheel_scale,
                    self.imu.gyro_bias, self.delivery.entered_tick, self.delivery.delivered_tick):
            h.update(np.ascontiguousarray(arr).tobytes())
        h.update(repr(self._sensor_rng.bit_generator.state if self._sensor_rng else None).encode())
        h.update(str(self.tick).encode())
        return h.hexdigest()

    # --- internals -------------------------------------------------------------------------------------

    def _robot_qpos(self) -> np.ndarray:
        q = self.data.qpos
        return np.stack([q[self._robot_q], q[self._robot_q + 1], q[self._robot_q + 2]], axis=1)

    def _robot_qvel(self) -> np.ndarray:
        v = self.data.qvel
        return np.stack([v[self._robot_v], v[self._robot_v + 1], v[self._robot_v + 2]], axis=1)

    def _write_box(self, k: int, pose) -> None:
        x, y, yaw = (float(v) for v in pose)
        a, v = self._box_q[k], self._box_v[k]
        self.data.qpos[a: a + 7] = (x, y, self.cfg.box.size_m / 2, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        self.data.qvel[v: v + 6] = 0.0
