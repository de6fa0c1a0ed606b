"""FleetEnv: the in-process twin of one fleet, a PettingZoo ParallelEnv with gymnasium spaces.

`possible_agents` are all robots, `agents` the live ones. `reset(seed)` and `step(actions)` return per-agent
dicts; each agent observes the 81-dim Box of observation_spec (bounds from its LAYOUT, float32) and acts in
Discrete(5). `state()` is the centralised critic's input (`state_space`): every robot's observation (zeros for
dropped robots) and the flattened current adjacency, N*81 + N*N floats (910 for 10).

Dropout the PettingZoo way: a robot that drops out (a scheduled kill or hang) is terminated in the dicts of the
step it drops out in (after `drop()` between steps: of the next step), with its last observation, and then
leaves `agents`; `possible_agents` never changes. A revive or a hang's end brings a robot back into `agents`,
which PettingZoo's parallel_api_test forbids ("agent cannot be revived once dead"): schedules with them are
outside its contract.

Messages travel through LocalTransport and the same ReceivePath (fault hook, validation, ledger, energy)
the Zenoh transport uses. Reward (team, the same for every agent): the step's change of the composite
score, w_trans x boxes delivered + w_map x fleet map accuracy (%) - w_energy x energy (J), so an episode's
return is the score it gained. Energy does not depend on the policy (one message per robot per step), so it
only shifts the return; the SPEC explains why it dominates the raw score.

A one-fleet FleetBatch underneath: the twin and the batched trainer run the same code."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from zenfleet.comm.receive import LinkFilter
from zenfleet.config.schema import Config
from zenfleet.robot_io.actions import N_ACTIONS
from zenfleet.robot_io.observation_spec import OBS_DIM, OBS_HIGH, OBS_LOW
from zenfleet.twin.fleet_batch import STOP, FleetBatch


def agent_name(i: int) -> str:
    return f"robot_{i}"


def observation_box() -> spaces.Box:
    """One robot's observation space: the documented per-entry bounds of observation_spec.LAYOUT."""
    return spaces.Box(OBS_LOW.astype(np.float32), OBS_HIGH.astype(np.float32), dtype=np.float32)


def state_box(n: int) -> spaces.Box:
    """The critic state's space for n robots: n observation boxes, then the n x n adjacency in [0, 1]."""
    low = np.concatenate([np.tile(OBS_LOW, n), np.zeros(n * n)]).astype(np.float32)
    high = np.concatenate([np.tile(OBS_HIGH, n), np.ones(n * n)]).astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


class FleetEnv(ParallelEnv[str, np.ndarray, int]):
    metadata = {"name": "zenfleet_fleet_v1", "render_modes": []}
    render_mode = None

    def __init__(self, cfg: Config, link_filter: LinkFilter | None = None):
        """`link_filter` replaces the configured link faults (faults.*) as the receive path's fault hook."""
        self.cfg = cfg
        self.core = FleetBatch(cfg, n_envs=1, link_filters=(lambda b: link_filter) if link_filter else None)
        self.n = cfg.world.n_robots
        self.possible_agents = [agent_name(i) for i in range(self.n)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        # The agents the caller was last told are live: drop() leaves its robots here so that the next step
        # reports them terminated (a consumer learns of a dropout only from the step dicts).
        self._reported: set[str] = set()
        self.observation_dim = OBS_DIM
        self.state_dim = self.n * OBS_DIM + self.n * self.n
        # Built once: PettingZoo requires the same space object on every call (seeding an action space sticks).
        self.observation_spaces = {a: observation_box() for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(N_ACTIONS) for a in self.possible_agents}
        self.state_space = state_box(self.n)
        self.topology = self.core.topology
        self.brains = self.core.brains

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[agent]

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
        self._reported = set(self.agents)
        return self._per_agent(self.obs), {a: {} for a in self.agents}

    def step(self, actions: dict, intents: dict | None = None):
        """Actions (and optionally intents: the box each robot works on) by agent name. An action for an agent
        that has dropped out is ignored: consumers that batch a fixed group of agents (TorchRL, with a mask)
        send one for every possible agent."""
        if not self.agents:
            raise RuntimeError("no live agents: call reset()")
        acts = np.full(self.n, STOP, dtype=np.int64)
        intent = np.full(self.n, -1, dtype=np.int64)
        for name, a in actions.items():
            i = self._index.get(name)
            if i is None:
                raise ValueError(f"{name!r} is not one of {self.possible_agents}")
            if not self.alive[i]:
                continue
            if not self.action_spaces[name].contains(int(a)):
                raise ValueError(f"the action of {name} must be an integer in [0, {N_ACTIONS}) (got {a!r})")
            acts[i] = int(a)
            if intents and name in intents:
                intent[i] = int(intents[name])
        return self.step_arrays(acts, intent)

    def step_arrays(self, acts: np.ndarray, intent: np.ndarray | None = None, forget: np.ndarray | None = None):
        """step() with actions as an (N,) array indexed by robot id (dropped robots' entries are ignored), and
        optionally a controller's intents and stale box beliefs (its Decision). The dicts hold the agents live
        before the step and those a revive brought back; one that dropped out is terminated in them."""
        out = self.core.step(np.asarray(acts)[None], None if intent is None else np.asarray(intent)[None],
                             None if forget is None else np.asarray(forget)[None])
        reward, term, trunc = float(out.reward[0]), bool(out.terminated[0]), bool(out.truncated[0])
        alive, obs = self.alive, self.obs
        listed = [(a, i) for a, i in self._index.items() if alive[i] or a in self._reported]
        observations = {a: obs[i] for a, i in listed}
        terminated = {a: term or not alive[i] for a, i in listed}
        infos = {a: {"events": out.events[0]} for a, _ in listed}
        if term or trunc:
            self.agents = []
            self.finish()
        else:  # live robot faults (kill, hang, revive) change who is live
            self.agents = [agent_name(i) for i in np.flatnonzero(alive)]
        self._reported = set(self.agents)
        return observations, {a: reward for a in observations}, terminated, {a: trunc for a in observations}, infos

    def state(self) -> np.ndarray:
        return self.core.states()[0]

    def render(self) -> None:
        """Nothing to draw here: the twin is watched through Rerun (twin.runner records it)."""
        return None

    def drop(self, ids) -> None:
        """Robots `ids` drop out now: no actions, no messages; the topology is rebuilt per dropout_mode. They
        leave `agents` at once and the next step reports them terminated."""
        self.core.drop(0, ids)
        self.agents = [a for a in self.agents if self.alive[self._index[a]]]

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
