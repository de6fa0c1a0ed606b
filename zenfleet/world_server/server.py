"""`zenfleet world`: the world server process. Physics, sensors and task rules, served over Zenoh.

Each tick: the faults due at its boundary, its sensors out and the robots' actions in (in lockstep, the
default and bit-deterministic, or paced in real time), the physics step. The run ends with a final sensor
frame, after which every robot reports its map and its side of the message ledger; the world writes
trajectory.csv, timeline.csv, events.jsonl, metrics.json and maps.npz into the run folder."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

import numpy as np

from zenfleet.comm.credentials import read_credentials
from zenfleet.comm.messages import MessageLimits
from zenfleet.comm.zenoh_session import Bus, client_config_for, close_within
from zenfleet.config import Config, ConfigError, load_config
from zenfleet.config.world import EPISODE_STEPS
from zenfleet.episode_record import EpisodeRecorder
from zenfleet.fault_injection.links import LinkFaults
from zenfleet.fault_injection.plan import dropped_robots
from zenfleet.proc import (
    LAUNCHER_LOST,
    Stop,
    StopSignals,
    die_with_supervisor,
    leave_now,
    name_process,
    report_resources,
)
from zenfleet.robot_io.frame import SensorFrame
from zenfleet.run_record import RunFiles, mark_manifest
from zenfleet.topologies import build_topology
from zenfleet.viz import recorder_kwargs
from zenfleet.world_server.faults import WorldFaults
from zenfleet.world_server.inbox import Inbox
from zenfleet.world_server.presence import Presence
from zenfleet.world_server.protocol import STOP, TickProtocol
from zenfleet.world_server.reports import FleetReports
from zenfleet.world_server.world import World


class WorldServer:
    """The world of one fleet run and its parts: the inbox (what arrives), presence (who is there), the tick
    protocol (sensors out, actions in), the faults (at tick boundaries), the robots' reports (metrics) and the
    episode's recorder (the run folder, and Rerun when `viz_target` is given)."""

    def __init__(self, cfg: Config, creds: dict, run_dir: Path, connect: str | None = None,
                 viz_target: dict | None = None):
        self.cfg = cfg
        self.n = n = cfg.world.n_robots
        self.world = World(cfg.world)
        self.topology = build_topology(cfg.topology, n)
        self.dropped = dropped_robots(cfg.seed, n, cfg.faults.dropout)
        self.expected = np.ones(n, dtype=bool)
        self.expected[self.dropped] = False
        self.adjacency = self.topology.for_run(self.dropped, cfg.topology.dropout_mode)
        self.files = RunFiles(run_dir)
        self.reports = FleetReports(cfg, self.world)
        viz = None
        if viz_target is not None:
            from zenfleet.viz.session import WorldViz

            viz = WorldViz(cfg, creds["run"], viz_target, self.world.ground_truth_map, self.world.grid)
        self.recorder = EpisodeRecorder(cfg, self.files, self.world, self.world.grid, self.reports.timeline_row,
                                        self._partial_metrics, viz)
        self.presence = Presence(n, cfg.fleet.startup_timeout_s,
                                 lambda kind, **fields: self.recorder.event(kind, max(self.world.tick, 0), **fields))
        self.bus = Bus(client_config_for(creds, connect,
                                         max_message_bytes=MessageLimits.of_run(cfg).max_message_bytes))
        self.bus.watch_link()
        self.inbox = Inbox(self.bus, creds["run"], self.world, self.presence, self.reports, self.expected,
                           lambda msg: self.faults.control(msg))
        self.faults = WorldFaults(cfg, self.bus, creds["run"], self.world, self.presence, self.dropped,
                                  self.inbox.pump, self.recorder.event)
        self.protocol = TickProtocol(cfg, self.bus, creds["run"], self.world, self.inbox, self.presence,
                                     self.recorder.event)
        self.links = LinkFaults(cfg.seed, self.faults.timeline)  # the same fates the robots decide: for viz

    def run(self, steps: int) -> dict:
        """The episode: at each tick its fault boundary, the exchange with the robots, the record, the step."""
        frame = self.world.reset(self.cfg.seed)
        self.protocol.start()
        self.recorder.event("episode_started", 0, seed=self.cfg.seed, topology=self.topology.name,
                            mode=self.cfg.fleet.mode, robot_poses=self.world.robot_poses(),
                            box_poses=self.world.box_poses())
        if self.dropped:
            self.recorder.event("dropout", 0, robots=self.dropped, mode=self.cfg.topology.dropout_mode)
        acts = np.full(self.n, STOP, dtype=np.int64)
        for _ in range(steps):
            tick = self.world.tick
            self.faults.boundary(tick)  # before this tick's sensors go out
            acts = self.protocol.exchange(frame, tick, acts)
            with self.protocol.timed("step_s"):
                # reports of this tick came before the actions: its timeline row is whole
                self.recorder.tick(tick, acts, self.presence.alive, frame.lidar_m, self._edges)
                result = self.world.step(acts)
            frame = result.sensors
            self.recorder.events(result.events)
            self.protocol.report_progress(self.topology.adjacency)
            self.recorder.stepped()
            if self.world.done:
                break
        return self._finish(frame)

    def _edges(self, tick: int):
        """The communication graph of `tick` for the viz, under the fault timeline as it stands."""
        self.links.set_timeline(self.faults.timeline)
        return self.links.edges(self.adjacency, self.presence.alive, tick)

    def _finish(self, frame: SensorFrame) -> dict:
        """The final frame, the robots' final reports, the metrics and the end of the record."""
        missing = self.protocol.final_reports(frame, self.reports)
        metrics = self.reports.metrics(self.topology.name, self.adjacency, self.presence, self.expected) | {
            **self.protocol.summary(), "terminated": bool(self.world.delivered.all()), "reports_missing": missing,
            "invalid_at_world": dict(self.inbox.invalid), "router_link_gaps": self.presence.link_gaps,
            "queue_overflow_at_world": dict(self.bus.overflow),
        }
        logodds, _, _, reported = self.reports.joined()
        self.recorder.finish(metrics, logodds, reported)
        return metrics

    def _partial_metrics(self) -> dict:
        return {"tick": self.world.tick, "sim_time_s": self.world.time_s, "partial": True,
                "transport": int(self.world.delivered.sum()),
                "delivered_boxes": [c for c, d in zip(self.world.box_colours, self.world.delivered, strict=True)
                                    if d],
                "missed_ticks_per_robot": self.protocol.misses.tolist(),
                "alive": np.flatnonzero(self.presence.alive).tolist()}

    def interrupted(self, launcher_pid: int | None) -> None:
        """A run stopped by a signal: the partial metrics marked so; with `launcher_pid`, the launcher died and
        the world is the one left to say so."""
        self.files.write_metrics(self._partial_metrics() | {"interrupted": True})
        if launcher_pid is not None:
            self.recorder.event("launcher_lost", max(self.world.tick, 0), launcher_pid=launcher_pid)

    def close(self) -> bool:
        """Everything written and closed; False if the Zenoh session did not close in time (then leave)."""
        self.recorder.close()
        self.files.close()
        report_resources("world")
        return close_within(self.bus.close)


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
    server.inbox.check_stop = stops.check
    print("READY world", flush=True)
    try:
        try:
            server.protocol.wait_for_robots(server.expected)
            metrics = server.run(args.steps or cfg.world.episode_steps)
            print(f"DONE {json.dumps({'tick': metrics['tick'], 'ledger_ok': metrics['ledger_ok']})}", flush=True)
            code = 0
        except Stop:
            lost = stops.signal == LAUNCHER_LOST  # nobody else is left to say what happened
            server.interrupted(supervisor if lost else None)
            if lost:
                mark_manifest(Path(args.run_dir), status="failed", error="the launcher died during the run")
            code = 130
        except TimeoutError as exc:
            print(f"zenfleet world: {exc}", file=sys.stderr)
            code = 3
    except BaseException:  # a bug: close as always, and let it show
        server.close()
        raise
    if not server.close():  # all is written: do not wait on zenoh's teardown
        leave_now(code)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
