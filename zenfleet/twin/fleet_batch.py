"""FleetBatch: B in-process fleets stepped together (the twin's engine, and the trainer's batched env).

Physics runs on MuJoCo's batch thread pool; the B*N robot brains are one vectorised RobotBrains (row
b*N + i is robot i of fleet b); each fleet has its own local transport, receive path, ledger and energy.
Fleet b of a batch is bit-identical to a lone fleet with the same seed. Finished fleets are not reset
automatically: the caller resets them (`reset(seeds, ids=...)`), as CleanRL-style loops do."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from zenfleet.comm.ledger import MessageLedger
from zenfleet.comm.local import LocalTransport
from zenfleet.comm.messages import MessageLimits
from zenfleet.comm.receive import LinkFilter, ReceivePath
from zenfleet.config.schema import Config
from zenfleet.fault_injection.coordinator import scheduled_link_changes
from zenfleet.fault_injection.links import LinkFaults
from zenfleet.fault_injection.outages import RobotChange, RobotConditions, RobotFaultExecutor
from zenfleet.fault_injection.plan import build_timeline, dropped_robots, robot_faults
from zenfleet.grid import arena_grid
from zenfleet.metrics import composite_score, fleet_metrics, truth_classes
from zenfleet.robot_agent.brain import Decision, RobotBrains
from zenfleet.robot_io.frame import SensorFrame
from zenfleet.robot_io.observation_spec import OBS_DIM
from zenfleet.topologies import build_topology, without_inactive
from zenfleet.world_server.world_batch import WorldBatch

STOP = 3


@dataclass(frozen=True)
class FleetStep:
    obs: np.ndarray  # (B, N, 81) float32
    reward: np.ndarray  # (B,) team reward: the change of the composite score
    reward_terms: np.ndarray  # (B, 3) its parts: w_trans x delivered, w_map x map gain (%), -w_energy x J
    terminated: np.ndarray  # (B,) every box delivered
    truncated: np.ndarray  # (B,) step limit
    events: list[list[dict]]  # per fleet: task events of this step


class FleetBatch:
    def __init__(self, cfg: Config, n_envs: int = 1, n_threads: int = 1,
                 link_filters: Callable[[int], LinkFilter] | None = None):
        """`link_filters(b)` gives fleet b's fault hook (default: deliver everything)."""
        self.cfg = cfg
        self.n_envs = n_envs
        self.n = n = cfg.world.n_robots
        self.world = WorldBatch(cfg.world, n_envs, n_threads)
        self.topology = build_topology(cfg.topology, n)
        self.grid = arena_grid(cfg.world)
        self.limits = MessageLimits(cfg.comm.budget_bytes, self.grid.nx * self.grid.ny, n, self.world.n_boxes)
        self._link_filters = link_filters
        self.alive = np.ones((n_envs, n), dtype=bool)
        self.adjacency = np.repeat(self.topology.adjacency[None], n_envs, axis=0)
        # After pre-run dropout (rewired per dropout_mode); live kills only remove on top of it.
        self.base_adjacency = self.adjacency.copy()
        self.killed = np.zeros((n_envs, n), dtype=bool)
        self.hung_until = np.full((n_envs, n), -1, dtype=np.int64)  # -1: not hung; huge: until revived
        self.faults = [LinkFaults(0, build_timeline(cfg.faults, n)) for _ in range(n_envs)]
        self.robot_faults = robot_faults(cfg.faults, n)
        self.link_changes = scheduled_link_changes(cfg.faults)
        self.brains = RobotBrains(cfg, np.tile(np.arange(n), n_envs), np.tile(self.topology.adjacency.sum(1), n_envs),
                                  n_threads=n_threads)
        self.obs = np.zeros((n_envs, n, OBS_DIM), dtype=np.float32)
        self.events: list[list[dict]] = [[] for _ in range(n_envs)]
        self.seeds = np.zeros(n_envs, dtype=np.int64)
        self.ledgers = [MessageLedger(n) for _ in range(n_envs)]
        self.paths: list[ReceivePath] = []
        self.transports: list[LocalTransport] = []
        for b in range(n_envs):
            self._new_comm(b)
        self._truth = truth_classes(self.world.ground_truth_map)
        self._terms = np.zeros((n_envs, 3))  # transport, map accuracy %, energy J: the score's terms now
        self.profile = {"robot_core_s": 0.0}  # the robots' steps, transport included (per step: world.profile)

    def _new_comm(self, b: int) -> None:
        self.ledgers[b] = MessageLedger(self.n)
        link_filter = self._link_filters(b) if self._link_filters else self.faults[b].delivers
        path = ReceivePath(self.ledgers[b], self.limits, self.cfg.comm.energy_per_message_j, link_filter)
        transport = LocalTransport(path, self.adjacency[b], due=self.faults[b].due_tick)
        if b < len(self.paths):
            self.paths[b], self.transports[b] = path, transport
        else:
            self.paths.append(path)
            self.transports.append(transport)

    @property
    def frame(self) -> SensorFrame:
        """Every robot's last readings, (B*N, ...) rows: what controllers read."""
        return self.brains.frame

    def rows(self, b: int) -> slice:
        return slice(b * self.n, (b + 1) * self.n)

    # --- episodes --------------------------------------------------------------------------------------

    def reset(self, seeds: Sequence[int], ids: Sequence[int] | None = None,
              dropped: Sequence[Sequence[int]] | None = None, robot_poses=None, box_poses=None) -> np.ndarray:
        """Reset fleets `ids` (default all) with one seed each; optional per fleet: pre-run dropout (robot
        ids; default: faults.dropout's seeded choice), and robot / box poses instead of the seeded layout."""
        ids = list(range(self.n_envs)) if ids is None else [int(b) for b in ids]
        frame = self.world.reset(seeds, ids, robot_poses=robot_poses, box_poses=box_poses)
        for j, b in enumerate(ids):
            self.seeds[b] = seeds[j]
            self.alive[b] = True
            self.killed[b] = False
            self.hung_until[b] = -1
            self.adjacency[b] = self.topology.adjacency
            self.events[b] = []
            self.faults[b] = LinkFaults(int(seeds[j]), build_timeline(self.cfg.faults, self.n))
            self._new_comm(b)
            self.brains.reset(self.rows(b))
            self.brains.in_degree[self.rows(b)] = self.adjacency[b].sum(axis=1)
            gone = dropped[j] if dropped is not None and dropped[j] is not None else dropped_robots(
                int(seeds[j]), self.n, self.cfg.faults.dropout)
            if len(gone):
                self.drop(b, gone)
            self.base_adjacency[b] = self.adjacency[b]
        self._perceive([[] for _ in range(len(ids) * self.n)], frame, ids)  # the other fleets go on as they were
        self._terms[ids] = self._terms_now(ids)
        return self.obs

    def step(self, actions: np.ndarray, intents: np.ndarray | None = None,
             forget: np.ndarray | None = None) -> FleetStep:
        """One control step of every fleet: (B, N) actions (dropped robots' entries ignored), optional intents
        and box beliefs to drop (a controller's Decision)."""
        ticks = self.world.tick.copy()
        for b in range(self.n_envs):
            self._robot_faults_at(b, int(ticks[b]))
        acts = np.where(self.alive, np.asarray(actions, dtype=np.int64).reshape(self.n_envs, self.n), STOP)
        intents = np.full((self.n_envs, self.n), -1) if intents is None else np.asarray(intents).reshape(acts.shape)
        t0 = time.perf_counter()
        # the second half of every robot's step: remember the action, send this tick's message
        senders = np.flatnonzero(self.alive.reshape(-1))
        decision = Decision(acts.reshape(-1), intents.reshape(-1),
                            None if forget is None else np.asarray(forget, dtype=bool).reshape(self.n_envs * self.n,
                                                                                              -1))
        for row, payload in zip(senders, self.brains.respond(decision, senders), strict=True):
            b, i = divmod(int(row), self.n)
            if not self.faults[b].silenced(i, int(ticks[b])):
                self.transports[b].publish(i, payload, self.alive[b])
        self.profile["robot_core_s"] += time.perf_counter() - t0
        result = self.world.step(acts)
        t0 = time.perf_counter()
        inbox: list[list] = []
        for b in range(self.n_envs):
            self.events[b].extend(result.events[b])
            inbox.extend(self.transports[b].deliver(int(self.world.tick[b]), self.alive[b]))
        self._perceive(inbox, result.sensors)  # the first half of the next step
        self.profile["robot_core_s"] += time.perf_counter() - t0
        terms = self._terms_now(range(self.n_envs))
        w = self.cfg.score
        parts = (terms - self._terms) * np.array([w.w_trans, w.w_map, -w.w_energy])
        self._terms = terms
        return FleetStep(self.obs, parts.sum(axis=1), parts, result.terminated.copy(), result.truncated.copy(),
                         result.events)

    def _perceive(self, inbox: list[list], frame: SensorFrame, fleets: Sequence[int] | None = None) -> None:
        """Every robot (of `fleets` only, when given) hears what is due, senses its row of the (B, N, ...) frame
        and observes."""
        if fleets is None:  # every fleet: the frame's rows as they are (views, no copies)
            rows, ticks, arrays = None, np.repeat(frame.tick, self.n), [getattr(frame, k) for k in SensorFrame.ARRAYS]
        else:
            idx = np.asarray(fleets, dtype=np.int64)
            rows = (idx[:, None] * self.n + np.arange(self.n)).reshape(-1)
            ticks = np.repeat(np.asarray(frame.tick)[idx], self.n)
            arrays = [getattr(frame, k)[idx] for k in SensorFrame.ARRAYS]
        flat = SensorFrame(ticks, 0.0, *(a.reshape(len(ticks), *a.shape[2:]) for a in arrays))
        self.obs = self.brains.perceive(inbox, flat, rows).reshape(self.n_envs, self.n, OBS_DIM)

    def _robot_faults_at(self, b: int, tick: int) -> None:
        """Fleet b's tick boundary: scheduled link changes recorded as they take effect, then the robot faults
        the executor decides (killed, hung_until and alive hold its conditions between boundaries)."""
        for change in self.link_changes:  # already in the fault timeline: recorded here as they take effect
            if change["tick"] == tick:
                self.events[b].append({"kind": "fault", **change})
        if not self.robot_faults:  # the twin takes no live commands: without a schedule nothing changes
            return
        before = RobotConditions.from_flags(self.alive[b], self.killed[b], self.hung_until[b])
        after, changes = RobotFaultExecutor(tuple(self.robot_faults), self.cfg.world.ctrl_dt_s).boundary(tick, before)
        self.killed[b], self.hung_until[b] = after.flags(self.n)
        for change in changes:
            self._set_active(b, change)

    def _set_active(self, b: int, change: RobotChange) -> None:
        """Carry out one robot change of fleet b and record it: live robot faults remove or restore a robot
        without rewiring (the router's ACL is static); a robot revived from a kill remembers nothing."""
        if change.active is not None:
            i = change.robot
            if change.fresh:
                self.brains.reset(slice(b * self.n + i, b * self.n + i + 1))
            self.alive[b, i] = change.active
            self.adjacency[b] = without_inactive(self.base_adjacency[b], self.alive[b])
            self.transports[b].set_adjacency(self.adjacency[b])
        self.events[b].append(change.event())

    def finish(self, b: int) -> None:
        """The episode of fleet b is over: messages still delayed are lost in flight (the ledger balances)."""
        self.transports[b].flush()

    def drop(self, b: int, ids) -> None:
        """Robots `ids` of fleet b drop out now: no actions, no messages; topology rebuilt per dropout_mode."""
        ids = [int(i) for i in ids]
        self.alive[b, ids] = False
        self.adjacency[b] = self.topology.after_dropout(self.alive[b], self.cfg.topology.dropout_mode)
        self.transports[b].set_adjacency(self.adjacency[b])
        self.brains.in_degree[self.rows(b)] = self.adjacency[b].sum(axis=1)
        self.events[b].append({"kind": "dropout", "tick": max(int(self.world.tick[b]), 0), "robots": ids,
                               "mode": self.cfg.topology.dropout_mode})

    def states(self) -> np.ndarray:
        """(B, N*81 + N*N) critic inputs: observations (zeros for dropped robots) and the adjacency."""
        obs = np.where(self.alive[..., None], self.obs, 0.0).reshape(self.n_envs, -1)
        return np.concatenate([obs, self.adjacency.reshape(self.n_envs, -1)], axis=1).astype(np.float32)

    # --- metrics ---------------------------------------------------------------------------------------

    def map_accuracy(self, b: int) -> np.ndarray:
        """(N,) each robot's map accuracy in [0, 1] (metrics.map_accuracy of its classes, counted in one pass)."""
        return self._accuracy(self.rows(b))

    def _accuracy(self, rows: slice) -> np.ndarray:
        """Map accuracy in [0, 1] of each of `rows` (brains' rows)."""
        return self.brains.maps.agreeing(rows, self._truth) / self._truth.size

    def _terms_now(self, fleets: Sequence[int]) -> np.ndarray:
        """(len(fleets), 3) the score's terms of each of `fleets` now: boxes delivered, mean map accuracy of live
        robots (%), energy (J). Every row's accuracy is counted in one kernel call (a call per fleet cost more
        than the counting)."""
        acc = self._accuracy(slice(None)).reshape(self.n_envs, self.n)
        delivered = self.world.delivered()
        out = np.zeros((len(fleets), 3))
        for k, b in enumerate(fleets):
            alive = self.alive[b]
            out[k] = (float(delivered[b].sum()), acc[b][alive].mean() * 100 if alive.any() else 0.0,
                      float(self.paths[b].energy_j.sum()))
        return out

    def score_terms(self, b: int) -> tuple[float, float, float]:
        """(boxes delivered, mean map accuracy %, energy J) of fleet b after its last step."""
        transport, map_pct, energy_j = self._terms[b]
        return float(transport), float(map_pct), float(energy_j)

    def score(self, b: int) -> float:
        return composite_score(*self._terms[b], self.cfg.score)

    def metrics(self, b: int = 0) -> dict:
        return fleet_metrics(
            self.cfg, tick=int(self.world.tick[b]), seed=int(self.seeds[b]), topology=self.topology.name,
            box_colours=self.world.box_colours, delivered=self.world.delivered()[b],
            logodds=self.brains.maps.logodds[self.rows(b)], ground_truth=self.world.ground_truth_map,
            ledger=self.ledgers[b], rejected=self.paths[b].rejected_totals(), alive=self.alive[b],
            adjacency=self.adjacency[b],
        )
