"""System tests: the real `zenfleet` CLI in a subprocess, its run folder, and what a killed run leaves."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from zenfleet.config import load_config

REPO = Path(__file__).resolve().parents[1]


def zenfleet(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "zenfleet", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=120, **kw)


def test_help_lists_commands():
    out = zenfleet("--help")
    assert out.returncode == 0 and "sim" in out.stdout and "config" in out.stdout
    assert zenfleet("frobnicate").returncode == 2


def test_sim_runs_and_leaves_a_complete_run_folder(tmp_path):
    out = zenfleet("sim", "--steps", "60", "--seed", "3", "--runs-dir", str(tmp_path), "--run-id", "r1", "--json",
                   "--set", "world.n_robots=4")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["tick"] == 60 and summary["controller"] == "wander"
    assert summary["mean_distance_m"] > 0.5  # the wanderer drives
    run = tmp_path / "r1"
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["status"] == "completed" and manifest["seed"] == 3
    cfg = load_config(run / "config.toml")
    assert cfg.world.n_robots == 4 and cfg.seed == 3  # the resolved config, readable as a preset
    events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]
    assert events[0]["kind"] == "episode_started" and events[-1]["kind"] == "run_finished"
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["tick"] == 60 and len(metrics["distance_m_per_robot"]) == 4


def test_bad_config_fails_before_anything_starts(tmp_path):
    out = zenfleet("sim", "--runs-dir", str(tmp_path), "--set", "world.lidar.dropout_prob=2")
    assert out.returncode == 2
    assert "'world.lidar.dropout_prob'" in out.stderr and "probability" in out.stderr
    assert not any(tmp_path.iterdir())  # no run folder was created
    bad = tmp_path / "bad.toml"
    bad.write_text("[world]\nrobots = 3\n")
    out = zenfleet("sim", "--runs-dir", str(tmp_path / "runs"), "--config", str(bad))
    assert out.returncode == 2 and "'world.robots'" in out.stderr


def test_same_seed_same_run(tmp_path):
    a = zenfleet("sim", "--steps", "40", "--runs-dir", str(tmp_path), "--run-id", "a", "--json")
    b = zenfleet("sim", "--steps", "40", "--runs-dir", str(tmp_path), "--run-id", "b", "--json")
    da, db = json.loads(a.stdout), json.loads(b.stdout)
    assert da["distance_m_per_robot"] == db["distance_m_per_robot"]


def _wait_for(path: Path, proc: subprocess.Popen, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.05)


@pytest.mark.slow
@pytest.mark.parametrize("sig,status", [(signal.SIGTERM, "interrupted"), (signal.SIGKILL, "running")])
def test_a_killed_run_leaves_readable_records(tmp_path, sig, status):
    proc = subprocess.Popen(
        [sys.executable, "-m", "zenfleet", "sim", "--runs-dir", str(tmp_path), "--run-id", "k",
         "--set", "world.episode_steps=100000", "--steps", "100000"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
    )
    try:
        _wait_for(tmp_path / "k" / "metrics.json", proc)  # the first metrics snapshot (tick 50)
        os.kill(proc.pid, sig)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    run = tmp_path / "k"
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["status"] == status
    assert json.loads((run / "metrics.json").read_text())["tick"] >= 50
    lines = (run / "events.jsonl").read_text().splitlines()
    assert all(json.loads(line) for line in lines) and json.loads(lines[0])["kind"] == "episode_started"
    assert tomllib.loads((run / "config.toml").read_text())["world"]["episode_steps"] == 100000
