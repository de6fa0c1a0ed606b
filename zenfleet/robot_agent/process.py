"""`zenfleet robot`: one robot as its own process, talking to the world and its neighbours only via Zenoh.

Each tick: the world's sensor bundle arrives; the robot merges its neighbours' messages of the previous tick
(lockstep: it waits for every live in-neighbour's, known through liveliness, up to fleet.message_timeout_s),
senses, observes, runs its controller, publishes its message and then its action. The final bundle ends
the run: the robot merges, senses and sends its report (map and ledger side). It exits when the world
says the run is done, or a second after the world disappeared for good."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from collections.abc import Callable

import numpy as np

from zenfleet.comm import keys
from zenfleet.comm.credentials import read_credentials
from zenfleet.comm.ledger import MessageLedger
from zenfleet.comm.messages import (
    ActionCommand,
    MessageLimits,
    Rejected,
    RobotMessage,
    RobotReport,
    SensorBundle,
    decode_sensors,
    encode_action,
    encode_report,
)
from zenfleet.comm.receive import ReceivePath
from zenfleet.comm.robot_wire import read_robot_message
from zenfleet.comm.zenoh_session import LINK_RACE_S, Bus, client_config_for
from zenfleet.config import Config, ConfigError, load_config
from zenfleet.fault_injection.links import LinkFaults
from zenfleet.fault_injection.plan import build_timeline, dropped_robots
from zenfleet.fault_injection.state import FaultTimeline
from zenfleet.proc import Stop, StopSignals, die_with_supervisor, name_process, report_resources
from zenfleet.robot_agent.brain import RobotBrains, warm
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng
from zenfleet.robot_io.frame import SensorFrame
from zenfleet.topologies import build_topology
from zenfleet.viz import recorder_kwargs

WORLD_GRACE_S = 1.0  # the world's token may blink while this robot's own link reconnects
REALTIME_AHEAD_S = 5.0  # real time: how far ahead of this robot a neighbour's message may be and still be kept
MAX_PENDING_SENSORS = 64  # sensor bundles ahead of this robot's tick
ACTED_KEPT = 1024  # ticks of "who acted" kept (longer than any delay a fault may impose)


class RobotProcess:
    def __init__(self, cfg: Config, robot_id: int, creds: dict, connect: str | None = None, backend: str = "numpy",
                 viz_target: dict | None = None):
        self.cfg = cfg
        self.i = robot_id
        self.run_id = creds["run"]
        n = cfg.world.n_robots
        self.n = n
        adjacency = build_topology(cfg.topology, n).for_run(dropped_robots(cfg.seed, n, cfg.faults.dropout),
                                                            cfg.topology.dropout_mode)
        self.senders = [int(j) for j in np.flatnonzero(adjacency[robot_id])]
        self.receivers = [int(j) for j in np.flatnonzero(adjacency[:, robot_id])]
        self.sender_set = frozenset(self.senders)
        self.brains = RobotBrains(cfg, [robot_id], in_degree=[len(self.senders)])
        self.controller = make_controller(cfg, 1, policy=self._policy(backend))
        self.rng = robot_rng(cfg.seed, robot_id)
        self.ledger = MessageLedger(n)
        limits = MessageLimits.of_run(cfg)
        self.faults = LinkFaults(cfg.seed, build_timeline(cfg.faults, n, cfg.fleet.mode))
        self.path = ReceivePath(self.ledger, limits, cfg.comm.energy_per_message_j, self.faults.delivers)
        self.limits = limits
        self.acted: dict[int, frozenset[int]] = {}  # tick -> robots the world heard from at that tick
        self.neighbour_alive = {j: False for j in set(self.senders) | set(self.receivers)}
        self.world_alive = False
        self.world_gone_since: float | None = None
        self.link_down_since: float | None = None  # our link to the router is down (since)
        self.neighbour_gone_at: dict[int, float] = {}
        self.first_tick: int | None = None  # the first tick this process saw: nothing before it can arrive
        self.newest_tick = -1  # the newest tick the world sent this robot sensors for
        self.routed: set[int] | None = None  # after a lost link: neighbours heard from since (None: all)
        # (tick, sender) -> (payload, message, due): due is a tick in lockstep, a wall time in real time
        self.buffer: dict[tuple[int, int], tuple[bytes, RobotMessage, float]] = {}
        self.pending_sensors: list[SensorBundle] = []
        self.last_tick = -1
        self.taken_tick = -1  # the tick of the bundle being stepped (or last stepped)
        self.last_action: bytes | None = None
        self.done = False
        self.late_messages = 0
        self.timing = {"ticks": 0, "wait_s": 0.0, "work_s": 0.0, "cpu_s": 0.0}
        self.check_stop: Callable[[], None] = lambda: None  # raises Stop once a stop signal came (main sets it)
        self.viz = None
        self.viz_logged = False
        if viz_target is not None:
            from zenfleet.viz.recorder import RobotRecorder

            self.viz = RobotRecorder(self.run_id, n, robot_id, batch_ticks=25 if "save_path" in viz_target else 5,
                                     **viz_target)
        self.bus = Bus(client_config_for(creds, connect, max_message_bytes=limits.max_message_bytes))
        self.bus.watch_link()
        self.bus.subscribe(keys.sensors(self.run_id, robot_id))
        for j in self.senders:
            self.bus.subscribe(keys.comm(self.run_id, j))
        self.bus.subscribe(keys.world(self.run_id))
        self.bus.watch_alive(keys.alive(self.run_id, "world"))
        for j in self.neighbour_alive:
            self.bus.watch_alive(keys.alive(self.run_id, j))
        # Last: once the world sees this token, the router already holds every subscription above.
        self.bus.declare_alive(keys.alive(self.run_id, robot_id))

    def _policy(self, backend: str):
        if self.cfg.policy.kind != "network":
            return None
        if not self.cfg.policy.path:
            raise ConfigError("policy.path", "robot processes need a checkpoint (the launcher writes one for fresh "
                                             "weights)")
        if backend == "torch":
            from zenfleet.policy.network import TorchPolicy

            return TorchPolicy.load(self.cfg.policy.path, self.cfg.policy.target_box)
        from zenfleet.policy.runtime import NumpyPolicy

        return NumpyPolicy.load(self.cfg.policy.path, self.cfg.policy.target_box)

    # --- messages --------------------------------------------------------------------------------------

    def _pump(self, timeout_s: float) -> None:
        self.check_stop()
        self.bus.drain(timeout_s, self._handle)

    def _handle(self, m) -> None:
        if m.kind in ("link_up", "link_down"):
            self._link(m.kind == "link_up")
            return
        key = keys.parse(self.run_id, m.key)
        if key is None:
            return
        if m.kind in ("alive", "gone"):
            if key.kind != "alive":
                return
            if key.sub == "world":
                # Gone may only mean this robot's own link dropped (after a hang, say) and is coming back:
                # leave only if the world stays away (run() checks).
                if m.kind == "alive" and self.world_gone_since is not None:
                    # Back from a lost link: what was sent meanwhile never reached us, and routes to us come
                    # back one by one. Wait for a neighbour only once something of its has arrived again.
                    self.routed = set()
                self.world_alive = m.kind == "alive"
                self.world_gone_since = None if self.world_alive else time.monotonic()
            elif key.robot in self.neighbour_alive:
                if m.kind == "gone" and not self.bus.connected:
                    return  # our own link went, not the neighbour
                if m.kind == "gone":
                    self.neighbour_gone_at[key.robot] = time.monotonic()
                self.neighbour_alive[key.robot] = m.kind == "alive"
            return
        if key.kind == "sensors" and key.robot == self.i:
            bundle = decode_sensors(m.payload, self.i, self.cfg.world.lidar.n_beams, len(self.cfg.world.goal_zones))
            if isinstance(bundle, Rejected):
                print(f"robot {self.i}: rejected sensors ({bundle.reason})", file=sys.stderr)
                return
            self.newest_tick = max(self.newest_tick, bundle.tick)
            if bundle.tick == self.last_tick and self.last_action is not None:
                self.bus.put(keys.action(self.run_id, self.i), self.last_action)  # the world asked again
            elif (starts_a_step(bundle.tick, self.taken_tick, [b.tick for b in self.pending_sensors])
                  and len(self.pending_sensors) < MAX_PENDING_SENSORS):
                self.pending_sensors.append(bundle)
            return
        if key.kind == "comm" and key.robot in self.sender_set:
            sender = key.robot
            decoded = read_robot_message(m.payload, sender, self.limits)
            if isinstance(decoded, Rejected):
                # Counted on arrival: a payload that cannot be read cannot say which tick it belongs to.
                self.path.arrive(sender, self.i, m.payload, decoded=decoded)
                return
            if not self._in_window(decoded.tick):  # a tick no wait of this robot can use: bounded buffer
                self.path.arrive(sender, self.i, m.payload, decoded=Rejected("tick_window", f"tick {decoded.tick}"))
                return
            if self.cfg.fleet.mode == "lockstep":
                due: float = self.faults.due_tick(sender, self.i, decoded.tick)
            else:
                due = time.monotonic() + self.faults.delay(sender, self.i, decoded.tick) / 1000.0
            if self.routed is not None:
                self.routed.add(sender)
                if self.routed >= set(self.senders):
                    self.routed = None
            if decoded.tick < self.last_tick:
                self.late_messages += 1  # its tick is past: merged with the next tick's
            self.buffer[(decoded.tick, sender)] = (m.payload, decoded, due)
            return
        if key.kind == "world" and key.sub == "faults":
            try:
                self.faults.set_timeline(FaultTimeline.from_list(json.loads(m.payload)["timeline"]))
            except (ValueError, KeyError, TypeError) as exc:
                print(f"robot {self.i}: bad fault timeline ignored: {exc}", file=sys.stderr)
            return
        if key.kind == "world" and key.sub == "status":
            try:
                status = json.loads(m.payload)
            except ValueError:
                return
            if isinstance(status, dict) and status.get("state") == "done":
                self.done = True

    def _in_window(self, tick: int) -> bool:
        """Message ticks this robot can still merge: from the oldest a delay fault may hold back (older ones
        are merged late) to one past the newest tick it has sensed or been sent (in real time, a few seconds
        past). A fresh process (a respawned robot) knows no tick yet: it keeps what comes, up to a buffer's
        worth."""
        ahead = 1 if self.cfg.fleet.mode == "lockstep" else 1 + int(REALTIME_AHEAD_S / self.cfg.world.ctrl_dt_s)
        longest = self.faults.timeline.longest_delay
        if tick < self.last_tick - 2 - longest:
            return False
        if self.newest_tick < 0:
            return len(self.buffer) < len(self.senders) * (longest + 4)
        return tick <= self.newest_tick + ahead

    def _link(self, up: bool) -> None:
        """This robot's connection to the router went down or came back (a router restart). Down: every token
        looks gone, so neighbours that went just before it went with the link; and the world's absence is not
        the end of the run until the link has been back for a while."""
        now = time.monotonic()
        if up:
            self.link_down_since = None
            return
        self.link_down_since = now
        for j, at in self.neighbour_gone_at.items():
            if now - at < LINK_RACE_S:
                self.neighbour_alive[j] = True

    def _count_overflow(self) -> None:
        """Samples the bus dropped (a key's queue was full): a neighbour's count as rejected on its link."""
        for key_text, count in self.bus.take_overflow().items():
            key = keys.parse(self.run_id, key_text)
            if key is not None and key.kind == "comm" and key.robot in self.sender_set:
                self.ledger.dropped_invalid[key.robot, self.i] += count
                self.path.rejected[self.i]["queue_overflow"] += count

    # --- the loop --------------------------------------------------------------------------------------

    def run(self) -> None:
        while not self.done:
            now = time.monotonic()
            if self.link_down_since is not None:
                if now - self.link_down_since > self.cfg.fleet.startup_timeout_s * 2:
                    raise Stop("no router")
            elif self.world_gone_since is not None and now - self.world_gone_since > WORLD_GRACE_S:
                raise Stop("the world is gone")
            if self.pending_sensors:
                bundle = min(self.pending_sensors, key=lambda b: b.tick)
                self.pending_sensors = [b for b in self.pending_sensors if b.tick > bundle.tick]
                self.taken_tick = bundle.tick
                self.step(bundle)
            else:
                self._pump(0.05)

    def step(self, bundle: SensorBundle) -> None:
        tick = bundle.tick
        t0 = time.perf_counter()
        c0 = time.process_time()
        if self.first_tick is None:
            self.first_tick = tick
        self._count_overflow()
        if tick > 0:
            self.acted[tick - 1] = frozenset(bundle.acted)
            self.acted.pop(tick - 1 - ACTED_KEPT, None)
        lockstep = self.cfg.fleet.mode == "lockstep"
        if tick == 0:
            self._wait_for_neighbour_tokens()
        if tick > 0 and lockstep:
            self._wait_for_neighbours(tick, bundle.final)
        self.timing["wait_s"] += time.perf_counter() - t0
        inbox, lost = self._due(tick if lockstep else time.monotonic(), tick)
        frame = SensorFrame(tick, bundle.time_s, bundle.lidar_m[None], bundle.odom_pose[None],
                            bundle.odom_delta[None], np.array([bundle.gyro_radps]), bundle.accel_mps2[None],
                            bundle.box_visible[None], bundle.box_range_m[None], bundle.box_bearing_rad[None])
        self.last_tick = tick
        if bundle.final:  # the run is over: merge, sense and report; no action
            self.brains.perceive([inbox], frame)
            self._log_viz(tick, bundle.time_s, len(inbox), lost, final=True)
            self._report(tick, final=True)
            return
        decision, payloads = self.brains.step([inbox], frame, self.rng.random(N_UNIFORMS)[None], self.controller)
        self._log_viz(tick, bundle.time_s, len(inbox), lost)
        if tick % self.cfg.fleet.report_every_ticks == 0:  # before this tick's action: the world has it in time
            self._report(tick)
        if not self.faults.silenced(self.i, tick):
            self.bus.put(keys.comm(self.run_id, self.i), payloads[0])
            self.path.sent(self.i, [j for j in self.receivers if self.neighbour_alive.get(j)], len(payloads[0]))
        self.last_action = encode_action(ActionCommand(self.i, tick, int(decision.actions[0])))
        self.bus.put(keys.action(self.run_id, self.i), self.last_action)
        self.timing["ticks"] += 1
        self.timing["work_s"] += time.perf_counter() - t0
        self.timing["cpu_s"] += time.process_time() - c0

    def _due(self, now: float, tick: int) -> tuple[list[RobotMessage], int]:
        """The buffered messages due by `now` (a tick in lockstep, a wall time in real time) through the receive
        path, in (tick, sender) order: those delivered, and how many the link faults dropped."""
        inbox: list[RobotMessage] = []
        lost = 0
        for key in sorted(k for k, entry in self.buffer.items() if entry[2] <= now and k[0] < tick):
            payload, msg, _ = self.buffer.pop(key)
            delivered = self.path.arrive(key[1], self.i, payload, decoded=msg)
            if delivered is not None:
                inbox.append(delivered)
            else:
                lost += 1
        return inbox, lost

    def _log_viz(self, tick: int, time_s: float, heard: int, lost: int, final: bool = False) -> None:
        if self.viz is None:
            return
        self.viz.received(tick, time_s, heard, lost)
        if tick % self.cfg.viz.map_every_ticks == 0 or final or not self.viz_logged:
            # the first tick too, and flushed: a robot killed early still leaves its part of the recording
            self.viz_logged = True
            self.viz.at(tick, time_s)
            self.viz.map(self.brains.maps.classes(0), self.brains.grid.shape)
            self.viz.flush()

    def _expected(self, tick: int, final: bool = False) -> list[tuple[int, int]]:
        """(message tick, sender) due at `tick`: from in-neighbours the world heard from at that message tick
        (so they sent it) and that were not silenced, whose delay brings it to this tick. At the final tick also
        those a delay holds beyond it: the report counts them lost in flight, as the twin does, so they must
        have arrived by then (else they would be sent and never accounted for)."""
        longest = self.faults.timeline.longest_delay
        out = []
        # A respawned robot subscribed at its first tick: what neighbours sent before then never reached it.
        for t in range(max(0, tick - 1 - longest, self.first_tick or 0), tick):
            for j in self.senders:
                if self.routed is not None and j not in self.routed:
                    continue
                if j not in self.acted.get(t, ()) or self.faults.silenced(j, t):
                    continue
                due = self.faults.due_tick(j, self.i, t)
                if due == tick or final and due > tick:
                    out.append((t, j))
        return out

    def _wait_for_neighbour_tokens(self) -> None:
        """Before the first message: see every neighbour's liveliness token. The world starts once it sees them
        all, but this robot may see them a little later (over TLS, measurably); a message sent before then
        would not be counted as sent while its receiver counts it delivered, and the ledger would not balance."""
        deadline = time.monotonic() + self.cfg.fleet.message_timeout_s
        while not all(self.neighbour_alive.values()) and time.monotonic() < deadline:
            self._pump(0.01)

    def _wait_for_neighbours(self, tick: int, final: bool = False) -> None:
        deadline = time.monotonic() + self.cfg.fleet.message_timeout_s
        expected = self._expected(tick, final)
        while True:
            missing = [key for key in expected if key not in self.buffer]
            if not missing:
                return
            if time.monotonic() > deadline:
                print(f"robot {self.i}: tick {tick}: messages {missing} (tick, sender) not in time", file=sys.stderr)
                return
            self._pump(0.02)

    def _report(self, tick: int, final: bool = False) -> None:
        """The map and this robot's side of the ledger, for the timeline and (final) the run's metrics."""
        self._count_overflow()
        if final:
            for key in sorted(self.buffer):  # still delayed at the end: lost in flight
                self.path.lost_in_flight(key[1], self.i)
            self.buffer.clear()
        received = np.stack([self.ledger.delivered[:, self.i], self.ledger.dropped_fault[:, self.i],
                             self.ledger.dropped_invalid[:, self.i], self.ledger.bytes_delivered[:, self.i]], axis=1)
        sent = np.stack([self.ledger.sent[self.i], self.ledger.bytes_sent[self.i]], axis=1)
        report = RobotReport(self.i, tick, self.brains.maps.logodds[0], received, sent,
                             dict(self.path.rejected[self.i]))
        self.bus.put(keys.report(self.run_id, self.i), encode_report(report))

    def close(self) -> None:
        t = self.timing
        if t["ticks"]:
            per = 1e3 / t["ticks"]
            print(f"robot {self.i}: {t['ticks']} ticks; per tick {t['work_s'] * per:.2f} ms from sensors to action "
                  f"({t['cpu_s'] * per:.2f} ms CPU, {t['wait_s'] * per:.2f} ms waiting for neighbours); "
                  f"{self.late_messages} late messages", file=sys.stderr)
        report_resources(f"robot_{self.i:02d}")
        if self.viz is not None:
            self.viz.close()
        self.bus.close()


def starts_a_step(tick: int, taken_tick: int, pending_ticks) -> bool:
    """Whether a sensor bundle of `tick` is one to step: later than the tick this robot last took up and not
    already waiting. The world re-sends a tick's sensors to a robot silent for fleet.resend_s, as one waiting
    for its neighbours is: such a copy must not make it step that tick twice (sending its message twice)."""
    return tick > taken_tick and tick not in pending_ticks


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="zenfleet robot", description=__doc__)
    parser.add_argument("--id", type=int, required=True, help="robot id")
    parser.add_argument("--config", required=True, help="the run's resolved config (RUN/config.toml)")
    parser.add_argument("--credentials", required=True, help="RUN/zenoh/credentials/robot_NN.json")
    parser.add_argument("--connect", help="router endpoint, e.g. tcp/10.0.0.5:7447 (default: from credentials)")
    parser.add_argument("--backend", choices=("numpy", "torch"), help="policy inference (default: fleet.backend)")
    parser.add_argument("--viz-save", metavar="PATH", help="write this robot's Rerun stream to PATH")
    parser.add_argument("--viz-url", metavar="URL", help="stream to a Rerun viewer or hub at URL")
    args = parser.parse_args(argv)
    name_process(f"zf-robot-{args.id}")
    die_with_supervisor(signal.SIGKILL)  # nothing to write: the world keeps the record (and a hung robot dies too)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    try:
        cfg = load_config(args.config)
        creds = read_credentials(args.credentials)
        if not 0 <= args.id < cfg.world.n_robots:
            raise ValueError(f"--id {args.id} is not a robot of this run (0..{cfg.world.n_robots - 1})")
    except (ConfigError, ValueError) as exc:
        print(f"zenfleet robot: {exc}", file=sys.stderr)
        return 2
    warm(cfg)  # before connecting: the first tick must not wait on loading (or compiling) the kernels

    stops = StopSignals([signal.SIGTERM, signal.SIGINT])
    try:
        robot = RobotProcess(cfg, args.id, creds, args.connect, args.backend or cfg.fleet.backend,
                             recorder_kwargs(args.viz_save, args.viz_url))
    except ConfigError as exc:
        print(f"zenfleet robot: {exc}", file=sys.stderr)
        return 2
    except ConnectionError as exc:
        print(f"zenfleet robot: {exc}", file=sys.stderr)
        return 1
    robot.check_stop = stops.check
    print(f"READY robot {args.id}", flush=True)
    try:
        robot.run()
        return 0
    except Stop as exc:
        print(f"robot {args.id}: stopping: {exc}", file=sys.stderr)
        return 0
    finally:
        robot.close()


if __name__ == "__main__":
    raise SystemExit(main())
