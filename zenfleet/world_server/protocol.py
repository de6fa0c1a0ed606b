"""The world's tick protocol with the robots: sensors out, actions in, the final reports, the launcher told."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

from zenfleet.comm import keys
from zenfleet.comm.messages import SensorBundle, encode_sensors
from zenfleet.comm.zenoh_session import Bus
from zenfleet.config import Config
from zenfleet.robot_io.actions import Action
from zenfleet.robot_io.frame import SensorFrame
from zenfleet.world_server.inbox import Inbox
from zenfleet.world_server.presence import Presence
from zenfleet.world_server.reports import FleetReports

STOP = int(Action.STOP)
FINAL_RESEND_S = 1.0  # the final frame again, to a robot whose last report has not come


class TickProtocol:
    """One tick's exchange with the robots, in fleet.mode. Lockstep: tick t+1 starts when every live robot
    has acted for tick t (bit-deterministic); a robot silent past fleet.action_timeout_s misses the tick and
    keeps its last action, sensors are re-sent every fleet.resend_s (a bundle may have gone out before the
    robot's subscription landed), and while the router link is away nothing counts. Real time: ticks are
    paced at ctrl_dt_s / rtf of wall time; an action after its tick's deadline is a missed deadline and the
    robot keeps its previous action. Misses are counted per robot (`misses`).

    The launcher reads the world's stdout: READY (main), STARTED at tick 0, PROGRESS every
    fleet.progress_every_ticks, ENDED after the last tick (robots may leave from then on)."""

    def __init__(self, cfg: Config, bus: Bus, run_id: str, world, inbox: Inbox, presence: Presence,
                 event: Callable[..., None]):
        self.cfg, self.fleet = cfg, cfg.fleet
        self.bus, self.run_id, self.world, self.inbox, self.presence, self.event = (bus, run_id, world, inbox,
                                                                                    presence, event)
        self.period_s = cfg.world.ctrl_dt_s / cfg.fleet.rtf  # real time: a tick's wall time
        self.misses = np.zeros(cfg.world.n_robots, dtype=np.int64)
        self.acted: frozenset[int] = frozenset()  # who acted last tick: the robots' tick window (SensorBundle)
        self.timing = {"publish_s": 0.0, "wait_s": 0.0, "step_s": 0.0}
        self.started_wall: float | None = None
        self.wall_s = 0.0  # from tick 0 to the end of the final reports

    def wait_for_robots(self, expected: np.ndarray) -> None:
        """Until every robot in the run shows its token (TimeoutError after fleet.startup_timeout_s)."""
        deadline = time.monotonic() + self.fleet.startup_timeout_s
        while not self.presence.alive[expected].all():
            if time.monotonic() > deadline:
                missing = np.flatnonzero(~self.presence.alive & expected).tolist()
                raise TimeoutError(f"robots {missing} did not come up within {self.fleet.startup_timeout_s} s")
            self.inbox.pump(0.05)

    def start(self) -> None:
        self.started_wall = time.perf_counter()
        self.presence.started = True
        _announce("STARTED", {"tick": 0})

    def exchange(self, frame: SensorFrame, tick: int, last: np.ndarray) -> np.ndarray:
        """Tick `tick`'s sensors to every live robot and their actions back: every robot's action, the last one
        where none came in time, STOP for robots not live."""
        t0 = time.perf_counter()
        self.publish(frame, np.flatnonzero(self.presence.alive))
        t1 = time.perf_counter()
        if self.fleet.mode == "lockstep":
            acts = self._lockstep(frame, tick, last)
        else:
            acts = self._realtime(tick, last, self.started_wall + (tick + 1) * self.period_s)
        self.timing["publish_s"] += t1 - t0
        self.timing["wait_s"] += time.perf_counter() - t1
        acts[~self.presence.alive] = STOP
        self.acted = frozenset(int(i) for i in np.flatnonzero(self.presence.alive)
                               if self.inbox.action_for(i, tick) is not None)
        return acts

    @contextmanager
    def timed(self, part: str) -> Iterator[None]:
        """Wall time spent inside, added to timing[part] (world_ms_per_tick in the metrics)."""
        t0 = time.perf_counter()
        yield
        self.timing[part] += time.perf_counter() - t0

    def publish(self, frame: SensorFrame, robots, final: bool = False) -> None:
        acted = tuple(sorted(self.acted))
        for i in robots:
            r = frame.for_robot(int(i))
            bundle = SensorBundle(int(i), int(frame.tick), float(frame.time_s), r["lidar_m"], r["odom_pose"],
                                  r["odom_delta"], float(r["gyro_radps"]), r["accel_mps2"], r["box_visible"],
                                  r["box_range_m"], r["box_bearing_rad"], final, acted)
            self.bus.put(keys.sensors(self.run_id, int(i)), encode_sensors(bundle))

    def _lockstep(self, frame: SensorFrame, tick: int, last: np.ndarray) -> np.ndarray:
        acts = last.copy()
        start = time.monotonic()
        resend_at = start + self.fleet.resend_s
        while True:
            if self.presence.in_gap():  # the router is away: neither a timeout nor a missing action counts
                self.inbox.pump(0.02)
                start = resend_at = time.monotonic()
                continue
            pending = [i for i in np.flatnonzero(self.presence.alive) if self.inbox.action_for(i, tick) is None]
            if not pending:
                break
            now = time.monotonic()
            if now - start > self.fleet.action_timeout_s:
                for i in pending:
                    self.misses[i] += 1
                    self.event("action_missing", tick, robot=int(i))
                break
            if now >= resend_at:
                self.publish(frame, pending)
                resend_at = now + self.fleet.resend_s
            self.inbox.pump(0.02)
        for i in np.flatnonzero(self.presence.alive):
            cmd = self.inbox.action_for(i, tick)
            if cmd is not None:
                acts[i] = cmd.action
        return acts

    def _realtime(self, tick: int, last: np.ndarray, deadline: float) -> np.ndarray:
        acts = last.copy()
        while time.perf_counter() < deadline:
            self.inbox.pump(min(0.005, max(0.0, deadline - time.perf_counter())))
        for i in np.flatnonzero(self.presence.alive):
            cmd = self.inbox.action_for(i, tick)
            if cmd is None:
                self.misses[i] += 1
            else:
                acts[i] = cmd.action
        return acts

    def report_progress(self, adjacency: np.ndarray) -> None:
        """The PROGRESS line, every fleet.progress_every_ticks and at the end (messages per second from the
        topology's links out of live robots)."""
        world = self.world
        if world.tick % self.fleet.progress_every_ticks and not world.done:
            return
        wall = time.perf_counter() - self.started_wall
        out_degree = adjacency[:, self.presence.alive].sum()
        _announce("PROGRESS", {
            "tick": world.tick, "sim_time_s": round(world.time_s, 3), "wall_s": round(wall, 3),
            "delivered": int(world.delivered.sum()), "alive": int(self.presence.alive.sum()),
            "messages_per_s": round(float(out_degree) * world.tick / wall, 1) if wall > 0 else 0.0,
            "missed": int(self.misses.sum())})

    def final_reports(self, frame: SensorFrame, reports: FleetReports) -> list[int]:
        """The final frame to every live robot and their reports awaited (fleet.report_timeout_s), then ENDED
        and "done" on world/status; the live robots whose final report did not come."""
        self.publish(frame, np.flatnonzero(self.presence.alive), final=True)
        deadline = time.monotonic() + self.fleet.report_timeout_s
        resend_at = time.monotonic() + FINAL_RESEND_S
        final = self.world.tick

        def waiting() -> list[int]:
            return reports.missing(np.flatnonzero(self.presence.alive), final)

        while waiting():
            if time.monotonic() > deadline:
                break
            if time.monotonic() > resend_at:
                self.publish(frame, waiting(), True)
                resend_at = time.monotonic() + FINAL_RESEND_S
            self.inbox.pump(0.05)
        self.wall_s = time.perf_counter() - self.started_wall
        _announce("ENDED", {"tick": final})
        self.bus.put(keys.world(self.run_id, "status"), json.dumps({"state": "done", "tick": final}).encode())
        return waiting()

    def summary(self) -> dict:
        """The protocol's part of metrics.json."""
        ticks = max(self.world.tick, 1)
        return {"mode": self.fleet.mode, "rtf": self.fleet.rtf, "wall_time_s": round(self.wall_s, 4),
                "real_time_factor": round(self.world.time_s / self.wall_s, 2) if self.wall_s > 0 else None,
                "missed_deadlines": int(self.misses.sum()), "missed_ticks_per_robot": self.misses.tolist(),
                "world_ms_per_tick": {k.removesuffix("_s"): round(v / ticks * 1e3, 4) for k, v in self.timing.items()}}


def _announce(word: str, fields: dict) -> None:
    print(f"{word} {json.dumps(fields)}", flush=True)
