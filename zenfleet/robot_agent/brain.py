"""The robot core, transport-free: map, memories, observation and messages of R robots, and their one step.

A robot's control step, the same in its own process (R = 1) and in the twin (R = B x N), is `RobotBrains.step`:
  1. `perceive`: hear the messages due now (map delta, pose, boxes, intent), take this tick's readings (scan
     into the map, box detections into memory) and build the observation;
  2. the controller decides (action, intent and any box belief to drop) from what `view` shows it;
  3. `respond`: remember the action and compose this tick's message (what it newly learned, within the byte
     budget) for the neighbours.
A learning environment runs the same two halves with the learner's decision between them (a Gym-style env
returns the observation before it is handed the action)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from zenfleet.comm import robot_wire
from zenfleet.comm.messages import PROTOCOL_VERSION, MessageLimits, RobotMessage
from zenfleet.comm.robot_wire import cell_width, max_message_bytes, read_robot_message
from zenfleet.config.schema import Config
from zenfleet.grid import GridSpec, arena_grid
from zenfleet.robot_agent import kernels
from zenfleet.robot_agent import observation as ob
from zenfleet.robot_agent.box_memory import BoxMemory
from zenfleet.robot_agent.neighbours import NeighbourTable
from zenfleet.robot_agent.occupancy import OccupancyMaps
from zenfleet.robot_io import observation_spec as spec
from zenfleet.robot_io.frame import SensorFrame


@dataclass(frozen=True)
class RobotView:
    """What a controller may read of R robots (arrays shared with the brain: read, never write)."""

    ids: np.ndarray  # (R,) robot ids
    tick: np.ndarray  # (R,)
    pose: np.ndarray  # (R, 3) odometry estimate
    lidar_m: np.ndarray  # (R, beams)
    box_visible: np.ndarray  # (R, boxes)
    box_xy: np.ndarray  # (R, boxes, 2) believed positions
    box_seen_tick: np.ndarray  # (R, boxes) tick of that belief, -1: unknown
    box_in_goal: np.ndarray  # (R, boxes) believed inside its goal zone
    goal_xy: np.ndarray  # (boxes, 2) goal zone centres
    neighbour_pose: np.ndarray  # (R, N, 3) as last reported
    neighbour_recent: np.ndarray  # (R, N) heard within comm.neighbour_memory_ticks (never the robot itself)
    neighbour_intent: np.ndarray  # (R, N) the box each works on, -1: none
    grid: GridSpec
    maps: OccupancyMaps  # read through classes(row)

    def map_classes(self, row: int) -> np.ndarray:
        """(cells,) int8 of row's own map: +1 occupied, -1 free, 0 unknown."""
        return self.maps.classes(row)


@dataclass(frozen=True)
class Decision:
    """A controller's output for R robots: actions, intents (the box each works on, -1: none) and box beliefs to
    drop (found stale: (R, boxes) bool, or None)."""

    actions: np.ndarray
    intents: np.ndarray
    forget: np.ndarray | None = None


class Controller(Protocol):
    def reset(self) -> None: ...

    def decide(self, view: RobotView, obs: np.ndarray, uniforms: np.ndarray) -> Decision:
        """One decision per robot row; `uniforms` (R, N_UNIFORMS) are the robots' own random draws."""


class RobotBrains:
    """State of the robots `ids` (global robot ids), one row each. `in_degree[r]` is how many robots row r
    is meant to hear (for the observation's heard fraction); `n_threads` insert the scans (OccupancyMaps)."""

    def __init__(self, cfg: Config, ids, in_degree=None, n_threads: int = 1):
        self.cfg = cfg
        self.ids = np.asarray(ids, dtype=np.int64)
        n_rows = len(self.ids)
        self.grid = arena_grid(cfg.world)
        self.maps = OccupancyMaps(self.grid, n_rows, cfg.mapping, n_threads)
        self.neighbours = NeighbourTable(n_rows, cfg.world.n_robots)
        self.boxes = BoxMemory(n_rows, cfg.world.goal_zones)
        self.history = np.full((n_rows, spec.HISTORY), -1, dtype=np.int64)
        self.in_degree = np.ones(n_rows) if in_degree is None else np.asarray(in_degree, dtype=float)
        self.heard_now = np.zeros(n_rows, dtype=np.int64)
        self.tick = np.zeros(n_rows, dtype=np.int64)  # each row's tick (rows of different worlds differ)
        # Each row's last readings, what the observation and the controllers read (perceive fills them in).
        w, k = cfg.world, len(cfg.world.goal_zones)
        self.frame = SensorFrame(self.tick, 0.0, np.zeros((n_rows, w.lidar.n_beams)), np.zeros((n_rows, 3)),
                                 np.zeros((n_rows, 2)), np.zeros(n_rows), np.zeros((n_rows, 2)),
                                 np.zeros((n_rows, k), dtype=bool), np.zeros((n_rows, k)), np.zeros((n_rows, k)))
        self.obs = np.zeros((n_rows, spec.OBS_DIM), dtype=np.float32)
        self._all_rows = np.arange(n_rows)
        self._width = cell_width(self.maps.n_cells)
        # a tick's messages: rows of bytes, their lengths, the cells each has room for, its delta and its size
        self._out = np.zeros((0, max_message_bytes(cfg.comm.budget_bytes, len(cfg.world.goal_zones))), np.uint8)
        self._lengths = self._room = self._counts = np.zeros(0, dtype=np.int64)
        self._cells, self._values = np.zeros((0, 0), dtype=np.uint32), np.zeros((0, 0), dtype=np.int8)

    @property
    def odom(self) -> np.ndarray:
        """(R, 3) each row's odometry pose estimate (from its last readings)."""
        return self.frame.odom_pose

    def reset(self, rows=slice(None)) -> None:
        """Forget everything (of `rows` only, when given: one world of a batch)."""
        self.maps.reset(rows)
        self.neighbours.reset(rows)
        self.boxes.reset(rows)
        self.history[rows] = -1
        self.heard_now[rows] = 0
        self.tick[rows] = 0

    # --- the step --------------------------------------------------------------------------------------

    def step(self, inbox: Sequence[Sequence[RobotMessage]], frame: SensorFrame, uniforms: np.ndarray,
             controller: Controller) -> tuple[Decision, list[bytes]]:
        """One control step of every row: its messages due now, its readings and its random draws in; its
        decision and its message out (one payload per row)."""
        obs = self.perceive(inbox, frame)
        decision = controller.decide(self.view(), obs, uniforms)
        return decision, self.respond(decision)

    def perceive(self, inbox: Sequence[Sequence[RobotMessage]], frame: SensorFrame, rows=None) -> np.ndarray:
        """Hear inbox[k] (row k's messages due now, in (tick, sender) order), sense `frame` (one row per robot;
        its tick one number or one per row) and return the (R, 81) float32 observation of every row. With `rows`
        (indices), only those rows perceive (inbox and frame are theirs alone); the others keep what they had."""
        every = rows is None
        rows = self._all_rows if every else np.asarray(rows, dtype=np.int64)
        self._hear(rows, inbox)
        self._hold(frame, slice(None) if every else rows)  # (a slice assigns faster than an index array)
        poses = self.odom[rows]
        self.maps.integrate(poses, frame.lidar_m, self.cfg.world.lidar.max_range_m, rows)
        self.boxes.observe(rows, poses, frame.box_visible, frame.box_range_m, frame.box_bearing_rad,
                           self.tick[rows])
        self._observe(rows)
        return self.obs.copy()

    def respond(self, decision: Decision, rows: Sequence[int] | None = None) -> list[bytes]:
        """Remember every row's action, drop the beliefs it found stale, and compose the message of `rows`
        (default all; in index order) for this tick. Ends the tick."""
        if decision.forget is not None:
            self.boxes.forget(decision.forget)
        self.history[:, 1:] = self.history[:, :-1]
        self.history[:, 0] = decision.actions
        rows = self._all_rows if rows is None else np.asarray(rows, dtype=np.int64)
        return self._compose(rows, decision.intents)

    def view(self) -> RobotView:
        nb = self.neighbours
        recent = nb.recent(self.tick, self.cfg.comm.neighbour_memory_ticks)
        recent[np.arange(len(self.ids)), self.ids] = False
        f = self.frame
        return RobotView(self.ids, self.tick, self.odom, f.lidar_m, f.box_visible, self.boxes.xy,
                         self.boxes.seen_tick, self.boxes.in_goal(), self.boxes.goal_xy, nb.pose, recent, nb.intent,
                         self.grid, self.maps)

    # --- its parts -------------------------------------------------------------------------------------

    def _hear(self, rows: np.ndarray, inbox: Sequence[Sequence[RobotMessage]]) -> None:
        """Every message of inbox[k] heard by row rows[k], in order: flattened into arrays, one kernel call. A
        message several rows hear (the twin hands one decoded message to all its receivers) is flattened once."""
        if len(rows) != len(inbox):
            raise ValueError(f"{len(inbox)} inboxes for {len(rows)} rows")
        heard_rows: list[int] = []
        which: list[int] = []  # per delivery: its message's index in msgs
        msgs: list[RobotMessage] = []
        index: dict[int, int] = {}  # id() of a message -> its index (msgs keeps each alive meanwhile)
        for r, messages in zip(rows.tolist(), inbox, strict=True):
            for m in messages:
                k = index.get(id(m))
                if k is None:
                    k = index[id(m)] = len(msgs)
                    msgs.append(m)
                heard_rows.append(r)
                which.append(k)
        if not msgs:
            return
        # one pass over the messages into flat lists: numpy builds an array from a flat list of numbers far
        # faster than from tuples
        heads: list[int] = []  # per message: sender, tick, intent, cell count, sighting count
        poses: list[float] = []
        boxes: list[float] = []
        for m in msgs:
            heads += (m.sender, m.tick, m.intent, len(m.cells), len(m.boxes))
            poses += m.pose
            for sighting in m.boxes:
                boxes += sighting
        # transposed copies: contiguous columns, so the kernel is compiled for one array layout only (a
        # column view is contiguous only for a single message, and warm() could not compile both)
        head = np.array(heads, dtype=np.int64).reshape(-1, 5).T.copy()
        box = np.array(boxes, dtype=np.float64).reshape(-1, 4).T.copy()
        kernels.hear_messages(
            np.array(heard_rows, dtype=np.int64), np.array(which, dtype=np.int64), head[0], head[1],
            np.array(poses, dtype=np.float64).reshape(-1, 3), head[2], _starts(head[3]),
            np.concatenate([m.cells for m in msgs]).astype(np.uint32, copy=False),
            np.concatenate([m.values for m in msgs]).astype(np.int8, copy=False), _starts(head[4]),
            box[0].astype(np.int64), box[1], box[2], box[3].astype(np.int64), self.maps.logodds,
            self.cfg.mapping.l_max, self.neighbours.pose, self.neighbours.heard_tick, self.neighbours.intent,
            self.boxes.xy, self.boxes.seen_tick, self.heard_now)

    def _hold(self, frame: SensorFrame, rows: np.ndarray | slice) -> None:
        """Keep these rows' readings and their tick."""
        for k in SensorFrame.ARRAYS:
            getattr(self.frame, k)[rows] = getattr(frame, k)
        self.tick[rows] = frame.tick

    def _observe(self, rows: np.ndarray) -> None:
        f, w, g = self.frame, self.cfg.world, self.grid
        step = w.ctrl_dt_s
        ob.build_observations(
            self.obs, rows, f.lidar_m, ob.sector_of_beam(f.lidar_m.shape[1]), w.lidar.max_range_m, self.odom,
            f.odom_delta, f.gyro_radps, f.accel_mps2, self.history, self.heard_now, self.in_degree, self.ids,
            self.neighbours.pose, self.neighbours.heard_tick, self.tick, self.cfg.comm.neighbour_memory_ticks,
            self.maps.logodds, g.x0_m, g.y0_m, g.cell_m, g.nx, g.ny, self.boxes.xy, self.boxes.seen_tick,
            self.boxes.zone_lo, self.boxes.zone_hi, self.boxes.goal_xy, w.arena.size_m / 2, w.arena.size_m,
            w.robot.forward_speed_mps * step, w.robot.turn_rate_radps * step, w.robot.turn_rate_radps,
            w.episode_steps, spec.box_crew(self.cfg.policy.target_box))

    def _compose(self, rows: np.ndarray, intents: np.ndarray) -> list[bytes]:
        """The message of each of `rows` (distinct) this tick: pose estimate, box beliefs, intent and as much of
        what it newly learned as the byte budget leaves room for. Three kernel calls for every row together:
        the heads (their lengths fix the room), the deltas, the cells after the heads."""
        n = len(rows)
        if len(self._out) < n:
            self._out = np.zeros((n, self._out.shape[1]), dtype=np.uint8)
            self._lengths, self._room, self._counts = (np.zeros(n, dtype=np.int64) for _ in range(3))
        out, lengths, room, counts = self._out, self._lengths, self._room, self._counts
        robot_wire.write_heads(rows, PROTOCOL_VERSION, self.ids, self.tick, self.cfg.world.ctrl_dt_s, self.odom,
                               np.asarray(intents, dtype=np.int64), self.boxes.seen_tick, self.boxes.xy, self._width,
                               self.cfg.comm.budget_bytes, out, lengths, room)
        width = int(room[:n].max(initial=0))
        if self._cells.shape[0] < n or self._cells.shape[1] < width:
            shape = (max(n, self._cells.shape[0]), max(width, self._cells.shape[1]))
            self._cells, self._values = np.zeros(shape, dtype=np.uint32), np.zeros(shape, dtype=np.int8)
        self.maps.take_deltas(rows, room, self._cells, self._values, counts)
        robot_wire.write_all_cells(out, lengths, self._cells, self._values, counts[:n], self._width)
        self.heard_now[rows] = 0
        return [out[k, :size].tobytes() for k, size in enumerate(lengths[:n].tolist())]


def _starts(counts: np.ndarray) -> np.ndarray:
    """(len + 1,) offsets of consecutive runs of these lengths."""
    out = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=out[1:])
    return out


def warm(cfg: Config) -> None:
    """Load (or, the first time, compile into numba's cache) every kernel of a robot's step, as a robot process
    calls them: one throwaway step before the first real one, so no tick waits on the compiler."""
    brains = RobotBrains(cfg, [0])
    w = cfg.world
    k = len(w.goal_zones)
    frame = SensorFrame(0, 0.0, np.full((1, w.lidar.n_beams), w.lidar.max_range_m / 2), np.zeros((1, 3)),
                        np.zeros((1, 2)), np.zeros(1), np.zeros((1, 2)), np.ones((1, k), dtype=bool), np.ones((1, k)),
                        np.zeros((1, k)))
    brains.perceive([[]], frame)
    payload = brains.respond(Decision(np.array([0]), np.array([-1])))[0]
    limits = MessageLimits.of_run(cfg)
    brains.perceive([[read_robot_message(payload, 0, limits) for _ in range(2)]], frame)  # two, as most ticks
    brains.view().map_classes(0)  # what the baseline's frontier search reads
