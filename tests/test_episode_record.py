"""The episode recorder: per-tick rows, timeline rows when due, partial and final metrics, events to the file and
the viz, the end files."""

from __future__ import annotations

import csv
import json

import numpy as np

from zenfleet.config import load_config
from zenfleet.episode_record import EpisodeRecorder
from zenfleet.grid import arena_grid
from zenfleet.run_record import METRICS_EVERY_TICKS, TRAJECTORY_COLUMNS, RunFiles, RunRecord

N = 2


class World:
    """What the recorder reads of a world: ground truth that moves with the tick."""

    def __init__(self, grid):
        self.tick = 0
        self.delivered = np.zeros(4, dtype=bool)
        self.ground_truth_map = np.zeros(grid.shape, dtype=np.int8)

    def robot_poses(self) -> np.ndarray:
        return np.array([[0.1 * self.tick, float(i), 0.0] for i in range(N)])

    def robot_velocities(self) -> np.ndarray:
        return np.zeros((N, 3))

    def box_poses(self) -> np.ndarray:
        return np.zeros((4, 3))


class Viz:
    """A WorldViz that keeps what it is given."""

    def __init__(self):
        self.ticks, self.logged, self.rows, self.maps, self.closed = [], [], [], [], 0

    def tick(self, tick, poses, box_poses, delivered, alive, lidar=None, edges=None):
        self.ticks.append((tick, edges))

    def events(self, tick, events, poses):
        self.logged.append((tick, events, poses.copy()))

    def metrics(self, row):
        self.rows.append(row["tick"])

    def robot_map(self, robot, classes):
        self.maps.append(robot)

    def close(self):
        self.closed += 1


def recorder(cfg, files, viz=None):
    grid = arena_grid(cfg.world)
    world = World(grid)

    def row(tick):  # as in the fleet: no row for a tick nobody reported
        if tick == 2:
            return None
        return {"tick": tick, "sim_time_s": tick * 0.2, "transport": 0, "map_accuracy": 50.0,
                "map_accuracy_union": 60.0, "energy_j": 0.0, "score": 50.0, "messages_sent": 0,
                "messages_delivered": 0, "messages_dropped": 0, "alive": N}

    return world, EpisodeRecorder(cfg, files, world, grid, row, lambda: {"tick": world.tick, "partial": True}, viz)


def play(world, rec, ticks: int) -> None:
    for _ in range(ticks):
        rec.tick(world.tick, np.full(N, 3), np.ones(N, dtype=bool), np.zeros((N, 4)), lambda t: ("edges", t),
                 lambda: np.zeros((N, 5)))
        world.tick += 1
        rec.stepped()


def test_rows_every_tick_timeline_when_due_and_partial_metrics(tmp_path):
    cfg = load_config(None, ["fleet.report_every_ticks=2", "viz.figures=false"])
    files = RunFiles(tmp_path)
    world, rec = recorder(cfg, files)
    play(world, rec, METRICS_EVERY_TICKS - 1)
    assert not (tmp_path / "metrics.json").exists()
    play(world, rec, 1)  # the step to tick METRICS_EVERY_TICKS
    assert json.loads((tmp_path / "metrics.json").read_text()) == {"partial": True, "tick": METRICS_EVERY_TICKS}
    files.close()
    rows = list(csv.reader((tmp_path / "trajectory.csv").open()))
    assert tuple(rows[0]) == TRAJECTORY_COLUMNS and len(rows) == 1 + N * METRICS_EVERY_TICKS
    assert rows[1] == ["0", "0", "0.00000", "0.00000", "0.00000", "0.00000", "0.00000", "0.00000", "3"]
    timeline = list(csv.DictReader((tmp_path / "timeline.csv").open()))
    assert [int(r["tick"]) for r in timeline] == [t for t in range(0, METRICS_EVERY_TICKS, 2) if t != 2]


def test_events_go_to_the_file_and_the_viz_with_the_poses(tmp_path):
    cfg = load_config(None, ["viz.figures=false"])
    files, viz = RunFiles(tmp_path), Viz()
    world, rec = recorder(cfg, files, viz)
    world.tick = 7
    rec.event("robot_killed", 7, robot=1, source="schedule")
    rec.events([{"kind": "box_delivered", "tick": 7, "box": "red"}])
    files.close()
    lines = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert [(e["kind"], e["tick"]) for e in lines] == [("robot_killed", 7), ("box_delivered", 7)]
    assert lines[0]["robot"] == 1 and lines[1]["box"] == "red"
    assert [(t, e) for t, e, _ in viz.logged] == [(7, [{"kind": "robot_killed", "robot": 1, "source": "schedule"}]),
                                                  (7, [{"kind": "box_delivered", "box": "red"}])]
    assert viz.logged[0][2][0, 0] == 0.1 * 7  # the poses of the tick


def test_the_viz_gets_ticks_edges_rows_and_maps_when_due(tmp_path):
    cfg = load_config(None, ["fleet.report_every_ticks=5", "viz.map_every_ticks=3", "viz.figures=false"])
    files, viz = RunFiles(tmp_path), Viz()
    world, rec = recorder(cfg, files, viz)
    play(world, rec, 7)
    assert viz.ticks == [(t, ("edges", t)) for t in range(7)]
    assert viz.rows == [0, 5] and viz.maps == [0, 1] * 3  # ticks 0, 3, 6: every live robot's map
    files.close()


def test_finish_writes_the_last_row_metrics_maps_and_figures_and_closes_the_viz_once(tmp_path):
    cfg = load_config(None, ["fleet.report_every_ticks=5"])
    viz = Viz()
    with RunRecord("test", cfg, [], path=tmp_path / "run") as record:
        world, rec = recorder(cfg, record, viz)
        play(world, rec, 3)
        cells = rec.grid.nx * rec.grid.ny
        rec.finish({"tick": 3, "transport": 0}, np.zeros((N, cells)), np.array([True, False]))
        rec.close()
    run = tmp_path / "run"
    assert viz.rows == [0, 3] and viz.closed == 1
    assert json.loads((run / "metrics.json").read_text()) == {"tick": 3, "transport": 0}
    maps = np.load(run / "maps.npz")
    assert maps["logodds"].shape == (N, cells) and maps["alive"].tolist() == [True, False]
    assert {p.name for p in (run / "figures").iterdir()} >= {"trajectories.png", "maps.png", "metrics.png"}
