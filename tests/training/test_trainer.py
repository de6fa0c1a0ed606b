"""Training end to end: a small task learned, checkpoints that robots load, resume, evaluation = `zenfleet sim`."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.policy.checkpoint import load_checkpoint
from zenfleet.policy.network import TorchPolicy
from zenfleet.policy.runtime import NumpyPolicy
from zenfleet.run_record import RunRecord
from zenfleet.training.evaluate import evaluate
from zenfleet.training.trainer import Trainer
from zenfleet.twin.runner import run_episode

# A quick condition: four robots, 40-step episodes, two fleets, short rollouts.
TINY = ["world.n_robots=4", "world.episode_steps=40", "train.n_envs=2", "train.rollout_steps=20",
        "train.epochs=2", "train.eval_every_steps=40", "train.eval_seeds=[3, 4]", "train.checkpoint_every_steps=40",
        "train.threads=1", "policy.hidden=16"]


def _train(tmp_path: Path, overrides: list[str], name: str = "t") -> tuple[dict, Path]:
    cfg = load_config(None, overrides)
    record = RunRecord("train", cfg, ["train"], path=tmp_path / name)
    with record:
        result = Trainer(cfg, record, progress=False).train()
    return result, record.path


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_a_training_run_leaves_a_checkpoint_robots_can_load(tmp_path):
    result, run = _train(tmp_path, [*TINY, "train.steps=80", 'policy.target_box="assigned"'])
    assert result["env_steps"] == 80 and result["updates"] == 2
    weights, meta = load_checkpoint(run / "policy.npz", "assigned")
    assert meta.hidden == 16 and meta.topology == "mh" and meta.training_seed == result["condition_seed"]
    assert meta.obs_layout_version == 2  # trained on the assigned box: a run must see the same observation
    assert meta.extra["env_steps"] == 80 and meta.extra["config"]["world"]["n_robots"] == 4
    assert [c["env_steps"] for c in meta.extra["curve"]] == [0, 40, 80]  # evaluated at the start, every 40, end
    train = _rows(run / "train.csv")
    assert [int(r["env_steps"]) for r in train] == [40, 80]
    assert all(np.isfinite(float(r["policy_loss"])) and float(r["entropy"]) > 0 for r in train)
    assert len(_rows(run / "eval.csv")) == 6  # 3 evaluations x 2 seeds
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["policy_000000040.npz", "policy_000000080.npz"]
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["status"] == "completed"
    # The numpy runtime (robot processes) and torch agree on the trained weights.
    obs = np.random.default_rng(0).normal(size=(32, 81)).astype(np.float32)
    np.testing.assert_allclose(NumpyPolicy(weights, meta).logits(obs), TorchPolicy(weights, 16).logits(obs),
                               atol=1e-5)


def test_resume_continues_the_counters_the_curves_and_the_schedule(tmp_path):
    _, run = _train(tmp_path, [*TINY, "train.steps=40"], "r")
    cfg = load_config(None, [*TINY, "train.steps=80"])
    record = RunRecord.reopen(run, ["train", "--resume"])
    with record:
        trainer = Trainer(cfg, record, progress=False)
        assert trainer.update_idx == 1 and trainer.env_steps == 40 and len(trainer.curve) == 2
        result = trainer.train()
    assert result["env_steps"] == 80 and result["updates"] == 2
    assert [int(r["update"]) for r in _rows(run / "train.csv")] == [1, 2]
    assert len(json.loads((run / "manifest.json").read_text())["resumed"]) == 1


def test_the_same_condition_trains_to_the_same_weights(tmp_path):
    _, a = _train(tmp_path, [*TINY, "train.steps=40", "train.eval_every_steps=0"], "a")
    _, b = _train(tmp_path, [*TINY, "train.steps=40", "train.eval_every_steps=0"], "b")
    wa, _ = load_checkpoint(a / "policy.npz")
    wb, _ = load_checkpoint(b / "policy.npz")
    assert all(np.array_equal(wa[k], wb[k]) for k in wa)


def test_evaluation_equals_a_lone_twin_run_of_each_seed(tmp_path):
    _, run = _train(tmp_path, [*TINY, "train.steps=40", "train.eval_every_steps=0"])
    cfg = load_config(None, [*TINY, 'policy.kind="network"', f'policy.path="{run / "policy.npz"}"'])
    batched = evaluate(cfg, NumpyPolicy.load(run / "policy.npz"), [3, 4], 40)
    for seed, got in zip([3, 4], batched, strict=True):
        alone = run_episode(load_config(None, [*TINY, 'policy.kind="network"', f'policy.path="{run / "policy.npz"}"',
                                               f"seed={seed}"]))
        for key in ("transport", "map_accuracy", "energy_j", "score", "messages"):
            assert got[key] == alone[key], key


def test_evaluation_of_the_scripted_baseline_equals_its_lone_twin_runs():
    """No checkpoint: the config's own controller, here the baseline, batched as `zenfleet sim` plays it."""
    cfg = load_config(None, [*TINY, "world.episode_steps=60"])
    batched = evaluate(cfg, None, [5, 6])
    for seed, got in zip([5, 6], batched, strict=True):
        alone = run_episode(load_config(None, [*TINY, "world.episode_steps=60", f"seed={seed}"]))
        for key in ("transport", "map_accuracy", "energy_j", "score", "messages"):
            assert got[key] == alone[key], key


def test_dropout_during_training_masks_the_dropped_robots(tmp_path):
    result, run = _train(tmp_path, [*TINY, "train.steps=40", "train.dropout_max=0.75", "train.eval_every_steps=0"])
    live = [float(r["live_agents"]) for r in _rows(run / "train.csv")]
    assert 0 < live[0] < 1  # some robots were out
    assert np.isfinite(result["final_eval"]["score"])


@pytest.mark.slow
def test_a_short_training_run_beats_a_random_policy_on_a_small_task(tmp_path):
    """One robot, 10 s episodes: the reward is the map it gains; a random policy dithers in place."""
    small = ["world.n_robots=1", "world.episode_steps=50", "policy.hidden=32", "train.steps=12000",
             "train.eval_every_steps=0", "train.eval_seeds=[1, 2, 3, 4, 5, 6]"]
    result, run = _train(tmp_path, small)
    trained = result["final_eval"]["map_accuracy"]
    random = np.mean([run_episode(load_config(None, [*small, 'policy.kind="random"', f"seed={s}"]))["map_accuracy"]
                      for s in range(1, 7)])
    untrained = load_checkpoint(run / "policy.npz")[1].extra["curve"][0]["map_accuracy"]
    assert trained > random + 5 and trained > untrained + 5, (trained, random, untrained)


@pytest.mark.slow
def test_a_trained_policy_acts_the_same_in_the_twin_and_in_robot_processes(tmp_path, zenfleet_cli):
    zenfleet = zenfleet_cli
    _, run = _train(tmp_path, [*TINY, "train.steps=40", "train.eval_every_steps=0"])
    policy = str(run / "policy.npz")
    args = ["--seconds", "6", "--policy", policy, "--seed", "5", "--set", "world.n_robots=4", "--json"]
    sim = zenfleet("sim", *args, "--out", str(tmp_path / "sim"))
    fleet = zenfleet("run", *args, "--quiet", "--out", str(tmp_path / "fleet"))
    assert sim.returncode == 0 and fleet.returncode == 0, fleet.stderr
    a = (tmp_path / "sim" / "trajectory.csv").read_text()
    b = (tmp_path / "fleet" / "trajectory.csv").read_text()
    assert a == b and len(a.splitlines()) == 1 + 30 * 4
    actions = {int(line.split(",")[-1]) for line in a.splitlines()[1:]}
    assert len(actions) > 1  # the network acted, not a constant
    # Robot processes running the checkpoint through torch (logits within 1e-5): the same actions here.
    torch_fleet = zenfleet("run", *args, "--quiet", "--set", 'fleet.backend="torch"', "--out",
                           str(tmp_path / "torch"))
    assert torch_fleet.returncode == 0, torch_fleet.stderr
    assert (tmp_path / "torch" / "trajectory.csv").read_text() == a
