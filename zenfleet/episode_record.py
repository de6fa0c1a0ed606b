"""One episode recorded as it runs, the same way from the twin runner and from the world server."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from zenfleet.config import Config
from zenfleet.run_record import METRICS_EVERY_TICKS, RunFiles


class EpisodeRecorder:
    """What an episode leaves in its run folder (docs/run-folders.md), written as it happens: a trajectory.csv
    row per robot per tick, a timeline.csv row every fleet.report_every_ticks, metrics.json every
    METRICS_EVERY_TICKS (partial) and at the end, events.jsonl; maps.npz and the figures at the end. `viz` (a
    zenfleet.viz WorldViz, or None) gets the same ticks, events and timeline rows.

    `world` is read for the ground truth (robot_poses(), robot_velocities(), box_poses(), delivered, tick,
    ground_truth_map). What differs between the twin and the fleet comes from the callables:
    `timeline_row(tick)` (None when there is none: in the fleet, the robots had not reported that tick) and
    `partial_metrics()`."""

    def __init__(self, cfg: Config, files: RunFiles, world, grid, timeline_row: Callable[[int], dict | None],
                 partial_metrics: Callable[[], dict], viz=None):
        self.cfg, self.files, self.world, self.grid = cfg, files, world, grid
        self.timeline_row, self.partial_metrics = timeline_row, partial_metrics
        self.viz = viz

    def event(self, kind: str, tick: int, **fields: Any) -> None:
        self.files.event(kind, tick, **fields)
        if self.viz is not None:
            self.viz.events(tick, [{"kind": kind, **fields}], self.world.robot_poses())

    def events(self, events: Iterable[dict]) -> None:
        """Events as the world and the twin produce them: dicts with `kind` and `tick`."""
        for e in events:
            self.event(e["kind"], e["tick"], **{k: v for k, v in e.items() if k not in ("kind", "tick")})

    def tick(self, tick: int, actions: np.ndarray, alive: np.ndarray, lidar_m: np.ndarray,
             edges: Callable[[int], Any], robot_maps: Callable[[], np.ndarray] | None = None) -> None:
        """Tick `tick`, before the world steps it: true poses and velocities with the actions taken, the
        timeline row when one is due, and for the viz the scene, `edges(tick)` (the communication graph) and,
        every viz.map_every_ticks, the live robots' maps from `robot_maps()` (the twin: robot processes log
        their own)."""
        poses = self.world.robot_poses()
        self.files.trajectory(tick, poses, self.world.robot_velocities(), actions)
        if tick % self.cfg.fleet.report_every_ticks == 0:
            self.timeline(tick)
        if self.viz is None:
            return
        self.viz.tick(tick, poses, self.world.box_poses(), self.world.delivered, alive, lidar_m, edges(tick))
        if robot_maps is not None and tick % self.cfg.viz.map_every_ticks == 0:
            classes = robot_maps()
            for i in np.flatnonzero(alive):
                self.viz.robot_map(int(i), classes[i])

    def stepped(self) -> None:
        """After a step: the partial metrics, when the world's new tick is due a snapshot."""
        if self.world.tick % METRICS_EVERY_TICKS == 0:
            self.files.write_metrics(self.partial_metrics())

    def timeline(self, tick: int) -> None:
        row = self.timeline_row(tick)
        if row is None:
            return
        self.files.timeline(row)
        if self.viz is not None:
            self.viz.metrics(row)

    def finish(self, metrics: dict, logodds: np.ndarray, alive: np.ndarray) -> None:
        """The end of the episode: the last timeline row, the final metrics, every robot's final map (`alive`:
        whose map counts), the viz closed, and the figures unless viz.figures is off."""
        self.timeline(self.world.tick)
        self.files.write_metrics(metrics)
        self.files.save_maps(logodds, self.world.ground_truth_map, self.grid, alive)
        self.close()
        if self.cfg.viz.figures:
            from zenfleet.viz.figures import write_figures

            write_figures(self.files.path)

    def close(self) -> None:
        """Close the viz stream (once); the run folder's files belong to whoever opened them."""
        if self.viz is not None:
            self.viz.close()
            self.viz = None
