"""System tests: the real `zenfleet` CLI in a subprocess, its run folder, and what a killed run leaves."""

from __future__ import annotations

import csv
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
                          timeout=300, **kw)


def test_help_lists_commands():
    out = zenfleet("--help")
    assert out.returncode == 0 and "sim" in out.stdout and "config" in out.stdout
    assert zenfleet("frobnicate").returncode == 2


def test_sim_writes_the_run_folder_contract(tmp_path):
    run = tmp_path / "r1"
    out = zenfleet("sim", "--topology", "ring", "--seconds", "12", "--seed", "3", "--out", str(run), "--json",
                   "--set", "world.n_robots=4")
    assert out.returncode == 0, out.stderr
    metrics = json.loads(out.stdout)
    assert metrics["tick"] == 60 and metrics["topology"] == "ring" and metrics["controller"] == "baseline"
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["status"] == "completed" and manifest["seed"] == 3 and manifest["run_id"] == "r1"
    assert manifest["config"]["world"]["n_robots"] == 4 and "mujoco" in manifest["versions"]
    assert load_config(run / "config.toml").world.n_robots == 4  # the resolved config, readable as a preset
    saved = json.loads((run / "metrics.json").read_text())
    for key in ("transport", "map_accuracy", "energy_j", "score", "messages"):
        assert key in saved
    assert saved["messages"]["sent"] == 60 * 4 * 2 and saved["ledger_ok"]
    events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]
    assert all("tick" in e and "kind" in e for e in events)
    assert events[0]["kind"] == "episode_started" and events[-1]["kind"] == "run_finished"
    rows = list(csv.DictReader((run / "trajectory.csv").open()))
    assert len(rows) == 60 * 4 and rows[0]["tick"] == "0" and {r["robot"] for r in rows} == {"0", "1", "2", "3"}


def test_bad_config_fails_before_anything_starts(tmp_path):
    out = zenfleet("sim", "--runs-dir", str(tmp_path), "--set", "world.lidar.dropout_prob=2")
    assert out.returncode == 2
    assert "'world.lidar.dropout_prob'" in out.stderr and "probability" in out.stderr
    assert not any(tmp_path.iterdir())  # no run folder was created
    bad = tmp_path / "bad.toml"
    bad.write_text("[world]\nrobots = 3\n")
    out = zenfleet("sim", "--runs-dir", str(tmp_path / "runs"), "--config", str(bad))
    assert out.returncode == 2 and "'world.robots'" in out.stderr
    out = zenfleet("sim", "--runs-dir", str(tmp_path / "runs"), "--policy", str(tmp_path / "nope.npz"))
    assert out.returncode == 2 and "'policy.path'" in out.stderr
    out = zenfleet("sim", "--runs-dir", str(tmp_path / "runs"), "--topology", "custom",
                   "--set", f'topology.path="{tmp_path / "missing.npy"}"')
    assert out.returncode == 2 and "'topology.path'" in out.stderr
    assert not (tmp_path / "runs").exists()


def test_same_seed_same_run(tmp_path):
    a = zenfleet("sim", "--seconds", "8", "--out", str(tmp_path / "a"), "--json")
    b = zenfleet("sim", "--seconds", "8", "--out", str(tmp_path / "b"), "--json")
    assert (tmp_path / "a" / "trajectory.csv").read_bytes() == (tmp_path / "b" / "trajectory.csv").read_bytes()
    assert json.loads(a.stdout)["map_accuracy"] == json.loads(b.stdout)["map_accuracy"]


def test_sim_ends_with_what_to_do_next_in_its_folder(tmp_path):
    run = tmp_path / "n"
    out = zenfleet("sim", "--seconds", "2", "--out", str(run))
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    steps = lines[lines.index("  next:") + 1:]  # the summary's last block
    assert steps and all(line.startswith("    ") for line in steps), steps
    assert any(line.split()[1] == f"{run / 'figures'}/maps.png" for line in steps)  # the real folder's figures
    assert any(line.endswith(": zenfleet sim --seconds 2 --viz save") for line in steps)  # no --out: it is full
    assert any("--set faults.packet_loss=0.2" in line for line in steps)
    out = zenfleet("sim", "--seconds", "2", "--out", str(tmp_path / "j"), "--json")
    assert out.returncode == 0 and json.loads(out.stdout)["run_dir"] == str(tmp_path / "j")  # JSON alone


def _wait_for(path: Path, proc: subprocess.Popen, timeout_s: float = 120) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.05)


@pytest.mark.slow
@pytest.mark.parametrize("sig,status", [(signal.SIGTERM, "interrupted"), (signal.SIGKILL, "running")])
def test_a_killed_run_leaves_readable_records(tmp_path, sig, status):
    run = tmp_path / "k"
    proc = subprocess.Popen(
        [sys.executable, "-m", "zenfleet", "sim", "--out", str(run), "--seconds", "20000"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
    )
    try:
        _wait_for(run / "metrics.json", proc)  # the first metrics snapshot (tick 50)
        os.kill(proc.pid, sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["status"] == status
    assert json.loads((run / "metrics.json").read_text())["tick"] >= 50
    lines = (run / "events.jsonl").read_text().splitlines()
    assert all(json.loads(line)["tick"] >= 0 for line in lines) and json.loads(lines[0])["kind"] == "episode_started"
    assert tomllib.loads((run / "config.toml").read_text())["world"]["episode_steps"] == 100000
    rows = (run / "trajectory.csv").read_text().splitlines()
    assert len(rows) >= 1 + 50 * 10


def test_a_robot_process_loads_the_compiled_core_but_not_scipy():
    """numba imports scipy only for a version check (and cffi for a feature robots do not use); one robot process
    per robot cannot spare their ~14 MB."""
    probe = "\n".join([
        "import sys", "from zenfleet import cli", "try:", "    cli.main(['robot', '--help'])", "except SystemExit:",
        "    pass", "blocked = all(sys.modules.get(m, 'absent') is None for m in ('scipy', 'cffi'))",
        "print('numba' in sys.modules, blocked)"])
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "True True"
