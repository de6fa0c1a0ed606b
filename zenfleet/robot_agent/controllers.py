"""Controllers map a robot's observation (and what its brain shows them) to a decision, one row per robot.

Every controller sees the same `uniforms` (R, N_UNIFORMS): the robot's own random draws for the tick, taken
from a per-robot stream, so a robot behaves the same in the twin and in its own process."""

from __future__ import annotations

import numpy as np

from zenfleet.config.schema import Config
from zenfleet.policy.runtime import NumpyPolicy, sample_actions
from zenfleet.robot_agent.baseline import BaselineController
from zenfleet.robot_agent.brain import Controller, Decision, RobotView
from zenfleet.robot_agent.wanderer import wander_actions
from zenfleet.robot_io.actions import N_ACTIONS

N_UNIFORMS = 4
CONTROLLER_STREAM = 0xC0


def robot_rng(seed: int, robot_id: int) -> np.random.Generator:
    """Robot `robot_id`'s own random stream in run `seed` (independent of how robots are grouped)."""
    return np.random.default_rng([seed, robot_id, CONTROLLER_STREAM])


def no_intents(n_rows: int) -> np.ndarray:
    return np.full(n_rows, -1, dtype=np.int64)


class WanderController:
    def reset(self) -> None:
        pass

    def decide(self, view: RobotView, obs: np.ndarray, uniforms: np.ndarray) -> Decision:
        return Decision(wander_actions(view.lidar_m, uniforms), no_intents(len(obs)))


class RandomController:
    def reset(self) -> None:
        pass

    def decide(self, view: RobotView, obs: np.ndarray, uniforms: np.ndarray) -> Decision:
        return Decision(np.minimum((uniforms[:, 0] * N_ACTIONS).astype(np.int64), N_ACTIONS - 1),
                        no_intents(len(obs)))


class NetworkController:
    """The policy network through the numpy runtime, one robot at a time (as each robot process runs it),
    so that the twin and the distributed fleet compute bit-identical logits."""

    def __init__(self, policy: NumpyPolicy, greedy: bool):
        self.policy = policy
        self.greedy = greedy

    def reset(self) -> None:
        pass

    def decide(self, view: RobotView, obs: np.ndarray, uniforms: np.ndarray) -> Decision:
        logits = np.concatenate([self.policy.logits(obs[r:r + 1]) for r in range(len(obs))])
        actions = logits.argmax(axis=1) if self.greedy else sample_actions(logits, uniforms[:, 0])
        return Decision(actions.astype(np.int64), no_intents(len(obs)))


def load_network(cfg: Config) -> NumpyPolicy:
    """The configured checkpoint, or fresh weights of width policy.hidden seeded by the run seed."""
    if cfg.policy.path:
        return NumpyPolicy.load(cfg.policy.path, cfg.policy.target_box)
    from zenfleet.policy.checkpoint import PolicyMeta, torch_weights
    from zenfleet.policy.network import init_policy

    net = init_policy(cfg.policy.hidden, cfg.seed)
    return NumpyPolicy(torch_weights(net), PolicyMeta.of(cfg.policy, training_seed=-1))


def make_controller(cfg: Config, n_rows: int, policy: NumpyPolicy | None = None) -> Controller:
    kind = cfg.policy.kind
    if kind == "baseline":
        return BaselineController(cfg, n_rows)
    if kind == "wander":
        return WanderController()
    if kind == "random":
        return RandomController()
    if kind == "network":
        return NetworkController(policy or load_network(cfg), greedy=cfg.policy.sampling == "greedy")
    raise ValueError(f"unknown policy kind {kind!r}")
