"""Rerun logging of a run (the only home of `import rerun`): every process logs into one recording.

Processes share the application id "zenfleet" and the run id as recording id, so their streams form one
recording: the world logs the arena, robots, boxes, trails, LiDAR hits, the communication graph, faults and
metrics; each robot logs its own map and what it received. Entity paths:

  arena/{walls,obstacles,goals}                 static geometry
  world/robots/<i>                              pose (Transform3D, one row per tick) with its body and heading
  world/lidar                                   LiDAR hits of every robot (every lidar_every_ticks, 1/stride beams)
  world/trails                                  each robot's newest trajectory segment only (no quadratic growth)
  world/boxes                                   the boxes, labelled once delivered
  world/comm/{delivered,dropped}                communication graph of the tick, edges between robot positions
  world/events                                  fault markers;  events: text log of faults and task events
  metrics/<name>                                scalars: transport, map accuracy, energy, score, messages
  maps/ground_truth, maps/robot_<i>             occupancy grids as images (free white, occupied black)
  robots/<i>/received                           messages received per tick
Timelines: `tick` (sequence) and `sim_time` (duration). Per-tick data goes out in columns every batch_ticks
ticks (25 when saving, 5 when a viewer watches live)."""

from __future__ import annotations

import math
import sys
import threading
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from zenfleet.config.schema import PALETTE, WorldConfig
from zenfleet.viz import rrd

APP_ID = "zenfleet"
FLUSH_S, CLOSE_S = 3.0, 5.0  # at close, live: how long the last frames may take to reach a viewer
ROBOT_COLOUR = (150, 170, 210)
DELIVERED, DROPPED = (40, 170, 80), (220, 50, 50)


def _rgb(colour: str, alpha: int = 255) -> tuple[int, int, int, int]:
    r, g, b = PALETTE[colour]
    return int(r * 255), int(g * 255), int(b * 255), alpha


def _yaw_quat(yaw: float) -> rr.Quaternion:
    return rr.Quaternion(xyzw=[0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def map_image(classes: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(ny, nx, 3) uint8 image of +1/0/-1 classes: occupied black, unknown grey, free white; row 0 at the top
    (north up: 2-D views are y-down, the grid's row 0 is south)."""
    c = np.asarray(classes).reshape(shape)[::-1]
    img = np.full((*shape, 3), 160, dtype=np.uint8)
    img[c < 0] = 250
    img[c > 0] = 20
    return img


def default_blueprint(n_robots: int) -> rrb.Blueprint:
    """Top-down arena, a 3-D view, metric plots, events, and a tab per robot's map."""
    # Trails are logged a segment at a time: show every segment up to the time cursor.
    trail = rrb.VisibleTimeRange("tick", start=rrb.TimeRangeBoundary.infinite(),
                                 end=rrb.TimeRangeBoundary.cursor_relative())
    maps = [rrb.Spatial2DView(origin=f"maps/robot_{i}", name=f"robot {i}") for i in range(n_robots)]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="/", contents=["arena/**", "world/**"], name="top-down",
                                  eye_controls=rrb.EyeControls3D(position=[0.0, -0.5, 14.0], look_target=[0, 0, 0],
                                                                 eye_up=[0, 1, 0]),
                                  overrides={"world/trails": rrb.VisibleTimeRanges([trail])}),
                rrb.Spatial3DView(origin="/", contents=["arena/**", "world/**"], name="3-D"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="metrics", contents=["metrics/map_accuracy", "metrics/map_accuracy_union",
                                                               "metrics/transport"], name="map and transport"),
                rrb.TimeSeriesView(origin="metrics", contents=["metrics/energy_j", "metrics/score"],
                                   name="energy and score"),
                rrb.TimeSeriesView(origin="metrics", contents=["metrics/messages_delivered",
                                                               "metrics/messages_dropped"], name="messages"),
                rrb.TextLogView(origin="events", name="events"),
                rrb.Tabs(rrb.Spatial2DView(origin="maps/ground_truth", name="ground truth"), *maps, name="maps"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class Recorder:
    """One process's stream into the run's recording: saved to `save_path`, or sent to a viewer/hub at `url`.
    Live, no call waits for the viewer: one that is gone, frozen or slow costs frames, never this process's
    time (rerun's batcher sends in the background; only `close` waits, a bounded time)."""

    def __init__(self, run_id: str, n_robots: int, save_path: str | Path | None = None, url: str | None = None,
                 send_properties: bool = False, label: str = "viz"):
        self.label = label
        self.url = None if save_path is not None else url
        blueprint = default_blueprint(n_robots) if send_properties else None
        if save_path is not None:
            self.rec = rr.RecordingStream(APP_ID, recording_id=run_id, send_properties=send_properties)
            Path(save_path).parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(str(save_path), default_blueprint=blueprint)
        elif url is not None:
            # rerun's client would wait 5 s for a viewer that is not there, then buffer every frame for it
            why = rrd.unreachable(url, timeout_s=1.0)
            self.rec = rr.RecordingStream(APP_ID, recording_id=run_id, send_properties=send_properties,
                                          default_enabled=why is None)
            if why is None:
                self.rec.connect_grpc(url, default_blueprint=blueprint)
            else:
                self._say(f"{why}: logging nothing to Rerun")
        else:
            raise ValueError("a Recorder needs a save path or a viewer URL")

    def _say(self, text: str) -> None:
        print(f"zenfleet {self.label}: {text}", file=sys.stderr, flush=True)

    def at(self, tick: int, sim_time_s: float) -> None:
        self.rec.set_time("tick", sequence=int(tick))
        self.rec.set_time("sim_time", duration=float(sim_time_s))

    def event(self, text: str, level: str = "INFO") -> None:
        self.rec.log("events", rr.TextLog(text, level=level))

    def scalars(self, values: dict[str, float], prefix: str = "metrics") -> None:
        for name, value in values.items():
            if value is not None and np.isfinite(value):
                self.rec.log(f"{prefix}/{name}", rr.Scalars([float(value)]))

    def flush_ticks(self) -> None:
        """Send what is buffered per tick (subclasses buffer)."""

    def flush(self) -> None:
        """What is buffered, to rerun; saved: written through to the file. Live it goes out within rerun's flush
        tick (0.2 s): an explicit flush would block this process, and every later log call, for as long as a
        frozen viewer takes nothing."""
        self.flush_ticks()
        if self.url is None:
            self.rec.flush()

    def close(self) -> None:
        self.flush_ticks()
        if self.url is None:
            self.rec.flush()
            self.rec.disconnect()
        elif self.rec.is_enabled():
            self._close_live()

    def _close_live(self) -> None:
        """The last frames to the viewer, waiting at most CLOSE_S; what is not taken by then is dropped."""
        problems: list[str] = []

        def finish() -> None:
            try:
                self.rec.flush(timeout_sec=FLUSH_S)
            except RuntimeError as exc:  # the connection is gone, or the viewer is too slow
                problems.append(str(exc))
            self.rec.disconnect()

        closer = threading.Thread(target=finish, name="rerun-close", daemon=True)
        closer.start()
        closer.join(CLOSE_S)
        if closer.is_alive():
            # A frozen viewer: rerun's exit hook would flush again and wait for it forever.
            rr.unregister_shutdown()
            problems.append(f"it took nothing for {CLOSE_S:.0f} s")
        if problems:
            self._say(f"the Rerun viewer at {self.url} stopped taking frames ({problems[0]}): frames were dropped")


class WorldRecorder(Recorder):
    """What the world server (or the twin) logs."""

    def __init__(self, run_id: str, cfg: WorldConfig, batch_ticks: int = 25, lidar_stride: int = 8, **kw):
        super().__init__(run_id, cfg.n_robots, send_properties=True, label="world", **kw)
        self.cfg = cfg
        self.batch_ticks = batch_ticks
        self.lidar_stride = lidar_stride
        self._last_xy: np.ndarray | None = None
        self._buffer: list = []

    def arena(self, ground_truth: np.ndarray, grid_shape: tuple[int, int], cell_m: float, x0_m: float) -> None:
        w = self.cfg
        half, t, h = w.arena.size_m / 2, w.arena.wall_thickness_m, w.arena.wall_height_m
        walls = [((0, half + t / 2), (half + t, t / 2)), ((0, -half - t / 2), (half + t, t / 2)),
                 ((half + t / 2, 0), (t / 2, half + t)), ((-half - t / 2, 0), (t / 2, half + t))]
        log = self.rec.log
        log("arena/walls", rr.Boxes3D(centers=[(x, y, h / 2) for (x, y), _ in walls],
                                      half_sizes=[(sx, sy, h / 2) for _, (sx, sy) in walls],
                                      colors=[(115, 115, 128)] * 4, fill_mode="solid"), static=True)
        log("arena/obstacles", rr.Cylinders3D(lengths=[o.height_m for o in w.obstacles],
                                              radii=[o.radius_m for o in w.obstacles],
                                              centers=[(o.x_m, o.y_m, o.height_m / 2) for o in w.obstacles],
                                              colors=[(90, 77, 72)] * len(w.obstacles), fill_mode="solid"), static=True)
        log("arena/goals", rr.Boxes3D(centers=[(z.x_m, z.y_m, 0.005) for z in w.goal_zones],
                                      half_sizes=[(z.width_m / 2, z.height_m / 2, 0.005) for z in w.goal_zones],
                                      colors=[_rgb(z.colour, 90) for z in w.goal_zones],
                                      labels=[f"{z.colour} goal" for z in w.goal_zones], fill_mode="solid"),
            static=True)
        log("maps/ground_truth", rr.Image(map_image(np.where(ground_truth, 1, -1), grid_shape)), static=True)
        r = w.robot
        for i in range(w.n_robots):
            log(f"world/robots/{i}/body", rr.Cylinders3D(lengths=[r.height_m], radii=[r.radius_m],
                                                         colors=[ROBOT_COLOUR], labels=[str(i)]), static=True)
            log(f"world/robots/{i}/heading", rr.Arrows3D(origins=[(0, 0, r.height_m / 2)],
                                                         vectors=[(2 * r.radius_m, 0, 0)], colors=[(240, 240, 240)]),
                static=True)

    def tick(self, tick: int, sim_time_s: float, poses: np.ndarray, box_poses: np.ndarray, delivered: np.ndarray,
             alive: np.ndarray, lidar_m: np.ndarray | None = None, edges=None) -> None:
        """Buffer one tick; every `batch_ticks` ticks the buffer goes out as columns (one call per entity: a
        log call costs ~0.1-0.4 ms, which per robot per tick would double a run's time)."""
        self._buffer.append((int(tick), float(sim_time_s), np.array(poses, dtype=float), np.array(box_poses),
                             np.array(delivered, dtype=bool), np.array(alive, dtype=bool),
                             None if lidar_m is None else self._lidar_points(poses, lidar_m),
                             ([], []) if edges is None else edges))
        if len(self._buffer) >= self.batch_ticks:
            self.flush_ticks()

    def flush_ticks(self) -> None:
        if not self._buffer:
            return
        buf, self._buffer = self._buffer, []
        ticks = np.array([b[0] for b in buf])
        index = [rr.TimeColumn("tick", sequence=ticks), rr.TimeColumn("sim_time", duration=[b[1] for b in buf])]
        poses = np.stack([b[2] for b in buf])  # (K, N, 3)
        k, n = poses.shape[:2]
        h = self.cfg.robot.height_m / 2
        send = self.rec.send_columns
        for i in range(n):
            yaw = poses[:, i, 2]
            quat = np.column_stack([np.zeros(k), np.zeros(k), np.sin(yaw / 2), np.cos(yaw / 2)])
            trans = np.column_stack([poses[:, i, 0], poses[:, i, 1], np.full(k, h)])
            send(f"world/robots/{i}", indexes=index, columns=rr.Transform3D.columns(translation=trans, quaternion=quat))
        prev = np.concatenate([(self._last_xy if self._last_xy is not None else poses[0, :, :2])[None],
                               poses[:-1, :, :2]])
        segments = np.stack([prev, poses[:, :, :2]], axis=2).reshape(k * n, 2, 2)
        segments = np.concatenate([segments, np.full((k * n, 2, 1), 0.01)], axis=2)
        alive = np.stack([b[5] for b in buf]).reshape(-1)
        trail_colours = np.where(alive[:, None], ROBOT_COLOUR, (170, 170, 170)).astype(np.uint8)
        send("world/trails", indexes=index, columns=rr.LineStrips3D.columns(
            strips=list(segments), colors=trail_colours).partition([n] * k))
        self._last_xy = poses[-1, :, :2].copy()
        boxes = np.stack([b[3] for b in buf])  # (K, B, 3)
        delivered = np.stack([b[4] for b in buf])
        nb = boxes.shape[1]
        s = self.cfg.box.size_m / 2
        colours = [z.colour for z in self.cfg.goal_zones]
        yaw = boxes[..., 2].reshape(-1)
        send("world/boxes", indexes=index, columns=rr.Boxes3D.columns(
            centers=np.column_stack([boxes[..., :2].reshape(-1, 2), np.full(k * nb, s)]),
            half_sizes=np.full((k * nb, 3), s),
            quaternions=np.column_stack([np.zeros(k * nb), np.zeros(k * nb), np.sin(yaw / 2), np.cos(yaw / 2)]),
            colors=np.array([_rgb(c) for c in colours] * k, dtype=np.uint8),
            labels=[("delivered " if d else "") + c for row in delivered for c, d in zip(colours, row, strict=True)],
        ).partition([nb] * k))
        z = self.cfg.robot.height_m + 0.05
        for slot, name, colour in ((0, "delivered", DELIVERED), (1, "dropped", DROPPED)):
            origins, vectors, counts = [], [], []
            for b in buf:
                edges = b[7][slot]
                counts.append(len(edges))
                for j, i in edges:
                    origins.append((*b[2][j, :2], z))
                    vectors.append((*(b[2][i, :2] - b[2][j, :2]), 0.0))
            send(f"world/comm/{name}", indexes=index, columns=rr.Arrows3D.columns(
                origins=np.array(origins).reshape(-1, 3), vectors=np.array(vectors).reshape(-1, 3),
                colors=np.tile(np.array(colour, dtype=np.uint8), (len(origins), 1))).partition(counts))
        scans = [(b[0], b[1], b[6]) for b in buf if b[6] is not None]
        if scans:
            points = np.concatenate([p for _, _, p in scans])
            send("world/lidar", indexes=[rr.TimeColumn("tick", sequence=[t for t, _, _ in scans]),
                                         rr.TimeColumn("sim_time", duration=[d for _, d, _ in scans])],
                 columns=rr.Points3D.columns(positions=points).partition([len(p) for _, _, p in scans]))

    def _lidar_points(self, poses: np.ndarray, lidar_m: np.ndarray) -> np.ndarray:
        """Hits of every stride-th beam, in the arena frame."""
        stride, max_range = self.lidar_stride, self.cfg.lidar.max_range_m
        beams = np.arange(0, lidar_m.shape[1], stride)
        r = lidar_m[:, beams]
        a = poses[:, 2:3] + beams * (2 * np.pi / lidar_m.shape[1])
        hit = r < max_range
        x = poses[:, 0:1] + r * np.cos(a)
        y = poses[:, 1:2] + r * np.sin(a)
        return np.column_stack([x[hit], y[hit], np.full(hit.sum(), self.cfg.lidar.height_m)])

    def robot_map(self, robot: int, classes: np.ndarray, grid_shape: tuple[int, int]) -> None:
        """A robot's map, logged by the world's stream (the twin has no robot processes)."""
        self.rec.log(f"maps/robot_{robot}", rr.Image(map_image(classes, grid_shape)))

    def fault(self, text: str, position: tuple[float, float] | None = None) -> None:
        self.event(text, level="WARN")
        if position is not None:
            self.rec.log("world/events", rr.Points3D([(*position, 0.5)], radii=0.12, colors=[DROPPED], labels=[text]))


class RobotRecorder(Recorder):
    """What one robot process logs: its own map (at a lower rate) and how much it received each tick (sent in
    columns every batch_ticks ticks)."""

    def __init__(self, run_id: str, n_robots: int, robot: int, batch_ticks: int = 25, **kw):
        super().__init__(run_id, n_robots, send_properties=False, label=f"robot {robot}", **kw)
        self.robot = robot
        self.batch_ticks = batch_ticks
        self._received: list[tuple[int, float, int, int]] = []

    def map(self, classes: np.ndarray, grid_shape: tuple[int, int]) -> None:
        self.rec.log(f"maps/robot_{self.robot}", rr.Image(map_image(classes, grid_shape)))

    def received(self, tick: int, sim_time_s: float, delivered: int, dropped: int) -> None:
        self._received.append((tick, sim_time_s, delivered, dropped))
        if len(self._received) >= self.batch_ticks:
            self.flush_ticks()

    def flush_ticks(self) -> None:
        if not self._received:
            return
        rows, self._received = self._received, []
        index = [rr.TimeColumn("tick", sequence=[r[0] for r in rows]),
                 rr.TimeColumn("sim_time", duration=[r[1] for r in rows])]
        for k, name in ((2, "delivered"), (3, "dropped")):
            self.rec.send_columns(f"robots/{self.robot}/received/{name}", indexes=index,
                                  columns=rr.Scalars.columns(scalars=[float(r[k]) for r in rows]))


class TrainingRecorder(Recorder):
    """Training curves (`zenfleet train --viz ...`): scalars on an `env_step` timeline under train/ and eval/."""

    def __init__(self, run_id: str, **kw):
        super().__init__(run_id, 0, send_properties=False, label="train", **kw)

    def log(self, env_steps: int, values: dict[str, float], prefix: str) -> None:
        self.rec.set_time("env_step", sequence=int(env_steps))
        self.scalars(values, prefix)
