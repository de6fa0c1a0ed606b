"""A live viewer never stalls a run: it fails before the fleet starts, or a lost one costs frames, never ticks."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from zenfleet.proc import free_port
from zenfleet.viz.recorder import CLOSE_S, RobotRecorder
from zenfleet.viz.rrd import grpc_url

SHORT = ("--seconds", "6", "--set", "world.n_robots=3", "--quiet")

# One robot's recorder streaming to a viewer the test stops or kills between STREAMING and the line on stdin.
# The maps are large (400 x 400) so that a frozen viewer's backlog fills rerun's send buffers within the run.
STREAMER = r"""
import sys, time
import numpy as np
from zenfleet.viz.recorder import RobotRecorder

rec = RobotRecorder("live", 2, 0, batch_ticks=5, url=sys.argv[1])
classes = np.random.default_rng(0).integers(-1, 2, 400 * 400)

def ticks(first, n):
    worst = 0.0
    for tick in range(first, first + n):
        start = time.perf_counter()
        rec.at(tick, tick * 0.2)
        rec.received(tick, tick * 0.2, delivered=3, dropped=1)
        rec.map(classes, (400, 400))
        rec.flush()
        worst = max(worst, time.perf_counter() - start)
    return worst

ticks(0, 10)
print("STREAMING", flush=True)
sys.stdin.readline()
print(f"WORST {ticks(10, 250):.3f}", flush=True)
start = time.perf_counter()
rec.close()
print(f"CLOSED {time.perf_counter() - start:.3f}", flush=True)
"""


@pytest.mark.parametrize("fate", [signal.SIGKILL, signal.SIGSTOP], ids=["killed", "frozen"])
def test_a_recorder_never_waits_for_a_viewer_that_died_or_froze(rerun_hub, fate, repo, stop_group):
    child = subprocess.Popen([sys.executable, "-c", STREAMER, rerun_hub.url], cwd=repo, stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert child.stdout.readline().strip() == "STREAMING", child.stderr.read()
        os.killpg(rerun_hub.proc.pid, fate)
        child.stdin.write("go\n")
        child.stdin.flush()
        out, err = child.communicate(timeout=CLOSE_S + 60)  # exits: rerun's own exit hook would wait forever
    finally:
        stop_group(child)
    assert child.returncode == 0, err[-2000:]
    lines = dict(line.split(" ", 1) for line in out.splitlines())
    assert float(lines["WORST"]) < 1.0, out  # a tick's logging never waits for the viewer
    assert float(lines["CLOSED"]) < CLOSE_S + 1.0, out  # close waits a bounded time
    assert "zenfleet robot 0: the Rerun viewer at" in err and "frames were dropped" in err


def test_a_recorder_with_nothing_at_its_url_logs_nothing_without_waiting(capfd):
    start = time.perf_counter()
    rec = RobotRecorder("nobody", 2, 1, url=grpc_url(free_port()))
    for tick in range(30):
        rec.at(tick, tick * 0.2)
        rec.received(tick, tick * 0.2, delivered=1, dropped=0)
        rec.flush()
    rec.close()
    assert time.perf_counter() - start < 3.0  # rerun's client alone waits 5 s to connect and 5 s to disconnect
    assert "zenfleet robot 1: nothing listens at rerun+http://127.0.0.1:" in capfd.readouterr().err
    assert not rec.rec.is_enabled()


def _one_clear_line(stderr: str, command: str, says: str) -> None:
    """A line `zenfleet COMMAND: ...` saying `says` (the launcher's own or its `failed:` line), no traceback."""
    assert "Traceback" not in stderr, stderr[-3000:]
    assert any(line.startswith(f"zenfleet {command}: ") and says in line for line in stderr.splitlines()), stderr


def _no_fleet(run: Path) -> None:
    """Nothing of the fleet started: no world log, and a run folder (if any) that says failed."""
    assert not (run / "logs" / "world.log").exists()
    if (run / "manifest.json").exists():
        assert json.loads((run / "manifest.json").read_text())["status"] == "failed"


@pytest.mark.parametrize("command", ["run", "sim"])
def test_spawn_without_a_display_is_an_error_before_the_fleet_starts(tmp_path, command, zenfleet_cli, headless):
    run = tmp_path / "r"
    out = zenfleet_cli(command, *SHORT[:4], "--viz", "spawn", "--out", str(run), env=headless.env(), timeout=120)
    assert out.returncode == 2, out.stderr[-2000:]
    _one_clear_line(out.stderr, command, "--viz spawn: no display")
    assert "--viz save" in out.stderr
    _no_fleet(run)


def test_connect_to_nothing_is_an_error_before_the_fleet_starts(tmp_path, zenfleet_cli):
    run, url = tmp_path / "r", grpc_url(free_port())
    out = zenfleet_cli("run", *SHORT, "--viz", "connect", url, "--out", str(run), timeout=120)
    assert out.returncode == 2, out.stderr[-2000:]
    _one_clear_line(out.stderr, "run", f"--viz connect: nothing listens at {url}")
    _no_fleet(run)


def _tick_reached(run: Path, tick: int) -> bool:
    try:
        rows = (run / "trajectory.csv").read_text().splitlines()[1:]
    except OSError:
        return False
    return any(int(row.split(",", 1)[0]) >= tick for row in rows if row)


@pytest.mark.slow
@pytest.mark.parametrize("fate", [signal.SIGKILL, signal.SIGSTOP], ids=["killed", "frozen"])
def test_a_viewer_lost_mid_run_costs_frames_not_ticks(rerun_hub, tmp_path, fate, repo, wait_for, stop_group):
    run = tmp_path / "r"
    # Real time, so that the run is still going when the viewer goes (30 ticks of 0.2 s).
    launcher = subprocess.Popen([sys.executable, "-m", "zenfleet", "run", *SHORT, "--set", 'fleet.mode="realtime"',
                                 "--viz", "connect", rerun_hub.url, "--out", str(run)], cwd=repo,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        wait_for(lambda: _tick_reached(run, 5), 90, "tick 5", launcher)
        os.killpg(rerun_hub.proc.pid, fate)
        out, err = launcher.communicate(timeout=120)
    finally:
        stop_group(launcher)
        manifest = json.loads((run / "manifest.json").read_text()) if (run / "manifest.json").exists() else {}
        for pid in manifest.get("processes", {}).values():  # each child leads its own process group
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    assert launcher.returncode == 0, err[-3000:]
    assert json.loads((run / "manifest.json").read_text())["status"] == "completed"
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["tick"] == 30 and metrics["ledger_ok"]
    assert len((run / "trajectory.csv").read_text().splitlines()) == 1 + 30 * 3
    logs = [(run / "logs" / f"{name}.log").read_text() for name in ("world", "robot_00", "robot_01", "robot_02")]
    assert all("stopped taking frames" in log and "frames were dropped" in log for log in logs)
    if fate == signal.SIGKILL:  # a frozen viewer still accepts connections: only a dead one can be told apart
        assert f"--viz connect: the Rerun viewer at {rerun_hub.url} went away during the run" in err
