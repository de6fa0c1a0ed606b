"""The scripted baseline decides a robot's action from that robot's rows alone, whatever batch it is in."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng
from zenfleet.training.evaluate import evaluate
from zenfleet.twin.fleet_batch import FleetBatch


def test_a_fleet_decides_the_same_in_a_batch_as_alone():
    """Fleet 1 of a batch of three and the same fleet on its own (one robot: one row, as in a robot process):
    the same actions, intents and stale beliefs every step (a reduction over a batch of rows, e.g. a LiDAR
    sector's mean, must not depend on its size)."""
    cfg = load_config(None, ["policy.kind=baseline", "world.n_robots=1"])  # alone: one row, as in a robot process
    batch, alone = FleetBatch(cfg, n_envs=3), FleetBatch(cfg, n_envs=1)
    batch.reset([7, 3, 9])
    alone.reset([3])
    n = cfg.world.n_robots
    ctl_batch, ctl_alone = make_controller(cfg, 3 * n), make_controller(cfg, n)
    rngs = [robot_rng(s, i) for s in (7, 3, 9) for i in range(n)]
    for _ in range(40):
        u = np.stack([r.random(N_UNIFORMS) for r in rngs])
        d_batch = ctl_batch.decide(batch.brains.view(), batch.obs.reshape(3 * n, -1), u)
        d_alone = ctl_alone.decide(alone.brains.view(), alone.obs.reshape(n, -1), u[n:2 * n])
        np.testing.assert_array_equal(d_batch.actions[n:2 * n], d_alone.actions)
        np.testing.assert_array_equal(d_batch.intents[n:2 * n], d_alone.intents)
        np.testing.assert_array_equal(d_batch.forget[n:2 * n], d_alone.forget)
        # the bits its turn-away choice compares (the decisions above rarely hinge on them)
        assert ctl_batch._left_mean[n:2 * n] == ctl_alone._left_mean
        assert ctl_batch._right_mean[n:2 * n] == ctl_alone._right_mean
        batch.step(d_batch.actions.reshape(3, n), d_batch.intents, d_batch.forget)
        alone.step(d_alone.actions.reshape(1, n), d_alone.intents, d_alone.forget)


@pytest.mark.slow
def test_baseline_delivers_boxes_in_most_seeds():
    """Whole 300 s episodes of seeds 0-4, batched (each fleet's metrics are its lone twin run's, tested in
    tests/training/test_trainer.py)."""
    results = evaluate(load_config(None, ["policy.kind=baseline"]), None, range(5), n_threads=2)
    delivered = [r["transport"] for r in results]
    print(f"baseline boxes delivered per 300 s episode, seeds 0-4: {delivered}")
    assert sum(d >= 1 for d in delivered) >= 4, delivered
