"""FleetEnv: the in-process twin of one fleet, with PettingZoo parallel-API semantics.

`possible_agents` are all robots, `agents` the live ones (dropout removes them). `reset(seed)` and
`step(actions)` return per-agent dicts; `state()` is the centralised critic's input: every robot's
observation (zeros for dropped robots) and the flattened current adjacency, N*81 + N*N floats (910 for 10).

Messages travel through LocalTransport and the same ReceivePath (fault hook, validation, ledger, energy)
the Zenoh transport uses. Reward (team, the same for every agent): the step's change of the composite
score, w_trans x boxes delivered + w_map x fleet map accuracy (%) - w_energy x energy (J), so an episode's
return is the score it gained. Energy does not depend on the policy (one message per robot per step), so it
only shifts the return; the SPEC explains why it dominates the raw score.

A one-fleet FleetBatch underneath: the twin and the batched trainer run the same code."""

from __future__ import annotations

import numpy as np

from zenfleet.comm.receive import LinkFilter
from zenfleet.config.schema import Config
from zenfleet.robot_io.observation_spec import OBS_DIM
from zenfleet.twin.fleet_batch import STOP, FleetBatch


def agent_name(i: int) -> str:
    return f"robot_{i}"


class FleetEnv:
    metadata = {"name": "zenfleet_fleet_v1"}

    def __init__(self, cfg: Config, link_filter: LinkFilter | None = None):
        """`link_filter` replaces the configured link faults (faults.*) as the receive path's fault hook."""
        self.cfg = cfg
        self.core = FleetBatch(cfg, n_envs=1, link_filters=(lambda b: link_filter) if link_filter else None)
        self.n = cfg.world.n_robots
        self.possible_agents = [agent_name(i) for i in range(self.n)]
        self.agents: list[str] = []
        self.observation_dim = OBS_DIM
        self.state_dim = self.n * OBS_DIM + self.n * self.n
        self.topology = self.core.topology
        self.brains = self.core.brains

    # views of fleet 0 of the core
    @property
    def world(self):
        return _WorldView(self.core.world)

    @property
    def frame(self):
        return self.core.frame

    @property
    def obs(self) -> np.ndarray:
        return self.core.obs[0]

    @property
    def alive(self) -> np.ndarray:
        return self.core.alive[0]

    @property
    def adjacency(self) -> np.ndarray:
        return self.core.adjacency[0]

    @property
    def events(self) -> list[dict]:
        return self.core.events[0]

    @property
    def ledger(self):
        return self.core.ledgers[0]

    @property
    def path(self):
        return self.core.paths[0]

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """options: "dropped": robot ids removed before the run (pre-run dropout); "robot_poses" (N, 3) and
        "box_poses" (boxes, 3) replace the seeded layout."""
        seed = self.cfg.seed if seed is None else seed
        options = options or {}
        poses = {k: [options[k]] for k in ("robot_poses", "box_poses") if options.get(k) is not None}
        dropped = options.get("dropped")
        self.core.reset([seed], dropped=[None if dropped is None else list(dropped)], **poses)
        self.agents = [agent_name(i) for i in np.flatnonzero(self.alive)]
        return self._per_agent(self.obs), {a: {} for a in self.agents}

    def step(self, actions: dict, intents: dict | None = None):
        """Actions (and optionally intents: the box each robot works on) by agent name, for live agents."""
        if not self.agents:
            raise RuntimeError("no live agents: call reset()")
        acts = np.full(self.n, STOP, dtype=np.int64)
        intent = np.full(self.n, -1, dtype=np.int64)
        for name, a in actions.items():
            i = self.possible_agents.index(name)
            if not self.alive[i]:
                raise ValueError(f"{name} has dropped out and cannot act")
            acts[i] = int(a)
            if intents and name in intents:
                intent[i] = int(intents[name])
        return self.step_arrays(acts, intent)

    def step_arrays(self, acts: np.ndarray, intent: np.ndarray | None = None, forget: np.ndarray | None = None):
        """step() with actions as an (N,) array indexed by robot id (dropped robots' entries are ignored), and
        optionally a controller's intents and stale box beliefs (its Decision)."""
        out = self.core.step(np.asarray(acts)[None], None if intent is None else np.asarray(intent)[None],
                             None if forget is None else np.asarray(forget)[None])
        agents = self.agents
        reward, term, trunc = float(out.reward[0]), bool(out.terminated[0]), bool(out.truncated[0])
        observations = self._per_agent(self.obs)
        infos = {a: {"events": out.events[0]} for a in agents}
        if term or trunc:
            self.agents = []
            self.finish()
        else:  # live robot faults (kill, hang, revive) change who is live
            self.agents = [agent_name(i) for i in np.flatnonzero(self.alive)]
        return (observations, {a: reward for a in agents}, {a: term for a in agents}, {a: trunc for a in agents},
                infos)

    def state(self) -> np.ndarray:
        return self.core.states()[0]

    def drop(self, ids) -> None:
        """Robots `ids` drop out now: no actions, no messages; the topology is rebuilt per dropout_mode."""
        self.core.drop(0, ids)
        self.agents = [a for a in self.agents if self.alive[self.possible_agents.index(a)]]

    def map_accuracy(self) -> np.ndarray:
        return self.core.map_accuracy(0)

    def metrics(self) -> dict:
        return self.core.metrics(0)

    def finish(self) -> None:
        """End of the episode: messages still delayed are lost in flight."""
        self.core.finish(0)

    def _per_agent(self, obs: np.ndarray) -> dict:
        return {agent_name(i): obs[i] for i in np.flatnonzero(self.alive)}


class _WorldView:
    """Fleet 0 of a WorldBatch with the single World's accessors."""

    def __init__(self, batch):
        self._b = batch
        self.profile = batch.profile
        self.box_colours = batch.box_colours
        self.ground_truth_map = batch.ground_truth_map
        self.cfg = batch.cfg

    @property
    def tick(self) -> int:
        return int(self._b.tick[0])

    @property
    def time_s(self) -> float:
        return self.tick * self.cfg.ctrl_dt_s

    @property
    def done(self) -> bool:
        return bool(self._b.done[0])

    @property
    def delivered(self) -> np.ndarray:
        return self._b.delivered()[0]

    def robot_poses(self) -> np.ndarray:
        return self._b.robot_poses()[0]

    def robot_velocities(self) -> np.ndarray:
        return self._b.robot_velocities()[0]

    def box_poses(self) -> np.ndarray:
        return self._b.box_poses()[0]

    def set_box_pose(self, k: int, pose) -> None:
        self._b.set_box_pose(0, k, pose)

    def state_hash(self) -> str:
        return self._b.state_hash(0)
