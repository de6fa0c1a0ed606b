"""Rollout workers: the fleets split over train.workers streams in one process, and the same workers as Ray actors
on a real local cluster give the same weights (K = 2 actors on Ray = K = 2 workers here)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from zenfleet.config import ConfigError, load_config
from zenfleet.policy.checkpoint import load_checkpoint
from zenfleet.run_record import RunRecord
from zenfleet.training.trainer import STATE, Trainer

REPO = Path(__file__).resolve().parents[2]
TINY = ["world.n_robots=4", "world.episode_steps=40", "train.n_envs=2", "train.rollout_steps=20",
        "train.epochs=2", "train.eval_every_steps=0", "train.eval_seeds=[3]", "train.checkpoint_every_steps=0",
        "train.threads=1", "policy.hidden=16", "train.steps=80"]


def train(out: Path, *args: str, env: dict | None = None) -> dict:
    overrides = [a for o in TINY for a in ("--set", o)]
    done = subprocess.run([sys.executable, "-m", "zenfleet", "train", *overrides, *args, "--out", str(out),
                           "--quiet", "--json"], capture_output=True, text=True, cwd=REPO, env=env, timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def weights(run: Path) -> dict:
    return load_checkpoint(run / "policy.npz")[0]


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def local_runs(tmp_path_factory) -> dict[int, tuple[Path, dict]]:
    """TINY trained here with 1 and with 2 rollout workers (in this process): each run's folder and result."""
    runs = {}
    for workers in (1, 2):
        path = tmp_path_factory.mktemp(f"local{workers}")
        cfg = load_config(None, [*TINY, f"train.workers={workers}"])
        with RunRecord("train", cfg, ["train"], path=path) as record:
            trainer = Trainer(cfg, record, progress=False)
            assert [len(c.env.alive) for c in trainer.collector.parts] == [2 // workers] * workers
            runs[workers] = path, trainer.train()
    return runs


def test_two_workers_split_the_fleets_each_with_its_own_stream(local_runs):
    (one, _), (two, _) = local_runs[1], local_runs[2]
    assert not same(weights(one), weights(two))  # worker 1 plays other episodes than fleet 1 of one worker
    import torch

    saved = torch.load(two / STATE, weights_only=True)["env_rngs"]
    assert len(saved) == 2 and saved[0] != saved[1]
    try:
        load_config(None, [*TINY, "train.workers=3"])
    except ConfigError as exc:
        assert exc.key == "train.workers" and "must divide n_envs" in exc.message
    else:
        raise AssertionError("3 workers cannot share 2 fleets")


def test_workers_on_a_ray_cluster_train_the_local_weights(tmp_path, ray_cluster_factory, local_runs):
    # One worker on Ray takes the same path (RayCollectors) as two, so two actors, one per node, stand for both.
    cluster = ray_cluster_factory((1, 1))
    on_ray = train(tmp_path / "r2", "--workers", "2", "--cluster", cluster.address, env=cluster.env)
    here, result = local_runs[2]
    assert same(weights(here), weights(tmp_path / "r2")), "two actors = two workers in one process"
    assert on_ray["final_eval"] == result["final_eval"]


def test_a_cluster_too_small_for_the_workers_fails_before_the_run_folder(tmp_path, ray_cluster_factory):
    cluster = ray_cluster_factory((1,))
    overrides = [a for o in TINY for a in ("--set", o)]
    done = subprocess.run([sys.executable, "-m", "zenfleet", "train", *overrides, "--workers", "2", "--cluster",
                           cluster.address, "--out", str(tmp_path / "t")], capture_output=True, text=True, cwd=REPO,
                          env=cluster.env, timeout=300)
    assert done.returncode == 2 and "train.workers" in done.stderr and "need 2 CPUs" in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "t").exists()
    bad = subprocess.run([sys.executable, "-m", "zenfleet", "train", "--cluster", "nowhere", "--out",
                          str(tmp_path / "u")], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert bad.returncode == 2 and "--cluster" in bad.stderr and not (tmp_path / "u").exists()
