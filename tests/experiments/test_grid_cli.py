"""`zenfleet grid` through the real CLI: runs, the results table, resume, and stopping it."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SMOKE = REPO / "configs" / "grids" / "smoke.toml"


def zenfleet(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "zenfleet", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=600)


def rows(folder: Path) -> list[dict]:
    with open(folder / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_a_twin_grid_writes_one_row_per_run_and_resumes(tmp_path):
    out = tmp_path / "g"
    done = zenfleet("grid", str(SMOKE), "--mode", "twin", "--set", "seconds=4.0", "--out", str(out), "--json")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["status"] == "completed" and summary["completed"] == 4 and summary["ran"] == 4
    table = rows(out)
    assert [r["run"] for r in table] == ["ring_h128_r0", "ring_h128_r1", "mh_h128_r0", "mh_h128_r1"]
    for column in ("experiment", "mode", "topology", "hidden", "seed", "block", "transport", "map_accuracy",
                   "energy_j", "score", "score_norm", "specialisation", "corr_intra", "corr_inter",
                   "messages_delivered", "bytes_sent", "wall_time_s"):
        assert all(r[column] != "" for r in table), column
    scores = [float(r["score_norm"]) for r in table]
    assert min(scores) == 0.0 and max(scores) == 100.0
    assert {r["seed"] for r in table if r["replicate"] == "1"} == {"2001"}
    assert float(table[0]["energy_j"]) == pytest.approx(int(table[0]["messages_delivered"]) * 0.01)
    # the same twin run outside the grid gives the same score (the grid adds nothing to a run)
    lone = zenfleet("sim", "--seed", "2000", "--topology", "ring", "--policy", "baseline", "--seconds", "4.0",
                    "--out", str(tmp_path / "lone"), "--json", "--no-figures")
    assert json.loads(lone.stdout)["score"] == pytest.approx(float(table[0]["score"]))
    # resume: nothing reruns; a changed grid reruns only what changed
    again = json.loads(zenfleet("grid", str(SMOKE), "--mode", "twin", "--set", "seconds=4.0", "--out", str(out),
                                "--json").stdout)
    assert again["ran"] == 0 and again["skipped"] == 4
    more = json.loads(zenfleet("grid", str(SMOKE), "--mode", "twin", "--set", "seconds=4.0", "--set",
                               "replicates=3", "--out", str(out), "--json").stdout)
    assert more["ran"] == 2 and more["completed"] == 6
    # the same runs named from another working directory are the same runs (the folder is compared resolved)
    again = subprocess.run([sys.executable, "-m", "zenfleet", "grid", str(SMOKE), "--mode", "twin", "--set",
                            "seconds=4.0", "--set", "replicates=3", "--out", str(out), "--json"],
                           capture_output=True, text=True, cwd=tmp_path, timeout=600,
                           env={**os.environ, "PYTHONPATH": str(REPO)})
    assert again.returncode == 0 and json.loads(again.stdout)["ran"] == 0, again.stderr
    # a changed run (other arguments, same name) is never deleted: the grid refuses
    conflict = zenfleet("grid", str(SMOKE), "--mode", "twin", "--set", "seconds=5.0", "--out", str(out))
    assert conflict.returncode == 2 and "completed runs" in conflict.stderr
    assert len(rows(out)) == 6 and (out / "runs" / "ring_h128_r0" / "metrics.json").is_file()


def test_a_bad_grid_fails_before_any_run_starts(tmp_path):
    out = tmp_path / "g"
    done = zenfleet("grid", str(SMOKE), "--set", "replicates=0", "--out", str(out))
    assert done.returncode == 2 and "grid.replicates" in done.stderr
    done = zenfleet("grid", str(SMOKE), "--set", 'set=["faults.packet_loss=2.0"]', "--out", str(out))
    assert done.returncode == 2 and "faults.packet_loss" in done.stderr
    assert not out.exists()


@pytest.mark.slow
def test_a_fleet_grid_of_two_topologies_and_two_seeds(tmp_path):
    out = tmp_path / "g"
    done = zenfleet("grid", str(SMOKE), "--out", str(out), "--json")
    assert done.returncode == 0, done.stderr
    table = rows(out)
    assert len(table) == 4 and {r["mode"] for r in table} == {"fleet"}
    assert all(r["status"] == "completed" and r["ledger_ok"] == "True" for r in table)
    manifest = json.loads((out / "runs" / "mh_h128_r0" / "manifest.json").read_text())
    assert manifest["command"] == "run"


@pytest.mark.slow
def test_stopping_a_grid_stops_its_runs_and_the_next_call_resumes(tmp_path):
    out = tmp_path / "g"
    proc = subprocess.Popen([sys.executable, "-m", "zenfleet", "grid", str(SMOKE), "--set", "seconds=600.0",
                             "--out", str(out)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not list(out.glob("runs/*/metrics.json")):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGTERM)
        assert proc.wait(timeout=60) == 130
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert json.loads((out / "grid.json").read_text())["status"] == "interrupted"
    for manifest in out.glob("runs/*/manifest.json"):
        assert json.loads(manifest.read_text())["status"] == "interrupted"
    leftover = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True).stdout.split()
    assert leftover == [], "grid runs outlived the grid"


def test_only_picks_runs_without_changing_their_blocks():
    full = [json.loads(line) for line in zenfleet("grid", str(REPO / "configs" / "grids" / "paper.toml"), "--set",
                                                  'policy="baseline"', "--dry-run").stdout.splitlines()]
    some = [json.loads(line) for line in zenfleet("grid", str(REPO / "configs" / "grids" / "paper.toml"), "--set",
                                                  'policy="baseline"', "--only", "*_h128_*", "--dry-run")
            .stdout.splitlines()]
    assert len(full) == 60 and len(some) == 20
    assert some == [r for r in full if r["hidden"] == 128]
    none = zenfleet("grid", str(SMOKE), "--only", "nothing*", "--dry-run")
    assert none.returncode == 2 and "no run matches" in none.stderr
