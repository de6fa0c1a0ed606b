"""The robot core, transport-free: map, memories, observation, messages and energy of R robots.

One control step of a robot, in both the twin and the robot process:
  1. `hear` each message its neighbours sent last tick (map delta, pose, boxes, intent);
  2. `sense` this tick's readings (scan into the map, box detections into memory);
  3. `observation` -> the controller picks an action -> `remember_action`;
  4. `compose` this tick's message (what it newly learned, within the byte budget) for the neighbours.
"""

from __future__ import annotations

import numpy as np

from zenfleet.comm.messages import RobotMessage, max_cells_within
from zenfleet.config.schema import Config
from zenfleet.grid import arena_grid
from zenfleet.robot_agent import observation as ob
from zenfleet.robot_agent.box_memory import BoxMemory
from zenfleet.robot_agent.neighbours import NeighbourTable
from zenfleet.robot_agent.occupancy import OccupancyMaps
from zenfleet.robot_io import observation_spec as spec
from zenfleet.robot_io.actions import N_ACTIONS
from zenfleet.robot_io.frame import SensorFrame


class RobotBrains:
    """State of the robots `ids` (global robot ids), one row each. `in_degree[r]` is how many robots row r
    is meant to hear (for the observation's heard fraction)."""

    def __init__(self, cfg: Config, ids, in_degree=None):
        self.cfg = cfg
        self.ids = np.asarray(ids, dtype=np.int64)
        n_rows = len(self.ids)
        self.grid = arena_grid(cfg.world)
        self.maps = OccupancyMaps(self.grid, n_rows, cfg.mapping)
        self.neighbours = NeighbourTable(n_rows, cfg.world.n_robots)
        self.boxes = BoxMemory(n_rows, cfg.world.goal_zones)
        self.history = np.full((n_rows, spec.HISTORY), -1, dtype=np.int64)
        self.in_degree = np.ones(n_rows) if in_degree is None else np.asarray(in_degree, dtype=float)
        self.heard_now = np.zeros(n_rows, dtype=np.int64)
        self.odom = np.zeros((n_rows, 3))
        self.frame: SensorFrame | None = None
        self.tick = np.zeros(n_rows, dtype=np.int64)  # each row's tick (rows of different worlds differ)

    def reset(self, rows=slice(None)) -> None:
        """Forget everything (of `rows` only, when given: one world of a batch)."""
        self.maps.reset(rows)
        self.neighbours.reset(rows)
        self.boxes.reset(rows)
        self.history[rows] = -1
        self.heard_now[rows] = 0
        self.tick[rows] = 0

    # --- one control step ------------------------------------------------------------------------------

    def hear(self, row: int, msg: RobotMessage) -> None:
        self.maps.merge(row, msg.cells, msg.values)
        self.neighbours.hear(row, msg)
        self.boxes.hear(row, msg.boxes, msg.tick)
        self.heard_now[row] += 1

    def sense(self, frame: SensorFrame, tick) -> None:
        """This tick's readings of these robots (a frame whose arrays have one row per robot here); `tick` is
        one number, or one per row."""
        self.frame = frame
        self.tick = np.broadcast_to(np.asarray(tick, dtype=np.int64), (len(self.ids),)).copy()
        self.odom = np.asarray(frame.odom_pose, dtype=float)
        self.maps.integrate(self.odom, frame.lidar_m, self.cfg.world.lidar.max_range_m)
        self.boxes.observe(self.odom, frame.box_visible, frame.box_range_m, frame.box_bearing_rad, self.tick)

    def observation(self) -> np.ndarray:
        """(R, 81) float32, layout in zenfleet/robot_agent/observation.py."""
        f, w, poses, tick = self.frame, self.cfg.world, self.odom, self.tick
        n_rows = len(self.ids)
        half = w.arena.size_m / 2
        obs = np.zeros((n_rows, spec.OBS_DIM))
        s = spec.SLICES
        obs[:, s["lidar_sectors"]] = ob.lidar_sectors(f.lidar_m, w.lidar.max_range_m)
        obs[:, s["odom_xy"]] = np.clip(poses[:, :2] / half, -1, 1)
        obs[:, s["odom_heading"]] = np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
        step = w.ctrl_dt_s
        obs[:, s["odom_motion"]] = np.clip(f.odom_delta / [w.robot.forward_speed_mps * step,
                                                           w.robot.turn_rate_radps * step], -1, 1)
        obs[:, s["imu"]] = np.clip(np.column_stack([f.gyro_radps / w.robot.turn_rate_radps,
                                                    f.accel_mps2[:, 0] / ob.ACCEL_SCALE_MPS2]), -1, 1)
        hist = np.zeros((n_rows, spec.HISTORY, N_ACTIONS))
        r_idx, h_idx = np.nonzero(self.history >= 0)
        hist[r_idx, h_idx, self.history[r_idx, h_idx]] = 1.0
        obs[:, s["action_history"]] = hist.reshape(n_rows, -1)
        obs[:, s["neighbours_heard"]] = np.clip(self.heard_now / np.maximum(self.in_degree, 1), 0, 1)[:, None]
        obs[:, s["neighbours_near"]] = self._neighbour_features(tick)
        obs[:, s["map_patch"]] = self.maps.sample(np.arange(n_rows), ob.patch_points(poses))
        box_f, goal_f = self._box_features(tick)
        obs[:, s["target_box"]] = box_f
        obs[:, s["target_goal"]] = goal_f
        obs[:, s["episode_clock"]] = np.minimum(tick / w.episode_steps, 1.0)[:, None]
        return obs.astype(np.float32)

    def _neighbour_features(self, tick: int) -> np.ndarray:
        memory = self.cfg.comm.neighbour_memory_ticks
        recent = self.neighbours.recent(tick, memory)
        recent[np.arange(len(self.ids)), self.ids] = False
        dist, bearing = ob.relative(self.odom, self.neighbours.pose[..., :2])
        dist = np.where(recent, dist, np.inf)
        heard = self.neighbours.heard_tick
        if dist.shape[1] < 2:  # a fleet of one: pad with absent neighbours
            pad = 2 - dist.shape[1]
            dist = np.pad(dist, ((0, 0), (0, pad)), constant_values=np.inf)
            bearing = np.pad(bearing, ((0, 0), (0, pad)))
            heard = np.pad(heard, ((0, 0), (0, pad)))
        order = np.argsort(dist, axis=1, kind="stable")[:, :2]
        rows = np.arange(len(self.ids))[:, None]
        d, b = dist[rows, order], bearing[rows, order]
        age = (tick[:, None] - heard[rows, order]) / memory
        present = np.isfinite(d)
        size = self.cfg.world.arena.size_m
        feats = np.stack([np.where(present, np.clip(d / size, 0, 1), 1.0), np.where(present, np.cos(b), 0.0),
                          np.where(present, np.sin(b), 0.0), np.where(present, np.clip(age, 0, 1), 1.0)], axis=-1)
        return feats.reshape(len(self.ids), 8)

    def _box_features(self, tick: int) -> tuple[np.ndarray, np.ndarray]:
        n_rows, size = len(self.ids), self.cfg.world.arena.size_m
        target = self.boxes.target(self.odom)
        has = target >= 0
        k = np.maximum(target, 0)
        rows = np.arange(n_rows)
        box_xy = self.boxes.xy[rows, k]
        dist, bearing = ob.relative(self.odom, box_xy[:, None, :])
        dist, bearing = dist[:, 0], bearing[:, 0]
        age = np.clip((tick - self.boxes.seen_tick[rows, k]) / ob.BOX_AGE_SCALE_TICKS, 0, 1)
        box_f = np.column_stack([has.astype(float), np.where(has, np.clip(dist / size, 0, 1), 1.0),
                                 np.where(has, np.cos(bearing), 0.0), np.where(has, np.sin(bearing), 0.0),
                                 np.where(has, age, 1.0)])
        to_goal = self.boxes.goal_xy[k] - box_xy
        direction = np.arctan2(to_goal[:, 1], to_goal[:, 0]) - self.odom[:, 2]
        goal_f = np.column_stack([np.where(has, np.cos(direction), 0.0), np.where(has, np.sin(direction), 0.0),
                                  np.where(has, np.clip(np.hypot(*to_goal.T) / size, 0, 1), 1.0)])
        return box_f, goal_f

    def remember_action(self, actions: np.ndarray) -> None:
        self.history[:, 1:] = self.history[:, :-1]
        self.history[:, 0] = actions

    def compose(self, row: int, tick: int, time_s: float, intent: int = -1) -> RobotMessage:
        """This tick's message from robot row: pose estimate, box beliefs, intent and as much of what it
        newly learned as the byte budget leaves room for. Ends the tick for this row."""
        pose = tuple(float(v) for v in self.odom[row])
        head = RobotMessage(int(self.ids[row]), tick, time_s, pose, boxes=self.boxes.sightings(row, tick),
                            intent=intent)
        n_cells = max_cells_within(head, self.cfg.comm.budget_bytes, self.maps.n_cells)
        cells, values = self.maps.take_delta(row, n_cells)
        self.heard_now[row] = 0
        return RobotMessage(head.sender, tick, time_s, pose, cells, values, head.boxes, intent)
