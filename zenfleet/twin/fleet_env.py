"""FleetEnv: the in-process twin with PettingZoo parallel-API semantics.

`possible_agents` are all robots, `agents` the live ones (dropout removes them). `reset(seed)` and
`step(actions)` return per-agent dicts; `state()` is the centralised critic's input: every robot's
observation (zeros for dropped robots) and the flattened current adjacency, N*81 + N*N floats (910 for 10).

Messages travel through LocalTransport and the same ReceivePath (fault hook, validation, ledger, energy)
the Zenoh transport uses. Reward (team, the same for every agent): the step's change of the composite
score, w_trans x boxes delivered + w_map x fleet map accuracy (%) - w_energy x energy (J), so an episode's
return is the score it gained. Energy does not depend on the policy (one message per robot per step), so it
only shifts the return; the SPEC explains why it dominates the raw score."""

from __future__ import annotations

import numpy as np

from zenfleet.comm.ledger import MessageLedger
from zenfleet.comm.local import LocalTransport
from zenfleet.comm.messages import MessageLimits, encode_robot_message
from zenfleet.comm.receive import LinkFilter, ReceivePath, deliver_all
from zenfleet.config.schema import Config
from zenfleet.grid import arena_grid
from zenfleet.metrics import composite_score, map_accuracy, union_classes
from zenfleet.robot_agent.brain import RobotBrains
from zenfleet.robot_agent.observation import OBS_DIM
from zenfleet.topologies import build_topology, graph_stats
from zenfleet.world_server.world import World


def agent_name(i: int) -> str:
    return f"robot_{i}"


class FleetEnv:
    metadata = {"name": "zenfleet_fleet_v1"}

    def __init__(self, cfg: Config, link_filter: LinkFilter = deliver_all):
        self.cfg = cfg
        n = cfg.world.n_robots
        self.n = n
        self.world = World(cfg.world)
        self.topology = build_topology(cfg.topology, n)
        self.possible_agents = [agent_name(i) for i in range(n)]
        self.agents: list[str] = []
        self.observation_dim = OBS_DIM
        self.state_dim = n * OBS_DIM + n * n
        self.grid = arena_grid(cfg.world)
        self.limits = MessageLimits(cfg.comm.budget_bytes, self.grid.nx * self.grid.ny, n, self.world.n_boxes)
        self.link_filter = link_filter
        self.alive = np.ones(n, dtype=bool)
        self.adjacency = self.topology.adjacency.copy()
        self.brains = RobotBrains(cfg, np.arange(n), self.adjacency.sum(axis=1))
        self.frame = None
        self.obs = np.zeros((n, OBS_DIM), dtype=np.float32)
        self.events: list[dict] = []
        self._new_comm()

    def _new_comm(self) -> None:
        self.ledger = MessageLedger(self.n)
        self.path = ReceivePath(self.ledger, self.limits, self.cfg.comm.energy_per_message_j, self.link_filter)
        self.transport = LocalTransport(self.path, self.adjacency)

    # --- PettingZoo parallel API -----------------------------------------------------------------------

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """options: {"dropped": [robot ids]} removes robots before the run (pre-run dropout)."""
        seed = self.cfg.seed if seed is None else seed
        self.seed = seed
        self.frame = self.world.reset(seed)
        self.alive = np.ones(self.n, dtype=bool)
        self.adjacency = self.topology.adjacency.copy()
        self.events = []
        self._new_comm()
        self.brains.reset()
        self.brains.in_degree = self.adjacency.sum(axis=1).astype(float)
        dropped = list((options or {}).get("dropped", []))
        if dropped:
            self.drop(dropped)
        self.brains.sense(self.frame, 0)
        self.obs = self.brains.observation()
        self.agents = [agent_name(i) for i in np.flatnonzero(self.alive)]
        self._score = self._current_score()
        return self._per_agent(self.obs), {a: {} for a in self.agents}

    def step(self, actions: dict, intents: dict | None = None):
        """Actions (and optionally intents: the box each robot works on) by agent name, for live agents."""
        if not self.agents:
            raise RuntimeError("no live agents: call reset()")
        acts = np.full(self.n, 3, dtype=np.int64)  # dropped robots stand still
        intent = np.full(self.n, -1, dtype=np.int64)
        for name, a in actions.items():
            i = self.possible_agents.index(name)
            if not self.alive[i]:
                raise ValueError(f"{name} has dropped out and cannot act")
            acts[i] = int(a)
            if intents and name in intents:
                intent[i] = int(intents[name])
        return self.step_arrays(acts, intent)

    def step_arrays(self, acts: np.ndarray, intent: np.ndarray | None = None):
        """step() with actions as an (N,) array indexed by robot id (dropped robots' entries are ignored)."""
        acts = np.where(self.alive, acts, 3)
        intent = np.full(self.n, -1) if intent is None else intent
        tick = self.world.tick
        self.brains.remember_action(acts)
        for i in np.flatnonzero(self.alive):
            msg = self.brains.compose(int(i), tick, tick * self.cfg.world.ctrl_dt_s, int(intent[i]))
            self.transport.publish(int(i), encode_robot_message(msg))
        result = self.world.step(acts)
        self.frame = result.sensors
        for event in result.events:
            self.events.append(event)
        inbox = self.transport.deliver(self.world.tick, self.alive)
        for i in np.flatnonzero(self.alive):
            for msg in inbox[i]:
                self.brains.hear(int(i), msg)
        self.brains.sense(self.frame, self.world.tick)
        self.obs = self.brains.observation()
        score = self._current_score()
        reward = score - self._score
        self._score = score
        done = result.terminated or result.truncated
        agents = self.agents
        observations = self._per_agent(self.obs)
        rewards = {a: reward for a in agents}
        terminations = {a: result.terminated for a in agents}
        truncations = {a: result.truncated for a in agents}
        infos = {a: {"events": result.events} for a in agents}
        if done:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        obs = np.where(self.alive[:, None], self.obs, 0.0)
        return np.concatenate([obs.reshape(-1), self.adjacency.astype(np.float32).reshape(-1)]).astype(np.float32)

    def drop(self, ids) -> None:
        """Robots `ids` drop out now: no actions, no messages; the topology is rebuilt per dropout_mode."""
        ids = [int(i) for i in ids]
        self.alive[ids] = False
        self.adjacency = self.topology.after_dropout(self.alive, self.cfg.topology.dropout_mode)
        self.transport.set_adjacency(self.adjacency)
        self.brains.in_degree = self.adjacency.sum(axis=1).astype(float)
        self.agents = [a for a in self.agents if self.alive[self.possible_agents.index(a)]]
        self.events.append({"kind": "dropout", "tick": max(self.world.tick, 0), "robots": ids,
                            "mode": self.cfg.topology.dropout_mode})

    # --- metrics ---------------------------------------------------------------------------------------

    def map_accuracy(self) -> np.ndarray:
        """(N,) each robot's map accuracy in [0, 1]."""
        return map_accuracy(self.brains.maps.classes(), self.world.ground_truth_map)

    def _current_score(self) -> float:
        acc = self.map_accuracy()[self.alive].mean() * 100 if self.alive.any() else 0.0
        return composite_score(float(self.world.delivered.sum()), acc, float(self.path.energy_j.sum()),
                               self.cfg.score)

    def metrics(self) -> dict:
        acc = self.map_accuracy()
        union = map_accuracy(union_classes(self.brains.maps.logodds[self.alive], self.cfg.mapping)[None],
                             self.world.ground_truth_map)[0]
        transport = int(self.world.delivered.sum())
        fleet_pct = float(acc[self.alive].mean() * 100) if self.alive.any() else 0.0
        energy = float(self.path.energy_j.sum())
        totals = self.ledger.totals()
        return {
            "tick": self.world.tick,
            "sim_time_s": self.world.time_s,
            "topology": self.topology.name,
            "transport": transport,
            "delivered_boxes": [c for c, d in zip(self.world.box_colours, self.world.delivered, strict=True) if d],
            "map_accuracy": fleet_pct,
            "map_accuracy_union": float(union * 100),
            "map_accuracy_per_robot": [round(float(a) * 100, 3) for a in acc],
            "energy_j": energy,
            "energy_j_per_robot": [round(float(e), 4) for e in self.path.energy_j],
            "score": composite_score(transport, fleet_pct, energy, self.cfg.score),
            "score_weights": {"w_trans": self.cfg.score.w_trans, "w_map": self.cfg.score.w_map,
                              "w_energy": self.cfg.score.w_energy},
            "messages": {"sent": totals["sent"], "delivered": totals["delivered"],
                         "dropped": totals["dropped_fault"] + totals["dropped_invalid"],
                         "dropped_fault": totals["dropped_fault"], "dropped_invalid": totals["dropped_invalid"],
                         "bytes_sent": totals["bytes_sent"], "bytes_delivered": totals["bytes_delivered"],
                         "rejected": self.path.rejected_totals()},
            "ledger_ok": self.ledger.check(),
            "alive": [int(i) for i in np.flatnonzero(self.alive)],
            "graph": {k: v for k, v in graph_stats(self.adjacency, np.flatnonzero(self.alive)).items()
                      if k != "degrees"},
        }

    def _per_agent(self, obs: np.ndarray) -> dict:
        return {agent_name(i): obs[i] for i in np.flatnonzero(self.alive)}
