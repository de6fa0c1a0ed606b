"""Behaviour cloning: the baseline's demonstrations in the twin, the fit, and PPO starting from the clone."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from zenfleet.config import ConfigError, load_config
from zenfleet.policy.checkpoint import PolicyMeta, load_checkpoint, torch_weights
from zenfleet.policy.network import init_policy
from zenfleet.policy.runtime import NumpyPolicy
from zenfleet.robot_io.observation_spec import SLICES
from zenfleet.run_record import RunRecord
from zenfleet.training.imitation import Demonstrations, action_shares, clone, collect_demonstrations
from zenfleet.training.trainer import Trainer

TINY = ["world.n_robots=4", "world.episode_steps=40", "train.n_envs=2", "train.rollout_steps=20", "train.epochs=2",
        "train.eval_every_steps=0", "train.eval_seeds=[3]", "train.checkpoint_every_steps=0", "train.threads=1",
        "policy.hidden=16", "train.init=bc", "train.bc_episodes=3", "train.bc_epochs=2", "train.bc_holdout=3"]


def test_demonstrations_are_the_live_robots_steps_of_each_episode_and_follow_the_seed():
    cfg = load_config(None, [*TINY, "faults.dropout=0.25"])  # one robot of four dropped before each episode
    demos = collect_demonstrations(cfg, 3, np.random.default_rng(7))
    assert demos.obs.shape == (3 * 40 * 3, 81) and demos.obs.dtype == np.float32  # 3 episodes x 40 steps x 3 live
    assert demos.actions.shape == demos.episode.shape == (360,)
    assert set(demos.actions.tolist()) <= set(range(5)) and len(set(demos.actions.tolist())) > 1
    assert np.array_equal(np.unique(demos.episode), [0, 1, 2]) and np.all(np.diff(demos.episode) >= 0)
    assert demos.boxes.shape == (3,) and demos.samples_per_s > 0
    again = collect_demonstrations(cfg, 3, np.random.default_rng(7))
    assert np.array_equal(again.obs, demos.obs) and np.array_equal(again.actions, demos.actions)
    other = collect_demonstrations(cfg, 3, np.random.default_rng(8))
    assert not np.array_equal(other.obs, demos.obs)


def test_cloning_fits_a_rule_and_reports_the_held_out_episodes():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(4000, 81)).astype(np.float32)
    actions = obs[:, :5].argmax(axis=1).astype(np.int64)  # a rule the network can learn
    demos = Demonstrations(obs, actions, np.repeat(np.arange(8), 500).astype(np.int32), np.zeros(8), 1.0)
    cfg = load_config(None, ["train.bc_epochs=30", "train.bc_minibatch=256", "train.bc_holdout=4",
                             "train.bc_patience=0"])
    torch.manual_seed(0)
    policy = init_policy(32, 0)
    rows = clone(policy, demos, cfg, np.random.default_rng(1))
    assert [r["epoch"] for r in rows] == list(range(1, 31))
    assert [r["best"] for r in rows] == [0] * 29 + [1]  # no early stopping: the last pass is kept
    assert rows[-1]["loss"] < rows[0]["loss"] and rows[-1]["accuracy"] > 0.9
    # episodes 3 and 7, never fitted: far above chance (0.2), below the fitted accuracy (81 noisy inputs)
    assert 0.6 < rows[-1]["holdout_accuracy"] < rows[-1]["accuracy"]
    assert action_shares(actions) == pytest.approx([0.2] * 5, abs=0.03)


def test_early_stopping_ends_the_fit_when_the_held_out_loss_stops_improving_and_keeps_the_best_pass():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(1600, 81)).astype(np.float32)
    actions = rng.integers(0, 5, size=1600)  # labels with no rule: past the prior, fitting them only memorises
    demos = Demonstrations(obs, actions, np.repeat(np.arange(8), 200).astype(np.int32), np.zeros(8), 1.0)
    cfg = load_config(None, ["train.bc_epochs=500", "train.bc_minibatch=64", "train.bc_holdout=4",
                             "train.bc_patience=3", "policy.hidden=128"])
    torch.manual_seed(0)
    policy = init_policy(128, 0)
    rows = clone(policy, demos, cfg, np.random.default_rng(1))
    held_loss = [r["holdout_loss"] for r in rows]
    best = int(np.argmin(held_loss))
    assert len(rows) == best + 1 + 3 < 500  # stopped three passes after the best one
    assert all(loss >= held_loss[best] for loss in held_loss[best + 1:])
    assert [r["best"] for r in rows] == [int(i == best) for i in range(len(rows))]
    held = demos.episode % 4 == 3
    with torch.no_grad():  # the policy holds the best pass's weights, not the last pass's
        kept = float(torch.nn.functional.cross_entropy(policy(torch.from_numpy(obs[held])),
                                                        torch.from_numpy(actions[held])))
    assert kept == pytest.approx(held_loss[best], rel=1e-5) and kept < held_loss[-1]


def test_early_stopping_without_held_out_episodes_is_refused_by_name():
    with pytest.raises(ConfigError, match="train.bc_patience"):
        load_config(None, ["train.bc_holdout=1", "train.bc_patience=5"])
    assert load_config(None, ["train.bc_holdout=1", "train.bc_patience=0"]).train.bc_patience == 0


def test_ppo_starts_from_the_clone_and_a_resume_reloads_it(tmp_path):
    cfg = load_config(None, [*TINY, "train.steps=40"])
    record = RunRecord("train", cfg, ["train"], path=tmp_path / "bc")
    with record:
        trainer = Trainer(cfg, record, progress=False)
        fresh = {k: v.clone() for k, v in trainer.policy.state_dict().items()}
        result = trainer.train()
    run = record.path
    cloned, meta = load_checkpoint(run / "policy_bc.npz")
    assert meta.extra["env_steps"] == 0 and meta.extra["bc"]["episodes"] == 3
    assert any(not np.array_equal(cloned[k], fresh[k].numpy()) for k in cloned)  # the clone moved the weights
    with open(run / "bc.csv", newline="") as fh:
        assert [int(r["epoch"]) for r in csv.DictReader(fh)] == [1, 2]
    summary = json.loads((run / "bc.json").read_text())
    assert summary["samples"] == 3 * 40 * 4 and 0 <= summary["holdout_accuracy"] <= 1
    events = [json.loads(line)["kind"] for line in (run / "events.jsonl").read_text().splitlines()]
    assert events.index("behaviour_cloned") < events.index("evaluation")  # env step 0 evaluates the clone
    assert load_checkpoint(run / "policy.npz")[1].extra["bc"] == summary
    assert result["env_steps"] == 40

    # A run stopped after cloning, before its first update, picks the clone up instead of cloning again.
    (run / "bc.csv").unlink()
    cfg2 = load_config(None, [*TINY, "train.steps=40"])
    record2 = RunRecord("train", cfg2, ["train"], path=tmp_path / "again")
    record2.path.mkdir(parents=True, exist_ok=True)
    (record2.path / "policy_bc.npz").write_bytes((run / "policy_bc.npz").read_bytes())
    with record2:
        trainer2 = Trainer(cfg2, record2, progress=False)
        trainer2._clone()
    assert not (record2.path / "bc.csv").exists()
    for k, v in trainer2.policy.state_dict().items():
        assert np.array_equal(v.numpy(), cloned[k])


def test_cloning_cannot_start_from_a_checkpoint(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_config(None, ["train.init=bc", "policy.kind=network", "policy.path=x.npz"])
    assert exc.value.key == "train.init"


def test_zenfleet_train_init_bc(tmp_path, zenfleet_cli):
    out = zenfleet_cli("train", "--init", "bc", "--steps", "40", "--out", str(tmp_path / "r"), "--quiet",
                       *[a for s in TINY if not s.startswith("train.init") for a in ("--set", s)])
    assert out.returncode == 0, out.stderr
    assert (Path(tmp_path / "r") / "policy_bc.npz").is_file()
    bad = zenfleet_cli("train", "--init", "copy")
    assert bad.returncode == 2 and "--init" in bad.stderr


def test_a_fleet_that_delivers_every_box_ends_its_demonstration_there():
    """One box, born inside its goal zone: delivered after the hold, the episode terminates and the world
    stops; the other fleets of the round go on, and the finished one contributes nothing more."""
    cfg = load_config(None, [*TINY, "world.delivery_hold_s=0.4",
                             'world.goal_zones=[{colour = "red", x_m = 0.0, y_m = 0.0, width_m = 3.0, height_m = 3.0}]',
                             "world.box_region.width_m=1.0", "world.box_region.height_m=1.0"])
    demos = collect_demonstrations(cfg, 3, np.random.default_rng(0))
    assert demos.boxes.tolist() == [1, 1, 1]
    per_episode = np.bincount(demos.episode, minlength=3)
    assert np.all(per_episode < 40 * 4) and np.all(per_episode > 0)  # stopped at delivery, not at 40 steps


def test_ppo_keeps_the_demonstrations_in_its_loss_with_bc_coef(tmp_path):
    cfg = load_config(None, [*TINY, "train.steps=80", "train.bc_coef=1.0", "train.bc_coef_decay=0.5"])
    record = RunRecord("train", cfg, ["train"], path=tmp_path / "dapg")
    with record:
        Trainer(cfg, record, progress=False).train()
    with open(record.path / "train.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 and all(float(r["bc_loss"]) > 0 for r in rows)
    plain = load_config(None, [*TINY, "train.steps=40", "train.bc_coef=0"])
    record = RunRecord("train", plain, ["train"], path=tmp_path / "plain")
    with record:
        Trainer(plain, record, progress=False).train()
    with open(record.path / "train.csv", newline="") as fh:
        assert float(next(csv.DictReader(fh))["bc_loss"]) == 0.0


def test_a_dagger_round_lets_the_learner_act_and_the_baseline_label():
    cfg = load_config(None, TINY)
    baseline = collect_demonstrations(cfg, 2, np.random.default_rng(5))
    weights = torch_weights(init_policy(16, 0))
    weights["head.bias"][:] = [0, 0, 0, 100, 0]  # a learner that always stops
    learner = NumpyPolicy(weights, PolicyMeta(hidden=16, obs_layout_version=1))
    shadow = collect_demonstrations(cfg, 2, np.random.default_rng(5), learner, first_episode=3)
    assert np.array_equal(np.unique(shadow.episode), [3, 4]) and len(shadow.actions) == len(baseline.actions)
    # the same episode seeds: the same first observation; then the learner drove, and the robots stood still
    assert np.array_equal(shadow.obs[0], baseline.obs[0]) and not np.array_equal(shadow.obs, baseline.obs)
    last_action = shadow.obs[:, SLICES["action_history"]][:, :5]  # most recent first, one-hot
    moved = last_action.sum(axis=1) > 0  # every step but each episode's first
    assert moved.mean() > 0.9 and np.all(last_action[moved].argmax(axis=1) == 3)
    # while the labels are the baseline's: it would have driven
    assert action_shares(shadow.actions)[3] < 0.5 and len(set(shadow.actions.tolist())) > 1
    both = baseline + shadow
    assert len(both.actions) == len(baseline.actions) + len(shadow.actions) and len(both.boxes) == 4


def test_dagger_rounds_are_logged_kept_and_replayed_on_resume(tmp_path):
    cfg = load_config(None, [*TINY, "train.steps=40", "train.dagger_rounds=2", "train.dagger_episodes=2"])
    record = RunRecord("train", cfg, ["train"], path=tmp_path / "dagger")
    with record:
        trainer = Trainer(cfg, record, progress=False)
        trainer.train()
    run = record.path
    summary = json.loads((run / "bc.json").read_text())
    assert [r["actor"] for r in summary["rounds"]] == ["baseline", "clone", "clone"]
    assert [r["episodes"] for r in summary["rounds"]] == [3, 2, 2] and summary["episodes"] == 7
    assert summary["samples"] == sum(r["samples"] for r in summary["rounds"]) == len(trainer.demos.actions)
    with open(run / "bc.csv", newline="") as fh:
        assert [(int(r["round"]), int(r["epoch"])) for r in csv.DictReader(fh)] == [
            (0, 1), (0, 2), (1, 1), (1, 2), (2, 1), (2, 2)]
    assert (run / "policy_bc_round1.npz").is_file() and (run / "policy_bc_round2.npz").is_file()
    assert not np.array_equal(*(load_checkpoint(run / f"policy_bc_round{k}.npz")[0]["head.weight"] for k in (1, 2)))
    # a resumed run replays the rounds with the kept clones: the same demonstrations for PPO's term
    again = Trainer(cfg, RunRecord.reopen(run, ["train", "--resume"]), progress=False)  # its saved state
    assert again.demos is None and again.update_idx == trainer.update_idx
    replayed = again._demonstrations()
    assert np.array_equal(replayed.obs, trainer.demos.obs) and np.array_equal(replayed.actions, trainer.demos.actions)
