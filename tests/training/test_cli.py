"""`zenfleet train` as a user runs it: a tiny run, resume, and bad input failing before anything starts."""

from __future__ import annotations

import json

TINY = ["--set", "world.n_robots=3", "--set", "world.episode_steps=20", "--envs", "2", "--set",
        "train.rollout_steps=10", "--set", "train.epochs=1", "--set", "train.eval_seeds=[1]", "--set",
        "train.threads=1", "--hidden", "16"]


def test_train_then_resume_then_sim_with_the_checkpoint(tmp_path, zenfleet_cli):
    zenfleet = zenfleet_cli
    run = tmp_path / "train"
    out = zenfleet("train", *TINY, "--steps", "20", "--out", str(run), "--json")
    assert out.returncode == 0, out.stderr
    first = json.loads(out.stdout)
    assert first["env_steps"] == 20 and "env steps" in out.stderr  # the progress bar
    out = zenfleet("train", "--resume", str(run), "--steps", "40", "--json", "--quiet")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["env_steps"] == 40
    assert json.loads((run / "manifest.json").read_text())["config"]["train"]["steps"] == 40
    sim = zenfleet("sim", "--policy", str(run / "policy.npz"), "--seconds", "2", "--set", "world.n_robots=3",
                   "--out", str(tmp_path / "sim"), "--json", "--no-figures")
    assert sim.returncode == 0, sim.stderr
    assert json.loads(sim.stdout)["controller"] == "network"


def test_bad_training_input_fails_naming_the_key(tmp_path, zenfleet_cli):
    zenfleet = zenfleet_cli
    out = zenfleet("train", "--set", "train.gamma=1.5", "--runs-dir", str(tmp_path))
    assert out.returncode == 2 and "'train.gamma'" in out.stderr
    out = zenfleet("train", "--set", "train.learning_rate=0.1", "--runs-dir", str(tmp_path))
    assert out.returncode == 2 and "'train.learning_rate'" in out.stderr
    out = zenfleet("train", "--resume", str(tmp_path / "nothing"))
    assert out.returncode == 2 and "no training run" in out.stderr
    out = zenfleet("train", "--resume", str(tmp_path), "--hidden", "64")
    assert out.returncode == 2 and "--resume takes the run's own config" in out.stderr
    assert not any(tmp_path.iterdir())  # nothing was started or written
