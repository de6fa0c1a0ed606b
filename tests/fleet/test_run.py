"""System tests of `zenfleet run`: real router, world and robot processes; the run folder; stopping and
crashing; determinism against the in-process twin."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest


def test_run_writes_the_run_folder_and_audit_trail(tmp_path, fleet, zenfleet_cli):
    run = tmp_path / "fleet"
    out = zenfleet_cli("run", "--seconds", "6", "--out", str(run), "--quiet", "--set", "world.n_robots=4",
                       "--topology", "ring")
    assert out.returncode == 0, out.stderr
    assert "transport" in out.stdout and "robot processes" in out.stdout
    assert out.stdout.startswith(f"run folder: {run}  (")  # --quiet too: the folder for `zenfleet fault`
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["status"] == "completed" and manifest["mode"] == "lockstep" and manifest["cpu_flags"]
    assert manifest["router_endpoint"].startswith("tcp/127.0.0.1:")
    assert set(manifest["processes"]) == {"router", "world", "robot_00", "robot_01", "robot_02", "robot_03"}
    router = json.loads((run / "zenoh" / "router.json5").read_text())
    assert router["listen"]["endpoints"] == [manifest["router_endpoint"]]
    assert router["access_control"]["default_permission"] == "deny"
    for subject in ("robot_00", "robot_01", "robot_02", "robot_03", "world", "operator"):
        path = run / "zenoh" / "credentials" / f"{subject}.json"
        creds = json.loads(path.read_text())
        assert creds["user"] == subject and creds["connect"] == manifest["router_endpoint"] and creds["password"]
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE((run / "zenoh" / "router.json5").stat().st_mode) == 0o600
    assert stat.S_IMODE((run / "zenoh" / "passwords.txt").stat().st_mode) == 0o600
    for name in manifest["processes"]:
        assert (run / "logs" / f"{name}.log").stat().st_size > 0
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["tick"] == 30 and metrics["ledger_ok"] and metrics["messages"]["sent"] == 30 * 4 * 2
    assert metrics["energy_j"] == pytest.approx(0.01 * metrics["messages"]["delivered"])
    assert metrics["missed_deadlines"] == 0 and metrics["reports_missing"] == []
    rows = (run / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 1 + 30 * 4
    events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]
    assert {"episode_started", "fleet_started", "run_finished"} <= {e["kind"] for e in events}
    assert all("tick" in e for e in events)
    assert not any(fleet.alive(pid) for pid in manifest["processes"].values())


def test_run_names_its_folder_before_the_first_tick_and_ends_with_what_next(tmp_path, repo):
    run = tmp_path / "next"
    out = subprocess.run([sys.executable, "-m", "zenfleet", "run", "--seconds", "2", "--out", str(run), "--set",
                          "world.n_robots=3"], cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         timeout=300)  # one stream: the start line (stdout) against the progress lines (stderr)
    assert out.returncode == 0, out.stdout
    lines = out.stdout.splitlines()
    first_tick = next(i for i, line in enumerate(lines) if line.startswith("tick "))
    start = next(i for i, line in enumerate(lines) if line.startswith("run folder: "))
    assert start < first_tick and f"zenfleet fault --run {run} status" in lines[start]
    steps = lines[lines.index("  next:") + 1:]
    assert any(line.endswith(": zenfleet run --seconds 2 --set world.n_robots=3 --viz save") for line in steps)
    assert any(line.split()[1] == f"{run / 'figures'}/maps.png" for line in steps)
    assert any("--mode realtime" in line for line in steps)  # lockstep: over before one could type
    assert any(line.endswith("zenfleet fault --run RUN_FOLDER kill 2") for line in steps)  # robots 0..2


def test_processes_carry_their_names(tmp_path, fleet):
    with fleet.launch(tmp_path / "r", "--seconds", "20", "--set", "world.n_robots=3") as launch:
        pids = launch.wait_started()
        assert Path(f"/proc/{pids['robot_02']}/comm").read_text().strip() == "zf-robot-2"
        assert Path(f"/proc/{pids['world']}/comm").read_text().strip() == "zf-world"
        cmdline = Path(f"/proc/{pids['robot_01']}/cmdline").read_bytes().split(b"\0")
        assert b"--id" in cmdline and cmdline[cmdline.index(b"--id") + 1] == b"1"
        os.killpg(launch.proc.pid, signal.SIGINT)
        launch.proc.wait(60)


@pytest.mark.slow
def test_ctrl_c_ends_the_run_cleanly_with_partial_results(tmp_path, fleet):
    with fleet.launch(tmp_path / "r", *fleet.LONG_RUN) as launch:
        pids = launch.wait_started()
        fleet.wait_for(lambda: fleet.tick(launch.run) >= 50, 60, "partial metrics", launch.proc)
        os.kill(launch.proc.pid, signal.SIGINT)
        code, manifest = fleet.finish(launch)
    assert code == 130 and manifest["status"] == "interrupted"
    metrics = json.loads((launch.run / "metrics.json").read_text())
    assert metrics["tick"] >= 50
    assert not any(fleet.alive(pid) for pid in pids.values())


@pytest.mark.slow
def test_a_crashed_robot_ends_the_run_as_failed(tmp_path, fleet):
    with fleet.launch(tmp_path / "r", *fleet.LONG_RUN) as launch:
        pids = launch.wait_started()
        # kill it once ticks are being recorded, so there is a partial trajectory to keep
        fleet.wait_for(lambda: (launch.run / "trajectory.csv").exists(), 60, "the first tick", launch.proc)
        os.kill(pids["robot_01"], signal.SIGKILL)
        code, manifest = fleet.finish(launch)
    assert code != 0 and manifest["status"] == "failed" and "robot_01" in manifest["error"]
    assert (launch.run / "metrics.json").exists() and (launch.run / "trajectory.csv").exists()
    assert not any(fleet.alive(pid) for pid in pids.values())


@pytest.mark.slow
def test_robots_leave_within_2_s_when_the_world_disappears(tmp_path, fleet):
    with fleet.launch(tmp_path / "r", *fleet.LONG_RUN) as launch:
        pids = launch.wait_started()
        killed = time.monotonic()
        os.kill(pids["world"], signal.SIGKILL)
        robots = [pids[f"robot_0{i}"] for i in range(3)]
        fleet.wait_for(lambda: not any(fleet.alive(p) for p in robots), 10, "robots to exit")
        elapsed = time.monotonic() - killed
        code, manifest = fleet.finish(launch)
    assert elapsed < 2.0, elapsed
    assert code != 0 and manifest["status"] == "failed" and "world server killed by SIGKILL" in manifest["error"]
    [exited] = [e for e in fleet.events(launch.run) if e["kind"] == "process_exited" and e["process"] == "world"]
    assert exited["signal"] == "SIGKILL" and exited["pid"] == pids["world"]
    for i in range(3):
        assert "the world is gone" in (launch.run / "logs" / f"robot_0{i}.log").read_text()


@pytest.mark.slow
def test_realtime_mode_counts_a_late_robots_missed_deadlines(tmp_path, fleet):
    with fleet.launch(tmp_path / "r", "--mode", "realtime", "--rtf", "2", "--seconds", "12",
                      "--set", "world.n_robots=3") as launch:
        pids = launch.wait_started()
        os.kill(pids["robot_02"], signal.SIGSTOP)
        time.sleep(0.6)  # the scenario: robot 2 hangs for 0.6 s (shorter than its 1 s lease)
        os.kill(pids["robot_02"], signal.SIGCONT)
        code, manifest = fleet.finish(launch)
    assert code == 0, launch.proc.stderr
    metrics = json.loads((launch.run / "metrics.json").read_text())
    assert metrics["mode"] == "realtime" and metrics["tick"] == 60
    assert metrics["missed_ticks_per_robot"][2] >= 2  # 0.6 s at 2x real time covers ~6 ticks of 0.1 s
    assert metrics["missed_deadlines"] == sum(metrics["missed_ticks_per_robot"])


def _hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
@pytest.mark.parametrize("topology", ["fc", "mh"])
def test_the_distributed_run_matches_the_in_process_twin(tmp_path, topology, zenfleet_cli):
    args = ["--seconds", "40", "--topology", topology, "--seed", "11", "--json"]
    twin = zenfleet_cli("sim", *args, "--out", str(tmp_path / "sim"))
    fleet = zenfleet_cli("run", *args, "--quiet", "--out", str(tmp_path / "run"))
    assert twin.returncode == 0 and fleet.returncode == 0, fleet.stderr
    assert _hash(tmp_path / "sim" / "trajectory.csv") == _hash(tmp_path / "run" / "trajectory.csv")
    a, b = json.loads(twin.stdout), json.loads(fleet.stdout)
    assert a["tick"] == b["tick"] == 200
    for key in ("transport", "map_accuracy", "map_accuracy_per_robot", "energy_j", "score", "messages"):
        assert a[key] == b[key], key


@pytest.mark.slow
def test_a_robot_started_by_hand_joins_the_run(tmp_path, fleet, repo):
    """The multi-host workflow on one host: the launcher leaves robot 2 to be started elsewhere."""
    run = tmp_path / "r"
    with fleet.launch(run, "--seconds", "6", "--set", "world.n_robots=3", "--external", "2") as launch:
        fleet.wait_for(lambda: (run / "zenoh" / "credentials" / "robot_02.json").exists(), 60, "credentials",
                       launch.proc)
        fleet.wait_for(lambda: (run / "logs" / "world.log").exists()
                       and "READY" in (run / "logs" / "world.log").read_text(), 60, "the world", launch.proc)
        endpoint = launch.manifest()["router_endpoint"]
        robot = subprocess.Popen(
            [sys.executable, "-m", "zenfleet", "robot", "--id", "2", "--config", str(run / "config.toml"),
             "--credentials", str(run / "zenoh" / "credentials" / "robot_02.json"), "--connect", endpoint],
            cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
        try:
            code, manifest = fleet.finish(launch)
            robot.wait(30)
        finally:
            if robot.poll() is None:
                os.killpg(robot.pid, signal.SIGKILL)
                robot.wait()
    assert code == 0 and manifest["status"] == "completed"
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["tick"] == 30 and metrics["reports_missing"] == [] and metrics["ledger_ok"]
    assert robot.returncode == 0
