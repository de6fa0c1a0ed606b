"""The World: one arena (MuJoCo physics, per-robot sensors, task rules) behind reset/step, with no Zenoh."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zenfleet.config.schema import WorldConfig
from zenfleet.robot_io.actions import check_actions
from zenfleet.robot_io.frame import SensorFrame
from zenfleet.world_server.ground_truth import Footprint
from zenfleet.world_server.world_batch import PHASES, WorldBatch, static_footprints

__all__ = ["PHASES", "SensorFrame", "StepResult", "World"]


@dataclass(frozen=True)
class StepResult:
    sensors: SensorFrame  # arrays (N, ...)
    events: list[dict]  # task events this step: box_entered_zone, box_left_zone, box_delivered
    terminated: bool  # every box delivered
    truncated: bool  # the episode's step limit was reached first


class World:
    """One arena: `reset(seed)`, then `step(actions)` once per control step (ctrl_dt_s).

    A one-world WorldBatch underneath, so the world server and batched training run the same code."""

    def __init__(self, cfg: WorldConfig, n_threads: int = 1):
        self._batch = WorldBatch(cfg, n_worlds=1, n_threads=n_threads)
        self.cfg = cfg
        self.n_robots = cfg.n_robots
        self.n_boxes = self._batch.n_boxes
        self.box_colours = self._batch.box_colours
        self.model = self._batch.model
        self.mjcf = self._batch.mjcf
        self.grid = self._batch.grid
        self.ground_truth_map = self._batch.ground_truth_map
        self.profile = self._batch.profile

    def reset(self, seed: int, robot_poses: np.ndarray | None = None, box_poses: np.ndarray | None = None
              ) -> SensorFrame:
        """Start an episode: seeded layout (or the given (N, 3) robot / (boxes, 3) box poses), sensors at tick 0."""
        frame = self._batch.reset(
            [seed], robot_poses=None if robot_poses is None else [robot_poses],
            box_poses=None if box_poses is None else [box_poses],
        )
        return frame.world(0)

    def step(self, actions) -> StepResult:
        """Apply one discrete action per robot for ctrl_dt_s; returns the new sensors and task events."""
        if self._batch.done[0]:
            raise RuntimeError("the episode is over (or never started): call reset(seed) first")
        r = self._batch.step(check_actions(actions, self.n_robots)[None])
        return StepResult(r.sensors.world(0), r.events[0], bool(r.terminated[0]), bool(r.truncated[0]))

    @property
    def tick(self) -> int:
        return int(self._batch.tick[0])

    @property
    def time_s(self) -> float:
        return self.tick * self.cfg.ctrl_dt_s

    @property
    def done(self) -> bool:
        return bool(self._batch.done[0])

    def robot_poses(self) -> np.ndarray:
        """(N, 3) true x, y, yaw (wrapped)."""
        return self._batch.robot_poses()[0]

    def robot_velocities(self) -> np.ndarray:
        """(N, 3) true world-frame vx, vy (m/s) and yaw rate (rad/s)."""
        return self._batch.robot_velocities()[0]

    def box_poses(self) -> np.ndarray:
        """(boxes, 3) true box x, y, yaw, in goal-zone order."""
        return self._batch.box_poses()[0]

    @property
    def delivered(self) -> np.ndarray:
        """(boxes,) bool, in goal-zone order."""
        return self._batch.delivered()[0]

    def set_box_pose(self, k: int, pose: tuple[float, float, float]) -> None:
        """Teleport box k (at rest) to (x, y, yaw); the delivery timer sees it at the next step."""
        self._batch.set_box_pose(0, k, pose)

    def static_footprints(self) -> list[Footprint]:
        return static_footprints(self.model)

    def state_hash(self) -> str:
        """SHA-256 over the physics state and every sensor / task state that shapes future output."""
        return self._batch.state_hash(0)
