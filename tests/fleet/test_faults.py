"""Faults in the distributed fleet: the same drop pattern as the twin, kills, hangs, revives, live control."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow


def _events(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]


def _hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_same_drop_pattern_in_both_transports(tmp_path, zenfleet_cli):
    args = ["--seconds", "16", "--seed", "4", "--json", "--set", "faults.packet_loss=0.3",
            "--set", "faults.delay_ticks=1", "--set", "faults.jitter_ticks=1", "--topology", "mh"]
    twin = zenfleet_cli("sim", *args, "--out", str(tmp_path / "sim"))
    fleet = zenfleet_cli("run", *args, "--quiet", "--out", str(tmp_path / "run"))
    assert twin.returncode == 0 and fleet.returncode == 0, fleet.stderr
    a, b = json.loads(twin.stdout), json.loads(fleet.stdout)
    assert a["messages"] == b["messages"] and b["ledger_ok"] and a["ledger_ok"]
    assert 0.25 < b["messages"]["dropped_fault"] / b["messages"]["sent"] < 0.35
    assert _hash(tmp_path / "sim" / "trajectory.csv") == _hash(tmp_path / "run" / "trajectory.csv")


def test_a_killed_robot_is_detected_fast_and_the_run_finishes_without_it(tmp_path, zenfleet_cli):
    run = tmp_path / "r"
    out = zenfleet_cli("run", "--seconds", "10", "--out", str(run), "--quiet", "--json", "--set", "world.n_robots=4",
                       "--set", 'faults.schedule=[{tick = 15, action = "kill", target = "2"}]')
    assert out.returncode == 0, out.stderr
    metrics = json.loads(out.stdout)
    events = _events(run)
    sent = next(e for e in events if e["kind"] == "robot_kill_sent")
    lost = next(e for e in events if e["kind"] == "robot_lost")
    assert lost["robot"] == 2 and lost["tick"] == 15
    assert lost["t_mono"] - sent["t_mono"] < 0.1  # SIGKILL to the world noticing it
    assert metrics["tick"] == 50 and metrics["alive"] == [0, 1, 3] and metrics["ledger_ok"]
    assert metrics["ledger_incomplete_robots"] == [2]
    rows = [line.split(",") for line in (run / "trajectory.csv").read_text().splitlines()[1:]]
    assert {r[8] for r in rows if r[1] == "2" and int(r[0]) >= 15} == {"3"}  # it stands still (STOP)


def test_a_hung_robot_goes_inactive_after_its_lease_and_recovers(tmp_path, zenfleet_cli):
    run = tmp_path / "r"
    # Lockstep runs at its own pace: a long episode so that the 1.5 s (wall) hang ends well before it does.
    out = zenfleet_cli("run", "--seconds", "150", "--out", str(run), "--quiet", "--json", "--set", "world.n_robots=3",
                       "--set", 'faults.schedule=[{tick = 10, action = "hang", target = "1", args = [1.5]}]')
    assert out.returncode == 0, out.stderr
    events = _events(run)
    kinds = [(e["kind"], e.get("robot")) for e in events]
    assert ("robot_lost", 1) in kinds and ("robot_back", 1) in kinds  # the 1 s lease ran out, then it came back
    lost = next(e for e in events if e["kind"] == "robot_lost")
    back = next(e for e in events if e["kind"] == "robot_back")
    assert back["tick"] > lost["tick"]
    rows = [line.split(",") for line in (run / "trajectory.csv").read_text().splitlines()[1:]]
    later = [r for r in rows if r[1] == "1" and int(r[0]) > back["tick"] + 2]
    assert later and {r[8] for r in later} != {"3"}  # acting again after it came back
    assert json.loads(out.stdout)["ledger_ok"]


def test_a_revived_robot_rejoins_and_acts(tmp_path, zenfleet_cli):
    run = tmp_path / "r"
    out = zenfleet_cli("run", "--seconds", "10", "--out", str(run), "--quiet", "--json", "--set", "world.n_robots=3",
                       "--set", 'faults.schedule=[{tick = 5, action = "kill", target = "0"}, '
                                '{tick = 20, action = "revive", target = "0"}]')
    assert out.returncode == 0, out.stderr
    events = _events(run)
    assert any(e["kind"] == "robot_respawned" for e in events)
    revived = next(e for e in events if e["kind"] == "robot_revived")
    assert revived["tick"] == 20
    rows = [line.split(",") for line in (run / "trajectory.csv").read_text().splitlines()[1:]]
    assert {r[8] for r in rows if r[1] == "0" and 5 <= int(r[0]) < 20} == {"3"}
    assert {r[8] for r in rows if r[1] == "0" and int(r[0]) >= 20} != {"3"}
    metrics = json.loads(out.stdout)
    assert 0 in metrics["alive"] and metrics["reports_missing"] == [] and metrics["ledger_ok"]


def test_live_faults_take_effect_by_the_next_tick(tmp_path, fleet, repo):
    run = tmp_path / "r"
    # Long enough (2000 ticks, ~20 s here) that the fault commands, each a new process, land during the run.
    with fleet.launch(run, "--seconds", "400", "--set", "world.n_robots=4", "--topology", "ring") as launch:
        launch.wait_started()

        def fault(*words: str) -> dict:
            out = subprocess.run([sys.executable, "-m", "zenfleet", "fault", "--run", str(run), "--json", *words],
                                 capture_output=True, text=True, cwd=repo, timeout=60)
            reply = json.loads(out.stdout) if out.stdout.strip() else {}
            return {"code": out.returncode, "stderr": out.stderr[-300:], **reply}

        status = fault("status")
        assert status["code"] == 0 and status["alive"] == [0, 1, 2, 3]
        cut = fault("cut", "1-2")
        now = fault("status")
        assert cut["code"] == 0 and cut["ok"] and cut["effective_tick"] <= now["tick"], (cut, now)
        assert fault("loss", "2")["code"] == 2  # refused before sending: not a probability
        assert fault("kill", "9")["code"] == 2  # refused before sending: no such robot
        fleet.wait_for(lambda: json.loads((run / "metrics.json").read_text()).get("tick", 0) >= 150, 120,
                       "ticks after the cut", launch.proc)
        assert launch.proc.wait(300) == 0
    metrics = json.loads((run / "metrics.json").read_text())
    effective = cut["effective_tick"]
    assert metrics["ledger_ok"]
    events = _events(run)
    applied = next(e for e in events if e["kind"] == "fault" and e["action"] == "cut")
    assert applied["tick"] == effective and applied["target"] == "1-2"
    # Every message on 1-2 from the cut on was lost, none elsewhere: 2 directions x ticks after the cut.
    assert metrics["tick"] == 2000 and effective < 2000
    assert metrics["messages"]["dropped_fault"] == 2 * (2000 - effective)


def test_pre_run_dropout_starts_only_the_survivors_with_their_acl(tmp_path, zenfleet_cli):
    run = tmp_path / "r"
    out = zenfleet_cli("run", "--seconds", "4", "--out", str(run), "--quiet", "--json", "--topology", "ring",
                       "--set", "faults.dropout=0.2", "--set", "topology.dropout_mode=preserve")
    assert out.returncode == 0, out.stderr
    metrics = json.loads(out.stdout)
    dead = sorted(set(range(10)) - set(metrics["alive"]))
    assert len(dead) == 2 and metrics["ledger_ok"]
    manifest = json.loads((run / "manifest.json").read_text())
    assert not any(f"robot_{i:02d}" in manifest["processes"] for i in dead)
    acl = json.loads((run / "zenoh" / "router.json5").read_text())["access_control"]
    survivors = metrics["alive"]
    for k, i in enumerate(survivors):  # the ring closed over the survivors
        prev, nxt = survivors[k - 1], survivors[(k + 1) % len(survivors)]
        rule = next(r for r in acl["rules"] if r["id"] == f"robot_{i:02d}_recv")
        heard = sorted(int(key.rsplit("/", 1)[1]) for key in rule["key_exprs"] if "/comm/" in key)
        assert heard == sorted({prev, nxt})
