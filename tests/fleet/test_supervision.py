"""The launcher as a supervisor: every early exit recorded and the status true, the router restarted, no
orphans whatever kills the launcher, revive only what fault injection stopped, exact key dispatch."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest


def _kinds(events: list[dict]) -> list[str]:
    return [e["kind"] for e in events]


def _exited(events: list[dict], process: str) -> list[dict]:
    return [e for e in events if e["kind"] == "process_exited" and e["process"] == process]


def test_a_robot_that_exits_0_mid_run_fails_the_run(tmp_path, fleet):
    """Exit 0 is no excuse: a robot leaving before the world's end of run is recorded and fails the run."""
    with fleet.launch(tmp_path / "r", *fleet.LONG_RUN) as launch:
        pids = launch.wait_started()
        fleet.wait_for(lambda: fleet.tick(launch.run) >= 50, 60, "tick 50", launch.proc)
        os.kill(pids["robot_01"], signal.SIGTERM)  # the robot stops cleanly: exit status 0
        code, manifest = fleet.finish(launch)
    assert code == 1 and manifest["status"] == "failed" and "robot_01 exit 0" in manifest["error"]
    [exit_event] = _exited(fleet.events(launch.run), "robot_01")
    assert exit_event["exit_code"] == 0 and exit_event["pid"] == pids["robot_01"] and exit_event["tick"] >= 50
    assert not any(fleet.alive(pid) for pid in launch.pids())


@pytest.mark.parametrize("run_id", ["control", "comm"])
def test_a_run_id_that_is_also_a_key_chunk_works(tmp_path, run_id, zenfleet_cli):
    """Keys are parsed chunk by chunk: a run called `control` is not all control messages."""
    out = zenfleet_cli("run", "--seconds", "4", "--set", "world.n_robots=3", "--quiet", "--json",
                       "--out", str(tmp_path / run_id), timeout=120)
    assert out.returncode == 0, out.stderr
    metrics = json.loads(out.stdout)
    assert metrics["status"] == "completed" and metrics["tick"] == 20 and metrics["ledger_ok"]
    assert metrics["messages"]["delivered"] == metrics["messages"]["sent"] > 0
    assert metrics["invalid_at_world"] == {}


@pytest.mark.slow
def test_the_router_is_restarted_and_the_run_goes_on_degraded(tmp_path, fleet):
    with fleet.launch(tmp_path / "r", "--seconds", "60", "--set", "world.n_robots=4", "--topology", "ring",
                      "--set", 'policy.kind="random"') as launch:
        pids = launch.wait_started()
        fleet.wait_for(lambda: fleet.tick(launch.run) >= 50, 60, "tick 50", launch.proc)
        killed = time.monotonic()
        os.kill(pids["router"], signal.SIGKILL)
        fleet.wait_for(lambda: "router_link_back" in _kinds(fleet.events(launch.run)), 60, "the world to reconnect",
                       launch.proc)
        back = next(e for e in fleet.events(launch.run) if e["kind"] == "router_link_back")
        code, manifest = fleet.finish(launch)
    print(f"router restart: world reconnected {back['t_mono'] - killed:.3f} s after the kill")
    assert code == 0 and manifest["status"] == "degraded" and manifest["router_restarts"] == 1
    [exit_event] = _exited(fleet.events(launch.run), "router")
    assert exit_event["signal"] == "SIGKILL"
    kinds = _kinds(fleet.events(launch.run))
    assert {"router_restarted", "router_link_lost", "router_link_back"} <= set(kinds)
    assert "robot_lost" not in kinds  # the robots never left: only the link did
    metrics = json.loads((launch.run / "metrics.json").read_text())
    assert metrics["tick"] == 300 and metrics["router_link_gaps"] >= 1 and metrics["reports_missing"] == []
    # The ledger balances with what the gap swallowed counted as lost in flight, every link checked.
    assert metrics["ledger_ok"] and metrics["ledger_unchecked_links"] == []
    m = metrics["messages"]
    assert m["sent"] == m["delivered"] + m["dropped"] + m["lost_in_flight"]
    new_router = launch.manifest()["processes"]["router"]
    assert new_router != pids["router"] and not fleet.alive(new_router)
    assert not any(fleet.alive(pid) for pid in launch.pids())


def _describe(pids: list[int]) -> list[str]:
    """Each pid's name and state, as the kernel has them (for a failure message)."""
    out = []
    for pid in pids:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            out.append(f"{pid} {stat[stat.index('(') + 1:stat.rindex(')')]} {stat.rsplit(')', 1)[1].split()[0]}")
        except OSError:
            out.append(f"{pid} gone")
    return out


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGHUP, signal.SIGTERM])
def test_no_process_outlives_the_launcher(tmp_path, sig, fleet):
    with fleet.launch(tmp_path / "r", *fleet.LONG_RUN) as launch:
        launch.wait_started()
        fleet.wait_for(lambda: fleet.tick(launch.run) >= 50, 60, "tick 50", launch.proc)
        pids = launch.pids()
        assert len(pids) == 6  # router, world, the robots' fork server, 3 robots
        killed = time.monotonic()
        os.kill(launch.proc.pid, sig)
        fleet.wait_for(lambda: not any(fleet.alive(pid) for pid in pids), 10,
                       lambda: f"every child to exit; still there: {_describe([p for p in pids if fleet.alive(p)])}")
        elapsed = time.monotonic() - killed
        launch.proc.wait(30)
    print(f"{sig.name}: last child gone {elapsed:.3f} s after the launcher was signalled")
    assert elapsed < 5.0
    manifest = launch.manifest()
    if sig == signal.SIGKILL:  # the world, last to know, says what happened
        assert manifest["status"] == "failed" and "launcher died" in manifest["error"]
        assert "launcher_lost" in _kinds(fleet.events(launch.run))
    else:  # a clean teardown by the launcher itself
        assert launch.proc.returncode == 130 and manifest["status"] == "interrupted"
    assert json.loads((launch.run / "metrics.json").read_text())["tick"] >= 50


@pytest.mark.slow
def test_revive_respawns_only_a_robot_that_fault_injection_killed(tmp_path, fleet, zenfleet_cli):
    with fleet.launch(tmp_path / "r", *fleet.LONG_RUN) as launch:
        pids = launch.wait_started()
        fleet.wait_for(lambda: fleet.started(launch.run), 60, "the fleet", launch.proc)
        refused = zenfleet_cli("fault", "--run", str(launch.run), "revive", "1", timeout=60)
        assert refused.returncode == 1 and "running" in refused.stdout, refused.stdout + refused.stderr
        assert fleet.alive(pids["robot_01"]) and launch.manifest()["processes"]["robot_01"] == pids["robot_01"]
        assert zenfleet_cli("fault", "--run", str(launch.run), "kill", "1", timeout=60).returncode == 0
        revived = zenfleet_cli("fault", "--run", str(launch.run), "revive", "1", timeout=90)
        assert revived.returncode == 0, revived.stdout + revived.stderr
        assert launch.manifest()["processes"]["robot_01"] != pids["robot_01"]
        os.kill(launch.proc.pid, signal.SIGINT)
        code, manifest = fleet.finish(launch)
    assert code == 130
    kinds = _kinds(fleet.events(launch.run))
    assert kinds.count("robot_respawned") == 1 and "robot_fault_refused" in kinds
    assert not any(fleet.alive(pid) for pid in launch.pids())
