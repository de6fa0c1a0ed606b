"""`zenfleet world`: the world server process. Physics, sensors and task rules, served over Zenoh.

Lockstep (default): tick t+1 starts when every live robot has acted for tick t (bit-deterministic; a
robot that stays silent past fleet.action_timeout_s is recorded as missing the tick and keeps its last
action). Real time: ticks are paced at ctrl_dt_s / rtf of wall time; an action arriving after its tick's
deadline is a missed deadline and the robot keeps its previous action. The run ends with a final sensor
frame, after which every robot reports its map and its side of the message ledger; the world writes
trajectory.csv, events.jsonl and metrics.json into the run folder."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from zenfleet.comm import keys
from zenfleet.comm.credentials import read_credentials
from zenfleet.comm.messages import (
    ActionCommand,
    MessageLimits,
    Rejected,
    RobotReport,
    SensorBundle,
    decode_action,
    decode_control,
    decode_report,
    encode_sensors,
)
from zenfleet.comm.zenoh_session import Bus, client_config_for
from zenfleet.config import Config, ConfigError, load_config
from zenfleet.config.world import EPISODE_STEPS
from zenfleet.fault_injection.coordinator import FaultCoordinator
from zenfleet.fault_injection.links import LinkFaults
from zenfleet.fault_injection.plan import dropped_robots
from zenfleet.metrics import fleet_metrics, timeline_row
from zenfleet.proc import LAUNCHER_LOST, Stop, StopSignals, die_with_supervisor, name_process, report_resources
from zenfleet.robot_io.actions import Action
from zenfleet.robot_io.frame import SensorFrame
from zenfleet.run_record import METRICS_EVERY_TICKS, RunFiles, _jsonable, mark_manifest
from zenfleet.topologies import build_topology
from zenfleet.viz import recorder_kwargs
from zenfleet.world_server.presence import Presence
from zenfleet.world_server.reports import check_ledger, join_reports
from zenfleet.world_server.world import World

STOP = int(Action.STOP)
_NO_REPORT = RobotReport(-1, -1, np.zeros(0, np.float32), np.zeros((0, 4), np.int64), np.zeros((0, 2), np.int64))



class WorldServer:
    def __init__(self, cfg: Config, creds: dict, run_dir: Path, connect: str | None = None,
                 viz_target: dict | None = None):
        self.cfg = cfg
        self.run_id = creds["run"]
        self.n = cfg.world.n_robots
        self.world = World(cfg.world)
        self.topology = build_topology(cfg.topology, self.n)
        self.dropped = dropped_robots(cfg.seed, self.n, cfg.faults.dropout)
        self.expected = np.ones(self.n, dtype=bool)
        self.expected[self.dropped] = False
        self.adjacency = self.topology.for_run(self.dropped, cfg.topology.dropout_mode)
        self.faults = FaultCoordinator(cfg.faults, self.n, cfg.fleet.mode)
        self.links = LinkFaults(cfg.seed, self.faults.timeline)  # the same fates the robots decide: for viz
        self.viz = None
        if viz_target is not None:
            from zenfleet.viz.session import WorldViz

            self.viz = WorldViz(cfg, creds["run"], viz_target, self.world.ground_truth_map, self.world.grid)
        self.acted: frozenset[int] = frozenset()
        self.presence = Presence(self.n, cfg.fleet.startup_timeout_s,
                                 lambda kind, **fields: self._event(kind, max(self.world.tick, 0), **fields))
        # The same arrays, updated in place: who is present, was ever, and lost at some point.
        self.alive, self.ever_alive, self.restarted = (self.presence.alive, self.presence.ever_alive,
                                                       self.presence.restarted)
        self.files = RunFiles(run_dir)
        self.bus = Bus(client_config_for(creds, connect,
                                         max_message_bytes=MessageLimits.of_run(cfg).max_message_bytes))
        self.bus.watch_link()
        # One subscriber per robot key, not robot/*/action: a robot learns of a subscription only through its
        # own ACL rules, and a wildcard one is not wholly covered by them (delivery then became erratic).
        for i in range(self.n):
            self.bus.subscribe(keys.action(self.run_id, i))
            self.bus.subscribe(keys.report(self.run_id, i))
        self.bus.subscribe(keys.control(self.run_id))
        self.bus.watch_alive(keys.alive(self.run_id, "*"))
        self.bus.declare_alive(keys.alive(self.run_id, "world"))
        self.actions: dict[int, ActionCommand] = {}
        self.reports: dict[int, RobotReport] = {}
        self.invalid: dict[str, int] = {}
        self.misses = np.zeros(self.n, dtype=np.int64)
        self.started_wall: float | None = None
        self.timing = {"publish_s": 0.0, "wait_s": 0.0, "step_s": 0.0}
        self.check_stop: Callable[[], None] = lambda: None  # raises Stop once a stop signal came (main sets it)

    def _event(self, kind: str, tick: int, **fields) -> None:
        """events.jsonl, and the Rerun recording when there is one."""
        self.files.event(kind, tick, **fields)
        if self.viz is not None:
            self.viz.events(tick, [{"kind": kind, **fields}], self.world.robot_poses())

    # --- messages --------------------------------------------------------------------------------------

    def _pump(self, timeout_s: float) -> None:
        """Handle whatever arrives within timeout_s (at least one message if any comes)."""
        self.check_stop()
        self.bus.drain(timeout_s, self._handle)
        self.presence.settle()

    def _handle(self, m) -> None:
        if m.kind in ("link_up", "link_down"):
            self.presence.link(m.kind == "link_up")
            return
        key = keys.parse(self.run_id, m.key)
        if key is None:
            return
        robot = key.robot
        if m.kind in ("alive", "gone"):
            if key.kind == "alive" and robot is not None and robot < self.n and self.expected[robot]:
                self.presence.token(robot, m.kind == "alive", self.bus.connected)
            return
        if key.kind == "control":
            self._control(m.payload)
            return
        if robot is None or robot >= self.n:
            return
        if key.kind == "action":
            cmd = decode_action(m.payload, robot, self.n)
            if isinstance(cmd, Rejected):
                self._invalid(cmd.reason)
            elif cmd.tick > self.world.tick:  # no robot acts on a tick it has not sensed
                self._invalid("tick_window")
            elif cmd.tick == self.world.tick:  # an earlier tick's is a resend that came late: nothing to do
                self.actions[robot] = cmd
        elif key.kind == "report":
            report = decode_report(m.payload, robot, self.n, self.world.grid.nx * self.world.grid.ny)
            if isinstance(report, Rejected):
                self._invalid(report.reason)
            elif report.tick > max(self.world.tick, 0):
                self._invalid("tick_window")
            else:
                self.reports[robot] = report

    def _invalid(self, reason: str) -> None:
        self.invalid[reason] = self.invalid.get(reason, 0) + 1

    def _control(self, payload: bytes) -> None:
        msg = decode_control(payload)
        if isinstance(msg, Rejected):
            self._invalid(msg.reason)
            return
        if msg.command == "status":
            self._ack({"seq": msg.seq, "ok": True, "alive": np.flatnonzero(self.alive).tolist(),
                       "dropped": self.dropped, **self.faults.status(self.world.tick)})
            return
        refusal = self.faults.submit(msg)
        self._event("fault_requested", max(self.world.tick, 0), seq=msg.seq, command=msg.command,
                         args=msg.args, accepted=refusal is None)
        if refusal is not None:
            self._ack(refusal)

    def _ack(self, ack: dict) -> None:
        self.bus.put(keys.world(self.run_id, f"ack/{ack['seq']}"), json.dumps(ack, default=_jsonable).encode())

    def _boundary(self, tick: int) -> None:
        """Faults due at this tick boundary, before its sensors go out: the new timeline to every robot,
        robot faults carried out (a kill or revive is awaited, so lockstep stays deterministic)."""
        b = self.faults.boundary(tick)
        if b.timeline_changed:
            update = {"tick": tick, "timeline": self.faults.timeline.to_list()}
            self.bus.put(keys.world(self.run_id, "faults"), json.dumps(update).encode())
        for change in b.link_changes:
            self._event("fault", tick, **{k: v for k, v in change.items() if k != "tick"})
        for seq, fault in b.robot_actions:
            ok, detail = self._robot_fault(tick, seq, fault)
            if seq is not None:
                self._ack({"seq": seq, "ok": ok, "effective_tick": tick, **detail})
        for ack in b.acks:
            self._ack(ack)

    def _robot_fault(self, tick: int, seq: int | None, fault) -> tuple[bool, dict]:
        """Ask the launcher (it owns the processes) to kill, stop or revive a robot; await the effect."""
        r = fault.robot
        if fault.action == "revive" and (self.alive[r] or not self.expected[r]):
            # Nothing to revive: a running robot, or one not in the run (dropped out); the launcher refuses too.
            self._event("robot_fault_refused", tick, action=fault.action, robot=r)
            return False, {"error": f"robot {r} is {'running' if self.alive[r] else 'not in this run'}"}
        if fault.action == "kill":
            self.presence.killing.add(r)
        sent = time.monotonic()
        self.bus.put(keys.world(self.run_id, "process"), json.dumps(
            {"seq": seq, "action": fault.action, "robot": r, "args": list(fault.args), "tick": tick}).encode())
        self._event("robot_fault", tick, action=fault.action, robot=r, args=list(fault.args),
                         source="schedule" if seq is None else "live", t_mono=sent)
        if fault.action == "hang":  # noticed when its lease runs out (robot_lost)
            return True, {}
        want_alive = fault.action == "revive"
        timeout = 5.0 if fault.action == "kill" else self.cfg.fleet.startup_timeout_s
        while self.alive[r] != want_alive:
            if time.monotonic() - sent > timeout:
                self._event("robot_fault_failed", tick, action=fault.action, robot=r)
                return False, {"error": f"robot {r} not {'back' if want_alive else 'gone'} within {timeout} s"}
            self._pump(0.005)
        latency_ms = round((time.monotonic() - sent) * 1e3, 3)
        self._event("robot_killed" if fault.action == "kill" else "robot_revived", tick, robot=r,
                         latency_ms=latency_ms)
        return True, {"latency_ms": latency_ms}

    def _publish(self, frame: SensorFrame, robots, final: bool = False) -> None:
        acted = tuple(sorted(self.acted))
        for i in robots:
            r = frame.for_robot(int(i))
            bundle = SensorBundle(int(i), int(frame.tick), float(frame.time_s), r["lidar_m"], r["odom_pose"],
                                  r["odom_delta"], float(r["gyro_radps"]), r["accel_mps2"], r["box_visible"],
                                  r["box_range_m"], r["box_bearing_rad"], final, acted)
            self.bus.put(keys.sensors(self.run_id, int(i)), encode_sensors(bundle))

    # --- the run ---------------------------------------------------------------------------------------

    def wait_for_robots(self) -> None:
        deadline = time.monotonic() + self.cfg.fleet.startup_timeout_s
        while not self.alive[self.expected].all():
            if time.monotonic() > deadline:
                missing = np.flatnonzero(~self.alive & self.expected).tolist()
                raise TimeoutError(f"robots {missing} did not come up within {self.cfg.fleet.startup_timeout_s} s")
            self._pump(0.05)

    def run(self, steps: int) -> dict:
        cfg = self.cfg
        frame = self.world.reset(cfg.seed)
        self.started_wall = time.perf_counter()
        self.presence.started = True
        print(f"STARTED {json.dumps({'tick': 0})}", flush=True)
        self._event("episode_started", 0, seed=cfg.seed, topology=self.topology.name, mode=cfg.fleet.mode,
                         robot_poses=self.world.robot_poses(), box_poses=self.world.box_poses())
        if self.dropped:
            self._event("dropout", 0, robots=self.dropped, mode=cfg.topology.dropout_mode)
        last = np.full(self.n, STOP, dtype=np.int64)
        period = cfg.world.ctrl_dt_s / cfg.fleet.rtf
        for _ in range(steps):
            tick = self.world.tick
            self._boundary(tick)
            live = np.flatnonzero(self.alive)
            t0 = time.perf_counter()
            self._publish(frame, live)
            t1 = time.perf_counter()
            if cfg.fleet.mode == "lockstep":
                acts = self._collect_lockstep(frame, tick, last)
            else:
                acts = self._collect_realtime(tick, last, self.started_wall + (tick + 1) * period)
            t2 = time.perf_counter()
            acts[~self.alive] = STOP
            self.acted = frozenset(int(i) for i in np.flatnonzero(self.alive) if self._action_for(i, tick) is not None)
            last = acts
            poses = self.world.robot_poses()
            self.files.trajectory(tick, poses, self.world.robot_velocities(), acts)
            if tick % cfg.fleet.report_every_ticks == 0:  # reports of this tick came before the actions
                self._timeline(tick)
            if self.viz is not None:
                self.links.set_timeline(self.faults.timeline)
                self.viz.tick(tick, poses, self.world.box_poses(), self.world.delivered, self.alive, frame.lidar_m,
                              self.links.edges(self.adjacency, self.alive, tick))
            result = self.world.step(acts)
            self.timing["publish_s"] += t1 - t0
            self.timing["wait_s"] += t2 - t1
            self.timing["step_s"] += time.perf_counter() - t2
            frame = result.sensors
            for event in result.events:
                self._event(**event)
            if self.world.tick % cfg.fleet.progress_every_ticks == 0 or self.world.done:
                self._progress()
            if self.world.tick % METRICS_EVERY_TICKS == 0:
                self.files.write_metrics(self._partial_metrics())
            if self.world.done:
                break
        return self._finish(frame)

    def _collect_lockstep(self, frame: SensorFrame, tick: int, last: np.ndarray) -> np.ndarray:
        fleet = self.cfg.fleet
        acts = last.copy()
        start = time.monotonic()
        resend_at = start + fleet.resend_s
        while True:
            if self.presence.in_gap():  # the router is away: neither a timeout nor a missing action counts
                self._pump(0.02)
                start = resend_at = time.monotonic()
                continue
            pending = [i for i in np.flatnonzero(self.alive) if self._action_for(i, tick) is None]
            if not pending:
                break
            now = time.monotonic()
            if now - start > fleet.action_timeout_s:
                for i in pending:
                    self.misses[i] += 1
                    self._event("action_missing", tick, robot=int(i))
                break
            if now >= resend_at:  # a sensor bundle may have gone out before the robot's subscription landed
                self._publish(frame, pending)
                resend_at = now + fleet.resend_s
            self._pump(0.02)
        for i in np.flatnonzero(self.alive):
            cmd = self._action_for(i, tick)
            if cmd is not None:
                acts[i] = cmd.action
        return acts

    def _collect_realtime(self, tick: int, last: np.ndarray, deadline: float) -> np.ndarray:
        acts = last.copy()
        while time.perf_counter() < deadline:
            self._pump(min(0.005, max(0.0, deadline - time.perf_counter())))
        for i in np.flatnonzero(self.alive):
            cmd = self._action_for(i, tick)
            if cmd is None:
                self.misses[i] += 1
            else:
                acts[i] = cmd.action
        return acts

    def _action_for(self, i: int, tick: int) -> ActionCommand | None:
        cmd = self.actions.get(int(i))
        return cmd if cmd is not None and cmd.tick == tick else None

    def _progress(self) -> None:
        wall = time.perf_counter() - self.started_wall
        out_degree = self.topology.adjacency[:, self.alive].sum()
        line = {"tick": self.world.tick, "sim_time_s": round(self.world.time_s, 3), "wall_s": round(wall, 3),
                "delivered": int(self.world.delivered.sum()), "alive": int(self.alive.sum()),
                "messages_per_s": round(float(out_degree) * self.world.tick / wall, 1) if wall > 0 else 0.0,
                "missed": int(self.misses.sum())}
        print(f"PROGRESS {json.dumps(line)}", flush=True)

    def _partial_metrics(self) -> dict:
        return {"tick": self.world.tick, "sim_time_s": self.world.time_s, "partial": True,
                "transport": int(self.world.delivered.sum()),
                "delivered_boxes": [c for c, d in zip(self.world.box_colours, self.world.delivered, strict=True)
                                    if d],
                "missed_ticks_per_robot": self.misses.tolist(), "alive": np.flatnonzero(self.alive).tolist()}

    def _finish(self, frame: SensorFrame) -> dict:
        """Final frame to every live robot, their reports, the metrics."""
        live = np.flatnonzero(self.alive)
        self._publish(frame, live, final=True)
        deadline = time.monotonic() + self.cfg.fleet.report_timeout_s
        resend_at = time.monotonic() + 1.0
        final = self.world.tick

        def waiting() -> list[int]:
            return [int(i) for i in np.flatnonzero(self.alive) if self.reports.get(int(i), _NO_REPORT).tick != final]

        while waiting():
            if time.monotonic() > deadline:
                break
            if time.monotonic() > resend_at:
                self._publish(frame, waiting(), True)
                resend_at = time.monotonic() + 1.0
            self._pump(0.05)
        wall = time.perf_counter() - self.started_wall
        print(f"ENDED {json.dumps({'tick': self.world.tick})}", flush=True)  # robots may leave from here on
        self.bus.put(keys.world(self.run_id, "status"), json.dumps({"state": "done", "tick": self.world.tick}).encode())
        metrics = self.metrics() | {
            "mode": self.cfg.fleet.mode, "rtf": self.cfg.fleet.rtf, "wall_time_s": round(wall, 4),
            "real_time_factor": round(self.world.time_s / wall, 2) if wall > 0 else None,
            "missed_deadlines": int(self.misses.sum()), "missed_ticks_per_robot": self.misses.tolist(),
            "terminated": bool(self.world.delivered.all()), "reports_missing": waiting(),
            "invalid_at_world": dict(self.invalid),
            "router_link_gaps": self.presence.link_gaps,
            "queue_overflow_at_world": dict(self.bus.overflow),
            "world_ms_per_tick": {k.removesuffix("_s"): round(v / max(self.world.tick, 1) * 1e3, 4)
                                  for k, v in self.timing.items()},
        }
        self.files.write_metrics(metrics)
        self._timeline(final)
        logodds, _, _, reported = self._joined()
        self.files.save_maps(logodds, self.world.ground_truth_map, self.world.grid, reported)
        return metrics

    def _joined(self):
        return join_reports(self.reports, self.n, self.world.grid.nx * self.world.grid.ny)

    def _timeline(self, tick: int) -> None:
        """A timeline.csv row from the reports of this tick (robots report every fleet.report_every_ticks)."""
        current = {i: r for i, r in self.reports.items() if r.tick == tick}
        if not current:
            return
        logodds, ledger, _, _ = self._joined()
        alive = np.zeros(self.n, dtype=bool)
        alive[list(current)] = True
        row = timeline_row(self.cfg, tick=tick, logodds=logodds, ground_truth=self.world.ground_truth_map,
                           alive=alive, delivered=self.world.delivered, ledger=ledger)
        self.files.timeline(row)
        if self.viz is not None:
            self.viz.metrics(row)

    def metrics(self) -> dict:
        """fleet_metrics from the robots' final reports."""
        logodds, ledger, rejected, reported = self._joined()
        # A robot that was killed (its process, and its counts, started over) or never reported has only part
        # of its side of the ledger.
        check = check_ledger(ledger, reported & ~self.restarted, self.expected, self.presence.link_gaps)
        out = fleet_metrics(
            self.cfg, tick=self.world.tick, seed=self.cfg.seed, topology=self.topology.name,
            box_colours=self.world.box_colours, delivered=self.world.delivered, logodds=logodds,
            ground_truth=self.world.ground_truth_map, ledger=ledger, rejected=rejected,
            alive=reported & self.alive,  # a killed robot's last report is not a live robot's map
            adjacency=self.adjacency,
        )
        return out | check

    def close(self) -> None:
        if self.viz is not None:
            self.viz.close()
        self.files.close()
        report_resources("world")
        self.bus.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="zenfleet world", description=__doc__)
    parser.add_argument("--config", required=True, help="the run's resolved config (RUN/config.toml)")
    parser.add_argument("--credentials", required=True, help="RUN/zenoh/credentials/world.json")
    parser.add_argument("--run-dir", required=True, help="the run folder to write into")
    parser.add_argument("--connect", help="router endpoint, e.g. tcp/10.0.0.5:7447 (default: from credentials)")
    parser.add_argument("--steps", type=EPISODE_STEPS.flag(), help="control steps (default: world.episode_steps)")
    parser.add_argument("--viz-save", metavar="PATH", help="write this process's Rerun stream to PATH")
    parser.add_argument("--viz-url", metavar="URL", help="stream to a Rerun viewer or hub at URL")
    args = parser.parse_args(argv)
    name_process("zf-world")
    supervisor = die_with_supervisor(LAUNCHER_LOST)  # a signal of its own: the world writes what it has, and why
    try:
        cfg = load_config(args.config)
        creds = read_credentials(args.credentials)
        if not Path(args.run_dir).is_dir():
            raise ValueError(f"--run-dir: {args.run_dir} is not a folder")
    except (ConfigError, ValueError) as exc:
        print(f"zenfleet world: {exc}", file=sys.stderr)
        return 2

    stops = StopSignals([signal.SIGTERM, signal.SIGINT, LAUNCHER_LOST])
    try:
        server = WorldServer(cfg, creds, Path(args.run_dir), args.connect, recorder_kwargs(args.viz_save, args.viz_url))
    except ConnectionError as exc:
        print(f"zenfleet world: {exc}", file=sys.stderr)
        return 1
    server.check_stop = stops.check
    print("READY world", flush=True)
    try:
        server.wait_for_robots()
        metrics = server.run(args.steps or cfg.world.episode_steps)
        if cfg.viz.figures:
            from zenfleet.viz.figures import write_figures

            write_figures(args.run_dir)
        print(f"DONE {json.dumps({'tick': metrics['tick'], 'ledger_ok': metrics['ledger_ok']})}", flush=True)
        return 0
    except Stop:
        server.files.write_metrics(server._partial_metrics() | {"interrupted": True})
        if stops.signal == LAUNCHER_LOST:  # nobody else is left to say what happened
            server._event("launcher_lost", max(server.world.tick, 0), launcher_pid=supervisor)
            mark_manifest(Path(args.run_dir), status="failed", error="the launcher died during the run")
        return 130
    except TimeoutError as exc:
        print(f"zenfleet world: {exc}", file=sys.stderr)
        return 3
    finally:
        server.close()


if __name__ == "__main__":
    raise SystemExit(main())
